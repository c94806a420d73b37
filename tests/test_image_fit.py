"""Fit to the image: the silhouette lands on the mask, face and hands keep their shape, a bad mask changes nothing."""

import numpy as np
import pytest
import torch

from mgt.fitting.image_fit import ImageFitConfig, fit_operators, fit_to_image, iou, silhouette
from mgt.render.camera import Camera

# the defaults with fewer offset iterations; the translation stage keeps its 20 (with 10, a heavy cover term makes
# the offsets swell to make up for a depth the translation had not yet recovered: 3.9 cm left in depth)
FAST = ImageFitConfig(shape_iters=(20, 10))
# the robust-scale cases measure a scale's effect at the pre-2026-12-22 cover weight 1: at weight 5 the cover term
# alone already reaches much of their coat, and a scale's extra gain shrinks (measured 1.16x / 1.18x, not 1.9x / 1.5x)
SCALE_ONLY = dict(cover_weight=1.0)
# the fit before 2026-12-23: the silhouette moved the depth too, and only the IoU and the translation were checked
LEGACY = dict(keep_depth=False, max_depth_change_rel=1e9, scale_range=(1e-6, 1e6), max_stretched_share=1.0,
              max_keypoint_worsening_px=1e9)
# the robust-scale cases below were measured with the depth free (the translation then also covers some of a 12 px
# coat by coming nearer), without the stretch term and with free feet; they test how far each scale lets the offsets
# reach, so they keep those settings
COAT = ImageFitConfig(shape_iters=(20, 10), stretch_weight=0.0, exclude=("face", "hand"), **LEGACY)


@pytest.fixture(scope="module")
def setup(body):
    from mesh_ops.sampling import load_or_build_hierarchy
    from mgt.body.groups import vertex_groups

    hierarchy = load_or_build_hierarchy(body.template_vertices, body.faces, (4, 4))
    fixed = vertex_groups(body, FAST.exclude)
    ops = fit_operators(hierarchy, fixed, FAST.levels)
    v = body.template_vertices.astype(np.float64)
    K = np.array([[260.0, 0, 79.5], [0, 260, 79.5], [0, 0, 1]])
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # Z up -> y down, the body faces the camera (-Y)
    cam = Camera(K=K, R=R, t=-R @ v.mean(0) + np.array([0.0, 0.0, 3.2]), width=160, height=160)
    return ops, fixed, v, cam


def test_a_displaced_mesh_is_moved_back_onto_its_silhouette(setup, body):
    """Across the camera ray the silhouette places the mesh; along it (depth) only with ``keep_depth`` off (the
    pre-2026-12-23 behaviour) or by the keypoints (below)."""
    ops, _, v, cam = setup
    mask, _ = silhouette(v, body.faces, cam)
    moved = v + np.array([0.06, 0.15, 0.03])  # sideways, away from the camera (-> smaller), up
    fitted, rep = fit_to_image(moved, body.faces, cam, mask, ops, cfg=ImageFitConfig(shape_iters=(20, 10),
                               **LEGACY))
    assert rep["accepted"] and rep["iou_before"] < 0.8 and rep["iou_after"] > 0.95
    assert np.abs(fitted.mean(0) - v.mean(0)).max() < 0.03  # the translation is recovered (depth too)
    assert fitted.shape == v.shape and np.isfinite(fitted).all()
    sideways = v + np.array([0.06, 0.0, 0.03])  # across the ray only: the default fit recovers it
    fitted, rep = fit_to_image(sideways, body.faces, cam, mask, ops, cfg=FAST)
    assert rep["accepted"] and rep["iou_after"] > 0.93 and np.abs(fitted.mean(0) - v.mean(0)).max() < 0.02


