"""Topology-only helpers on triangle index arrays: edges, components, hashes, breadth-first orders."""

from __future__ import annotations

import hashlib
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # scipy.sparse is imported where it is used: ~0.2 s that hashing and edges do not need
    import scipy.sparse as sp


def faces_hash(faces: np.ndarray) -> str:
    """Stable hex digest of a face array (independent of dtype, platform and memory layout).

    Args:
        faces: (m, 3) integer array.
    Returns:
        64-character sha256 hex string.
    """
    arr = np.ascontiguousarray(np.asarray(faces), dtype="<i8")
    h = hashlib.sha256()
    h.update(f"faces:{arr.shape[0]}x{arr.shape[1]}:".encode())
    h.update(arr.tobytes())
    return h.hexdigest()


def array_hash(*arrays: np.ndarray) -> str:
    """sha256 hex digest of several arrays (shape, dtype and bytes), for cache keys."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def unique_pairs(pairs: np.ndarray, n: int | None = None) -> np.ndarray:
    """The distinct rows of an (E, 2) array of indices in [0, n) (default n: its largest entry + 1), sorted by
    (first, second): (E', 2) int64.

    One int64 key per row (``i * n + j`` sorts as ``(i, j)`` does), so a 1D unique: ~10x faster than
    ``np.unique(axis=0)``.
    """
    p = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(p) == 0:
        return p
    n = int(p.max()) + 1 if n is None else int(n)
    keys = np.unique(p[:, 0] * n + p[:, 1])
    return np.stack([keys // n, keys % n], axis=1)


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """Undirected edges of a triangle mesh, each once with ``i < j``, sorted lexicographically.

    Args:
        faces: (m, 3) int64.
    Returns:
        (E, 2) int64.
    """
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=0).astype(np.int64)
    return unique_pairs(np.sort(e, axis=1))


def adjacency(n: int, edges: np.ndarray) -> sp.csr_matrix:
    """Symmetric 0/1 vertex adjacency matrix (n, n) from undirected edges (E, 2)."""
    import scipy.sparse as sp

    ones = np.ones(len(edges), dtype=np.float64)
    a = sp.coo_matrix((ones, (edges[:, 0], edges[:, 1])), shape=(n, n))
    return (a + a.T).tocsr()


def uniform_laplacian(n: int, edges: np.ndarray) -> sp.csr_matrix:
    """(n, n) uniform Laplacian ``I - D^-1 A`` from undirected edges (E, 2): each vertex minus the mean of its
    neighbours (an isolated vertex keeps itself)."""
    import scipy.sparse as sp

    a = adjacency(n, edges)
    deg = np.asarray(a.sum(1)).ravel()
    return (sp.identity(n, format="csr") - sp.diags(1.0 / np.maximum(deg, 1.0)) @ a).tocsr()


def connected_components(n: int, faces: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of the vertex graph.

    Returns:
        (count, labels (n,) int64); vertices in no face form their own components. Components are numbered by their
        smallest vertex index (as ``scipy.sparse.csgraph.connected_components`` numbers them).
    """
    edges = unique_edges(np.asarray(faces, dtype=np.int64)) if len(faces) else np.zeros((0, 2), np.int64)
    return graph_components(n, edges)


def graph_components(n: int, edges: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of the undirected graph with ``n`` vertices and ``edges`` (E, 2): (count, labels (n,)).

    Min-label hooking with pointer jumping, vectorised: each round hooks every edge's larger root onto the smaller
    one, then jumps pointers to their roots; rounds grow logarithmically with the components' size (a ~20-round,
    30 ms job for a 20k-vertex body mesh, and no scipy import, which costs 0.3 s at start-up). Labels as
    ``connected_components``; tested against ``scipy.sparse.csgraph``.
    """
    parent = np.arange(n, dtype=np.int64)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if len(e) and (e.min() < 0 or e.max() >= n):
        raise ValueError(f"edges: vertex indices must lie in [0, {n}), got {e.min()} .. {e.max()}")
    while len(e):
        ru, rv = parent[e[:, 0]], parent[e[:, 1]]
        hi, lo = np.maximum(ru, rv), np.minimum(ru, rv)
        moved = hi != lo
        if not moved.any():
            break
        np.minimum.at(parent, hi[moved], lo[moved])  # hook: a root takes the smallest root it touches
        while True:  # compress: every vertex points at its root
            up = parent[parent]
            if np.array_equal(up, parent):
                break
            parent = up
        e = e[moved]  # edges already inside one component stay so
    roots, labels = np.unique(parent, return_inverse=True)
    return int(len(roots)), labels.astype(np.int64)


def largest_component(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keep the connected component with the most vertices.

    Args:
        vertices: (n, 3); faces: (m, 3).
    Returns:
        (vertices (k, 3), faces (m', 3) re-indexed, index_map (k,) int64) where
        ``vertices_out = vertices[index_map]``; vertex order is preserved.
    """
    _, labels = connected_components(len(vertices), faces)
    biggest = np.bincount(labels).argmax()
    index_map = np.flatnonzero(labels == biggest).astype(np.int64)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[index_map] = np.arange(len(index_map))
    keep = (remap[faces] >= 0).all(axis=1)
    return vertices[index_map], remap[faces[keep]], index_map


def bfs_levels(n: int, edges: np.ndarray, roots: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Breadth-first levels from one root per connected component.

    Args:
        n: vertex count; edges: (E, 2); roots: (c,) one vertex in each component.
    Returns:
        (levels, parent): ``levels[0]`` holds the roots, ``levels[d]`` the vertices at graph distance d
        from their root; ``parent`` (n,) int64 is the BFS-tree parent (-1 for roots).
    """
    from scipy.sparse import csgraph

    adj = adjacency(n, edges)
    parent = np.full(n, -1, dtype=np.int64)
    depth = np.full(n, -1, dtype=np.int64)
    for r in roots:
        order, pred = csgraph.breadth_first_order(adj, int(r), directed=False, return_predecessors=True)
        depth[r] = 0
        for v in order[1:]:  # BFS order guarantees the parent is finished first
            p = pred[v]
            parent[v] = p
            depth[v] = depth[p] + 1
    if (depth < 0).any():
        raise ValueError("bfs_levels: some vertices are not reachable from the given roots")
    sorter = np.argsort(depth, kind="stable")
    bounds = np.searchsorted(depth[sorter], np.arange(depth.max() + 2))
    levels = [sorter[bounds[d] : bounds[d + 1]] for d in range(depth.max() + 1)]
    return levels, parent
