"""mesh_ops.alignment: exact recovery, reflections excluded, scipy's align_vectors, similarity scale, checks."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mesh_ops.alignment import align_points, rigid_transform


def _points(rng, n=30):
    return rng.normal(size=(n, 3)) * [1.0, 2.0, 0.5]


def _rotation(seed):
    return Rotation.random(random_state=seed).as_matrix()


@pytest.mark.parametrize("seed", range(5))
def test_recovers_rigid_transform_exactly(rng, seed):
    src = _points(rng)
    R0, t0 = _rotation(seed), rng.normal(size=3)
    R, t, s = rigid_transform(src, src @ R0.T + t0)
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(t, t0, atol=1e-12)
    assert s == 1.0
    np.testing.assert_allclose(align_points(src, src @ R0.T + t0), src @ R0.T + t0, atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_recovers_similarity_transform_exactly(rng, seed):
    src = _points(rng)
    R0, t0, s0 = _rotation(seed), rng.normal(size=3), float(rng.uniform(0.2, 5.0))
    dst = s0 * src @ R0.T + t0
    R, t, s = rigid_transform(src, dst, scale=True)
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(t, t0, atol=1e-11)
    assert s == pytest.approx(s0, rel=1e-12)
    np.testing.assert_allclose(align_points(src, dst, scale=True), dst, atol=1e-11)
    # without scale: the rotation is still the right one (the scale does not change the best rotation)
    np.testing.assert_allclose(rigid_transform(src, dst)[0], R0, atol=1e-12)


def test_reflection_gives_proper_rotation(rng):
    src = _points(rng)
    mirror = np.diag([1.0, 1.0, -1.0])
    R, t, _ = rigid_transform(src, src @ mirror.T)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    # it is the best proper rotation: no random rotation (with its best translation) does better
    err = np.sum((src @ R.T + t - src @ mirror.T) ** 2)
    dst = src @ mirror.T
    for k in range(200):
        Q = _rotation(100 + k)
        tq = dst.mean(0) - Q @ src.mean(0)
        assert err <= np.sum((src @ Q.T + tq - dst) ** 2) + 1e-9
    # planar points mirrored across their plane: the rotation is the identity (the flip is free for them)
    flat = src * [1.0, 1.0, 0.0]
    R, _, _ = rigid_transform(flat, flat @ mirror.T)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)


def test_matches_scipy_align_vectors_on_centred_points(rng):
    src = _points(rng, 50)
    dst = src @ _rotation(7).T + rng.normal(size=3) + 0.05 * rng.normal(size=src.shape)  # noisy
    R, t, _ = rigid_transform(src, dst)
    a, b = src - src.mean(0), dst - dst.mean(0)
    ref, _ = Rotation.align_vectors(b, a)  # the rotation C minimising sum |b_i - C a_i|^2
    np.testing.assert_allclose(R, ref.as_matrix(), atol=1e-10)
    np.testing.assert_allclose(t, dst.mean(0) - R @ src.mean(0), atol=1e-12)


def test_accepts_lists_and_float32(rng):
    src = _points(rng, 10)
    dst = src @ _rotation(3).T
    R, _, _ = rigid_transform(src.astype(np.float32).tolist(), dst.astype(np.float32))
    assert R.dtype == np.float64
    np.testing.assert_allclose(R, _rotation(3), atol=1e-5)


def test_input_checks(rng):
    src = _points(rng, 5)
    with pytest.raises(ValueError, match="src: expected shape"):
        rigid_transform(src[:, :2], src)
    with pytest.raises(ValueError, match="dst: expected 5 vertices"):
        rigid_transform(src, src[:4])
    bad = src.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match="dst: contains NaN"):
        rigid_transform(src, bad)
    with pytest.raises(ValueError, match="src: expected at least one point"):
        rigid_transform(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="src"):
        align_points("abc", src)
