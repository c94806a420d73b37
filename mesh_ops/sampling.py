"""COMA-style mesh hierarchy for a fixed template: down-sampling by selection, up-sampling by barycentrics.

``build_hierarchy`` decimates a template ``(n, 3)`` / ``(m, 3)`` mesh level by level (``n -> n / r0 -> n / (r0 r1)``)
with MeshLab's quadric edge collapse *without* optimal placement, so every coarse vertex sits exactly on one
of the finer level's vertices. Between level ``l`` (``n_l`` vertices) and level ``l + 1`` (``n_{l+1}`` vertices):

* ``down[l]``  CSR ``(n_{l+1}, n_l)``: 0/1 selection, one 1 per row (``x_coarse = down[l] @ x_fine``);
* ``up[l]``    CSR ``(n_l, n_{l+1})``: barycentric weights of each fine vertex on the closest coarse triangle
  (at most 3 non-zeros per row, non-negative, rows sum to 1); a fine vertex that was kept maps with weight 1
  to its own coarse copy, so ``up[l] @ (down[l] @ x)`` equals ``x`` exactly at the kept vertices.

Coarse vertices are ordered by their index in the finer level (``kept[l]`` is increasing), and every coarse
level is checked to be one connected, edge- and vertex-manifold, consistently oriented surface (watertight if
the input is). ``load_or_build_hierarchy`` caches the result as an ``.npz`` keyed by a hash of the inputs.
"""

from __future__ import annotations

import logging
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from mesh_ops.cache import atomic_save_npz, default_cache_dir
from mesh_ops.checks import check_faces, check_points
from mesh_ops.topology import adjacency, array_hash, connected_components, unique_edges

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
"""Bumped whenever the construction or the file layout changes; old cache files are then rebuilt."""

MIN_LEVEL_VERTICES = 4

# Decimation settings tried in order until the coarse level passes the manifold checks. Quadric edge collapse
# with ``optimalplacement=False`` keeps one endpoint of every collapsed edge, so no new positions appear.
_DECIMATION_ATTEMPTS = (
    dict(preservetopology=True, planarquadric=True, qualitythr=0.3, preservenormal=False, preserveboundary=False),
    dict(preservetopology=True, planarquadric=True, qualitythr=0.5, preservenormal=True, preserveboundary=False),
    dict(preservetopology=True, planarquadric=True, qualitythr=0.8, preservenormal=True, preserveboundary=True),
    dict(preservetopology=True, planarquadric=False, qualitythr=1.0, preservenormal=True, preserveboundary=True),
)
_TARGET_SEARCH_STEPS = 8


@dataclass
class Hierarchy:
    """Mesh levels ``0..L`` (level 0 is the input) and the sampling operators between them.

    Attributes:
        ratios: the ``L`` decimation ratios the hierarchy was built with.
        vertices: ``L + 1`` arrays ``(n_l, 3)`` float64; ``vertices[l + 1] == vertices[l][kept[l]]`` exactly.
        faces: ``L + 1`` arrays ``(m_l, 3)`` int64, indices into ``vertices[l]``.
        edges: ``L + 1`` arrays ``(E_l, 2)`` int64, undirected edges with ``i < j``, sorted.
        adjacency: ``L + 1`` symmetric 0/1 CSR matrices ``(n_l, n_l)``.
        kept: ``L`` increasing arrays ``(n_{l+1},)`` int64: coarse vertex ``j`` is fine vertex ``kept[l][j]``.
        down: ``L`` CSR matrices ``(n_{l+1}, n_l)``, 0/1 selections (``down[l][j, kept[l][j]] = 1``).
        up: ``L`` CSR matrices ``(n_l, n_{l+1})``, barycentric interpolation from the coarse surface.
    """

    ratios: tuple[float, ...]
    vertices: list[np.ndarray]
    faces: list[np.ndarray]
    edges: list[np.ndarray]
    adjacency: list[sp.csr_matrix]
    kept: list[np.ndarray]
    down: list[sp.csr_matrix]
    up: list[sp.csr_matrix]

    @property
    def num_levels(self) -> int:
        """Number of meshes, ``L + 1``."""
        return len(self.vertices)

    @property
    def sizes(self) -> tuple[int, ...]:
        """Vertex count of every level, finest first."""
        return tuple(int(v.shape[0]) for v in self.vertices)

    def upsampler(self, level: int) -> sp.csr_matrix:
        """(n_0, n_level) CSR interpolation from level ``level`` to the input mesh: ``up[0] @ ... @ up[level - 1]``
        (the identity for level 0)."""
        if not 0 <= level < self.num_levels:
            raise ValueError(f"level {level} is not a level of the hierarchy (0..{self.num_levels - 1})")
        chain = sp.identity(self.sizes[0], format="csr")
        for k in range(level):
            chain = chain @ self.up[k]
        return sp.csr_matrix(chain)

    def original_index(self, level: int) -> np.ndarray:
        """Indices ``(n_level,)`` int64 of level ``level``'s vertices in the input (level-0) mesh."""
        idx = np.arange(self.sizes[0], dtype=np.int64)
        for l in range(level):
            idx = idx[self.kept[l]]
        return idx


