"""mgt: topology-consistent clothed-human reconstruction.

Stages, each importing only stages listed before it (import-linter contracts in pyproject.toml):
``mgt.body`` (body models, skeleton, keypoint regressors) -> ``mgt.render`` -> ``mgt.nn`` + ``mgt.model`` ->
``mgt.checkpoints`` -> ``mgt.data`` -> ``mgt.training`` | ``mgt.fitting`` -> ``mgt.inference`` ->
``mgt.evaluation`` -> ``mgt.cli``. Shared helpers: ``mgt.config`` (dataclass configs), ``mgt.io`` (atomic
writes), ``mgt.errors`` (error kinds). Pure geometry is the separate package ``mesh_ops``. Nothing outside
``mgt.cli`` imports ``mgt.training``.

``mgt.Reconstructor`` / ``mgt.Reconstruction`` (see ``mgt.inference.api``) are imported on first use, so that
``import mgt`` stays light.
"""

__all__ = ["Reconstruction", "Reconstructor"]


def __getattr__(name):
    if name in __all__:
        from mgt.inference import api

        return getattr(api, name)
    raise AttributeError(f"module 'mgt' has no attribute {name!r}")
