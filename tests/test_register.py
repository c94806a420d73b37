"""mgt.registration: scan cleaning (units, up axis, bad scans), the non-rigid solve, the report, and a whole
registration of a known body (issue 37)."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
import torch
import trimesh

from mgt.registration.clean import ScanError, clean_scan, load_scan


@pytest.fixture(scope="module")
def body():
    from mgt.body import get_body_model

    return get_body_model("anny")


@pytest.fixture(scope="module")
def person(body):
    """A standing body (rest pose, average phenotype): vertices (n, 3) metres, Z up."""
    with torch.no_grad():
        v = body.pose(body.default_params())[0].numpy()
    return v, np.asarray(body.faces)


def _yup_cm(v):
    """Z-up metres -> Y-up centimetres (a common scanner convention)."""
    return 100.0 * v @ np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]).T


# ------------------------------------------------------------------------------------------------ clean / bad scans


def test_empty_file_is_a_clear_error(tmp_path):
    p = tmp_path / "empty.ply"
    p.write_bytes(b"")
    with pytest.raises(ScanError, match="empty"):
        load_scan(p)


def test_missing_and_garbage_files_are_clear_errors(tmp_path):
    with pytest.raises(ScanError, match="not found"):
        load_scan(tmp_path / "nope.obj")
    p = tmp_path / "junk.ply"
    p.write_bytes(b"\x00\x01 this is no mesh at all")
    with pytest.raises(ScanError, match="junk.ply"):
        load_scan(p)


def test_point_cloud_is_not_a_mesh(tmp_path):
    p = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).normal(size=(50, 3))).export(p)
    with pytest.raises(ScanError, match="cloud.ply"):
        load_scan(p)


def test_millimetres_and_y_up_are_detected(person):
    v, f = person
    mm = 1000.0 * v @ np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]).T  # Y up, mm
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c = clean_scan(trimesh.Trimesh(mm, f, process=False), name="s")
    assert c.units == "mm" and c.up == "+y"
    assert any("mm" in w for w in c.warnings)
    # back in metres, Z up: the same heights as the original
    assert abs(np.ptp(c.vertices[:, 2]) - np.ptp(v[:, 2])) < 1e-6
    # the inverse map gives the file's coordinates back
    from scipy.spatial import cKDTree

    assert cKDTree(mm).query(c.to_file_frame(c.vertices))[0].max() < 1e-6


def test_given_units_and_up_are_used_and_checked(person):
    v, f = person
    mesh = trimesh.Trimesh(_yup_cm(v), f, process=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c = clean_scan(mesh, units="cm", up="y")
    assert c.units == "cm" and c.up == "+y"
    assert abs(c.vertices[:, 2].max() - v[:, 2].max()) < 1e-9  # the head is up again
    with pytest.raises(ScanError, match="no human size"):
        clean_scan(mesh, units="m", up="y")  # 170 m tall
    with pytest.raises(ScanError, match="up"):
        clean_scan(mesh, up="w")


def test_implausible_size_is_an_error(person):
    v, f = person
    with pytest.raises(ScanError, match="no human size"):
        clean_scan(trimesh.Trimesh(v * 10.0, f, process=False), name="giant")  # 17 m tall, 1700 cm, 17 000 mm


def test_two_people_are_warned_and_the_largest_kept(person):
    v, f = person
    small = (v - v.mean(0)) * 0.6 + v.mean(0) + np.array([2.0, 0, 0])  # a child two metres away
    mesh = trimesh.Trimesh(np.vstack([v, small]), np.vstack([f, f + len(v)]), process=False)
    with pytest.warns(UserWarning, match="several people"):
        c = clean_scan(mesh, up="z", name="pair")
    assert c.info["other_people"] == 1
    assert np.ptp(c.vertices[:, 0]) < 1.5  # only one person left


def test_non_manifold_edges_are_warned(person):
    v, f = person
    extra = np.array([[f[0, 0], f[0, 1], len(v)]])  # a third face on the edge of face 0
    tip = v[f[0, :2]].mean(0) + np.array([0.0, 0.0, 0.02])
    mesh = trimesh.Trimesh(np.vstack([v, tip]), np.vstack([f, extra]), process=False)
    with pytest.warns(UserWarning, match="non-manifold"):
        c = clean_scan(mesh, up="z")
    assert c.info["non_manifold_edges"] >= 1


def test_holes_are_tolerated(person):
    v, f = person
    keep = np.linalg.norm(v[f].mean(1) - v[f[100]].mean(0), axis=1) > 0.05
    with pytest.warns(UserWarning, match="boundary edges"):
        c = clean_scan(trimesh.Trimesh(v, f[keep], process=False), up="z")
    assert c.info["boundary_edges"] > 0


# ------------------------------------------------------------------------------------------------ non-rigid, report


def test_nonrigid_moves_a_sphere_onto_a_larger_offset_sphere():
    from mgt.registration.nonrigid import NonrigidConfig, ScanSurface, register_nonrigid

    s = trimesh.creation.icosphere(3)
    v0 = np.asarray(s.vertices) * 0.3
    target = trimesh.creation.icosphere(4)
    tv = np.asarray(target.vertices) * 0.33 + np.array([0.01, 0.0, 0.0])
    scan = ScanSurface(tv, np.asarray(target.faces), samples=4000)
    cfg = NonrigidConfig(alphas=(10.0, 1.0), gates_m=(0.1, 0.05), iters_per_level=2)
    v, info = register_nonrigid(v0, np.asarray(s.faces), scan, cfg=cfg)
    before = scan.closest(v0)[0].mean()
    after = scan.closest(v)[0].mean()
    assert after < 0.2 * before  # 3 cm -> a few mm
    r = np.linalg.norm(v - [0.01, 0, 0], axis=1)
    assert abs(r.mean() - 0.33) < 0.005 and r.std() < 0.003  # still a sphere (no folds)


def test_report_of_a_perfect_registration(person):
    from mgt.registration.report import quality, verdict

    v, f = person
    pts = trimesh.sample.sample_surface(trimesh.Trimesh(v, f, process=False), 3000, seed=0)[0]
    q = quality(v, f, pts, v, f, v)
    assert q["scan_reached"] == 1.0 and q["stretched_faces"] == 0.0 and q["chamfer_cm"] < 1e-6
    assert verdict(q) == "good"
    w = v.copy()
    w[f[:200].ravel()] *= 1.5  # torn faces
    q2 = quality(w, f, pts, v, f, v)
    assert q2["stretched_faces"] > 0 and verdict(q2) != "good"
    from mesh_ops.normals import vertex_normals

    q3 = quality(v + 0.03 * vertex_normals(v, f), f, pts, v, f, v)  # 3 cm out: the scan is not reached
    assert q3["scan_reached"] < 0.2


# ------------------------------------------------------------------------------------------------ whole registration


def _fast_cfg():
    from mgt.registration import RegisterConfig
    from mgt.registration.body_fit import BodyFitConfig
    from mgt.registration.nonrigid import NonrigidConfig

    return RegisterConfig(samples=6000, fit_samples=3000, use_detector=False,
                          body_fit=BodyFitConfig(body_vertices=1200, scan_points=1500, yaw_hypotheses=4,
                                                 rigid_rounds=2, rigid_iters=10, shape_rounds=1, shape_iters=5,
                                                 pose_rounds=2, pose_iters=10, full_rounds=1, full_iters=10),
                          nonrigid=NonrigidConfig(alphas=(10.0, 1.0), gates_m=(0.08, 0.03), iters_per_level=2))


def test_register_recovers_a_turned_body_in_centimetres(person, tmp_path):
    """The unclothed body itself, turned by 90 degrees, Y up, in cm: the registration finds it vertex by vertex."""
    from scipy.spatial.transform import Rotation

    from mgt.registration import register

    v, f = person
    turned = Rotation.from_euler("z", math.pi / 2).apply(v - v.mean(0))
    path = tmp_path / "scan.ply"
    trimesh.Trimesh(_yup_cm(turned), f, process=False).export(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = register(path, cfg=_fast_cfg())
    assert res.vertices.shape == v.shape and res.scan.units == "cm"
    back = res.vertices_in("file") / 100.0 @ np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # Z up, metres
    err = np.linalg.norm(back - turned, axis=1)
    assert np.median(err) < 0.03, np.median(err)
    rep = res.report
    assert rep["quality"]["scan_reached"] > 0.9
    assert set(rep) >= {"verdict", "quality", "scan", "body_fit", "warnings", "seconds"}
    json.dumps(rep)  # JSON-ready


def test_cli_register_writes_the_registered_layout_and_names_bad_files(person, tmp_path, monkeypatch, capsys):
    from mgt.cli.main import main
    from mgt.data.registered import RegisteredDataset
    from mgt.registration import pipeline

    empty = tmp_path / "empty.obj"
    empty.write_bytes(b"")
    assert main(["register", str(empty), "--out", str(tmp_path / "out")]) == 2
    assert "empty.obj" in capsys.readouterr().err
    assert not (tmp_path / "out" / "meshes").exists()  # nothing half-written

    v, f = person
    path = tmp_path / "p01.ply"
    trimesh.Trimesh(v + np.array([0.3, -0.2, 0.0]), f, process=False).export(path)
    real = pipeline.register
    monkeypatch.setattr(pipeline, "register", lambda *a, **k: real(*a, **{**k, "cfg": _fast_cfg()}))
    import mgt.registration as reg_pkg

    monkeypatch.setattr(reg_pkg, "register", pipeline.register, raising=False)
    out = tmp_path / "out"
    assert main(["register", str(path), "--out", str(out), "--up", "z", "--no-progress"]) == 0
    for rel in ("meshes/p01.ply", "bodies/p01.json", "reports/p01.json", "images/p01.png", "masks/p01.png",
                "cameras.json"):
        assert (out / rel).is_file(), rel
    ds = RegisteredDataset(out)
    assert len(ds) == 1
    item = ds.raw(0)
    assert item["gt_vertices"].shape == v.shape
    assert np.linalg.norm(item["gt_vertices"] - (v + [0.3, -0.2, 0.0]), axis=1).mean() < 0.05
    # the mesh projects into its image: the camera and the mesh share a frame
    from mgt.render.camera import Camera

    c = Camera(K=item["K"], R=item["R"], t=item["t"], width=512, height=512)
    uv, depth = c.project(item["gt_vertices"].astype(np.float64))
    assert (depth > 0).all() and c.in_image(uv, depth).mean() > 0.99


def test_triangulation_recovers_points_and_drops_a_disagreeing_view():
    from mgt.registration.views import look_camera, triangulate

    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 0.5, size=(17, 3)) + [0.0, 0.0, 1.0]
    cams = [look_camera(pts, 2 * math.pi * k / 4, 256) for k in range(4)]
    kps = [np.concatenate([c.project(pts)[0], np.ones((17, 1))], axis=1) for c in cams]
    kps[3][5, :2] += 60.0  # one view has the left shoulder somewhere else (a swap)
    kps[2][7, 2] = 0.1  # and one view doubts the left elbow
    out, conf = triangulate(cams, kps, 256)
    np.testing.assert_allclose(out, pts, atol=1e-6)
    assert conf[5] == pytest.approx(0.75) and conf[7] == pytest.approx(0.75) and conf[0] == pytest.approx(1.0)
    out2, conf2 = triangulate(cams[:1], kps[:1], 256)  # one view: nothing to triangulate
    assert (conf2 == 0).all()


# ---------------------------------------------------------------------------------------- up-direction candidates


def test_orientation_candidates_are_rotations_taking_their_axis_up():
    """Each candidate D is a proper rotation taking its named registration direction to +Z; a tall scan gets only
    the turned-over candidate, a compact one (crouching) the horizontal axes as well."""
    from mgt.registration.pipeline import _orientation_candidates

    tall = np.random.default_rng(0).uniform(-1, 1, (500, 3)) * np.array([0.3, 0.2, 0.9])
    assert [c[0] for c in _orientation_candidates(tall, 0.7)] == ["turned over"]
    compact = np.random.default_rng(1).uniform(-1, 1, (500, 3)) * np.array([0.5, 0.45, 0.55])
    cands = _orientation_candidates(compact, 0.7)
    assert len(cands) == 5
    for label, D in cands:
        assert np.allclose(D @ D.T, np.eye(3)) and np.isclose(np.linalg.det(D), 1.0)
        if label == "turned over":
            assert np.allclose(D @ [0, 0, -1], [0, 0, 1])
        else:
            sign = 1.0 if label.split()[-1][0] == "+" else -1.0
            axis = {"x": 0, "y": 1}[label[-1]]
            e = np.zeros(3)
            e[axis] = sign
            assert np.allclose(D @ e, [0, 0, 1]), label


def _scan_and_two_starts(body, person):
    """4000 points and normals sampled on ``person``, its body's own pose and a wrong one (upper arms swung 70
    degrees)."""
    from mgt.body import BodyParams

    v, f = person
    mesh = trimesh.Trimesh(v, f, process=False)
    pts, fid = trimesh.sample.sample_surface(mesh, 4000, seed=0)
    nrm = np.asarray(mesh.face_normals)[fid]
    good = body.default_params()
    rot = good.bone_rotations.clone()
    labels = [str(b) for b in body.bone_labels]
    for s in "LR":
        rot[0, labels.index(f"upperarm01.{s}"), 1] = math.radians(70.0)
    bad = BodyParams(phenotype=good.phenotype, bone_rotations=rot, global_orient=good.global_orient,
                     translation=good.translation)
    return np.asarray(pts), nrm, good, bad


def test_body_fit_keeps_the_better_of_several_starts(body, person):
    """Two starts compete: the body's own pose and a wrong one (upper arms swung 70 degrees); the fit keeps the
    start with the better two-way score and lands on the body."""
    from mgt.registration.body_fit import BodyFitConfig, fit_body_to_scan

    v = person[0]
    pts, nrm, good, bad = _scan_and_two_starts(body, person)
    cfg = BodyFitConfig(body_vertices=1200, scan_points=1500, rigid_rounds=1, rigid_iters=6, shape_rounds=1,
                        shape_iters=3, pose_rounds=1, pose_iters=5, full_rounds=1, full_iters=5, pose_starts=2)
    params, info = fit_body_to_scan(np.asarray(pts), nrm, body, cfg, init=[bad, good], use_starts=False)
    with torch.no_grad():
        fitted = body.pose(params)[0].numpy()
    assert info["score_m"] < 0.025, info  # the floor of 4000 samples: about 1.8 cm
    assert np.linalg.norm(fitted - v, axis=1).mean() < 0.02
    assert len(info["pose_scores"]) == 2 and min(info["pose_scores"]) < max(info["pose_scores"])


# ------------------------------------------------------------------------------------------------ --landmarks


def _write(path, text):
    path.write_text(text)
    return path


def test_landmark_file_errors_name_the_file_and_the_entry(tmp_path):
    from mgt.registration.landmarks import read_landmarks

    with pytest.raises(ValueError, match="cannot read"):
        read_landmarks(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="not valid JSON"):
        read_landmarks(_write(tmp_path / "a.json", "{nope"))
    with pytest.raises(ValueError, match="unknown keypoint names"):
        read_landmarks(_write(tmp_path / "b.json", '{"left_elbowz": [0, 0, 0]}'))
    with pytest.raises(ValueError, match="'left_hip'.*three finite numbers"):
        read_landmarks(_write(tmp_path / "c.json", '{"left_hip": [0, 0]}'))
    with pytest.raises(ValueError, match="2 body joints given"):
        read_landmarks(_write(tmp_path / "d.json",
                              '{"nose": [0, 0, 1], "left_hip": [0, 0, 0], "right_hip": [1, 0, 0]}'))
    pts, conf = read_landmarks(_write(tmp_path / "e.json", json.dumps(
        {"nose": None, "left_shoulder": [1, 2, 3], "right_shoulder": [4, 5, 6], "left_hip": [0, 0, 0],
         "right_hip": [1.5, 0, 0]})))
    assert conf.tolist() == [0] * 5 + [1, 1] + [0] * 4 + [1, 1] + [0] * 4
    assert pts[6].tolist() == [4, 5, 6] and pts[0].tolist() == [0, 0, 0]


def test_register_uses_given_landmarks_in_the_file_frame(body, person, tmp_path):
    """Landmarks given in the scan file's axes and unit (Y up, cm) reach the body fit in the registration frame: the
    body turned by 90 degrees is found, and the report says the keypoints were given."""
    from scipy.spatial.transform import Rotation

    from mgt.keypoint_layouts import COCO17_NAMES
    from mgt.registration import register

    v, f = person
    turned = Rotation.from_euler("z", math.pi / 2).apply(v - v.mean(0))
    kp = np.asarray(body.keypoint_regressor()) @ turned  # (17, 3) metres, Z up
    path = tmp_path / "scan.ply"
    trimesh.Trimesh(_yup_cm(turned), f, process=False).export(path)
    lm = _write(tmp_path / "lm.json", json.dumps({n: p.tolist() for n, p in zip(COCO17_NAMES, _yup_cm(kp),
                                                                                strict=True)}))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = register(path, cfg=_fast_cfg(), landmarks=lm)
    assert res.report["body_fit"]["keypoints3d"] == "given (--landmarks)"
    back = res.vertices_in("file") / 100.0 @ np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    assert np.median(np.linalg.norm(back - turned, axis=1)) < 0.03
    with pytest.raises(ValueError, match="landmarks: expected"):
        register(path, cfg=_fast_cfg(), landmarks=(np.zeros((12, 3)), np.ones(12)))


def test_hand_curl_is_fitted_when_asked(body):
    """A body with its fingers curled (45 degrees at the middle joints): the last stage's hand-curl angles bend the
    fitted fingers toward the scan and the hand error drops; without ``fit_hands`` the fingers stay flat."""
    from mgt.body import BodyParams
    from mgt.body.skeleton import anatomical_angles
    from mgt.registration.body_fit import BodyFitConfig, fit_body_to_scan

    labels = [str(b) for b in body.bone_labels]
    p0 = body.default_params()
    J = len(labels)
    frames = np.stack([anatomical_angles(body, np.tile(e, (J, 1))) for e in np.eye(3)], axis=-1)
    anat = np.zeros((J, 3))
    for s in "LR":
        for k in range(2, 6):
            for i, w in ((1, 0.8), (2, 1.0), (3, 0.7)):
                anat[labels.index(f"finger{k}-{i}.{s}"), 0] = math.radians(45.0 * w)
    local = np.einsum("jab,ja->jb", frames, anat)
    gt = BodyParams(p0.phenotype, torch.from_numpy(local)[None], p0.global_orient, p0.translation)
    with torch.no_grad():
        v = body.pose(gt)[0].numpy()
    mesh = trimesh.Trimesh(v, body.faces, process=False)
    pts, fid = trimesh.sample.sample_surface(mesh, 6000, seed=0)
    hand = body.regions()["hand"]
    errs = {}
    for fit_hands in (False, True):
        # w_inside=1: with the inside weight (re-evaluated at every step, piecewise) the curl angles stay at 0 here
        cfg = BodyFitConfig(fit_hands=fit_hands, shape_rounds=1, shape_iters=3, pose_rounds=1, pose_iters=5,
                            rigid_rounds=1, rigid_iters=4, w_inside=1.0)
        params, info = fit_body_to_scan(np.asarray(pts), np.asarray(mesh.face_normals)[fid], body, cfg, init=[p0],
                                        use_starts=False)
        with torch.no_grad():
            fitted = body.pose(params)[0].numpy()
        errs[fit_hands] = np.linalg.norm(fitted - v, axis=1)[hand].mean()
        if fit_hands:
            curl = info["hand_curl_deg"]
            assert len(curl) == 6 and curl[1] > 15 and curl[4] > 15, curl  # the middle joints of both hands
        else:
            assert info["hand_curl_deg"] is None
    assert errs[True] < 0.8 * errs[False], errs


# ------------------------------------------------------------------------------------------------ body-fit options


def test_normal_gate_matches_the_agreeing_surface_not_the_nearest(body):
    """A body vertex facing +X between two scan sheets: the nearer sheet faces -X (the other side of a gap, e.g. the
    torso beside an arm), the farther one +X. Without the gate the nearer one is matched; with it the agreeing one,
    and a vertex with no agreeing candidate weighs 0."""
    from mgt.registration.body_fit import BodyFitConfig, _Fitter, _Scan

    pts = np.array([[0.01, 0.0, 0.0], [-0.03, 0.0, 0.0]] + [[5.0 + i, 5.0, 5.0] for i in range(98)])
    nrm = np.zeros_like(pts)
    nrm[0] = [-1.0, 0, 0]
    nrm[1] = [1.0, 0, 0]
    nrm[2:] = [0, 0, 1.0]
    scan = _Scan(pts, nrm, 100, np.random.default_rng(0))
    verts = np.array([[0.0, 0, 0], [0.0, 0.02, 0]])
    normals = np.array([[1.0, 0, 0], [0, -1.0, 0]])  # the second agrees with nothing near it
    plain = _Fitter(body, scan, BodyFitConfig(normal_gate_deg=None)).correspondences(verts, normals)
    assert len(plain) == 3 and np.allclose(plain[0][0].numpy(), pts[0])
    gated = _Fitter(body, scan, BodyFitConfig(normal_gate_deg=60.0, normal_candidates=4)).correspondences(verts,
                                                                                                        normals)
    assert np.allclose(gated[0][0].numpy(), pts[1])
    wf, wb = gated[3]
    assert wf.tolist() == [1.0, 0.0]
    # the scan -> body side: scan point 1 (facing +X) is matched to vertex 0 (facing +X), point 0 to none
    back = gated[2].numpy()
    order = scan.sub.numpy()
    i1 = int(np.argmin(np.linalg.norm(order - pts[1], axis=1)))
    i0 = int(np.argmin(np.linalg.norm(order - pts[0], axis=1)))
    assert back[i1] == 0 and wb[i1] == 1.0 and wb[i0] == 0.0


def test_final_candidates_rank_after_the_last_stage(body, person):
    """With two final candidates, both get the last stages and the returned fit is the better of them by the
    two-way score; the face keypoints join the keypoint term when asked (17 targets, not 12)."""
    from mgt.registration.body_fit import BodyFitConfig, _Fitter, _Scan, fit_body_to_scan

    v = person[0]
    pts, nrm, good, bad = _scan_and_two_starts(body, person)
    cfg = BodyFitConfig(body_vertices=1200, scan_points=1500, rigid_rounds=1, rigid_iters=6, shape_rounds=1,
                        shape_iters=3, pose_rounds=1, pose_iters=5, full_rounds=1, full_iters=5, pose_starts=2,
                        final_candidates=2, normal_gate_deg=60.0)
    params, info = fit_body_to_scan(np.asarray(pts), nrm, body, cfg, init=[bad, good], use_starts=False)
    assert len(info["final_scores"]) == 2 and info["score_m"] == pytest.approx(min(info["final_scores"]))
    with torch.no_grad():
        fitted = body.pose(params)[0].numpy()
    assert np.linalg.norm(fitted - v, axis=1).mean() < 0.02
    kp = np.asarray(body.keypoint_regressor()) @ v  # (17, 3)
    for face, n in ((0.0, 12), (0.5, 17)):
        fitter = _Fitter(body, _Scan(np.asarray(pts), nrm, 500, np.random.default_rng(0)),
                         BodyFitConfig(keypoint_face=face))
        fitter.set_keypoints(kp, np.ones(17))
        assert fitter.kp[2].shape == (n, 3)
        assert float(fitter.kp[3][-12:].sum()) == pytest.approx(1.0)  # the body joints' weights are unchanged


def test_inside_weight_and_hand_foot_landmarks(body):
    """``w_inside`` < 1: a body 2 cm inside a flat scan costs less than one 2 cm outside (the clothing lies outside
    the body); equal at 1. The hand and foot landmarks join the keypoint term only when weighted, and their vertex
    sets sit on the hands and feet (a heel behind the foot tip)."""
    from mgt.registration.body_fit import BodyFitConfig, _Fitter, _Scan, extra_regressor

    g = np.linspace(-0.2, 0.2, 20)
    pts = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    pts = np.concatenate([pts, np.zeros((len(pts), 1))], 1)  # the plane z = 0, outward normal +Z
    nrm = np.tile([0.0, 0, 1], (len(pts), 1))
    scan = _Scan(pts, nrm, 400, np.random.default_rng(0))
    losses = {}
    for wi in (1.0, 0.3):
        fitter = _Fitter(body, scan, BodyFitConfig(w_inside=wi))
        for dz in (0.02, -0.02):
            verts = pts + [0, 0, dz]
            corr = fitter.correspondences(verts)
            losses[wi, dz] = float(fitter.loss(torch.from_numpy(verts), corr, 0.03))
    assert losses[1.0, 0.02] == pytest.approx(losses[1.0, -0.02])
    assert losses[0.3, -0.02] < 0.6 * losses[0.3, 0.02]
    sets = extra_regressor(body)
    regions = body.regions()
    assert len(sets) == 10
    for k, side in enumerate("LRLRLR"):
        assert regions[f"hand.{side}"][sets[k]].all()
    with torch.no_grad():
        v = body.pose(body.default_params())[0].numpy()
    for k, side in zip(range(6, 10), "LRLR", strict=True):
        assert regions[f"foot.{side}"][sets[k]].all()
    assert v[sets[6]].mean(0)[1] > v[sets[8]].mean(0)[1] + 0.15  # the heel lies behind the foot tip (faces -Y)
    kp = np.concatenate([np.asarray(body.keypoint_regressor()) @ v, np.stack([v[s].mean(0) for s in sets])])
    for hands, feet, n in ((0.0, 0.0, 12), (0.5, 0.0, 18), (0.5, 0.5, 22)):
        fitter = _Fitter(body, scan, BodyFitConfig(keypoint_hands=hands, keypoint_feet=feet, keypoint_face=0.0))
        fitter.set_keypoints(kp, np.ones(27))
        assert fitter.kp[2].shape == (n, 3)
        verts = body.pose_vertices(body.default_params(), fitter.index)[0]
        assert float(fitter.keypoint_loss(verts)) < 1e-3  # the rest body sits on its own landmarks
