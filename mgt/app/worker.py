"""The worker: one process that loads the model once and runs the app's jobs one at a time.

``Worker`` (in the server) starts ``worker_main`` in a child process (``spawn``: a fresh interpreter, nothing of the
server's threads), hands it job ids through a queue and reads its events (``ready``, ``started``, ``finished``)
from another. The child loads ``mgt.PhotoPipeline`` (the shipped weights, the detector, the fit's operators) before
it takes the first job, so no request pays a model load. Each job runs the photo pipeline's stages in the
pipeline's own order (what ``mgt reconstruct --avatar`` runs: detect, body fit, network, fit, optional refinement,
texture, files) and writes its progress into the job's state file after every stage; the page polls that.
A video job runs ``mgt video``'s photo-only path (``video_bodies`` then ``run_video``).

If the child dies (killed, out of memory), the server marks its running and queued jobs failed, with the reason,
and starts a new child; a server restart marks what was left unfinished failed (``mgt.app.jobs``).
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import threading
import time
import traceback
from pathlib import Path

from mgt.app.jobs import JobStore


def rss_bytes(pid: int | None = None) -> dict:
    """{"rss": current resident bytes, "peak": the peak} of a process (Linux ``/proc``); {} elsewhere."""
    try:
        text = Path(f"/proc/{pid or 'self'}/status").read_text()
    except OSError:
        return {}
    out = {}
    for line in text.splitlines():
        if line.startswith(("VmRSS:", "VmHWM:")):
            out["rss" if line.startswith("VmRSS") else "peak"] = int(line.split()[1]) * 1024
    return out


class _Stages:
    """Writes a job's stage progress into its state file: ``begin(stage)`` ends the running one (its seconds)."""

    def __init__(self, store: JobStore, state: dict):
        self.store, self.state = store, state
        self.current, self.t0 = None, time.perf_counter()
        self.names = list(state["stages"])

    def begin(self, stage: str | None) -> None:
        now = time.perf_counter()
        stages = dict(self.state["stages"])
        if self.current is not None:
            stages[self.current] = {"state": "done", "seconds": round(now - self.t0, 3)}
        if stage is not None:
            if stage not in stages:  # an optional stage (refine) goes before the texture
                names = [n for n in self.names if n != "texture"]
                at = self.names.index("texture") if "texture" in self.names else len(self.names)
                self.names = [*names[:at], stage, *self.names[at:]]
                stages = {n: stages.get(n, {"state": "waiting"}) for n in self.names}
            stages[stage] = {"state": "running"}
        done = sum(1 for v in stages.values() if v["state"] in ("done", "skipped"))
        self.current, self.t0 = stage, now
        self.state = self.store.write({**self.state, "stages": stages, "stage": stage,
                                       "progress": round(done / max(len(stages), 1), 3)})

    def skip(self, stage: str) -> None:
        stages = dict(self.state["stages"])
        stages[stage] = {"state": "skipped"}
        self.state = {**self.state, "stages": stages}


class _Reporting:
    """The reconstructor as the pipeline's second half sees it, with the fit and the refinement reported as stages
    when they start (everything else passes through unchanged)."""

    def __init__(self, recon, stages: _Stages):
        self._recon, self._stages = recon, stages

    def __getattr__(self, name):
        return getattr(self._recon, name)

    def fit_arrays(self, *args, **kwargs):
        self._stages.begin("fit")
        return self._recon.fit_arrays(*args, **kwargs)

    def refine_arrays(self, *args, **kwargs):
        self._stages.begin("refine")
        return self._recon.refine_arrays(*args, **kwargs)


