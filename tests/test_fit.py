"""Body fitting to 2D keypoints on synthetic samples, the COCO regressor, sequences and the fit-body CLI.

What is measured (``mgt.evaluation.fit_benchmark.body_errors``): MPJPE = mean 3D error (cm) of the 17 COCO
keypoints after translating the fitted body so that its mid-hip (mean of COCO 11, 12) coincides with the GT one;
vertex error = mean per-vertex distance (cm, same template vertex order) after the same translation. The baseline is
the rest pose (default phenotype, zero bone rotations) with the GT global orientation, placed the same way.
Keypoints: the GT body's COCO keypoints projected with the sample camera, 1.5 px Gaussian noise per coordinate on
128 x 128 images (about 3 px at 256), confidences in [0.6, 1] (``mgt.evaluation.fit_benchmark.synthetic_keypoints``).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import torch

from mgt.evaluation.fit_benchmark import body_errors, synthetic_keypoints
from mgt.fitting.fit import (
    FitConfig,
    body_keypoints,
    fit_body,
    fit_sequence,
    keypoint_regressor,
    params_to_json,
    project_points,
)

SEED, INDICES, SIZE, NOISE_PX = 1, (0, 1, 2, 3), 128, 1.5


@pytest.fixture(scope="module")
def samples(body):
    from mgt.data.generate import GenerateConfig, synthesize

    cfg = GenerateConfig(width=SIZE, height=SIZE, supersample=1)
    out = []
    for i in INDICES:
        arrays, _ = synthesize(body, cfg, SEED, "test", i)
        kp, camera, gt = synthetic_keypoints(body, arrays, np.random.default_rng([SEED, i]), noise_px=NOISE_PX)
        out.append({"arrays": arrays, "keypoints": kp, "camera": camera, "gt": gt})
    return out


@pytest.fixture(scope="module")
def fits(body, samples):
    return [fit_body(s["keypoints"], s["camera"], body) for s in samples]


def _rest(body, gt):
    rest = body.default_params()
    rest.global_orient = gt.global_orient.clone()
    return rest


def _clean_2d(body, camera, params):
    with torch.no_grad():
        return project_points(camera, body_keypoints(body, params)[0].numpy())


def test_regressor_matches_annys_coco_regressor(body):
    """On the template the regressor equals Anny's (the eyes: refitted off the eyeballs, < 2 mm)."""
    import anny

    from mgt.body.anny_keypoints import anny_full_vertices
    from mgt.fitting.keypoints import COCO17_NAMES

    w = keypoint_regressor(body)
    assert w.shape == (17, body.n_vertices)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
    reg = anny.KeypointsRegressor.coco(body._model)
    full_w = reg.regression_weights.double().numpy()[[list(reg.labels).index(n) for n in COCO17_NAMES]]
    rng = np.random.default_rng(5)
    phen = rng.uniform(0.1, 0.9, (2, len(body.phenotype_labels)))
    rot = rng.normal(0.0, 0.15, (2, len(body.bone_labels), 3))
    rot[:, [body.bone_labels.index("eye.L"), body.bone_labels.index("eye.R")]] = 0.0  # the fit never moves them
    full = anny_full_vertices(body._model, phen, rot)
    want = np.einsum("kv,bvd->bkd", full_w, full)
    got = np.einsum("kn,bnd->bkd", w, full[:, body.index_map])
    err = np.linalg.norm(got - want, axis=-1)
    assert err[:, [1, 2]].max() < 2e-3
    assert np.delete(err, [1, 2], axis=1).max() < 1e-6  # the ears carry ~1e-7 of weight off the template


