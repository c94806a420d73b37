"""Resume equals an uninterrupted run: ``mgt video`` (``--bodies --masks``, and photo-only) stopped by SIGTERM,
SIGINT or SIGKILL at a frame and run again gives the same outputs, bit for bit, as a run never stopped.

The stops are real signals at chosen frames (``mgt.inference.video.FAULT_ENV``: the run sends the signal to itself
once that frame is saved): SIGTERM and SIGINT in this process, under the CLI's handlers; SIGKILL, which cannot be
survived in-process, both for real to the CLI in a subprocess and, in this process, as what it leaves on disk (the
run's lock, a staging folder and temporary files of a pid that is gone, on top of the state at that frame). Each
chain stops one output folder at three frames (the last one after the last frame is saved, before the outputs are
written) and then lets it finish. The clip is 3 frames of 64 x 64 pixels, the network tiny and the fit to the
masks short (the tracking and body fits of the photo-only mode faked: their outputs are reused on a resume anyway),
so that the fit's warm start (what a resume used to lose) still matters.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

FRAMES = 3
STOPS = (0, 1, 2)  # frames after which a run is stopped: first, middle, last (before the outputs are written)
DEAD_PID = 999_999_999  # above any pid_max: no such process
CLIP_ENV = "MGT_TEST_RESUME_CLIP"  # the clip folder, for the fakes in a subprocess


def small_fit():
    """A short fit to the masks (a few iterations per stage) that still warm-starts each frame from the last."""
    from mgt.fitting.image_fit import ImageFitConfig

    return ImageFitConfig(max_side=64, translation_iters=1, pose_iters=1, levels=(2,), shape_iters=(1,),
                          warm_shape_iters=(1,), shape_robust_px=(20.0,), cover_robust_px=(40.0,), refresh_every=2)


@pytest.fixture(scope="module")
def clip(tiny_sample, tmp_path_factory, body):
    """A 4-frame MP4, its bodies (JSONL), camera, one mask per frame and tiny exported weights."""
    from clips import tiny_weights, write_camera, write_turning_clip

    root = tmp_path_factory.mktemp("resume_clip")
    lines = write_turning_clip(root / "clip.mp4", tiny_sample, FRAMES, 2, 0.05, 5, mask_dir=root / "masks")
    (root / "bodies.jsonl").write_text("\n".join(lines) + "\n")
    write_camera(root / "camera.json", tiny_sample)
    tiny_weights(root, body)
    return root


# ---------------------------------------------------------------------------- fakes (here and in a subprocess)
def fake_detect_and_fit(body_model, video, folder, camera, person_index, detector, progress, cfg):
    """Stands in for ``mgt.inference.photo._detect_and_fit`` (tracking + body fits, slow): the clip's own bodies
    and masks, written where the real one writes them."""
    from mgt.io import decode_mask, read_bytes, write_image

    root = Path(os.environ[CLIP_ENV])
    folder = Path(folder)
    masks = sorted((root / "masks").glob("*.png"))
    paths = []
    for k, m in enumerate(masks):
        mask = decode_mask(read_bytes(m), str(m))
        paths.append(write_image(folder / "masks" / f"{k:06d}.png", mask.astype(np.uint8) * 255, rgb=False))
    (folder / "bodies.jsonl").write_bytes((root / "bodies.jsonl").read_bytes())
    (folder / "keypoints.jsonl").write_text("{}\n" * len(masks))
    report = {"frames": len(masks), "missing": [], "redetected": 0, "copied": 0, "detect_s": 0.0,
              "fit_body_s": 0.0, "seconds": 0.0}
    return report, paths


def install_fakes() -> None:
    """The photo front end's tracking and body fits faked, and the CLI's fit to the masks made short."""
    import functools

    import mgt.inference.photo as photo
    import mgt.inference.video as video

    photo._detect_and_fit = fake_detect_and_fit
    if not isinstance(video.run_video, functools.partial):
        video.run_video = functools.partial(video.run_video, fit_cfg=small_fit())


@pytest.fixture
def fakes(clip, monkeypatch):
    import functools

    import mgt.inference.photo as photo
    import mgt.inference.video as video

    monkeypatch.setenv(CLIP_ENV, str(clip))
    monkeypatch.setattr(photo, "_detect_and_fit", fake_detect_and_fit)
    monkeypatch.setattr(video, "run_video", functools.partial(video.run_video, fit_cfg=small_fit()))


SUBPROCESS = """
import sys
sys.path.insert(0, {tests!r})
import test_resume
test_resume.install_fakes()
from mgt.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


# ---------------------------------------------------------------------------- helpers
def _args(clip: Path, out: Path, photo_only: bool) -> list[str]:
    args = ["video", str(clip / "clip.mp4"), "--camera", str(clip / "camera.json"), "--weights", str(clip / "w.pt"),
            "--out", str(out), "--batch", "1", "--no-overlay", "--no-progress", "--ply"]
    return args if photo_only else [*args, "--bodies", str(clip / "bodies.jsonl"), "--masks", str(clip / "masks")]


