import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation
from shapes import bend, closed_tube, twist

from mesh_ops import DRDecoder, encode, identity_dr
from mesh_ops.cotangent import cotangent_weights, positive_weights
from mesh_ops.deformation import (
    NORMAL_ROW_SCALE,
    choose_branch,
    deformation_gradients,
    get_system,
)
from mesh_ops.rotations import exp_so3, sym_unpack
from mesh_ops.topology import unique_edges


def _diag(v):
    return float(np.linalg.norm(v.max(0) - v.min(0)))


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(1)  # 42 vertices
    v = m.vertices * [1.0, 0.8, 1.3]
    return v, m.faces


@pytest.fixture(scope="module")
def tube():
    return closed_tube(length=1.0, radius=0.002, rings=161, around=12)


def _smooth_deform(v):
    return v + 0.15 * np.sin(2.5 * v[:, [1, 2, 0]]) + 0.05 * v**2


# ---- exact cases ----------------------------------------------------------------------------------------
def test_reference_encodes_to_identity(sphere):
    v, f = sphere
    np.testing.assert_allclose(encode(v, f, v), identity_dr(len(v)), atol=1e-12)
    np.testing.assert_allclose(DRDecoder(v, f).decode(identity_dr(len(v))), v, atol=1e-12)


@pytest.mark.parametrize("exact", [True, False])
def test_rigid_motion_and_uniform_scale_are_exact(sphere, exact):
    v, f = sphere
    rec = DRDecoder(v, f)
    for k, (rotvec, scale) in enumerate([([0.3, 2.9, 0.5], 1.0), ([0, 0, 3.1], 2.5), ([1.0, -1.0, 0.2], 0.3)]):
        target = scale * v @ Rotation.from_rotvec(rotvec).as_matrix().T + [1.0, -2.0, 0.5 * k]
        dr = encode(v, f, target, exact=exact)
        out = rec.decode(dr, translation=target.mean(0))
        assert np.abs(out - target).max() <= 1e-9 * _diag(target)
        np.testing.assert_allclose(dr[:, 3:], scale * identity_dr(len(v))[:, 3:], atol=1e-9)


def test_translation_rule_default_and_given(sphere):
    v, f = sphere
    rec = DRDecoder(v, f)
    dr = encode(v, f, _smooth_deform(v))
    np.testing.assert_allclose(rec.decode(dr).mean(0), v.mean(0), atol=1e-12)
    np.testing.assert_allclose(rec.decode(dr, translation=[1.0, 2.0, 3.0]).mean(0), [1, 2, 3], atol=1e-12)


# ---- brute-force references ------------------------------------------------------------------------------
def test_deformation_gradient_matches_per_vertex_least_squares(sphere):
    v, f = sphere
    target = _smooth_deform(v)
    edges = unique_edges(f)
    w = positive_weights(cotangent_weights(v, f, edges))

    def normal(x, i):  # area-weighted: sum of the incident faces' cross products
        n = sum(np.cross(x[b] - x[a], x[c] - x[a]) for a, b, c in f if i in (a, b, c))
        return n / np.linalg.norm(n)

    t = deformation_gradients(get_system(v, f), target[None], exact=False)[0]
    for i in range(len(v)):
        rows_ref, rows_def, wts = [], [], []
        for (a, b), wi in zip(edges, w, strict=True):
            if i in (a, b):
                rows_ref.append(v[a] - v[b])
                rows_def.append(target[a] - target[b])
                wts.append(wi)
        scale_ref = NORMAL_ROW_SCALE * np.mean(np.linalg.norm(rows_ref, axis=1))
        scale_def = NORMAL_ROW_SCALE * np.mean(np.linalg.norm(rows_def, axis=1))
        n_ref, n_def = normal(v, i), normal(target, i)
        sw = np.sqrt(np.array(wts + [1.0]))[:, None]
        a_mat = np.vstack(rows_ref + [scale_ref * n_ref]) * sw
        b_mat = np.vstack(rows_def + [scale_def * n_def]) * sw
        sol = np.linalg.lstsq(a_mat, b_mat, rcond=None)[0].T  # T with T a_row = b_row
        np.testing.assert_allclose(t[i], sol, atol=1e-9)


