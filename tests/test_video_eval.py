"""Video metrics (``mgt.evaluation.video``): hand-computed trajectories and one tiny clip end to end."""

import json

import numpy as np
import pytest

from mgt.evaluation import video as V


def _line(frames=6, points=5, seed=0):
    rng = np.random.default_rng(seed)
    base, vel = rng.normal(size=(points, 3)), rng.normal(size=(points, 3))
    return base[None] + np.arange(frames)[:, None, None] * 0.01 * vel[None]


def test_constant_velocity_has_zero_acceleration_error():
    gt = _line()
    pred = gt + 0.3 + np.arange(6)[:, None, None] * np.array([0.02, -0.01, 0.005])  # offset and another velocity
    assert np.abs(V.acceleration(gt)).max() < 1e-12
    assert np.abs(V.acceleration_error(pred, gt)).max() < 1e-12


def test_a_known_jitter_gives_a_known_figure():
    gt = _line(frames=9)
    d = 0.002
    pred = gt + d * (-1.0) ** np.arange(9)[:, None, None] * np.array([1.0, 0.0, 0.0])  # +-2 mm along x, alternating
    # a_t = d ((-1)^(t+1) - 2 (-1)^t + (-1)^(t-1)) = -4 d (-1)^t: |a| = 4 d at every interior frame and point
    assert np.allclose(V.acceleration_error(pred, gt), 4 * d)
    assert np.allclose(V.jitter(pred), 4 * d) and V.jitter(gt).max() < 1e-12


def test_part_size_ignores_rigid_motion_and_sees_scale(body):
    parts = V.rigid_parts(body)
    assert len(parts) >= 10 and all(len(p) >= 30 for p in parts)
    v = np.asarray(body.template_vertices, np.float64)
    from scipy.spatial.transform import Rotation

    moved = Rotation.from_rotvec([0.3, -0.2, 1.0]).apply(v) + [1.0, 2.0, 0.5]
    s = V.part_size(np.stack([v, moved, 1.01 * v]), parts)
    assert abs(s[1] - s[0]) < 1e-9 and abs(s[2] / s[0] - 1.01) < 1e-9


def test_bad_inputs_are_named(tmp_path):
    with pytest.raises(ValueError, match="does not match"):
        V.acceleration_error(np.zeros((5, 4, 3)), np.zeros((5, 3, 3)))
    with pytest.raises(ValueError, match=">= 3 frames"):
        V.acceleration_error(np.zeros((2, 4, 3)), np.zeros((2, 4, 3)))
    np.savez(tmp_path / "vertices.npz", vertices=np.zeros((3, 4, 3)))
    with pytest.raises(ValueError, match="vertices.npz: vertices have shape"):
        V.read_prediction(tmp_path / "vertices.npz", 5, 4)
    with pytest.raises(FileNotFoundError, match="no such prediction"):
        V.read_prediction(tmp_path / "none.npz", 5, 4)


@pytest.fixture(scope="module")
def clip(tmp_path_factory, body):
    from mgt.data.clips import ClipConfig, generate_clips

    root = tmp_path_factory.mktemp("vclips")
    generate_clips(root, "test", 1, 5, ClipConfig(frames=6, width=48, height=48, motions=("turn",)), progress=False)
    return root / "test" / "clip_00000"


def test_the_ground_truth_scores_perfectly_and_a_scale_wobble_is_measured(clip, body):
    from mgt.data.clips import load_clip

    gt = load_clip(clip)["gt_vertices"].astype(np.float64)
    r = V.evaluate_clip(clip, gt, body=body, samples=500, stride=3)
    assert r["accel_mm"] < 1e-6 and r["v2v_mm"] < 1e-6 and r["p2s_cm"] < 1e-6 and r["p2s_icp_cm"] < 0.05
    assert r["iou"] > 0.85 and r["per_frame"]["frames_measured"] == [0, 3]
    assert r["height_spread_mm"] == pytest.approx(r["gt_height_spread_mm"]) and r["gt_height_spread_mm"] < 0.5
    # every other frame 1 % larger about its centroid: heights alternate H and 1.01 H (std 0.005 H)
    c = gt.mean(1, keepdims=True)
    wob = np.where((np.arange(6) % 2 == 1)[:, None, None], c + 1.01 * (gt - c), gt)
    w = V.evaluate_clip(clip, wob, body=body, samples=500, stride=6, icp=False, iou=False)
    h = V.rest_height(body, load_clip(clip)["gt_phenotype"]) * 1000
    assert w["height_spread_mm"] == pytest.approx(0.005 * h, rel=0.05)
    assert w["p2s_icp_cm"] is None and w["accel_mm"] > 1.0


