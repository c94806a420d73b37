"""mgt video: per-frame reconstruction in one topology, outputs, resume after interruption, bad input."""

import json

import numpy as np
import pytest
import torch

from mgt.inference.api import Reconstructor
from mgt.inference.video import run_video
from mgt.model import MGTNet, ModelConfig

SMALL = dict(width=4, latent=8, heads=2, norm="instance", afen_width=4)
FRAMES = 5


@pytest.fixture(scope="module")
def clip(tiny_sample, tmp_path_factory):
    """A 5-frame MP4 of a synthetic subject whose body turns a little each frame, with its JSONL files."""
    from clips import write_camera, write_turning_clip

    root = tmp_path_factory.mktemp("clip")
    lines = write_turning_clip(root / "clip.mp4", tiny_sample, FRAMES, 2, 0.05, 6)
    (root / "bodies.jsonl").write_text("\n".join(lines) + "\n")
    write_camera(root / "camera.json", tiny_sample)
    return root


@pytest.fixture(scope="module")
def recon(body):
    torch.manual_seed(0)
    model = MGTNet(ModelConfig(**SMALL, out_init_scale=0.1), body.template_vertices, body.faces)
    return Reconstructor(model, body, source="test")


def _run(recon, clip, out, **kw):
    return run_video(recon, clip / "clip.mp4", clip / "bodies.jsonl", out, camera=clip / "camera.json",
                     progress=False, **kw)


