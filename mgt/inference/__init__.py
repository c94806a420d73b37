"""Inference: what a user runs on images and videos.

Owns the reconstruction API (``Reconstructor``), input readers (images, masks, body / camera JSON), the
normal-map refinement, vertex colours, video processing, temporal filters and mesh exports.
May import mesh_ops, ``mgt.body``, ``mgt.nn`` / ``mgt.model``, ``mgt.checkpoints``, ``mgt.render``, ``mgt.fitting``
and ``mgt.io`` / ``mgt.config``; never ``mgt.training`` (import-linter contract in pyproject.toml).
"""
