"""Ray as the cluster engine (``--ray``): generation shards and batch reconstruction as tasks on a local cluster
(``ray.init(num_cpus=2)``). Skipped where the extra (``pip install 'mgt[ray]'``) is not installed."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _task_processes(title: str) -> list[int]:
    """PIDs of the processes whose title (Ray names a worker after its running task) holds ``title``."""
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/cmdline", "rb") as fh:
                    if title.encode() in fh.read():
                        pids.append(int(entry))
            except OSError:
                pass
    return pids


def _kill_first_task(title: str, killed: list, stop: threading.Event) -> None:
    while not stop.is_set() and not killed:
        for pid in _task_processes(title):
            try:
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
            except OSError:
                pass
        time.sleep(0.01)


def _files(split_dir: Path) -> dict[str, bytes]:
    return {str(p.relative_to(split_dir)): p.read_bytes() for p in sorted(split_dir.rglob("*"))
            if p.is_file() and p.name != "manifest.json"}


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="finds the task's worker process in /proc")
def test_generate_on_ray_gives_the_bytes_of_two_workers_even_with_a_worker_killed_mid_task(cluster, tmp_path):
    """Shards as Ray tasks: byte for byte the shards of ``--workers 2`` with the same seed, though the worker of
    the first running task is killed (SIGKILL) part way: its task runs again, nothing lost or doubled, no leftovers."""
    from mgt.data.generate import GenerateConfig, generate_split

    cfg = GenerateConfig(width=48, height=48, supersample=1, shard_size=1)
    local = generate_split(tmp_path / "local", "train", 3, seed=7, cfg=cfg, workers=2, progress=False)
    killed: list[int] = []
    stop = threading.Event()
    watcher = threading.Thread(target=_kill_first_task, args=("ray::_shard_job", killed, stop), daemon=True)
    watcher.start()
    try:
        on_ray = generate_split(tmp_path / "ray", "train", 3, seed=7, cfg=cfg, progress=False, ray="local")
    finally:
        stop.set()
        watcher.join()
    assert killed, "no task's worker was seen running (nothing was killed)"
    assert on_ray["shards"] == local["shards"] and on_ray["complete"]
    assert sum(s["count"] for s in on_ray["shards"]) == 3
    a, b = _files(tmp_path / "local" / "train"), _files(tmp_path / "ray" / "train")
    assert sorted(a) == sorted(b)  # the same files: no temporary folder left by the killed attempt
    assert all(a[k] == b[k] for k in a), [k for k in a if a[k] != b[k]]


def test_batch_reconstruction_on_ray_gives_the_local_batch_meshes(cluster, tmp_path):
    """Chunks of inputs as Ray tasks write the folders, markers and summary of the local batch, the same meshes
    (1e-6); a rerun on Ray skips what is done."""
    import trimesh

    skimage_data = pytest.importorskip("skimage.data")
    from mgt.inference.batch import BatchOptions, run_batch
    from mgt.io import write_image

    img = skimage_data.astronaut()
    photos = tmp_path / "photos"
    write_image(photos / "a.png", img)
    write_image(photos / "b.png", np.ascontiguousarray(img[:, ::-1]))
    opts = BatchOptions(overlay=False)
    on_ray = run_batch([str(photos)], tmp_path / "ray", opts, progress=False, ray="local", chunk=1)
    local = run_batch([str(photos)], tmp_path / "local", opts, overlap=False, progress=False)
    assert on_ray.front_end == "ray" and on_ray.counts["done"] == local.counts["done"] == 2
    for name in ("a", "b"):
        va = trimesh.load(tmp_path / "ray" / name / "reconstruction.ply", process=False).vertices
        vb = trimesh.load(tmp_path / "local" / name / "reconstruction.ply", process=False).vertices
        np.testing.assert_allclose(va, vb, atol=1e-6)
    assert [r["verdict"] for r in on_ray.rows] == [r["verdict"] for r in local.rows]
    again = run_batch([str(photos)], tmp_path / "ray", opts, progress=False, ray="local")
    assert again.counts["skipped"] == 2 and again.front_end == "nothing to do"
