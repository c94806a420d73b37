"""mgt.avatar: skinning, weights, the rig, the rigged GLB, UVs, the texture, OBJ, rest pose and motions."""

import numpy as np
import pytest
import torch

from mgt.avatar.rig import Rig, body_rig, rigid_inverse
from mgt.avatar.rigged import Animation, Skin, read_rigged_glb, write_rigged_glb
from mgt.avatar.skinning import blend, skin, unskin, unskin_dense
from mgt.avatar.texture import push_pull, sample_texture, texel_surface
from mgt.avatar.uv import split_seams, template_corner_uvs
from mgt.avatar.weights import (
    clothing_weights,
    dense_weights,
    merge_influences,
    mobility,
    seam_vertices,
    top_influences,
)


def _rot_z(deg):
    a = np.radians(deg)
    m = np.eye(4)
    m[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return m


def _translate(x, y, z):
    m = np.eye(4)
    m[:3, 3] = [x, y, z]
    return m


# ---------------------------------------------------------------------------------------------------- skinning


def test_two_bone_chain_by_hand():
    # bone 0 at the origin, bone 1 at (0, 1, 0); bone 1 turns 90 degrees about z at its head
    rest = np.stack([np.eye(4), _translate(0, 1, 0)])
    posed = np.stack([np.eye(4), _translate(0, 1, 0) @ _rot_z(90)])
    rig = Rig(("a", "b"), np.array([-1, 0]), rest, posed)
    s = rig.skinning_transforms()
    v = np.array([[0.0, 2.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.5, 0.0]])
    joints = np.array([[1, 0], [1, 0], [0, 1]])
    weights = np.array([[1.0, 0.0], [0.5, 0.5], [1.0, 0.0]])
    out = skin(v, joints, weights, s)
    # fully on bone 1: (0, 2) is 1 above the joint -> rotated to (-1, 1); half and half: the mean of (0, 2) and that
    np.testing.assert_allclose(out, [[-1.0, 1.0, 0.0], [-0.5, 1.5, 0.0], [0.0, 0.5, 0.0]], atol=1e-12)
    np.testing.assert_allclose(unskin(out, joints, weights, s), v, atol=1e-12)
    np.testing.assert_allclose(blend(joints, weights, s)[0], s[1])
    np.testing.assert_allclose(unskin_dense(out, dense_weights(joints, weights, 2), s), v, atol=1e-12)


def test_unskin_rejects_singular_blends():
    t = np.stack([np.eye(4), np.diag([-1.0, -1.0, 1.0, 1.0])])  # 180 degrees apart: half/half is singular
    with pytest.raises(ValueError, match="singular"):
        unskin(np.zeros((1, 3)), np.array([[0, 1]]), np.array([[0.5, 0.5]]), t)
    with pytest.raises(ValueError, match="joints"):
        skin(np.zeros((1, 3)), np.array([[0, 5]]), np.array([[0.5, 0.5]]), t)


def test_rigid_inverse():
    m = _translate(1, 2, 3) @ _rot_z(30)
    np.testing.assert_allclose(rigid_inverse(m) @ m, np.eye(4), atol=1e-12)


# ---------------------------------------------------------------------------------------------------- weights


def test_top_influences_by_hand():
    w = np.array([[0.1, 0.2, 0.3, 0.05, 0.35], [0.0, 1.0, 0.0, 0.0, 0.0]])
    j, k = top_influences(w, 4)
    assert j.tolist() == [[4, 2, 1, 0], [1, 0, 0, 0]]
    np.testing.assert_allclose(k[0], np.array([0.35, 0.3, 0.2, 0.1]) / 0.95)
    np.testing.assert_allclose(k[1], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(dense_weights(j, k, 5)[1], w[1])
    with pytest.raises(ValueError, match="non-negative"):
        top_influences(-w)


def test_mobility_ramp():
    m = mobility(np.array([0.0, 0.03, 0.055, 0.08, 0.2]))
    np.testing.assert_allclose(m, [0.0, 0.0, 0.5, 1.0, 1.0])


def _two_tubes(gap):
    """Two parallel strips of a grid (x = -gap/2 - 0.1 .. -gap/2 and mirrored), z 0..0.4, 2 cm spacing; left on joint
    0, right on joint 1; faces within each strip only (like two legs in the template topology)."""
    zs = np.arange(0.0, 0.41, 0.02)
    xs = np.arange(0.0, 0.101, 0.02)
    verts, faces, weights = [], [], []
    for side, x0 in ((0, -gap / 2 - 0.1), (1, gap / 2)):
        base = len(verts)
        for z in zs:
            for x in xs:
                verts.append([x0 + x, 0.0, z])
                weights.append([1.0, 0.0] if side == 0 else [0.0, 1.0])
        nx = len(xs)
        for i in range(len(zs) - 1):
            for k in range(nx - 1):
                a = base + i * nx + k
                faces += [[a, a + 1, a + nx + 1], [a, a + nx + 1, a + nx]]
    return np.array(verts), np.array(faces), np.array(weights)


def test_clothing_weights_join_touching_limbs():
    v, f, w = _two_tubes(gap=0.01)
    body = v.copy()
    body[:, 1] -= 0.0  # the body under the garment: same place
    same = clothing_weights(w, v, body, f)
    np.testing.assert_array_equal(same, w)  # skin-tight: the body's weights exactly
    clothed = v + [0.0, 0.1, 0.0]  # a loose garment (10 cm off the body) over both strips
    out = clothing_weights(w, clothed, body, f)
    assert np.all(out >= 0) and np.allclose(out.sum(1), 1.0)
    inner_left = np.argmin(np.abs(v[:, 0] + 0.005) + np.abs(v[:, 2] - 0.2))  # the left strip's inner edge
    outer_left = np.argmin(np.abs(v[:, 0] + 0.105) + np.abs(v[:, 2] - 0.2))
    assert 0.25 < out[inner_left, 1] < 0.75  # mixes in the other limb across the gap
    assert out[outer_left, 1] < out[inner_left, 1]  # less so away from it
    far = clothing_weights(w, clothed, body, f, radius_m=0.005)  # no links across the gap: each keeps its own
    np.testing.assert_allclose(far, w, atol=1e-9)


def test_min_mobility_smooths_skin_tight_weights():
    """A skin-tight strip whose weights step from joint 0 to joint 1 at mid-height: with the floor 0 the weights
    stay exactly; with a floor the step is smoothed (the largest jump along an edge shrinks), rows stay
    non-negative and sum to 1, and far from the step nothing changes much."""
    from mesh_ops.topology import unique_edges

    v, f, _ = _two_tubes(gap=0.01)
    left = v[:, 0] < 0
    v, f = v[left], f[(f < left.sum()).all(1)]
    w = np.where(v[:, 2:3] < 0.2, [[1.0, 0.0]], [[0.0, 1.0]])
    np.testing.assert_array_equal(clothing_weights(w, v, v, f), w)
    out = clothing_weights(w, v, v, f, tau=150.0, min_mobility=0.1)
    assert np.all(out >= 0) and np.allclose(out.sum(1), 1.0)
    e = unique_edges(f)
    jump = lambda x: np.abs(x[e[:, 0], 0] - x[e[:, 1], 0]).max()  # noqa: E731
    assert jump(w) == 1.0 and jump(out) < 0.5
    ends = (v[:, 2] < 0.01) | (v[:, 2] > 0.39)
    assert np.abs(out[ends] - w[ends]).max() < 0.2
    with pytest.raises(ValueError, match="min_mobility"):
        clothing_weights(w, v, v, f, min_mobility=1.5)


def test_clothing_weights_per_vertex_floor_matches_the_full_solve():
    """A per-vertex floor: the rows without mobility keep their weights exactly; the others equal a dense solve of
    the whole system ``(I + tau diag(a) (I - D^-1 A)) W = W0`` (the function solves the mobile rows only)."""
    from mesh_ops.topology import unique_edges

    v, f, _ = _two_tubes(gap=0.01)
    left = v[:, 0] < 0
    v, f = v[left], f[(f < left.sum()).all(1)]
    w = np.where(v[:, 2:3] < 0.2, [[1.0, 0.0]], [[0.0, 1.0]])
    floor = np.where(np.abs(v[:, 2] - 0.2) < 0.05, 0.3, 0.0)  # a band across the step only
    out = clothing_weights(w, v, v, f, min_mobility=floor)
    np.testing.assert_array_equal(out[floor == 0], w[floor == 0])
    assert np.abs(out[floor > 0] - w[floor > 0]).max() > 0.1  # the band is smoothed
    e = unique_edges(f)
    length = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    adj = np.zeros((len(v), len(v)))
    adj[e[:, 0], e[:, 1]] = adj[e[:, 1], e[:, 0]] = np.exp(-(length / (2.0 * length.mean())) ** 2)
    lap = np.eye(len(v)) - adj / adj.sum(1, keepdims=True)
    want = np.linalg.solve(np.eye(len(v)) + 50.0 * np.diag(floor) @ lap, w)
    np.testing.assert_allclose(out, want, atol=1e-12)
    with pytest.raises(ValueError, match="min_mobility"):
        clothing_weights(w, v, v, f, min_mobility=np.zeros(3))


def test_merge_influences_by_hand():
    """Five bones on one vertex: bone 3 moves exactly like bone 0 (a pelvis and the spine), bone 2 like bone 1 (a
    twist bone and its limb). Merging keeps the skinned vertex exactly in every pose where they move alike, where
    the 4 largest, renormalised, move it; a vertex with at most 4 influences keeps them exactly."""
    poses = []
    for p in range(4):  # the stress poses, and a pose (the last) the merge is not judged in
        still = np.eye(4)
        limb = _translate(0.0, 0.5, 0.0) @ _rot_z(25.0 * (p + 1)) @ _translate(0.0, -0.5, 0.0)
        other = _translate(0.05 * (p + 1), 0.0, 0.1 * p)
        poses.append(np.stack([still, limb, limb, still, other]))
    poses = np.stack(poses)  # (4, 5, 4, 4)
    w = np.array([[0.3, 0.25, 0.2, 0.1, 0.15], [0.5, 0.5, 0.0, 0.0, 0.0]])
    rest = np.array([[0.2, 1.0, 0.1], [0.0, 0.3, 0.0]])
    j, k = merge_influences(w, rest, poses[:3])
    assert j.shape == (2, 4) and np.all((k > 0).sum(1) <= 4) and np.allclose(k.sum(1), 1.0) and np.all(k >= 0)
    dense = dense_weights(j, k, 5)
    assert np.isclose(dense[0, 0] + dense[0, 3], 0.4) and np.isclose(dense[0, 1] + dense[0, 2], 0.45)
    np.testing.assert_allclose(dense[0, 4], 0.15)  # the bone that moves on its own keeps its weight
    np.testing.assert_allclose(dense[1], w[1])
    jt, kt = top_influences(w)
    all_j = np.tile(np.arange(5), (2, 1))
    for s in poses:
        want = skin(rest, all_j, w, s)
        np.testing.assert_allclose(skin(rest, j, k, s), want, atol=1e-12)
    assert np.linalg.norm(skin(rest, jt, kt, poses[3]) - skin(rest, all_j, w, poses[3]), axis=1)[0] > 0.01
    with pytest.raises(ValueError, match="transforms"):
        merge_influences(w, rest, poses[:, :3])
    with pytest.raises(ValueError, match="rest_vertices"):
        merge_influences(w, rest[:1], poses)


def test_seam_vertices_find_where_skinning_stretches():
    """A strip whose weights step from bone 0 to bone 1 at mid-height, bone 1 folding 150 degrees about an axis
    off the strip (a joint inside the body): the faces across the step stretch, the ends do not; a rigid motion of
    both bones marks nothing; the rings grow the set."""
    from scipy.spatial.transform import Rotation

    v, f, _ = _two_tubes(gap=0.01)
    left = v[:, 0] < 0
    v, f = v[left], f[(f < left.sum()).all(1)]
    on_one = v[:, 2] >= 0.2
    joints = np.stack([on_one.astype(np.int64), np.zeros(len(v), np.int64)], axis=1)
    weights = np.stack([np.ones(len(v)), np.zeros(len(v))], axis=1)
    fold = np.eye(4)
    fold[:3, :3] = Rotation.from_rotvec([np.radians(150.0), 0.0, 0.0]).as_matrix()
    pivot = np.array([0.0, 0.06, 0.2])
    fold[:3, 3] = pivot - fold[:3, :3] @ pivot
    poses = np.stack([np.stack([np.eye(4), fold])])
    marked = seam_vertices(v, f, v, joints, weights, poses, ratio=2.0, rings=0)
    assert marked.any() and np.all(np.abs(v[marked, 2] - 0.2) < 0.03)
    grown = seam_vertices(v, f, v, joints, weights, poses, ratio=2.0, rings=2)
    assert grown.sum() > marked.sum() and np.all(grown[marked])
    rigid = np.stack([np.stack([fold, fold])])
    assert not seam_vertices(v, f, v, joints, weights, rigid).any()
    with pytest.raises(ValueError, match="ratio"):
        seam_vertices(v, f, v, joints, weights, poses, ratio=1.0)


# ---------------------------------------------------------------------------------------------------- the body


@pytest.fixture(scope="module")
def scene(body):
    """A dressed body (top and knee skirt from mgt.data.clothing) in a stride, a camera and a rendered photo."""
    from mgt.data.clothing import outfit_offsets
    from mgt.render.camera import Camera
    from mgt.render.raycast import render

    p = body.default_params()
    i = body.bone_labels.index
    p.bone_rotations[0, i("upperleg01.L")] = torch.tensor([-0.45, 0.0, 0.0])
    p.bone_rotations[0, i("upperleg01.R")] = torch.tensor([0.3, 0.0, 0.0])
    p.bone_rotations[0, i("lowerarm01.R")] = torch.tensor([0.6, 0.0, 0.0])
    p.global_orient[0] = torch.tensor([0.0, 0.0, 0.3])
    p.translation[0] = torch.tensor([0.1, 0.0, 0.9])
    offsets, _ = outfit_offsets(body, p.phenotype[0].numpy(), {"garments": ["top", "skirt"]})
    with torch.no_grad():
        naked = body.pose(p)[0].numpy()
        clothed = body.pose(p, rest_offsets=torch.as_tensor(offsets))[0].numpy()
    cam = Camera.look_at(eye=[0.3, -3.0, 1.0], target=[0.1, 0.0, 0.9], fov_deg=40, width=240, height=320)
    tv = body.template_vertices
    albedo = np.stack([0.5 + 0.4 * np.sin(tv[:, 2] * 12), 0.5 + 0.4 * np.sin(tv[:, 0] * 9 + 1),
                       0.5 + 0.4 * np.cos(tv[:, 1] * 11)], axis=1)
    shot = render(clothed, body.faces, cam, supersample=1)
    fid = np.maximum(shot.face_id, 0)
    alb = np.einsum("hwk,hwkc->hwc", shot.bary.astype(np.float64), albedo[body.faces[fid]])
    image = (np.where(shot.mask[..., None], alb, 0.0) * 255 + 0.5).astype(np.uint8)
    return {"params": p, "naked": naked, "clothed": clothed, "camera": cam, "image": image, "mask": shot.mask,
            "face_id": shot.face_id, "bary": shot.bary}


def test_limit_poses_stay_within_the_joint_limits(body):
    from mgt.avatar.rig import limit_poses
    from mgt.body.skeleton import within_limits

    poses = limit_poses(body, 8, seed=0)
    assert poses.shape == (8, len(body.bone_labels), 3)
    assert np.all(within_limits(body, poses))
    np.testing.assert_array_equal(poses, limit_poses(body, 8, seed=0))  # the same poses every call
    i = body.bone_labels.index
    assert np.abs(poses[:, i("upperleg01.L")] - poses[:, i("upperleg01.R")]).max() > 0.5  # the sides apart
    with pytest.raises(ValueError, match="count"):
        limit_poses(body, 0)


def test_rig_reproduces_the_body_models_posing(body, scene):
    rig = body_rig(body, scene["params"])
    m = body._model
    phen = scene["params"].phenotype
    with torch.no_grad():
        _, ph, local, facial = m.get_tensor_inputs(torch.zeros(1, len(body.bone_labels), 4, 4), phen, None, None)
        _, rest = body.rest_model(m._get_phenotype_blendshape_coefficients(ph, local, facial))
    rest = rest[0].numpy()[body.index_map]
    w = body.skinning_weights()
    all_joints = np.tile(np.arange(len(body.bone_labels)), (len(w), 1))
    out = skin(rest, all_joints, w, rig.skinning_transforms())
    np.testing.assert_allclose(out, scene["naked"], atol=1e-9)
    assert rig.names[0] == "root" and rig.parents[0] == -1 and (rig.parents[1:] < np.arange(1, rig.n_joints)).all()


@pytest.fixture(scope="module")
def avatar(body, scene):
    from mgt.avatar.build import build_avatar

    return build_avatar(body, scene["params"], scene["clothed"], body_vertices=scene["naked"], camera=scene["camera"],
                        image=scene["image"], mask=scene["mask"], texture_size=512)


def test_avatar_weights_and_rest_pose_round_trip(avatar, body, scene):
    assert avatar.joints.shape == (body.n_vertices, 4) and avatar.weights.shape == (body.n_vertices, 4)
    assert ((avatar.weights > 0).sum(1) <= 4).all() and np.all(avatar.weights >= 0)
    np.testing.assert_allclose(avatar.weights.sum(1), 1.0, atol=1e-12)
    transforms = avatar.rig.skinning_transforms()
    again = skin(avatar.rest_vertices, avatar.joints, avatar.weights, transforms)
    assert np.abs(again - scene["clothed"]).max() < 1e-4  # unpose, then re-pose: the reconstructed mesh
    assert avatar.report["roundtrip_max_m"] < 1e-9
    # skin-tight vertices keep the body's main bone; the skirt between the knees blends both legs
    near = np.linalg.norm(scene["clothed"] - scene["naked"], axis=1) < 0.005
    main = body.skinning_weights().argmax(1)
    assert (avatar.joints[near, 0] == main[near]).mean() > 0.97
    dense = dense_weights(avatar.joints, avatar.weights, len(body.bone_labels))
    legs = [body.bone_labels.index(b) for b in ("upperleg01.L", "upperleg02.L", "lowerleg01.L")]
    legs_r = [body.bone_labels.index(b) for b in ("upperleg01.R", "upperleg02.R", "lowerleg01.R")]
    skirt = np.linalg.norm(scene["clothed"] - scene["naked"], axis=1) > 0.05
    both = (dense[:, legs].sum(1) > 0.1) & (dense[:, legs_r].sum(1) > 0.1)
    assert (both & skirt).sum() > 50


def test_reposing_a_skirt_does_not_tear_it(avatar, body, scene):
    """Pose the avatar into another stride. The skirt is the two leg tubes pushed onto a bell, touching along the
    mid-plane: with the body's own weights its halves split apart between the legs (tens of cm); with the
    diffused weights they stay together, and few faces stretch over 3x (<= 0.5 %)."""
    from scipy.spatial import cKDTree

    from mgt.avatar.rig import bone_poses, global_transform

    p = scene["params"]
    rot = p.bone_rotations[0].numpy().copy()
    i = body.bone_labels.index
    rot[i("upperleg01.L")] = [0.5, 0.0, 0.0]
    rot[i("upperleg01.R")] = [-0.6, 0.0, 0.0]
    rest, posed = bone_poses(body, p.phenotype[0].numpy(), rot)
    g = global_transform(p.global_orient[0].numpy(), p.translation[0].numpy())
    s = (g @ posed) @ rigid_inverse(rest)
    clothed, f = scene["clothed"], body.faces
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    w = body.skinning_weights()
    left = w[:, [b.endswith(".L") for b in body.bone_labels]].sum(1) > 0.5
    right = w[:, [b.endswith(".R") for b in body.bone_labels]].sum(1) > 0.5
    loose = np.flatnonzero(np.linalg.norm(clothed - scene["naked"], axis=1) > 0.03)
    pairs = loose[np.array(sorted(cKDTree(clothed[loose]).query_pairs(0.015)))]
    seam = pairs[(left[pairs[:, 0]] & right[pairs[:, 1]]) | (right[pairs[:, 0]] & left[pairs[:, 1]])]
    assert len(seam) >= 3  # left and right halves of the skirt touching

    def figures(v):
        a = np.linalg.norm(clothed[e[:, 0]] - clothed[e[:, 1]], axis=1)
        b = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
        stretched = (b > 3 * np.maximum(a, 1e-6)).reshape(3, -1).any(0).mean()
        return stretched, np.linalg.norm(v[seam[:, 0]] - v[seam[:, 1]], axis=1).max()

    ours, gap = figures(skin(avatar.rest_vertices, avatar.joints, avatar.weights, s))
    j, wj = top_influences(w)
    plain_rest = unskin(clothed, j, wj, avatar.rig.skinning_transforms())
    _, plain_gap = figures(skin(plain_rest, j, wj, s))
    assert ours <= 0.005
    assert gap < 0.05 and plain_gap > 0.2  # measured: 2 cm against 58 cm


def test_sitting_with_the_arms_raised_stretches_few_faces(avatar, body, scene):
    """Pose the skirted avatar into a deep sit with the arms raised forward (far from its stride). With session
    20's weights (the 4 largest influences, no seam smoothing) 0.58 % of the faces stretch over 3x (the body's own
    skinning in the generator: 0.54 %); with the merged influences and the smoothed seams 0.21 % (measured;
    the merge alone 0.30 %, the seams alone 0.47 %): this fails if either lever is removed."""
    from mgt.avatar.build import build_avatar
    from mgt.avatar.rig import bone_poses, global_transform

    p = scene["params"]
    rot = p.bone_rotations[0].numpy().copy()
    i = body.bone_labels.index
    for side in "LR":
        rot[i(f"upperleg01.{side}")] = [-1.8, 0.0, 0.0]
        rot[i(f"lowerleg01.{side}")] = [1.5, 0.0, 0.0]
        rot[i(f"upperarm01.{side}")] = [-2.0, 0.0, 0.0]
    rest, posed = bone_poses(body, p.phenotype[0].numpy(), rot)
    s = (global_transform(p.global_orient[0].numpy(), p.translation[0].numpy()) @ posed) @ rigid_inverse(rest)
    f = body.faces
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    base = np.linalg.norm(scene["clothed"][e[:, 0]] - scene["clothed"][e[:, 1]], axis=1)

    def stretched(av):
        v = skin(av.rest_vertices, av.joints, av.weights, s)
        return (np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1) > 3 * base).reshape(3, -1).any(0).mean()

    old = build_avatar(body, p, scene["clothed"], body_vertices=scene["naked"],
                       rig_cfg={"merge": False, "seam_floor": 0.0})
    assert avatar.report["seam_vertices"] > 0
    assert stretched(avatar) < 0.0025 and stretched(old) > 0.005


# ---------------------------------------------------------------------------------------------------- glTF


def test_rigged_glb_round_trip(avatar, tmp_path):
    from mgt.avatar.build import avatar_skin

    path = write_rigged_glb(tmp_path / "a.glb", avatar.vertices, avatar.faces, avatar_skin(avatar),
                            extras={"mgt": {"x": 1}})
    g = read_rigged_glb(path)
    np.testing.assert_array_equal(g.positions, avatar.vertices.astype(np.float32))  # exactly as reconstructed
    np.testing.assert_array_equal(g.faces, avatar.faces)
    np.testing.assert_array_equal(np.where(g.weights > 0, g.joints, 0), np.where(avatar.weights > 0, avatar.joints, 0))
    np.testing.assert_allclose(g.weights, avatar.weights, atol=1e-6)
    assert g.names == avatar.rig.names and (g.parents == avatar.rig.parents).all()
    np.testing.assert_allclose(g.node_world, avatar.rig.posed, atol=1e-5)
    # what a viewer shows: sum_k w_k node_world ibm p == p
    shown = skin(g.positions, g.joints, g.weights, g.node_world @ g.inverse_bind)
    np.testing.assert_allclose(shown, g.positions, atol=2e-5)
    assert g.extras == {"mgt": {"x": 1}} and g.uv is None and g.image_png is None


def test_rest_pose_glb_shows_the_posed_mesh_when_posed(avatar, tmp_path):
    from mgt.avatar.build import avatar_skin

    sk = avatar_skin(avatar, rest_pose=True)
    g = read_rigged_glb(write_rigged_glb(tmp_path / "r.glb", avatar.rest_vertices, avatar.faces, sk))
    np.testing.assert_allclose(g.node_world, avatar.rig.rest, atol=1e-5)
    posed = skin(g.positions, g.joints, g.weights, avatar.rig.posed @ g.inverse_bind)
    assert np.abs(posed - avatar.vertices).max() < 1e-4


def test_animation_channels_round_trip(avatar, tmp_path):
    from mgt.avatar.build import avatar_skin

    sk = avatar_skin(avatar, rest_pose=True)
    world = np.stack([avatar.rig.rest, avatar.rig.posed, avatar.rig.rest])
    anim = Animation(times=np.array([0.0, 0.5, 1.0]), world=world)
    g = read_rigged_glb(write_rigged_glb(tmp_path / "m.glb", avatar.rest_vertices, avatar.faces, sk, animation=anim))
    np.testing.assert_allclose(g.animation.times, anim.times, atol=1e-7)
    np.testing.assert_allclose(g.animation.world, world, atol=2e-5)
    with pytest.raises(ValueError, match="increasing"):
        write_rigged_glb(tmp_path / "x.glb", avatar.rest_vertices, avatar.faces, sk,
                         animation=Animation(times=np.array([0.0, 0.0]), world=world[:2]))


def test_rigged_glb_bad_inputs(avatar, tmp_path):
    from mgt.avatar.build import avatar_skin

    sk = avatar_skin(avatar)
    with pytest.raises(ValueError, match=".glb"):
        write_rigged_glb(tmp_path / "a.obj", avatar.vertices, avatar.faces, sk)
    bad = Skin(sk.names, sk.parents, sk.node_world, sk.inverse_bind, sk.joints, sk.weights * 2)
    with pytest.raises(ValueError, match="summing to 1"):
        write_rigged_glb(tmp_path / "a.glb", avatar.vertices, avatar.faces, bad)
    with pytest.raises(ValueError, match="texture_png: needs uv"):
        write_rigged_glb(tmp_path / "a.glb", avatar.vertices, avatar.faces, sk, texture_png=b"x")
    (tmp_path / "junk.glb").write_bytes(b"not a glb at all, no")
    with pytest.raises(ValueError, match="junk.glb"):
        read_rigged_glb(tmp_path / "junk.glb")


# ---------------------------------------------------------------------------------------------------- UVs, texture


def test_template_uvs_and_seams(body):
    c = template_corner_uvs(body)
    assert c.shape == (len(body.faces), 3, 2) and c.min() >= 0.0 and c.max() <= 1.0
    source, uv, faces = split_seams(body.faces, c, body.n_vertices)
    n = body.n_vertices
    assert (source[:n] == np.arange(n)).all() and len(source) > n
    np.testing.assert_array_equal(source[faces], body.faces)  # the same corners
    np.testing.assert_allclose(uv[faces], c, atol=1e-6)  # each corner its own UV
    # most of the mesh is one chart: a few percent of the vertices lie on seams
    assert len(source) - n < 0.15 * n


def test_texel_surface_by_hand():
    # one triangle covering the lower-left half of a 4 x 4 atlas (texel centres at (i + 0.5) / 4)
    c = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])
    face, bary = texel_surface(np.array([[0, 1, 2]]), c, 4)
    assert face[0, 0] == 0 and face[3, 3] == -1 and (face >= 0).sum() == 10
    # texel (row 0, col 0) has its centre at uv (0.125, 0.125): barycentric (0.75, 0.125, 0.125)
    np.testing.assert_allclose(bary[0, 0], [0.75, 0.125, 0.125], atol=1e-9)


