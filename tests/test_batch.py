"""mgt.inference.batch: many photos in one process (inputs, names, markers, summary, resume after a kill)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mgt.inference import batch
from mgt.io import write_image

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def photos(tmp_path_factory) -> Path:
    """A folder of four photos: the astronaut, her mirror image, a photo without anybody, the astronaut smaller."""
    skimage_data = pytest.importorskip("skimage.data")
    folder = tmp_path_factory.mktemp("photos")
    img = skimage_data.astronaut()
    write_image(folder / "a_astronaut.png", img)
    write_image(folder / "b_mirrored.png", np.ascontiguousarray(img[:, ::-1]))
    write_image(folder / "c_nobody.png", np.full((128, 128, 3), 200, np.uint8))
    write_image(folder / "d_small.png", np.ascontiguousarray(img[::2, ::2]))
    return folder


def _vertices(path: Path) -> np.ndarray:
    import trimesh

    return np.asarray(trimesh.load(path, process=False).vertices)


def test_inputs_are_files_folders_and_globs_each_once_with_unique_folder_names(tmp_path):
    (tmp_path / "sub").mkdir()
    for rel in ("b.png", "a.jpg", "notes.txt", "sub/a.png", "sub/B.PNG"):
        (tmp_path / rel).write_bytes(b"x")
    got = batch.collect_inputs([str(tmp_path), str(tmp_path / "sub" / "*.png"), str(tmp_path / "b.png")])
    assert [p.relative_to(tmp_path).as_posix() for p in got] == ["a.jpg", "b.png", "sub/a.png"]  # glob: case
    assert batch.output_names(got) == ["a", "b", "a-2"]
    assert batch.output_names([Path("x/B.png"), Path("y/b.png"), Path("z/.hidden.png"), Path("summary.png")]) == [
        "B", "b-2", "_.hidden", "summary"]
    items = batch.plan([str(tmp_path / "sub")])
    assert [(Path(i.source).name, i.name) for i in items] == [("B.PNG", "B"), ("a.png", "a")]
    assert batch.is_batch([str(tmp_path)]) and batch.is_batch(["a.png", "b.png"]) and batch.is_batch(["*.png"])
    assert not batch.is_batch([str(tmp_path / "b.png")]) and not batch.is_batch(["missing.png"])
    with pytest.raises(FileNotFoundError, match="missing.png: no such image, folder or pattern"):
        batch.collect_inputs([str(tmp_path / "missing.png")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="empty: a folder without images"):
        batch.collect_inputs([str(tmp_path / "empty")])
    with pytest.raises(ValueError, match=r"\*.webp: the pattern matches no image file"):
        batch.collect_inputs([str(tmp_path / "*.webp")])
    with pytest.raises(ValueError, match="at least one image"):
        batch.collect_inputs([])


def test_summary_markers_and_leftovers(tmp_path):
    """The summary files are complete documents; a marker counts only for the same file and options; a killed
    run's staging folders are removed, other hidden folders kept."""
    src = tmp_path / "p.png"
    src.write_bytes(b"photo")
    item = batch.BatchItem(str(src), "p")
    rows = [batch._row(item, "done", verdict="ok", times_s={"detect": 0.1, "total": 2.0}),
            batch._row(batch.BatchItem("q.png", "q"), "failed", error="q.png: no person found")]
    csv_path, json_path = batch.write_summary(tmp_path, rows, {"note": 1})
    lines = csv_path.read_text().splitlines()
    assert lines[0].split(",")[:3] == ["input", "output", "status"] and len(lines) == 3
    assert lines[1].endswith(",0.100,,,,,2.000") and "q.png: no person found" in lines[2]
    doc = json.loads(json_path.read_text())
    assert doc["counts"] == {"done": 1, "skipped": 0, "failed": 1, "pending": 0} and doc["note"] == 1

    opts = batch.BatchOptions()
    (tmp_path / "p").mkdir()
    from mgt.io import sha256_file

    mark = {"sha256": sha256_file(src), "options": opts.fingerprint(), "row": rows[0]}
    (tmp_path / "p" / batch.DONE_MARKER).write_text(json.dumps(mark))
    assert batch.finished(tmp_path, item, opts.fingerprint()) is not None
    assert batch.finished(tmp_path, item, batch.BatchOptions(fit=False).fingerprint()) is None  # other options
    src.write_bytes(b"another photo")
    assert batch.finished(tmp_path, item, opts.fingerprint()) is None  # the file changed
    for name in (".p.partial-abcd1234", ".p.old-abcd1234", ".p.keep", ".pp.partial-abcd1234"):
        (tmp_path / name).mkdir()
    gone = batch.remove_leftovers(tmp_path, "p")
    assert sorted(g.name for g in gone) == [".p.old-abcd1234", ".p.partial-abcd1234"]
    assert (tmp_path / ".p.keep").is_dir() and (tmp_path / ".pp.partial-abcd1234").is_dir()


