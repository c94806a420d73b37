import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from mesh_ops.rotations import exp_so3, log_so3, polar, sym_pack, sym_unpack


def _svd_polar(t):
    u, _, vt = np.linalg.svd(t)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    r = u @ vt
    return r, np.swapaxes(r, 1, 2) @ t


def test_polar_matches_svd_reference_including_reflections(rng):
    t = rng.normal(size=(500, 3, 3))
    t[:10] = Rotation.random(10, random_state=1).as_matrix() @ np.diag([1.0, 1.0, 1e-9])  # near singular
    r, s = polar(t)
    r_ref, s_ref = _svd_polar(t)
    np.testing.assert_allclose(r, r_ref, atol=1e-6)
    np.testing.assert_allclose(r @ s, t, atol=1e-12)
    np.testing.assert_allclose(s, np.swapaxes(s, 1, 2), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.swapaxes(r, 1, 2) @ r, np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    pos = np.linalg.det(t) > 0.1
    np.testing.assert_allclose(r[pos], r_ref[pos], atol=1e-11)
    assert (np.linalg.eigvalsh(s[pos]) > 0).all()


def test_log_exp_round_trip_and_scipy_agreement(rng):
    v = rng.normal(size=(200, 3))
    v *= (rng.uniform(0, np.pi, 200) / np.linalg.norm(v, axis=1))[:, None]
    v[0] = 0.0
    v[1] = [np.pi, 0, 0]
    r = exp_so3(torch.from_numpy(v)).numpy()
    np.testing.assert_allclose(r, Rotation.from_rotvec(v).as_matrix(), atol=1e-12)
    back = log_so3(r)
    np.testing.assert_allclose(exp_so3(torch.from_numpy(back)).numpy(), r, atol=1e-12)
    np.testing.assert_allclose(back[2:], v[2:], atol=1e-9)


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1.0, 3.0])
def test_exp_so3_gradcheck(scale):
    v = (scale * torch.tensor([[0.3, -0.2, 0.9], [1.0, 0.5, -0.1]], dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(exp_so3, (v,))


def test_exp_so3_gradient_at_zero_is_the_skew_generator():
    v = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    jac = torch.autograd.functional.jacobian(exp_so3, v)
    assert torch.allclose(jac[0, 1, 2], torch.tensor(-1.0, dtype=torch.float64))
    assert torch.allclose(jac[1, 0, 2], torch.tensor(1.0, dtype=torch.float64))


def test_sym_pack_round_trip(rng):
    a = rng.normal(size=(5, 3, 3))
    s = a + np.swapaxes(a, 1, 2)
    p = sym_pack(s)
    assert p.shape == (5, 6)
    np.testing.assert_array_equal(p[:, 0], s[:, 0, 0])
    np.testing.assert_array_equal(p[:, 4], s[:, 1, 2])
    np.testing.assert_array_equal(sym_unpack(p), s)
    np.testing.assert_array_equal(sym_unpack(torch.from_numpy(p)).numpy(), s)