def test_a_garment_mask_never_pulls_the_mesh_toward_the_camera_but_keypoints_move_its_depth(setup, body):
    """The hold-out failure: a coat's larger silhouette pulled the whole mesh nearer. With ``keep_depth`` the depth
    stays (the outline is taken by offsets); 2D keypoints of a body farther away move it there."""
    import cv2

    from mesh_ops.projection import project

    ops, _, v, cam = setup
    sil, _ = silhouette(v, body.faces, cam)
    coat = cv2.dilate(sil.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0  # 4 px wider all round
    centre = -cam.R.T @ cam.t
    dist = lambda x: np.linalg.norm(x.mean(0) - centre)  # noqa: E731
    legacy, rep0 = fit_to_image(v, body.faces, cam, coat, ops, cfg=ImageFitConfig(shape_iters=(20, 10),
                                **LEGACY))
    kept, rep = fit_to_image(v, body.faces, cam, coat, ops, cfg=FAST)
    assert rep["accepted"] and rep["iou_after"] > rep["iou_before"]
    assert abs(dist(kept) - dist(v)) < 0.01 < abs(dist(legacy) - dist(v))  # the old fit came nearer
    assert abs(rep["checks"]["depth_change_m"]) < 0.01
    # keypoints of the same body 15 cm farther away: the depth follows them
    regressor = body.keypoint_regressor()
    far = v + 0.15 * (v.mean(0) - centre) / dist(v)
    uv, _ = project(regressor @ far, cam.K, cam.R, cam.t)
    kp = np.c_[uv, np.ones(17)]
    mask_far, _ = silhouette(far, body.faces, cam)
    moved, rep = fit_to_image(v, body.faces, cam, mask_far, ops, keypoints=kp, regressor=regressor, cfg=FAST)
    # 15 cm is 1.6 sigma of the default prior (3 % of 3.2 m): the keypoints and the height move it part of the way
    assert rep["accepted"] and 0.03 < dist(moved) - dist(v) < 0.13
    from dataclasses import replace

    wide = replace(FAST, depth_sigma_rel=0.15)  # an estimate known to be rough: the image decides
    moved, rep = fit_to_image(v, body.faces, cam, mask_far, ops, keypoints=kp, regressor=regressor, cfg=wide)
    assert rep["accepted"] and dist(moved) - dist(v) > 0.11


def test_a_wider_mask_inflates_the_mesh_but_face_and_hands_keep_their_shape(setup, body):
    import cv2

    ops, fixed, v, cam = setup
    sil, _ = silhouette(v, body.faces, cam)
    coat = cv2.dilate(sil.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0  # a garment 3 px wider all round
    fitted, rep = fit_to_image(v, body.faces, cam, coat, ops, cfg=FAST)
    assert rep["accepted"] and rep["iou_after"] > rep["iou_before"] + 0.05
    after, _ = silhouette(fitted, body.faces, cam)
    assert (coat & ~after).sum() < 0.7 * (coat & ~sil).sum()  # much of the extra width is covered (not head, hands)
    from mesh_ops.topology import unique_edges

    e = unique_edges(body.faces)
    rigid = fixed[e[:, 0]] & fixed[e[:, 1]]
    length = lambda x: np.linalg.norm(x[e[rigid, 0]] - x[e[rigid, 1]], axis=1)  # noqa: E731
    free = ~rigid
    change = np.abs(length(fitted) / length(v) - 1)
    free_change = np.abs(np.linalg.norm(fitted[e[free, 0]] - fitted[e[free, 1]], axis=1)
                         / np.linalg.norm(v[e[free, 0]] - v[e[free, 1]], axis=1) - 1)
    assert np.median(change) < 0.01 and np.percentile(change, 95) < 0.05  # face and hands keep their shape
    assert np.median(change) < np.median(free_change)


def test_a_mask_that_does_not_fit_changes_nothing_and_says_why(setup, body):
    ops, _, v, cam = setup
    wrong = np.zeros((cam.height, cam.width), bool)
    wrong[5:25, 130:155] = True  # a small box away from the person
    fitted, rep = fit_to_image(v, body.faces, cam, wrong, ops, cfg=FAST)
    assert not rep["accepted"] and "hardly overlaps" in rep["reason"]
    np.testing.assert_array_equal(fitted, v)
    empty, rep = fit_to_image(v, body.faces, cam, np.zeros_like(wrong), ops, cfg=FAST)
    assert not rep["accepted"] and "empty" in rep["reason"]
    np.testing.assert_array_equal(empty, v)


def test_keypoints_and_warm_start(setup, body):
    from mesh_ops.projection import project

    ops, _, v, cam = setup
    mask, _ = silhouette(v, body.faces, cam)
    W = body.keypoint_regressor()
    uv, _ = project(W @ v, cam.K, cam.R, cam.t)
    kp = np.c_[uv, np.ones(17)]
    moved = v + np.array([0.04, 0.0, 0.0])
    fitted, rep = fit_to_image(moved, body.faces, cam, mask, ops, keypoints=kp, regressor=W, cfg=FAST)
    assert rep["accepted"] and "keypoints" in rep["stages"][-1]
    warm, rep2 = fit_to_image(moved, body.faces, cam, mask, ops, keypoints=kp, regressor=W, cfg=FAST,
                              warm=rep["state"])
    assert rep2["iou_after"] >= rep["iou_after"] - 0.01
    with pytest.raises(ValueError, match="regressor: needed with keypoints"):
        fit_to_image(moved, body.faces, cam, mask, ops, keypoints=kp, cfg=FAST)
    with pytest.raises(ValueError, match="mask: .* the camera is 160 x 160"):
        fit_to_image(moved, body.faces, cam, mask[:10], ops, cfg=FAST)


def test_config_values_are_checked():
    with pytest.raises(ValueError, match="same length"):
        ImageFitConfig(levels=(2, 1), shape_iters=(10,))
    with pytest.raises(ValueError, match="robust_px must be > 0"):
        ImageFitConfig(robust_px=0)
    with pytest.raises(ValueError, match="one scale > 0 per level"):
        ImageFitConfig(shape_robust_px=(20,))
    with pytest.raises(ValueError, match="pose_robust_px"):
        ImageFitConfig(pose_robust_px=-1)
    with pytest.raises(ValueError, match=r"cover_robust_px \(40.0,\): one scale > 0 per level"):
        ImageFitConfig(cover_robust_px=(40,))
    with pytest.raises(ValueError, match="cover_robust_px"):
        ImageFitConfig(cover_robust_px=(40, 0))


def test_a_coarse_robust_scale_reaches_a_garment_far_outside_the_body(setup, body):
    """A mask ~12 px wider than the mesh all round (a long coat): at 6 px the cover term saturates (Geman-McClure)
    and the fit stalls; a 20 px scale on the coarse level, balanced against the priors, reaches much farther."""
    from dataclasses import replace

    import cv2

    ops, _, v, cam = setup
    sil, _ = silhouette(v, body.faces, cam)
    coat = cv2.dilate(sil.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (25, 25))) > 0
    # the shape scale's effect alone: the cover term follows it (at weight 5 with its own 40 / 20 px scale it
    # reaches much of the coat whatever the shape scale: IoU 0.30 -> 0.70 vs 0.72)
    fits = {scales: fit_to_image(v, body.faces, cam, coat, ops, cfg=replace(COAT, shape_robust_px=scales,
                                                                               cover_robust_px=(), **SCALE_ONLY))[1]
            for scales in ((), (20.0, 6.0))}
    before = fits[()]["iou_before"]
    assert fits[(20.0, 6.0)]["iou_after"] - before > 1.3 * (fits[()]["iou_after"] - before)  # measured 1.9x


def test_a_wider_cover_scale_alone_reaches_farther_and_equal_scales_change_nothing(setup, body):
    """The same ~12 px coat: with every scale at 6 px the fit stalls; a 20 px scale on the cover term only (the
    outside and outline terms stay at 6 px) covers more of it. A cover scale equal to the others is the same fit."""
    from dataclasses import replace

    import cv2

    ops, _, v, cam = setup
    sil, _ = silhouette(v, body.faces, cam)
    coat = cv2.dilate(sil.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (25, 25))) > 0
    narrow6 = replace(COAT, shape_robust_px=(6.0, 6.0), **SCALE_ONLY)
    run = lambda **kw: fit_to_image(v, body.faces, cam, coat, ops, cfg=replace(narrow6, **kw))  # noqa: E731
    narrow, same, wide = run(cover_robust_px=()), run(cover_robust_px=(6.0, 6.0)), run(cover_robust_px=(20.0, 6.0))
    np.testing.assert_array_equal(narrow[0], same[0])
    before = narrow[1]["iou_before"]
    uncovered = [(coat & ~silhouette(x, body.faces, cam)[0]).sum() for x in (narrow[0], wide[0])]
    assert wide[1]["iou_after"] - before > 1.2 * (narrow[1]["iou_after"] - before)
    assert uncovered[1] < 0.9 * uncovered[0]  # measured 0.84x (IoU gain 1.5x)