def test_methods_table_heatmap_and_cli(clip, body, tmp_path, capsys):
    from mgt.cli.main import main
    from mgt.data.clips import load_clip

    c = load_clip(clip)
    for name, v in (("truth", c["gt_vertices"]), ("input", c["est_vertices"])):
        (tmp_path / "pred" / name / clip.name).mkdir(parents=True)
        np.savez(tmp_path / "pred" / name / clip.name / "vertices.npz", vertices=v, faces=body.faces)
    res = V.evaluate_methods(clip.parent, tmp_path / "pred", samples=300, stride=6, icp=False, progress=False)
    assert set(res["methods"]) == {"truth", "input"} and res["clips"] == [clip.name]
    assert res["methods"]["truth"]["mean"]["accel_mm"] < 1e-6 < res["methods"]["input"]["mean"]["accel_mm"]
    png = V.heatmap_png(clip, tmp_path / "pred" / "input" / clip.name / "vertices.npz", tmp_path / "h.png",
                        body=body)
    import cv2

    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 2 * 16 * 5  # two panels of >= 5 regions
    assert main(["evaluate", "--video", str(clip.parent), "--pred", str(tmp_path / "pred"), "--methods", "input",
                 "--stride", "6", "--samples", "300", "--no-icp", "--no-progress", "--out", str(tmp_path / "o")]) == 0
    out = json.loads((tmp_path / "o" / "video_results.json").read_text())
    assert out["methods"]["input"]["mean"]["accel_mm"] == pytest.approx(res["methods"]["input"]["mean"]["accel_mm"])
    assert "| input |" in capsys.readouterr().out
    assert main(["evaluate", "--video", str(clip.parent), "--no-progress"]) == 2  # no --pred: one clear error


def test_acceptance_lines_say_pass_or_by_how_much_missed():
    def m(**kw):
        mean = dict.fromkeys(V.SUMMARY)
        mean.update(kw)
        return {"mean": mean, "clips": []}

    res = {"clips": ["a"], "methods": {"perframe": m(accel_mm=10.0, chamfer_icp_cm=1.0),
                                       "photo": m(accel_mm=2.0, chamfer_icp_cm=1.1, height_spread_mm=7.0),
                                       "input": m(accel_mm=40.0), "bodies": m(accel_mm=10.0, height_spread_mm=1.0)}}
    text = V.acceptance_table(res)
    assert "2.000 / 10.000 = 0.20x -> pass" in text
    assert "1.100 / 1.000 = 1.10x -> MISSED by 1.05x" in text
    assert "10.000 / 40.000 = 0.25x -> pass" in text
    assert "height spread 7.00 mm <= 5 mm -> MISSED by 2.00 mm" in text


def test_jitter_plot(tmp_path):
    import cv2

    png = V.jitter_plot_png({"per-frame": np.linspace(0, 30, 48), "temporal": np.full(48, 3.0)}, tmp_path / "j.png",
                            fps=25.0)
    img = cv2.imread(str(png))
    assert img.shape == (280, 640, 3) and (img < 250).any()
    with pytest.raises(ValueError, match="nothing to plot"):
        V.jitter_plot_png({}, tmp_path / "k.png")


def test_keypoint_chain_stature_is_rigid_invariant():
    rng = np.random.default_rng(2)
    j = rng.normal(size=(1, 17, 3))
    from scipy.spatial.transform import Rotation

    moved = Rotation.from_rotvec([0.1, 0.7, -0.4]).apply(j[0])[None] + 3.0
    s = V.stature_chain(np.concatenate([j, moved, 2 * j]))
    assert s[1] == pytest.approx(s[0]) and s[2] == pytest.approx(2 * s[0])
    with pytest.raises(ValueError, match="COCO-17"):
        V.stature_chain(np.zeros((2, 16, 3)))