def test_video_outputs_share_the_template_topology(recon, clip, tmp_path, body):
    import cv2

    from mgt.inference.export import read_animated_glb

    rep = _run(recon, clip, tmp_path / "v", batch=2, ply=True)
    data = np.load(tmp_path / "v" / "vertices.npz")
    assert data["vertices"].shape == (FRAMES, body.n_vertices, 3)
    assert np.array_equal(data["faces"], body.faces), "video faces differ from the template"
    frames, faces, fps = read_animated_glb(tmp_path / "v" / "sequence.glb")
    np.testing.assert_allclose(frames, data["vertices"], atol=1e-5)
    assert np.array_equal(faces, body.faces) and fps == pytest.approx(10.0)
    cap = cv2.VideoCapture(str(tmp_path / "v" / "overlay.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == FRAMES
    cap.release()
    import trimesh

    m = trimesh.load(tmp_path / "v" / "frames" / "000003.ply", process=False)
    np.testing.assert_allclose(m.vertices, data["vertices"][3], atol=1e-5)
    assert np.array_equal(m.faces, body.faces)
    assert not (tmp_path / "v" / ".partial").exists() and rep["frames"] == FRAMES
    # batching across frames does not change a frame's result
    cap = cv2.VideoCapture(str(clip / "clip.mp4"))
    for _ in range(3):
        ok, frame = cap.read()
    cap.release()
    body3 = json.loads((clip / "bodies.jsonl").read_text().splitlines()[2])
    single = recon.reconstruct(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), body3, camera=clip / "camera.json")
    np.testing.assert_allclose(single.vertices, data["vertices"][2], atol=1e-4)


def _interrupt_second_batch(monkeypatch):
    """Make the second network pass raise KeyboardInterrupt (Ctrl-C mid-video); returns the original method."""
    calls = {"n": 0}
    original = Reconstructor.reconstruct_batch

    def flaky(self, items):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return original(self, items)

    monkeypatch.setattr(Reconstructor, "reconstruct_batch", flaky)
    return original


def test_interrupted_video_resumes_from_the_last_finished_frame(recon, clip, tmp_path, monkeypatch):
    full = _run(recon, clip, tmp_path / "full", batch=2, overlay=False)
    original = _interrupt_second_batch(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        _run(recon, clip, tmp_path / "cut", batch=2, overlay=False)
    assert not (tmp_path / "cut" / "vertices.npz").exists()  # nothing final before all frames are done
    monkeypatch.setattr(Reconstructor, "reconstruct_batch", original)
    rep = _run(recon, clip, tmp_path / "cut", batch=2, overlay=False)
    assert rep["resumed_from"] == 2 and full["resumed_from"] == 0
    np.testing.assert_allclose(np.load(tmp_path / "cut" / "vertices.npz")["vertices"],
                               np.load(tmp_path / "full" / "vertices.npz")["vertices"], atol=1e-6)


def test_smoothing_is_the_one_euro_filter_of_the_raw_sequence(recon, clip, tmp_path):
    from mgt.inference.temporal import one_euro

    _run(recon, clip, tmp_path / "raw", overlay=False)
    _run(recon, clip, tmp_path / "smooth", overlay=False, smooth={"min_cutoff": 0.5, "beta": 0.0})
    raw = np.load(tmp_path / "raw" / "vertices.npz")["vertices"]
    smooth = np.load(tmp_path / "smooth" / "vertices.npz")["vertices"]
    np.testing.assert_allclose(smooth, one_euro(raw, min_cutoff=0.5, beta=0.0, fps=10.0), atol=1e-5)
    assert np.abs(smooth - raw)[1:].max() > 1e-4


def test_zero_phase_smoothing_is_the_gaussian_of_the_raw_sequence(recon, clip, tmp_path):
    from mgt.inference.temporal import gaussian_smooth

    _run(recon, clip, tmp_path / "raw", overlay=False)
    rep = _run(recon, clip, tmp_path / "g", overlay=False, smooth={"method": "gaussian", "sigma": 1.0})
    raw = np.load(tmp_path / "raw" / "vertices.npz")["vertices"]
    smooth = np.load(tmp_path / "g" / "vertices.npz")["vertices"]
    np.testing.assert_array_equal(smooth, gaussian_smooth(raw, 1.0))
    assert np.abs(smooth - raw).max() > 1e-4 and rep["smooth"] == {"method": "gaussian", "sigma": 1.0}
    with pytest.raises(ValueError, match="one 'sigma' >= 0"):
        _run(recon, clip, tmp_path / "bad", overlay=False, smooth={"method": "gaussian", "sigma": -1})
    with pytest.raises(ValueError, match="expected One-Euro parameters"):
        _run(recon, clip, tmp_path / "bad", overlay=False, smooth={"method": "kalman"})
    assert not (tmp_path / "bad").exists()


def test_one_size_gives_every_frame_the_clips_median_size(recon, clip, tmp_path, body):
    """--one-size on top of the smoothing: the smoothed frames, each scaled about its centroid to one size."""
    from mgt.inference.temporal import constant_size, gaussian_smooth, part_size, rigid_cores

    _run(recon, clip, tmp_path / "raw", overlay=False)
    rep = _run(recon, clip, tmp_path / "s", overlay=False, smooth={"method": "gaussian", "sigma": 1.0},
               one_size=True)
    raw = np.load(tmp_path / "raw" / "vertices.npz")["vertices"]
    out = np.load(tmp_path / "s" / "vertices.npz")["vertices"]
    parts = rigid_cores(body.skinning_weights())
    want = gaussian_smooth(raw, 1.0)
    constant_size(want.copy(), parts, out=want)
    np.testing.assert_allclose(out, want, atol=1e-6)
    sizes = [part_size(f, parts) for f in out]
    assert np.ptp(sizes) < 1e-6 and rep["one_size"]["size_m"] == pytest.approx(sizes[0], abs=1e-6)


def test_bad_video_inputs_are_named_and_leave_no_outputs(recon, clip, tmp_path):
    lines = (clip / "bodies.jsonl").read_text().splitlines()
    (tmp_path / "short.jsonl").write_text("\n".join(lines[:3]) + "\n")
    with pytest.raises(ValueError, match="has 5 frames but .*short.jsonl has 3 bodies"):
        run_video(recon, clip / "clip.mp4", tmp_path / "short.jsonl", tmp_path / "o1", progress=False)
    bad = list(lines)
    bad[3] = json.dumps({"frame": 3, "vertices": [[0.0, 0.0, 0.0]] * 7})
    (tmp_path / "bad.jsonl").write_text("\n".join(bad) + "\n")
    with pytest.raises(ValueError, match="bad.jsonl: frame 3: body has 7 vertices"):
        run_video(recon, clip / "clip.mp4", tmp_path / "bad.jsonl", tmp_path / "o2",
                  camera=clip / "camera.json", progress=False)
    assert not (tmp_path / "o2" / "vertices.npz").exists()
    (tmp_path / "junk.mp4").write_bytes(b"\x00" * 100)
    with pytest.raises(ValueError, match="junk.mp4: not a readable video"):
        run_video(recon, tmp_path / "junk.mp4", clip / "bodies.jsonl", tmp_path / "o3", progress=False)
    (tmp_path / "broken.jsonl").write_text(lines[0] + "\n{oops\n")
    with pytest.raises(ValueError, match="broken.jsonl: line 2: malformed JSON"):
        run_video(recon, clip / "clip.mp4", tmp_path / "broken.jsonl", tmp_path / "o4", progress=False)


def test_an_unfinished_run_of_another_job_is_not_mixed_in(recon, clip, tmp_path, monkeypatch):
    original = Reconstructor.reconstruct_batch

    def stop(self, items):
        raise KeyboardInterrupt

    monkeypatch.setattr(Reconstructor, "reconstruct_batch", stop)
    with pytest.raises(KeyboardInterrupt):
        _run(recon, clip, tmp_path / "o", batch=2)
    monkeypatch.setattr(Reconstructor, "reconstruct_batch", original)
    (tmp_path / "o" / ".partial" / "progress.json").write_text(json.dumps({"job": {"video": "x"}, "done": 2}))
    with pytest.raises(ValueError, match="unfinished run of another job"):
        _run(recon, clip, tmp_path / "o", batch=2)


def test_resume_is_keyed_by_content_and_options_not_paths(recon, clip, tmp_path, monkeypatch, body):
    """Replacing the weights file at the same path, or adding --ply, refuses to resume; --restart starts over."""
    weights = tmp_path / "w.pt"
    weights.write_bytes(b"weights v1")
    rec = Reconstructor(recon.model, body, source=str(weights))
    original = _interrupt_second_batch(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        _run(rec, clip, tmp_path / "o", batch=2, overlay=False)
    monkeypatch.setattr(Reconstructor, "reconstruct_batch", original)
    with pytest.raises(ValueError, match=r"another job \(ply differ\).*--restart"):
        _run(rec, clip, tmp_path / "o", batch=2, overlay=False, ply=True)
    weights.write_bytes(b"weights v2")  # same path, other content
    with pytest.raises(ValueError, match=r"another job \(weights differ\)"):
        _run(rec, clip, tmp_path / "o", batch=2, overlay=False)
    rep = _run(rec, clip, tmp_path / "o", batch=2, overlay=False, ply=True, restart=True)
    assert rep["resumed_from"] == 0 and len(list((tmp_path / "o" / "frames").glob("*.ply"))) == FRAMES


def test_a_frame_key_that_is_not_an_integer_is_an_error(recon, clip, tmp_path):
    lines = (clip / "bodies.jsonl").read_text().splitlines()
    row = json.loads(lines[1])
    row["frame"] = None
    lines[1] = json.dumps(row)
    (tmp_path / "b.jsonl").write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="b.jsonl: frame 1: frame: expected an integer, got null"):
        run_video(recon, clip / "clip.mp4", tmp_path / "b.jsonl", tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()


def test_video_frames_are_fitted_to_their_masks_with_warm_start(recon, clip, tiny_sample, tmp_path):
    from mgt.fitting.image_fit import ImageFitConfig
    from mgt.io import write_image

    masks = tmp_path / "masks"
    for k in range(FRAMES):
        write_image(masks / f"m{k:03d}.png", np.roll(tiny_sample["mask"] > 0, 2 * k, axis=1).astype(np.uint8) * 255)
    cfg = ImageFitConfig(translation_iters=10, shape_iters=(10, 10))
    rep = _run(recon, clip, tmp_path / "o", overlay=False, masks=masks, fit_cfg=cfg)
    assert rep["fit"]["frames"] == FRAMES and rep["fit"]["iou_after_mean"] >= rep["fit"]["iou_before_mean"]
    counts, flagged = rep["fit"]["verdicts"], rep["fit"]["flagged_frames"]  # every frame judged, as an image is
    assert sum(counts.values()) == FRAMES and len(flagged) == counts["doubtful"] + counts["failed"]
    assert all(f["verdict"] in ("doubtful", "failed") and f["reasons"] for f in flagged)
    plain = np.load(tmp_path / "o" / "vertices.npz")["vertices"]
    assert plain.shape == (FRAMES, recon.body_model.n_vertices, 3) and np.isfinite(plain).all()
    (masks / "m004.png").unlink()
    with pytest.raises(ValueError, match="4 mask images for 5 frames"):
        _run(recon, clip, tmp_path / "o2", overlay=False, masks=masks, fit_cfg=cfg)


def test_warm_start_states_of_every_chain_round_trip_and_an_old_single_state_serves_each(tmp_path):
    """The fit's warm-start chains (``FIT_CHAINS``) are saved together, a chain without a state stays without one,
    and an unfinished run of an earlier version (one state, no chains) resumes with that state in every chain."""
    import torch

    from mgt.inference import video

    state = {"translation": torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64),
             "coarse": [torch.arange(6, dtype=torch.float64).reshape(2, 3), torch.ones((4, 3), dtype=torch.float64)],
             "rotations": torch.full((2, 3), 0.5, dtype=torch.float64)}
    warm = [None] * video.FIT_CHAINS
    warm[-1] = state
    name = video._save_warm(tmp_path / "w.npz", warm)
    back = video._load_warm(tmp_path / name)
    assert len(back) == video.FIT_CHAINS and all(b is None for b in back[:-1])
    assert torch.equal(back[-1]["translation"], state["translation"])
    assert all(torch.equal(a, b) for a, b in zip(back[-1]["coarse"], state["coarse"], strict=True))
    assert torch.equal(back[-1]["rotations"], state["rotations"])
    assert video._save_warm(tmp_path / "none.npz", [None] * video.FIT_CHAINS) is None
    assert not (tmp_path / "none.npz").exists()
    np.savez(tmp_path / "old.npz", translation=state["translation"].numpy(), coarse_0=state["coarse"][0].numpy())
    old = video._load_warm(tmp_path / "old.npz")
    assert len(old) == video.FIT_CHAINS and all(torch.equal(o["translation"], state["translation"]) for o in old)
    assert all(o["rotations"] is None and len(o["coarse"]) == 1 for o in old)


def test_texture_writes_one_textured_sequence_of_the_same_frames(recon, clip, tmp_path, body):
    """``texture=True`` (``mgt video --texture``): sequence_textured.glb holds every frame of vertices.npz (seams
    split: each of its vertices is one template vertex) and one texture image baked from the clip."""
    from mgt.avatar.clip_texture import read_textured_sequence_glb

    rep = _run(recon, clip, tmp_path / "v", batch=2, overlay=False, texture=True)
    data = np.load(tmp_path / "v" / "vertices.npz")
    got = read_textured_sequence_glb(tmp_path / "v" / "sequence_textured.glb")
    assert got["frames"].shape[0] == FRAMES and got["texture"].ndim == 3 and got["texture"].std() > 0
    # every vertex of the split mesh is a copy of a template vertex: the nearest one of frame 2 is at 0
    from scipy.spatial import cKDTree

    d, _ = cKDTree(data["vertices"][2]).query(got["frames"][2])
    assert d.max() < 1e-5
    assert rep["files"]["textured_glb"].endswith("sequence_textured.glb") and rep["texture"] is not None


def test_each_fitted_frame_gets_a_verdict_and_the_flagged_ones_are_named(capsys):
    """A frame whose fitted mesh misses its mask is failed, one that matches is ok; the CLI warns with the first
    flagged frame's reasons."""
    from mgt.cli.infer import _warn_frames
    from mgt.inference.video import _judge_frame, _new_fit_report

    rep = _new_fit_report()
    _judge_frame(rep, 0, {"accepted": True, "iou_before": 0.8, "iou_after": 0.95, "checks": {}})
    _judge_frame(rep, 1, {"accepted": True, "iou_before": 0.3, "iou_after": 0.2, "checks": {}})
    older = {"frames": 0}  # a progress file of an older version: no verdicts yet
    _judge_frame(older, 7, {"accepted": True, "iou_before": 0.8, "iou_after": 0.6, "checks": {}})
    assert rep["verdicts"] == {"ok": 1, "doubtful": 0, "failed": 1} and older["verdicts"]["doubtful"] == 1
    assert rep["flagged"][0][:2] == [1, "failed"] and "IoU 0.20" in rep["flagged"][0][2][0]
    _warn_frames({"verdicts": rep["verdicts"], "flagged_frames": [{"frame": 1, "verdict": "failed",
                                                                   "reasons": rep["flagged"][0][2]}]})
    err = capsys.readouterr().err
    assert "1 frame(s) FAILED and 0 DOUBTFUL of 2 fitted" in err and "frame 1: the mesh's outline" in err
    _warn_frames({"verdicts": {"ok": 2, "doubtful": 0, "failed": 0}, "flagged_frames": []})
    assert capsys.readouterr().err == ""
