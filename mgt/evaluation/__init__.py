"""Evaluation: the field's metrics (P2S, Chamfer, normal error, ICP), heat maps, ``mgt evaluate`` and benchmarks.

May import mesh_ops, ``mgt.body``, ``mgt.render``, ``mgt.model``, ``mgt.checkpoints``, ``mgt.data`` (test splits)
and ``mgt.fitting``; never ``mgt.training`` (import-linter contract in pyproject.toml).
"""
