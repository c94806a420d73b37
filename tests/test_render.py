"""CPU renderer: camera model, ray casting (mask / normals / depth / ids), SH lighting, materials."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import trimesh
from shapes import fillpoly_silhouette

from mgt.body.labels import SURFACE_LABELS
from mgt.render.camera import Camera, centered_K, focal_from_fov, framing_distance, sample_camera
from mgt.render.lighting import constant_sh, directional_sh, random_sh, sh_irradiance
from mgt.render.materials import random_background, surface_albedo
from mgt.render.raycast import rasterize_ids, render


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _labels(body):
    V = body.template_vertices
    reg = body.regions()
    lab = np.zeros(len(V), np.int64)
    lab[reg["torso"] | reg["upper_arm"] | reg["pelvis"]] = SURFACE_LABELS["top"]
    lab[reg["upper_leg"] | reg["lower_leg"]] = SURFACE_LABELS["trousers"]
    lab[reg["foot"]] = SURFACE_LABELS["shoes"]
    lab[reg["head"] & (V[:, 2] > V[:, 2].max() - 0.08)] = SURFACE_LABELS["hair"]
    return lab


def _front_camera(size=256):
    return Camera.look_at([0.0, -4.5, 0.0], [0.0, 0.0, -0.05], fov_deg=30.0, width=size, height=size)


# ---------------------------------------------------------------------------- camera


def test_project_hand_computed():
    K = np.array([[100.0, 2.0, 32.0], [0.0, 120.0, 24.0], [0.0, 0.0, 1.0]])
    R = _rot_z(math.pi / 2)  # x_cam = (-y_w, x_w, z_w)
    t = np.array([0.1, -0.2, 3.0])
    cam = Camera(K, R, t, 64, 48)
    pts = np.array([[0.0, 0.0, 0.0], [0.5, 0.25, 1.0], [-1.0, 2.0, -1.0]])
    uv, depth = cam.project(pts)
    expected = []
    for x, y, z in pts:
        xc, yc, zc = -y + 0.1, x - 0.2, z + 3.0
        expected.append([100 * xc / zc + 2 * yc / zc + 32, 120 * yc / zc + 24])
    np.testing.assert_allclose(uv, expected, atol=1e-12)
    np.testing.assert_allclose(depth, pts[:, 2] + 3.0, atol=1e-12)
    np.testing.assert_allclose(cam.center, -R.T @ t, atol=1e-12)
    np.testing.assert_allclose(cam.to_camera(cam.center), 0.0, atol=1e-12)


def test_camera_dict_round_trip():
    cam = Camera.look_at([1.0, -3.0, 0.5], [0.0, 0.1, 0.0], focal_px=300.0, width=320, height=240)
    d = json.loads(json.dumps(cam.to_dict()))
    back = Camera.from_dict(d)
    for key in ("K", "R", "t"):
        np.testing.assert_array_equal(getattr(back, key), getattr(cam, key))
    assert (back.width, back.height) == (320, 240)


@pytest.mark.parametrize("eye, target", [([0, -4, 0], [0, 0, 0]), ([2.0, 1.0, 1.5], [0.1, -0.2, 0.3]),
                                         ([-3.0, 0.5, -0.5], [0.0, 0.0, 0.2])])
def test_look_at_centres_target_and_keeps_up_up(eye, target):
    cam = Camera.look_at(eye, target, fov_deg=45.0, width=200, height=150)
    uv, z = cam.project(np.array([target]))
    np.testing.assert_allclose(uv[0], [99.5, 74.5], atol=1e-9)
    assert z[0] == pytest.approx(np.linalg.norm(np.subtract(target, eye)))
    above = cam.project(np.array([target]) + [0.0, 0.0, 0.1])[0][0]
    assert above[1] < 74.5 and abs(above[0] - 99.5) < 1e-6  # world Z up is up in the image, no roll
    assert cam.fov_deg[0] == pytest.approx(45.0)
    # looking along +Y with Z up, world +X is on the right
    cam2 = Camera.look_at([0, -4, 0], [0, 0, 0], focal_px=100.0, width=64, height=64)
    assert cam2.project(np.array([[0.5, 0.0, 0.0]]))[0][0, 0] > 31.5


@pytest.mark.parametrize("s", [1, 2, 3])
def test_rays_project_back_to_pixel_centres(s):
    K = np.array([[90.0, 1.5, 20.0], [0.0, 80.0, 14.0], [0.0, 0.0, 1.0]])
    R = trimesh.transformations.random_rotation_matrix(np.random.default_rng(3).random(3))[:3, :3]
    cam = Camera(K, R, [0.3, -0.1, 2.0], 40, 30)
    o, d = cam.rays(supersample=s)
    assert o.shape == d.shape == (30 * s, 40 * s, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0)
    np.testing.assert_allclose(o, np.broadcast_to(cam.center, o.shape))
    uv, depth = cam.project((o + 1.7 * d).reshape(-1, 3))
    assert (depth > 0).all()
    jj, ii = np.meshgrid(np.arange(40 * s), np.arange(30 * s))
    expected = np.stack([(jj + 0.5) / s - 0.5, (ii + 0.5) / s - 0.5], -1).reshape(-1, 2)
    np.testing.assert_allclose(uv, expected, atol=1e-9)


def test_mesh_hits_project_back_to_pixel_centres(body):
    V, F = body.template_vertices, body.faces
    cam = sample_camera(np.random.default_rng(7), V, 96, 128)
    face_id, bary, depth = rasterize_ids(V, F, cam)
    hit = face_id >= 0
    assert hit.sum() > 500
    ii, jj = np.nonzero(hit)
    p = np.einsum("kc,kcd->kd", bary[hit].astype(np.float64), V[F[face_id[hit]]])
    uv, z = cam.project(p)
    np.testing.assert_allclose(uv, np.stack([jj, ii], 1), atol=2e-3)  # bary is stored as float32
    np.testing.assert_allclose(z, depth[hit], rtol=1e-5)
    assert (depth[~hit] == 0).all() and (bary[~hit] == 0).all()


def test_sample_camera_frames_the_body(body):
    V = body.template_vertices
    for seed in range(8):
        cam = sample_camera(np.random.default_rng(seed), V, 256, 192)
        uv, z = cam.project(V)
        assert (z > 0).all()
        assert (uv >= -0.5).all() and (uv[:, 0] <= 255.5).all() and (uv[:, 1] <= 191.5).all()
        fill = max((uv[:, 0].max() - uv[:, 0].min()) / 256, (uv[:, 1].max() - uv[:, 1].min()) / 192)
        assert 0.74 <= fill <= 0.92, fill  # 10-20 % margin (perspective makes it approximate)
        assert 23.0 <= cam.fov_deg[0] <= 55.0
        head, feet = uv[V[:, 2].argmax()], uv[V[:, 2].argmin()]
        assert head[1] < feet[1]  # Z up is up in the image
        mid = 0.5 * (uv.min(0) + uv.max(0))
        assert abs(mid[0] - 127.5) < 0.15 * 256 and abs(mid[1] - 95.5) < 0.15 * 192
    a = sample_camera(np.random.default_rng(1), V, 64, 64, azimuth=0.0)
    b = sample_camera(np.random.default_rng(1), V, 64, 64, azimuth=0.0)
    np.testing.assert_array_equal(a.R, b.R)
    assert a.center[1] < -1.0  # azimuth 0: the camera is on the -Y side
    mid = 0.5 * (V.min(0) + V.max(0))
    for el in (-15.0, 25.0):
        c = sample_camera(np.random.default_rng(2), V, 64, 64, azimuth=1.0, elevation_deg=(el, el), offset=0.0)
        rel = c.center - mid
        assert math.degrees(math.atan2(rel[2], math.hypot(rel[0], rel[1]))) == pytest.approx(el, abs=0.5)
        assert math.atan2(rel[0], -rel[1]) == pytest.approx(1.0, abs=1e-6)  # camera at (sin az, -cos az)
    with pytest.raises(ValueError, match="target_points"):
        sample_camera(np.random.default_rng(0), V[:, :2], 64, 64)
    with pytest.raises(ValueError, match="width"):
        sample_camera(np.random.default_rng(0), V, 0, 64)


def test_camera_input_checks():
    K = np.diag([100.0, 100.0, 1.0])
    with pytest.raises(ValueError, match="K"):
        Camera(K[:2], np.eye(3), np.zeros(3), 10, 10)
    with pytest.raises(ValueError, match="R"):
        Camera(K, np.eye(3) * 2, np.zeros(3), 10, 10)
    with pytest.raises(ValueError, match="t"):
        Camera(K, np.eye(3), [0, np.nan, 0], 10, 10)
    with pytest.raises(ValueError, match="height"):
        Camera(K, np.eye(3), np.zeros(3), 10, -1)
    with pytest.raises(ValueError, match="points"):
        Camera(K, np.eye(3), np.zeros(3), 10, 10).project(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="up"):
        Camera.look_at([0, 0, 5], [0, 0, 0], width=10, height=10)
    with pytest.raises(ValueError, match="focal_px/fov_deg"):
        Camera.look_at([0, -5, 0], [0, 0, 0], focal_px=10.0, fov_deg=30.0, width=10, height=10)
    with pytest.raises(ValueError, match="width"):
        Camera.look_at([0, -5, 0], [0, 0, 0])


# ---------------------------------------------------------------------------- ray casting


@pytest.fixture(scope="module")
def sphere_shot():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    dist, size = 4.0, 201
    cam = Camera.look_at([0.0, -dist, 0.0], [0.0, 0.0, 0.0], fov_deg=40.0, width=size, height=size)
    return mesh, cam, dist, render(mesh.vertices, mesh.faces, cam, supersample=2)


def test_sphere_mask_area(sphere_shot):
    _, cam, dist, out = sphere_shot
    r_px = cam.K[0, 0] / math.sqrt(dist**2 - 1.0)  # tangent cone of a unit sphere at distance d
    assert out.mask.sum() == pytest.approx(math.pi * r_px**2, rel=0.02)


def test_sphere_centre_normal_and_depth(sphere_shot):
    _, cam, dist, out = sphere_shot
    c = cam.width // 2
    assert out.mask[c, c]
    np.testing.assert_allclose(out.normal[c, c], [0.0, 0.0, -1.0], atol=2e-3)  # towards the camera
    assert out.depth[c, c] == pytest.approx(dist - 1.0, abs=2e-3)  # faces lie slightly inside the sphere
    m = out.mask
    np.testing.assert_allclose(np.linalg.norm(out.normal[m], axis=1), 1.0, atol=1e-5)
    assert (out.normal[~m] == 0).all() and (out.depth[~m] == 0).all() and (out.face_id[~m] == -1).all()
    assert (out.normal[m][:, 2] < 0.05).all()  # the visible hemisphere faces the camera
    # depth of every hit: on the ray, on the (inscribed) sphere
    ii, jj = np.nonzero(m)
    d = cam.directions_for_uv(np.stack([jj, ii], 1).astype(np.float64))
    p = cam.center + d * (out.depth[m] / (d @ cam.R[2]))[:, None]
    r = np.linalg.norm(p, axis=1)
    assert (r <= 1.0 + 1e-5).all() and (r > 0.995).all()


def test_back_faces_get_normals_towards_the_camera():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    cam = Camera.look_at([0.0, -4.0, 0.0], [0.0, 0.0, 0.0], fov_deg=40.0, width=64, height=64)
    out = render(mesh.vertices, mesh.faces[:, ::-1], cam, supersample=1)  # inward-facing winding
    assert (out.normal[out.mask][:, 2] < 0.05).all()


def test_mask_iou_againstfillpoly_silhouette(body):
    """Acceptance test of the data pipeline: IoU >= 0.98 with an independent cv2.fillPoly silhouette, 256x256."""
    V, F = body.template_vertices, body.faces
    cams = [_front_camera(256), sample_camera(np.random.default_rng(11), V, 256, 256)]
    for cam in cams:
        mask = render(V, F, cam, supersample=1).mask
        ref = fillpoly_silhouette(cam, V, F, factor=15)
        iou = (mask & ref).sum() / (mask | ref).sum()
        assert iou >= 0.98, iou
        assert (mask & ~ref).sum() <= 3  # the remaining gap is fillPoly's inclusive rule, not missed rays


def test_render_outputs_consistent(body):
    V, F = body.template_vertices, body.faces
    rng = np.random.default_rng(3)
    cam = sample_camera(rng, V, 128, 96)
    bg = random_background(rng, 96, 128)
    out = render(V, F, cam, surface_albedo(V, _labels(body), rng), random_sh(rng), bg, supersample=2)
    assert out.rgb.shape == (96, 128, 3) and out.rgb.dtype == np.uint8
    assert out.mask.dtype == bool and out.normal.dtype == np.float32 and out.depth.dtype == np.float32
    assert out.face_id.dtype == np.int32 and out.bary.dtype == np.float32
    fid, bary, depth = rasterize_ids(V, F, cam)
    np.testing.assert_array_equal(fid, out.face_id)
    np.testing.assert_array_equal(bary, out.bary)
    np.testing.assert_array_equal(depth, out.depth)
    # pixels whose 3x3 neighbourhood misses the body show the background exactly
    far = cv2.dilate(out.mask.astype(np.uint8), np.ones((3, 3), np.uint8)) == 0
    np.testing.assert_array_equal(out.rgb[far], np.round(bg[far] * 255).astype(np.uint8))
    m = out.mask
    np.testing.assert_allclose(out.bary[m].sum(1), 1.0, atol=1e-6)
    assert (out.bary[m] >= 0).all()


def test_camera_among_the_vertices(body):
    """Vertices behind the camera: no cropping to their projection, hits still correct."""
    V, F = body.template_vertices, body.faces
    cam = Camera.look_at([0.25, -0.05, 0.0], [2.0, -0.05, 0.0], fov_deg=90.0, width=48, height=48)
    assert (cam.project(V)[1] < 0).any()
    out = render(V, F, cam, supersample=2)
    fid, bary, depth = rasterize_ids(V, F, cam)
    np.testing.assert_array_equal(fid, out.face_id)
    assert out.mask.any() and (out.depth[out.mask] > 0).all()
    p = np.einsum("kc,kcd->kd", bary[fid >= 0].astype(np.float64), V[F[fid[fid >= 0]]])
    assert (cam.to_camera(p)[:, 2] > 0).all()


def test_supersampling_only_changes_rgb(body):
    V, F = body.template_vertices, body.faces
    cam = _front_camera(64)
    a, b = render(V, F, cam, supersample=1), render(V, F, cam, supersample=3)
    for key in ("mask", "normal", "depth", "face_id", "bary"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    edge = cv2.dilate(a.mask.astype(np.uint8), np.ones((3, 3))) != cv2.erode(a.mask.astype(np.uint8), np.ones((3, 3)))
    grey = (b.rgb[edge] > 0) & (b.rgb[edge] < a.rgb[a.mask].max())
    assert grey.any()  # anti-aliased silhouette


def test_lighting_direction_in_world():
    """A light from world +Z brightens the top of the sphere (row 0 side of the image)."""
    mesh = trimesh.creation.icosphere(subdivisions=3)
    cam = Camera.look_at([0.0, -4.0, 0.0], [0.0, 0.0, 0.0], fov_deg=40.0, width=64, height=64)
    sh = constant_sh(0.1) + directional_sh([0.0, 0.0, 1.0], 1.0)
    out = render(mesh.vertices, mesh.faces, cam, sh=sh, supersample=1)
    lum = out.rgb.astype(float).mean(-1)
    rows = np.nonzero(out.mask.any(1))[0]
    top, bottom = lum[rows[2]][out.mask[rows[2]]].mean(), lum[rows[-3]][out.mask[rows[-3]]].mean()
    assert top > bottom + 40


def test_render_input_checks(body):
    V, F = body.template_vertices, body.faces
    cam = _front_camera(32)
    bad_v = V.copy()
    bad_v[5, 1] = np.nan
    cases = [
        (dict(vertices=V[:, :2]), "vertices"),
        (dict(vertices=bad_v), "vertices"),
        (dict(faces=F[:, :2]), "faces"),
        (dict(faces=np.where(F == 0, len(V), F)), "faces"),
        (dict(faces=-F), "faces"),
        (dict(faces=F.astype(np.float64)), "faces"),
        (dict(vertex_colors=np.zeros((3, 3))), "vertex_colors"),
        (dict(vertex_colors=np.full((len(V), 3), 2.0)), "vertex_colors"),
        (dict(sh=np.zeros((4, 3))), "sh"),
        (dict(background=np.zeros((31, 32, 3))), "background"),
        (dict(supersample=0), "supersample"),
        (dict(camera="cam"), "camera"),
    ]
    for kw, name in cases:
        args = dict(vertices=V, faces=F, camera=cam) | kw
        with pytest.raises(ValueError, match=name):
            render(**args)
    with pytest.raises(ValueError, match="faces"):
        rasterize_ids(V, F + len(V), cam)


def test_determinism(body):
    V, F = body.template_vertices, body.faces

    def shot(seed):
        rng = np.random.default_rng(seed)
        cam = sample_camera(rng, V, 64, 64)
        return render(V, F, cam, surface_albedo(V, _labels(body), rng), random_sh(rng),
                      random_background(rng, 64, 64), supersample=2).rgb

    np.testing.assert_array_equal(shot(5), shot(5))
    assert not np.array_equal(shot(5), shot(6))


# ---------------------------------------------------------------------------- lighting and materials


def test_constant_sh_gives_constant_irradiance():
    n = np.random.default_rng(0).normal(size=(500, 3))
    sh = np.zeros((9, 3))
    sh[0] = [1.0, 0.5, 2.0]
    E = sh_irradiance(n, sh)
    np.testing.assert_allclose(E, np.broadcast_to(0.886227 * sh[0], E.shape), rtol=1e-6)
    np.testing.assert_allclose(sh_irradiance(n, constant_sh(0.7)) / math.pi, 0.7, atol=1e-5)


def test_sh_irradiance_matches_rh_closed_form():
    from mgt.render.lighting import C1, C2, C3, C4, C5

    rng = np.random.default_rng(5)
    L = rng.normal(size=(9, 3))
    n = rng.normal(size=(300, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    x, y, z = n[:, :1], n[:, 1:2], n[:, 2:]
    E = (C1 * L[8] * (x * x - y * y) + C3 * L[6] * z * z + C4 * L[0] - C5 * L[6]
         + 2 * C1 * (L[4] * x * y + L[7] * x * z + L[5] * y * z) + 2 * C2 * (L[3] * x + L[1] * y + L[2] * z))
    np.testing.assert_allclose(sh_irradiance(n, L), E, atol=2e-5)  # the constants have 6 digits


def test_directional_sh_approximates_clamped_cosine():
    d = np.array([0.3, -0.5, 0.8])
    d /= np.linalg.norm(d)
    n = np.random.default_rng(1).normal(size=(2000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    shade = sh_irradiance(n, directional_sh(d, 1.0))[:, 0] / math.pi
    np.testing.assert_allclose(shade, np.maximum(n @ d, 0.0), atol=0.1)  # order-2 SH: ~0.1 ringing
    with pytest.raises(ValueError, match="sh"):
        sh_irradiance(n, np.zeros((9,)))
    with pytest.raises(ValueError, match="normals"):
        sh_irradiance(n[:, :2], constant_sh())


def test_random_sh_brightness():
    n = np.random.default_rng(2).normal(size=(4000, 3))
    means = []
    for seed in range(30):
        sh = random_sh(np.random.default_rng(seed))
        assert sh.shape == (9, 3) and np.isfinite(sh).all()
        shade = sh_irradiance(n, sh) / math.pi
        assert shade.min() > 0.2 and shade.max() < 3.0
        means.append(shade.mean())
    assert 0.8 < np.mean(means) < 1.25  # albedo 0.5 -> about mid-grey
    np.testing.assert_array_equal(random_sh(np.random.default_rng(4)), random_sh(np.random.default_rng(4)))


def test_surface_albedo(body):
    V = body.template_vertices
    lab = _labels(body)
    for seed in range(6):
        a = surface_albedo(V, lab, np.random.default_rng(seed), faces=body.faces)
        assert a.shape == (len(V), 3) and a.min() >= 0.0 and a.max() <= 1.0
        skin = a[lab == 0]
        assert np.ptp(skin, axis=0).max() < 0.1  # one tone, slight variation
        assert np.ptp(a[lab == SURFACE_LABELS["shoes"]], axis=0).max() == 0.0
    np.testing.assert_array_equal(surface_albedo(V, lab, np.random.default_rng(1)),
                                  surface_albedo(V, lab, np.random.default_rng(1)))
    tones = np.array([surface_albedo(V, lab, np.random.default_rng(s))[lab == 0].mean() for s in range(40)])
    assert tones.min() < 0.4 and tones.max() > 0.7  # light to dark skin
    with pytest.raises(ValueError, match="labels"):
        surface_albedo(V, np.full(len(V), 42), np.random.default_rng(0))
    with pytest.raises(ValueError, match="canonical_vertices"):
        surface_albedo(V[:, :2], lab, np.random.default_rng(0))


def test_random_background():
    imgs = [random_background(np.random.default_rng(s), 48, 64) for s in range(12)]
    for im in imgs:
        assert im.shape == (48, 64, 3) and im.min() >= 0.0 and im.max() <= 1.0
    for i in range(len(imgs)):
        for j in range(i):
            assert np.abs(imgs[i] - imgs[j]).mean() > 1e-3
    np.testing.assert_array_equal(random_background(np.random.default_rng(3), 8, 8),
                                  random_background(np.random.default_rng(3), 8, 8))
    with pytest.raises(ValueError, match="height"):
        random_background(np.random.default_rng(0), 0, 8)


def test_intrinsics_helpers_and_framing_distance(rng):
    assert focal_from_fov(90.0, 200) == pytest.approx(100.0)
    np.testing.assert_allclose(centered_K(100.0, 200, 120), [[100, 0, 99.5], [0, 100, 59.5], [0, 0, 1]])
    cam = Camera.look_at((0.0, -3.0, 0.0), (0.0, 0.0, 0.0), fov_deg=40.0, width=64, height=48)
    np.testing.assert_allclose(cam.K, centered_K(focal_from_fov(40.0, 64), 64, 48))
    # at the framing distance every point projects inside the allowed box and one touches its edge
    rel = rng.normal(size=(50, 3))
    ax, ay = 0.3, 0.2
    d = framing_distance(rel, ax, ay)
    z = rel[:, 2] + d
    ratio = np.maximum(np.abs(rel[:, 0]) / (ax * z), np.abs(rel[:, 1]) / (ay * z))
    assert (z > 0).all() and ratio.max() == pytest.approx(1.0)