# ----------------------------------------------------------------------------------------------------------
# input checks


def _check_ratios(ratios) -> tuple[float, ...]:
    try:
        vals = tuple(ratios)
    except TypeError as exc:
        raise ValueError(f"ratios: expected a sequence of numbers, got {ratios!r}") from exc
    if len(vals) == 0:
        raise ValueError("ratios: expected at least one ratio")
    out = []
    for i, r in enumerate(vals):
        if isinstance(r, bool) or not isinstance(r, (int, float, np.integer, np.floating)):
            raise ValueError(f"ratios[{i}]: expected a number, got {r!r}")
        if not np.isfinite(r) or r < 1:
            raise ValueError(f"ratios[{i}]: must be a finite number >= 1, got {r!r}")
        out.append(int(r) if float(r).is_integer() else float(r))
    return tuple(out)


def _level_sizes(n: int, ratios: tuple[float, ...]) -> list[int]:
    sizes = [n]
    for i, r in enumerate(ratios):
        k = int(np.floor(sizes[-1] / r + 1e-9))
        if k < MIN_LEVEL_VERTICES:
            raise ValueError(
                f"ratios[{i}]={r}: level {i + 1} would have {k} vertices ({sizes[-1]} / {r}), "
                f"fewer than {MIN_LEVEL_VERTICES}"
            )
        sizes.append(k)
    return sizes


def _check_inputs(vertices, faces, ratios) -> tuple[np.ndarray, np.ndarray, tuple[float, ...]]:
    v = np.ascontiguousarray(check_points(vertices, "vertices", batched=False), dtype=np.float64)
    f = np.ascontiguousarray(check_faces(faces, v.shape[0]), dtype=np.int64)
    ratios = _check_ratios(ratios)
    if v.shape[0] < MIN_LEVEL_VERTICES:
        raise ValueError(f"vertices: need at least {MIN_LEVEL_VERTICES} vertices, got {v.shape[0]}")
    _level_sizes(v.shape[0], ratios)
    return v, f, ratios


def _check_surface(v: np.ndarray, f: np.ndarray) -> None:
    """Raise ValueError unless ``(v, f)`` is one connected manifold surface without duplicate positions."""
    if len(np.unique(f)) != v.shape[0]:
        raise ValueError("faces: some vertices are not referenced by any face")
    count, _ = connected_components(v.shape[0], f)
    if count != 1:
        raise ValueError(f"faces: the mesh must be one connected component, found {count}")
    if len(np.unique(v, axis=0)) != v.shape[0]:
        raise ValueError("vertices: duplicate positions (coarse vertices are matched to fine ones by position)")
    problem = _manifold_problem(v, f, watertight=False)
    if problem is not None:
        raise ValueError(f"faces: the input mesh must be a manifold surface ({problem})")


# ----------------------------------------------------------------------------------------------------------
# topology checks


