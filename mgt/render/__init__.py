"""CPU rendering by ray casting (embreex): cameras, SH lighting, procedural materials, RGB / mask / normals / depth.

Depends on mesh_ops and ``mgt.body`` (surface labels) only; never on ``mgt.data`` or any learning code
(import-linter contract), so the generator, evaluation and inference can all use it.
"""

import importlib

_WHERE = {  # the package's names, each loaded from its module on first use (the camera alone imports no scipy)
    "Camera": "camera", "sample_camera": "camera",
    "constant_sh": "lighting", "default_sh": "lighting", "directional_sh": "lighting", "random_sh": "lighting",
    "sh_irradiance": "lighting",
    "random_background": "materials", "surface_albedo": "materials",
    "RenderOutput": "raycast", "rasterize_ids": "raycast", "render": "raycast",
}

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


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"mgt.render.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'mgt.render' has no attribute {name!r}")
