"""The on-disk cache folder shared by the mesh hierarchies and the project's downloads (no heavy imports)."""

from __future__ import annotations

import os
from pathlib import Path


def default_cache_dir() -> Path:
    """``$MGT_CACHE_DIR`` if set, else ``~/.cache/mgt``."""
    env = os.environ.get("MGT_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "mgt"


__all__ = ["default_cache_dir"]
