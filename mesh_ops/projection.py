"""Pinhole projection (OpenCV convention): the one implementation, for numpy arrays and torch tensors alike.

Camera space: x right, y down, z forward; ``x_cam = x_world @ R.T + t``; pixel centres at integer (u, v);
``u = fx * x/z + skew * y/z + cx``, ``v = fy * y/z + cy`` (K's third row is taken to be (0, 0, 1) and
``K[1, 0]`` to be 0; neither is read).

These are the bare formulas, for hot loops: they do not validate their input. The public entry points that
use them (``mgt.render.camera.Camera``, ``mgt.nn.projection.project``) check shapes and values first.
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch


def world_to_camera(points, R, t):
    """(..., N, 3) world points -> camera space with rotation R (3, 3) and translation t (3,) (numpy or torch)."""
    return points @ R.T + t


def pinhole(points_cam, K, min_depth: float | None = None):
    """Pixel coordinates of camera-space points.

    Args:
        points_cam: (..., N, 3) numpy array or tensor.
        K: (3, 3) intrinsics, or (B, 3, 3) for a (B, N, 3) batch; same kind as ``points_cam``.
        min_depth: divide by ``max(z, min_depth)`` (keeps uv and its gradients finite for points behind the
            camera, whose uv is then meaningless); None divides by z itself: uv is inf or nan at z == 0
            (numpy raises no warning) and meaningless at z < 0.
    Returns:
        uv (..., N, 2) pixel coordinates (u = column, v = row), depth (..., N) camera-space z.
    """
    depth = points_cam[..., 2]
    if isinstance(points_cam, torch.Tensor):
        z = depth.clamp(min=min_depth) if min_depth is not None else depth
        stack, quiet = torch.stack, contextlib.nullcontext()
    else:
        z = np.maximum(depth, min_depth) if min_depth is not None else depth
        stack, quiet = np.stack, np.errstate(divide="ignore", invalid="ignore", over="ignore")
    if K.ndim == 3:  # (B, 3, 3) against (B, N)
        k = [[K[:, r, c, None] for c in range(3)] for r in range(2)]
    else:
        k = [[K[r, c] for c in range(3)] for r in range(2)]
    with quiet:
        xn, yn = points_cam[..., 0] / z, points_cam[..., 1] / z  # normalised image-plane coordinates
        u = k[0][0] * xn + k[0][1] * yn + k[0][2]
        v = k[1][1] * yn + k[1][2]
    return stack([u, v], -1), depth


def project(points, K, R, t, min_depth: float | None = None):
    """World points (..., N, 3) -> (uv (..., N, 2), depth (..., N)) through camera (K, R, t)."""
    return pinhole(world_to_camera(points, R, t), K, min_depth=min_depth)