def test_push_pull_fills_and_keeps():
    img = np.zeros((8, 8, 3))
    known = np.zeros((8, 8), bool)
    img[2, 2] = [1.0, 0.0, 0.0]
    img[5, 6] = [0.0, 0.0, 1.0]
    known[2, 2] = known[5, 6] = True
    out = push_pull(img, known)
    np.testing.assert_array_equal(out[known], img[known])
    assert np.isfinite(out).all() and (out.sum(2) > 0.99).all()  # every texel a blend of the two colours
    assert out[0, 0, 0] > out[0, 0, 2] and out[7, 7, 2] > out[7, 7, 0]  # nearer colour dominates


def test_texture_rerender_matches_the_photo(avatar, body, scene):
    """Re-render the textured mesh from the input camera: PSNR inside the mask against the photo (>= 25 dB)."""
    fid, bary, mask = scene["face_id"], scene["bary"].astype(np.float64), scene["mask"]
    uv = np.einsum("kc,kcd->kd", bary[mask], avatar.corner_uv[fid[mask]])
    got = sample_texture(avatar.texture, uv)
    want = scene["image"][mask].astype(np.float64) / 255.0
    psnr = 10 * np.log10(1.0 / np.mean((got - want) ** 2))
    assert psnr >= 25.0, psnr
    t = avatar.report["texture"]
    assert t["seen"] > 0.2 and t["mirrored"] > 0.0 and t["unreached"] == 0.0
    assert abs(t["seen"] + t["mirrored"] + t["diffused"] + t["unreached"] - 1.0) < 1e-9