def test_the_regressor_is_cached_on_disk_and_a_bad_cache_file_is_rebuilt(body, tmp_path):
    """Built once and kept in the cache folder; a later call reads the same weights; a damaged file or an unwritable
    folder costs only the rebuild."""
    from mgt.body.anny_keypoints import coco17_regressor

    first = coco17_regressor(body, cache_dir=tmp_path)
    files = list((tmp_path / "anny").glob("coco17_regressor_*.npz"))
    assert len(files) == 1
    np.testing.assert_array_equal(coco17_regressor(body, cache_dir=tmp_path), first)
    np.savez(files[0], weights=np.zeros((17, body.n_vertices)))  # rows no longer sum to 1: not used, rebuilt
    np.testing.assert_array_equal(coco17_regressor(body, cache_dir=tmp_path), first)
    files[0].write_bytes(b"not a numpy file")
    np.testing.assert_array_equal(coco17_regressor(body, cache_dir=tmp_path), first)
    np.testing.assert_array_equal(np.load(files[0])["weights"], first)  # and written again
    blocked = tmp_path / "a_file"  # a cache folder that cannot be made (also for root)
    blocked.write_text("")
    np.testing.assert_array_equal(coco17_regressor(body, cache_dir=blocked / "sub"), first)


def test_the_template_topology_is_cached_and_equals_annys_triangulation(body, tmp_path, monkeypatch):
    """The cached triangles and vertex map equal a fresh triangulation of Anny's mesh, its largest component; a
    damaged cache file is rebuilt (mgt.body.anny_backend._template_topology through mesh_ops.cache.cached_arrays)."""
    from mesh_ops.topology import largest_component
    from mgt.body.anny_backend import _template_topology

    model = body._model
    full = model.get_triangular_faces().cpu().numpy().astype(np.int64)
    _, faces, index_map = largest_component(model.template_vertices.detach().numpy().astype(np.float64), full)
    np.testing.assert_array_equal(body.faces, faces)
    np.testing.assert_array_equal(body.index_map, index_map)
    monkeypatch.setenv("MGT_CACHE_DIR", str(tmp_path))
    a = _template_topology(model)
    (path,) = (tmp_path / "anny").glob("template_*.npz")
    np.savez(path, faces=a["faces"][:, :2], index_map=a["index_map"])  # damaged: not used, rebuilt
    b = _template_topology(model)
    np.testing.assert_array_equal(a["faces"], faces)
    np.testing.assert_array_equal(b["faces"], faces)
    np.testing.assert_array_equal(np.load(path)["faces"], faces)


def test_keypoint_regressor_is_the_body_models(body):
    """The fit reads the regressor and the fast path through the body model's public methods (built once)."""
    assert keypoint_regressor(body) is body.keypoint_regressor()
    assert body.keypoint_kinematics() is body.keypoint_kinematics()
    with pytest.raises(ValueError, match="expected a BodyModel"):
        keypoint_regressor(None)


def test_fast_keypoints_equal_posing_the_mesh(body):
    """The forward-kinematics keypoints of the fixed-phenotype stages equal those of the posed mesh."""
    from mgt.body.anny_keypoints import AnnyKeypoints

    rng = np.random.default_rng(2)
    p = body.default_params(2)
    p.phenotype = torch.as_tensor(rng.uniform(0.0, 1.0, (2, len(body.phenotype_labels))))
    p.bone_rotations = torch.as_tensor(rng.normal(0.0, 0.3, (2, len(body.bone_labels), 3)))
    rot = p.bone_rotations.clone().requires_grad_(True)
    p.bone_rotations = rot
    want = body_keypoints(body, p)
    got = AnnyKeypoints(body, keypoint_regressor(body)).keypoints(rot, p.phenotype)
    np.testing.assert_allclose(got.detach().numpy(), want.detach().numpy(), atol=1e-9)
    # the fit's gradients too (its own chain, not Anny's)
    g = torch.as_tensor(rng.normal(size=tuple(want.shape)))
    (g_want,) = torch.autograd.grad((want * g).sum(), rot)
    (g_got,) = torch.autograd.grad((got * g).sum(), rot)
    assert g_want.abs().max() > 0.1
    np.testing.assert_allclose(g_got.numpy(), g_want.numpy(), atol=1e-9)


