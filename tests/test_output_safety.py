"""No data loss in output folders (``mgt.outputs``, ``mgt.io``): every output path is checked before anything is
written, files are written aside and renamed into place (a failed run leaves the previous outputs as they were),
only files a command listed in its own manifest are ever deleted, a killed run's temporaries are found by their
dead pid (not their age, ``OUT/detect/`` included), and SIGTERM / SIGINT become a clean stop."""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

from mgt.io import remove_stale_temporaries, write_image
from mgt.outputs import LOCK, MANIFEST, OutputLock, StagedOutputs, check_output_paths, read_manifest, write_outputs

DEAD_PID = 999_999_999  # above any pid_max: no such process


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _write(stage: Path, names: dict) -> dict:
    files = {}
    for rel, text in names.items():
        (stage / rel).parent.mkdir(parents=True, exist_ok=True)
        (stage / rel).write_text(text)
        files[rel] = stage / rel
    return files


# ---------------------------------------------------------------------------- checks before writing
def test_paths_in_the_way_are_named_before_anything_is_written(tmp_path):
    out = tmp_path / "out"
    (out / "body.json").mkdir(parents=True)
    (out / "detect").parent.mkdir(exist_ok=True)
    with pytest.raises(OSError, match=r"out/body.json: is a folder where an output file goes; move it away"):
        check_output_paths(out, ["reconstruction.obj", "body.json"])
    (out / "body.json").rmdir()
    (out / "detect").write_text("a file")
    with pytest.raises(OSError, match=r"out/detect: is a file, where an output folder goes"):
        check_output_paths(out, ["reconstruction.obj", "detect/keypoints.json"])
    with pytest.raises(OSError, match=r"out/detect/masks: lies inside .*out/detect, which is a file"):
        check_output_paths(out / "detect" / "masks", ["000000.png"])
    (tmp_path / "file").write_text("x")
    with pytest.raises(OSError, match=r"file: is a file, where an output folder goes"):
        check_output_paths(tmp_path / "file", ["a.obj"])
    with pytest.raises(ValueError, match="relative to the output folder"):
        check_output_paths(out, ["../escape.obj"])
    check_output_paths(tmp_path / "new" / "folder", ["a/b/c.obj", "d/"])  # nothing there yet: fine
    assert not (tmp_path / "new").exists()


# ---------------------------------------------------------------------------- staging, commit, manifest
def test_a_run_that_fails_before_its_commit_leaves_the_previous_outputs(tmp_path):
    out = tmp_path / "out"
    write_outputs(out, "cmd", lambda stage: _write(stage, {"a.txt": "run 1", "sub/b.txt": "run 1"}))
    before = _snapshot(out)
    with pytest.raises(RuntimeError, match="boom"), StagedOutputs(out, "cmd") as st:
        _write(st.stage, {"a.txt": "run 2"})
        raise RuntimeError("boom")
    assert _snapshot(out) == before and not list(out.glob(".mgt-stage.*")) and not (out / LOCK).exists()


def test_a_path_in_the_way_at_commit_moves_nothing(tmp_path):
    out = tmp_path / "out"
    write_outputs(out, "cmd", lambda stage: _write(stage, {"a.txt": "run 1"}))
    (out / "b.txt").mkdir()
    (out / "b.txt" / "mine.txt").write_text("the user's")
    before = _snapshot(out)
    with pytest.raises(OSError, match=r"b.txt: is a folder where an output file goes"):
        write_outputs(out, "cmd", lambda stage: _write(stage, {"a.txt": "run 2", "b.txt": "run 2"}))
    assert _snapshot(out) == before and not list(out.glob(".mgt-stage.*"))