def test_iou_of_masks():
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[:2] = True
    b[1:3] = True
    assert iou(a, b) == pytest.approx(4 / 12)
    assert iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool)) == 1.0


def test_reconstruct_fits_when_a_mask_is_given(tiny_sample, body, tmp_path):
    import json

    import torch

    from mgt.inference.api import Reconstructor
    from mgt.model import MGTNet, ModelConfig

    torch.manual_seed(0)
    model = MGTNet(ModelConfig(width=4, latent=8, heads=2, norm="instance", afen_width=4), body.template_vertices,
                   body.faces)
    rec = Reconstructor(model, body, source="test")
    s = tiny_sample
    cam = {"K": np.asarray(s["K"]).tolist(), "R": np.asarray(s["R"]).tolist(), "t": np.asarray(s["t"]).tolist()}
    mask = s["mask"] > 0
    plain = rec.reconstruct(s["image"], s["est_body_vertices"], camera=cam)
    assert plain.fit_info is None
    fitted = rec.reconstruct(s["image"], s["est_body_vertices"], camera=cam, mask=mask, fit_cfg=FAST)
    assert fitted.fit_info is not None and fitted.fit_info["iou_after"] >= fitted.fit_info["iou_before"]
    np.testing.assert_array_equal(fitted.network_vertices, plain.vertices)
    assert np.array_equal(fitted.faces, body.faces)
    no = rec.reconstruct(s["image"], s["est_body_vertices"], camera=cam, mask=mask, fit=False)
    np.testing.assert_array_equal(no.vertices, plain.vertices)
    files = fitted.save(tmp_path, image=s["image"], overlay=False)
    report = json.loads(files["report"].read_text())
    assert "iou_after" in report["fit"] and "state" not in report["fit"]


