"""mgt.evaluation.metrics: sampling, P2S / Chamfer (cross-checked with MeshLab), ICP, normal error, heatmaps."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from mgt.evaluation import metrics as M


@pytest.fixture(scope="module")
def tmpl(body):
    return np.asarray(body.template_vertices, dtype=np.float64), np.asarray(body.faces, dtype=np.int64)


@pytest.fixture(scope="module")
def sphere():
    s = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    return np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)


def _perturbed(V, F, seed=3):
    """Smooth displacement of a few mm along the normals plus 1 mm noise."""
    n = trimesh.Trimesh(V, F, process=False).vertex_normals
    disp = 0.004 * (np.sin(25 * V[:, 0]) + np.cos(20 * V[:, 2]) + np.sin(30 * V[:, 1])) + 0.003
    return V + n * disp[:, None] + np.random.default_rng(seed).normal(0.0, 0.001, V.shape)


def _rigid(V, angle_deg, axis, shift):
    """(V - c) R^T + c + shift with R a rotation of ``angle_deg`` about ``axis`` through the vertex centroid c."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    R = Rotation.from_rotvec(np.radians(angle_deg) * axis).as_matrix()
    c = V.mean(0)
    return (V - c) @ R.T + c + np.asarray(shift, float), R, c


# ---------------------------------------------------------------------------- sampling and distances


def test_sample_surface_deterministic_on_surface(tmpl):
    V, F = tmpl
    a = M.sample_surface(V, F, 2000, seed=5)
    b = M.sample_surface(V, F, 2000, seed=5)
    c = M.sample_surface(V, F, 2000, seed=6)
    assert a.shape == (2000, 3) and a.dtype == np.float64
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert M.point_to_surface(a, V, F).max() < 1e-9
    pts, fi = M.sample_surface(V, F, 10, seed=5, return_faces=True)
    np.testing.assert_array_equal(pts, M.sample_surface(V, F, 10, seed=5))
    assert fi.shape == (10,) and fi.min() >= 0 and fi.max() < len(F)


def test_sample_surface_area_weighted_and_uniform():
    # two triangles of areas 1/2 and 3/2 (disjoint), plus a degenerate one that must never be drawn
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 0, 0], [8, 0, 0], [5, 1, 0], [9, 9, 9]], float)
    F = np.array([[0, 1, 2], [6, 6, 6], [3, 4, 5]])
    pts, fi = M.sample_surface(V, F, 40000, seed=0, return_faces=True)
    assert not (fi == 1).any()
    assert abs((fi == 0).mean() - 0.25) < 0.01
    # uniform in the triangle: the mean is the centroid
    np.testing.assert_allclose(pts[fi == 2].mean(0), V[[3, 4, 5]].mean(0), atol=0.02)
    assert (pts[fi == 0, :2].sum(1) <= 1.0 + 1e-12).all()


def test_point_to_surface_plane():
    V = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    P = np.array([[0.2, 0.3, 0.5], [0.0, 0.0, -2.0], [3.0, 0.0, 0.0]])
    np.testing.assert_allclose(M.point_to_surface(P, V, F), [0.5, 2.0, 2.0], atol=1e-12)


def test_p2s_self_is_zero(tmpl):
    V, F = tmpl
    assert M.p2s(V, V, F) < 1e-9
    assert M.chamfer(V, V, F) < 1e-9


def test_sphere_radius(sphere):
    V, F = sphere
    p = M.p2s(1.01 * V, V, F, count=20000)
    c = M.chamfer(1.01 * V, V, F, count=20000)
    # faceted spheres: the facets of the scaled copy are parallel, at 0.01 x (facet-plane distance ~0.998)
    assert p == pytest.approx(0.01, rel=0.01)
    assert c == pytest.approx(0.01, rel=0.01)
    # separate faces arguments give the same numbers
    assert M.p2s(1.01 * V, V, pred_faces=F, gt_faces=F, count=20000) == p
    # both directions at once: the first is p2s, their mean chamfer
    g2p, p2g = M.surface_distances(1.01 * V, V, F, count=20000)
    assert g2p == p and 0.5 * (g2p + p2g) == pytest.approx(c, rel=1e-12)
    assert p2g == pytest.approx(0.01, rel=0.01)


