"""The SMPL backend on a small synthetic model written in SMPL's file format (no SMPL data is used)."""

from __future__ import annotations

import os
import pickle
import sys
import types

import numpy as np
import pytest
import scipy.sparse
import torch
import trimesh
from scipy.spatial.transform import Rotation

import mgt.body
from mesh_ops import DRDecoder, encode
from mesh_ops.topology import connected_components, faces_hash
from mgt.body import BodyParams, get_body_model
from mgt.body.base import REGION_PREFIXES
from mgt.body.smpl import _JOINT_REGION, ENV_VAR, SMPL_JOINT_NAMES, SMPL_PARENTS, SMPLBody, load_smpl_model

ANNY_TEMPLATE_HASH = "9ff7658671deb303-13348"  # pinned in tests/test_body.py
N_SHAPE = 12  # shape components in the synthetic file (the backend uses the first 10)

# Joint positions of the synthetic body (metres, Y up, left = +X), arms hanging down inside the hull.
JOINTS = np.array([
    [0.0, 0.0, 0], [0.09, -0.08, 0], [-0.09, -0.08, 0], [0.0, 0.1, 0], [0.1, -0.45, 0], [-0.1, -0.45, 0],
    [0.0, 0.22, 0], [0.1, -0.82, 0], [-0.1, -0.82, 0], [0.0, 0.3, 0], [0.11, -0.9, 0], [-0.11, -0.9, 0],
    [0.0, 0.48, 0], [0.07, 0.42, 0], [-0.07, 0.42, 0], [0.0, 0.6, 0], [0.17, 0.42, 0], [-0.17, 0.42, 0],
    [0.25, 0.15, 0], [-0.25, 0.15, 0], [0.3, -0.08, 0], [-0.3, -0.08, 0], [0.32, -0.16, 0], [-0.32, -0.16, 0],
])  # fmt: skip


