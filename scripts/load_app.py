"""Load check of `mgt app` (issue 35): concurrent uploads against a real server and worker on 127.0.0.1, and the
server's time per photo against `mgt reconstruct --avatar`'s warm time.

    python scripts/load_app.py [--uploads 20] [--capacity 4] [--photo PATH] [--retry] [--json out.json]

1. time per photo, ``--pairs`` times in turn: the server (``mgt.app.live.LiveServer``: uvicorn in this process, the
   worker process with the model) runs the photo alone, then `mgt reconstruct PHOTO --avatar --out TMP` runs in a
   fresh process; the first of each is cold, the median of the others is the warm time (the server's: the worker's
   own seconds, and the client's from upload to "done"). The worker's peak RSS after these is "one job's" memory.
2. load: ``--uploads`` clients upload the photo at the same moment (a thread each). Each answer is counted:
   accepted (202) or refused busy (503 with {"status": "busy"}); anything else is "other". The accepted jobs are
   polled to their end: done, failed, or lost (no end within the timeout). With ``--retry`` a refused client
   waits the Retry-After and tries again until accepted (then every upload should finish). The worker's RSS is
   sampled all along (max RSS / one job's peak); each job's wait in the queue is set against its position times
   the mean run time (the throughput's share).

Prints the figures and, with ``--json``, writes them. Run on a quiet machine: other heavy processes slow both sides.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path


def _rss(pid: int) -> dict:
    from mgt.app.worker import rss_bytes

    return rss_bytes(pid)


def _cli_time(photo: Path, runs: int = 2) -> list[float]:
    times = []
    for _ in range(runs):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            run = subprocess.run([sys.executable, "-m", "mgt.cli", "reconstruct", str(photo), "--avatar", "--out",
                                  out], capture_output=True, text=True)
            times.append(time.perf_counter() - t0)
            if run.returncode != 0:
                raise RuntimeError(f"mgt reconstruct failed: {run.stderr[-2000:]}")
    return times


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--uploads", type=int, default=20)
    ap.add_argument("--capacity", type=int, default=4, help="the server's queue (jobs at once, running included)")
    ap.add_argument("--photo", default=None, help="default: skimage's astronaut")
    ap.add_argument("--retry", action="store_true", help="refused clients try again until accepted")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds before a job counts as lost")
    ap.add_argument("--skip-cli", action="store_true")
    ap.add_argument("--pairs", type=int, default=3, help="server, CLI, server, CLI, ...: this many of each (>= 2)")
    ap.add_argument("--skip-load", action="store_true", help="only the time per photo")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from mgt.app.live import LiveServer
    from mgt.app.server import AppConfig

    photo = Path(args.photo) if args.photo else Path(__import__("skimage").__file__).parent / "data" / "astronaut.png"
    data = photo.read_bytes()
    fig: dict = {"photo": str(photo), "uploads": args.uploads, "capacity": args.capacity, "retry": args.retry,
                 "cpus": os.cpu_count(), "load_average_start": os.getloadavg()}
    with tempfile.TemporaryDirectory() as tmp, LiveServer(AppConfig(data_dir=Path(tmp), capacity=args.capacity)) as srv:
        worker = srv.wait_ready()
        pid = worker["pid"]
        fig["worker_load_s"] = worker["load_s"]
        # server and CLI alternately (the machine's load hits both alike); the first of each is the cold one
        alone, cli = [], []
        for _ in range(args.pairs):
            t0 = time.perf_counter()
            status, body = srv.submit(data, photo.name)
            assert status == 202, body
            state = srv.wait(body["id"], poll=0.05)
            assert state["state"] == "done", state["error"]
            alone.append({"worker_s": state["result"]["seconds"], "client_s": time.perf_counter() - t0,
                          "stages_s": {k: v.get("seconds") for k, v in state["stages"].items()}})
            if not args.skip_cli:
                cli += _cli_time(photo, runs=1)
        one = _rss(pid)
        fig["alone"], fig["cli_s"] = alone, cli
        fig["one_job_memory"] = one
        warm_w = statistics.median(a["worker_s"] for a in alone[1:])
        warm_c = statistics.median(a["client_s"] for a in alone[1:])
        fig["server_warm_s"] = {"worker": warm_w, "client": warm_c}
        print(f"server, photo alone: worker {warm_w:.2f} s, client (upload to done) {warm_c:.2f} s (median of "
              f"{len(alone) - 1} warm runs; first {alone[0]['worker_s']:.2f} s); stages {alone[-1]['stages_s']}")
        print(f"worker memory after one job: RSS {one.get('rss', 0) / 2**20:.0f} MiB, peak "
              f"{one.get('peak', 0) / 2**20:.0f} MiB")
        if cli:
            warm_cli = statistics.median(cli[1:])
            fig["cli_warm_s"] = warm_cli
            print(f"mgt reconstruct --avatar (fresh process each): {cli[0]:.2f} s first, {warm_cli:.2f} s warm "
                  f"(median of {len(cli) - 1}: {', '.join(f'{c:.2f}' for c in cli[1:])}); server / CLI = "
                  f"{warm_w / warm_cli:.2f} (worker), {warm_c / warm_cli:.2f} (client)")

        # ---------------------------------------------------------------- load
        if args.skip_load:
            if args.json:
                Path(args.json).write_text(json.dumps(fig, indent=1) + "\n")
            return 0
        samples, stop = [], threading.Event()

        def sample():
            while not stop.is_set():
                samples.append(_rss(pid).get("rss", 0))
                time.sleep(0.2)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        barrier = threading.Barrier(args.uploads)
        answers: list = [None] * args.uploads

        def client(k: int):
            barrier.wait()
            tries = 0
            while True:
                tries += 1
                t = time.time()
                status, body = srv.submit(data, f"load_{k}.png")
                if status == 503 and body.get("status") == "busy" and args.retry:
                    time.sleep(1.0)
                    continue
                answers[k] = {"status": status, "body": body, "sent": t, "tries": tries}
                return

        t_load = time.time()
        with ThreadPoolExecutor(args.uploads) as pool:
            list(pool.map(client, range(args.uploads)))
        accepted = [a for a in answers if a["status"] == 202]
        busy = [a for a in answers if a["status"] == 503 and a["body"].get("status") == "busy"]
        other = [a for a in answers if a not in accepted and a not in busy]
        ends = {}
        deadline = time.time() + args.timeout
        for a in accepted:
            try:
                ends[a["body"]["id"]] = srv.wait(a["body"]["id"], timeout=max(1.0, deadline - time.time()))
            except TimeoutError:
                pass
        stop.set()
        sampler.join()
        t_end = time.time()
        _, health = srv.json("GET", "/api/health")
        after = _rss(pid)
        finished = [s for s in ends.values() if s["state"] == "done"]
        failed = [s for s in ends.values() if s["state"] == "failed"]
        lost = len(accepted) - len(ends)
        runs = sorted(finished, key=lambda s: s["started"])
        run_s = [s["finished"] - s["started"] for s in runs]
        mean_run = sum(run_s) / max(len(run_s), 1)
        waits = [{"position": k, "wait_s": round(s["started"] - s["queued"], 2),
                  "share_s": round(k * mean_run, 2)} for k, s in enumerate(runs)]
        span = (runs[-1]["finished"] - runs[0]["started"]) if runs else 0.0
        fig["load"] = {
            "accepted": len(accepted), "refused_busy": len(busy), "other": len(other), "finished": len(finished),
            "failed": len(failed), "lost": lost, "seconds": round(t_end - t_load, 2),
            "throughput_per_min": round(60 * len(runs) / span, 2) if span else None, "mean_run_s": round(mean_run, 2),
            "waits": waits, "busy_error": busy[0]["body"]["error"] if busy else None,
            "tries_max": max(a["tries"] for a in answers),
            "worker_rss_max": max(samples) if samples else None, "worker_memory_after": after,
            "rss_ratio_vs_one_job_peak": round(max(samples) / one["peak"], 3) if samples and one.get("peak") else None,
            "peak_ratio": round(after["peak"] / one["peak"], 3) if after.get("peak") and one.get("peak") else None,
            "server_alive": health["status"] == "ok", "worker_restarts": health["worker"]["restarts"],
            "errors_of_failed": sorted({s["error"] for s in failed})[:3],
        }
        L = fig["load"]
        print(f"{args.uploads} concurrent uploads (capacity {args.capacity}{', retrying' if args.retry else ''}): "
              f"{L['accepted']} accepted, {L['refused_busy']} refused busy, {L['other']} other; of the accepted "
              f"{L['finished']} done, {L['failed']} failed, {L['lost']} lost; in {L['seconds']:.1f} s")
        if busy:
            print(f"  busy answer: {L['busy_error']}")
        print(f"  worker RSS: max {L['worker_rss_max'] / 2**20:.0f} MiB during the load = "
              f"{L['rss_ratio_vs_one_job_peak']:.2f}x one job's peak; peak after {L['peak_ratio']:.2f}x")
        print(f"  throughput {L['throughput_per_min']} photos/min, mean run {mean_run:.2f} s; queue waits "
              "(position: wait / position x mean run): "
              + ", ".join(f"{w['position']}: {w['wait_s']:.1f}/{w['share_s']:.1f}" for w in waits))
    fig["load_average_end"] = os.getloadavg()
    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=1) + "\n")
    ok = L["lost"] == 0 and L["other"] == 0 and L["server_alive"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
