"""Training data: the synthetic generator (poses, phenotypes, garments, simulated body-estimator errors),
shards, the shard and registered-data loaders, previews.

May import mesh_ops, ``mgt.body``, ``mgt.render``, ``mgt.config`` and ``mgt.io``; never ``mgt.nn``,
``mgt.training``, ``mgt.inference``, ``mgt.fitting`` or ``mgt.evaluation``.
"""
