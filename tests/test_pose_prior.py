"""The pose prior: the mixture's density against a brute-force reference, its gradient, the fit of a known mixture,
the shipped file, and its place in the body fit."""

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from mgt.body.pose_prior import PRIOR_BONES, PosePrior, load_pose_prior, prior_angles


def _random_mixture(rng, k=3, d=6):
    w = rng.uniform(0.2, 1.0, k)
    w /= w.sum()
    mu = rng.normal(0, 1, (k, d))
    covs = []
    for _ in range(k):
        a = rng.normal(0, 0.5, (d, d))
        covs.append(a @ a.T + 0.3 * np.eye(d))
    # scikit-learn's factor convention: precision = U U^T, U upper triangular (U = inv(chol(cov))^T)
    chol = np.stack([np.linalg.inv(np.linalg.cholesky(c)).T for c in covs])
    return w, mu, np.stack(covs), chol


def test_nll_matches_a_brute_force_mixture_density():
    rng = np.random.default_rng(0)
    w, mu, covs, chol = _random_mixture(rng)
    prior = PosePrior(w, mu, chol, bones=("a", "b"))
    x = rng.normal(0, 1.5, (7, 6))
    dens = sum(wk * multivariate_normal(m, c).pdf(x) for wk, m, c in zip(w, mu, covs, strict=True))
    # the prior drops the common -D/2 log(2 pi) and subtracts its largest component peak (log w_k + log det U_k)
    peak = max(np.log(wk) + np.log(np.diag(u)).sum() for wk, u in zip(w, chol, strict=True))
    want = -(np.log(dens) + 3 * np.log(2 * np.pi)) + peak
    np.testing.assert_allclose(prior.nll_numpy(x), want, rtol=1e-9, atol=1e-9)
    # at the heaviest component's mean of a well-separated mixture the shifted value is near 0
    far = PosePrior(w, mu * 100, chol, bones=("a", "b"))
    k = int(np.argmax([np.log(wk) + np.log(np.diag(u)).sum() for wk, u in zip(w, chol, strict=True)]))
    assert abs(far.nll_numpy(mu[k:k + 1] * 100)[0]) < 1e-9


def test_nll_gradcheck():
    rng = np.random.default_rng(1)
    w, mu, _, chol = _random_mixture(rng)
    prior = PosePrior(w, mu, chol, bones=("a", "b"))
    x = torch.tensor(rng.normal(0, 1, (3, 6)), dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(prior.nll, (x,))


def test_bad_shapes_are_refused():
    rng = np.random.default_rng(2)
    w, mu, _, chol = _random_mixture(rng)
    with pytest.raises(ValueError, match="inconsistent shapes"):
        PosePrior(w, mu, chol, bones=("a",))
    with pytest.raises(ValueError, match="non-positive"):
        PosePrior(-w, mu, chol, bones=("a", "b"))
    with pytest.raises(ValueError, match="expected"):
        PosePrior(w, mu, chol, bones=("a", "b")).nll(torch.zeros(2, 5))


def test_fit_recovers_a_known_mixture():
    pytest.importorskip("sklearn")
    from mgt.data.pose_prior import fit_pose_prior

    rng = np.random.default_rng(3)
    centres = np.array([[1.0, 0.0, 0.5], [-1.0, 0.5, -0.5]])
    x = np.concatenate([c + 0.05 * rng.standard_normal((600, 3)) for c in centres])
    fit = fit_pose_prior(x, components=2, seed=0, reg_covar_deg=0.1)
    got = fit["means"][np.argsort(fit["means"][:, 0])[::-1]]
    np.testing.assert_allclose(got, centres, atol=0.01)
    np.testing.assert_allclose(fit["weights"], [0.5, 0.5], atol=0.01)
    with pytest.raises(ValueError, match="angles"):
        fit_pose_prior(x[:3], components=2, seed=0)


def test_the_shipped_prior_prefers_sampled_poses(body):
    from mgt.body.skeleton import joint_limits
    from mgt.data.poses import sample_pose

    prior = load_pose_prior(body)
    assert prior is not None and prior.bones == PRIOR_BONES and prior.dim == 3 * len(PRIOR_BONES)
    rng = np.random.default_rng(123)  # not the build's seed
    sampled = np.stack([sample_pose(body, rng)[0] for _ in range(12)])
    lo, hi = joint_limits(body)
    from mgt.body.skeleton import _skeleton

    # poses drawn uniformly inside the joint limits: plausible joint by joint, implausible as a whole
    uniform = _skeleton(body).to_local(rng.uniform(lo, hi, (12,) + lo.shape))
    nll_s = prior.nll_numpy(prior_angles(body, sampled))
    nll_u = prior.nll_numpy(prior_angles(body, uniform))
    assert np.isfinite(nll_s).all() and nll_s.max() < nll_u.min()
    rest = prior.nll_numpy(prior_angles(body, np.zeros((1, len(body.bone_labels), 3))))[0]
    assert rest < np.median(nll_u)


def test_no_prior_without_the_bones():
    class NoBones:
        bone_labels = ("root", "pelvis")

    assert load_pose_prior(NoBones()) is None


def test_a_broken_prior_file_is_a_clear_error(tmp_path, body):
    bad = tmp_path / "prior.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="prior.npz: not a readable pose prior"):
        load_pose_prior(body, bad)


def test_the_fit_reports_the_prior_and_it_takes_the_pose_closer_in_3d(body):
    """Keypoints plus noisy 3D evidence (the GT joints with 4 cm noise, as a detector's world landmarks): the prior,
    fitted to the sampler the poses come from, takes the fit closer to the truth (PA-MPJPE) on most samples and on
    average. With 2D keypoints alone it did not reliably pick the right depth mode, so there it is off by default."""
    from mgt.data.generate import GenerateConfig, synthesize
    from mgt.evaluation.fit_benchmark import body_errors, synthetic_keypoints
    from mgt.fitting.fit import FitConfig, body_keypoints, fit_body

    cfg = GenerateConfig(width=128, height=128, supersample=1)
    off, on = FitConfig(w_pose_prior=0.0), FitConfig()
    assert on.w_pose_prior > 0
    wins, errs = [], []
    for i in range(6):
        arrays, _ = synthesize(body, cfg, 7, "test", i)
        rng = np.random.default_rng([7, i])
        kp, camera, gt = synthetic_keypoints(body, arrays, rng, noise_px=1.5)
        with torch.no_grad():
            k = body_keypoints(body, gt)[0].numpy() @ camera.R.T + camera.t
        world = k - k[11:13].mean(0) + rng.normal(0.0, 0.04, k.shape)
        p_off, _ = fit_body(kp, camera, body, world=world, cfg=off)
        p_on, info = fit_body(kp, camera, body, world=world, cfg=on)
        assert "pose_prior" in info["loss_terms"] and np.isfinite(info["loss_terms"]["pose_prior"])
        e_off, e_on = body_errors(body, p_off, gt)["pa_mpjpe_cm"], body_errors(body, p_on, gt)["pa_mpjpe_cm"]
        wins.append(e_on < e_off)
        errs.append((e_off, e_on))
    assert sum(wins) >= 4, errs
    assert np.mean([e[1] for e in errs]) < np.mean([e[0] for e in errs]), errs
    # from 2D keypoints alone the prior is off by default (w_pose_prior_2d = 0), on when asked
    _, info = fit_body(kp, camera, body)
    assert "pose_prior" not in info["loss_terms"]
    _, info = fit_body(kp, camera, body, cfg=FitConfig(w_pose_prior_2d=0.1))
    assert info["loss_terms"]["pose_prior"] >= 0