@pytest.mark.parametrize("batch", [1, 2])
def test_fast_keypoints_over_the_moving_bones_equal_the_whole_chain(body, batch):
    """``active=``: the chain over the fit's bones (the others fixed) gives the whole chain's keypoints and gradients;
    a changed fixed rotation or phenotype is not served from the cache; the root among them uses the whole chain."""
    from mgt.fitting.problem import _bone_indices

    fast = body.keypoint_kinematics()
    idx = _bone_indices(body, "major")
    rng = np.random.default_rng(5)
    ph = torch.as_tensor(rng.uniform(0.0, 1.0, (batch, len(body.phenotype_labels))))
    for _trial in range(2):  # the second trial changes the fixed bones: a fresh reduced chain
        base = torch.as_tensor(rng.normal(0.0, 0.3, (batch, len(body.bone_labels), 3)))
        theta = torch.as_tensor(rng.normal(0.0, 0.3, (batch, len(idx), 3))).requires_grad_(True)
        rot = base.index_copy(1, torch.as_tensor(idx), theta)
        want = fast.keypoints(rot, ph)
        got = fast.keypoints(rot, ph, active=idx)
        np.testing.assert_allclose(got.detach().numpy(), want.detach().numpy(), atol=1e-12)
        g = torch.as_tensor(rng.normal(size=tuple(want.shape)))
        (g_want,) = torch.autograd.grad((want * g).sum(), theta, retain_graph=True)
        (g_got,) = torch.autograd.grad((got * g).sum(), theta)
        np.testing.assert_allclose(g_got.numpy(), g_want.numpy(), atol=1e-12)
    with torch.no_grad():
        other = fast.keypoints(rot.detach(), 1.0 - ph, active=idx)
        np.testing.assert_allclose(other.numpy(), fast.keypoints(rot.detach(), 1.0 - ph).numpy(), atol=1e-12)
        root = [0] + idx
        np.testing.assert_allclose(fast.keypoints(rot.detach(), ph, active=root).numpy(), want.detach().numpy(),
                                   atol=1e-12)


def test_fit_beats_rest_pose(body, samples, fits):
    rows = []
    for s, (params, info) in zip(samples, fits, strict=True):
        assert all(torch.isfinite(getattr(params, k)).all() for k in ("phenotype", "bone_rotations",
                                                                        "global_orient", "translation"))
        assert ((params.phenotype >= 0) & (params.phenotype <= 1)).all()
        fitted, rest = body_errors(body, params, s["gt"]), body_errors(body, _rest(body, s["gt"]), s["gt"])
        rows.append((fitted["mpjpe_cm"], rest["mpjpe_cm"], fitted["v2v_cm"], rest["v2v_cm"]))
        assert info["seconds"] < 30
    f_mpjpe, r_mpjpe, f_v2v, r_v2v = np.mean(rows, axis=0)
    assert f_mpjpe < 0.8 * r_mpjpe, rows
    assert f_v2v < 0.8 * r_v2v, rows


def test_reprojection_error_is_small(body, samples, fits):
    errs = []
    for s, (params, info) in zip(samples, fits, strict=True):
        clean = _clean_2d(body, s["camera"], s["gt"])
        errs.append(np.linalg.norm(_clean_2d(body, s["camera"], params) - clean, axis=1).mean())
        assert info["reprojection_px"] < 4 * NOISE_PX
        np.testing.assert_allclose(info["projected_keypoints"], _clean_2d(body, s["camera"], params), atol=1e-6)
    assert max(errs) < 3.0 and np.mean(errs) < 2.0, errs


