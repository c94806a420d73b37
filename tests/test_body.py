import numpy as np
import pytest
import torch

from mesh_ops import DRDecoder, encode
from mesh_ops.topology import connected_components, faces_hash
from mgt.body import BodyParams, get_body_model

# Pinned template topology: a change here means every cache, weight file and user mesh is invalid.
ANNY_N_VERTICES = 13348
ANNY_N_FACES = 26692
ANNY_TEMPLATE_HASH = "9ff7658671deb303-13348"


def test_template_topology_is_pinned(body):
    assert body.n_vertices == ANNY_N_VERTICES, f"template vertex count changed: {body.n_vertices}"
    assert body.faces.shape == (ANNY_N_FACES, 3), f"template face count changed: {body.faces.shape}"
    assert body.template_hash() == ANNY_TEMPLATE_HASH, (
        f"template faces changed: hash {body.template_hash()} != pinned {ANNY_TEMPLATE_HASH}"
    )
    assert body.template_hash().startswith(faces_hash(body.faces)[:16])
    assert connected_components(body.n_vertices, body.faces)[0] == 1


def test_index_map_points_into_the_full_anny_mesh(body):
    full = body._model.template_vertices.detach().numpy()
    assert len(full) == 13718 and len(body.index_map) == ANNY_N_VERTICES
    rest = body._model()["vertices"][0].detach().numpy()
    np.testing.assert_allclose(body.template_vertices, rest[body.index_map], atol=5e-7 + 1e-12)  # rounded to 1 um


def test_default_params_give_the_template_and_global_transform_applies(body):
    p = body.default_params(2)
    v = body.pose(p)
    assert v.shape == (2, ANNY_N_VERTICES, 3) and v.dtype == torch.float64
    np.testing.assert_allclose(v[0].numpy(), body.template_vertices, atol=5e-7 + 1e-12)  # rounded template
    height = body.template_vertices[:, 2].max() - body.template_vertices[:, 2].min()
    assert 1.4 < height < 2.0  # metres, Z up
    p.global_orient[1] = torch.tensor([0.0, 0.0, np.pi / 2], dtype=torch.float64)
    p.translation[1] = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    v = body.pose(p)
    t = body.template_vertices
    np.testing.assert_allclose(v[1].numpy(), np.stack([-t[:, 1], t[:, 0], t[:, 2]], 1) + [1, 2, 3], atol=1e-6)


def test_phenotype_and_bone_rotations_change_the_body(body):
    p = body.default_params(1)
    base = body.pose(p)
    p.phenotype[0, body.phenotype_labels.index("height")] = 1.0
    taller = body.pose(p)
    assert np.ptp(taller[0, :, 2].numpy()) > np.ptp(base[0, :, 2].numpy()) + 0.05
    p = body.default_params(1)
    p.bone_rotations[0, body.bone_labels.index("lowerleg01.L")] = torch.tensor([1.0, 0.0, 0.0])
    bent = body.pose(p)
    moved = np.linalg.norm((bent - base)[0].numpy(), axis=1)
    assert moved.max() > 0.1 and (moved < 1e-9).mean() > 0.5  # only the lower leg moves


def test_bad_params_raise(body):
    p = body.default_params(1)
    p.bone_rotations = torch.zeros(1, 3, 3)
    with pytest.raises(ValueError, match="bone_rotations must have shape"):
        body.pose(p)
    p = body.default_params(1)
    p.translation[0, 0] = float("nan")
    with pytest.raises(ValueError, match="translation contains NaN"):
        body.pose(p)
    with pytest.raises(ValueError, match="missing keys"):
        BodyParams.from_dict({"phenotype": [[0.5] * 6]})
    with pytest.raises(ValueError, match="unknown body model"):
        get_body_model("nope")


def test_params_dict_round_trip(body):
    p = body.default_params(2)
    p.bone_rotations.normal_()
    q = BodyParams.from_dict(p.to_dict())
    for key in ("phenotype", "bone_rotations", "global_orient", "translation"):
        assert torch.equal(getattr(p, key), getattr(q, key))