def _outputs(out: Path) -> dict:
    """What must be identical: the vertex arrays (the npz's own zip timestamps aside), the GLB and PLY bytes. The
    photo-only mode's frames equal the ``--bodies --masks`` mode's (the fake front end gives the same bodies and
    masks); its ``detect/`` files are written once and reused by every resume (checked: never rewritten)."""
    with np.load(out / "vertices.npz") as data:
        files = {f"vertices.npz:{k}": data[k].tobytes() for k in data.files}
    for p in sorted(out.rglob("*")):
        if p.is_file() and p.suffix in (".glb", ".ply") and not p.relative_to(out).as_posix().startswith("detect/"):
            files[p.relative_to(out).as_posix()] = p.read_bytes()
    return files


def _detect_files(out: Path) -> dict:
    """The photo-only mode's detect/ files: (mtime_ns, bytes) each."""
    return {p.relative_to(out).as_posix(): (p.stat().st_mtime_ns, p.read_bytes())
            for p in sorted((out / "detect").rglob("*")) if p.is_file()}


def _leftovers(out: Path) -> list[str]:
    """Temporary files, staging folders and locks under ``out`` (after a clean stop there must be none)."""
    return sorted(p.relative_to(out).as_posix() for p in out.rglob("*")
                  if ".tmp" in p.name or p.name.startswith(".mgt-stage.") or p.name == ".mgt-lock")


def _done(out: Path) -> int:
    return json.loads((out / ".partial" / "progress.json").read_text())["done"]


@pytest.fixture(scope="module")
def baselines(clip, tmp_path_factory):
    """The uninterrupted run (``--bodies --masks``; the photo-only mode gives the same frames), in this process (the
    fakes installed by hand: module scope)."""
    import functools

    import mgt.inference.photo as photo
    import mgt.inference.video as video
    from mgt.cli.main import main

    root = tmp_path_factory.mktemp("baselines")
    saved = photo._detect_and_fit, video.run_video, os.environ.get(CLIP_ENV)
    os.environ[CLIP_ENV] = str(clip)
    photo._detect_and_fit = fake_detect_and_fit
    video.run_video = functools.partial(video.run_video, fit_cfg=small_fit())
    try:
        assert main(_args(clip, root, False)) == 0
        out = _outputs(root)
        rep = json.loads((root / "report.json").read_text())
        assert rep["fit"]["accepted"] >= 2, "the fit must be accepted for its warm start to matter"
    finally:
        photo._detect_and_fit, video.run_video = saved[:2]
        if saved[2] is None:
            os.environ.pop(CLIP_ENV, None)
        else:
            os.environ[CLIP_ENV] = saved[2]
    return out


def _assert_same(got: dict, want: dict) -> None:
    assert sorted(got) == sorted(want)
    differ = [k for k in want if got[k] != want[k]]
    assert not differ, f"resumed outputs differ from the uninterrupted run's: {differ}"


def _leave_what_sigkill_leaves(out: Path) -> None:
    """What a run killed with SIGKILL leaves beyond the state at its last saved frame: its lock, a staging folder
    and temporary files, all of a pid that is gone (a SIGTERM / SIGINT stop removes these)."""
    (out / ".mgt-lock").write_text(json.dumps({"pid": DEAD_PID, "command": "video"}))
    stage = out / f".mgt-stage.{DEAD_PID}-abcdefgh"
    stage.mkdir()
    (stage / "vertices.npz").write_bytes(b"half written")
    (out / ".partial" / f".progress.{DEAD_PID}-abcdefgh.tmp.json").write_text("{half")
    if (out / "detect").is_dir():
        (out / "detect" / f".done.{DEAD_PID}-abcdefgh.tmp.json").write_text("{half")


# ---------------------------------------------------------------------------- tests
@pytest.mark.parametrize("mode", ["masks", "photo"])
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT", "SIGKILL"])
def test_stopped_at_three_frames_then_resumed_equals_uninterrupted(sig, mode, clip, baselines, fakes, tmp_path,
                                                                   monkeypatch, capsys):
    from mgt.cli.main import main
    from mgt.inference.video import FAULT_ENV

    out = tmp_path / "o"
    warm, detect = [], None
    for frame in STOPS:
        monkeypatch.setenv(FAULT_ENV, f"{frame}:{'SIGTERM' if sig == 'SIGKILL' else sig}")
        code = 128 + (signal.SIGTERM if sig == "SIGKILL" else getattr(signal, sig))
        assert main(_args(clip, out, mode == "photo")) == code
        assert "interrupted (SIG" in capsys.readouterr().err
        assert _done(out) == frame + 1 and not _leftovers(out)
        assert not (out / "vertices.npz").exists()
        progress = json.loads((out / ".partial" / "progress.json").read_text())
        assert progress["warm"] in (None, f"warm-{frame + 1:06d}.npz")  # the next frame's warm start, saved with it
        warm.append(progress["warm"])
        if mode == "photo":
            detect = detect or _detect_files(out)
            assert _detect_files(out) == detect  # reused, not written again
        if sig == "SIGKILL":
            _leave_what_sigkill_leaves(out)
    monkeypatch.delenv(FAULT_ENV)
    assert main(_args(clip, out, mode == "photo")) == 0
    assert f"{FRAMES} frames ({FRAMES} from an earlier run)" in capsys.readouterr().out
    assert any(warm), "no warm-start state was saved: the fit was never accepted"
    fit = json.loads((out / "report.json").read_text())["fit"]
    assert fit["frames"] == FRAMES and sum(fit["verdicts"].values()) == FRAMES  # the stopped runs' counted too
    _assert_same(_outputs(out), baselines)
    assert mode != "photo" or _detect_files(out) == detect
    assert not (out / ".partial").exists() and not _leftovers(out)