def test_a_mesh_already_on_its_mask_is_left_as_it_is(setup, body):
    """IoU 1.0 cannot improve: whatever the optimiser did, the check returns the input exactly."""
    ops, _, v, cam = setup
    mask, _ = silhouette(v, body.faces, cam)
    fitted, rep = fit_to_image(v, body.faces, cam, mask, ops, cfg=FAST)
    assert rep["iou_before"] == 1.0 and not rep["accepted"] and "did not improve" in rep["reason"]
    np.testing.assert_array_equal(fitted, v)


def test_articulation_turns_segments_about_their_joints_children_following():
    from mesh_ops.rotations import exp_so3
    from mgt.fitting.image_fit import articulate, segment_pivots

    # torso (column 0) -> upper (1) -> lower (2): three points fully in one segment, one shared point per joint
    base = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [0.5, 0, 0], [1.5, 0, 0]], dtype=torch.float64)
    w = torch.tensor([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0], [0, 0.5, 0.5]], dtype=torch.float64)
    parents = (-1, 0, 1)
    piv = torch.from_numpy(segment_pivots(base.numpy(), w.numpy(), parents))
    assert torch.allclose(piv[1], torch.tensor([0.5, 0, 0], dtype=torch.float64))  # the shared point = the joint
    assert torch.allclose(piv[2], torch.tensor([1.5, 0, 0], dtype=torch.float64))
    zero = torch.zeros(2, 3, dtype=torch.float64)
    assert torch.allclose(articulate(base, zero, w, piv, parents), base)
    quarter = torch.tensor([[0, 0, np.pi / 2], [0, 0, 0]], dtype=torch.float64)  # the upper segment, 90 deg about z
    out = articulate(base, quarter, w, piv, parents)
    assert torch.allclose(out[0], base[0])  # the torso stays
    assert torch.allclose(out[1], torch.tensor([0.5, 0.5, 0], dtype=torch.float64))  # turned about the joint
    assert torch.allclose(out[2], torch.tensor([0.5, 1.5, 0], dtype=torch.float64))  # the child follows
    assert torch.allclose(exp_so3(quarter)[1], torch.eye(3, dtype=torch.float64))
    rot = (0.3 * torch.randn(2, 3, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda r: articulate(base, r, w, piv, parents), (rot,))


def test_the_default_cover_term_covers_more_of_a_long_coat_than_the_old_one(setup, body):
    """The same ~12 px coat with the defaults (cover weight 5, its own 40 / 20 px scale) and with the cover term of
    before 2026-12-22 (weight 1, the shape scales): more of the coat ends inside the mesh, and the IoU rises more."""
    from dataclasses import replace

    import cv2

    ops, _, v, cam = setup
    sil, _ = silhouette(v, body.faces, cam)
    coat = cv2.dilate(sil.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (25, 25))) > 0
    new = fit_to_image(v, body.faces, cam, coat, ops, cfg=COAT)
    old = fit_to_image(v, body.faces, cam, coat, ops, cfg=replace(COAT, cover_weight=1.0, cover_robust_px=()))
    before = new[1]["iou_before"]
    uncovered = [(coat & ~silhouette(x, body.faces, cam)[0]).sum() for x in (old[0], new[0])]
    assert new[1]["accepted"] and new[1]["iou_after"] - before > 1.2 * (old[1]["iou_after"] - before)  # 1.38x
    assert uncovered[1] < 0.8 * uncovered[0]  # measured 0.67x


