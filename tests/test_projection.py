"""Perspective projection and bilinear feature sampling."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from mgt.nn.projection import ProjectionLayer, project, project_features, sample_features


def _K(fx=100.0, fy=120.0, cx=32.0, cy=24.0, dtype=torch.float64):
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=dtype)


def _ramp(H, W, dtype=torch.float64):
    """(1, 2, H, W): channel 0 = u + 10 v, channel 1 = 2 u - 3 v (u = column, v = row)."""
    v, u = torch.meshgrid(torch.arange(H, dtype=dtype), torch.arange(W, dtype=dtype), indexing="ij")
    return torch.stack([u + 10 * v, 2 * u - 3 * v])[None]


def test_project_hand_computed():
    verts = torch.tensor([[[0.0, 0.0, 2.0], [1.0, 0.5, 2.0], [-0.2, 0.3, 1.5], [0.4, -0.6, 4.0]]], dtype=torch.float64)
    uv, depth = project(verts, _K()[None])
    expected = torch.tensor(
        [[
            [32.0, 24.0],  # on the optical axis: the principal point
            [100 * 0.5 + 32, 120 * 0.25 + 24],  # (82, 54)
            [100 * (-0.2 / 1.5) + 32, 120 * (0.3 / 1.5) + 24],  # (18.666..., 48)
            [100 * 0.1 + 32, 120 * (-0.15) + 24],  # (42, 6)
        ]],
        dtype=torch.float64,
    )
    torch.testing.assert_close(uv, expected)
    torch.testing.assert_close(depth, torch.tensor([[2.0, 2.0, 1.5, 4.0]], dtype=torch.float64))
    # an unbatched K broadcasts over the batch
    uv2, _ = project(verts, _K())
    torch.testing.assert_close(uv2, expected)


def test_project_skew_and_per_batch_K():
    K = torch.stack([_K(), _K(fx=50.0, fy=60.0, cx=10.0, cy=5.0)])
    K[0, 0, 1] = 4.0
    verts = torch.tensor([[[1.0, 2.0, 4.0]], [[1.0, 2.0, 4.0]]], dtype=torch.float64)
    uv, _ = project(verts, K)
    torch.testing.assert_close(uv[0, 0], torch.tensor([100 * 0.25 + 4 * 0.5 + 32, 120 * 0.5 + 24], dtype=torch.float64))
    torch.testing.assert_close(uv[1, 0], torch.tensor([50 * 0.25 + 10, 60 * 0.5 + 5], dtype=torch.float64))


def test_bilinear_ramp_is_exact():
    H, W = 6, 7
    feats = _ramp(H, W)
    uv = torch.tensor([[[1.25, 2.5], [0.0, 0.0], [6.0, 5.0], [3.0, 4.75], [5.5, 0.1], [6.0, 2.3]]], dtype=torch.float64)
    values, valid = sample_features(feats, uv, torch.ones(1, uv.shape[1], dtype=torch.float64))
    assert valid.all()
    u, v = uv[0, :, 0], uv[0, :, 1]
    torch.testing.assert_close(values[0], torch.stack([u + 10 * v, 2 * u - 3 * v], dim=-1))
    assert values[0, 0, 0].item() == pytest.approx(1.25 + 25.0)


def test_bilinear_2x2_hand_computed():
    feats = torch.tensor([[[[1.0, 2.0], [3.0, 5.0]]]], dtype=torch.float64)  # rows v=0, v=1; columns u=0, u=1
    uv = torch.tensor([[[0.25, 0.75], [1.0, 1.0], [0.5, 0.0]]], dtype=torch.float64)
    values, valid = sample_features(feats, uv, torch.ones(1, 3, dtype=torch.float64))
    assert valid.all()
    # (0.25, 0.75): top row 1 + 0.25 * (2 - 1) = 1.25, bottom row 3 + 0.25 * (5 - 3) = 3.5,
    # then 1.25 + 0.75 * (3.5 - 1.25) = 2.9375
    torch.testing.assert_close(values[0, :, 0], torch.tensor([2.9375, 5.0, 1.5], dtype=torch.float64))


def test_matches_grid_sample_align_corners():
    torch.manual_seed(0)
    B, C, H, W, n = 2, 3, 9, 13, 40
    feats = torch.randn(B, C, H, W, dtype=torch.float64)
    uv = torch.rand(B, n, 2, dtype=torch.float64) * torch.tensor([W - 1, H - 1], dtype=torch.float64)
    values, valid = sample_features(feats, uv, torch.ones(B, n, dtype=torch.float64))
    assert valid.all()
    grid = torch.stack([2 * uv[..., 0] / (W - 1) - 1, 2 * uv[..., 1] / (H - 1) - 1], dim=-1)[:, :, None]
    ref = F.grid_sample(feats, grid, mode="bilinear", align_corners=True)[..., 0].transpose(1, 2)
    torch.testing.assert_close(values, ref)


def test_invalid_points_get_zeros_and_no_gradient():
    H, W = 5, 8
    feats = (_ramp(H, W) + 1.0).requires_grad_(True)
    uv = torch.tensor(
        [[
            [2.5, 1.5],  # valid
            [2.5, 1.5],  # behind the camera
            [2.5, 1.5],  # on the camera plane
            [-0.01, 2.0],  # left of the image
            [W - 1 + 0.01, 2.0],  # right of the image
            [3.0, -0.5],  # above
            [3.0, H - 1 + 1e-3],  # below
            [float("nan"), 1.0],
            [float("inf"), 1.0],
            [W - 1.0, H - 1.0],  # the last pixel centre is inside
        ]],
        dtype=torch.float64,
        requires_grad=True,
    )
    depth = torch.tensor([[1.0, -1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0]], dtype=torch.float64)
    values, valid = sample_features(feats, uv, depth)
    assert valid.dtype == torch.bool
    assert valid.tolist() == [[True] + [False] * 8 + [True]]
    assert (values[0, 1:9] == 0).all()
    assert (values[0, 0] != 0).all() and (values[0, 9] != 0).all()
    values.sum().backward()
    assert torch.isfinite(uv.grad).all() and (uv.grad[0, 1:9] == 0).all()
    assert torch.isfinite(feats.grad).all()


def test_projection_of_points_behind_camera_and_outside():
    feats = _ramp(48, 64)
    verts = torch.tensor(
        [[[0.0, 0.0, 2.0], [0.0, 0.0, -2.0], [0.0, 0.0, 0.0], [10.0, 0.0, 1.0], [0.0, -5.0, 1.0]]], dtype=torch.float64
    )
    values, valid = ProjectionLayer()(feats, verts, _K()[None])
    assert valid.tolist() == [[True, False, False, False, False]]
    torch.testing.assert_close(values[0, 0], torch.tensor([32.0 + 240.0, 64.0 - 72.0], dtype=torch.float64))
    assert (values[0, 1:] == 0).all()


def _verts_from_uv(uv, z, K):
    x = (uv[..., 0] - K[0, 2]) * z / K[0, 0]
    y = (uv[..., 1] - K[1, 2]) * z / K[1, 1]
    return torch.stack([x, y, z], dim=-1)


def test_gradcheck_features_and_vertices():
    torch.manual_seed(0)
    B, C, H, W, n = 2, 2, 6, 7, 5
    K = _K(fx=20.0, fy=25.0, cx=3.0, cy=2.5)
    # uv at integer + [0.2, 0.8] so that finite-difference steps do not cross pixel boundaries
    base = torch.stack([torch.randint(0, W - 1, (B, n)), torch.randint(0, H - 1, (B, n))], dim=-1).double()
    uv = base + 0.2 + 0.6 * torch.rand(B, n, 2, dtype=torch.float64)
    z = 1.0 + torch.rand(B, n, dtype=torch.float64)
    verts = _verts_from_uv(uv, z, K).requires_grad_(True)
    feats = torch.randn(B, C, H, W, dtype=torch.float64, requires_grad=True)
    Kb = K.expand(B, 3, 3).clone().requires_grad_(True)
    _, valid = project_features(feats, verts, Kb)
    assert valid.all()
    assert torch.autograd.gradcheck(lambda f, v, k: project_features(f, v, k)[0], (feats, verts, Kb))
    uvd = uv.clone().requires_grad_(True)
    depth = z.clone()
    assert torch.autograd.gradcheck(lambda f, q: sample_features(f, q, depth)[0], (feats, uvd))


def test_vertex_gradient_follows_the_feature_slope():
    feats = _ramp(48, 64)
    K = _K()
    verts = torch.tensor([[[0.1, 0.05, 2.0]]], dtype=torch.float64, requires_grad=True)
    values, _ = project_features(feats, verts, K[None])
    values[0, 0, 0].backward()  # d(u + 10 v) = fx / z dx + 10 fy / z dy - (fx x + 10 fy y) / z^2 dz
    x, y, z = 0.1, 0.05, 2.0
    expected = torch.tensor([100 / z, 10 * 120 / z, -(100 * x + 10 * 120 * y) / z**2], dtype=torch.float64)
    torch.testing.assert_close(verts.grad[0, 0], expected)


def test_batch_consistency():
    torch.manual_seed(1)
    B, C, H, W, n = 3, 4, 10, 12, 30
    feats = torch.randn(B, C, H, W)
    K = torch.stack([_K(fx=10.0 + i, fy=11.0, cx=5.5, cy=4.5, dtype=torch.float32) for i in range(B)])
    verts = torch.randn(B, n, 3) * torch.tensor([1.0, 1.0, 0.5]) + torch.tensor([0.0, 0.0, 1.5])
    layer = ProjectionLayer()
    values, valid = layer(feats, verts, K)
    assert values.shape == (B, n, C) and valid.shape == (B, n)
    assert 0 < valid.sum() < B * n  # both kinds of points are exercised
    for i in range(B):
        v_i, ok_i = layer(feats[i : i + 1], verts[i : i + 1], K[i : i + 1])
        torch.testing.assert_close(values[i : i + 1], v_i)
        assert torch.equal(valid[i : i + 1], ok_i)


def test_input_checks():
    feats = torch.zeros(2, 3, 8, 8)
    verts = torch.ones(2, 5, 3)
    K = _K(dtype=torch.float32).expand(2, 3, 3).clone()
    with pytest.raises(ValueError, match="vertices"):
        project(torch.ones(2, 5, 2), K)
    with pytest.raises(ValueError, match="K"):
        project(verts, K[:1])
    with pytest.raises(ValueError, match="K"):
        project(verts, torch.zeros(2, 3, 4))
    bad = K.clone()
    bad[1, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="K"):
        project(verts, bad)
    bad[1, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="K"):
        ProjectionLayer()(feats, verts, bad)
    uv = torch.zeros(2, 5, 2)
    depth = torch.ones(2, 5)
    with pytest.raises(ValueError, match="features"):
        sample_features(torch.zeros(3, 8, 8), uv, depth)
    with pytest.raises(ValueError, match="uv"):
        sample_features(feats, torch.zeros(1, 5, 2), depth)
    with pytest.raises(ValueError, match="uv"):
        sample_features(feats, torch.zeros(2, 5, 3), depth)
    with pytest.raises(ValueError, match="depth"):
        sample_features(feats, uv, torch.ones(2, 4))
    with pytest.raises(ValueError, match="vertices"):
        ProjectionLayer()(feats, torch.ones(3, 5, 3), K)
