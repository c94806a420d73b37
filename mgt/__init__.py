"""mgt: topology-consistent clothed-human reconstruction.

``mgt.Reconstructor`` / ``mgt.Reconstruction`` (see ``mgt.inference.api``) are imported on first use, so that
``import mgt`` stays light.
"""

__all__ = ["Reconstruction", "Reconstructor"]


def __getattr__(name):
    if name in __all__:
        from mgt.inference import api

        return getattr(api, name)
    raise AttributeError(f"module 'mgt' has no attribute {name!r}")
