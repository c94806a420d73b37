"""A running app in this process, for tests and benchmarks: uvicorn on a free 127.0.0.1 port, in a thread.

    >>> with LiveServer(AppConfig(data_dir=tmp)) as srv:       # the worker process loads the model meanwhile
    ...     srv.wait_ready()
    ...     job = srv.submit(open("photo.jpg", "rb").read(), "photo.jpg")   # (status, JSON)
    ...     state = srv.wait(job[1]["id"])

The worker is a spawned process: a script that starts one needs the ``if __name__ == "__main__":`` guard.
Only the standard library's ``urllib`` talks to it (no client library needed).
"""

import json
import socket
import threading
import time
import urllib.error
import urllib.request
import uuid

from mgt.app.server import AppConfig, create_app


class LiveServer:
    """``create_app(config, worker)`` served by uvicorn on ``127.0.0.1:<free port>`` in a daemon thread."""

    def __init__(self, config: AppConfig, worker=None):
        self.config, self.worker = config, worker
        self.app = None
        self.url = None

    def __enter__(self) -> "LiveServer":
        import uvicorn

        self.app = create_app(self.config, worker=self.worker)
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(("127.0.0.1", 0))
        self.port = sock.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        self.server = uvicorn.Server(uvicorn.Config(self.app, log_level="warning", access_log=False,
                                                    timeout_graceful_shutdown=5))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [sock]}, daemon=True,
                                       name="mgt-app-uvicorn")
        self.thread.start()
        deadline = time.time() + 30
        while not self.server.started:
            if time.time() > deadline or not self.thread.is_alive():
                raise RuntimeError("the app's server did not start")
            time.sleep(0.05)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(30)

    # ------------------------------------------------------------------ requests
    def request(self, method: str, path: str, data: bytes | None = None, headers: dict | None = None,
                timeout: float = 60.0) -> tuple[int, bytes, dict]:
        """(status, body, headers) of one request; HTTP errors are returned, not raised."""
        req = urllib.request.Request(self.url + path, data=data, method=method, headers=headers or {})
        try:
            with urllib.request.urlopen(req, timeout=timeout) as resp:
                return resp.status, resp.read(), dict(resp.headers)
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read(), dict(exc.headers)

    def json(self, method: str, path: str, **kw) -> tuple[int, dict]:
        status, body, _ = self.request(method, path, **kw)
        try:
            return status, json.loads(body)
        except ValueError:
            return status, {"raw": body[:200].decode("latin-1")}

    def submit(self, data: bytes, filename: str, **fields) -> tuple[int, dict]:
        """POST /api/jobs with ``data`` as the form's file (named ``filename``) and the other ``fields``."""
        body, ctype = multipart({**{k: str(v) for k, v in fields.items()}}, ("file", filename, data))
        return self.json("POST", "/api/jobs", data=body, headers={"Content-Type": ctype})

    def choose(self, job_id: str, person: int) -> tuple[int, dict]:
        body, ctype = multipart({"person": str(person)})
        return self.json("POST", f"/api/jobs/{job_id}/person", data=body, headers={"Content-Type": ctype})

    def wait_ready(self, timeout: float = 180.0) -> dict:
        """Wait for the worker to have loaded the model; returns its status."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            _, h = self.json("GET", "/api/health")
            if h["worker"]["state"] == "ready":
                return h["worker"]
            if h["worker"]["state"] == "failed":
                raise RuntimeError(f"the worker failed: {h['worker']['error']}")
            time.sleep(0.2)
        raise TimeoutError(f"the worker did not load in {timeout} s")

    def wait(self, job_id: str, timeout: float = 300.0, poll: float = 0.1) -> dict:
        """Poll a job until it is done or failed; returns its state."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            status, state = self.json("GET", f"/api/jobs/{job_id}")
            if status == 200 and state["state"] in ("done", "failed"):
                return state
            time.sleep(poll)
        raise TimeoutError(f"job {job_id} did not end in {timeout} s")


def multipart(fields: dict, file: tuple[str, str, bytes] | None = None) -> tuple[bytes, str]:
    """A multipart/form-data body: (body, content type)."""
    boundary = uuid.uuid4().hex
    parts = []
    for k, v in fields.items():
        parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{k}"\r\n\r\n{v}\r\n'.encode())
    if file is not None:
        field, filename, data = file
        quoted = filename.replace("\\", "\\\\").replace('"', '\\"')
        parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{field}"; filename="{quoted}"\r\n'
                     "Content-Type: application/octet-stream\r\n\r\n".encode() + data + b"\r\n")
    parts.append(f"--{boundary}--\r\n".encode())
    return b"".join(parts), f"multipart/form-data; boundary={boundary}"
