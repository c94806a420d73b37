"""Build the body fit's pose prior: a Gaussian mixture over the anatomical angles the pose sampler produces.

The fit's prior (``mgt.body.pose_prior.PosePrior``) is a Gaussian mixture over the anatomical angles (radians) of
``PRIOR_BONES``, fitted here to poses drawn by ``mgt.data.poses.sample_pose`` exactly as the generator draws them
(uniform category, mirrored at random): ``sample_prior_poses`` draws, ``fit_pose_prior`` fits (scikit-learn's
``GaussianMixture``, a development dependency: the shipped ``mgt/assets/pose_prior_anny.npz`` is read with numpy
alone); ``python scripts/build_pose_prior.py`` is the command that wrote the shipped file.
"""

from __future__ import annotations

import numpy as np

from mgt.body.base import BodyModel
from mgt.data.poses import sample_pose


def sample_prior_poses(body: BodyModel, count: int, seed: int, progress: bool = False) -> tuple[np.ndarray, list]:
    """``count`` poses from the sampler, as the generator draws them: ((count, J, 3) local rotations, categories)."""
    if int(count) < 1:
        raise ValueError(f"count: expected >= 1, got {count}")
    rng = np.random.default_rng(int(seed))
    it = range(int(count))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="sampling poses", unit="pose")
    rots, cats = [], []
    for _ in it:
        r, c = sample_pose(body, rng)
        rots.append(r)
        cats.append(c)
    return np.stack(rots), cats


def fit_pose_prior(angles: np.ndarray, components: int, seed: int, reg_covar_deg: float = 1.0) -> dict:
    """Fit a full-covariance Gaussian mixture to anatomical angles (N, D) radians.

    Args:
        angles: (N, D) samples (``prior_angles`` of sampled poses).
        components: number of mixture components.
        seed: the fit's random state (k-means initialisation).
        reg_covar_deg: added to every covariance's diagonal, as a standard deviation in degrees (keeps components
            of angles clipped at a joint limit well conditioned).

    Returns:
        dict with ``weights`` (K,), ``means`` (K, D), ``precisions_chol`` (K, D, D) (upper-triangular factors U
        with precision = U U^T, scikit-learn's convention), ``log_likelihood`` (mean per sample).
    """
    try:
        from sklearn.mixture import GaussianMixture
    except ImportError as exc:  # a development dependency only
        raise ImportError("building the pose prior needs scikit-learn: pip install -e '.[dev]'") from exc
    x = np.asarray(angles, dtype=np.float64)
    if x.ndim != 2 or len(x) < 2 * int(components) or not np.isfinite(x).all():
        raise ValueError(f"angles: expected finite (N, D) with N >= 2 x components, got {x.shape}")
    gm = GaussianMixture(n_components=int(components), covariance_type="full", random_state=int(seed),
                         reg_covar=float(np.radians(reg_covar_deg)) ** 2, max_iter=500, n_init=2)
    gm.fit(x)
    return {"weights": gm.weights_, "means": gm.means_, "precisions_chol": gm.precisions_cholesky_,
            "log_likelihood": float(gm.score(x))}


__all__ = ["fit_pose_prior", "sample_prior_poses"]