def test_half_the_keypoints_dropped_and_low_confidence(body, samples):
    from mgt.body.skeleton import within_limits

    s = samples[1]
    kp, camera, gt = synthetic_keypoints(body, s["arrays"], np.random.default_rng(3), noise_px=NOISE_PX, drop=0.5)
    assert (kp[:, 2] == 0).sum() >= 8
    low = kp.copy()
    low[:, 2] = np.where(kp[:, 2] > 0, 0.1, 0.0)  # every kept keypoint with a low confidence
    for keypoints in (kp, low):
        params, info = fit_body(keypoints, camera, body)
        for key in ("phenotype", "bone_rotations", "global_orient", "translation"):
            assert torch.isfinite(getattr(params, key)).all(), key
        assert within_limits(body, params.bone_rotations[0].numpy(), tol_deg=5.0)
        gt_depth = (body_keypoints(body, gt)[0].numpy().mean(0) @ camera.R.T + camera.t)[2]
        assert 0.6 < info["depth_m"] / gt_depth < 1.6
        kept = keypoints[:, 2] > 0
        fitted = _clean_2d(body, camera, params)
        assert np.linalg.norm(fitted[kept] - keypoints[kept, :2], axis=1).mean() < 4 * NOISE_PX
        err = body_errors(body, params, gt)
        assert err["mpjpe_cm"] < 1.5 * body_errors(body, _rest(body, gt), gt)["mpjpe_cm"]