def random_bodies(body, count: int, seed: int, bone_sigma: float = 0.3) -> np.ndarray:
    """Random phenotypes, per-bone rotation noise (per-axis sigma in rad) and random global rotations."""
    g = torch.Generator().manual_seed(seed)
    p = body.default_params(count)
    p.phenotype = torch.rand(count, len(body.phenotype_labels), generator=g, dtype=torch.float64)
    p.bone_rotations = bone_sigma * torch.randn(count, len(body.bone_labels), 3, generator=g, dtype=torch.float64)
    p.global_orient = np.pi * (2 * torch.rand(count, 3, generator=g, dtype=torch.float64) - 1)
    return body.pose(p).numpy()


def test_dr_round_trip_on_50_posed_bodies(body):
    """Acceptance: mean vertex error <= 1 mm and max <= 1 cm over 50 bodies in random large poses."""
    verts = random_bodies(body, 50, seed=7)
    ref, faces = body.template_vertices, body.faces
    rec = DRDecoder(ref, faces)
    errors = []
    for chunk in np.array_split(verts, 5):
        out = rec.decode(encode(ref, faces, chunk), translation=chunk.mean(1))
        errors.append(np.linalg.norm(out - chunk, axis=-1))
    err = np.concatenate(errors)
    assert err.mean() <= 1e-3 and err.max() <= 1e-2, (err.mean(), err.max())


def test_skinning_weights_and_regions(body):
    w = body.skinning_weights()
    assert w.shape == (ANNY_N_VERTICES, len(body.bone_labels))
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-9)
    assert (w >= 0).all()
    regions = body.regions()
    parts = ["head", "neck", "torso", "pelvis", "upper_arm", "lower_arm", "hand", "upper_leg", "lower_leg", "foot"]
    cover = np.sum([regions[p] for p in parts], axis=0)
    assert (cover == 1).all(), "every template vertex belongs to exactly one body part"
    np.testing.assert_array_equal(regions["hand.L"] | regions["hand.R"], regions["hand"])
    t = body.template_vertices
    assert t[regions["head"], 2].mean() > t[regions["torso"], 2].mean() > t[regions["foot"], 2].mean()
    assert t[regions["hand.L"], 0].mean() * t[regions["hand.R"], 0].mean() < 0  # opposite sides
    # per vertex, by its dominant bone's name (a brute-force reference for the per-bone lookup)
    from mgt.body.base import REGION_PREFIXES

    rng = np.random.default_rng(0)
    for i in rng.choice(len(t), 300, replace=False):
        bone = str(body.bone_labels[int(w[i].argmax())])
        part = [p for p, pre in REGION_PREFIXES.items() if bone.split(".")[0].rstrip("0123456789-") in pre]
        assert [p for p in parts if regions[p][i]] == part, (i, bone)
        for side in ("L", "R"):
            if f"{part[0]}.{side}" in regions:
                assert regions[f"{part[0]}.{side}"][i] == bone.endswith("." + side), (i, bone, side)


def test_rest_offsets_are_skinned_and_joints_returned(body):
    p = body.default_params(2)
    p.bone_rotations[1, body.bone_labels.index("lowerarm01.L")] = torch.tensor([0.0, 0.0, 1.2])
    base, joints = body.pose_with_joints(p)
    assert joints.shape == (2, len(body.bone_labels), 3)
    offsets = torch.zeros(body.n_vertices, 3, dtype=torch.float64)
    offsets[:, 0] = 0.01
    shifted = body.pose(p, rest_offsets=offsets)
    # Anny's rest pose has small bone rotations relative to its bind pose, so offsets turn a little
    np.testing.assert_allclose((shifted - base)[0].numpy(), offsets.numpy(), atol=1e-3)
    moved = np.linalg.norm((shifted - base).numpy(), axis=2)
    assert np.abs(moved - 0.01).max() < 3e-3 and np.median(np.abs(moved - 0.01)) < 1e-6  # LBS blends shorten a few
    elbow = body.regions()["lower_arm.L"]
    turned = (shifted - base)[1].numpy()[elbow] @ np.array([1.0, 0.0, 0.0]) / 0.01
    assert turned.min() < 0.9  # the bent forearm carries its offsets round
    with pytest.raises(ValueError, match="rest_offsets: expected"):
        body.pose(p, rest_offsets=torch.zeros(5, 3))