def test_pymeshlab_hausdorff_agreement(tmpl):
    """P2S and Chamfer agree with MeshLab's Hausdorff filter (face sampling) on the body vs a perturbed copy."""
    pymeshlab = pytest.importorskip("pymeshlab")
    V, F = tmpl
    P = _perturbed(V, F)
    n = 50000
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))  # id 0: GT
    ms.add_mesh(pymeshlab.Mesh(P, F))  # id 1: prediction
    kw = dict(samplevert=False, sampleface=True, samplenum=n, maxdist=pymeshlab.PercentageValue(100))
    gt_to_pred = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, **kw)
    pred_to_gt = ms.get_hausdorff_distance(sampledmesh=1, targetmesh=0, **kw)
    assert gt_to_pred["n_samples"] == n
    ours_p2s = M.p2s(P, V, F, count=n)
    ours_ch = M.chamfer(P, V, F, count=n)
    ref_ch = 0.5 * (gt_to_pred["mean"] + pred_to_gt["mean"])
    assert 0.002 < ours_p2s < 0.01
    assert ours_p2s == pytest.approx(gt_to_pred["mean"], rel=0.02)
    assert ours_ch == pytest.approx(ref_ch, rel=0.02)
    d = M.point_to_surface(M.sample_surface(V, F, n, 0), P, F)
    assert np.sqrt(np.mean(d**2)) == pytest.approx(gt_to_pred["RMS"], rel=0.02)


# ---------------------------------------------------------------------------- ICP


@pytest.mark.parametrize("init", ["identity", "centroid"])
def test_translated_copy_icp(tmpl, init):
    V, F = tmpl
    shift = np.array([0.03, -0.02, 0.05])
    assert M.p2s(V + shift, V, F) > 0.01
    aligned, R, t, info = M.icp_align(V + shift, V, F, init=init, return_info=True)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-5)
    np.testing.assert_allclose(t, -shift, atol=1e-5)
    assert np.abs(aligned - V).max() < 1e-5
    assert M.p2s(aligned, V, F) < 1e-5
    assert info["converged"] and info["rmse"] < 1e-5 < info["rmse_initial"]


def test_icp_plain_point_to_point_decreases(tmpl):
    V, F = tmpl
    P, _, _ = _rigid(V, 3.0, [0, 0, 1], [0.01, 0.0, 0.02])
    _, _, _, info = M.icp_align(P, V, F, accelerate=False, return_info=True, count=2000)
    assert info["rmse"] < 0.05 * info["rmse_initial"]


def test_icp_recovers_rotation_translation(tmpl):
    V, F = tmpl
    P, Rk, c = _rigid(V, 5.0, [0.3, 0.2, 1.0], [0.02, 0.01, -0.03])
    aligned, R, t = M.icp_align(P, V, F)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R @ Rk, np.eye(3), atol=1e-5)  # R undoes the rotation
    np.testing.assert_allclose(aligned, V, atol=1e-5)
    assert M.p2s(aligned, V, F) < 1e-5


def test_icp_matches_trimesh(tmpl):
    """trimesh's point-to-point ICP (KD-tree on dense GT samples, no rtree here) finds the same transform."""
    V, F = tmpl
    P, _, _ = _rigid(V, 4.0, [0.1, 1.0, 0.4], [-0.01, 0.02, 0.01])
    _, R, t = M.icp_align(P, V, F)
    src = M.sample_surface(P, F, 3000, seed=1)
    dense = M.sample_surface(V, F, 200000, seed=2)
    matrix, _, _ = trimesh.registration.icp(src, dense, max_iterations=60, threshold=1e-9, reflection=False,
                                            scale=False)
    np.testing.assert_allclose(matrix[:3, :3], R, atol=2e-3)
    np.testing.assert_allclose(matrix[:3, 3], t, atol=2e-3)


# ---------------------------------------------------------------------------- normal maps and evaluate_mesh


def test_normal_error_self_is_zero(tmpl):
    V, F = tmpl
    ne = M.normal_error(V, V, F)
    assert ne["normal_deg"] == 0.0 and ne["normal_l2"] == 0.0 and ne["mask_iou"] == 1.0
    assert len(ne["per_view"]) == 4 and ne["pixels"] > 4 * 2000