def test_front_back_map_and_copy(avatar, body, scene):
    """The front/back map pairs opposite-facing vertices of one group straight through the body; baking with it
    copies seen colours onto unseen counterparts; the report carries the seen texels' mean colour."""
    from mesh_ops.normals import vertex_normals
    from mgt.avatar.texture import bake_texture, front_back_map

    tv = body.template_vertices
    regions = body.regions()
    groups = np.where(np.asarray(regions["torso"], bool), 0, -1)
    fb = front_back_map(tv, body.faces, groups)
    src = np.flatnonzero(fb >= 0)
    assert len(src) > 100 and (groups[src] == 0).all() and (groups[fb[src]] == 0).all()
    ny = vertex_normals(tv, body.faces)[:, 1]
    assert (ny[src] * ny[fb[src]] < 0).all()  # front <-> back
    assert np.linalg.norm((tv[src] - tv[fb[src]])[:, [0, 2]], axis=1).max() <= 0.03
    mean = np.asarray(avatar.report["texture"]["seen_mean_rgb"])
    assert mean.shape == (3,) and (mean >= 0).all() and (mean <= 1).all()
    tex, rep = bake_texture(scene["clothed"], body.faces, avatar.corner_uv, scene["camera"], scene["image"],
                            scene["mask"], size=256, mirror=body._mgt_mirror_map, front_back=fb)
    assert tex.shape == (256, 256, 3) and rep["front_back_vertices"] > 0.0
    _, rep0 = bake_texture(scene["clothed"], body.faces, avatar.corner_uv, scene["camera"], scene["image"],
                           scene["mask"], size=256, mirror=body._mgt_mirror_map, fill_min_facing=0.6)
    assert rep0["front_back_vertices"] == 0.0 and abs(rep0["seen"] - rep["seen"]) < 1e-12  # texel rules unchanged