def test_mask_keeps_the_body_inside_the_silhouette(body, samples, fits):
    s = samples[1]
    mask = s["arrays"]["mask"] > 0
    params, info = fit_body(s["keypoints"], s["camera"], body, mask=mask)
    assert "silhouette" in info["loss_terms"]

    def outside(p):
        with torch.no_grad():
            uv = project_points(s["camera"], body.pose(p)[0].numpy())
        u = np.clip(np.round(uv[:, 0]).astype(int), 0, SIZE - 1)
        v = np.clip(np.round(uv[:, 1]).astype(int), 0, SIZE - 1)
        return float((~mask[v, u]).mean())

    # the share of body vertices projecting outside the (clothed) silhouette drops; the rest are mostly hands and
    # feet, which the fit does not pose (no COCO keypoints), and shape differences
    assert outside(params) < outside(fits[1][0]) - 0.02
    with pytest.raises(ValueError, match="mask is empty"):
        fit_body(s["keypoints"], s["camera"], body, mask=np.zeros_like(mask))
    with pytest.raises(ValueError, match="same image and person"):
        fit_body(s["keypoints"], s["camera"], body, mask=np.roll(mask, SIZE // 2, axis=1) & ~mask)


def test_seen_legs_get_no_unseen_leg_term(fits):
    """The unseen-leg term (a leg with neither knee nor ankle keypoint stands) is absent where the legs are seen."""
    for _, info in fits:
        assert "unseen_legs" not in info["loss_terms"]


def test_a_body_cut_off_by_the_frame_keeps_its_legs_below_it(body, samples):
    """The image cut below the hips (the mask reaches the bottom border): the mask term leaves the legs beyond the
    frame free - the visible keypoints fit as well as without the mask (before: 6.7 and 9.5 px against 2.0 and 1.0
    px on these two samples). A mask that reaches no border keeps its terms (the other tests)."""
    from mgt.render.camera import Camera

    for s in samples[:2]:
        cam = s["camera"]
        kp = s["keypoints"].copy()
        hips = kp[11:13, 1].mean()
        cut = int(hips + 0.25 * (kp[13:15, 1].mean() - hips))  # a quarter of the way from the hips to the knees
        top = Camera(K=cam.K, R=cam.R, t=cam.t, width=cam.width, height=cut)
        kp[kp[:, 1] > cut - 1, 2] = 0.0  # what the frame cuts off is not seen
        mask = (s["arrays"]["mask"] > 0).reshape(SIZE, SIZE)[:cut]
        assert mask[-1].any() and not mask[0].any()  # the person reaches the bottom border only
        _, free = fit_body(kp, top, body)
        _, masked = fit_body(kp, top, body, mask=mask)
        assert masked["reprojection_px"] < free["reprojection_px"] + 1.0, (masked["reprojection_px"],
                                                                          free["reprojection_px"])
        assert masked["loss_terms"]["silhouette"] < 0.02


def test_bad_inputs(body, samples):
    s = samples[0]
    kp = s["keypoints"].copy()
    kp[3:, 2] = 0.0
    with pytest.raises(ValueError, match="only 3 keypoints"):
        fit_body(kp, s["camera"], body, name="frame.json")
    bad = s["keypoints"].copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fit_body(bad, s["camera"], body)
    with pytest.raises(ValueError, match="camera"):
        fit_body(s["keypoints"], None, body)
    with pytest.raises(ValueError, match="cfg.optimizer"):
        fit_body(s["keypoints"], s["camera"], body, cfg=FitConfig(optimizer="sgd"))


def test_adam_and_init(body, samples, fits):
    s = samples[2]
    cfg = FitConfig(optimizer="adam", global_iters=5, pose_iters=10, shape_iters=2, refine_iters=2)
    params, info = fit_body(s["keypoints"], s["camera"], body, cfg=cfg)
    assert torch.isfinite(params.bone_rotations).all() and [st["stage"] for st in info["stages"]] == [
        "global", "pose", "shape", "refine"]
    # starting from a finished fit (a body dict, as fit-body writes it) keeps it good
    start = params_to_json(fits[2][0], body)
    again, info2 = fit_body(s["keypoints"], s["camera"], body, init=start, cfg=FitConfig(pose_iters=20))
    assert info2["reprojection_px"] < fits[2][1]["reprojection_px"] + 0.5
    with pytest.raises(ValueError, match="init: body parameters: missing keys"):
        fit_body(s["keypoints"], s["camera"], body, init={"vertices": []})


def test_a_known_phenotype_is_kept_and_gives_a_child_its_size(body, samples):
    s = samples[0]
    child = s["gt"].phenotype.clone()
    child[0, 1] = 0.2  # Anny's age value of a ~4-year-old; a child's keypoints from the same pose and camera
    gt = type(s["gt"])(phenotype=child, bone_rotations=s["gt"].bone_rotations, global_orient=s["gt"].global_orient,
                       translation=s["gt"].translation)
    kp = np.concatenate([_clean_2d(body, s["camera"], gt) + np.random.default_rng(0).normal(0, NOISE_PX, (17, 2)),
                         np.ones((17, 1))], 1)
    free, _ = fit_body(kp, s["camera"], body)
    known, _ = fit_body(kp, s["camera"], body, phenotype=child[0].numpy(), cfg=FitConfig(fit_phenotype=False))
    assert torch.equal(known.phenotype, child.to(known.phenotype.dtype))  # kept exactly
    e_free, e_known = body_errors(body, free, gt)["mpjpe_cm"], body_errors(body, known, gt)["mpjpe_cm"]
    assert e_known < 0.6 * e_free, (e_known, e_free)  # keypoints alone leave the size to the average adult prior
    anchored, _ = fit_body(kp, s["camera"], body, phenotype=child[0].numpy())  # the start and the prior's anchor
    assert abs(float(anchored.phenotype[0, 1]) - 0.2) < abs(float(free.phenotype[0, 1]) - 0.2)
    for bad, match in (([0.5] * 5, "expected 6 finite values"), ([0.5] * 5 + [1.5], "in \\[0, 1\\]"),
                       ([0.5] * 5 + [float("nan")], "finite"), ("tall", "phenotype")):
        with pytest.raises(ValueError, match=match):
            fit_body(kp, s["camera"], body, phenotype=bad)


def test_sequence_is_smooth_and_bridges_missing_frames(body, samples):
    s = samples[1]
    gt = s["gt"]
    rng = np.random.default_rng(0)
    frames, gts = [], []
    for t in range(4):
        g = gt.index(0)
        g.bone_rotations = gt.bone_rotations * (0.85 + 0.05 * t)
        g.translation = gt.translation + torch.tensor([[0.02 * t, 0.0, 0.0]], dtype=torch.float64)
        uv = _clean_2d(body, s["camera"], g) + rng.normal(0.0, NOISE_PX, (17, 2))
        conf = np.zeros(17) if t == 2 else rng.uniform(0.6, 1.0, 17)
        frames.append(np.concatenate([uv, conf[:, None]], axis=1))
        gts.append(g)
    bodies, info = fit_sequence(np.stack(frames), s["camera"], body, cfg=FitConfig(sequence_iters=20))
    assert len(bodies) == 4 and info["copied"] == [2]
    assert torch.equal(bodies[2].bone_rotations, bodies[1].bone_rotations)
    for t in (0, 1, 3):
        assert info["per_frame"][t]["reprojection_px"] < 4 * NOISE_PX
    # one phenotype for the whole sequence; the 3D keypoints move smoothly (GT motion: 2 cm / frame + the pose)
    assert all(torch.equal(b.phenotype, bodies[0].phenotype) for b in bodies)
    kp3 = np.stack([body_keypoints(body, b)[0].numpy() for b in bodies])
    steps = np.linalg.norm(np.diff(kp3[[0, 1, 3]], axis=0), axis=-1).mean(-1)
    assert steps.max() < 0.15, steps
    with pytest.raises(ValueError, match="no frame has"):
        fit_sequence(np.zeros((2, 17, 3)), s["camera"], body)


def test_body_json_round_trip(body, fits):
    from mgt.inference.inputs import body_vertices

    params = fits[0][0]
    d = json.loads(json.dumps(params_to_json(params, body)))
    assert d["body_model"] == "anny" and np.asarray(d["bone_rotations"]).shape == (len(body.bone_labels), 3)
    with torch.no_grad():
        np.testing.assert_allclose(body_vertices(d, body), body.pose(params)[0].numpy(), atol=1e-9)


def _cli(argv):
    from mgt.cli.fit import add_parser

    parser = argparse.ArgumentParser(prog="mgt")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_image_and_video(body, samples, tmp_path, capsys):
    import cv2

    from mgt.fitting.keypoints import BODY25_TO_COCO17
    from mgt.inference.inputs import body_vertices, read_jsonl

    s = samples[0]
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), s["arrays"]["image"][..., ::-1])
    mask = tmp_path / "mask.png"
    cv2.imwrite(str(mask), s["arrays"]["mask"].astype(np.uint8) * 255)
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps(s["camera"].to_dict()))
    op = np.zeros((25, 3))
    op[list(BODY25_TO_COCO17)] = s["keypoints"]
    kp_json = tmp_path / "frame_keypoints.json"
    kp_json.write_text(json.dumps({"people": [{"pose_keypoints_2d": op.ravel().tolist()}]}))
    out = tmp_path / "body.json"
    assert _cli(["fit-body", str(image), "--keypoints", str(kp_json), "--mask", str(mask), "--camera", str(camera),
                 "--out", str(out), "--iterations", "15"]) == 0
    assert "reprojection error" in capsys.readouterr().out
    verts = body_vertices(out, body)
    assert verts.shape == (body.n_vertices, 3) and np.isfinite(verts).all()

    video_kp = tmp_path / "video.jsonl"
    lines = [{"annotations": [{"keypoints": s["keypoints"].ravel().tolist()}]}] * 2
    video_kp.write_text("".join(json.dumps(x) + "\n" for x in lines))
    out_v = tmp_path / "bodies.jsonl"
    assert _cli(["fit-body", str(image), "--keypoints", str(video_kp), "--camera", str(camera), "--out", str(out_v),
                 "--iterations", "10", "--no-progress"]) == 0
    rows = read_jsonl(out_v)
    assert [r["frame"] for r in rows] == [0, 1]
    assert all(np.isfinite(body_vertices(r, body)).all() for r in rows)

    with pytest.raises(ValueError, match="one body per line"):
        _cli(["fit-body", str(image), "--keypoints", str(video_kp), "--out", str(tmp_path / "x.json")])
    with pytest.raises(ValueError, match="expected a .json file"):
        _cli(["fit-body", str(image), "--keypoints", str(kp_json), "--out", str(tmp_path / "x.jsonl")])
    far = op.copy()
    far[:, :2] += 10 * SIZE
    kp_far = tmp_path / "far.json"
    kp_far.write_text(json.dumps({"people": [{"pose_keypoints_2d": far.ravel().tolist()}]}))
    with pytest.raises(ValueError, match="far outside"):
        _cli(["fit-body", str(image), "--keypoints", str(kp_far), "--out", str(tmp_path / "x.json")])
    with pytest.raises(FileNotFoundError, match="nothing.png"):
        _cli(["fit-body", str(tmp_path / "nothing.png"), "--keypoints", str(kp_json), "--out", str(out)])
    assert not (tmp_path / "x.json").exists()


