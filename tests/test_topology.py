import numpy as np
import pytest
import trimesh

from mesh_ops.topology import (
    adjacency,
    bfs_levels,
    connected_components,
    faces_hash,
    graph_components,
    largest_component,
    unique_edges,
)

TET = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [0, 2, 3]])


def test_unique_edges_of_a_tetrahedron():
    e = unique_edges(TET)
    assert e.tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]


def test_unique_edges_match_a_row_unique_on_random_meshes():
    rng = np.random.default_rng(0)
    for n, m in [(5, 3), (50, 200), (3000, 8000)]:
        faces = rng.integers(0, n, size=(m, 3))
        e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
        assert np.array_equal(unique_edges(faces), np.unique(e, axis=0))
    assert unique_edges(np.zeros((0, 3), dtype=np.int64)).shape == (0, 2)


def test_faces_hash_is_stable_and_sensitive():
    h = faces_hash(TET)
    assert h == faces_hash(TET.astype(np.int32)) == faces_hash(np.asfortranarray(TET))
    assert h != faces_hash(TET[[1, 0, 2, 3]])
    assert h != faces_hash(TET[:, [1, 0, 2]])


def test_components_and_largest_component():
    faces = np.vstack([TET, TET + 4, [[8, 9, 10], [8, 10, 11], [8, 11, 9], [9, 11, 10]], TET + 12])
    faces = np.vstack([faces, [[12, 16, 13]]])  # join the last tet to an extra vertex 16
    verts = np.random.default_rng(0).normal(size=(17, 3))
    count, labels = connected_components(17, faces)
    assert count == 4
    assert len(set(labels[:4])) == 1 and labels[0] != labels[4]
    v, f, index_map = largest_component(verts, faces)
    assert index_map.tolist() == [12, 13, 14, 15, 16]
    np.testing.assert_array_equal(v, verts[index_map])
    np.testing.assert_array_equal(index_map[f], faces[-5:])


def test_components_equal_scipys_on_random_graphs_meshes_and_a_long_path():
    """The scipy-free components (hooking + pointer jumping) against scipy.sparse.csgraph: count and labels."""
    from scipy.sparse import coo_matrix, csgraph

    rng = np.random.default_rng(1)
    for _ in range(150):
        n = int(rng.integers(1, 400))
        e = rng.integers(0, n, (int(rng.integers(0, 2 * n)), 2))  # self-loops and repeats included
        want = csgraph.connected_components(coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)),
                                            directed=False)
        count, labels = graph_components(n, e)
        assert count == want[0] and np.array_equal(labels, want[1])
    for n, m in [(60, 20), (3000, 2000)]:  # meshes with many components and lone vertices
        faces = rng.integers(0, n, (m, 3))
        want = csgraph.connected_components(adjacency(n, unique_edges(faces)), directed=False)
        count, labels = connected_components(n, faces)
        assert count == want[0] and np.array_equal(labels, want[1])
    n = 50_000  # one long path in a random order: the worst case of plain label propagation
    perm = rng.permutation(n)
    path = perm[np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)][rng.permutation(n - 1)]
    assert graph_components(n, path)[0] == 1
    assert graph_components(3, np.zeros((0, 2), np.int64))[0] == 3
    assert connected_components(4, np.zeros((0, 3), np.int64))[0] == 4


def test_bfs_levels_parents_are_adjacent_and_one_level_up():
    mesh = trimesh.creation.icosphere(2)
    edges = unique_edges(mesh.faces)
    levels, parent = bfs_levels(len(mesh.vertices), edges, np.array([5]))
    adj = adjacency(len(mesh.vertices), edges)
    depth = np.empty(len(mesh.vertices), int)
    for d, lv in enumerate(levels):
        depth[lv] = d
    assert levels[0].tolist() == [5] and parent[5] == -1
    assert sum(len(lv) for lv in levels) == len(mesh.vertices)
    for v in range(len(mesh.vertices)):
        if v != 5:
            assert adj[v, parent[v]] == 1 and depth[parent[v]] == depth[v] - 1


def test_bfs_levels_rejects_unreachable_vertices():
    with pytest.raises(ValueError, match="not reachable"):
        bfs_levels(8, unique_edges(np.vstack([TET, TET + 4])), np.array([0]))