def test_normal_error_framing(tmpl):
    V, F = tmpl
    ne = M.normal_error(V, V, F, views=(0,), size=128, return_maps=True)
    mask = ne["maps"][0]["gt_mask"]
    rows = np.nonzero(mask.any(1))[0]
    assert 0.8 * 128 <= rows[-1] - rows[0] + 1 <= 0.9 * 128  # the body fills ~85 % of the image height
    cams = M.orbit_cameras(V, (0, 90))
    np.testing.assert_allclose(cams[0].R[2], [0, 1, 0], atol=1e-12)  # azimuth 0: looking along +Y
    np.testing.assert_allclose(cams[1].R[2], [-1, 0, 0], atol=1e-12)  # azimuth 90: on the +X side


def test_normal_error_bumpy_sphere(sphere):
    V, F = sphere
    r = np.linalg.norm(V, axis=1, keepdims=True)
    bumpy = V * (1.0 + 0.03 * np.sin(6 * np.arctan2(V[:, 1], V[:, 0]))[:, None] * np.cos(4 * np.arccos(V[:, 2:] / r)))
    ne = M.normal_error(bumpy, V, F, size=128)
    assert ne["normal_deg"] > 3.0 and 0.0 < ne["normal_l2"] < 2.0
    assert 0.85 < ne["mask_iou"] < 1.0
    pooled = sum(pv["normal_l2"] * pv["pixels"] for pv in ne["per_view"]) / ne["pixels"]
    assert ne["normal_l2"] == pytest.approx(pooled, rel=1e-9)  # pooled over the pixels of all views


def test_evaluate_mesh(tmpl):
    V, F = tmpl
    P, _, _ = _rigid(V, 5.0, [0, 0, 1], [0.02, 0.01, -0.03])
    raw = M.evaluate_mesh(P, V, F, count=5000, size=128)
    al = M.evaluate_mesh(P, V, F, align=True, count=5000, size=128)
    assert set(raw) == {"p2s_cm", "s2p_cm", "chamfer_cm", "normal_deg", "normal_l2", "mask_iou", "face_deg"}
    assert raw["chamfer_cm"] == pytest.approx(0.5 * (raw["p2s_cm"] + raw["s2p_cm"]), rel=1e-12)
    assert 1.0 < raw["face_deg"] <= 5.0 + 1e-9 and al["face_deg"] < 1e-3  # a 5 deg turn turns no face more
    assert raw["p2s_cm"] == pytest.approx(100 * M.p2s(P, V, F, count=5000))
    assert raw["p2s_cm"] > 1.0 and raw["normal_deg"] > 5.0 and raw["mask_iou"] < 0.9
    assert al["p2s_cm"] < 1e-3 and al["chamfer_cm"] < 1e-3 and al["normal_deg"] < 0.5 and al["mask_iou"] > 0.99
    assert al["icp_rotation_deg"] == pytest.approx(5.0, abs=1e-3)


def test_face_normal_deg_by_hand_and_properties(tmpl):
    tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    f = np.array([[0, 1, 2]])
    tilted = tri.copy()
    tilted[2] = [0, np.cos(np.radians(30)), np.sin(np.radians(30))]  # the face turned 30 deg about the x axis
    assert M.face_normal_deg(tilted, tri, f) == pytest.approx(30.0)
    assert M.face_normal_deg(tri[[0, 2, 1]], tri, f) == pytest.approx(180.0)  # flipped winding
    V, F = tmpl
    assert M.face_normal_deg(V, V, F) == 0.0
    assert M.face_normal_deg(2.0 * V + 0.3, V, F) == pytest.approx(0.0, abs=1e-6)  # scale and shift do not count
    rough = V + 0.002 * np.random.default_rng(0).normal(size=V.shape)
    rougher = V + 0.004 * np.random.default_rng(0).normal(size=V.shape)
    assert 0.0 < M.face_normal_deg(rough, V, F) < M.face_normal_deg(rougher, V, F)
    with pytest.raises(ValueError, match="not one topology"):
        M.face_normal_deg(V[:-1], V, F[F.max(1) < len(V) - 1])


# ---------------------------------------------------------------------------- visualisation


