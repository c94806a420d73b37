import igl
import numpy as np
import trimesh

from mesh_ops.cotangent import cotangent_weights, positive_weights
from mesh_ops.topology import unique_edges


def _random_mesh(rng):
    mesh = trimesh.creation.icosphere(2)
    return mesh.vertices * rng.uniform(0.5, 1.5, size=3) + 0.05 * rng.normal(size=mesh.vertices.shape), mesh.faces


def test_cotangent_weights_match_libigl(rng):
    v, f = _random_mesh(rng)
    edges = unique_edges(f)
    w = cotangent_weights(v, f, edges)
    ref = igl.cotmatrix(v, f).tocsr()
    np.testing.assert_allclose(w, np.asarray(ref[edges[:, 0], edges[:, 1]]).ravel(), rtol=1e-10, atol=1e-12)
    assert (w < 0).any()  # the perturbed mesh has obtuse pairs, so the positive map matters


def test_cotangent_weights_on_boundary_have_one_term():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    w = cotangent_weights(v, np.array([[0, 1, 2]]), np.array([[0, 1], [0, 2], [1, 2]]))
    # right angle at vertex 0 (opposite edge 1-2): cot 90 = 0; 45 degree angles elsewhere: cot = 1
    np.testing.assert_allclose(w, [0.5, 0.5, 0.0], atol=1e-15)


def test_positive_weights_are_positive_continuous_and_identity_slope():
    x = np.linspace(-5, 5, 1001)
    y = positive_weights(x)
    assert (y > 0).all()
    assert np.abs(np.diff(y)).max() < 0.011
    np.testing.assert_allclose(positive_weights(np.array([0.0, 1.0, -1.0])), [1.0, 2.0, np.exp(-1.0)])
