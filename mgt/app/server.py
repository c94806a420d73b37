"""The web app's HTTP side: a FastAPI app (served by uvicorn) in front of one worker process.

    GET  /                             the page (``mgt/app/static``); /three/...: three.js from the local npm install
    GET  /api/health                   the worker's state, the queue, the limits
    POST /api/jobs                     multipart: file, person, phenotype, refine, rest_pose -> 202 {"id", ...};
                                       400 / 413 {"status": "refused", "error"}; 503 {"status": "busy", "error"}
    GET  /api/jobs                     every job, newest first
    GET  /api/jobs/{id}                one job's state (the page polls it): stage, progress, result, error
    POST /api/jobs/{id}/person         the same upload again with another person (form field: person) -> 202
    GET  /api/jobs/{id}/files/{key}    one output (``mgt.app.jobs.FILES``: glb, obj, ply, json, avatar, ...)
    DELETE /api/jobs/{id}              remove a finished job and its files

The server itself imports no torch: uploads are checked here (``mgt.app.uploads``), the work runs in the worker
(``mgt.app.worker``). Requests never name a path: ids must match ``mgt.app.jobs.JOB_ID``, files are looked up in
``FILES``. Only the first ``capacity`` jobs are taken (one running, the rest waiting); more are answered HTTP 503
``{"status": "busy"}`` at once, before the upload is stored.
"""

import ipaddress
import os
import shutil
import threading
from dataclasses import dataclass, field
from pathlib import Path

from mgt.app.jobs import FILES, MEDIA_TYPES, JobStore, new_state, public
from mgt.app.uploads import Limits, UploadError, check_name, check_upload, parse_person, parse_phenotype

STATIC = Path(__file__).resolve().parent / "static"
THREE_VERSION = "0.188.0"  # scripts/install_clients.sh installs this (checksummed) into .tools/node_modules/three


def default_data_dir() -> Path:
    """``$MGT_APP_DATA`` or ``~/.cache/mgt/app``."""
    env = os.environ.get("MGT_APP_DATA")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "mgt" / "app"


def find_three() -> Path | None:
    """The three.js npm package to serve: ``$MGT_THREE_DIR``, else the project's ``.tools/node_modules/three``;
    None when missing (the page then says how to install it). Never a CDN."""
    env = os.environ.get("MGT_THREE_DIR")
    candidates = [Path(env)] if env else []
    candidates.append(Path(__file__).resolve().parents[2] / ".tools" / "node_modules" / "three")
    for c in candidates:
        if (c / "build" / "three.module.js").is_file() and (c / "examples" / "jsm").is_dir():
            return c
    return None


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) is this machine's loopback only."""
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def bind_warning(host: str) -> str | None:
    """The warning printed when the server listens beyond this machine (None on loopback)."""
    if is_loopback(host):
        return None
    return (f"warning: listening on {host}, not only on this machine (127.0.0.1): anyone who can reach this "
            "address can upload files and read every result. There is no login; use it only on a network you trust.")


@dataclass
class AppConfig:
    """The server's settings (``mgt app``'s options)."""

    data_dir: Path = field(default_factory=default_data_dir)
    limits: Limits = field(default_factory=Limits)
    capacity: int = 4  # jobs in the worker at once (1 running + the rest waiting); more: HTTP 503 busy
    weights: str | None = None
    texture_size: int = 1024
    max_age_s: float | None = 7 * 86400.0  # finished jobs older than this are removed
    max_bytes: int | None = 4 * 2**30  # ... and the oldest while all jobs together take more
    max_jobs: int | None = 500
    allowed_hosts: list[str] | None = None  # Host header check (DNS rebinding); None: no check
    three_dir: Path | None = None  # None: ``find_three()``


