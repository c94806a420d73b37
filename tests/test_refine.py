"""Normal-map refinement: differentiable normals (vs finite differences), the optimisation, bad input."""

import numpy as np
import pytest
import torch
import trimesh

from mesh_ops.sampling import build_hierarchy
from mgt.fitting import refine as refine_module
from mgt.fitting.refine import RefineConfig, fixed_vertices, pixel_normals, read_normal_map, refine
from mgt.render.camera import Camera
from mgt.render.raycast import render


def _camera(size=64):
    return Camera.look_at(eye=(0.0, -3.0, 0.0), target=(0.0, 0.0, 0.0), fov_deg=30.0, width=size, height=size)


def test_pixel_normal_gradient_matches_finite_differences():
    rng = np.random.default_rng(0)
    m = trimesh.creation.icosphere(1)
    v = torch.from_numpy(m.vertices + 0.05 * rng.normal(size=m.vertices.shape)).requires_grad_(True)
    faces = torch.from_numpy(m.faces)
    fid = torch.from_numpy(rng.integers(0, len(m.faces), 30))
    bary = torch.from_numpy(rng.dirichlet([1, 1, 1], 30))
    R = torch.from_numpy(_camera().R)
    w = torch.from_numpy(rng.normal(size=(30, 3)))
    assert torch.autograd.gradcheck(lambda x: (pixel_normals(x, faces, fid, bary, R) * w).sum(), (v,))


def _bumpy_sphere():
    """A smooth sphere, its bumpy version's rendered normal map and camera, and the fixed (back) vertices."""
    m = trimesh.creation.icosphere(4)
    u = m.vertices
    bumpy = u * (1 + 0.03 * np.sin(6 * u[:, [0]]) * np.sin(6 * u[:, [2]]))
    cam = _camera(96)
    shot = render(bumpy, m.faces, cam, supersample=1)
    return m, u, bumpy, cam, shot, u[:, 1] > 0.3  # the back: not visible anyway, kept fixed


def test_refinement_recovers_detail_from_the_true_normal_map():
    """A bumpy sphere smoothed flat: refining against the bumpy sphere's normal map brings the normals back."""
    m, u, bumpy, cam, shot, fixed = _bumpy_sphere()
    out, info = refine(u.copy(), m.faces, cam, shot.normal, shot.mask, fixed, RefineConfig(iterations=30))
    assert info["after"]["normal"] < 0.5 * info["before"]["normal"]
    assert np.array_equal(out[fixed], u[fixed])
    assert out.shape == u.shape and np.isfinite(out).all()
    dist = lambda x: np.abs(np.linalg.norm(x, axis=1) - np.linalg.norm(bumpy, axis=1))[~fixed].mean()  # noqa: E731
    assert dist(out) < dist(u)  # closer to the true surface, not only in the normal map


def test_given_map_settings_recover_more_detail_from_a_sharp_map():
    """``for_given_map`` (weaker priors) gets closer to a sharp, correct normal map than the defaults."""
    m, u, _, cam, shot, fixed = _bumpy_sphere()
    given = RefineConfig.for_given_map(iterations=20)
    assert given.smooth_weight < RefineConfig().smooth_weight and given.position_weight < RefineConfig().position_weight
    assert given.iterations == 20 and RefineConfig.for_given_map(smooth_weight=3.0).smooth_weight == 3.0
    _, default = refine(u.copy(), m.faces, cam, shot.normal, shot.mask, fixed, RefineConfig(iterations=20))
    up = refine_module.refine_upsamplers(build_hierarchy(u, m.faces), given.levels)  # its coarse levels
    _, sharp = refine(u.copy(), m.faces, cam, shot.normal, shot.mask, fixed, given, up=up)
    assert sharp["after"]["normal"] < default["after"]["normal"]
    assert sharp["smooth_weight"] == given.smooth_weight and default["smooth_weight"] == RefineConfig().smooth_weight


def test_coarse_levels_reach_a_lower_energy_on_a_low_frequency_change():
    """A sphere refined toward an ellipsoid's normal map: with the hierarchy's coarse displacement fields as
    unknowns too (``levels``), 10 L-BFGS iterations get further down the same energy than per-vertex unknowns."""
    m = trimesh.creation.icosphere(4)
    u = m.vertices
    cam = _camera(96)
    shot = render(u * np.array([1.25, 1.0, 0.85]), m.faces, cam, supersample=1)
    h = build_hierarchy(u, m.faces)
    runs = {}
    for levels in ((), (2, 1)):
        cfg = RefineConfig.for_given_map(iterations=10, levels=levels)
        up = refine_module.refine_upsamplers(h, levels)
        out, info = refine(u.copy(), m.faces, cam, shot.normal, shot.mask, None, cfg, up=up)
        assert np.isfinite(out).all()
        runs[levels] = (info["before"]["total"], info["after"]["total"])
    assert runs[(2, 1)][0] == pytest.approx(runs[()][0])  # the same energy at the start
    runs = {k: after for k, (_, after) in runs.items()}
    assert runs[(2, 1)] < 0.9 * runs[()]
    same, _ = refine(u.copy(), m.faces, cam, shot.normal, shot.mask, None,
                     RefineConfig(iterations=0, levels=(2, 1)), up=refine_module.refine_upsamplers(h, (2, 1)))
    assert np.array_equal(same, u)
    with pytest.raises(ValueError, match="interpolations for levels"):
        refine(u.copy(), m.faces, cam, shot.normal, shot.mask, None, RefineConfig(levels=(2,)))
    with pytest.raises(ValueError, match="levels"):
        RefineConfig(levels=(0,))
    with pytest.raises(ValueError, match="along_normals"):
        RefineConfig(levels=(2,), along_normals=True)


def test_fixed_groups_and_bad_inputs(body):
    face, hand = fixed_vertices(body, ("face",)), fixed_vertices(body, ("hand",))
    assert 0 < face.sum() < body.regions()["head"].sum() and hand.sum() == body.regions()["hand"].sum()
    with pytest.raises(ValueError, match="unknown vertex group"):
        fixed_vertices(body, ("tail",))
    m = trimesh.creation.icosphere(1)
    with pytest.raises(ValueError, match="normal map of shape"):
        refine(m.vertices, m.faces, _camera(), np.zeros((10, 10, 3)))
    with pytest.raises(ValueError, match="NaN"):
        read_normal_map(np.full((4, 4, 3), np.nan), (4, 4))
    with pytest.raises(ValueError):
        RefineConfig(smooth_weight=-1)


def test_normal_map_png_round_trip(tmp_path):
    import cv2

    n = np.zeros((8, 8, 3))
    n[2:6, 2:6] = [0.0, 0.6, -0.8]
    img = np.where(np.linalg.norm(n, axis=2, keepdims=True) > 0, (n + 1) / 2 * 255 + 0.5, 0).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "n.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    back = read_normal_map(tmp_path / "n.png", (8, 8))
    np.testing.assert_allclose(back[3, 3], [0.0, 0.6, -0.8], atol=0.01)
    assert (back[0, 0] == 0).all()
