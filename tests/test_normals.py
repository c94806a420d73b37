"""mesh_ops.normals: hand-computed cases, numpy vs torch, libigl / trimesh, batching, gradcheck, degenerate faces."""

import igl
import numpy as np
import torch
import trimesh

from mesh_ops.normals import face_normals, vertex_face_incidence, vertex_normals, vertex_normals_torch

# outward-oriented unit tetrahedron
TETRA_V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
TETRA_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def _random_mesh(rng, subdivisions=2):
    mesh = trimesh.creation.icosphere(subdivisions)
    v = mesh.vertices * rng.uniform(0.5, 1.5, size=3) + 0.05 * rng.normal(size=mesh.vertices.shape)
    return v, np.asarray(mesh.faces, dtype=np.int64)


def _both(v, f):
    """numpy and torch (float64) vertex normals of the same mesh."""
    return vertex_normals(v, f), vertex_normals_torch(torch.from_numpy(v), torch.from_numpy(f)).numpy()


def test_tetrahedron_by_hand():
    fn = face_normals(TETRA_V, TETRA_F)
    np.testing.assert_array_equal(fn, [[0, 0, -1], [0, -1, 0], [-1, 0, 0], [1, 1, 1]])  # 2 x area, outward
    want = np.array([-np.ones(3) / np.sqrt(3.0), [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    for got in _both(TETRA_V, TETRA_F):
        np.testing.assert_allclose(got, want, atol=1e-15)


def test_square_by_hand():
    # a unit square in the z = 0 plane, split along a diagonal, counter-clockwise seen from +z
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    np.testing.assert_array_equal(face_normals(v, f), [[0, 0, 1], [0, 0, 1]])
    for got in _both(v, f):
        np.testing.assert_allclose(got, np.tile([0.0, 0.0, 1.0], (4, 1)), atol=1e-15)
    # lift corner 2: the two faces now tilt; the area weighting is visible at the shared vertices 0 and 2
    v[2, 2] = 1.0
    n1 = np.cross(v[1] - v[0], v[2] - v[0])  # (0, -1, 1)
    n2 = np.cross(v[2] - v[0], v[3] - v[0])  # (-1, 0, 1)
    s = n1 + n2
    want = np.array([s, n1, s, n2]) / np.linalg.norm([s, n1, s, n2], axis=1, keepdims=True)
    for got in _both(v, f):
        np.testing.assert_allclose(got, want, atol=1e-15)


def test_numpy_matches_torch(rng):
    v, f = _random_mesh(rng)
    a, b = _both(v, f)
    np.testing.assert_allclose(a, b, atol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-13)


def test_matches_libigl_area_weighting(rng):
    v, f = _random_mesh(rng)
    ref = igl.per_vertex_normals(v, f, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_AREA)
    for got in _both(v, f):
        np.testing.assert_allclose(got, ref, atol=1e-10)


def test_matches_trimesh(rng):
    v, f = _random_mesh(rng)
    mesh = trimesh.Trimesh(v, f, process=False)
    np.testing.assert_allclose(face_normals(v, f) / (2 * mesh.area_faces[:, None]), mesh.face_normals, atol=1e-10)
    # trimesh's mean of area-scaled face normals is our definition exactly
    ref = trimesh.geometry.mean_vertex_normals(len(v), f, mesh.face_normals * mesh.area_faces[:, None])
    np.testing.assert_allclose(vertex_normals(v, f), ref, atol=1e-10)
    # trimesh's own vertex_normals weight by angle: close on a smooth (unperturbed) ellipsoid, not equal
    m = trimesh.creation.icosphere(2)
    v = m.vertices * [1.0, 1.3, 0.8]
    ref = trimesh.Trimesh(v, m.faces, process=False).vertex_normals
    angle = np.degrees(np.arccos(np.clip((vertex_normals(v, m.faces) * ref).sum(1), -1, 1)))
    assert angle.max() < 5


def test_batched_equals_one_by_one(rng):
    v, f = _random_mesh(rng, 1)
    batch = np.stack([v, 2.0 * v + 1.0, v + 0.1 * rng.normal(size=v.shape)])  # (3, n, 3)
    out = vertex_normals(batch, f)
    out_t = vertex_normals_torch(torch.from_numpy(batch), torch.from_numpy(f)).numpy()
    assert out.shape == out_t.shape == batch.shape
    for k in range(len(batch)):
        np.testing.assert_allclose(out[k], vertex_normals(batch[k], f), atol=1e-14)
        np.testing.assert_allclose(out_t[k], vertex_normals_torch(torch.from_numpy(batch[k]),
                                                                  torch.from_numpy(f)).numpy(), atol=1e-14)
    np.testing.assert_allclose(out[0], out[1], atol=1e-13)  # scale / translation invariant
    nested = vertex_normals(batch.reshape(3, 1, -1, 3), f)  # any number of leading dimensions
    np.testing.assert_allclose(nested[:, 0], out, atol=0)


def test_precomputed_incidence(rng):
    v, f = _random_mesh(rng, 1)
    vf = vertex_face_incidence(len(v), f)
    assert vf.shape == (len(v), len(f)) and vf.nnz == 3 * len(f)
    np.testing.assert_array_equal(np.asarray(vf.sum(1)).ravel(), np.bincount(f.ravel(), minlength=len(v)))
    np.testing.assert_array_equal(vertex_normals(v, f, vf), vertex_normals(v, f))


def test_gradcheck_float64(rng):
    v, f = _random_mesh(rng, 0)  # 12 vertices
    x = torch.from_numpy(v).requires_grad_(True)
    faces = torch.from_numpy(f)
    assert torch.autograd.gradcheck(lambda p: vertex_normals_torch(p, faces), (x,))
    xb = torch.from_numpy(np.stack([v, v[::-1].copy()])).requires_grad_(True)  # batched input
    assert torch.autograd.gradcheck(lambda p: vertex_normals_torch(p, faces), (xb,))


def test_degenerate_faces_give_zero_not_nan():
    # vertices 4..6: one zero-area face (coincident corners); vertex 7: in no face at all
    v = np.vstack([TETRA_V, [[2.0, 2.0, 2.0], [2.0, 2.0, 2.0], [2.0, 2.0, 2.0]], [[5.0, 5.0, 5.0]]])
    f = np.vstack([TETRA_F, [[4, 5, 6], [4, 4, 5]]])
    assert not face_normals(v, f)[4:].any()
    for got in _both(v, f):
        assert np.isfinite(got).all()
        np.testing.assert_array_equal(got[4:], 0.0)
        np.testing.assert_allclose(np.linalg.norm(got[:4], axis=1), 1.0, atol=1e-15)
    x = torch.from_numpy(v).requires_grad_(True)
    vertex_normals_torch(x, torch.from_numpy(f)).sum().backward()
    assert torch.isfinite(x.grad).all()
    assert not x.grad[7].any()


def test_float32_torch(rng):
    v, f = _random_mesh(rng, 1)
    got = vertex_normals_torch(torch.from_numpy(v).float(), torch.from_numpy(f))
    assert got.dtype == torch.float32
    np.testing.assert_allclose(got.numpy(), vertex_normals(v, f), atol=1e-5)

