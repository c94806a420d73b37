"""mgt: topology-consistent clothed-human reconstruction.

Stages, each importing only stages listed before it (import-linter contracts in pyproject.toml): the shared
helpers (torch-free: ``mgt.config`` dataclass configs, ``mgt.io`` atomic writes and the image / mask readers,
``mgt.errors``, ``mgt.schemas`` JSON checks, ``mgt.keypoint_layouts``) -> ``mgt.body`` (body models, skeleton,
keypoint regressors) -> ``mgt.render`` -> ``mgt.nn`` -> ``mgt.model`` -> ``mgt.checkpoints`` -> ``mgt.data`` ->
``mgt.training`` | ``mgt.fitting`` -> ``mgt.detect`` (torch-free) -> ``mgt.inference`` -> ``mgt.evaluation`` ->
``mgt.cli``. Pure geometry is the separate package ``mesh_ops``. Only ``mgt.cli`` imports ``mgt.training``.

``mgt.PhotoPipeline`` (a photo to a clothed mesh and its files, ``mgt.inference.pipeline``) and
``mgt.Reconstructor`` / ``mgt.Reconstruction`` (the network stage, ``mgt.inference.api``) are imported on first use,
so that ``import mgt`` stays light.
"""

__all__ = ["PhotoPipeline", "Reconstruction", "Reconstructor"]


def __getattr__(name):
    if name == "PhotoPipeline":
        from mgt.inference.pipeline import PhotoPipeline

        return PhotoPipeline
    if name in __all__:
        from mgt.inference import api

        return getattr(api, name)
    raise AttributeError(f"module 'mgt' has no attribute {name!r}")