def test_save_avatar_files(avatar, tmp_path):
    import trimesh

    from mgt.avatar.build import save_avatar

    files = save_avatar(avatar, tmp_path, rest_pose=True)
    assert {"avatar glb", "avatar_rest glb", "avatar obj", "avatar_rest obj", "avatar texture"} <= set(files)
    g = read_rigged_glb(files["avatar glb"])
    n = len(avatar.vertices)
    np.testing.assert_array_equal(g.positions[:n], avatar.vertices.astype(np.float32))
    assert g.uv is not None and g.image_png[:8] == b"\x89PNG\r\n\x1a\n"
    assert g.extras["mgt"]["bind"] == "posed" and len(g.extras["mgt"]["bone_rotations"]) == len(avatar.rig.names)
    mesh = trimesh.load(files["avatar obj"], process=False)
    assert mesh.visual.uv is not None and mesh.visual.material.image is not None
    assert mesh.visual.material.image.size == (512, 512)
    np.testing.assert_allclose(mesh.bounds, [avatar.vertices.min(0), avatar.vertices.max(0)], atol=1e-6)


# ---------------------------------------------------------------------------------------------------- motions


def test_named_motions_are_within_the_joint_limits(body):
    from mgt.avatar.motion import motion_names, motion_rotations
    from mgt.body.skeleton import within_limits

    assert {"walk", "wave", "squat", "kungfu"} <= set(motion_names())
    for name in ("walk", "wave", "squat"):
        rot = motion_rotations(body, name, fps=10)
        assert rot.shape[1:] == (len(body.bone_labels), 3) and len(rot) > 10
        assert within_limits(body, rot).all()
        assert np.abs(np.diff(rot, axis=0)).max() < 0.5  # smooth: < 0.5 rad per frame at 10 fps
    with pytest.raises(ValueError, match="unknown motion"):
        motion_rotations(body, "moonwalk")