class Runner:
    """The loaded model and the code of one job (in the worker process; usable in-process by tests)."""

    def __init__(self, store: JobStore, weights=None, max_people: int = 4, texture_size: int = 1024):
        from mgt.inference.pipeline import PhotoPipeline

        t0 = time.perf_counter()
        self.store = store
        self.pipe = PhotoPipeline(weights, fit=True, refine=False, max_people=max_people, overlap=False)
        recon = self.pipe.reconstructor
        recon.warm_up()
        self.refining = PhotoPipeline(reconstructor=recon, fit=True, refine=True, max_people=max_people,
                                      overlap=False, detector=self.pipe._detector())
        recon.body_model.keypoint_regressor()
        self.texture_size = int(texture_size)
        self.load_s = time.perf_counter() - t0

    def run(self, job_id: str) -> dict:
        """Run one queued job to its end; returns its final state (done or failed). Never raises for a bad input:
        the error goes into the state, in the words the CLI would use."""
        from mgt.errors import MgtError

        try:
            state = self.store.read(job_id)
        except KeyError:
            return {"id": job_id, "state": "gone"}
        if state.get("state") != "queued":  # removed or failed meanwhile
            return state
        state = self.store.write({**state, "state": "running", "started": time.time()})
        stages = _Stages(self.store, state)
        try:
            folder = self.store.folder(job_id)
            if state["kind"] == "video":
                result = self._video(folder, stages)
            else:
                result = self._photo(folder, stages)
        except (MgtError, ValueError, OSError) as exc:
            return self.store.fail(job_id, str(exc).replace(str(self.store.folder(job_id) / state["input"]),
                                                            state["name"]))
        except Exception as exc:  # noqa: BLE001 - one line on the page; the traceback in the server's log
            traceback.print_exc()
            return self.store.fail(job_id, f"internal error: {type(exc).__name__}: {exc} (this is a bug)")
        stages.begin(None)
        finished = time.time()
        result["seconds"] = round(finished - stages.state["started"], 3)
        result["worker_memory"] = rss_bytes()
        return self.store.write({**stages.state, "state": "done", "finished": finished, "progress": 1.0,
                                 "result": result})

    # ------------------------------------------------------------------ a photo
    def _photo(self, folder: Path, stages: _Stages) -> dict:
        from mgt.body.labels import phenotype_vector
        from mgt.detect.detector import detect_photo, pick_person
        from mgt.inference.photo import photo_body
        from mgt.io import read_image
        from mgt.outputs import write_outputs

        state = stages.state
        opts, name = state["options"], state["name"]
        person = opts.get("person_index")
        pipe = self.refining if opts.get("refine") else self.pipe
        recon = pipe.reconstructor
        out_dir = folder / "out"
        t_start = time.perf_counter()
        stages.begin("detect")
        img = read_image(folder / state["input"], name)
        people, detect_s = detect_photo(img, person, name=name, max_people=pipe.max_people,
                                        detector=pipe._detector())
        pick_person(people, person, name)
        stages.begin("body fit")
        phenotype = phenotype_vector([tuple(p) for p in opts.get("phenotype") or []] or None,
                                     recon.body_model.phenotype_labels)
        front = photo_body(recon.body_model, img, people, person_index=person, name=name, phenotype=phenotype,
                           detect_s=detect_s)
        stages.begin("network")
        if not pipe.fit:
            stages.skip("fit")
        out = pipe._network_and_fit(_Reporting(recon, stages), img, front, None, t_start)
        stages.begin("texture")
        avatar = self._avatar(out)
        stages.begin("files")
        files = pipe.save(out, out_dir)
        rest = bool(opts.get("rest_pose"))
        files.update(write_outputs(out_dir, "avatar", lambda stage: _save_avatar(avatar, stage, rest)))
        rep = out.photo
        verdict = out.verdict or {}
        reasons = list(verdict.get("reasons") or [])
        unseen = (verdict.get("figures") or {}).get("unseen")
        h, w = img.shape[:2]
        return {
            "vertices": int(len(out.vertices)), "faces": int(len(out.faces)),
            "people_found": int(rep["people_found"]), "person_index": int(rep["person_index"]),
            "people": [{"index": k, "score": round(float(p.score), 3),
                        "box": [round(float(b), 4) for b in (p.box[0] / w, p.box[1] / h, p.box[2] / w, p.box[3] / h)]}
                       for k, p in enumerate(people)],
            "verdict": verdict.get("verdict"), "warnings": reasons, "unseen": unseen or [],
            "cut_off": list(rep.get("cut_off") or []),
            "fit": None if out.fit_info is None else {k: out.fit_info.get(k) for k in
                                                      ("accepted", "reason", "iou_before", "iou_after")},
            "timings_s": {k: round(float(v), 3) for k, v in out.timings.items()},
            "files": sorted(k for k in _present(out_dir)), "viewer": "avatar" if (out_dir / "avatar.glb").is_file()
            else "glb",
        }

    def _avatar(self, out):
        """``mgt reconstruct --avatar``'s rig and texture of ``out`` (as ``mgt.cli.avatar.reconstruction_avatar``)."""
        import numpy as np

        from mgt.avatar.build import build_avatar

        inputs = out.photo_inputs
        body = self.pipe.reconstructor.body_model
        if body.name != "anny" or len(out.vertices) != body.n_vertices:
            raise ValueError("avatar: the reconstruction is not in the Anny template (rigging needs Anny's skeleton)")
        shift = None
        if out.fit_info is not None and out.fit_info.get("accepted") and out.fit_info.get("translation_m") is not None:
            shift = np.asarray(out.fit_info["translation_m"], dtype=np.float64)
        return build_avatar(body, inputs["params"], out.vertices, out.faces, extra_translation=shift,
                            camera=out.camera, image=inputs["image"], mask=inputs["mask"],
                            texture_size=self.texture_size)

    # ------------------------------------------------------------------ a video
    def _video(self, folder: Path, stages: _Stages) -> dict:
        from mgt.inference.photo import video_bodies
        from mgt.inference.video import flagged_frames_text, run_video

        state = stages.state
        opts = state["options"]
        recon = self.pipe.reconstructor
        out_dir = folder / "out"
        video = folder / state["input"]
        stages.begin("detect and body fit")
        front = video_bodies(recon.body_model, video, out_dir, person_index=opts.get("person_index") or 0,
                             progress=False)
        stages.begin("network, fit and files")
        rep = run_video(recon, video, front["bodies"], out_dir, masks=front["mask_files"], progress=False,
                        overlay=True, overlay_size=512)
        fit = rep.get("fit") or {}
        flagged = flagged_frames_text(fit)  # each frame judged as a photo would be
        warnings = ([f"the person was not found in {len(front['missing'])} frame(s)"] if front.get("missing") else []) \
            + ([flagged] if flagged else [])
        return {"frames": int(rep["frames"]), "missing": list(front.get("missing") or []),
                "frames_per_s": float(rep["frames_per_s"]), "person_index": int(opts.get("person_index") or 0),
                "vertices": recon.body_model.n_vertices, "warnings": warnings,
                "frame_verdicts": fit.get("verdicts"), "files": sorted(_present(out_dir)), "viewer": "sequence"}


