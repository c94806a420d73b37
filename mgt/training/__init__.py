"""Training: the only code that builds optimisers.

Owns the shared training harness (run folder, config snapshot, exact resume, signals, logging, schedule,
checkpoints, DDP) and the tasks that plug into it: MGTNet (``mgt train``) and the normal estimator
(``mgt train-normals``). May import everything below it (mesh_ops, body, nn, model, checkpoints, data);
nothing outside ``mgt.cli`` imports it.
"""
