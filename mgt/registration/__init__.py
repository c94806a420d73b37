"""`mgt register`: fit the template topology to a clothed scan (clean, body fit, non-rigid registration, report).

Modules: ``clean`` (read a scan, keep the person, metres, +Z up), ``views`` (facing and up sign from renders
through the built-in detector, and a keypoint fit of the best view), ``body_fit`` (pose + phenotype by robust
two-way point-to-surface distances), ``nonrigid`` (Laplacian / ARAP-regularized offsets, coarse to fine),
``report`` (distances both ways, the scan not reached, stretched faces, verdict), ``pipeline`` (``register``: the
whole chain) and ``export`` (the registered-data layout). Layer: beside ``mgt.evaluation`` and ``mgt.app``, above
``mgt.inference``; below ``mgt.cli``.

Public names (loaded on first use): ``register``, ``RegisterConfig``, ``RegistrationResult``, ``ScanError``.
"""

from __future__ import annotations

_PUBLIC = ("RegisterConfig", "RegistrationResult", "ScanError", "register")


def __getattr__(name: str):
    if name in _PUBLIC:
        import importlib

        _register = importlib.import_module("mgt.registration.pipeline")

        return getattr(_register, name)
    raise AttributeError(f"module 'mgt.registration' has no attribute {name!r}")


__all__ = list(_PUBLIC)
