"""`mgt app` at the HTTP level (mgt.app): a real uvicorn server on a free 127.0.0.1 port with the real worker process
(the shipped weights) for uploads, bad inputs, the bounded queue and path safety; a stand-in worker where only the
server's bookkeeping is under test (restart, clean-up, host check)."""

from __future__ import annotations

import json
import os
import struct
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi", reason="the app extra is not installed: pip install 'mgt[app]'")
pytest.importorskip("uvicorn", reason="the app extra is not installed: pip install 'mgt[app]'")
pytest.importorskip("python_multipart", reason="the app extra is not installed: pip install 'mgt[app]'")

from mgt.app.jobs import JOB_ID, JobStore, new_state  # noqa: E402
from mgt.app.live import LiveServer  # noqa: E402
from mgt.app.server import AppConfig, bind_warning  # noqa: E402
from mgt.app.uploads import Limits  # noqa: E402

N_TEMPLATE = 13348  # Anny's body: the template topology's vertex count


def _png(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
    assert ok
    return buf.tobytes()


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def bomb_png(w: int = 100_000, h: int = 100_000) -> bytes:
    """A valid PNG header claiming w x h pixels (10 Gpx) with a tiny, valid data stream."""
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(b"\x00" * 16))
            + _chunk(b"IEND", b""))


@pytest.fixture(scope="module")
def astronaut_png() -> bytes:
    """skimage's astronaut (a real photo, waist-up) at 256 x 256 pixels."""
    import cv2
    from skimage import data

    return _png(cv2.resize(data.astronaut(), (256, 256), interpolation=cv2.INTER_AREA))


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """One server and worker for the module (capacity 2: one running, one waiting)."""
    data = tmp_path_factory.mktemp("app-data")
    with LiveServer(AppConfig(data_dir=data, capacity=2, texture_size=256)) as srv:
        srv.wait_ready()
        srv.data = data
        yield srv


def _job_dirs(data: Path) -> set[str]:
    return {p.name for p in (data / "jobs").iterdir()}


@pytest.fixture(scope="module")
def done_job(live, astronaut_png):
    """The astronaut, uploaded under a name with a space, reconstructed; while it ran, four photos of nobody were sent
    at once to the server of capacity 2 (``queue``: their answers and the end states of those taken)."""
    flat = _png(np.full((96, 128, 3), 128, np.uint8))
    status, body = live.submit(astronaut_png, "evil name .png")
    assert status == 202, body
    answers = [live.submit(flat, f"f{k}.png") for k in range(4)]
    _, waiting = live.json("GET", f"/api/jobs/{answers[0][1]['id']}")
    state = live.wait(body["id"])
    ends = [live.wait(b["id"])["state"] for s, b in answers if s == 202]
    return {**state, "queue": {"answers": answers, "waiting": waiting, "ends": ends}}


def test_a_photo_goes_through_every_stage(live, done_job):
    s = done_job
    assert s["state"] == "done", s["error"]
    assert JOB_ID.match(s["id"]) and s["name"] == "evil name .png"
    assert list(s["stages"]) == ["detect", "body fit", "network", "fit", "texture", "files"]
    assert all(v["state"] == "done" and v["seconds"] > 0 for v in s["stages"].values()), s["stages"]
    assert s["queue"]["answers"][0][0] == 202
    r = s["result"]
    assert r["vertices"] == N_TEMPLATE and r["people_found"] == 1 and r["person_index"] == 0
    assert r["verdict"] in ("ok", "doubtful", "failed") and r["viewer"] == "avatar"
    assert {"glb", "obj", "ply", "json", "avatar", "overlay", "people"} <= set(r["files"])
    assert r["seconds"] > 0 and r["worker_memory"]["rss"] > 0
    # the GLB download: the template's vertices, in order
    import trimesh

    status, glb, headers = live.request("GET", f"/api/jobs/{s['id']}/files/glb?download=1")
    assert status == 200 and headers["content-type"] == "model/gltf-binary"
    assert f"mgt_{s['id']}_reconstruction.glb" in headers["content-disposition"]
    mesh = trimesh.load(trimesh.util.wrap_as_stream(glb), file_type="glb", process=False, force="mesh")
    assert len(mesh.vertices) == N_TEMPLATE
    status, rep = live.json("GET", f"/api/jobs/{s['id']}/files/json")
    assert status == 200 and rep["vertices"] == N_TEMPLATE
    # on disk: our names only (the user's name is data in job.json, never a path)
    folder = live.data / "jobs" / s["id"]
    assert sorted(p.name for p in folder.iterdir()) == ["input.png", "job.json", "out"]
    assert not any("evil" in p.name for p in live.data.rglob("*"))
    _, listing = live.json("GET", "/api/jobs")
    assert s["id"] in [j["id"] for j in listing["jobs"]] and "input" not in listing["jobs"][0]


