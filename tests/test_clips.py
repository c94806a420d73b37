"""Video clips with ground truth (``mgt.data.clips``) and the time-correlated estimator errors."""

import json

import numpy as np
import pytest
import torch

from mgt.data.clips import (
    ClipConfig,
    crossing_clip,
    ease_keys,
    generate_clips,
    list_clips,
    load_clip,
    sample_motion,
    smootherstep,
)
from mgt.data.estimator import TemporalErrorConfig, correlated_normal, estimator_error_sequence

TINY = {"frames": 8, "width": 48, "height": 48}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, body):
    root = tmp_path_factory.mktemp("clips")
    manifest = generate_clips(root, "test", 1, 3, ClipConfig(**TINY), progress=False)
    return root, manifest


def test_tiny_clip_files_shapes_and_formats(tiny, body):
    import cv2

    from mgt.inference.inputs import body_vertices, read_camera
    from mgt.io import read_mask

    root, manifest = tiny
    (clip,) = list_clips(root / "test")
    assert manifest["complete"] and [c["name"] for c in manifest["clips"]] == ["clip_00000"]
    c = load_clip(clip)
    n, f = body.n_vertices, TINY["frames"]
    for key in ("gt_vertices", "gt_body_vertices", "est_vertices"):
        assert c[key].shape == (f, n, 3) and c[key].dtype == np.float32
    assert c["gt_joints"].shape == (f, 17, 3) and c["K"].shape == (f, 3, 3)
    assert c["est_phenotype"].shape == (f, len(body.phenotype_labels))
    # the video is what `mgt video` reads: its frame count and size
    cap = cv2.VideoCapture(str(clip / "video.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == f and int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == TINY["width"]
    cap.release()
    # bodies.jsonl poses to the stored estimate; cameras.jsonl reads as the video reader reads it; masks match the GT
    from mgt.evaluation.video import silhouette_iou

    bodies = [json.loads(x) for x in (clip / "bodies.jsonl").read_text().splitlines()]
    cams = [json.loads(x) for x in (clip / "cameras.jsonl").read_text().splitlines()]
    assert len(bodies) == len(cams) == f and [b["frame"] for b in bodies] == list(range(f))
    for k in (0, f - 1):
        v = body_vertices(bodies[k], body, name="bodies", video=True)
        assert np.abs(v - c["est_vertices"][k]).max() < 1e-4
        cam = read_camera(cams[k], TINY["width"], TINY["height"], video=True)
        mask = read_mask(clip / "masks" / f"{k:06d}.png", (TINY["height"], TINY["width"]))
        assert mask.any() and silhouette_iou(c["gt_vertices"][k], body.faces, cam, mask) > 0.85
    # the estimate is off, but not wildly: a few cm on average
    err = np.linalg.norm(c["est_vertices"] - c["gt_body_vertices"], axis=-1).mean()
    assert 0.003 < err < 0.2


def test_rerun_skips_finished_clips_and_redoes_an_interrupted_one(tiny):
    root, _ = tiny
    clip = root / "test" / "clip_00000"
    stamp = (clip / "gt.npz").stat().st_mtime_ns
    partial = root / "test" / "clip_00001.partial"
    partial.mkdir()
    (partial / "gt.npz").write_bytes(b"half")
    m = generate_clips(root, "test", 2, 3, ClipConfig(**TINY), progress=False)
    assert m["last_run"]["generated"] == 1 and len(m["clips"]) == 2
    assert (clip / "gt.npz").stat().st_mtime_ns == stamp and not partial.exists()
    assert load_clip(root / "test" / "clip_00001")["gt_vertices"].shape[0] == TINY["frames"]
    with pytest.raises(ValueError, match="other settings"):
        generate_clips(root, "test", 2, 4, ClipConfig(**TINY), progress=False)


@pytest.mark.parametrize("motion", ["walk", "turn", "arm_swing", "sit_down"])
def test_motion_is_smooth_within_limits_and_on_the_floor(body, motion):
    from mgt.body.skeleton import within_limits

    cfg = ClipConfig(frames=30)
    ph = np.full(len(body.phenotype_labels), 0.5)
    m = sample_motion(body, np.random.default_rng(11), ph, cfg, motion)
    assert m["motion"] == motion and m["bone_rotations"].shape == (30, len(body.bone_labels), 3)
    assert within_limits(body, m["bone_rotations"], tol_deg=1e-3).all()
    from mgt.data.clips import _params

    with torch.no_grad():
        v = body.pose(_params(ph, m["bone_rotations"], m["global_orient"], m["translation"])).numpy()
    acc = np.linalg.norm(v[2:] - 2 * v[1:-1] + v[:-2], axis=-1)  # (28, n) metres / frame^2
    assert acc.max() < 0.06 and acc.mean() < 0.01  # < 37 m/s^2 anywhere at 25 fps (a foot's in a real gait), small
    # on average
    assert np.abs(v[..., 2].min(1)).max() < 0.03  # the lowest point stays near the floor
    if motion == "walk":
        assert np.linalg.norm(m["translation"][-1, :2] - m["translation"][0, :2]) > 0.3  # walked
    if motion == "turn":
        from scipy.spatial.transform import Rotation

        fwd = Rotation.from_rotvec(m["global_orient"]).apply([0.0, -1.0, 0.0])
        assert np.degrees(np.arccos(np.clip(fwd[0] @ fwd[-1], -1, 1))) > 50


def test_easing_hits_the_keys_with_zero_velocity():
    assert smootherstep(np.array([0.0, 0.5, 1.0])).tolist() == [0.0, 0.5, 1.0]
    keys, kt = np.array([[0.0], [1.0], [3.0]]), np.array([0.0, 1.0, 2.0])
    t = np.linspace(0, 2, 201)
    x = ease_keys(keys, kt, t)[:, 0]
    assert x[0] == 0 and x[100] == 1 and x[-1] == 3 and (np.diff(x) >= -1e-12).all()
    assert abs(x[101] - x[100]) < 5e-5 < abs(x[51] - x[50])  # zero velocity at a key (cubic start), not between


def test_estimator_errors_are_correlated_over_time(body):
    f = 200
    gt = body.default_params(f)  # zero rotations: the estimate's bone rotations are the noise itself
    rng = np.random.default_rng(0)
    est = estimator_error_sequence(body, gt, rng, temporal=TemporalErrorConfig(rho=0.9, jitter=0.2))
    white = estimator_error_sequence(body, gt, np.random.default_rng(0),
                                     temporal=TemporalErrorConfig(rho=0.0, jitter=1.0))

    def lag1(x):
        x = x.reshape(f, -1)
        x = x[:, x.std(0) > 0]
        x = x - x.mean(0)
        return float((x[1:] * x[:-1]).sum() / (x * x).sum())

    r = lag1(est.bone_rotations.numpy())
    assert 0.55 < r < 0.85  # (1 - jitter) rho = 0.72
    assert abs(lag1(white.bone_rotations.numpy())) < 0.1
    # the marginal spread equals the per-sample estimator's (limb sigma of the default config: 4 degrees)
    from mgt.data.estimator import EstimatorErrorConfig

    sig = EstimatorErrorConfig().bone_sigmas(body.bone_labels)
    i = int(np.argmax(sig))
    assert 0.6 < est.bone_rotations[:, i].numpy().std() / sig[i] < 1.3
    # the shape error is mostly one bias for the clip: its frame-to-frame change is small against its size
    ph = est.phenotype.numpy() - gt.phenotype.numpy()
    assert np.abs(np.diff(ph, axis=0)).mean() < 0.5 * np.abs(ph).mean()
    z = correlated_normal(np.random.default_rng(1), 5000, (), 0.9, 0.0)
    assert abs(z.std() - 1) < 0.1 and abs(np.corrcoef(z[1:], z[:-1])[0, 1] - 0.9) < 0.03


def test_sequence_errors_check_their_inputs(body):
    gt = body.default_params(4)
    with pytest.raises(ValueError, match="temporal.rho"):
        estimator_error_sequence(body, gt, np.random.default_rng(0), temporal=TemporalErrorConfig(rho=1.0))
    with pytest.raises(ValueError, match="camera_center"):
        estimator_error_sequence(body, gt, np.random.default_rng(0), camera_center=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="frames"):
        ClipConfig(frames=2)
    with pytest.raises(ValueError, match="motions"):
        ClipConfig(motions=("dance",))


def test_crossing_clip_two_people_one_hides_the_other(tmp_path, body):
    info = crossing_clip(tmp_path / "x", frames=12, width=48, height=48, seed=1, body=body)
    assert info["start_a"][0] < 24 < info["start_b"][0]  # a starts left, b right
    assert info["occluded_frames"] and 0 < min(info["occluded_frames"]) and max(info["occluded_frames"]) < 11
    with np.load(tmp_path / "x" / "gt.npz") as d:
        box_a, box_b = d["box_a"], d["box_b"]
        assert d["vertices_a"].shape == (12, body.n_vertices, 3)
    ca, cb = box_a[:, 0::2].mean(1), box_b[:, 0::2].mean(1)
    assert ca[-1] > cb[-1]  # they have crossed
    assert len(list((tmp_path / "x" / "masks_a").glob("*.png"))) == 12
    assert len((tmp_path / "x" / "bodies_b.jsonl").read_text().splitlines()) == 12


def test_cli_generate_clips(tmp_path, capsys):
    from mgt.cli.main import main

    assert main(["generate", str(tmp_path), "--clips", "--split", "s", "--count", "1", "--frames", "4", "--set",
                 "width=32", "height=32", "--no-progress"]) == 0
    assert "1 clips of 4 frames" in capsys.readouterr().out
    assert (tmp_path / "s" / "clip_00000" / "video.mp4").is_file()
    assert main(["generate", str(tmp_path), "--clips", "--condition", "waist_up", "--no-progress"]) == 2