def test_cli_phenotype_is_kept_as_given(body, samples, tmp_path):
    import cv2

    from mgt.cli.args import phenotype_setting, phenotype_vector
    from mgt.data.phenotypes import age_value

    assert phenotype_setting("age=8y") == ("age", pytest.approx(float(age_value(8.0))))
    assert phenotype_setting(" Gender = 0 ") == ("gender", 0.0)
    for bad in ("age", "age=", "age=1.5", "height=8y", "age=0.5.1", "age=200y", "weight=nan"):
        with pytest.raises(argparse.ArgumentTypeError):
            phenotype_setting(bad)
    labels = body.phenotype_labels
    assert phenotype_vector(None, labels) is None
    with pytest.raises(ValueError, match="not a phenotype of this body model"):
        phenotype_vector([("shoe_size", 0.5)], labels)
    with pytest.raises(ValueError, match="given twice"):
        phenotype_vector([("age", 0.2), ("age", 0.3)], labels)

    s = samples[1]
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), s["arrays"]["image"][..., ::-1])
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps(s["camera"].to_dict()))
    kp_json = tmp_path / "kp.json"
    kp_json.write_text(json.dumps({"annotations": [{"keypoints": s["keypoints"].ravel().tolist()}]}))
    out = tmp_path / "body.json"
    assert _cli(["fit-body", str(image), "--keypoints", str(kp_json), "--camera", str(camera), "--out", str(out),
                 "--iterations", "10", "--phenotype", "age=8y", "gender=0"]) == 0
    ph = dict(zip(labels, json.loads(out.read_text())["phenotype"], strict=True))
    assert ph["age"] == pytest.approx(float(age_value(8.0)), abs=1e-12) and ph["gender"] == 0.0
    assert all(ph[k] == 0.5 for k in labels if k not in ("age", "gender"))  # the rest: the average, not fitted
    with pytest.raises(SystemExit):
        _cli(["fit-body", str(image), "--keypoints", str(kp_json), "--out", str(out), "--phenotype", "age=2"])