def test_the_refinement_the_rest_pose_and_a_known_phenotype_reach_the_pipeline(live, astronaut_png):
    """The page's options: ``refine`` adds the normal-map stage, ``rest_pose`` writes the unposed avatar beside the
    posed one, ``phenotype`` is kept by the body fit (here an age of 30 years and a male body)."""
    from mgt.data.phenotypes import age_value

    status, body = live.submit(astronaut_png, "a.png", refine="1", rest_pose="1", phenotype="age=30y gender=0")
    assert status == 202, body
    s = live.wait(body["id"])
    assert s["state"] == "done", s["error"]
    assert list(s["stages"]) == ["detect", "body fit", "network", "fit", "refine", "texture", "files"]
    assert {"avatar", "avatar_rest"} <= set(s["result"]["files"])
    _, fitted = live.json("GET", f"/api/jobs/{s['id']}/files/body")
    from mgt.body import get_body_model

    pheno = dict(zip(get_body_model("anny").phenotype_labels, fitted["phenotype"], strict=True))
    assert pheno["age"] == pytest.approx(float(age_value(30)), abs=1e-6) and pheno["gender"] == pytest.approx(0.0)
    import trimesh

    meshes = []
    for kind in ("avatar", "avatar_rest"):
        got, glb, _ = live.request("GET", f"/api/jobs/{s['id']}/files/{kind}?download=1")
        assert got == 200
        meshes.append(trimesh.load(trimesh.util.wrap_as_stream(glb), file_type="glb", process=False, force="mesh"))
    # the same texture-seam-split vertices in both (the template's, some twice), unposed: not the photo's pose
    assert len(meshes[0].vertices) == len(meshes[1].vertices) >= N_TEMPLATE
    assert np.abs(meshes[0].vertices - meshes[1].vertices).max() > 0.05


def _refused(live, data: bytes, name: str, status: int = 400, **fields) -> str:
    before = _job_dirs(live.data)
    got, body = live.submit(data, name, **fields)
    assert got == status and body["status"] == "refused", (name, got, body)
    assert _job_dirs(live.data) == before  # nothing kept
    return body["error"]