def test_animating_with_the_fitted_pose_gives_the_reconstruction(avatar, body, tmp_path):
    """The Python API with pose parameters: one frame in the avatar's own fitted pose reproduces the reconstructed
    mesh from the rest-bound animated file (< 0.1 mm)."""
    from mgt.avatar.animate import animate_avatar
    from mgt.avatar.build import save_avatar

    files = save_avatar(avatar, tmp_path, obj=False)
    p = avatar.params
    res = animate_avatar(files["avatar glb"], np.asarray(p["bone_rotations"])[None], tmp_path / "same.glb",
                         body=body, global_orient=p["global_orient"], translation=p["translation"])
    g = read_rigged_glb(res["glb"])
    assert g.extras["mgt"]["bind"] == "rest" and g.image_png is not None and len(g.animation.times) == 1
    shown = skin(g.positions, g.joints, g.weights, g.animation.world[0] @ g.inverse_bind)
    n = len(avatar.vertices)
    assert np.abs(shown[:n] - avatar.vertices).max() < 1e-4
    # a named motion: every frame a valid pose, the texture carried over
    res = animate_avatar(files["avatar glb"], "wave", tmp_path / "wave.glb", fps=10, body=body)
    g = read_rigged_glb(res["glb"])
    assert res["frames"] == len(g.animation.times) > 10 and g.uv is not None
    with pytest.raises(ValueError, match="bone rotations"):
        animate_avatar(files["avatar glb"], np.zeros((2, 3)), tmp_path / "bad.glb", body=body)