def _vertex_link_components(n: int, faces: np.ndarray) -> np.ndarray:
    """Number of connected pieces of each vertex's link (one fan per piece); (n,) int64."""
    m = faces.shape[0]
    # corner c of face t: centre faces[t, c], link edge between the other two corners
    centre = faces.reshape(-1)
    a = faces[:, [1, 2, 0]].reshape(-1)
    b = faces[:, [2, 0, 1]].reshape(-1)
    keys = np.concatenate([centre * n + a, centre * n + b])
    uniq, inv = np.unique(keys, return_inverse=True)
    inv = inv.reshape(-1)
    g = sp.coo_matrix((np.ones(3 * m), (inv[: 3 * m], inv[3 * m :])), shape=(len(uniq), len(uniq)))
    _, labels = csgraph.connected_components(g, directed=False)
    owner = uniq // n
    pieces = np.unique(np.stack([owner, labels], axis=1), axis=0)[:, 0]
    return np.bincount(pieces, minlength=n).astype(np.int64)


def _manifold_problem(vertices: np.ndarray, faces: np.ndarray, watertight: bool) -> str | None:
    """Describe the first way in which ``(vertices, faces)`` is not a clean manifold, or return None."""
    import trimesh

    n = vertices.shape[0]
    if faces.shape[0] == 0:
        return "no faces"
    if (np.diff(np.sort(faces, axis=1), axis=1) == 0).any():
        return "degenerate face"
    if len(np.unique(np.sort(faces, axis=1), axis=0)) != faces.shape[0]:
        return "duplicate faces"
    if len(np.unique(faces)) != n:
        return "unreferenced vertices"
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, per_edge = np.unique(e, axis=0, return_counts=True)
    if (per_edge > 2).any():
        return f"{int((per_edge > 2).sum())} edges shared by more than two faces"
    pieces = _vertex_link_components(n, faces)
    if (pieces != 1).any():
        return f"{int((pieces != 1).sum())} non-manifold vertices"
    count, _ = connected_components(n, faces)
    if count != 1:
        return f"{count} connected components"
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    if not mesh.is_winding_consistent:
        return "inconsistent face orientation"
    if watertight and not mesh.is_watertight:
        return "not watertight"
    return None


def _is_watertight(vertices: np.ndarray, faces: np.ndarray) -> bool:
    import trimesh

    return bool(trimesh.Trimesh(vertices, faces, process=False).is_watertight)


# ----------------------------------------------------------------------------------------------------------
# decimation