def test_a_second_batch_into_a_busy_folder_is_refused_and_touches_nothing(tmp_path):
    """Two batches into one OUT would each rewrite the summary with their own rows: while another live run holds
    the folder's lock, a batch stops with an error naming the folder and that run, before writing anything."""
    from mgt.outputs import LOCK, _start_time

    src = tmp_path / "p.png"
    src.write_bytes(b"photo")
    out = tmp_path / "out"
    out.mkdir()
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / LOCK).write_text(json.dumps({"pid": other.pid, "start": _start_time(other.pid),
                                            "command": "reconstruct"}))
        ran = []
        with pytest.raises(OSError, match=rf"{out.name}: another run .*pid {other.pid}"):
            batch.batch_over([str(src)], out, {}, lambda todo, o, on_row: ran.append(todo) or "here", False)
        assert not ran and sorted(p.name for p in out.iterdir()) == [LOCK]
    finally:
        other.kill()
        other.wait()
    rep = batch.batch_over([str(src)], out, {}, lambda todo, o, on_row: "here", False)  # its holder gone: stale
    assert rep.summary_json.is_file() and not (out / LOCK).exists()


class _DeadWorker:
    """A front-end worker that has died before its first result."""

    alive = True

    def __init__(self, options, method):
        pass

    def submit(self, k, path):
        pass

    def get(self, k):
        self.alive = False
        raise RuntimeError("the front-end worker process ended (exit code -9)")

    def close(self):
        pass


def test_a_dead_worker_is_noticed(tmp_path):
    worker = batch.FrontEndWorker(batch.BatchOptions(), "spawn")
    worker._process.kill()
    with pytest.raises(RuntimeError, match="the front-end worker process ended"):
        worker.get(0)
    assert not worker.alive
    worker.close()


def test_a_batch_goes_on_here_after_a_failure_and_without_its_worker(photos, tmp_path, capsys, monkeypatch):
    """The library batch whose worker dies at once: the inputs run here; the photo without anybody is a failed row
    and the batch goes on; the report names the final files; the CLI over the same folder skips the finished input,
    says what failed (exit code 2) and refuses per-image files."""
    from mgt.cli import main

    monkeypatch.setattr(batch, "_worker_method", lambda overlap, todo: "fork")
    monkeypatch.setattr(batch, "FrontEndWorker", _DeadWorker)
    rep = batch.run_batch([str(photos / "a_astronaut.png"), str(photos / "c_nobody.png")], tmp_path / "out",
                          batch.BatchOptions(overlay=False), progress=False)
    assert rep.front_end == ("worker process (fork), then this process from input 0 (the front-end worker process "
                             "ended (exit code -9))")
    assert rep.counts == {"done": 1, "skipped": 0, "failed": 1, "pending": 0}
    ok, bad = rep.rows
    assert ok["output"] == "a_astronaut" and ok["verdict"] in ("ok", "doubtful", "failed")
    assert {"detect", "fit_body", "network", "fit", "total"} <= set(ok["times_s"])
    assert "c_nobody.png: no person found" in bad["error"] and not (tmp_path / "out" / "c_nobody").exists()
    folder = tmp_path / "out" / "a_astronaut"
    rep_json = json.loads((folder / "reconstruction.json").read_text())
    assert Path(rep_json["files"]["ply"]) == folder / "reconstruction.ply"  # final paths, not the staging ones
    assert [p.name for p in (tmp_path / "out").iterdir() if p.name.startswith(".")] == []


    # the CLI over the same folder: the astronaut is skipped (same file, same options), the empty photo fails again
    code = main(["reconstruct", str(photos / "a_astronaut.png"), str(photos / "c_nobody.png"), "--out",
                 str(tmp_path / "out"), "--no-overlay", "--no-progress"])
    out, err = capsys.readouterr()
    assert code == 2 and "1 finished earlier (skipped), 1 failed" in out and "error: " in err
    assert "no person found" in err and json.loads(rep.summary_json.read_text())["inputs"][0]["status"] == "skipped"
    assert main(["reconstruct", str(photos), "--mask", "m.png", "--out", str(tmp_path / "x")]) == 2
    assert "--mask: belongs to one image" in capsys.readouterr().err


