"""The on-disk cache folder shared by the mesh hierarchies and the project's downloads (no heavy imports), and
arrays built once and kept there (``cached_arrays``)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np


def default_cache_dir() -> Path:
    """``$MGT_CACHE_DIR`` if set, else ``~/.cache/mgt``."""
    env = os.environ.get("MGT_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "mgt"


def atomic_save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez`` to a temporary file beside ``path``, synced, then renamed over it (a crash leaves no half file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def cached_arrays(name: str, key: str, build: Callable[[], dict[str, np.ndarray]],
                  check: Callable[[dict[str, np.ndarray]], bool], cache_dir=None) -> dict[str, np.ndarray]:
    """Arrays built once and kept in the cache folder as ``<cache_dir>/<name>_<key>.npz``.

    Read back when the file loads and ``check`` accepts it (a damaged or stale file is rebuilt); else ``build()``
    runs and its arrays are saved atomically (an unwritable folder only costs the rebuild next time).

    Args:
        name: file stem, may hold a sub-folder (``"anny/template"``); key: a hash of everything the arrays
            depend on (``mesh_ops.topology.array_hash``); cache_dir: default ``default_cache_dir()``.
    """
    root = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    path = root / f"{name}_{key[:24]}.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        if check(arrays):
            return arrays
    except Exception:  # noqa: BLE001 - any unreadable file (truncated zip, bad CRC, another format): rebuilt
        pass
    arrays = build()
    try:
        atomic_save_npz(path, arrays)
    except OSError:  # a read-only cache folder: built again next time
        pass
    return arrays


__all__ = ["atomic_save_npz", "cached_arrays", "default_cache_dir"]
