"""Random bodies for demos and benchmarks: seeded phenotypes, per-bone rotations and a yaw of any body model.

This module's one job is ``random_params``: a reproducible batch of ``BodyParams`` drawn with a torch generator
(uniform phenotypes, Gaussian per-bone rotations, uniform yaw), the poses ``mgt demo`` and the benchmarks in
``scripts/`` use. It is not the training data's pose sampler (``mgt.data.poses``), which samples plausible poses.
torch is imported on the first call, so that importing this module (as the ``mgt`` command-line parser does)
stays light.
"""

from __future__ import annotations

import math


def random_params(body, count: int, seed: int, bone_sigma: float = 0.3):
    """Random phenotypes, per-bone rotations and a random yaw, reproducible from ``seed``.

    Args:
        body: a ``BodyModel`` (e.g. ``get_body_model("anny")``) with P phenotype labels and J bones.
        count: batch size B.
        seed: seed of the torch generator (the only source of randomness).
        bone_sigma: per-axis standard deviation (radians) of the axis-angle bone rotations.
    Returns:
        ``BodyParams`` of batch B (``body.default_params(B)``, float64) with ``phenotype`` (B, P) uniform in
        [0, 1), ``bone_rotations`` (B, J, 3) normal with std ``bone_sigma`` and ``global_orient`` (B, 3) a
        rotation about the vertical (z) axis by a yaw uniform in [-pi, pi); the other fields keep their defaults.
    """
    import torch

    g = torch.Generator().manual_seed(seed)
    p = body.default_params(count)
    p.phenotype = torch.rand(count, len(body.phenotype_labels), generator=g, dtype=torch.float64)
    p.bone_rotations = bone_sigma * torch.randn(count, len(body.bone_labels), 3, generator=g, dtype=torch.float64)
    yaw = (2 * torch.rand(count, generator=g, dtype=torch.float64) - 1) * math.pi
    p.global_orient = torch.stack([torch.zeros_like(yaw), torch.zeros_like(yaw), yaw], dim=1)
    return p
