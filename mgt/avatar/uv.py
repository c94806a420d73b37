"""Texture coordinates of the template from the body model's own UV layout, and seam splitting.

Anny ships the MakeHuman UV layout: ``texture_coordinates`` (T, 2) (OBJ convention, origin bottom-left) and, per
triangle of its mesh, ``face_texture_coordinate_indices`` (F, 3). The template keeps a subset of Anny's triangles
(its largest component, vertices renumbered by ``index_map``); ``template_corner_uvs`` finds each template face
among Anny's by its (renumbered) corner indices and returns the corner UVs in **glTF's convention** (origin
top-left: ``v_gltf = 1 - v_obj``), the convention of every UV array in ``mgt.avatar``.

A vertex on a UV seam has several UVs. glTF stores one UV per vertex, so ``split_seams`` duplicates such
vertices: the first n output vertices are the template vertices in order (each with the UV of its first corner),
the duplicates follow; ``source`` maps every output vertex to its template vertex.
"""

from __future__ import annotations

import numpy as np


def template_corner_uvs(body) -> np.ndarray:
    """(m, 3, 2) float64 UV of every corner of ``body.faces`` (glTF convention), from the body model's layout.

    Raises:
        ValueError: when the body model has no UV layout, or a template face is not one of its triangles.
    """
    cached = getattr(body, "_mgt_corner_uvs", None)
    if cached is not None:
        return cached
    model = getattr(body, "_model", None)
    uv = getattr(model, "texture_coordinates", None)
    ftc = getattr(model, "face_texture_coordinate_indices", None)
    tri = getattr(model, "faces", None)
    if uv is None or ftc is None or tri is None:
        raise ValueError(f"body: {getattr(body, 'name', type(body).__name__)} has no UV layout")
    uv = np.asarray(uv.detach().cpu().numpy(), dtype=np.float64)
    ftc = np.asarray(ftc.detach().cpu().numpy(), dtype=np.int64)
    tri = np.asarray(tri.detach().cpu().numpy(), dtype=np.int64)
    if tri.shape[1] != 3 or ftc.shape != tri.shape:
        raise ValueError("body: its UV layout is not per triangle")
    faces = np.asarray(body.index_map)[np.asarray(body.faces)]  # template faces in the model's vertex numbers
    # match each template face to the model triangle with the same ordered corners (hash of the index triple)
    n = int(max(tri.max(), faces.max())) + 1
    keys = (tri[:, 0] * n + tri[:, 1]) * n + tri[:, 2]
    order = np.argsort(keys)
    want = (faces[:, 0] * n + faces[:, 1]) * n + faces[:, 2]
    pos = np.clip(np.searchsorted(keys[order], want), 0, len(keys) - 1)
    hit = order[pos]
    if not (keys[hit] == want).all():
        raise ValueError(f"body: {int((keys[hit] != want).sum())} template faces are not triangles of the model")
    corner = uv[ftc[hit]]  # (m, 3, 2) OBJ convention
    corner[..., 1] = 1.0 - corner[..., 1]
    body._mgt_corner_uvs = corner
    return corner


def check_textured(corner_uv, texture, n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """The UVs and texture image of a textured mesh's writer, checked: ((m, 3, 2) float64 finite corner UVs,
    (S, S, 3) uint8 RGB texture); ValueError naming the argument otherwise."""
    c = np.asarray(corner_uv, dtype=np.float64)
    if c.shape != (n_faces, 3, 2) or not np.isfinite(c).all():
        raise ValueError(f"corner_uv: expected finite ({n_faces}, 3, 2), got {c.shape}")
    tex = np.asarray(texture)
    if tex.ndim != 3 or tex.shape[2] != 3 or tex.dtype != np.uint8:
        raise ValueError(f"texture: expected (S, S, 3) uint8, got {tex.shape} {tex.dtype}")
    return c, tex


def split_seams(faces, corner_uv, n_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One UV per vertex: duplicate the vertices that have several.

    Args:
        faces: (m, 3) int in [0, n_vertices); corner_uv: (m, 3, 2) UV per face corner.
    Returns:
        source (n',) int64 template vertex of each output vertex (``source[:n_vertices] == arange``), uv (n', 2)
        float64, faces (m, 3) int64 over the output vertices. Vertices used by no face keep UV (0, 0).
    """
    f = np.asarray(faces, dtype=np.int64)
    c = np.asarray(corner_uv, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] != 3 or c.shape != (*f.shape, 2):
        raise ValueError(f"faces / corner_uv: expected (m, 3) and (m, 3, 2), got {f.shape} and {c.shape}")
    vid = f.ravel()
    uv = c.reshape(-1, 2)
    key = np.round(uv * 2**20).astype(np.int64)  # identical UVs (to 1e-6) are one
    pairs, inverse = np.unique(np.stack([vid, key[:, 0], key[:, 1]], axis=1), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    first_of_vertex = np.ones(len(pairs), bool)
    first_of_vertex[1:] = pairs[1:, 0] != pairs[:-1, 0]
    out_index = np.empty(len(pairs), np.int64)
    out_index[first_of_vertex] = pairs[first_of_vertex, 0]
    extra = np.flatnonzero(~first_of_vertex)
    out_index[extra] = n_vertices + np.arange(len(extra))
    source = np.concatenate([np.arange(n_vertices), pairs[extra, 0]])
    out_uv = np.zeros((len(source), 2))
    out_uv[out_index[inverse]] = uv
    return source, out_uv, out_index[inverse].reshape(-1, 3)


__all__ = ["check_textured", "split_seams", "template_corner_uvs"]