def _decimate_once(vertices: np.ndarray, faces: np.ndarray, target_faces: int, params: dict):
    """One MeshLab quadric edge collapse down to ``target_faces`` faces; returns (v (k, 3), f (m', 3)).

    Every filter parameter is passed explicitly: pymeshlab remembers the values of the last call in the process
    and uses them as the defaults of later calls (a call elsewhere could otherwise switch placement back on).
    """
    import pymeshlab

    settings = dict(
        targetfacenum=int(max(target_faces, 1)),
        targetperc=0.0,
        qualitythr=0.3,
        preserveboundary=False,
        boundaryweight=1.0,
        preservenormal=False,
        preservetopology=True,
        optimalplacement=False,
        planarquadric=True,
        planarweight=0.001,
        qualityweight=False,
        autoclean=True,
        selected=False,
    )
    settings.update(params)
    settings["optimalplacement"] = False
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices, face_matrix=faces.astype(np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(**settings)
    m = ms.current_mesh()
    v = np.array(m.vertex_matrix(), dtype=np.float64)
    f = np.array(m.face_matrix(), dtype=np.int64)
    # drop unreferenced vertices (autoclean should already have done so)
    used = np.unique(f)
    if len(used) != len(v):
        remap = np.full(len(v), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        v, f = v[used], remap[f]
    return v, f


def _decimate_to(vertices: np.ndarray, faces: np.ndarray, k: int, params: dict):
    """Decimate to (as close as possible to) ``k`` vertices; MeshLab's target is a face count.

    On a closed surface each collapse removes 1 vertex and 2 faces, so ``m - 2 (n - k)`` faces hits ``k``
    exactly; on open surfaces (boundary collapses remove 1 face) the face target is corrected a few times.
    """
    n, m = vertices.shape[0], faces.shape[0]
    target = m - 2 * (n - k)
    best, tried = None, set()
    for _ in range(_TARGET_SEARCH_STEPS):
        target = max(int(target), 1)
        if target in tried:
            break
        tried.add(target)
        v, f = _decimate_once(vertices, faces, target, params)
        if best is None or abs(len(v) - k) < abs(len(best[0]) - k):
            best = (v, f)
        if len(v) == k:
            break
        removed_v, removed_f = n - len(v), m - len(f)
        faces_per_vertex = removed_f / removed_v if removed_v > 0 else 2.0
        faces_per_vertex = min(max(faces_per_vertex, 1.0), 2.0)
        step = int(round((len(v) - k) * faces_per_vertex))
        target -= step if step != 0 else int(np.sign(len(v) - k))
    return best


def _match_kept(fine: np.ndarray, coarse: np.ndarray) -> np.ndarray:
    """Index (k,) into ``fine`` of every ``coarse`` position (exact match required)."""
    dist, idx = cKDTree(fine).query(coarse, k=1)
    scale = max(float(np.abs(fine).max()), 1.0)
    if dist.max() > 1e-12 * scale:
        raise RuntimeError(f"decimation moved a vertex (max distance {dist.max():.3g}); expected subset placement")
    idx = idx.astype(np.int64)
    if len(np.unique(idx)) != len(idx):
        raise RuntimeError("decimation produced two coarse vertices at one fine position")
    return idx


def _coarsen(vertices: np.ndarray, faces: np.ndarray, k: int, watertight: bool):
    """One level: returns (kept (k',) increasing int64 into ``vertices``, coarse faces (m', 3) int64).

    Decimation settings are tried in order; the first clean manifold with exactly ``k`` vertices wins. If no
    setting hits ``k`` exactly (possible on open surfaces), the clean result closest to ``k`` is used.
    """
    if k >= vertices.shape[0]:
        return np.arange(vertices.shape[0], dtype=np.int64), faces.copy()
    problems, fallback = [], None
    for params in _DECIMATION_ATTEMPTS:
        v, f = _decimate_to(vertices, faces, k, params)
        problem = _manifold_problem(v, f, watertight)
        if problem is None:
            if len(v) == k:
                fallback = (v, f)
                break
            if fallback is None or abs(len(v) - k) < abs(len(fallback[0]) - k):
                fallback = (v, f)
            problem = f"reached {len(v)} vertices instead of {k}"
        problems.append(f"{params}: {problem}")
        log.info("decimation to %d vertices rejected (%s); trying other settings", k, problem)
    if fallback is None:
        raise RuntimeError(
            f"could not decimate {vertices.shape[0]} -> {k} vertices cleanly:\n  " + "\n  ".join(problems)
        )
    v, f = fallback
    if len(v) != k:
        log.warning("decimation reached %d vertices instead of %d", len(v), k)
    kept = _match_kept(vertices, v)
    order = np.argsort(kept, kind="stable")  # coarse vertices in fine-index order
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return kept[order], rank[f]


# ----------------------------------------------------------------------------------------------------------
# sampling operators


def _selection(kept: np.ndarray, n: int) -> sp.csr_matrix:
    k = len(kept)
    return sp.csr_matrix((np.ones(k), (np.arange(k), kept)), shape=(k, n))


def _barycentric(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (N, 3) of points ``p`` (N, 3) in triangles ``(a, b, c)`` (N, 3 each)."""
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-30 * np.maximum(d00 * d11, 1e-300)
    safe = np.where(ok, den, 1.0)
    w1 = (d11 * d20 - d01 * d21) / safe
    w2 = (d00 * d21 - d01 * d20) / safe
    bary = np.stack([1.0 - w1 - w2, w1, w2], axis=1)
    if not ok.all():  # degenerate triangle: weight 1 on its nearest corner
        corners = np.stack([a, b, c], axis=1)[~ok]
        near = np.argmin(((corners - p[~ok, None, :]) ** 2).sum(-1), axis=1)
        bary[~ok] = np.eye(3)[near]
    bary[bary < 1e-12] = 0.0  # clip to the triangle and drop round-off weights
    total = bary.sum(axis=1, keepdims=True)
    return bary / np.where(total > 0, total, 1.0)


def _upsampler(fine: np.ndarray, coarse: np.ndarray, coarse_faces: np.ndarray, kept: np.ndarray) -> sp.csr_matrix:
    """(n, k) CSR: each fine vertex as a convex combination of the closest coarse triangle's corners."""
    import igl

    n, k = fine.shape[0], coarse.shape[0]
    _, tri, closest = igl.point_mesh_squared_distance(fine, coarse, coarse_faces)
    tri = np.asarray(tri, dtype=np.int64).reshape(-1)
    corners = coarse_faces[tri]  # (n, 3)
    bary = _barycentric(np.asarray(closest, dtype=np.float64), *(coarse[corners[:, j]] for j in range(3)))
    # kept vertices reproduce themselves exactly
    corners[kept] = np.arange(k, dtype=np.int64)[:, None]
    bary[kept] = np.array([1.0, 0.0, 0.0])
    rows = np.repeat(np.arange(n, dtype=np.int64), 3)
    up = sp.coo_matrix((bary.reshape(-1), (rows, corners.reshape(-1))), shape=(n, k)).tocsr()
    up.sum_duplicates()
    up.eliminate_zeros()
    up.sort_indices()
    return up


def _assemble(ratios, vertices, faces, kept, ups) -> Hierarchy:
    edges = [unique_edges(f) for f in faces]
    adj = [adjacency(len(v), e) for v, e in zip(vertices, edges, strict=True)]
    down = [_selection(kept[l], len(vertices[l])) for l in range(len(kept))]
    return Hierarchy(
        ratios=tuple(ratios),
        vertices=vertices,
        faces=faces,
        edges=edges,
        adjacency=adj,
        kept=kept,
        down=down,
        up=ups,
    )


# ----------------------------------------------------------------------------------------------------------
# public entry points


def build_hierarchy(vertices, faces, ratios=(4, 4)) -> Hierarchy:
    """Build the template's mesh hierarchy by repeated quadric edge collapse (no new vertex positions).

    Args:
        vertices: (n, 3) float template positions.
        faces: (m, 3) int triangles; the mesh must be one connected manifold surface without duplicate positions.
        ratios: L numbers >= 1; level ``l + 1`` has ``floor(n_l / ratios[l])`` vertices (at least 4).
    Returns:
        ``Hierarchy`` with ``L + 1`` levels; deterministic for identical inputs.
    Raises:
        ValueError: bad shapes, NaN / inf, out-of-range or repeated face indices, a ratio < 1, a level with
            fewer than 4 vertices, or a disconnected / non-manifold input.
        RuntimeError: if no decimation setting yields a clean manifold level.
    """
    v, f, ratios = _check_inputs(vertices, faces, ratios)
    return _build(v, f, ratios)


def _build(v: np.ndarray, f: np.ndarray, ratios: tuple[float, ...]) -> Hierarchy:
    _check_surface(v, f)
    sizes = _level_sizes(v.shape[0], ratios)
    watertight = _is_watertight(v, f)
    verts, faces_l, kept, ups = [v], [f], [], []
    for l in range(len(ratios)):
        keep, coarse_faces = _coarsen(verts[l], faces_l[l], sizes[l + 1], watertight)
        coarse = verts[l][keep]
        kept.append(keep)
        verts.append(coarse)
        faces_l.append(coarse_faces)
        ups.append(_upsampler(verts[l], coarse, coarse_faces, keep))
    return _assemble(ratios, verts, faces_l, kept, ups)


def _cache_key(v: np.ndarray, f: np.ndarray, ratios: tuple[float, ...]) -> str:
    return array_hash(
        np.array([FORMAT_VERSION], dtype=np.int64),
        np.ascontiguousarray(f, dtype=np.int64),
        np.ascontiguousarray(v, dtype=np.float64),
        np.asarray(ratios, dtype=np.float64),
    )


def hierarchy_cache_path(vertices, faces, ratios=(4, 4), cache_dir=None) -> Path:
    """Path of the cache file for these inputs (validated as in ``build_hierarchy``)."""
    v, f, ratios = _check_inputs(vertices, faces, ratios)
    return _cache_path(v, f, ratios, cache_dir)


def _cache_path(v: np.ndarray, f: np.ndarray, ratios: tuple[float, ...], cache_dir) -> Path:
    root = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    return root / f"hierarchy_v{FORMAT_VERSION}_{_cache_key(v, f, ratios)[:32]}.npz"


def _to_arrays(h: Hierarchy, key: str) -> dict[str, np.ndarray]:
    out = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "key": np.array(key),
        "ratios": np.asarray(h.ratios, dtype=np.float64),
    }
    for l in range(h.num_levels):
        out[f"vertices_{l}"] = h.vertices[l]
        out[f"faces_{l}"] = h.faces[l]
    for l in range(h.num_levels - 1):
        out[f"kept_{l}"] = h.kept[l]
        out[f"up_data_{l}"] = h.up[l].data
        out[f"up_indices_{l}"] = h.up[l].indices.astype(np.int64)
        out[f"up_indptr_{l}"] = h.up[l].indptr.astype(np.int64)
    return out


def _from_arrays(z, key: str, v: np.ndarray, f: np.ndarray, ratios: tuple[float, ...]) -> Hierarchy:
    """Rebuild a ``Hierarchy`` from a loaded npz, raising ValueError if anything does not fit."""
    if int(z["format_version"]) != FORMAT_VERSION or str(z["key"]) != key:
        raise ValueError("stale cache entry")
    stored = tuple(float(r) for r in z["ratios"])
    if stored != tuple(float(r) for r in ratios):
        raise ValueError("ratios differ")
    L = len(ratios)
    verts = [np.asarray(z[f"vertices_{l}"], dtype=np.float64) for l in range(L + 1)]
    faces = [np.asarray(z[f"faces_{l}"], dtype=np.int64) for l in range(L + 1)]
    if not (np.array_equal(verts[0], v) and np.array_equal(faces[0], f)):
        raise ValueError("level 0 differs from the input")
    kept, ups = [], []
    for l in range(L):
        n, k = len(verts[l]), len(verts[l + 1])
        keep = np.asarray(z[f"kept_{l}"], dtype=np.int64)
        if (
            keep.shape != (k,)
            or (keep < 0).any()
            or (keep >= n).any()
            or not np.array_equal(verts[l][keep], verts[l + 1])
        ):
            raise ValueError(f"kept_{l} inconsistent")
        if faces[l + 1].ndim != 2 or faces[l + 1].shape[1] != 3 or faces[l + 1].min() < 0 or faces[l + 1].max() >= k:
            raise ValueError(f"faces_{l + 1} inconsistent")
        up = sp.csr_matrix((z[f"up_data_{l}"], z[f"up_indices_{l}"], z[f"up_indptr_{l}"]), shape=(n, k))
        up.check_format(full_check=True)
        kept.append(keep)
        ups.append(up)
    return _assemble(ratios, verts, faces, kept, ups)


def load_or_build_hierarchy(vertices, faces, ratios=(4, 4), cache_dir=None) -> Hierarchy:
    """``build_hierarchy`` with an on-disk cache.

    The file ``<cache_dir>/hierarchy_v<FORMAT_VERSION>_<hash>.npz`` is keyed by a hash of the faces, the vertex
    positions, the ratios and ``FORMAT_VERSION``; a missing, stale or unreadable file is rebuilt and replaced
    atomically (temp file in the same folder, then ``os.replace``).

    Args:
        vertices: (n, 3); faces: (m, 3); ratios: as in ``build_hierarchy``.
        cache_dir: folder for the cache; default ``$MGT_CACHE_DIR`` or ``~/.cache/mgt``.
    Returns:
        ``Hierarchy`` equal to ``build_hierarchy(vertices, faces, ratios)``.
    """
    v, f, ratios = _check_inputs(vertices, faces, ratios)
    key = _cache_key(v, f, ratios)
    path = _cache_path(v, f, ratios, cache_dir)
    if path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                return _from_arrays(z, key, v, f, ratios)
        except (OSError, EOFError, KeyError, ValueError, TypeError, IndexError, zipfile.BadZipFile) as exc:
            log.warning("rebuilding hierarchy cache %s (%s: %s)", path, type(exc).__name__, exc)
    h = _build(v, f, ratios)
    try:
        atomic_save_npz(path, _to_arrays(h, key))
    except OSError as exc:  # a read-only cache folder must not break the caller
        log.warning("could not write hierarchy cache %s (%s)", path, exc)
    return h