def create_app(config: AppConfig | None = None, worker=None):
    """The FastAPI app. ``worker``: a ``mgt.app.worker.Worker``-like object (tests pass a stand-in); None: the
    real worker process, started with the app and stopped with it."""
    from contextlib import asynccontextmanager

    from fastapi import FastAPI, File, Form, Request, UploadFile
    from fastapi.responses import FileResponse, JSONResponse
    from fastapi.staticfiles import StaticFiles

    cfg = config or AppConfig()
    store = JobStore(cfg.data_dir, max_age_s=cfg.max_age_s, max_bytes=cfg.max_bytes, max_jobs=cfg.max_jobs)
    store.cleanup()
    clean_lock = threading.Lock()

    def on_finished(job_id: str) -> None:
        with clean_lock:
            store.cleanup()

    holder: dict = {"worker": worker}

    @asynccontextmanager
    async def lifespan(app):
        if holder["worker"] is None:
            from mgt.app.worker import Worker

            holder["worker"] = Worker(store, capacity=cfg.capacity, on_finished=on_finished,
                                      options={"weights": cfg.weights, "texture_size": cfg.texture_size})
            own = True
        else:
            own = False
        try:
            yield
        finally:
            if own:
                holder["worker"].close()

    app = FastAPI(title="mgt app", lifespan=lifespan, docs_url=None, redoc_url=None, openapi_url=None)
    app.state.store, app.state.config, app.state.holder = store, cfg, holder
    if cfg.allowed_hosts:
        from starlette.middleware.trustedhost import TrustedHostMiddleware

        app.add_middleware(TrustedHostMiddleware, allowed_hosts=list(cfg.allowed_hosts))

    @app.middleware("http")
    async def too_large(request: Request, call_next):  # before the body is read: a declared size over the limit
        size = request.headers.get("content-length")
        if request.method == "POST" and size and size.isdigit() and int(size) > cfg.limits.max_bytes + 2**16:
            return refused(f"the upload is {int(size) / 2**20:.1f} MiB, over the limit of "
                           f"{cfg.limits.max_bytes / 2**20:.0f} MiB", 413)
        return await call_next(request)

    from fastapi.exceptions import RequestValidationError

    @app.exception_handler(RequestValidationError)
    async def not_a_form(request: Request, exc: RequestValidationError):  # a malformed form: our answer, not 422
        where = "; ".join(f"{'.'.join(str(x) for x in e.get('loc', ()))}: {e.get('msg')}" for e in exc.errors()[:3])
        return refused(f"the request is not a form this app reads ({where})")

    from starlette.exceptions import HTTPException

    @app.exception_handler(HTTPException)
    async def http_error(request: Request, exc: HTTPException):  # every error answer in one shape
        word = "missing" if exc.status_code == 404 else "refused" if exc.status_code < 500 else "error"
        return JSONResponse({"status": word, "error": str(exc.detail)}, status_code=exc.status_code,
                            headers=getattr(exc, "headers", None))

    def refused(message: str, status: int = 400) -> JSONResponse:
        return JSONResponse({"status": "refused", "error": message}, status_code=status)

    def give_back(folder: Path | None) -> None:
        """A job that was not queued after all: its worker place released, its folder (if made) removed."""
        holder["worker"].release()
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)

    def busy() -> JSONResponse:
        w = holder["worker"].status()
        why = (f"the model could not be loaded: {w['error']}" if w["state"] == "failed" else
               f"busy: {w['capacity']} jobs are already waiting or running; try again when one has finished")
        return JSONResponse({"status": "busy", "error": why}, status_code=503, headers={"Retry-After": "5"})

    def job_or_404(job_id: str) -> dict | JSONResponse:
        try:
            return store.read(job_id)
        except KeyError:
            return JSONResponse({"status": "missing", "error": "no such job"}, status_code=404)

    def with_queue(state: dict) -> dict:
        out = public(state)
        if state.get("state") == "queued":
            out["ahead"] = holder["worker"].position(state["id"])
        return out

    @app.get("/api/health")
    def health():
        return {"status": "ok", "worker": holder["worker"].status(), "three": three is not None,
                "limits": {"max_bytes": cfg.limits.max_bytes, "max_pixels": cfg.limits.max_pixels,
                           "max_video_s": cfg.limits.max_video_s, "max_video_frames": cfg.limits.max_video_frames},
                "recovered": store.recovered}

    def enqueue(folder: Path, job_id: str, state: dict) -> JSONResponse:
        store.write(state)
        holder["worker"].submit(job_id)
        return JSONResponse({"status": "queued", "id": job_id, "url": f"/api/jobs/{job_id}"}, status_code=202)

    def options_from(person, phenotype, refine, rest_pose) -> dict:
        return {"person_index": parse_person(person), "phenotype": parse_phenotype(phenotype),
                "refine": _flag(refine), "rest_pose": _flag(rest_pose)}

    @app.post("/api/jobs")
    def submit(request: Request, file: UploadFile | None = File(None), person: str | None = Form(None),  # noqa: B008
               phenotype: str | None = Form(None), refine: str | None = Form(None),
               rest_pose: str | None = Form(None)):
        if file is None:
            return refused("no file: send the photo or video as the form field 'file'")
        try:
            name = check_name(file.filename)
            options = options_from(person, phenotype, refine, rest_pose)
        except UploadError as exc:
            return refused(str(exc), exc.status)
        if not holder["worker"].try_reserve():
            return busy()
        job_id = folder = None
        try:
            job_id, folder = store.create_folder()
            part = folder / "upload.part"
            _copy_limited(file.file, part, cfg.limits.max_bytes, name)
            up = check_upload(part, name, cfg.limits)
            if up.kind == "video" and options["refine"]:
                raise UploadError("refine: the normal-map refinement is for photos (`mgt video` has none)")
            stored = "input" + up.suffix
            os.replace(part, folder / stored)
            upload = {k: getattr(up, k) for k in ("kind", "format", "bytes", "width", "height", "frames", "fps")}
            state = new_state(job_id, up.kind, name, stored, options, upload)
            return enqueue(folder, job_id, state)
        except UploadError as exc:
            give_back(folder)
            return refused(str(exc), exc.status)
        except BaseException:
            give_back(folder)
            raise

    @app.post("/api/jobs/{job_id}/person")
    def rerun(job_id: str, person: str | None = Form(None)):  # noqa: B008
        state = job_or_404(job_id)
        if isinstance(state, JSONResponse):
            return state
        try:
            index = parse_person(person)
        except UploadError as exc:
            return refused(str(exc), exc.status)
        if index is None:
            return refused("person: which person (0, 1, ...; as numbered on the detections)")
        src = store.folder(job_id) / state["input"]
        if not src.is_file():
            return refused("the job's upload is gone; upload the file again", 410)
        if not holder["worker"].try_reserve():
            return busy()
        folder = None
        try:
            new_id, folder = store.create_folder()
            try:
                os.link(src, folder / state["input"])
            except OSError:
                shutil.copy2(src, folder / state["input"])
            options = {**state["options"], "person_index": index}
            fresh = new_state(new_id, state["kind"], state["name"], state["input"], options, state["upload"],
                              parent=job_id)
            return enqueue(folder, new_id, fresh)
        except BaseException:
            give_back(folder)
            raise

    @app.get("/api/jobs")
    def jobs():
        return {"jobs": [with_queue(s) for s in reversed(store.all())]}

    @app.get("/api/jobs/{job_id}")
    def job(job_id: str):
        state = job_or_404(job_id)
        return state if isinstance(state, JSONResponse) else with_queue(state)

    @app.get("/api/jobs/{job_id}/files/{key}")
    def job_file(job_id: str, key: str, download: int = 0):
        try:
            path = store.file(job_id, key)
        except KeyError:
            return JSONResponse({"status": "missing", "error": "no such file"}, status_code=404)
        media = MEDIA_TYPES.get(path.suffix, "application/octet-stream")
        filename = f"mgt_{job_id}_{Path(FILES[key]).name}"
        if download:
            return FileResponse(path, media_type=media, filename=filename)
        return FileResponse(path, media_type=media, headers={"Cache-Control": "no-store"})

    @app.delete("/api/jobs/{job_id}")
    def remove(job_id: str):
        state = job_or_404(job_id)
        if isinstance(state, JSONResponse):
            return state
        if state.get("state") == "running" or holder["worker"].position(job_id) is not None:
            return JSONResponse({"status": "running", "error": "the job is queued or running; remove it when it "
                                 "has ended"}, status_code=409)
        store.remove(job_id)
        return {"status": "removed", "id": job_id}

    three = cfg.three_dir if cfg.three_dir is not None else find_three()
    if three is not None:
        app.mount("/three", StaticFiles(directory=str(three)), name="three")
    app.mount("/", StaticFiles(directory=str(STATIC), html=True), name="page")
    return app


