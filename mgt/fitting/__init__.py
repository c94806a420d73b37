"""Fitting: body-model parameters from image evidence (2D keypoints, silhouettes).

Owns keypoint-file readers and the keypoint / silhouette body fit (problem, optimiser, sequences).
May import mesh_ops, ``mgt.body``, ``mgt.render`` (cameras) and ``mgt.io``; never ``mgt.training``,
``mgt.inference`` or ``mgt.evaluation``.
"""
