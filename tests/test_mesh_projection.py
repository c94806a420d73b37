"""mesh_ops.projection: hand-computed pixels, numpy == torch, OpenCV, min_depth, batched K, the callers."""

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from mesh_ops.projection import pinhole, project, world_to_camera

K_SKEW = np.array([[500.0, 3.0, 320.0], [0.0, 480.0, 240.0], [0.0, 0.0, 1.0]])
K_PLAIN = np.array([[500.0, 0.0, 319.5], [0.0, 520.0, 239.5], [0.0, 0.0, 1.0]])


def _scene(rng, n=40):
    """World points in front of a random camera: (points (n, 3), R (3, 3), t (3,))."""
    R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    cam = rng.uniform(-1, 1, size=(n, 3)) + [0.0, 0.0, 4.0]  # camera space, z in [3, 5]
    t = rng.normal(size=3)
    return (cam - t) @ R, R, t  # world = R^T (cam - t)


def test_hand_computed_pixels():
    pts = np.array([[0.0, 0.0, 2.0], [1.0, 0.0, 2.0], [0.0, 1.0, 4.0], [2.0, -2.0, 1.0]])
    uv, depth = pinhole(pts, K_SKEW)
    want = np.array([[320.0, 240.0], [570.0, 240.0], [320.75, 360.0], [1320.0 - 6.0, 240.0 - 960.0]])
    np.testing.assert_allclose(uv, want, atol=1e-12)
    np.testing.assert_array_equal(depth, pts[:, 2])


def test_world_to_camera_and_project(rng):
    world, R, t = _scene(rng)
    cam = world_to_camera(world, R, t)
    np.testing.assert_allclose(cam, world @ R.T + t, atol=0)
    uv, depth = project(world, K_SKEW, R, t)
    uv2, depth2 = pinhole(cam, K_SKEW)
    np.testing.assert_array_equal(uv, uv2)
    np.testing.assert_array_equal(depth, depth2)
    # the image of a point lies on its ray: K^-1 [u, v, 1] * z is the camera-space point
    homog = np.concatenate([uv, np.ones((len(uv), 1))], axis=1)
    np.testing.assert_allclose(homog @ np.linalg.inv(K_SKEW).T * depth[:, None], cam, atol=1e-12)


def test_numpy_matches_torch(rng):
    world, R, t = _scene(rng)
    uv, depth = project(world, K_SKEW, R, t)
    uv_t, depth_t = project(*(torch.from_numpy(a) for a in (world, K_SKEW, R, t)))
    assert isinstance(uv_t, torch.Tensor) and uv_t.dtype == torch.float64
    np.testing.assert_allclose(uv_t.numpy(), uv, rtol=1e-15, atol=1e-12)
    np.testing.assert_allclose(depth_t.numpy(), depth, atol=1e-15)
    with_min = pinhole(torch.from_numpy(world_to_camera(world, R, t)), torch.from_numpy(K_SKEW), min_depth=0.5)
    np.testing.assert_allclose(with_min[0].numpy(), uv, atol=1e-12)  # all points lie beyond min_depth


def test_matches_opencv_project_points(rng):
    world, R, t = _scene(rng)
    uv, _ = project(world, K_PLAIN, R, t)
    rvec, _ = cv2.Rodrigues(R)
    ref, _ = cv2.projectPoints(world, rvec, t, K_PLAIN, None)
    np.testing.assert_allclose(uv, ref[:, 0], atol=1e-9)


def test_min_depth_clamps():
    pts = np.array([[1.0, 2.0, -1.0], [1.0, 2.0, 0.0], [1.0, 2.0, 0.05], [1.0, 2.0, 3.0]])
    uv, depth = pinhole(pts, K_PLAIN, min_depth=0.1)
    np.testing.assert_array_equal(depth, pts[:, 2])  # the depth is never clamped
    clamped = pinhole(pts * [1.0, 1.0, 0.0] + [0.0, 0.0, 0.1], K_PLAIN)[0]
    np.testing.assert_allclose(uv[:3], clamped[:3], atol=1e-12)  # divided by min_depth instead of z
    np.testing.assert_allclose(uv[3], pinhole(pts[3:], K_PLAIN)[0][0], atol=1e-12)  # beyond: unchanged
    # without min_depth numpy divides by z itself: not finite at z = 0 (nan where 0 * inf), and no warning
    with np.errstate(all="raise"):
        raw, _ = pinhole(pts, K_PLAIN)
    assert not np.isfinite(raw[1]).any() and np.isfinite(raw[[0, 2, 3]]).all()
    # torch: the clamp keeps values and gradients finite behind the camera
    x = torch.from_numpy(pts).requires_grad_(True)
    uv_t, _ = pinhole(x, torch.from_numpy(K_PLAIN), min_depth=0.1)
    np.testing.assert_allclose(uv_t.detach().numpy(), uv, atol=1e-12)
    uv_t.sum().backward()
    assert torch.isfinite(x.grad).all()
    assert not x.grad[:2, 2].any()  # the clamped depths get no gradient


def test_batched_K(rng):
    B, n = 3, 7
    pts = rng.uniform(-1, 1, size=(B, n, 3)) + [0.0, 0.0, 3.0]
    Ks = np.stack([K_SKEW, K_PLAIN, 2.0 * K_PLAIN * [[1], [1], [0.5]]])  # (B, 3, 3), third row (0, 0, 1)
    for kind in (np.asarray, torch.from_numpy):
        uv, depth = pinhole(kind(pts), kind(Ks))
        assert tuple(uv.shape) == (B, n, 2) and tuple(depth.shape) == (B, n)
        for b in range(B):
            uv_b, depth_b = pinhole(kind(pts[b]), kind(Ks[b]))
            np.testing.assert_allclose(np.asarray(uv[b]), np.asarray(uv_b), atol=1e-12)
            np.testing.assert_array_equal(np.asarray(depth[b]), np.asarray(depth_b))
    # one K for a batch of point sets broadcasts
    np.testing.assert_allclose(pinhole(pts, K_SKEW)[0], pinhole(pts, np.stack([K_SKEW] * B))[0], atol=0)


def test_gradcheck_float64(rng):
    pts = torch.from_numpy(rng.uniform(-1, 1, size=(2, 5, 3)) + [0.0, 0.0, 3.0]).requires_grad_(True)
    K = torch.from_numpy(np.stack([K_SKEW, K_PLAIN]) / 100.0).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p, k: pinhole(p, k, min_depth=1e-3)[0], (pts, K))


def test_callers_use_it(rng):
    """``Camera.project`` and ``mgt.nn.projection.project`` give exactly these pixels."""
    from mgt.nn.projection import project as nn_project
    from mgt.render.camera import Camera

    world, R, t = _scene(rng)
    cam = Camera(K=K_SKEW, R=R, t=t, width=640, height=480)
    uv, depth = cam.project(world)
    ref_uv, ref_depth = project(world, K_SKEW, R, t)
    np.testing.assert_array_equal(uv, ref_uv)
    np.testing.assert_array_equal(depth, ref_depth)
    pc = torch.from_numpy(world_to_camera(world, R, t))[None]
    uv_nn, depth_nn = nn_project(pc, torch.from_numpy(K_SKEW))
    np.testing.assert_allclose(uv_nn[0].numpy(), ref_uv, atol=1e-12)
    np.testing.assert_array_equal(depth_nn[0].numpy(), ref_depth)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_torch_dtype_is_kept(dtype):
    uv, depth = pinhole(torch.ones(4, 3, dtype=dtype), torch.from_numpy(K_PLAIN).to(dtype))
    assert uv.dtype == depth.dtype == dtype