def _segment_distance(x, a, b):
    ab = b - a
    t = np.clip((x - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
    return np.linalg.norm(x - (a + t[:, None] * ab), axis=1)


def synthetic_model(seed: int = 0) -> dict:
    """A plausible SMPL-format model on a flattened icosphere (642 vertices, closed manifold)."""
    rng = np.random.default_rng(seed)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    v = np.round(np.array(sphere.vertices) * [0.4, 0.85, 0.12] + [0.0, -0.15, 0.0], 6)  # plain ndarrays
    n = len(v)
    # Skinning weights: a soft-min over the distances to each joint's bone (joint -> its children).
    children = {k: [c for c in range(24) if SMPL_PARENTS[c] == k] for k in range(24)}
    dist = np.empty((n, 24))
    for k in range(24):
        if children[k]:
            tail = JOINTS[children[k]].mean(0)
        else:
            tail = JOINTS[k] + 0.5 * (JOINTS[k] - JOINTS[SMPL_PARENTS[k]])
        dist[:, k] = _segment_distance(v, JOINTS[k], tail)
    logits = -(dist**2) / (2 * 0.05**2)
    w = np.exp(logits - logits.max(1, keepdims=True))
    w /= w.sum(1, keepdims=True)
    # Joint regressor: the mean of the 6 vertices nearest each joint.
    j_reg = np.zeros((24, n))
    for k in range(24):
        j_reg[k, np.argsort(np.linalg.norm(v - JOINTS[k], axis=1))[:6]] = 1.0 / 6.0
    shapedirs = 0.03 * np.einsum("vi,bij->vjb", v, rng.normal(size=(N_SHAPE, 3, 3)))
    posedirs = 0.003 * np.sin(v @ rng.normal(scale=3.0, size=(3, 3 * 207)) + rng.uniform(0, 6, 3 * 207))
    kintree = np.array([[4294967295, *SMPL_PARENTS[1:]], list(range(24))], dtype=np.int64)  # root as in SMPL
    return {"v_template": v, "shapedirs": shapedirs, "posedirs": posedirs.reshape(n, 3, 207),
            "J_regressor": j_reg, "weights": w, "kintree_table": kintree, "f": np.array(sphere.faces, dtype=np.uint32)}


def _fake_chumpy(m: pytest.MonkeyPatch):
    """Installs a stand-in ``chumpy.ch.Ch`` (pickled like chumpy's: a dict state with ``x``) and ``ch_ops.add``."""

    class Ch:
        def __init__(self, x):
            self.x = np.asarray(x, dtype=np.float64)

        def __getstate__(self):
            return {"x": self.x, "_dirty_vars": set(), "_itr": None, "_depends_on_deps": {}, "_make_dense": False}

    class add:  # noqa: N801 - chumpy's name
        def __init__(self, a, b):
            self.a, self.b = a, b

        def __getstate__(self):
            return {"a": self.a, "b": self.b, "_dirty_vars": set()}

    chumpy, ch, ops = (types.ModuleType(name) for name in ("chumpy", "chumpy.ch", "chumpy.ch_ops"))
    Ch.__module__, Ch.__qualname__, ch.Ch = "chumpy.ch", "Ch", Ch
    add.__module__, add.__qualname__, ops.add = "chumpy.ch_ops", "add", add
    for name, mod in (("chumpy", chumpy), ("chumpy.ch", ch), ("chumpy.ch_ops", ops)):
        m.setitem(sys.modules, name, mod)
    return Ch, add


def write_pkl(path, model, *, chumpy=False, sparse=False, expression=False, protocol=2, legacy=False):
    """Pickle ``model`` like SMPL's release (chumpy ``shapedirs``, sparse ``J_regressor``); ``legacy``: protocol 0
    with the module names of the numpy 1 / old scipy era, as in files written by Python 2."""
    d = dict(model)
    if sparse:
        d["J_regressor"] = scipy.sparse.csc_matrix(d["J_regressor"])
    with pytest.MonkeyPatch.context() as m:  # chumpy exists only while the file is written
        if chumpy or expression:
            Ch, add = _fake_chumpy(m)
            d["shapedirs"] = Ch(d["shapedirs"])
            if expression:
                d["v_template"] = add(Ch(d["v_template"]), Ch(np.zeros_like(d["v_template"])))
        data = pickle.dumps(d, protocol=0 if legacy else protocol)
    if legacy:
        data = data.replace(b"numpy._core.multiarray", b"numpy.core.multiarray").replace(b"sparse._csc", b"sparse.csc")
    with open(path, "wb") as fh:
        fh.write(data)
    return path


@pytest.fixture(scope="module")
def model():
    return synthetic_model()


@pytest.fixture(scope="module")
def npz_path(model, tmp_path_factory):
    path = tmp_path_factory.mktemp("smpl") / "model.npz"
    np.savez(path, **model)
    return path


@pytest.fixture(scope="module")
def smpl(npz_path):
    return SMPLBody(npz_path)


def _random_params(body, b, seed, sigma=0.4):
    g = torch.Generator().manual_seed(seed)
    p = body.default_params(b)
    p.phenotype = torch.randn(b, 10, generator=g, dtype=torch.float64)
    p.bone_rotations = sigma * torch.randn(b, 23, 3, generator=g, dtype=torch.float64)
    p.global_orient = torch.randn(b, 3, generator=g, dtype=torch.float64)
    p.translation = torch.randn(b, 3, generator=g, dtype=torch.float64)
    return p


def reference_smpl(model, betas, body_pose, global_orient, transl, offsets=None):
    """Textbook SMPL in numpy (root rotation about the pelvis, then ``transl``), one body, loops over joints."""
    v_shaped = model["v_template"] + model["shapedirs"][:, :, : len(betas)] @ betas
    joints = model["J_regressor"] @ v_shaped
    rots = [Rotation.from_rotvec(r).as_matrix() for r in [global_orient, *body_pose]]
    pose_feature = np.concatenate([(r - np.eye(3)).ravel() for r in rots[1:]])
    v_posed = v_shaped + model["posedirs"] @ pose_feature
    if offsets is not None:
        v_posed = v_posed + offsets
    world = []
    for k in range(24):
        local = np.eye(4)
        local[:3, :3] = rots[k]
        local[:3, 3] = joints[k] - (joints[SMPL_PARENTS[k]] if k else 0.0)
        world.append(local if k == 0 else world[SMPL_PARENTS[k]] @ local)
    homo = np.column_stack([v_posed, np.ones(len(v_posed))])
    out = np.zeros_like(v_posed)
    for k in range(24):
        skin = world[k].copy()
        skin[:3, 3] -= world[k][:3, :3] @ joints[k]  # the bind pose: joint k at its rest position
        out += model["weights"][:, k : k + 1] * (homo @ skin.T)[:, :3]
    return out + transl, np.array([g[:3, 3] for g in world]) + transl


# ---------------------------------------------------------------------------------------------------------------
def test_pkl_and_npz_load_the_same(model, npz_path, tmp_path):
    ref = load_smpl_model(npz_path)
    for kwargs in ({}, {"sparse": True}, {"chumpy": True, "sparse": True}, {"chumpy": True, "protocol": 0},
                   {"protocol": pickle.HIGHEST_PROTOCOL}, {"chumpy": True, "sparse": True, "legacy": True}):
        got = load_smpl_model(write_pkl(tmp_path / "model.pkl", model, **kwargs))
        for key in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f"):
            assert got[key].dtype == ref[key].dtype, (kwargs, key)
            np.testing.assert_array_equal(got[key], ref[key], err_msg=f"{kwargs} {key}")
        assert got["parents"] == ref["parents"] == SMPL_PARENTS
    body = SMPLBody(tmp_path / "model.pkl")
    np.testing.assert_array_equal(body.template_vertices, SMPLBody(npz_path).template_vertices)


def test_template_topology_and_hash(smpl, model):
    n = len(model["v_template"])
    assert smpl.name == "smpl" and smpl.n_vertices == n and smpl.up_axis == 1
    np.testing.assert_array_equal(smpl.template_vertices, model["v_template"])  # already on the 1e-6 grid
    assert smpl.faces.dtype == np.int64 and np.array_equal(smpl.faces, model["f"])
    np.testing.assert_array_equal(smpl.index_map, np.arange(n))
    assert connected_components(n, smpl.faces)[0] == 1
    assert smpl.template_hash() == faces_hash(smpl.faces)[:16] + f"-{n}"
    assert smpl.template_hash() != ANNY_TEMPLATE_HASH
    assert smpl.phenotype_labels == tuple(f"beta{i}" for i in range(10))
    assert smpl.bone_labels == SMPL_JOINT_NAMES[1:] and len(smpl.bone_labels) == 23
    assert smpl.joint_labels[0] == "pelvis"


def test_zero_pose_and_betas_give_the_template(smpl, model):
    p = smpl.default_params(2)
    assert torch.equal(p.phenotype, torch.zeros(2, 10, dtype=torch.float64))
    v, j = smpl.pose_with_joints(p)
    assert v.shape == (2, smpl.n_vertices, 3) and v.dtype == torch.float64 and j.shape == (2, 24, 3)
    np.testing.assert_allclose(v[1].numpy(), model["v_template"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(j[0].numpy(), model["J_regressor"] @ model["v_template"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(smpl.rest_vertices(p.phenotype)[0].numpy(), model["v_template"], atol=1e-12)


def test_global_rotation_and_translation_are_rigid(smpl):
    p = _random_params(smpl, 3, seed=1)
    p.global_orient.zero_()
    p.translation.zero_()
    base, base_j = smpl.pose_with_joints(p)
    q = _random_params(smpl, 3, seed=2)
    p.global_orient, p.translation = q.global_orient, q.translation
    moved, moved_j = smpl.pose_with_joints(p)
    r = torch.from_numpy(Rotation.from_rotvec(q.global_orient.numpy()).as_matrix())
    expect = base @ r.transpose(1, 2) + q.translation[:, None]
    np.testing.assert_allclose(moved.numpy(), expect.numpy(), atol=1e-12)
    np.testing.assert_allclose(moved_j.numpy(), (base_j @ r.transpose(1, 2) + q.translation[:, None]).numpy(),
                               atol=1e-12)
    edges = smpl.faces[:, :2]
    length = lambda v: (v[:, edges[:, 0]] - v[:, edges[:, 1]]).norm(dim=-1)  # noqa: E731
    np.testing.assert_allclose(length(moved).numpy(), length(base).numpy(), atol=1e-12)


@pytest.mark.parametrize("with_offsets", [False, True])
def test_matches_a_brute_force_reference(smpl, model, with_offsets):
    """Betas, pose blend shapes, kinematics and skinning against textbook SMPL (via ``from_smpl``)."""
    rng = np.random.default_rng(3)
    b = 3
    betas = rng.normal(size=(b, 10))
    body_pose = 0.5 * rng.normal(size=(b, 69))
    orient, transl = rng.normal(size=(b, 3)), rng.normal(size=(b, 3))
    offsets = 0.01 * rng.normal(size=(b, smpl.n_vertices, 3)) if with_offsets else None
    params = smpl.from_smpl(betas, body_pose, orient, transl)
    verts, joints = smpl.pose_with_joints(params, rest_offsets=None if offsets is None else torch.from_numpy(offsets))
    for i in range(b):
        ref_v, ref_j = reference_smpl(model, betas[i], body_pose[i].reshape(23, 3), orient[i], transl[i],
                                      None if offsets is None else offsets[i])
        np.testing.assert_allclose(verts[i].numpy(), ref_v, rtol=0, atol=1e-12)
        np.testing.assert_allclose(joints[i].numpy(), ref_j, rtol=0, atol=1e-12)
    back = smpl.to_smpl(params)
    np.testing.assert_allclose(back["transl"].numpy(), transl, atol=1e-12)
    np.testing.assert_allclose(back["body_pose"].reshape(b, 69).numpy(), body_pose, atol=0)
    # one unbatched body, SMPL's 16 betas with zeros beyond the tenth
    one = smpl.from_smpl(np.r_[betas[0], np.zeros(6)], body_pose[0], orient[0], transl[0])
    np.testing.assert_allclose(smpl.pose(one)[0].numpy(), reference_smpl(model, betas[0], body_pose[0].reshape(
        23, 3), orient[0], transl[0])[0], atol=1e-12)
    with pytest.raises(ValueError, match="first 10 shape coefficients"):
        smpl.from_smpl(np.ones((1, 11)), body_pose[:1], orient[:1])
    with pytest.raises(ValueError, match="body_pose: expected shape"):
        smpl.from_smpl(betas, body_pose[:, :66], orient)


def test_pose_blend_shapes_and_betas_matter(smpl):
    p = smpl.default_params(1)
    base = smpl.pose(p)
    p.phenotype[0, 0] = 2.0
    assert (smpl.pose(p) - base).abs().max() > 1e-3
    p = smpl.default_params(1)
    p.bone_rotations[0, smpl.bone_labels.index("left_knee")] = torch.tensor([1.0, 0.0, 0.0])
    bent = smpl.pose(p)
    moved = (bent - base)[0].norm(dim=1).numpy()
    assert moved.max() > 0.05 and np.median(moved) < 0.01


def test_gradients_flow(smpl):
    idx = torch.tensor([smpl.bone_labels.index("left_knee"), smpl.bone_labels.index("right_elbow")])
    sub = torch.arange(0, smpl.n_vertices, 25)

    def f(rot, betas, orient, offsets):
        bones = torch.zeros(2, 23, 3, dtype=torch.float64).index_copy(1, idx, rot)
        params = BodyParams(betas, bones, orient, torch.zeros(2, 3, dtype=torch.float64))
        v, j = smpl.pose_with_joints(params, rest_offsets=offsets)
        return v[:, sub], j

    g = torch.Generator().manual_seed(4)
    rot = (0.5 * torch.randn(2, 2, 3, generator=g, dtype=torch.float64)).requires_grad_()
    rot.data[0, 0] = 0.0  # also at the identity, where the rotation uses its Taylor series
    betas = torch.randn(2, 10, generator=g, dtype=torch.float64, requires_grad=True)
    orient = torch.randn(2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    offsets = (0.01 * torch.randn(2, smpl.n_vertices, 3, generator=g, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(f, (rot, betas, orient, offsets), fast_mode=True)


def test_skinning_weights_and_regions(smpl):
    w = smpl.skinning_weights()
    assert w.shape == (smpl.n_vertices, 24)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-12)
    assert set(_JOINT_REGION) == set(SMPL_JOINT_NAMES) and set(_JOINT_REGION.values()) == set(REGION_PREFIXES)
    regions = smpl.regions()
    parts = list(REGION_PREFIXES)
    assert all(regions[p].any() for p in parts), {p: int(regions[p].sum()) for p in parts}
    assert (np.sum([regions[p] for p in parts], axis=0) == 1).all()
    t = smpl.template_vertices
    for part in ("upper_leg", "lower_leg", "foot", "upper_arm", "lower_arm", "hand"):
        np.testing.assert_array_equal(regions[f"{part}.L"] | regions[f"{part}.R"], regions[part])
        assert t[regions[f"{part}.L"], 0].mean() > 0 > t[regions[f"{part}.R"], 0].mean()  # left = +X
    assert t[regions["head"], 1].mean() > t[regions["torso"], 1].mean() > t[regions["foot"], 1].mean()  # Y up


def test_dr_round_trip_on_the_smpl_template(smpl):
    ref, faces = smpl.template_vertices, smpl.faces
    p = _random_params(smpl, 2, seed=5, sigma=0.3)
    posed = smpl.pose(p).numpy()
    rec = DRDecoder(ref, faces)
    for v in posed:
        out = rec.decode(encode(ref, faces, v), translation=v.mean(0))
        np.testing.assert_allclose(out, v, rtol=0, atol=1e-8)


def test_no_keypoint_regressor(smpl):
    """SMPL has no COCO-17 regressor: the interface says so and the fit refuses the model with a clear error."""
    from mgt.fitting.fit import keypoint_regressor

    with pytest.raises(NotImplementedError, match="SMPLBody"):
        smpl.keypoint_regressor()
    assert smpl.keypoint_kinematics() is None
    with pytest.raises(ValueError, match="no COCO keypoint regressor for the 'smpl' model"):
        keypoint_regressor(smpl)


def test_bad_params_raise(smpl):
    p = smpl.default_params(1)
    p.bone_rotations = torch.zeros(1, 24, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="bone_rotations must have shape"):
        smpl.pose(p)
    p = smpl.default_params(1)
    p.phenotype = torch.zeros(1, 11, dtype=torch.float64)
    with pytest.raises(ValueError, match="phenotype must have shape"):
        smpl.pose(p)
    with pytest.raises(ValueError, match="rest_offsets: expected"):
        smpl.pose(smpl.default_params(1), rest_offsets=torch.zeros(5, 3))


def _broken(model, key, value):
    d = dict(model)
    if value is None:
        del d[key]
    else:
        d[key] = value(d[key]) if callable(value) else value
    return d


def _nan(a):
    a = a.copy()
    a[3, 1] = np.nan
    return a


def _bad_parent(a):
    a = a.copy()
    a[0, 5] = 7  # joint 5's parent after it
    return a


BAD_MODELS = [
    ("posedirs", None, r"missing keys \['posedirs'\]"),
    ("shapedirs", lambda a: a[:, :, :5], "5 shape components, need >= 10"),
    ("weights", lambda a: a[:, :23], r"'weights' must have shape \(642, 24\)"),
    ("weights", lambda a: 2 * a, "'weights' must be non-negative with rows summing to 1"),
    ("J_regressor", lambda a: a[:, :-1], r"'J_regressor' must have shape \(24, 642\)"),
    ("posedirs", lambda a: a[:, :, :69], r"'posedirs' must have shape \(642, 3, 207\)"),
    ("v_template", _nan, "'v_template' contains NaN or inf"),
    ("shapedirs", _nan, "'shapedirs' contains NaN or inf"),
    ("f", lambda a: a + 1, r"'f' must hold triangles with vertex indices in \[0, 642\)"),
    ("f", lambda a: a.astype(np.float64) + 0.5, "'f' must hold integers"),
    ("kintree_table", _bad_parent, "'kintree_table': joint 5 has parent 7"),
    ("kintree_table", lambda a: a[:, :23], r"'kintree_table' must have shape \(2, 24\)"),
    ("v_template", np.array(["a", "b"]), "'v_template' must be a numeric array"),
]


@pytest.mark.parametrize("suffix", [".npz", ".pkl"])
@pytest.mark.parametrize(("key", "change", "message"), BAD_MODELS)
def test_bad_model_files_name_file_and_key(model, tmp_path, suffix, key, change, message):
    path = tmp_path / f"bad{suffix}"
    d = _broken(model, key, change)
    if suffix == ".npz":
        np.savez(path, **d)
    else:
        write_pkl(path, d)
    with pytest.raises(ValueError, match=message) as info:
        SMPLBody(path)
    assert str(path) in str(info.value)


def test_unreadable_or_unsafe_files(model, tmp_path):
    obj = tmp_path / "model.npz"
    np.savez(obj, **_broken(model, "f", np.array([None, 1], dtype=object)))  # needs pickle: refused
    with pytest.raises(ValueError, match="cannot read 'f' as a plain numeric array"):
        SMPLBody(obj)
    expr = write_pkl(tmp_path / "expr.pkl", model, expression=True)
    with pytest.raises(ValueError, match=r"'v_template' is a chumpy expression \(chumpy.ch_ops.add\).*\.npz"):
        SMPLBody(expr)

    class Evil:
        def __reduce__(self):
            return (os.getcwd, ())

    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps({**model, "extra": Evil()}))
    with pytest.raises(ValueError, match="not a plain SMPL model pickle: it refers to .*getcwd"):
        SMPLBody(evil)
    (tmp_path / "list.pkl").write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(ValueError, match="expected a pickled dict"):
        SMPLBody(tmp_path / "list.pkl")
    (tmp_path / "junk.pkl").write_bytes(b"not a pickle at all")
    with pytest.raises(ValueError, match="not a readable SMPL model pickle"):
        SMPLBody(tmp_path / "junk.pkl")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable .npz file"):
        SMPLBody(tmp_path / "junk.npz")
    (tmp_path / "model.obj").write_text("v 0 0 0\n")
    with pytest.raises(ValueError, match="unsupported SMPL model file type '.obj'"):
        SMPLBody(tmp_path / "model.obj")


def test_missing_file_or_variable_and_the_registry(npz_path, tmp_path, monkeypatch):
    monkeypatch.setattr(mgt.body, "_CACHE", {})
    monkeypatch.delenv(ENV_VAR, raising=False)
    with pytest.raises(FileNotFoundError, match=f"{ENV_VAR} is not set.*never downloads or ships"):
        get_body_model("smpl")
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "nope.pkl"))
    with pytest.raises(FileNotFoundError, match=f"nope.pkl: no such SMPL model file \\(from {ENV_VAR}\\)"):
        get_body_model("smpl")
    with pytest.raises(FileNotFoundError, match="nope.npz: no such SMPL model file; pass the path"):
        SMPLBody(tmp_path / "nope.npz")
    monkeypatch.setenv(ENV_VAR, str(npz_path))
    body = get_body_model("smpl")
    assert isinstance(body, SMPLBody) and body.path == npz_path and get_body_model("smpl") is body
