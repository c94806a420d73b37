"""Atomic file output: a file is either the complete new version or the untouched old one."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)`` on a temporary file next to ``path``, then rename it over ``path``.

    The temporary name keeps ``path``'s suffix so that format-sniffing writers (trimesh, numpy) work.
    On any error the temporary file is removed and an existing ``path`` is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600 files; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def save_mesh(path: str | os.PathLike, vertices, faces) -> Path:
    """Write a triangle mesh (format from the suffix: .obj, .ply, .glb, ...) atomically, vertex order kept."""
    import numpy as np
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=False)
    suffix = Path(path).suffix.lstrip(".").lower()
    return atomic_write(path, lambda tmp: mesh.export(tmp, file_type=suffix))
