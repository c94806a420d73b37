"""mgt.data.random_bodies: seeded random body parameters for demos and benchmarks."""

import math

import torch

from mgt.data.random_bodies import random_params


def test_random_params_are_seeded_and_shaped_like_the_body(body):
    p = random_params(body, 3, seed=4, bone_sigma=0.2)
    n_p, n_b = len(body.phenotype_labels), len(body.bone_labels)
    assert p.phenotype.shape == (3, n_p) and p.phenotype.dtype == torch.float64
    assert p.bone_rotations.shape == (3, n_b, 3) and p.global_orient.shape == (3, 3)
    assert ((p.phenotype >= 0) & (p.phenotype < 1)).all()
    # the orientation is a yaw only: about the vertical (z) axis, in [-pi, pi)
    assert (p.global_orient[:, :2] == 0).all() and (p.global_orient[:, 2].abs() <= math.pi).all()
    q = random_params(body, 3, seed=4, bone_sigma=0.2)
    for name in ("phenotype", "bone_rotations", "global_orient"):
        torch.testing.assert_close(getattr(p, name), getattr(q, name), rtol=0, atol=0)
    assert not torch.equal(random_params(body, 3, seed=5).phenotype, p.phenotype)
    # bone_sigma only scales the rotations (the same draws)
    big = random_params(body, 3, seed=4, bone_sigma=0.4)
    torch.testing.assert_close(big.bone_rotations, 2 * p.bone_rotations)
    torch.testing.assert_close(big.phenotype, p.phenotype, rtol=0, atol=0)
    body.check_params(p)
    assert body.pose(p).shape == (3, body.n_vertices, 3)