def _gt_world(body, s, noise_m=0.0, seed=0):
    """The GT body's COCO keypoints in camera axes relative to the mid-hip (what a detector's world landmarks are)."""
    with torch.no_grad():
        k = body_keypoints(body, s["gt"])[0].numpy()
    kc = k @ s["camera"].R.T + s["camera"].t
    kc = kc - kc[11:13].mean(0)
    return kc + np.random.default_rng(seed).normal(0.0, noise_m, kc.shape)


def test_world_keypoints_improve_the_3d_pose(body, samples, fits):
    """With 3D evidence (GT + 3 cm noise, as world landmarks) the fit's 3D errors drop below the 2D-only fit's."""
    wins = []
    for s, (p2d, _) in zip(samples, fits, strict=True):
        p3d, info = fit_body(s["keypoints"], s["camera"], body, world=_gt_world(body, s, 0.03))
        e2, e3 = body_errors(body, p2d, s["gt"]), body_errors(body, p3d, s["gt"])
        wins.append(e3["mpjpe_cm"] < e2["mpjpe_cm"])
        assert e3["mpjpe_cm"] < 8.0, e3
        assert "world" in info["loss_terms"]
    assert sum(wins) >= 3, wins


def test_preconditioned_world_fits_reach_the_plain_loss_in_fewer_iterations(body, samples, monkeypatch):
    """With world landmarks the image-position variables are optimised in metres (``_Problem.variable_scales``):
    the pose stage's 60 iterations end at least as low as 100 plain ones, and 2D-only fits keep plain variables."""
    from mgt.fitting.problem import _Problem

    world = [_gt_world(body, s, 0.03) for s in samples[:3]]
    fitted = [fit_body(s["keypoints"], s["camera"], body, world=w)[1] for s, w in zip(samples[:3], world, strict=True)]
    monkeypatch.setattr(_Problem, "variable_scales", lambda self, st, names: dict.fromkeys(names, 1.0))
    plain = [fit_body(s["keypoints"], s["camera"], body, world=w, cfg=FitConfig(world_pose_iters=100))[1]
             for s, w in zip(samples[:3], world, strict=True)]
    for a, b in zip(fitted, plain, strict=True):
        pose_a, pose_b = (next(st for st in x["stages"] if st["stage"] == "pose") for x in (a, b))
        assert pose_a["evaluations"] < 0.75 * pose_b["evaluations"]
        assert min(pose_a["loss"]) <= 1.02 * min(pose_b["loss"]), (pose_a, pose_b)
    monkeypatch.undo()
    s = samples[0]
    problem = _Problem(body, s["keypoints"], s["camera"], FitConfig(), None, body.default_params(), None, "x")
    state = problem.initial_states(2)
    assert problem.variable_scales(state, ("ab", "theta")) == {"ab": 1.0, "theta": 1.0}  # 2D only: plain
    problem.world = torch.as_tensor(world[0])
    sc = problem.variable_scales(state, ("ab", "log_z"))
    assert torch.allclose(sc["ab"], state.log_z.exp()) and sc["log_z"] == 1.0  # ab in metres at the depth


