"""The body fit's pose prior: a Gaussian mixture over the anatomical angles of the major bones (Anny skeleton).

``PosePrior.nll(angles)`` is the mixture's negative log-density (differentiable, torch), shifted so that its lowest
value (at the most likely component's mean) is about 0. ``load_pose_prior(body)`` reads the shipped mixture
(``mgt/assets/pose_prior_anny.npz``, built by ``scripts/build_pose_prior.py`` from ``mgt.data.poses``'s sampler;
command, seed and figures in ``docs/experiments.md``); None for a body without Anny's skeleton.
``prior_angles(body, rotations)`` turns local rotation vectors into the prior's input.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np
import torch

from mgt.body.base import BodyModel
from mgt.body.skeleton import MAJOR_BONES, anatomical_angles

PRIOR_BONES = MAJOR_BONES  # the bones the prior covers: the fit's default bone set
_ASSET = Path(__file__).resolve().parents[1] / "assets" / "pose_prior_anny.npz"


def prior_angles(body: BodyModel, rotations) -> np.ndarray:
    """Local rotation vectors (..., J, 3) -> the prior's input (..., 3 x len(PRIOR_BONES)) anatomical radians."""
    labels = list(body.bone_labels)
    idx = [labels.index(b) for b in PRIOR_BONES]
    a = anatomical_angles(body, rotations)[..., idx, :]
    return a.reshape(*a.shape[:-2], -1)


class PosePrior:
    """A Gaussian mixture over (D,) angle vectors (``weights`` (K,), ``means`` (K, D), ``precisions_chol``
    (K, D, D): precision_k = U_k U_k^T) and the bone names it covers (D = 3 x bones)."""

    def __init__(self, weights, means, precisions_chol, bones):
        w = np.asarray(weights, np.float64)
        mu = np.asarray(means, np.float64)
        u = np.asarray(precisions_chol, np.float64)
        self.bones = tuple(str(b) for b in bones)
        k, d = mu.shape
        if w.shape != (k,) or u.shape != (k, d, d) or d != 3 * len(self.bones):
            raise ValueError(f"pose prior: inconsistent shapes weights {w.shape}, means {mu.shape}, "
                             f"precisions_chol {u.shape}, {len(self.bones)} bones")
        if not (np.isfinite(w).all() and np.isfinite(mu).all() and np.isfinite(u).all()) or (w <= 0).any():
            raise ValueError("pose prior: non-finite values or non-positive weights")
        self.means = torch.as_tensor(mu)
        self.chol = torch.as_tensor(u)
        # log w_k + log det U_k (the common -D/2 log 2 pi dropped)
        self.log_norm = torch.as_tensor(np.log(w / w.sum()) + np.log(np.abs(np.diagonal(u, axis1=1, axis2=2))).sum(1))
        self.offset = float(self.log_norm.max())

    @property
    def dim(self) -> int:
        return int(self.means.shape[1])

    def nll(self, angles: torch.Tensor) -> torch.Tensor:
        """Negative log-density (B,) of angle vectors (B, D) radians, minus the largest component's peak."""
        x = torch.as_tensor(angles, dtype=torch.float64)
        if x.dim() != 2 or x.shape[1] != self.dim:
            raise ValueError(f"angles: expected (B, {self.dim}), got {tuple(x.shape)}")
        y = torch.einsum("bkd,kde->bke", x[:, None, :] - self.means[None], self.chol)
        log_p = self.log_norm - 0.5 * (y * y).sum(-1)
        return self.offset - torch.logsumexp(log_p, dim=-1)

    def nll_numpy(self, angles: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.nll(torch.as_tensor(np.asarray(angles, np.float64))).numpy()

    @classmethod
    def load(cls, path) -> PosePrior:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                return cls(z["weights"], z["means"], z["precisions_chol"], z["bones"])
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"{path}: not a readable pose prior ({exc})") from exc


@functools.lru_cache(maxsize=4)
def _load_asset(path: str) -> PosePrior:
    return PosePrior.load(path)


def load_pose_prior(body: BodyModel, path=None) -> PosePrior | None:
    """The pose prior for ``body`` (cached): ``path``, else ``$MGT_POSE_PRIOR`` (a file written by
    ``scripts/build_pose_prior.py``, e.g. from your own pose distribution), else the shipped one; None when the body
    lacks the prior's bones or Anny's anatomical frames (e.g. SMPL) or no prior file ships. A named file that is
    missing or unreadable is a ValueError."""
    labels = set(getattr(body, "bone_labels", ()))
    if not set(PRIOR_BONES) <= labels:
        return None
    named = path if path is not None else os.environ.get("MGT_POSE_PRIOR") or None
    p = Path(named) if named is not None else _ASSET
    if not p.is_file():
        if named is not None:
            raise ValueError(f"{p}: pose prior file not found" + ("" if path is not None else " ($MGT_POSE_PRIOR)"))
        return None
    try:
        anatomical_angles(body, np.zeros((len(body.bone_labels), 3)))
    except ValueError:
        return None
    return _load_asset(str(p))


__all__ = ["PRIOR_BONES", "PosePrior", "load_pose_prior", "prior_angles"]