def test_only_files_the_same_command_wrote_are_ever_deleted(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mask_7.png").write_text("the user's own")
    first = write_outputs(out, "detect", lambda stage: _write(stage, {f"mask_{k}.png": "1" for k in range(3)}))
    assert first["mask_2.png"] == out / "mask_2.png"
    write_outputs(out, "other", lambda stage: _write(stage, {"x/report.json": "other command"}))
    write_outputs(out, "detect", lambda stage: _write(stage, {"mask_0.png": "2"}))
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == ["mask_0.png", "mask_7.png", "x"]
    assert (out / "mask_0.png").read_text() == "2" and (out / "mask_7.png").read_text() == "the user's own"
    assert read_manifest(out) == {"mask_0.png": "detect", "x/report.json": "other"}
    (out / MANIFEST).write_text("{broken")  # an unreadable manifest: nothing counts as ours
    write_outputs(out, "other", lambda stage: _write(stage, {"y.txt": "y"}))
    assert (out / "x" / "report.json").is_file()


def test_reports_name_the_final_paths_not_the_staging_folder(tmp_path):
    out = tmp_path / "out"

    def write(stage):
        files = _write(stage, {"m.obj": "mesh"})
        report = {"files": {k: str(v) for k, v in files.items()}}
        (stage / "r.json").write_text(json.dumps(report))
        return {**files, "report": stage / "r.json"}

    files = write_outputs(out, "cmd", write, reports=("r.json",))
    assert json.loads((out / "r.json").read_text())["files"] == {"m.obj": str(out / "m.obj")}
    assert files["report"] == out / "r.json"


# ---------------------------------------------------------------------------- killed runs: by pid, not by age
def test_a_killed_runs_temporaries_are_removed_by_pid_whatever_their_age(tmp_path):
    out = tmp_path / "out"
    (out / "detect" / "masks").mkdir(parents=True)
    dead = [out / f".reconstruction.{DEAD_PID}-abcd1234.tmp.obj",
            out / "detect" / f".keypoints.{DEAD_PID}-x_y_z_12.tmp.json",
            out / "detect" / "masks" / f".000001.{DEAD_PID}-abcdefgh.tmp.png"]
    live = [out / f".reconstruction.{os.getppid()}-abcd1234.tmp.obj",
            out / f".vertices.{os.getpid()}-abcd1234.tmp.npz"]
    user = [out / ".notes.tmp.txt", out / "detect" / "notes.txt"]
    for p in dead + live + user:
        p.write_text("x")
    stage = out / "detect" / f".mgt-stage.{DEAD_PID}-abcdefgh"
    stage.mkdir()
    (stage / "keypoints.json").write_text("half")
    (out / LOCK).write_text(json.dumps({"pid": DEAD_PID, "command": "detect"}))  # left by a SIGKILL
    with OutputLock(out, "detect"):
        pass
    assert all(p.exists() for p in live + user) and not any(p.exists() for p in dead) and not stage.exists()
    assert not (out / LOCK).exists()
    old_style = out / ".mesh.ab12CD34.tmp.obj"  # no pid in the name (an older version): by age only
    old_style.write_text("x")
    assert remove_stale_temporaries(out) == [] and old_style.exists()
    os.utime(old_style, (0, 0))
    assert remove_stale_temporaries(out) == [old_style]


def test_a_live_run_keeps_the_folder_to_itself(tmp_path):
    from mgt.outputs import _start_time

    out = tmp_path / "out"
    out.mkdir()
    parent = os.getppid()
    (out / LOCK).write_text(json.dumps({"pid": parent, "start": _start_time(parent), "command": "video"}))
    with pytest.raises(OSError, match=rf"another run \(`mgt video`, pid {parent}\) is writing into this folder"):
        with OutputLock(out, "video"):
            pass
    (out / LOCK).write_text(json.dumps({"pid": parent, "start": "1", "command": "video"}))  # a reused pid
    with OutputLock(out, "video"), OutputLock(out, "video"):  # re-entrant in one process
        assert json.loads((out / LOCK).read_text())["pid"] == os.getpid()
    assert not (out / LOCK).exists()


def test_a_lock_on_a_new_folder_leaves_no_empty_folder(tmp_path):
    with pytest.raises(ValueError, match="bad input"), OutputLock(tmp_path / "new", "video"):
        raise ValueError("bad input")
    assert not (tmp_path / "new").exists()


# ---------------------------------------------------------------------------- signals
def test_sigterm_and_sigint_become_a_clean_stop_once():
    from mgt.cli.signals import Interrupted, exit_code, handle_signals, signal_name

    steps, before = [], signal.getsignal(signal.SIGTERM)
    with pytest.raises(Interrupted) as info, handle_signals():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):  # the handler runs between bytecodes
                pass
        finally:
            os.kill(os.getpid(), signal.SIGTERM)  # a second signal during the clean-up is ignored
            steps.append("cleaned up")
    assert steps == ["cleaned up"] and exit_code(info.value) == 143 and signal_name(info.value) == "SIGTERM"
    assert signal.getsignal(signal.SIGTERM) == before
    with pytest.raises(KeyboardInterrupt) as info, handle_signals():
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(1000):
            pass
    assert exit_code(info.value) == 130 and signal_name(info.value) == "SIGINT"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


