"""Perspective projection of mesh vertices and bilinear sampling of image features at them.

Conventions (OpenCV): camera space has x right, y down, z forward (points in front of the camera have
z > 0). The intrinsics ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` map a point to pixel coordinates
``u = (fx x + s y) / z + cx``, ``v = fy y / z + cy``, where ``u`` indexes columns (width) and ``v`` rows
(height), and pixel ``(row i, column j)`` has its centre at ``u = j, v = i``. So the pixel centres span
``[0, W-1] x [0, H-1]`` and bilinear sampling is exact there (``align_corners=True`` semantics).
"""

from __future__ import annotations

import torch
from torch import nn

from mesh_ops.checks import check_tensor
from mesh_ops.projection import pinhole

DEFAULT_MIN_DEPTH = 1e-6


def project(
    vertices: torch.Tensor, K: torch.Tensor, min_depth: float = DEFAULT_MIN_DEPTH
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pinhole projection of camera-space points.

    Args:
        vertices: (B, n, 3) camera-space points (x right, y down, z forward).
        K: (B, 3, 3) intrinsics (a single (3, 3) matrix is broadcast over the batch). The third row is
            taken to be (0, 0, 1) and is not read; a skew ``K[0, 1]`` is honoured.
        min_depth: points with ``z <= min_depth`` are divided by ``min_depth`` instead of ``z``, which
            keeps uv and its gradients finite; their uv is meaningless and :func:`sample_features`
            marks them invalid through ``depth``.

    Returns:
        uv: (B, n, 2) pixel coordinates ``(u, v)``, differentiable w.r.t. ``vertices`` and ``K``.
        depth: (B, n) the camera-space z of each point.
    """
    check_tensor(vertices, "vertices", ("B", "n", 3), floating=True)
    B = vertices.shape[0]
    if isinstance(K, torch.Tensor) and K.ndim == 2:
        check_tensor(K, "K", (3, 3))
        K = K.expand(B, 3, 3)
    check_tensor(K, "K", (B, 3, 3), finite=True)
    return pinhole(vertices, K.to(vertices.dtype), min_depth=float(min_depth))


def sample_features(
    features: torch.Tensor, uv: torch.Tensor, depth: torch.Tensor, min_depth: float = DEFAULT_MIN_DEPTH
) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinearly sample a feature map at pixel coordinates.

    Each value interpolates the 4 pixel centres around ``uv`` (exact at integer uv). A point is valid when
    ``depth > min_depth``, uv is finite and ``0 <= u <= W-1``, ``0 <= v <= H-1``; invalid points get zero
    values and contribute no gradient. Differentiable w.r.t. ``features`` and ``uv`` (hence the vertices);
    the uv gradient is the local finite difference of the feature map and is discontinuous where a
    coordinate crosses an integer. At the last row/column the interpolation cell is the one ending there.

    Args:
        features: (B, C, H, W) feature map.
        uv: (B, n, 2) pixel coordinates (u along W, v along H), e.g. from :func:`project`.
        depth: (B, n) camera-space depth of each point.
        min_depth: points at or closer than this depth are invalid (behind the camera).

    Returns:
        values: (B, n, C) sampled features (dtype of ``features``), zero where invalid.
        valid: (B, n) bool.
    """
    check_tensor(features, "features", ("B", "C", "H", "W"), floating=True)
    B, C, H, W = features.shape
    if H < 1 or W < 1:
        raise ValueError(f"features must have H, W >= 1, got shape {tuple(features.shape)}")
    check_tensor(uv, "uv", (B, "n", 2), floating=True)
    n = uv.shape[1]
    check_tensor(depth, "depth", (B, n))

    u, v = uv[..., 0], uv[..., 1]
    valid = (depth > min_depth) & torch.isfinite(uv).all(dim=-1) & (u >= 0) & (u <= W - 1) & (v >= 0) \
        & (v <= H - 1)
    # invalid points sample the origin with masked output, so no NaN/inf enters the arithmetic
    zero = torch.zeros((), dtype=uv.dtype, device=uv.device)
    u = torch.where(valid, u, zero)
    v = torch.where(valid, v, zero)
    # lower corner of the interpolation cell; clamped so that u = W-1 uses cell [W-2, W-1] (weight 1)
    u0 = u.detach().floor().long().clamp(0, max(W - 2, 0))
    v0 = v.detach().floor().long().clamp(0, max(H - 2, 0))
    u1 = (u0 + 1).clamp(max=W - 1)
    v1 = (v0 + 1).clamp(max=H - 1)
    wu = (u - u0.to(u.dtype)).to(features.dtype).unsqueeze(-1)  # (B, n, 1)
    wv = (v - v0.to(v.dtype)).to(features.dtype).unsqueeze(-1)

    flat = features.reshape(B, C, H * W).transpose(1, 2)  # (B, HW, C)
    b = torch.arange(B, device=features.device).unsqueeze(1)  # (B, 1)
    f00 = flat[b, v0 * W + u0]  # (B, n, C)
    f01 = flat[b, v0 * W + u1]
    f10 = flat[b, v1 * W + u0]
    f11 = flat[b, v1 * W + u1]
    top = f00 + wu * (f01 - f00)
    bottom = f10 + wu * (f11 - f10)
    values = top + wv * (bottom - top)
    values = torch.where(valid.unsqueeze(-1), values, torch.zeros((), dtype=values.dtype, device=values.device))
    return values, valid


def project_features(
    features: torch.Tensor, vertices: torch.Tensor, K: torch.Tensor, min_depth: float = DEFAULT_MIN_DEPTH
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`project` then :func:`sample_features`: (B, C, H, W), (B, n, 3), (B, 3, 3) -> (B, n, C), (B, n)."""
    check_tensor(features, "features", ("B", "C", "H", "W"))
    check_tensor(vertices, "vertices", (features.shape[0], "n", 3))
    uv, depth = project(vertices, K, min_depth)
    return sample_features(features, uv, depth, min_depth)


class ProjectionLayer(nn.Module):
    """Perspective projection layer (no weights): samples per-vertex features from an image feature map.

    ``forward(features (B, C, H, W), vertices (B, n, 3), K (B, 3, 3)) -> (values (B, n, C), valid (B, n))``;
    see :func:`project` and :func:`sample_features` for the conventions.
    """

    def __init__(self, min_depth: float = DEFAULT_MIN_DEPTH):
        super().__init__()
        self.min_depth = float(min_depth)

    def forward(
        self, features: torch.Tensor, vertices: torch.Tensor, K: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return project_features(features, vertices, K, self.min_depth)

    def extra_repr(self) -> str:
        return f"min_depth={self.min_depth}"


__all__ = ["DEFAULT_MIN_DEPTH", "ProjectionLayer", "project", "project_features", "sample_features"]