def test_the_occluding_contour_of_a_sphere_is_where_the_view_rays_graze_it():
    """A unit sphere seen from C = (0, 0, -5): its contour is the circle where p . (C - p) = 0, i.e. p . C = 1:
    z = -0.2."""
    import trimesh

    from mgt.fitting.image_fit import occluding_contour

    sphere = trimesh.creation.icosphere(subdivisions=4)
    centre = np.array([0.0, 0.0, -5.0])
    R = np.eye(3)
    cam = Camera(K=np.array([[200.0, 0, 64], [0, 200, 64], [0, 0, 1]]), R=R, t=-R @ centre, width=128, height=128)
    ids = occluding_contour(np.asarray(sphere.vertices), np.asarray(sphere.faces), cam)
    p = np.asarray(sphere.vertices)[ids]
    assert 40 < len(ids) < 400
    np.testing.assert_allclose(p[:, 2], -0.2, atol=0.08)  # within an edge length (~0.08) of the grazing circle
    np.testing.assert_allclose(np.linalg.norm(p[:, :2], axis=1), np.sqrt(1 - 0.2 ** 2), atol=0.02)


def test_outline_vertices_from_the_occluding_contour_sit_on_the_outline(setup, body):
    """The template on its own silhouette: the rim of faces under the edge pixels lies ~1 px inside the outline
    (the outline term then pulls the mesh larger); the occluding contour's vertices lie much closer to it, and a mesh
    4 cm too far from the camera is brought back closer to its mask."""
    from dataclasses import replace

    from mesh_ops.projection import project
    from mgt.fitting.image_fit import _sample_map, _Silhouette

    ops, _, v, cam = setup
    mask, _ = silhouette(v, body.faces, cam)
    uv, _ = project(v, cam.K, cam.R, cam.t)
    depth = {}
    for on in (False, True):
        state = _Silhouette(mask, ImageFitConfig(outline_contour=on), np.random.default_rng(0))
        state.refresh(v, body.faces, cam, uv)
        depth[on] = _sample_map(state.sdf, torch.from_numpy(uv[state.rim.numpy()])).numpy().mean()
    assert depth[False] < -0.8 and depth[True] > -0.6  # measured -0.99 / -0.39 px
    near = v + np.array([0.0, -0.04, 0.0])  # the person 4 cm closer than the mesh
    target, _ = silhouette(near, body.faces, cam)
    fits = {on: fit_to_image(v, body.faces, cam, target, ops, cfg=replace(FAST, outline_contour=on))[1]
            for on in (False, True)}
    assert fits[True]["iou_after"] > fits[False]["iou_after"]