def test_decode_matches_dense_least_squares(sphere, rng):
    v, f = sphere
    dr = encode(v, f, _smooth_deform(v)) + 0.05 * rng.normal(size=(len(v), 9))
    edges = unique_edges(f)
    w = positive_weights(cotangent_weights(v, f, edges))
    t = (exp_so3(torch.from_numpy(dr[:, :3])) @ sym_unpack(torch.from_numpy(dr[:, 3:]))).numpy()
    rows = np.zeros((len(edges), len(v)))
    rows[np.arange(len(edges)), edges[:, 0]] = 1.0
    rows[np.arange(len(edges)), edges[:, 1]] = -1.0
    d = np.einsum("eij,ej->ei", 0.5 * (t[edges[:, 0]] + t[edges[:, 1]]), v[edges[:, 0]] - v[edges[:, 1]])
    sw = np.sqrt(w)[:, None]
    a_mat = np.vstack([rows * sw, np.ones((1, len(v)))])  # centroid row fixes the translation
    b_mat = np.vstack([d * sw, len(v) * v.mean(0)[None]])
    expect = np.linalg.lstsq(a_mat, b_mat, rcond=None)[0]
    np.testing.assert_allclose(DRDecoder(v, f).decode(dr), expect, atol=1e-10)


# ---- round trips on general shapes -------------------------------------------------------------------------
@pytest.mark.parametrize("shape", ["twist_pi", "twist_2pi", "twist_3.5pi", "bend_300"])
@pytest.mark.parametrize("exact", [True, False])
def test_tube_round_trip(tube, shape, exact):
    v, f = tube
    target = {
        "twist_pi": lambda: twist(v, np.pi),
        "twist_2pi": lambda: twist(v, 2 * np.pi),
        "twist_3.5pi": lambda: twist(v, 3.5 * np.pi),
        "bend_300": lambda: bend(v, np.radians(300)),
    }[shape]()
    out = DRDecoder(v, f).decode(encode(v, f, target, root=0, exact=exact), translation=target.mean(0))
    err = np.abs(out - target).max() / _diag(target)
    assert err <= (1e-9 if exact else 1e-3), err


def test_twist_3pi_angle_is_continuous_and_blend_gives_half_twist(tube):
    v, f = tube
    dr = encode(v, f, twist(v, 3 * np.pi), root=0)
    edges = unique_edges(f)
    angle = np.linalg.norm(dr[:, :3], axis=1)
    assert np.abs(angle[edges[:, 0]] - angle[edges[:, 1]]).max() < 0.1
    assert abs(angle.max() - 3 * np.pi) < 0.05
    # grows along the axis: the angle of each ring is (close to) the twist at that height
    np.testing.assert_allclose(angle[1:-1], 3 * np.pi * v[1:-1, 2], atol=0.05)
    half = 0.5 * (dr + identity_dr(len(v)))
    target = twist(v, 1.5 * np.pi)
    out = DRDecoder(v, f).decode(half, translation=target.mean(0))
    assert np.abs(out - target).max() <= 1e-2 * _diag(target)


def test_choose_branch_rules():
    r = np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 3.0], [0.0, 0.0, 0.0], [0.0, 0.0, -3.1]])
    ref = np.array([[0.0, 0.0, 6.2], [0.0, 0.0, -3.2], [0.0, 0.0, 6.3], [0.0, 0.0, 0.0]])
    out = choose_branch(r, ref)
    np.testing.assert_allclose(out[0], [0, 0, 0.1 + 2 * np.pi])
    np.testing.assert_allclose(out[1], [0, 0, 3.0 - 2 * np.pi])
    np.testing.assert_allclose(out[2], [0, 0, 2 * np.pi])
    np.testing.assert_allclose(out[3], [0, 0, -3.1])  # no reference rotation: principal value kept
    r_back = exp_so3(torch.from_numpy(out)).numpy()
    np.testing.assert_allclose(r_back, exp_so3(torch.from_numpy(r)).numpy(), atol=1e-12)


def test_guide_selects_branch_per_vertex(tube):
    v, f = tube
    target = twist(v, 3 * np.pi)
    consistent = encode(v, f, target, root=0)
    guided = encode(v, f, target, guide=consistent[:, :3] + 0.3)
    np.testing.assert_allclose(guided, consistent, atol=1e-9)


# ---- torch, batching, gradients -------------------------------------------------------------------------
def test_batched_equals_single_and_torch_matches_numpy(sphere, rng):
    v, f = sphere
    targets = np.stack([_smooth_deform(v), 1.3 * v, v + 0.1 * rng.normal(size=v.shape)])
    dr = encode(v, f, targets)
    for k in range(3):
        np.testing.assert_allclose(dr[k], encode(v, f, targets[k]), atol=1e-12)
    rec = DRDecoder(v, f)
    out = rec.decode(dr)
    for k in range(3):
        np.testing.assert_allclose(out[k], rec.decode(dr[k]), atol=1e-12)
    out_t = rec.decode(torch.from_numpy(dr).float())
    assert out_t.dtype == torch.float32 and out_t.shape == (3, len(v), 3)
    np.testing.assert_allclose(out_t.numpy(), out, atol=1e-5)
    dr_t = encode(torch.from_numpy(v), torch.from_numpy(f), torch.from_numpy(targets))
    assert isinstance(dr_t, torch.Tensor)
    np.testing.assert_allclose(dr_t.numpy(), dr)