def test_world_keypoints_are_checked(body, samples):
    s = samples[0]
    with pytest.raises(ValueError, match="world keypoints"):
        fit_body(s["keypoints"], s["camera"], body, world=np.zeros((16, 3)))
    bad = _gt_world(body, s)
    bad[3, 1] = np.inf
    with pytest.raises(ValueError, match="world keypoints"):
        fit_body(s["keypoints"], s["camera"], body, world=bad)


def test_world_keypoints_keep_a_standing_body_standing_with_one_bad_ankle(body, samples):
    """One ankle keypoint 30 px off (the issue's 'standing man turned into a sitting pose' case): with the world
    landmarks the ankles stay under the hips (small depth offset from the pelvis), as in the ground truth."""
    s = samples[0]
    kp = s["keypoints"].copy()
    kp[15, 1] -= 30.0 * SIZE / 256  # the left ankle 30 px (at 256 px) too high
    world = _gt_world(body, s, 0.02)
    params, _ = fit_body(kp, s["camera"], body, world=world)
    with torch.no_grad():
        k = body_keypoints(body, params)[0].numpy() @ s["camera"].R.T + s["camera"].t
        g = body_keypoints(body, s["gt"])[0].numpy() @ s["camera"].R.T + s["camera"].t
    depth_fit = k[15:17, 2] - k[11:13, 2].mean()
    depth_gt = g[15:17, 2] - g[11:13, 2].mean()
    assert np.abs(depth_fit - depth_gt).max() < 0.15, (depth_fit, depth_gt)