def _cli(args: list[str], env: dict, fakes: bool = True, timeout: float = 120) -> subprocess.CompletedProcess:
    """``mgt ARGS`` in a subprocess: through ``main`` with the fakes installed, or (``fakes`` False) the real
    entry point (``python -m mgt.cli``: start-up machinery and quick exit on)."""
    code = ["-c", SUBPROCESS.format(tests=str(Path(__file__).parent))] if fakes else ["-m", "mgt.cli"]
    return subprocess.run([sys.executable, *code, *args], capture_output=True, text=True, timeout=timeout,
                          env=env)


def test_real_signals_to_the_cli_then_resume_equals_uninterrupted(clip, baselines, fakes, tmp_path, capsys):
    """Photo-only ``mgt video`` in a subprocess, stopped by a real SIGTERM, SIGINT and SIGKILL at three frames: the
    first two end it cleanly (exit 143 / 130, the message, nothing temporary left), SIGKILL runs none of its
    clean-up (its lock stays), and the next run clears what it left and resumes; the finished outputs are the
    uninterrupted run's, bit for bit."""
    from mgt.cli.main import main
    from mgt.inference.video import FAULT_ENV

    out = tmp_path / "o"
    env = {**os.environ, CLIP_ENV: str(clip)}
    for frame, sig, code in zip(STOPS, ("SIGTERM", "SIGINT", "SIGKILL"), (143, 130, -signal.SIGKILL), strict=True):
        res = _cli(_args(clip, out, True), {**env, FAULT_ENV: f"{frame}:{sig}"})
        assert res.returncode == code, res.stderr
        assert _done(out) == frame + 1
        if sig == "SIGKILL":
            assert (out / ".mgt-lock").is_file()
        else:
            assert f"mgt video: interrupted ({sig}); rerun the same command to resume" in res.stderr
            assert not _leftovers(out), _leftovers(out)
    assert main(_args(clip, out, True)) == 0
    capsys.readouterr()
    _assert_same(_outputs(out), baselines)
    assert not _leftovers(out)


def test_sigterm_and_sigint_end_the_real_cli_cleanly(clip, tmp_path):
    """The ``mgt`` program itself (start-up machinery, quick exit): SIGTERM exits 143 and SIGINT 130, each saying
    to rerun, with no temporary file, staging folder or lock left, and the finished frames kept."""
    from mgt.inference.video import FAULT_ENV

    out = tmp_path / "o"
    args = ["video", str(clip / "clip.mp4"), "--bodies", str(clip / "bodies.jsonl"), "--camera",
            str(clip / "camera.json"), "--weights", str(clip / "w.pt"), "--out", str(out), "--batch", "1",
            "--no-overlay", "--no-progress"]
    for frame, sig, code in ((0, "SIGTERM", 143), (1, "SIGINT", 130)):
        res = _cli(args, {**os.environ, FAULT_ENV: f"{frame}:{sig}"}, fakes=False)
        assert res.returncode == code, res.stderr
        assert f"mgt video: interrupted ({sig}); rerun the same command to resume" in res.stderr
        assert _done(out) == frame + 1 and not _leftovers(out), _leftovers(out)
        assert not (out / "vertices.npz").exists()


def test_a_resume_without_the_warm_start_would_differ(clip, baselines, fakes, tmp_path, monkeypatch):
    """The cause the resume fix addresses: dropping the saved warm-start state (a cold first frame) changes the
    resumed frames, so the tests above would catch its loss."""
    from mgt.cli.main import main
    from mgt.inference.video import FAULT_ENV

    out = tmp_path / "o"
    monkeypatch.setenv(FAULT_ENV, "0:SIGINT")
    assert main(_args(clip, out, False)) == 130
    for f in (out / ".partial").glob("warm-*.npz"):
        f.unlink()
    progress = json.loads((out / ".partial" / "progress.json").read_text())
    (out / ".partial" / "progress.json").write_text(json.dumps({**progress, "warm": None}))
    monkeypatch.delenv(FAULT_ENV)
    assert main(_args(clip, out, False)) == 0
    got = _outputs(out)
    assert got["vertices.npz:vertices"] != baselines["vertices.npz:vertices"]
