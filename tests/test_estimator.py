"""Named estimator presets (``EstimatorErrorConfig.preset``); the error model itself is tested in test_poses.py."""

import dataclasses

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from mgt.body.base import BodyParams
from mgt.data import estimator as E
from mgt.data.generate import GenerateConfig, synthesize
from mgt.data.phenotypes import sample_phenotype
from mgt.data.poses import sample_global, sample_pose


@pytest.fixture(scope="module")
def truth(body):
    """50 random GT bodies of the generator's samplers (phenotype, pose, global orientation)."""
    rng = np.random.default_rng(3)
    ph, rots, glob = [], [], []
    for _ in range(50):
        ph.append(sample_phenotype(rng))
        rots.append(sample_pose(body, rng, phenotype=ph[-1])[0])
        glob.append(sample_global(rng))
    return BodyParams(*(torch.as_tensor(np.array(x), dtype=torch.float64) for x in (ph, rots, glob, np.zeros((50, 3)))))


def test_presets_are_valid_configs_and_default_is_the_dataclass_default(body):
    assert E.EstimatorErrorConfig.preset("default") == E.EstimatorErrorConfig()
    names = {f.name for f in dataclasses.fields(E.EstimatorErrorConfig)}
    for name, values in E.ESTIMATOR_PRESETS.items():
        assert set(values) <= names, name
        E.EstimatorErrorConfig.preset(name).validate(len(body.phenotype_labels))
    acc = E.EstimatorErrorConfig.preset("accurate")
    assert tuple(acc.depth_range) == (0.0, 0.03)
    assert acc.limb_sigma_deg < E.EstimatorErrorConfig().limb_sigma_deg
    assert acc.global_yaw_sigma_deg < E.EstimatorErrorConfig().global_yaw_sigma_deg


@pytest.mark.parametrize("bad", ["exact", "", None, 3])
def test_unknown_preset_names_the_known_ones(bad):
    with pytest.raises(ValueError, match="accurate"):
        E.EstimatorErrorConfig.preset(bad)


def _depth_and_angles(body, truth, cfg, seed):
    """(|relative depth error| (B,), mean bone-angle error (B,) in degrees) of one batch of estimates."""
    cam = np.array([0.0, -4.0, 0.9])
    est = E.estimator_error(body, truth, np.random.default_rng(seed), cfg, camera_center=cam)
    with torch.no_grad():
        centre = body.pose(truth).mean(dim=1).numpy()
    ray = centre - cam
    shift = est.translation.numpy() - truth.translation.numpy()
    depth = np.abs(np.einsum("ij,ij->i", shift, ray) / np.einsum("ij,ij->i", ray, ray))
    a = Rotation.from_rotvec(truth.bone_rotations.numpy().reshape(-1, 3))
    b = Rotation.from_rotvec(est.bone_rotations.numpy().reshape(-1, 3))
    ang = np.degrees((a.inv() * b).magnitude()).reshape(truth.batch_size, -1)
    return depth, ang.mean(1)


def test_accurate_preset_has_smaller_depth_and_angle_errors(body, truth):
    """Property over 50 draws: every accurate depth error is within its 3 % and under every default one."""
    d_def, a_def = _depth_and_angles(body, truth, E.EstimatorErrorConfig.preset("default"), 0)
    d_acc, a_acc = _depth_and_angles(body, truth, E.EstimatorErrorConfig.preset("accurate"), 0)
    assert (d_acc <= 0.03 + 1e-9).all() and (d_def >= 0.05 - 1e-9).all()
    assert d_acc.max() < d_def.min()
    assert d_acc.mean() < 0.3 * d_def.mean()
    assert a_acc.mean() < 0.7 * a_def.mean()
    # the same stream gives the same estimates (deterministic in the seed)
    again, _ = _depth_and_angles(body, truth, E.EstimatorErrorConfig.preset("accurate"), 0)
    np.testing.assert_array_equal(again, d_acc)


def test_accurate_preset_changes_only_the_estimate_of_a_sample(body):
    """Same seed: the same person, camera and image; only the body estimate (and what is derived from it) moves."""
    small = dict(width=48, height=48, supersample=1)
    a, ma = synthesize(body, GenerateConfig(**small), 3, "test", 1)
    b, mb = synthesize(body, GenerateConfig(**small, estimator=E.EstimatorErrorConfig.preset("accurate")), 3, "test", 1)
    c, _ = synthesize(body, GenerateConfig(**small, estimator=E.EstimatorErrorConfig.preset("accurate")), 3, "test", 1)
    assert ma == mb
    for k in a:
        np.testing.assert_array_equal(b[k], c[k], err_msg=k)  # deterministic
        if k.startswith("est_") or k.startswith("dr_"):
            continue
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert not np.array_equal(a["est_body_vertices"], b["est_body_vertices"])
    err = [np.abs(s["est_body_vertices"] - s["gt_body_vertices"]).mean() for s in (a, b)]
    assert err[1] < err[0]