# ---------------------------------------------------------------------------- the commands
@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    skimage_data = pytest.importorskip("skimage.data")
    root = tmp_path_factory.mktemp("photos")
    img = skimage_data.astronaut()
    write_image(root / "one.png", img)
    write_image(root / "two.png", np.concatenate([img, img[:, ::-1]], axis=1))
    return root


def test_mgt_detect_deletes_only_its_own_earlier_masks(photos, tmp_path, capsys):
    from mgt.cli.main import main

    out = tmp_path / "det"
    assert main(["detect", str(photos / "two.png"), "--out", str(out)]) == 0
    assert (out / "mask_1.png").is_file()
    (out / "mask_5.png").write_bytes(b"the user's own mask")
    (out / "notes.txt").write_text("mine")
    assert main(["detect", str(photos / "one.png"), "--out", str(out), "--no-overlay"]) == 0
    assert not (out / "mask_1.png").exists() and (out / "mask_0.png").is_file()
    assert (out / "mask_5.png").read_bytes() == b"the user's own mask" and (out / "notes.txt").read_text() == "mine"
    assert not (out / "overlay.png").exists()  # the earlier run's overlay (two people): ours, and out of date
    capsys.readouterr()


def test_mgt_detect_refuses_an_output_in_the_way_before_it_writes(photos, tmp_path, capsys):
    from mgt.cli.main import main

    out = tmp_path / "det"
    assert main(["detect", str(photos / "one.png"), "--out", str(out), "--no-overlay"]) == 0
    before = _snapshot(out)
    (out / "overlay.png").mkdir()
    assert main(["detect", str(photos / "one.png"), "--out", str(out)]) == 2
    assert "overlay.png: is a folder where an output file goes" in capsys.readouterr().err
    (out / "overlay.png").rmdir()
    assert _snapshot(out) == before


@pytest.mark.parametrize("in_the_way", ["detect", "body.json", "detect/keypoints_coco.json"])
def test_photo_reconstruct_checks_every_output_before_any_work(photos, tmp_path, capsys, in_the_way):
    """``detect`` a file, ``body.json`` a folder, ...: refused at once (no weights loaded, nothing replaced)."""
    from mgt.cli.main import main

    out = tmp_path / "rec"
    out.mkdir()
    for name in ("reconstruction.obj", "reconstruction.json", "body_estimate.obj"):
        (out / name).write_text(f"previous {name}")
    target = out / in_the_way
    if in_the_way == "detect":
        target.write_text("a file")
    else:
        target.mkdir(parents=True)
    before = _snapshot(out)
    assert main(["reconstruct", str(photos / "one.png"), "--out", str(out)]) == 2  # before any work
    err = capsys.readouterr().err
    assert str(target) in err and ("is a file" in err or "is a folder" in err) and "nothing was written" in err
    assert _snapshot(out) == before


