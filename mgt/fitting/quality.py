"""Quality figures of a mesh stage's output against its input, in the same template topology: what the "never
worse" checks of the fits (habit 9) and the report's verdict read.

All functions are pure, on arrays: ``vertices`` (n, 3) float world positions, ``faces`` (m, 3) int.

* ``edge_stretch``: per-edge length ratio output / input;
* ``stretched_face_share``: the share of faces with an edge stretched more than ``ratio`` times (a torn flap);
* ``depth_and_scale``: how far along the camera ray the output's centroid moved (metres and relative to the
  input's depth), and how much its size changed (the ratio of RMS distances to the centroid).
"""

from __future__ import annotations

import functools

import numpy as np


def mesh_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(E, 2) unique undirected edges of ``faces`` and (m, 3) the edge index of each face side (read-only arrays,
    computed once per distinct ``faces``: every video frame asks for the same template's)."""
    f = np.ascontiguousarray(faces, dtype=np.int64)
    return _edges_cached(f.shape, f.tobytes())


@functools.lru_cache(maxsize=8)
def _edges_cached(shape: tuple, data: bytes) -> tuple[np.ndarray, np.ndarray]:
    f = np.frombuffer(data, dtype=np.int64).reshape(shape)
    sides = np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2)  # (3m, 2)
    edges, inverse = np.unique(np.sort(sides, axis=1), axis=0, return_inverse=True)
    face_edges = inverse.reshape(-1, 3)
    edges.setflags(write=False)
    face_edges.setflags(write=False)
    return edges, face_edges


def edge_stretch(reference: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-edge length ratio ``|e(vertices)| / |e(reference)|``.

    Returns:
        ((E,) float64 ratios (inf where the reference edge has zero length and the new one not; 1 where both are
        zero), (m, 3) int64 the edge index of each face's sides).
    """
    ref = np.asarray(reference, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    if ref.shape != v.shape or ref.ndim != 2 or ref.shape[1] != 3:
        raise ValueError(f"reference / vertices: expected two (n, 3) arrays of one shape, got {ref.shape}, {v.shape}")
    edges, face_edges = mesh_edges(faces)
    a = np.linalg.norm(ref[edges[:, 0]] - ref[edges[:, 1]], axis=1)
    b = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(a > 0, b / np.where(a > 0, a, 1.0), np.where(b > 0, np.inf, 1.0))
    return ratio, face_edges


def stretched_face_share(reference: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                         ratio: float = 3.0) -> float:
    """The share in [0, 1] of faces with at least one edge longer than ``ratio`` times its reference length."""
    stretch, face_edges = edge_stretch(reference, vertices, faces)
    return float((stretch[face_edges] > ratio).any(axis=1).mean()) if len(face_edges) else 0.0


def depth_and_scale(reference: np.ndarray, vertices: np.ndarray, camera_center: np.ndarray) -> dict:
    """How the output moved along the camera ray and changed size, relative to the reference.

    Args:
        reference / vertices: (n, 3) world positions; camera_center: (3,) the camera's centre in world coordinates.
    Returns:
        {"depth_change_m": signed change of the centroid's distance from the camera (negative: nearer),
        "depth_change_rel": that over the reference centroid's distance, "scale": RMS distance to the centroid,
        output over reference}.
    """
    ref = np.asarray(reference, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    c = np.asarray(camera_center, dtype=np.float64).reshape(3)
    c_ref, c_new = ref.mean(0), v.mean(0)
    d_ref = float(np.linalg.norm(c_ref - c))
    d_new = float(np.linalg.norm(c_new - c))
    rms_ref = float(np.sqrt(((ref - c_ref) ** 2).sum(1).mean()))
    rms_new = float(np.sqrt(((v - c_new) ** 2).sum(1).mean()))
    return {"depth_change_m": d_new - d_ref, "depth_change_rel": (d_new - d_ref) / max(d_ref, 1e-9),
            "scale": rms_new / max(rms_ref, 1e-12)}


__all__ = ["depth_and_scale", "edge_stretch", "mesh_edges", "stretched_face_share"]