def test_pose_vertices_equal_the_posed_mesh_rows(body, monkeypatch):
    """``pose_vertices``: the posed mesh's rows (values and gradients in phenotype and rotations), by Anny's subset
    path; the generic path (pose everything, take the rows) gives the same; bad indices are refused."""
    rng = np.random.default_rng(4)
    p = body.default_params(2)
    p.phenotype = torch.as_tensor(rng.uniform(0.0, 1.0, (2, len(body.phenotype_labels)))).requires_grad_(True)
    p.bone_rotations = torch.as_tensor(rng.normal(0.0, 0.3, (2, len(body.bone_labels), 3))).requires_grad_(True)
    p.global_orient = torch.as_tensor(rng.normal(0.0, 1.0, (2, 3)))
    p.translation = torch.as_tensor(rng.normal(0.0, 1.0, (2, 3)))
    idx = np.unique(rng.integers(0, body.n_vertices, 700))
    assert body._pose_subset(p.to(torch.float64), torch.as_tensor(idx)) is not None  # Anny's own path is taken
    want = body.pose(p)[:, idx]
    got = body.pose_vertices(p, idx)
    np.testing.assert_allclose(got.detach().numpy(), want.detach().numpy(), atol=1e-12)
    g = torch.as_tensor(rng.normal(size=tuple(want.shape)))
    g_want = torch.autograd.grad((want * g).sum(), [p.phenotype, p.bone_rotations])
    g_got = torch.autograd.grad((got * g).sum(), [p.phenotype, p.bone_rotations])
    for a, b in zip(g_got, g_want, strict=True):
        assert b.abs().max() > 0.1
        np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-10)
    monkeypatch.setattr(type(body), "_pose_subset", lambda self, params, index: None)
    np.testing.assert_allclose(body.pose_vertices(p, idx).detach().numpy(), want.detach().numpy(), atol=1e-12)
    for bad in ([body.n_vertices], [-1], [[0, 1]]):
        with pytest.raises(ValueError, match="index"):
            body.pose_vertices(p, bad)


def test_pose_vertices_with_a_constant_phenotype_reuse_only_that_phenotype(body):
    """A phenotype without gradient keeps its blend shapes between calls: repeated calls give the posed rows and
    the rotations' gradients exactly, and another phenotype (or batch) is posed afresh, not from the kept one."""
    rng = np.random.default_rng(5)
    idx = np.unique(rng.integers(0, body.n_vertices, 500))
    ph = [torch.as_tensor(rng.uniform(0.0, 1.0, (1, len(body.phenotype_labels)))) for _ in range(2)]
    for k in (0, 0, 1, 0):  # the same phenotype twice, another, the first again
        p = body.default_params(1)
        p.phenotype = ph[k].clone()
        p.bone_rotations = torch.as_tensor(rng.normal(0.0, 0.3, (1, len(body.bone_labels), 3))).requires_grad_(True)
        want = body.pose(p)[:, idx]
        got = body.pose_vertices(p, idx)
        np.testing.assert_allclose(got.detach().numpy(), want.detach().numpy(), atol=1e-12)
        g = torch.as_tensor(rng.normal(size=tuple(want.shape)))
        (g_want,) = torch.autograd.grad((want * g).sum(), [p.bone_rotations])
        (g_got,) = torch.autograd.grad((got * g).sum(), [p.bone_rotations])
        np.testing.assert_allclose(g_got.numpy(), g_want.numpy(), atol=1e-10)
    two = body.default_params(2)
    two.phenotype = torch.cat(ph)
    np.testing.assert_allclose(body.pose_vertices(two, idx).numpy(), body.pose(two)[:, idx].numpy(), atol=1e-12)


