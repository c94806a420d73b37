"""Body models behind one interface. ``get_body_model(name)`` returns a cached instance.

Backends: ``anny`` (default, open). An ``smpl`` backend (user-supplied model file) plugs in by adding an
entry to ``_BACKENDS``; callers only use the ``BodyModel`` interface.
"""

from __future__ import annotations

from mgt.body.base import BodyModel, BodyParams


def _anny() -> BodyModel:
    from mgt.body.anny_backend import AnnyBody

    return AnnyBody()


_BACKENDS = {"anny": _anny}
_CACHE: dict[str, BodyModel] = {}


def get_body_model(name: str = "anny") -> BodyModel:
    """The body model ``name`` (built once per process)."""
    if name not in _BACKENDS:
        raise ValueError(f"unknown body model {name!r}; available: {sorted(_BACKENDS)}")
    if name not in _CACHE:
        _CACHE[name] = _BACKENDS[name]()
    return _CACHE[name]


__all__ = ["BodyModel", "BodyParams", "get_body_model"]