def _save_avatar(avatar, stage: Path, rest: bool) -> dict:
    from mgt.avatar.build import save_avatar

    return save_avatar(avatar, stage, rest_pose=rest)


def _present(out_dir: Path) -> list[str]:
    from mgt.app.jobs import FILES

    return [k for k, rel in FILES.items() if (out_dir / rel).is_file()]


# ---------------------------------------------------------------------------- the child process
def worker_main(data_dir: str, inbox, outbox, options: dict) -> None:
    """The worker process: load, say ``ready``, then run the ids from ``inbox`` (None ends it) one at a time."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C in the terminal: the server stops us (None, terminate)
    store = JobStore(data_dir, recover=False)
    try:
        runner = Runner(store, weights=options.get("weights"), texture_size=options.get("texture_size", 1024))
    except Exception as exc:  # noqa: BLE001 - the server reports it and fails the queued jobs
        outbox.put(("load_failed", f"{type(exc).__name__}: {exc}"))
        return
    outbox.put(("ready", {"pid": os.getpid(), "load_s": runner.load_s, **rss_bytes()}))
    while True:
        job_id = inbox.get()
        if job_id is None:
            return
        outbox.put(("started", job_id))
        state = runner.run(job_id)
        outbox.put(("finished", job_id, state.get("state"), rss_bytes()))


class Worker:
    """The server's handle on the worker process: a bounded number of jobs in it (running + waiting), events read
    on a thread, a dead child replaced and its jobs failed.

    Args:
        store: the job store; capacity: how many jobs may be in the worker at once (1 running + capacity-1 queued);
        options: ``worker_main``'s (weights, texture_size); on_finished(job_id): called after each job ends.
    """

    def __init__(self, store: JobStore, capacity: int = 4, options: dict | None = None, on_finished=None):
        self.store, self.capacity = store, int(capacity)
        self.options = dict(options or {})
        self.on_finished = on_finished
        self.lock = threading.Lock()
        self.pending: list[str] = []  # queued or running in the worker, in order
        self.running: str | None = None
        self.state = "starting"  # starting / ready / failed / stopped
        self.error: str | None = None
        self.info: dict = {}
        self.restarts = 0
        self.jobs_done = 0
        self._ctx = multiprocessing.get_context("spawn")
        self._stop = threading.Event()
        self.proc = None
        self._start_child()
        self._thread = threading.Thread(target=self._events, name="mgt-app-worker-events", daemon=True)
        self._thread.start()

    def _start_child(self) -> None:
        self.inbox, self.outbox = self._ctx.Queue(), self._ctx.Queue()
        self.proc = self._ctx.Process(target=worker_main, args=(str(self.store.root.parent), self.inbox, self.outbox,
                                                                self.options), name="mgt-app-worker", daemon=True)
        self.proc.start()
        self.state = "starting"
        with self.lock:
            for job_id in self.pending:  # a replaced child: the ids still queued go to the new one
                self.inbox.put(job_id)

    # ------------------------------------------------------------------ the server's side
    def try_reserve(self) -> bool:
        """Take a place for one more job; False when the worker is full (the server answers busy)."""
        with self.lock:
            if self.state == "failed" or len(self.pending) >= self.capacity:
                return False
            self.pending.append("")  # a reservation, filled by submit or released
            return True

    def release(self) -> None:
        with self.lock:
            if "" in self.pending:
                self.pending.remove("")

    def submit(self, job_id: str) -> None:
        """Queue a job for which ``try_reserve`` took a place."""
        with self.lock:
            self.pending[self.pending.index("")] = job_id
            self.inbox.put(job_id)

    def status(self) -> dict:
        with self.lock:
            waiting = [j for j in self.pending if j and j != self.running]
            return {"state": self.state, "error": self.error, "pid": self.proc.pid if self.proc else None,
                    "running": self.running, "queued": len(waiting), "capacity": self.capacity,
                    "jobs_done": self.jobs_done, "restarts": self.restarts, **self.info}

    def position(self, job_id: str) -> int | None:
        """How many jobs are ahead of ``job_id`` in the worker (0: it runs next or now); None: not in it."""
        with self.lock:
            ids = [j for j in self.pending if j]
            return ids.index(job_id) if job_id in ids else None

    def close(self, timeout: float = 10.0) -> None:
        self._stop.set()
        proc = self.proc
        if proc is not None and proc.is_alive():
            try:
                self.inbox.put(None)
            except (OSError, ValueError):
                pass
            idle = self.state == "ready" and self.running is None
            proc.join(min(timeout, 3.0) if idle else 0.2)  # loading or running: no point waiting for it
            if proc.is_alive():
                proc.terminate()
                proc.join(5)
        self._thread.join(5)
        self.state = "stopped"
        self._fail_pending("the server stopped before this job finished; nothing of it was kept: upload the file "
                           "again")

    # ------------------------------------------------------------------ events
    def _events(self) -> None:
        while not self._stop.is_set():
            try:
                event = self.outbox.get(timeout=0.3)
            except queue.Empty:
                if self.proc is not None and not self.proc.is_alive() and not self._stop.is_set():
                    self._child_died()
                continue
            except (OSError, ValueError, EOFError):
                if self._stop.is_set():
                    return
                time.sleep(0.1)
                continue
            kind = event[0]
            if kind == "ready":
                self.state, self.info = "ready", {"load_s": round(event[1]["load_s"], 2),
                                                   "memory": {k: v for k, v in event[1].items() if k != "load_s"}}
            elif kind == "load_failed":
                self.state, self.error = "failed", event[1]
                self._fail_pending(f"the model could not be loaded: {event[1]}")
            elif kind == "started":
                with self.lock:
                    self.running = event[1]
            elif kind == "finished":
                job_id = event[1]
                with self.lock:
                    if job_id in self.pending:
                        self.pending.remove(job_id)
                    self.running = None
                    self.jobs_done += 1
                    self.info["memory"] = event[3]
                if self.on_finished is not None:
                    try:
                        self.on_finished(job_id)
                    except Exception:  # noqa: BLE001 - clean-up must not stop the event thread
                        traceback.print_exc()

    def _fail_pending(self, why: str) -> None:
        with self.lock:
            ids, self.pending = [j for j in self.pending if j], [j for j in self.pending if not j]
            self.running = None
        for job_id in ids:
            try:
                self.store.fail(job_id, why)
            except KeyError:
                pass

    def _child_died(self) -> None:
        code = self.proc.exitcode
        with self.lock:
            running = self.running
            self.running = None
            if running in self.pending:
                self.pending.remove(running)
        if running is not None:
            try:
                self.store.fail(running, f"the worker process stopped while running this job (exit code {code}; "
                                "out of memory?); the server started a new one")
            except KeyError:
                pass
        if self.state == "failed":
            return
        self.restarts += 1
        if self.restarts > 5:
            self.state, self.error = "failed", f"the worker process keeps stopping (exit code {code})"
            self._fail_pending(self.error)
            return
        self._start_child()
