"""Training data: the synthetic generator (poses, phenotypes, garments, simulated body-estimator errors),
shards, the shard and registered-data loaders, previews, and the builder of the fit's pose prior
(``mgt.data.pose_prior``: a Gaussian mixture fitted to the pose sampler).

May import mesh_ops, ``mgt.body``, ``mgt.render``, ``mgt.config`` and ``mgt.io``; never ``mgt.nn``,
``mgt.training``, ``mgt.inference``, ``mgt.fitting`` or ``mgt.evaluation``.
"""