def test_per_vertex_error(tmpl, sphere):
    V, F = tmpl
    np.testing.assert_allclose(M.per_vertex_error(V, V, F), 0.0, atol=1e-12)
    S, G = sphere
    e = M.per_vertex_error(1.01 * S, S, G)
    assert e.shape == (len(S),) and e.min() >= 0.01 - 1e-12 and e.max() < 0.0101


def test_heatmap_colors():
    c = M.heatmap_colors(np.array([0.0, 0.5, 1.0, 7.0]), vmax=1.0)
    assert c.shape == (4, 3) and c.min() >= 0.0 and c.max() <= 1.0
    np.testing.assert_array_equal(c[2], c[3])  # clipped at vmax
    assert c[0, 2] > c[0, 1] and c[2, 0] > 0.8 and c[2, 1] > 0.8  # viridis: purple -> yellow
    assert len({tuple(x) for x in M.heatmap_colors(np.linspace(0, 1, 50), 1.0, cmap="turbo")}) > 40


def test_render_heatmap(tmpl):
    V, F = tmpl
    P = _perturbed(V, F)
    e = M.per_vertex_error(P, V, F)
    img = M.render_heatmap(P, F, e, vmax=0.01, size=192)
    assert img.shape == (192, 384, 3) and img.dtype == np.uint8
    body = img[:, :192][(img[:, :192] != 255).any(-1)]
    assert len(body) > 1000 and len(np.unique(body // 16, axis=0)) > 10  # many distinct colours on the body
    bar = img[30:170, 384 - 40 + 5]  # inside the colour bar strip
    assert len(np.unique(bar, axis=0)) > 20
    three = M.render_heatmap(P, F, e, vmax=0.01, views=(0, 90, 180), size=128)
    assert three.shape == (128, 384, 3)


# ---------------------------------------------------------------------------- input checks


def test_bad_inputs(tmpl):
    V, F = tmpl
    bad = V.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="pred_v"):
        M.p2s(bad, V, F)
    with pytest.raises(ValueError, match="gt_v"):
        M.chamfer(V, V[:, :2], F)
    with pytest.raises(ValueError, match="gt_v"):
        M.icp_align(V, np.where(np.arange(len(V))[:, None] == 0, np.inf, V), F)
    F_bad = F.copy()
    F_bad[0, 0] = len(V)
    with pytest.raises(ValueError, match="faces"):
        M.p2s(V, V, F_bad)
    with pytest.raises(ValueError, match="gt_faces"):
        M.p2s(V, V, pred_faces=F, gt_faces=F_bad)
    with pytest.raises(ValueError, match="faces"):
        M.p2s(V, V)  # no faces at all
    with pytest.raises(ValueError, match="faces"):
        M.sample_surface(V, F.astype(float) + 0.5, 10)
    with pytest.raises(ValueError, match="count"):
        M.sample_surface(V, F, 0)
    with pytest.raises(ValueError, match="seed"):
        M.sample_surface(V, F, 10, seed=-1)
    with pytest.raises(ValueError, match="points"):
        M.point_to_surface(np.zeros((4, 2)), V, F)
    with pytest.raises(ValueError, match="faces"):
        M.sample_surface(np.zeros((3, 3)), [[0, 1, 2]], 5)  # zero area
    with pytest.raises(ValueError, match="init"):
        M.icp_align(V, V, F, init="pca")
    with pytest.raises(ValueError, match="views"):
        M.normal_error(V, V, F, views=())
    with pytest.raises(ValueError, match="fov_deg"):
        M.normal_error(V, V, F, fov_deg=0)
    with pytest.raises(ValueError, match="errors"):
        M.render_heatmap(V, F, np.zeros(len(V) - 1), vmax=0.01)
    with pytest.raises(ValueError, match="errors"):
        M.heatmap_colors([0.1, np.nan], vmax=1.0)
    with pytest.raises(ValueError, match="vmax"):
        M.heatmap_colors([0.1], vmax=0.0)
    with pytest.raises(ValueError, match="cmap"):
        M.heatmap_colors([0.1], vmax=1.0, cmap="rainbow")
    with pytest.raises(ValueError, match="pred_v"):
        M.per_vertex_error(V[:, :2], V, F)