def test_without_ray_the_flag_says_how_to_install_it(photos, tmp_path, monkeypatch, capsys):
    from mgt.cli import main

    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    assert main(["reconstruct", str(photos / "a_astronaut.png"), "--ray", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "pip install 'mgt[ray]'" in err


def _wait_for(predicate, proc, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        if proc.poll() is not None:
            return predicate()
        time.sleep(0.05)
    return False


def test_a_killed_batch_keeps_finished_outputs_and_a_rerun_does_only_the_rest(photos, tmp_path):
    """`mgt reconstruct FOLDER` as a user runs it (a fresh process: the front end in a forked worker), killed
    (SIGKILL, with its worker) as soon as the first input is finished: every folder under its final name is complete
    (done marker, every file), the summary is valid and says what was done; the rerun skips the finished input
    (its files untouched) and does the others."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "mgt.cli", "reconstruct", str(photos / "a_astronaut.png"),
           str(photos / "b_mirrored.png"), str(photos / "a_astronaut.png"), str(photos / "d_small.png"), "--out",
           str(out), "--no-overlay",
           "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        assert _wait_for(lambda: (out / "a_astronaut" / batch.DONE_MARKER).exists(), proc, 240), \
            proc.communicate()[1].decode()[-2000:]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the command and its worker, mid-way through the second input
        proc.communicate()
    finals = [p for p in out.iterdir() if p.is_dir() and not p.name.startswith(".")]
    assert finals, "nothing finished before the kill"
    for folder in finals:
        assert (folder / batch.DONE_MARKER).is_file() and (folder / "reconstruction.ply").is_file()
        assert (folder / "body.json").is_file() and (folder / "reconstruction.json").is_file()
    doc = json.loads((out / batch.SUMMARY_JSON).read_text())
    assert [r["output"] for r in doc["inputs"]] == ["a_astronaut", "b_mirrored", "d_small"]  # named twice: once
    assert doc["inputs"][0]["status"] == "done"
    assert {r["output"] for r in doc["inputs"] if r["status"] == "done"} == {p.name for p in finals}
    assert len(finals) < 3, "the batch ended before the kill"
    first_done = (out / "a_astronaut" / batch.DONE_MARKER).stat().st_mtime_ns
    first_ply = (out / "a_astronaut" / "reconstruction.ply").read_bytes()

    res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    doc = json.loads((out / batch.SUMMARY_JSON).read_text())
    assert {r["output"] for r in doc["inputs"] if r["status"] == "skipped"} == {p.name for p in finals}
    assert doc["counts"]["pending"] == 0 and doc["counts"]["failed"] == 0
    assert (out / "a_astronaut" / batch.DONE_MARKER).stat().st_mtime_ns == first_done
    assert (out / "a_astronaut" / "reconstruction.ply").read_bytes() == first_ply
    assert sorted(p.name for p in out.iterdir()) == ["a_astronaut", "b_mirrored", "d_small", "summary.csv",
                                                     "summary.json"]  # no leftovers of the killed run
    assert all((out / name / batch.DONE_MARKER).is_file() for name in ("b_mirrored", "d_small"))
    assert f"{len(finals)} finished earlier (skipped)" in res.stdout

    # the batch's meshes are those of one `mgt reconstruct` per input (torch on one thread, as in the batch)
    single = subprocess.run([sys.executable, "-m", "mgt.cli", "reconstruct", str(photos / "b_mirrored.png"),
                             "--out", str(tmp_path / "single"), "--no-overlay"], cwd=tmp_path,
                            env={**env, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=300)
    assert single.returncode == 0, single.stderr[-2000:]
    np.testing.assert_allclose(_vertices(out / "b_mirrored" / "reconstruction.ply"),
                               _vertices(tmp_path / "single" / "reconstruction.ply"), atol=1e-6)


def test_detect_takes_a_folder_too(photos, tmp_path, capsys):
    """`mgt detect FOLDER`: one folder per photo with the files of one `mgt detect`, the summary, the empty photo a
    failed row (exit code 2); the rerun skips what is done."""
    from mgt.cli import main

    out = tmp_path / "det"
    assert main(["detect", str(photos), "--out", str(out), "--no-progress"]) == 2
    doc = json.loads((out / batch.SUMMARY_JSON).read_text())
    assert [r["status"] for r in doc["inputs"]] == ["done", "done", "failed", "done"]
    assert doc["inputs"][0]["people"] == 1 and "cut off" in doc["inputs"][0]["warnings"][0]
    assert main(["detect", str(photos / "a_astronaut.png"), "--out", str(tmp_path / "one")]) == 0
    for name in ("keypoints.json", "mask_0.png"):
        assert (out / "a_astronaut" / name).read_bytes() == (tmp_path / "one" / name).read_bytes()
    capsys.readouterr()
    assert main(["detect", str(photos / "*_*.png"), "--out", str(out), "--no-progress"]) == 2
    assert "3 finished earlier (skipped), 1 failed" in capsys.readouterr().out


# ------------------------------------------------------------------------------------------- `mgt video` batches
VIDEO_FRAMES = 3


@pytest.fixture(scope="module")
def clips(tiny_sample, tmp_path_factory, body):
    """Two 3-frame MP4s (``a_walk.mp4``, ``b_turn.mp4``: the tiny sample shifted each frame, two ways), each with its
    bodies and masks in ``<stem>/`` (for the fake front end), one camera, an unreadable ``c_junk.mp4`` and tiny
    exported weights."""
    from clips import tiny_weights, write_camera, write_turning_clip

    root = tmp_path_factory.mktemp("clips")
    for stem, step in (("a_walk", 2), ("b_turn", -3)):
        (root / stem).mkdir()
        lines = write_turning_clip(root / f"{stem}.mp4", tiny_sample, VIDEO_FRAMES, step, 0.02 * step, 5,
                                   mask_dir=root / stem / "masks")
        (root / stem / "bodies.jsonl").write_text("\n".join(lines) + "\n")
    (root / "bodies.jsonl").write_text("\n".join(lines) + "\n")
    (root / "c_junk.mp4").write_bytes(b"\x00" * 100)
    write_camera(root / "camera.json", tiny_sample)
    tiny_weights(root, body)
    return root


def _fake_detect_and_fit(body_model, video, folder, camera, person_index, detector, progress, cfg):
    """Stands in for ``mgt.inference.photo._detect_and_fit`` (tracking and body fits: slow): the video is opened
    (an unreadable one fails as it would), then its own bodies and masks (``<stem>/`` beside it) are written where
    the real one writes them."""
    from mgt.inference.video import _open_video
    from mgt.io import decode_mask, read_bytes

    _open_video(Path(video)).release()
    src, folder = Path(video).with_suffix(""), Path(folder)
    paths = []
    for k, m in enumerate(sorted((src / "masks").glob("*.png"))):
        mask = decode_mask(read_bytes(m), str(m))
        paths.append(write_image(folder / "masks" / f"{k:06d}.png", mask.astype(np.uint8) * 255, rgb=False))
    (folder / "bodies.jsonl").write_bytes((src / "bodies.jsonl").read_bytes())
    (folder / "keypoints.jsonl").write_text("{}\n" * len(paths))
    return {"frames": len(paths), "missing": [], "redetected": 0, "copied": 0, "detect_s": 0.0, "fit_body_s": 0.0,
            "seconds": 0.0}, paths


@pytest.fixture
def video_fakes(monkeypatch):
    """The photo-only front end faked, the fit to the masks short, and the weights' loads counted."""
    import functools

    import mgt.inference.photo as photo
    import mgt.inference.video as video
    from mgt.fitting.image_fit import ImageFitConfig
    from mgt.inference.api import Reconstructor

    cfg = ImageFitConfig(max_side=64, translation_iters=1, pose_iters=1, levels=(2,), shape_iters=(1,),
                         warm_shape_iters=(1,), shape_robust_px=(20.0,), cover_robust_px=(40.0,), refresh_every=2)
    monkeypatch.setattr(photo, "_detect_and_fit", _fake_detect_and_fit)
    monkeypatch.setattr(video, "run_video", functools.partial(video.run_video, fit_cfg=cfg))
    loads = []
    original = Reconstructor.from_pretrained.__func__

    def counted(cls, *args, **kwargs):
        loads.append(args)
        return original(cls, *args, **kwargs)

    monkeypatch.setattr(Reconstructor, "from_pretrained", classmethod(counted))
    return loads


def _video_args(clips: Path, out: Path, *videos: str) -> list[str]:
    return ["video", *videos, "--camera", str(clips / "camera.json"), "--weights", str(clips / "w.pt"), "--out",
            str(out), "--batch", "2", "--no-overlay", "--no-progress"]


def _files(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


def test_video_takes_several_videos_like_single_runs_and_a_rerun_skips_them(clips, video_fakes, tmp_path, capsys):
    """`mgt video A JUNK B --out OUT`: one network load; OUT/a_walk/ and OUT/b_turn/ hold what `mgt video A --out`
    writes (the same vertices, the same files, and the done marker); the junk file is a failed row and the others go
    on (exit code 2); the summary says frames, seconds and frames/s; the rerun skips the finished videos without
    loading the network."""
    from mgt.cli import main

    out = tmp_path / "out"
    videos = [str(clips / "a_walk.mp4"), str(clips / "c_junk.mp4"), str(clips / "b_turn.mp4")]
    assert main(_video_args(clips, out, *videos)) == 2
    said, err = capsys.readouterr()
    assert "3 videos: 2 reconstructed, 0 finished earlier (skipped), 1 failed" in said
    assert "c_junk.mp4: not a readable video" in err and len(video_fakes) == 1  # the network loaded once
    for stem in ("a_walk", "b_turn"):
        assert main(_video_args(clips, tmp_path / stem, str(clips / f"{stem}.mp4"))) == 0
        with np.load(out / stem / "vertices.npz") as got, np.load(tmp_path / stem / "vertices.npz") as want:
            assert got["vertices"].shape == (VIDEO_FRAMES, *want["vertices"].shape[1:])
            np.testing.assert_array_equal(got["vertices"], want["vertices"])
        assert _files(out / stem) == sorted([*_files(tmp_path / stem), batch.DONE_MARKER])
    capsys.readouterr()
    doc = json.loads((out / batch.SUMMARY_JSON).read_text())
    assert doc["command"] == "video" and doc["counts"] == {"done": 2, "skipped": 0, "failed": 1, "pending": 0}
    a, junk, b = doc["inputs"]
    assert [r["output"] for r in doc["inputs"]] == ["a_walk", "c_junk", "b_turn"]
    assert a["frames"] == b["frames"] == VIDEO_FRAMES and a["seconds"] > 0 and a["frames_per_s"] > 0
    assert a["files"]["npz"] == "a_walk/vertices.npz" and junk["status"] == "failed"
    lines = (out / batch.SUMMARY_CSV).read_text().splitlines()
    assert lines[0] == ",".join(batch.VIDEO_CSV_COLUMNS) and lines[1].split(",")[2:4] == ["done", "3"]
    assert "not a readable video" in lines[2]

    loads = len(video_fakes)
    mtime = (out / "a_walk" / "vertices.npz").stat().st_mtime_ns
    assert main(_video_args(clips, out, str(clips / "?_walk.mp4"), str(clips / "b_turn.mp4"))) == 0
    assert "2 videos: 0 reconstructed, 2 finished earlier (skipped), 0 failed" in capsys.readouterr().out
    assert len(video_fakes) == loads and (out / "a_walk" / "vertices.npz").stat().st_mtime_ns == mtime
    doc = json.loads((out / batch.SUMMARY_JSON).read_text())
    assert [r["status"] for r in doc["inputs"]] == ["skipped", "skipped"]
    assert doc["inputs"][0]["frames"] == VIDEO_FRAMES  # the finished run's figures, from its marker


def test_a_video_batch_refuses_per_video_files(clips, tmp_path, capsys):
    """--bodies, --masks and a per-frame camera file belong to one video: refused in a batch before any work."""
    from mgt.cli import main

    two = [str(clips / "a_walk.mp4"), str(clips / "b_turn.mp4")]
    out = tmp_path / "o"
    assert main(["video", *two, "--bodies", str(clips / "a_walk" / "bodies.jsonl"), "--out", str(out)]) == 2
    assert "--bodies: belongs to one video" in capsys.readouterr().err
    assert main(["video", str(clips), "--masks", str(clips / "a_walk" / "masks"), "--out", str(out)]) == 2
    assert "--masks: belongs to one video" in capsys.readouterr().err
    (tmp_path / "cams.jsonl").write_text("{}\n")
    assert main(["video", *two, "--camera", str(tmp_path / "cams.jsonl"), "--out", str(out)]) == 2
    assert "cams.jsonl: a .jsonl file holds the cameras of one video's frames" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(FileNotFoundError, match="nope.mp4: no such video, folder or pattern"):
        batch.collect_inputs([str(tmp_path / "nope.mp4")], batch.VIDEOS)
    assert [p.name for p in batch.collect_inputs([str(clips)], batch.VIDEOS)] == ["a_walk.mp4", "b_turn.mp4",
                                                                                  "c_junk.mp4"]
