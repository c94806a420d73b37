"""mesh_ops.checks: every check fires with a message naming the argument, and passes good input through."""

import numpy as np
import pytest
import torch

from mesh_ops import checks

TRI_V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
TRI_F = np.array([[0, 1, 2], [0, 2, 3]])


def test_check_array():
    out = checks.check_array([[1, 2, 3]], "a", (1, 3))
    assert out.dtype == np.float64 and out.shape == (1, 3)
    src = np.zeros((2, 3))
    assert checks.check_array(src, "a") is not src  # always a copy
    assert checks.check_array(torch.ones(4, 3), "a", (None, 3)).shape == (4, 3)
    assert checks.check_array(np.ones(5), "a", ("n",)).shape == (5,)
    np.testing.assert_array_equal(checks.check_array(["1.5", "2"], "a"), [1.5, 2.0])  # numeric strings parse
    assert checks.check_array(True, "a") == 1.0
    with pytest.raises(ValueError, match=r"a: expected shape \(\*, 3\), got \(4, 2\)"):
        checks.check_array(np.zeros((4, 2)), "a", (None, 3))
    with pytest.raises(ValueError, match=r"a: expected shape \(3,\), got \(4,\)"):
        checks.check_array(np.zeros(4), "a", (3,))
    with pytest.raises(ValueError, match=r"a: contains NaN or inf \(first at index \(1,\)\)"):
        checks.check_array([0.0, np.inf], "a")
    with pytest.raises(ValueError, match="a: expected real numbers"):
        checks.check_array(np.ones(2, complex), "a")
    with pytest.raises(ValueError, match="a: cannot read as a float array"):
        checks.check_array(["x"], "a")
    with pytest.raises(ValueError, match="a: cannot be read as an array"):
        checks.check_array([[1.0], [1.0, 2.0]], "a")


def test_check_real():
    checks.check_real(np.zeros(2, np.int32), "x")
    checks.check_real(np.zeros(2, bool), "x", allow_bool=True)
    with pytest.raises(ValueError, match="x: expected real numbers, got dtype bool"):
        checks.check_real(np.zeros(2, bool), "x")


def test_check_faces_options():
    deg = np.array([[0, 1, 1], [0, 1, 2]])
    with pytest.raises(ValueError, match="faces: face 0 repeats a vertex index"):
        checks.check_faces(deg, 3)
    np.testing.assert_array_equal(checks.check_faces(deg, 3, allow_degenerate=True), deg)
    assert checks.check_faces(TRI_F.astype(float), 4).dtype == np.int64  # integral floats pass by default
    with pytest.raises(ValueError, match="tris: expected an integer array, got dtype float64"):
        checks.check_faces(TRI_F.astype(float), 4, "tris", integer_dtype=True)
    with pytest.raises(ValueError, match="tris: required"):
        checks.check_faces(None, 4, "tris")
    with pytest.raises(ValueError, match=r"faces: indices must lie in \[0, 2\]"):
        checks.check_faces(TRI_F, 3)


def test_check_mesh():
    v, f = checks.check_mesh(TRI_V.tolist(), torch.from_numpy(TRI_F))
    assert v.dtype == np.float64 and v.flags.c_contiguous and f.dtype == np.int64
    assert checks.check_mesh(TRI_V, TRI_F)[0] is TRI_V  # no copy of good float64 input
    strided = np.asfortranarray(TRI_V)
    assert checks.check_mesh(strided, TRI_F)[0].flags.c_contiguous
    with pytest.raises(ValueError, match=r"verts: expected at least 5 vertices, got shape \(4, 3\)"):
        checks.check_mesh(TRI_V, TRI_F, "verts", min_vertices=5)
    with pytest.raises(ValueError, match=r"verts: expected shape \(n, 3\)"):
        checks.check_mesh(TRI_V[:, :2], TRI_F, "verts")
    with pytest.raises(ValueError, match="tris: indices must lie"):
        checks.check_mesh(TRI_V, TRI_F + 2, f_name="tris")
    with pytest.raises(ValueError, match="faces: face 0 repeats"):
        checks.check_mesh(TRI_V, [[0, 0, 1]])
    assert checks.check_mesh(TRI_V, [[0, 0, 1]], allow_degenerate=True)[1].shape == (1, 3)
    with pytest.raises(ValueError, match="faces: expected an integer array"):
        checks.check_mesh(TRI_V, TRI_F.astype(float), integer_dtype=True)


def test_check_tensor():
    checks.check_tensor(torch.zeros(2, 5, 3), "x", ("B", None, 3), floating=True, finite=True)
    checks.check_tensor(torch.zeros(2, 5, 3), "x", (np.int64(2), 5, 3))  # numpy ints are sizes too
    with pytest.raises(ValueError, match="x must be a torch.Tensor, got ndarray"):
        checks.check_tensor(np.zeros((2, 3)), "x", (2, 3))
    with pytest.raises(ValueError, match=r"x must have shape \(B, \*, 3\), got \(2, 5\)"):
        checks.check_tensor(torch.zeros(2, 5), "x", ("B", None, 3))
    with pytest.raises(ValueError, match=r"x must have shape \(4, 3\), got \(2, 3\)"):
        checks.check_tensor(torch.zeros(2, 3), "x", (4, 3))
    with pytest.raises(ValueError, match="x must be a floating-point tensor, got torch.int64"):
        checks.check_tensor(torch.zeros(2, 3, dtype=torch.int64), "x", (2, 3), floating=True)
    with pytest.raises(ValueError, match=r"x must be finite \(it contains NaN or inf\)"):
        checks.check_tensor(torch.tensor([0.0, float("nan")]), "x", (2,), finite=True)


def test_scalars():
    assert checks.positive_int(np.int64(3), "n") == 3
    for bad in (0, -1, True, 2.0, "3"):
        with pytest.raises(ValueError, match="n: expected a positive integer"):
            checks.positive_int(bad, "n")
    assert checks.positive_float("2.5", "x") == 2.5
    for bad in (0.0, -1, float("nan"), float("inf"), None, "a"):
        with pytest.raises(ValueError, match="x: expected a positive"):
            checks.positive_float(bad, "x")