_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Neck
    {
      OFFSET 0 40 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT Head
      {
        OFFSET 0 10 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET 0 15 0
        }
      }
    }
    JOINT LeftShoulder
    {
      OFFSET 5 35 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT LeftArm
      {
        OFFSET 12 0 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT LeftForeArm
        {
          OFFSET 28 0 0
          CHANNELS 3 Zrotation Xrotation Yrotation
          End Site
          {
            OFFSET 25 0 0
          }
        }
      }
    }
    JOINT RightShoulder
    {
      OFFSET -5 35 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT RightArm
      {
        OFFSET -12 0 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT RightForeArm
        {
          OFFSET -28 0 0
          CHANNELS 3 Zrotation Xrotation Yrotation
          End Site
          {
            OFFSET -25 0 0
          }
        }
      }
    }
  }
  JOINT LeftUpLeg
  {
    OFFSET 9 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftLeg
    {
      OFFSET 0 -42 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT LeftFoot
      {
        OFFSET 0 -40 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET 0 -5 14
        }
      }
    }
  }
  JOINT RightUpLeg
  {
    OFFSET -9 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT RightLeg
    {
      OFFSET 0 -42 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT RightFoot
      {
        OFFSET 0 -40 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET 0 -5 14
        }
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.1
"""


def _bvh_frame(values: dict) -> str:
    order = ["Hips"] * 6 + [j for j in ("Spine", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm",
                                        "RightShoulder", "RightArm", "RightForeArm", "LeftUpLeg", "LeftLeg",
                                        "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot") for _ in range(3)]
    row = [0.0] * len(order)
    row[1] = 90.0  # the hips 90 units up
    for (joint, k), v in values.items():
        row[order.index(joint) + k] = v
    return " ".join(f"{x:g}" for x in row) + "\n"


def test_bvh_retargeting_by_hand(body, tmp_path):
    from mgt.avatar.bvh import bvh_motion_world, read_bvh

    path = tmp_path / "clip.bvh"
    # frame 0: T-pose; frame 1: left thigh 45 degrees forward (about X); frame 2: left arm 80 degrees down (about Z)
    path.write_text(_BVH + _bvh_frame({}) + _bvh_frame({("LeftUpLeg", 1): -45.0})
                    + _bvh_frame({("LeftArm", 0): -80.0}))
    bvh = read_bvh(path)
    assert len(bvh.names) == 16 and bvh.motion.shape == (3, 6 + 15 * 3)
    world, fps = bvh_motion_world(body, np.full(len(body.phenotype_labels), 0.5), path)
    assert fps == pytest.approx(10.0) and world.shape == (3, len(body.bone_labels), 4, 4)
    i = body.bone_labels.index

    def direction(frame, a, b):
        d = world[frame, i(b), :3, 3] - world[frame, i(a), :3, 3]
        return d / np.linalg.norm(d)

    def angle(u, v):
        v = np.asarray(v, float) / np.linalg.norm(v)
        return np.degrees(np.arccos(np.clip(u @ v, -1, 1)))

    assert angle(direction(0, "upperarm01.L", "lowerarm01.L"), [1, 0, 0]) < 5  # T-pose: the arm sideways (+X)
    assert angle(direction(0, "upperleg01.L", "lowerleg01.L"), [0, 0, -1]) < 5
    # forward is -Y in the project's world: the thigh 45 degrees forward and down
    assert angle(direction(1, "upperleg01.L", "lowerleg01.L"), [0, -1, -1]) < 5
    assert angle(direction(1, "upperleg01.R", "lowerleg01.R"), [0, 0, -1]) < 5
    assert angle(direction(2, "upperarm01.L", "lowerarm01.L"), [np.cos(np.radians(80)), 0, -np.sin(np.radians(80))]) < 5
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n")
    with pytest.raises(ValueError, match="bad.bvh"):
        read_bvh(bad)


# ---------------------------------------------------------------------------------------------------- CLI


def test_cli_avatar_flags_fail_before_any_work(tmp_path, capsys):
    from mgt.cli.main import main

    mesh = tmp_path / "body.obj"
    mesh.write_text("v 0 0 0\n")
    assert main(["reconstruct", "photo.png", "--body", str(mesh), "--avatar", "--out", str(tmp_path / "o")]) == 2
    assert "need the body's parameters" in capsys.readouterr().err
    assert main(["reconstruct", "a.png", "b.png", "--rest-pose", "--out", str(tmp_path / "o")]) == 2
    assert "one image at a time" in capsys.readouterr().err


def test_cli_animate(avatar, tmp_path, capsys):
    from mgt.avatar.build import save_avatar
    from mgt.cli.main import main

    files = save_avatar(avatar, tmp_path, obj=False)
    out = tmp_path / "squat.glb"
    assert main(["animate", str(files["avatar glb"]), "--motion", "squat", "--fps", "5", "--out", str(out)]) == 0
    assert "squat" in capsys.readouterr().out and read_rigged_glb(out).animation is not None
    assert main(["animate", str(files["avatar glb"]), "--motion", "missing.bvh", "--out", str(out)]) == 2
    assert "no such BVH file" in capsys.readouterr().err
    assert main(["animate", str(files["avatar glb"]), "--motion", "moonwalk", "--out", str(out)]) == 2
    assert "unknown motion" in capsys.readouterr().err


def test_bad_avatar_inputs(body, scene):
    from mgt.avatar.build import build_avatar
    from mgt.avatar.texture import bake_texture

    with pytest.raises(ValueError, match="template topology"):
        build_avatar(body, scene["params"], np.zeros((10, 3)))
    with pytest.raises(ValueError, match="Anny"):
        body_rig(object(), scene["params"])
    with pytest.raises(ValueError, match="expected"):
        clothing_weights(np.ones((3, 2)) / 2, np.zeros((3, 3)), np.zeros((4, 3)), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="camera"):
        build_avatar(body, scene["params"], scene["clothed"], image=scene["image"])
    with pytest.raises(ValueError, match="rig_cfg"):
        build_avatar(body, scene["params"], scene["clothed"], rig_cfg={"seam_flor": 0.1})
    with pytest.raises(ValueError, match="image"):
        bake_texture(scene["clothed"], body.faces, template_corner_uvs(body), scene["camera"],
                     np.zeros((10, 10, 3), np.uint8))
