"""Inference: what a user runs on images and videos.

Owns the network stage (``api.Reconstructor``), the photo pipeline (``pipeline.PhotoPipeline``: detect -> body fit
-> network -> fit -> refine -> files), the photo front end (``photo``), the verdict (``verdict``), input readers
(body / camera JSON, per-frame cameras), vertex colours, video processing, temporal filters and mesh exports.
May import mesh_ops, ``mgt.body``, ``mgt.nn`` / ``mgt.model``, ``mgt.checkpoints``, ``mgt.render``, ``mgt.fitting``
and ``mgt.io`` / ``mgt.config``; never ``mgt.training`` (import-linter contract in pyproject.toml).
"""