def test_reconstruct_with_a_body_that_fails_while_writing_keeps_the_previous_outputs(tmp_path, tiny_sample, body,
                                                                                    monkeypatch, capsys):
    import cv2
    import torch

    from mgt.checkpoints import export_weights
    from mgt.cli.main import main
    from mgt.config import to_dict
    from mgt.inference import export
    from mgt.model import MGTNet, ModelConfig

    torch.manual_seed(0)
    model = MGTNet(ModelConfig(width=4, latent=8, heads=2, norm="instance", afen_width=4, out_init_scale=0.1),
                   body.template_vertices, body.faces)
    torch.save({"model": model.state_dict(), "model_config": to_dict(model.cfg), "template": model.topology,
                "config": {"body_model": "anny"}}, tmp_path / "ckpt.pt")
    weights = export_weights(tmp_path / "ckpt.pt", tmp_path / "w.pt")
    s = tiny_sample
    cv2.imwrite(str(tmp_path / "img.png"), cv2.cvtColor(s["image"], cv2.COLOR_RGB2BGR))
    (tmp_path / "cam.json").write_text(json.dumps({"K": s["K"].tolist(), "R": s["R"].tolist(), "t": s["t"].tolist()}))
    (tmp_path / "body.json").write_text(json.dumps({"vertices": s["est_body_vertices"].tolist()}))
    out = tmp_path / "out"
    args = ["reconstruct", str(tmp_path / "img.png"), "--body", str(tmp_path / "body.json"), "--camera",
            str(tmp_path / "cam.json"), "--weights", str(weights), "--out", str(out)]
    assert main(args) == 0
    rep = json.loads((out / "reconstruction.json").read_text())
    assert all(Path(p).parent == out for p in rep["files"].values()), rep["files"]  # final paths, not the stage's
    before = _snapshot(out)
    real = export.save_colored_mesh
    calls = []

    def fail_on_the_third(path, *a, **kw):
        calls.append(path)
        if len(calls) == 3:
            raise OSError(f"{path}: disk full (simulated)")
        return real(path, *a, **kw)

    monkeypatch.setattr(export, "save_colored_mesh", fail_on_the_third)
    assert main(args) == 2
    assert "disk full (simulated)" in capsys.readouterr().err and len(calls) == 3
    assert _snapshot(out) == before and not list(out.glob(".mgt-stage.*"))


def test_photo_only_video_keeps_a_users_files_in_detect(tmp_path, monkeypatch, body):
    """A new job (another camera) replaces the detections, and deletes only the masks the earlier run listed in
    its manifest; a user's note in OUT/detect/ stays."""
    import cv2

    from mgt.inference import photo

    frames = {"n": 3}

    def fake(body_model, video, folder, camera, person_index, detector, progress, cfg):
        paths = [write_image(folder / "masks" / f"{k:06d}.png", np.full((8, 8), 255, np.uint8), rgb=False)
                 for k in range(frames["n"])]
        (folder / "bodies.jsonl").write_text("{}\n" * frames["n"])
        (folder / "keypoints.jsonl").write_text("{}\n" * frames["n"])
        return {"frames": frames["n"], "missing": [], "redetected": 0, "copied": 0, "detect_s": 0.0,
                "fit_body_s": 0.0, "seconds": 0.0}, paths

    monkeypatch.setattr(photo, "_detect_and_fit", fake)
    video = tmp_path / "v.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (16, 16))
    writer.write(np.zeros((16, 16, 3), np.uint8))
    writer.release()
    out = tmp_path / "out"
    first = photo.video_bodies(body, video, out, progress=False)
    assert not first["reused"] and len(first["mask_files"]) == 3
    (out / "detect" / "my note.txt").write_text("keep me")
    (out / "detect" / "masks" / "mine.png").write_bytes(b"mine")
    again = photo.video_bodies(body, video, out, progress=False)
    assert again["reused"] and again["mask_files"] == first["mask_files"]
    (tmp_path / "cam.json").write_text(json.dumps({"fov_deg": 50}))
    frames["n"] = 2
    other = photo.video_bodies(body, video, out, camera=tmp_path / "cam.json", progress=False)
    assert not other["reused"] and len(other["mask_files"]) == 2
    assert (out / "detect" / "my note.txt").read_text() == "keep me"
    assert (out / "detect" / "masks" / "mine.png").read_bytes() == b"mine"
    assert not (out / "detect" / "masks" / "000002.png").exists()  # ours, from the earlier job


def test_temp_names_carry_the_writers_pid(tmp_path):
    from mgt.io import atomic_write

    seen = []
    atomic_write(tmp_path / "a.json", lambda tmp: seen.append(Path(tmp).name) or Path(tmp).write_text("{}"))
    assert seen[0].startswith(f".a.{os.getpid()}-") and seen[0].endswith(".tmp.json")
    assert sys.platform != "linux" or remove_stale_temporaries(tmp_path) == []
