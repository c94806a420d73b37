"""The app's jobs on disk: one folder per job, named by a random id, its state in a small JSON written atomically.

    DATA/jobs/<id>/job.json      the state (below), replaced atomically on every change (``mgt.io.atomic_write``)
    DATA/jobs/<id>/input.<ext>   the upload, under our own name (the suffix from its content, ``mgt.app.uploads``)
    DATA/jobs/<id>/out/          what the job wrote: ``mgt reconstruct --avatar``'s files, or ``mgt video``'s

``<id>`` is ``secrets.token_hex(8)`` (16 hex digits); every id from a request is matched against that pattern
before it touches a path, and files are served by a fixed list of names (``FILES``), so no request names a path.
A job's ``state`` goes queued -> running -> done | failed; a new ``JobStore`` (a server start) marks jobs left
queued or running by an earlier server failed, and keeps the finished ones until the user removes them or
``cleanup``'s age / size / count limits remove the oldest finished jobs. Torch-free.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import time
from pathlib import Path

from mgt.io import atomic_write

JOB_ID = re.compile(r"^[0-9a-f]{16}$")
STATE_FILE = "job.json"
UNFINISHED = ("queued", "running")
FINISHED = ("done", "failed")

PHOTO_STAGES = ("detect", "body fit", "network", "fit", "texture", "files")
VIDEO_STAGES = ("detect and body fit", "network, fit and files")

# what a job's folder may serve: {key: path relative to DATA/jobs/<id>/out/} (download names and the page's images)
FILES = {
    "glb": "reconstruction.glb", "obj": "reconstruction.obj", "ply": "reconstruction.ply",
    "json": "reconstruction.json", "overlay": "reconstruction_overlay.png", "people": "detect/overlay.png",
    "keypoints": "detect/keypoints.json", "body": "body.json",
    "avatar": "avatar.glb", "avatar_rest": "avatar_rest.glb",
    "sequence": "sequence.glb", "vertices": "vertices.npz", "overlay_video": "overlay.mp4", "report": "report.json",
}
MEDIA_TYPES = {".glb": "model/gltf-binary", ".obj": "text/plain", ".ply": "application/octet-stream",
               ".json": "application/json", ".png": "image/png", ".npz": "application/octet-stream",
               ".mp4": "video/mp4"}


class JobStore:
    """The jobs under ``data_dir/jobs``.

    Args:
        data_dir: the app's data folder (created).
        max_age_s / max_bytes / max_jobs: ``cleanup``'s limits on finished jobs (None: no limit).
        recover: mark jobs an earlier server left queued or running as failed (a server start).
    """

    def __init__(self, data_dir: str | os.PathLike, max_age_s: float | None = 7 * 86400.0,
                 max_bytes: int | None = 4 * 2**30, max_jobs: int | None = 500, recover: bool = True):
        self.root = Path(data_dir).expanduser().absolute() / "jobs"
        self.root.mkdir(parents=True, exist_ok=True)
        self.max_age_s, self.max_bytes, self.max_jobs = max_age_s, max_bytes, max_jobs
        self.recovered: list[str] = self.recover() if recover else []

    # ------------------------------------------------------------------ paths
    def folder(self, job_id: str) -> Path:
        """The folder of ``job_id``; ``KeyError`` for anything that is not an id of the form we make."""
        if not isinstance(job_id, str) or not JOB_ID.match(job_id):
            raise KeyError(job_id)
        return self.root / job_id

    def file(self, job_id: str, key: str) -> Path:
        """The file ``FILES[key]`` of a job's outputs; ``KeyError`` when the key is unknown, the file is missing or
        it is not a plain file inside the job's folder (a link is refused)."""
        if key not in FILES:
            raise KeyError(key)
        out = self.folder(job_id) / "out"
        path = out / FILES[key]
        if path.is_symlink() or not path.is_file() or out.is_symlink():
            raise KeyError(key)
        if not str(path.resolve()).startswith(str(out.resolve()) + os.sep):
            raise KeyError(key)
        return path

    # ------------------------------------------------------------------ state
    def new_id(self) -> str:
        while True:
            job_id = secrets.token_hex(8)
            if not (self.root / job_id).exists():
                return job_id

    def create_folder(self) -> tuple[str, Path]:
        """A fresh, empty job folder: (id, folder)."""
        for _ in range(10):
            job_id = self.new_id()
            try:
                (self.root / job_id).mkdir()
                return job_id, self.root / job_id
            except FileExistsError:
                continue
        raise OSError(f"{self.root}: could not make a new job folder")

    def write(self, state: dict) -> dict:
        """Replace the job's state file atomically (``updated`` set to now)."""
        state = {**state, "updated": time.time()}
        text = json.dumps(state, indent=1)
        atomic_write(self.folder(state["id"]) / STATE_FILE, lambda tmp: Path(tmp).write_text(text))
        return state

    def read(self, job_id: str) -> dict:
        """The job's state; ``KeyError`` when there is no such job (or its state file is unreadable)."""
        path = self.folder(job_id) / STATE_FILE
        try:
            state = json.loads(path.read_text())
        except (OSError, ValueError, UnicodeDecodeError):
            raise KeyError(job_id) from None
        if not isinstance(state, dict) or state.get("id") != job_id:
            raise KeyError(job_id)
        return state

    def update(self, job_id: str, **changes) -> dict:
        return self.write({**self.read(job_id), **changes})

    def ids(self) -> list[str]:
        """Every job id on disk (oldest first, by the state file's creation time)."""
        found = []
        for p in self.root.iterdir():
            if JOB_ID.match(p.name) and p.is_dir() and not p.is_symlink():
                try:
                    found.append((self.read(p.name).get("created", 0.0), p.name))
                except KeyError:
                    continue
        return [i for _, i in sorted(found)]

    def all(self) -> list[dict]:
        out = []
        for i in self.ids():
            try:
                out.append(self.read(i))
            except KeyError:
                continue
        return out

    def fail(self, job_id: str, error: str) -> dict:
        """Mark a job failed with ``error`` (its running stage too)."""
        state = self.read(job_id)
        stages = {k: ({**v, "state": "failed"} if v.get("state") == "running" else v)
                  for k, v in state.get("stages", {}).items()}
        return self.write({**state, "state": "failed", "error": error, "stages": stages, "finished": time.time()})

    def recover(self) -> list[str]:
        """Mark the jobs an earlier server left queued or running as failed; returns their ids. Folders without a
        readable state file (a server killed while making one) are removed."""
        marked = []
        for p in self.root.iterdir():
            if not (JOB_ID.match(p.name) and p.is_dir()) or p.is_symlink():
                continue
            try:
                state = self.read(p.name)
            except KeyError:
                if time.time() - p.stat().st_mtime > 60:  # not one being made by a server running right now
                    shutil.rmtree(p, ignore_errors=True)
                continue
            if state.get("state") in UNFINISHED:
                was = state["state"]
                self.fail(p.name, "the server stopped before this job finished (it was " + was + "); nothing of it "
                          "was kept: upload the file again")
                marked.append(p.name)
        return marked

    def remove(self, job_id: str) -> None:
        shutil.rmtree(self.folder(job_id), ignore_errors=True)

    # ------------------------------------------------------------------ limits
    @staticmethod
    def folder_bytes(folder: Path) -> int:
        total = 0
        for root, _, names in os.walk(folder):
            for n in names:
                try:
                    total += os.lstat(os.path.join(root, n)).st_size
                except OSError:
                    pass
        return total

    def cleanup(self, now: float | None = None) -> list[str]:
        """Remove the oldest finished jobs while any limit is exceeded: older than ``max_age_s``, more than
        ``max_jobs`` jobs, or more than ``max_bytes`` on disk. Unfinished jobs are never removed. Returns the
        removed ids."""
        now = time.time() if now is None else now
        states = self.all()
        sizes = {s["id"]: self.folder_bytes(self.folder(s["id"])) for s in states}
        total, count = sum(sizes.values()), len(states)
        removed = []
        for s in states:  # oldest first
            if s.get("state") not in FINISHED:
                continue
            old = self.max_age_s is not None and now - float(s.get("created", now)) > self.max_age_s
            many = self.max_jobs is not None and count > self.max_jobs
            big = self.max_bytes is not None and total > self.max_bytes
            if not (old or many or big):
                continue
            self.remove(s["id"])
            removed.append(s["id"])
            total -= sizes[s["id"]]
            count -= 1
        return removed


def new_state(job_id: str, kind: str, name: str, input_name: str, options: dict, upload: dict,
              parent: str | None = None) -> dict:
    """A queued job's first state."""
    stages = PHOTO_STAGES if kind == "photo" else VIDEO_STAGES
    if kind == "photo" and options.get("refine"):  # the normal-map stage, after the fit
        at = stages.index("texture")
        stages = (*stages[:at], "refine", *stages[at:])
    now = time.time()
    return {"id": job_id, "kind": kind, "name": name, "input": input_name, "options": options, "upload": upload,
            "parent": parent, "state": "queued", "created": now, "queued": now, "started": None, "finished": None,
            "stage": None, "progress": 0.0, "stages": {s: {"state": "waiting"} for s in stages},
            "error": None, "result": None}


def public(state: dict) -> dict:
    """What the page sees of a job's state (paths relative, no host paths)."""
    return {k: v for k, v in state.items() if k not in ("input",)}