def test_map_samples_are_bilinear_inside_and_grow_beyond_the_image():
    """``_sample_map`` against the four-corner bilinear formula (values and gradients), exact at pixel centres,
    and the distance to the image added beyond it where the border value is outside the mask (> 0)."""
    from mgt.fitting.image_fit import _sample_map

    g = torch.Generator().manual_seed(0)
    dmap = torch.rand(23, 17, generator=g, dtype=torch.float64) * 5
    dmap[:, :4] = 0.0  # the mask reaches the left border: nothing grows beyond it
    h, w = dmap.shape

    def reference(uv):
        u, v = uv[:, 0].clamp(0, w - 1), uv[:, 1].clamp(0, h - 1)
        u0, v0 = u.floor().clamp(0, w - 2), v.floor().clamp(0, h - 2)
        fu, fv = u - u0, v - v0
        i, j = v0.long(), u0.long()
        d = (dmap[i, j] * (1 - fu) * (1 - fv) + dmap[i, j + 1] * fu * (1 - fv) + dmap[i + 1, j] * (1 - fu) * fv
             + dmap[i + 1, j + 1] * fu * fv)
        return d + (uv - torch.stack([u, v], 1)).norm(dim=1) * (d > 0)

    uv = (torch.rand(500, 2, generator=g, dtype=torch.float64) * torch.tensor([w + 10.0, h + 10.0]) - 5)
    uv.requires_grad_()
    got, ref = _sample_map(dmap, uv), reference(uv)
    torch.testing.assert_close(got, ref, rtol=0, atol=1e-12)
    g_got, = torch.autograd.grad(got.sum(), uv)
    g_ref, = torch.autograd.grad(reference(uv).sum(), uv)
    torch.testing.assert_close(g_got, g_ref, rtol=0, atol=1e-12)
    centres = torch.tensor([[3.0, 5.0], [16.0, 22.0], [0.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(_sample_map(dmap, centres), dmap[[5, 22, 0], [3, 16, 0]])
    below = torch.tensor([[10.0, h - 1 + 3.0]], dtype=torch.float64)  # 3 px below the bottom row
    torch.testing.assert_close(_sample_map(dmap, below), dmap[h - 1, 10:11] + 3.0)
    left = torch.tensor([[-4.0, 7.0]], dtype=torch.float64)  # beyond the border the mask reaches: stays 0
    assert float(_sample_map(dmap, left)) == 0.0


def test_a_height_mismatch_within_the_estimates_noise_leaves_the_depth_a_plain_one_moves_it(setup, body):
    """The height gate: a person 2 % smaller in the image than the placed mesh is the estimate's own size or limb
    angles (the depth stays); 12 % is a depth error (the height term moves the mesh most of the way)."""
    from dataclasses import replace

    ops, _, v, cam = setup
    centre = -cam.R.T @ cam.t
    dist = lambda x: np.linalg.norm(x.mean(0) - centre)  # noqa: E731
    gated = replace(FAST, height_gate_rel=(0.03, 0.05))
    moved = {}
    for rel in (0.02, 0.12):
        far = v + rel * dist(v) * (v.mean(0) - centre) / dist(v)
        mask, _ = silhouette(far, body.faces, cam)
        for name, cfg in (("gated", gated), ("plain", replace(FAST, height_gate_rel=None))):
            fitted, rep = fit_to_image(v, body.faces, cam, mask, ops, cfg=cfg)
            moved[name, rel] = dist(fitted) - dist(v)
            if name == "gated":
                assert rep["checks"]["height_gate"] == (0.0 if rel < 0.03 else 1.0)
                assert abs(rep["checks"]["height_ratio_start"] - (1 + rel)) < 0.02
    assert abs(moved["gated", 0.02]) < 0.01 < moved["plain", 0.02]  # the ungated term takes half of it
    assert moved["gated", 0.12] > 0.5 * 0.12 * dist(v)
    with pytest.raises(ValueError, match="height_gate_rel"):
        ImageFitConfig(height_gate_rel=(0.05, 0.03))
