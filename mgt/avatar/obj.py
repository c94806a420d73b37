"""Textured Wavefront OBJ: ``NAME.obj`` + ``NAME.mtl`` + ``NAME.png``, written atomically.

The OBJ keeps the template's vertices in order (``v``, 8 decimals) and gives each face corner its own texture
coordinate (``vt`` in OBJ's convention, origin bottom-left: ``v_obj = 1 - v_gltf``; ``f a/ta b/tb c/tc``), so no
vertex is split at UV seams. The MTL names one material with the PNG as its diffuse map (``map_Kd``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def write_textured_obj(path: str | os.PathLike, vertices, faces, corner_uv, texture) -> dict[str, Path]:
    """Write ``path`` (.obj) with its ``.mtl`` and ``.png`` beside it.

    Args:
        vertices: (n, 3) float; faces: (m, 3) int; corner_uv: (m, 3, 2) glTF-convention UVs; texture:
            (S, S, 3) uint8 RGB (row 0 = the top, v 0).
    Returns:
        {"obj": path, "mtl": path, "texture": path}.
    """
    from mesh_ops.checks import check_mesh
    from mgt.avatar.uv import check_textured
    from mgt.io import atomic_write, write_image

    path = Path(path)
    if path.suffix.lower() != ".obj":
        raise ValueError(f"path {str(path)!r}: expected a .obj file")
    v, f = check_mesh(vertices, faces)
    c, tex = check_textured(corner_uv, texture, len(f))
    png = path.with_suffix(".png")
    mtl = path.with_suffix(".mtl")
    vt = c.reshape(-1, 2).copy()
    vt[:, 1] = 1.0 - vt[:, 1]
    corners = np.stack([f + 1, np.arange(1, 3 * len(f) + 1).reshape(-1, 3)], axis=2)  # (m, 3, 2): v / vt
    text = (f"# written by mgt.avatar\nmtllib {mtl.name}\n"
            + ("v %.8f %.8f %.8f\n" * len(v)) % tuple(v.ravel().tolist())
            + ("vt %.6f %.6f\n" * len(vt)) % tuple(vt.ravel().tolist())
            + "usemtl avatar\n"
            + ("f %d/%d %d/%d %d/%d\n" * len(f)) % tuple(corners.ravel().tolist()))
    material = ("# written by mgt.avatar\nnewmtl avatar\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\n"
                f"map_Kd {png.name}\n")
    out = {"texture": write_image(png, tex)}
    out["mtl"] = atomic_write(mtl, lambda tmp: Path(tmp).write_text(material))
    out["obj"] = atomic_write(path, lambda tmp: Path(tmp).write_text(text))
    return out


__all__ = ["write_textured_obj"]