def test_decode_gradcheck(rng):
    m = trimesh.creation.icosphere(0)  # 12 vertices
    v, f = m.vertices, m.faces
    rec = DRDecoder(v, f)
    dr = torch.from_numpy(encode(v, f, _smooth_deform(v))[None].repeat(2, 0) + 0.1 * rng.normal(size=(2, 12, 9)))
    dr.requires_grad_()
    trans = torch.tensor([[0.1, 0.2, 0.3], [0.0, 0.0, 1.0]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, t: rec.decode(x, translation=t), (dr, trans))


# ---- several components ------------------------------------------------------------------------------
def test_several_components_need_anchors(sphere):
    v, f = sphere
    v2 = np.vstack([v, v + [5.0, 0, 0]])
    f2 = np.vstack([f, f + len(v)])
    with pytest.raises(ValueError, match="2 connected components"):
        DRDecoder(v2, f2)
    with pytest.raises(ValueError, match="one vertex in each"):
        DRDecoder(v2, f2, anchors=[0, 1])
    rec = DRDecoder(v2, f2, anchors=[3, len(v) + 7])
    target = np.vstack([_smooth_deform(v), 2.0 * v + [5.0, 1.0, 0]])
    dr = encode(v2, f2, target, anchors=[3, len(v) + 7])
    out = rec.decode(dr, anchor_positions=target[[3, len(v) + 7]])
    np.testing.assert_allclose(out, target, atol=1e-9)
    out = rec.decode(dr)  # anchors at their reference positions
    np.testing.assert_allclose(out[[3, len(v) + 7]], v2[[3, len(v) + 7]], atol=1e-12)


# ---- bad input ------------------------------------------------------------------------------------------
def test_bad_inputs_raise_clear_errors(sphere):
    v, f = sphere
    rec = DRDecoder(v, f)
    with pytest.raises(ValueError, match="vertices: expected 42 vertices"):
        encode(v, f, v[:-1])
    with pytest.raises(ValueError, match=r"faces: indices must lie in \[0, 41\]"):
        encode(v, np.where(f == 3, 42, f), v)
    with pytest.raises(ValueError, match="faces: expected a non-empty"):
        encode(v, f[:, :2], v)
    bad = v.copy()
    bad[4, 1] = np.nan
    with pytest.raises(ValueError, match=r"vertices: contains NaN or inf \(first at index \(4, 1\)\)"):
        encode(v, f, bad)
    with pytest.raises(ValueError, match="ref_vertices: contains NaN"):
        DRDecoder(bad, f)
    dr = identity_dr(len(v))
    dr[2, 5] = np.inf
    with pytest.raises(ValueError, match="dr: contains NaN or inf"):
        rec.decode(dr)
    with pytest.raises(ValueError, match=r"dr: expected shape \(B, 42, 9\)"):
        rec.decode(np.zeros((2, 42, 8)))
    with pytest.raises(ValueError, match="translation: expected shape"):
        rec.decode(identity_dr(42, (2,)), translation=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="guide: expected shape"):
        encode(v, f, v, guide=np.zeros((41, 3)))


def test_degenerate_references_are_rejected(sphere):
    v, f = sphere
    collapsed = v.copy()
    a, b, c = f[0]
    collapsed[c] = 0.5 * (collapsed[a] + collapsed[b])  # face 0 becomes a segment
    with pytest.raises(ValueError, match="zero area"):
        DRDecoder(collapsed, f)
    with pytest.raises(ValueError, match="vertex 42 is in no face"):
        DRDecoder(np.vstack([v, [[9.0, 9.0, 9.0]]]), f)
    with pytest.raises(ValueError, match="repeats a vertex"):
        DRDecoder(v, np.vstack([f, [[0, 0, 1]]]))


# ---- names ---------------------------------------------------------------------------------------------
def test_reconstructor_is_a_deprecated_alias_of_drdecoder():
    import mesh_ops
    from mesh_ops import deformation

    for module in (mesh_ops, deformation):
        with pytest.warns(DeprecationWarning, match="Reconstructor is deprecated, use DRDecoder") as record:
            cls = module.Reconstructor
        assert cls is DRDecoder
        assert record[0].filename == __file__  # the warning points at the caller
    with pytest.warns(DeprecationWarning):
        from mesh_ops.deformation import Reconstructor
    assert Reconstructor is DRDecoder
    assert "Reconstructor" not in mesh_ops.__all__ and "DRDecoder" in mesh_ops.__all__
    with pytest.raises(AttributeError):
        _ = deformation.NoSuchName