def _flag(value) -> bool:
    return str(value or "").strip().lower() in ("1", "true", "on", "yes")


def _copy_limited(src, dst: Path, limit: int, name: str, chunk: int = 1 << 20) -> int:
    """Copy the upload stream ``src`` into ``dst``, refusing it (``UploadError`` 413) past ``limit`` bytes."""
    n = 0
    with open(dst, "wb") as out:
        while True:
            block = src.read(chunk)
            if not block:
                break
            n += len(block)
            if n > limit:
                raise UploadError(f"{name}: over the upload limit of {limit / 2**20:.0f} MiB", 413)
            out.write(block)
    return n


def serve(config: AppConfig, host: str = "127.0.0.1", port: int = 7860, on_ready=None) -> None:
    """Run the app with uvicorn until interrupted. ``on_ready(url)`` is called once the socket listens."""
    import socket

    import uvicorn

    app = create_app(config)
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host.strip("[]"), port))
    except OSError as exc:
        raise OSError(f"--host {host} --port {port}: cannot listen there ({exc.strerror or exc}); choose another "
                      "--port") from None
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False, timeout_graceful_shutdown=5))
    if on_ready is not None:
        shown = f"[{host}]" if ":" in host else host
        on_ready(f"http://{'127.0.0.1' if host in ('0.0.0.0', '::') else shown}:{port}/")
    server.run(sockets=[sock])