def test_bad_inputs_are_refused_and_the_server_stays_up(live, astronaut_png, tmp_path):
    from mgt.io import write_image

    assert "empty (0 bytes)" in _refused(live, b"", "empty.png")
    truncated = astronaut_png[: len(astronaut_png) // 2]
    err = _refused(live, truncated, "half.png")
    assert err.startswith("half.png: not a readable image") and "truncated" in err
    assert "megapixels" in _refused(live, bomb_png(), "bomb.png")
    assert "not a photo or video" in _refused(live, b"hello, I am text\n" * 10, "photo.png")
    assert "not a photo or video" in _refused(live, b"PK\x03\x04" + b"\x00" * 100, "photo.jpg")
    for name in ("../../etc/passwd", "..\\..\\boot.ini", "/etc/cron.d/x.png", "a\x00.png", ".."):
        assert "looks like a path" in _refused(live, astronaut_png, name), name
    assert _refused(live, astronaut_png, "x\n.png")  # a line break in the form's header: refused too
    write_image(tmp_path / "tiny.png", np.zeros((4, 4, 3), np.uint8))
    assert "at least 8 x 8 pixels" in _refused(live, (tmp_path / "tiny.png").read_bytes(), "tiny.png")
    jpeg = _jpeg()
    err = _refused(live, jpeg[: len(jpeg) // 2], "broken.jpg")
    assert err.startswith("broken.jpg: not a readable image") and "JPEG file looks truncated" in err, err
    # the CLI's option checks
    assert "phenotype shoe: not a phenotype" in _refused(live, astronaut_png, "a.png", phenotype="shoe=1")
    assert "[0, 1]" in _refused(live, astronaut_png, "a.png", phenotype="age=3")
    assert "person" in _refused(live, astronaut_png, "a.png", person="-1")
    _, health = live.json("GET", "/api/health")
    assert health["status"] == "ok" and health["worker"]["state"] == "ready"


def _jpeg() -> bytes:
    import cv2

    rng = np.random.default_rng(0)
    ok, buf = cv2.imencode(".jpg", rng.integers(0, 255, (64, 64, 3), dtype=np.uint8))
    return buf.tobytes()


def test_what_the_detector_refuses_fails_the_job_with_the_cli_words(live, astronaut_png):
    status, body = live.submit(_png(np.full((96, 128, 3), 128, np.uint8)), "flat.png")
    assert status == 202
    s = live.wait(body["id"])
    assert s["state"] == "failed" and s["error"].startswith("flat.png: no person found"), s["error"]
    assert s["stages"]["detect"]["state"] == "failed"
    status, body = live.submit(astronaut_png, "astro.png", person="3")
    s = live.wait(body["id"])
    assert s["state"] == "failed" and "only 1 person found" in s["error"], s["error"]


def test_the_queue_is_bounded_busy_is_said_and_no_job_is_lost(live, done_job):
    """Capacity 2: the astronaut runs, one photo waits, the other three are answered 503 busy at once; every job
    taken ends (none lost), and there is room again afterwards."""
    q = done_job["queue"]
    codes = [s for s, _ in q["answers"]]
    assert codes == [202, 503, 503, 503], q["answers"]
    for _, body in q["answers"][1:]:
        assert body["status"] == "busy" and "busy" in body["error"]
    assert q["waiting"]["state"] == "queued" and q["waiting"]["ahead"] == 1
    assert done_job["state"] == "done" and q["ends"] == ["failed"]  # the flat photo has nobody in it
    status, body = live.submit(_png(np.full((96, 128, 3), 128, np.uint8)), "again.png")  # room again
    assert status == 202 and live.wait(body["id"])["state"] == "failed"


def test_requests_never_name_a_path(live, done_job):
    jid = done_job["id"]
    for path in (f"/api/jobs/{jid}/files/..%2Fjob.json", f"/api/jobs/{jid}/files/input",
                 f"/api/jobs/{jid}/files/%2Fetc%2Fpasswd", "/api/jobs/..%2F..%2Fetc/files/glb",
                 "/api/jobs/../../etc/passwd", f"/api/jobs/{jid.upper()}", "/api/jobs/0123/files/glb",
                 "/three/../../pyproject.toml", "/..%2F..%2Fpyproject.toml", "/%2e%2e/%2e%2e/pyproject.toml"):
        status, body, _ = live.request("GET", path)
        assert status == 404 or (status == 200 and b"[project]" not in body and b"mgt_default" not in body), path
        assert b"[project]" not in body
    for path in ("/api/jobs/..%2F..", "/api/jobs/0123", f"/api/jobs/{jid}%2F..%2F{jid}"):
        status, _ = live.json("DELETE", path)
        assert status in (404, 405), path  # no such job / no such route: nothing removed
    assert (live.data / "jobs" / jid / "job.json").is_file()
    status, page, _ = live.request("GET", "/")
    assert status == 200 and b"<title>mgt" in page
    status, js, _ = live.request("GET", "/three/build/three.module.js")
    assert status == 200 and b"REVISION" in js or status == 404


def _fake_job(store: JobStore, state: str) -> str:
    job_id, folder = store.create_folder()
    (folder / "input.png").write_bytes(b"x")
    s = new_state(job_id, "photo", "p.png", "input.png", {}, {})
    store.write({**s, "state": state})
    return job_id


class StandIn:
    """The worker's interface without a process: takes ``capacity`` jobs, runs none."""

    def __init__(self, capacity: int = 1):
        self.capacity, self.pending = capacity, []

    def try_reserve(self):
        if len(self.pending) >= self.capacity:
            return False
        self.pending.append("")
        return True

    def release(self):
        self.pending.remove("")

    def submit(self, job_id):
        self.pending[self.pending.index("")] = job_id

    def position(self, job_id):
        return self.pending.index(job_id) if job_id in self.pending else None

    def status(self):
        return {"state": "ready", "error": None, "capacity": self.capacity, "queued": len(self.pending)}

    def close(self):
        pass


def test_a_restart_keeps_finished_results_and_fails_unfinished_jobs(live, done_job, tmp_path):
    """A new server on the same data folder (the module's, whose first job is done) plus a job left running and
    one left queued by a 'killed' server: those two are failed with the reason, the finished one still serves."""
    store = JobStore(live.data, recover=False)
    running, queued = _fake_job(store, "running"), _fake_job(store, "queued")
    with LiveServer(AppConfig(data_dir=live.data), worker=StandIn()) as srv:
        for jid in (running, queued):
            _, s = srv.json("GET", f"/api/jobs/{jid}")
            assert s["state"] == "failed" and "server stopped before this job finished" in s["error"]
        assert set(srv.json("GET", "/api/health")[1]["recovered"]) == {running, queued}
        _, s = srv.json("GET", f"/api/jobs/{done_job['id']}")
        assert s["state"] == "done"
        assert srv.request("GET", f"/api/jobs/{done_job['id']}/files/avatar")[0] == 200
        # removal: by the user (a finished job), never while it waits
        status, body = srv.submit(_png(np.full((16, 16, 3), 9, np.uint8)), "a.png")
        assert status == 202
        assert srv.json("DELETE", f"/api/jobs/{body['id']}")[0] == 409
        status, body = srv.submit(_png(np.full((16, 16, 3), 9, np.uint8)), "b.png")
        assert status == 503 and body["status"] == "busy"
        assert srv.json("DELETE", f"/api/jobs/{running}")[1]["status"] == "removed"
        assert not (live.data / "jobs" / running).exists()


def test_size_limits_refuse_before_and_while_reading(tmp_path):
    cfg = AppConfig(data_dir=tmp_path, limits=Limits(max_bytes=1000, max_pixels=100))
    with LiveServer(cfg, worker=StandIn(5)) as srv:
        status, body = srv.submit(b"\x89PNG\r\n\x1a\n" + bytes(70_000), "big.png")
        assert status == 413 and "over the limit of" in body["error"]  # by the declared length, before reading
        status, body, _ = srv.request("POST", "/api/jobs", data=_chunked(b"\x89PNG\r\n\x1a\n" + bytes(70_000)),
                                      headers={"Content-Type": "multipart/form-data; boundary=b"})
        assert status in (400, 413), body  # no declared length: refused while it is copied
        status, body = srv.submit(_png(np.zeros((20, 20, 3), np.uint8)), "p.png")
        assert status == 413 and "20 x 20 pixels, over this app's limit" in body["error"]
        status, body = srv.json("POST", "/api/jobs", data=b"", headers={"Content-Type": "multipart/form-data; "
                                                                                          "boundary=b"})
        assert status == 400 and "no file" in body["error"]
        assert list((tmp_path / "jobs").iterdir()) == []


def _chunked(data: bytes):
    body = (b'--b\r\nContent-Disposition: form-data; name="file"; filename="big.png"\r\n\r\n' + data
            + b"\r\n--b--\r\n")
    return iter([body[i:i + 4096] for i in range(0, len(body), 4096)])


def test_cleanup_removes_the_oldest_finished_jobs_past_the_limits(tmp_path):
    store = JobStore(tmp_path, max_age_s=100.0, max_bytes=None, max_jobs=3)
    ids = [_fake_job(store, st) for st in ("done", "failed", "running", "done", "done")]
    for k, jid in enumerate(ids):
        store.write({**store.read(jid), "created": 1000.0 + k})
    assert store.cleanup(now=1050.0) == ids[:2]  # 5 jobs, 3 allowed: the two oldest finished ones
    assert store.cleanup(now=1103.5) == [ids[3]]  # ids[3] is now 100.5 s old; the running one stays
    assert set(store.ids()) == {ids[2], ids[4]}
    big = JobStore(tmp_path / "b", max_age_s=None, max_bytes=2500, max_jobs=None)
    a, b = _fake_job(big, "done"), _fake_job(big, "done")
    (big.folder(a) / "input.png").write_bytes(b"0" * 1000)
    (big.folder(b) / "input.png").write_bytes(b"0" * 1000)
    big.write({**big.read(b), "created": big.read(a)["created"] + 1})
    assert big.cleanup() == [a]


def test_loopback_by_default_a_warning_otherwise_and_the_host_header_checked(tmp_path):
    from mgt.cli.main import build_parser

    args = build_parser().parse_args(["app"])
    assert args.host == "127.0.0.1" and args.port == 7860
    assert bind_warning("127.0.0.1") is None and bind_warning("localhost") is None and bind_warning("::1") is None
    assert "not only on this machine" in bind_warning("0.0.0.0")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["app", "--port", "70000"])
    cfg = AppConfig(data_dir=tmp_path, allowed_hosts=["127.0.0.1", "localhost"])
    with LiveServer(cfg, worker=StandIn()) as srv:
        assert srv.request("GET", "/api/health")[0] == 200
        assert srv.request("GET", "/api/health", headers={"Host": "evil.example"})[0] == 400  # DNS rebinding


def test_the_worker_dying_fails_its_job_and_a_new_one_takes_over(live, astronaut_png):
    """SIGKILL to the worker in the middle of a job: the job fails with the reason, a new worker loads, the next
    job runs."""
    import signal

    _, h = live.json("GET", "/api/health")
    pid = h["worker"]["pid"]
    status, body = live.submit(astronaut_png, "a.png")
    assert status == 202
    deadline = time.time() + 60
    while live.json("GET", f"/api/jobs/{body['id']}")[1]["state"] != "running" and time.time() < deadline:
        time.sleep(0.05)
    os.kill(pid, signal.SIGKILL)
    s = live.wait(body["id"], timeout=60)
    assert s["state"] == "failed" and "worker process stopped" in s["error"], s
    worker = live.wait_ready()
    assert worker["pid"] != pid and worker["restarts"] == 1
    status, body = live.submit(_png(np.full((96, 128, 3), 128, np.uint8)), "flat.png")
    assert status == 202 and live.wait(body["id"])["state"] == "failed"  # ran (nobody in it), not lost
    assert json.loads(json.dumps(worker))  # plain JSON


def _clip(path: Path, frames: int = 3) -> Path:
    """A tiny clip: the astronaut at 256 px, moving 10 px a frame (as tests/test_detect.py's)."""
    import cv2
    from skimage import data

    im = cv2.resize(data.astronaut()[..., ::-1], (256, 256), interpolation=cv2.INTER_AREA)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (256, 256))
    for k in range(frames):
        writer.write(np.ascontiguousarray(np.roll(im, 10 * k, axis=1)))
    writer.release()
    return path


def test_a_video_over_the_limits_is_refused(tmp_path):
    clip = _clip(tmp_path / "clip.mp4").read_bytes()
    cfg = AppConfig(data_dir=tmp_path / "d", limits=Limits(max_video_frames=2))
    with LiveServer(cfg, worker=StandIn(5)) as srv:
        status, body = srv.submit(clip, "clip.mp4")
        assert status == 413 and "3 frames (0.3 s), over this app's limit of 2 frames" in body["error"], body
        status, body = srv.submit(clip[:2000], "cut.mp4")
        assert status == 400 and body["error"].startswith("cut.mp4: not a readable video"), body
    with LiveServer(AppConfig(data_dir=tmp_path / "e"), worker=StandIn(5)) as srv:
        status, body = srv.submit(clip, "clip.mp4", refine="1")
        assert status == 400 and "refine: the normal-map refinement is for photos" in body["error"], body
        assert srv.submit(clip, "clip.mp4")[0] == 202


@pytest.mark.slow
def test_a_video_runs_the_photo_only_video_path(live, tmp_path):
    """A 3-frame clip: tracked, fitted per frame, reconstructed (`mgt video`'s photo-only path): the sequence GLB
    and the vertex arrays hold every frame in the template topology."""
    status, body = live.submit(_clip(tmp_path / "clip.mp4").read_bytes(), "clip.mp4")
    assert status == 202, body
    s = live.wait(body["id"], timeout=600)
    assert s["state"] == "done", s["error"]
    assert s["kind"] == "video" and list(s["stages"]) == ["detect and body fit", "network, fit and files"]
    r = s["result"]
    assert r["frames"] == 3 and r["missing"] == [] and r["viewer"] == "sequence"
    assert sum(r["frame_verdicts"].values()) == 3  # every frame judged; a flagged one would be among the warnings
    assert {"sequence", "vertices", "overlay_video", "report"} <= set(r["files"])
    status, npz, _ = live.request("GET", f"/api/jobs/{s['id']}/files/vertices")
    import io

    assert status == 200 and np.load(io.BytesIO(npz))["vertices"].shape == (3, N_TEMPLATE, 3)
