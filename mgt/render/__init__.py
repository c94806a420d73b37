"""CPU rendering by ray casting (embreex): cameras, SH lighting, procedural materials, RGB / mask / normals / depth.

Depends on mesh_ops and ``mgt.body`` (surface labels) only; never on ``mgt.data`` or any learning code
(import-linter contract), so the generator, evaluation and inference can all use it.
"""

from mgt.render.camera import Camera, sample_camera
from mgt.render.lighting import constant_sh, default_sh, directional_sh, random_sh, sh_irradiance
from mgt.render.materials import random_background, surface_albedo
from mgt.render.raycast import RenderOutput, rasterize_ids, render

__all__ = [
    "Camera",
    "RenderOutput",
    "constant_sh",
    "default_sh",
    "directional_sh",
    "random_background",
    "random_sh",
    "rasterize_ids",
    "render",
    "sample_camera",
    "sh_irradiance",
    "surface_albedo",
]