def test_rest_model_and_forward_kinematics_equal_annys(body):
    """``AnnyBody.rest_model`` / ``bone_transforms`` against Anny's own ``get_rest_model`` / ``get_bone_transforms``
    (values and gradients in phenotype, bone rotations and a root translation; a batch-1 rest model broadcast), and
    ``pose_all_vertices`` against Anny's own forward pass."""
    from mgt.body.anny_keypoints import pose_inputs

    m = body._model
    rng = np.random.default_rng(7)
    phen = torch.as_tensor(rng.uniform(0.0, 1.0, (3, len(body.phenotype_labels)))).requires_grad_(True)
    rot = torch.as_tensor(rng.normal(0.0, 0.4, (3, len(body.bone_labels), 3))).requires_grad_(True)
    shift = torch.as_tensor(rng.normal(0.0, 0.5, (3, 3))).requires_grad_(True)

    def inputs():
        pose, ph, local, facial = m.get_tensor_inputs(pose_inputs(rot), phen, None, None)
        pose = torch.cat([torch.cat([pose[:, :1, :3, :3], (pose[:, 0, :3, 3] + shift)[:, None, :, None]], -1),
                          pose[:, :1, 3:]], -2)
        return torch.cat([pose, pose_inputs(rot)[:, 1:]], 1), m._get_phenotype_blendshape_coefficients(ph, local,
                                                                                                        facial)

    pose, coeffs = inputs()
    ours_p, ours_v = body.rest_model(coeffs)
    theirs = m.get_rest_model(coeffs)
    np.testing.assert_allclose(ours_p.detach().numpy(), theirs["rest_bone_poses"].detach().numpy(), atol=1e-14)
    np.testing.assert_allclose(ours_v.detach().numpy(), theirs["rest_vertices"].detach().numpy(), atol=1e-14)
    for rest in (ours_p, ours_p[:1]):
        t_ours, w_ours = body.bone_transforms(pose, rest)
        t_theirs, w_theirs = m.get_bone_transforms(pose, rest)
        np.testing.assert_allclose(t_ours.detach().numpy(), t_theirs.detach().numpy(), atol=1e-12)
        np.testing.assert_allclose(w_ours.detach().numpy(), w_theirs.detach().numpy(), atol=1e-12)
    g = torch.as_tensor(rng.normal(size=tuple(t_ours.shape)))
    leaves = [phen, rot, shift]
    g_ours = torch.autograd.grad((body.bone_transforms(*inputs()[:1], body.rest_model(inputs()[1])[0])[0] * g).sum(),
                                 leaves)
    g_theirs = torch.autograd.grad((m.get_bone_transforms(inputs()[0], m.get_rest_model(inputs()[1])["rest_bone_poses"])
                                    [0] * g).sum(), leaves)
    for a, b in zip(g_ours, g_theirs, strict=True):
        assert b.abs().max() > 0.01
        np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-10)
    p = body.default_params(3)
    p.phenotype, p.bone_rotations = phen.detach(), rot.detach()
    with torch.no_grad():
        want = m(pose_parameters=pose_inputs(rot.detach()), phenotype_kwargs=phen.detach())["vertices"]
        got = body.pose_all_vertices(p)[0]
    assert got.shape == want.shape == (3, 13718, 3)
    np.testing.assert_allclose(got.numpy(), want.numpy(), atol=1e-12)


def test_building_posing_and_fitting_import_no_compiler_stack():
    """Start-up of a command (``mgt.cli.startup`` on, as the ``mgt`` entry point has it): building Anny, posing and
    a keypoint fit never import torch._dynamo (1.3 s), Warp (0.5 s) or sympy (0.4 s) - roma's import, Anny's Warp
    skinning, roma.Rigid's broadcasting and torch.optim each would."""
    import subprocess
    import sys

    code = """
from mgt.cli import startup
assert startup.activate()
import sys, numpy as np, torch
from mgt.body import get_body_model
from mgt.fitting.fit import fit_body
from mgt.fitting.problem import body_keypoints
from mgt.render.camera import Camera
body = get_body_model("anny")
p = body.default_params(1)
p.bone_rotations[0, body.bone_labels.index("upperarm01.L")] = torch.tensor([0.0, 0.0, 0.8])
cam = Camera.look_at(eye=[0.0, -4.0, 1.0], target=[0.0, 0.0, 0.9], width=160, height=160, fov_deg=40)
uv, _ = cam.project(body_keypoints(body, p)[0].numpy())
kp = np.concatenate([uv, np.ones((17, 1))], axis=1)
params, info = fit_body(kp, cam, body)
assert info["reprojection_px"] < 3.0, info["reprojection_px"]
print("LOADED", [m for m in ("torch._dynamo", "warp", "sympy") if m in sys.modules])
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "LOADED []" in out.stdout, out.stdout
