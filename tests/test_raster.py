"""mgt.render.raster.face_ids: hand-computed triangles and the ray caster's answer on the body."""

from __future__ import annotations

import numpy as np
import pytest

import mgt.render.raster as raster
from mgt.render.camera import Camera, sample_camera
from mgt.render.raster import face_ids
from mgt.render.raycast import rasterize_ids


def _camera(size=8, f=10.0):
    """Looks down +z from the origin: a point (x, y, z) lands on pixel (u, v) = (f x / z + c, f y / z + c)."""
    c = (size - 1) / 2.0
    K = np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])
    return Camera(K=K, R=np.eye(3), t=np.zeros(3), width=size, height=size)


def _at(uv, z, cam):
    """World points whose projections are the pixel positions uv (k, 2) at depths z (k,)."""
    uv, z = np.asarray(uv, float), np.asarray(z, float)
    K = cam.K
    x = (uv[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1)


def test_one_triangle_covers_the_pixel_centres_inside_it():
    cam = _camera()
    # a right triangle with its hypotenuse on u + v = 6.7: the centres with u, v >= 1 and u + v <= 6
    v = _at([[0.5, 0.5], [6.2, 0.5], [0.5, 6.2]], [2.0, 2.0, 2.0], cam)
    ids = face_ids(v, np.array([[0, 1, 2]]), cam)
    rows, cols = np.mgrid[0:8, 0:8]
    want = (cols >= 1) & (rows >= 1) & (cols + rows <= 6)
    np.testing.assert_array_equal(ids >= 0, want)
    assert set(np.unique(ids)) == {-1, 0}


def test_the_nearer_face_wins_whatever_the_order():
    cam = _camera(16)
    square = [[1.5, 1.5], [13.5, 1.5], [13.5, 13.5], [1.5, 13.5]]  # centres 2..13
    near = _at(square, [2.0] * 4, cam)
    far = _at(square, [3.0] * 4, cam)
    v = np.concatenate([far, near])
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])  # far square first
    ids = face_ids(v, faces, cam)
    assert ((ids == 2) | (ids == 3)).sum() == (ids >= 0).sum() == 12 * 12
    ids_rev = face_ids(v, faces[::-1].copy(), cam)  # near square first: faces 0, 1 now
    assert ((ids_rev == 0) | (ids_rev == 1)).sum() == 12 * 12


def test_a_tilted_face_in_front_at_one_end_and_behind_at_the_other():
    """Depth is compared per pixel (perspective-correct), not per face: two crossing faces split the image."""
    cam = _camera(16)
    box = [[0.5, 0.5], [14.5, 0.5], [14.5, 14.5], [0.5, 14.5]]
    flat = _at(box, [2.0] * 4, cam)
    tilted = _at(box, [1.5, 2.5, 2.5, 1.5], cam)  # nearer on the left (u = 1), farther on the right (u = 14)
    v = np.concatenate([flat, tilted])
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    ids = face_ids(v, faces, cam)
    left, right = ids[:, 1:9], ids[:, 10:15]  # 1 / z is linear in the image: the faces cross at u = 9.25
    assert np.isin(left[1:-1], [2, 3]).all()  # the tilted face in front on the left
    assert np.isin(right[1:-1], [0, 1]).all()  # the flat one on the right


def test_degenerate_and_outside_faces_cover_nothing():
    cam = _camera()
    v = np.concatenate([_at([[1, 1], [5, 5], [3, 3]], [2.0] * 3, cam),  # collinear
                        _at([[20, 20], [30, 20], [20, 30]], [2.0] * 3, cam)])  # off the image
    ids = face_ids(v, np.array([[0, 1, 2], [3, 4, 5]]), cam)
    assert (ids == -1).all()


def test_a_vertex_behind_the_camera_falls_back_to_the_ray_caster():
    cam = _camera(16)
    v = np.concatenate([_at([[2, 2], [13, 2], [2, 13]], [2.0] * 3, cam), [[0.0, 0.0, -1.0]]])
    faces = np.array([[0, 1, 2], [0, 1, 3]])
    np.testing.assert_array_equal(face_ids(v, faces, cam), rasterize_ids(v, faces, cam)[0])
    ids, depth = face_ids(v, faces, cam, depth=True)
    np.testing.assert_array_equal(depth, rasterize_ids(v, faces, cam)[2])


def test_the_depth_of_a_tilted_quad_by_hand():
    """Two triangles of one tilted plane (its two pixel columns at depths 2.1 and 3.4 m): the z-buffer's depth at
    each covered pixel centre is where that pixel's ray meets the plane."""
    cam = _camera(16)
    corners = np.array([[1.0, 1.0], [14.0, 1.0], [1.0, 14.0], [14.0, 14.0]])
    v = _at(corners, 2.0 + 0.1 * corners[:, 0], cam)  # both edges of the quad at one depth each: a plane
    ids, depth = face_ids(v, np.array([[0, 1, 2], [1, 3, 2]]), cam, depth=True)
    rows, cols = np.nonzero(ids >= 0)
    assert len(rows) > 100 and (depth[ids < 0] == 0).all()
    n = np.cross(v[1] - v[0], v[2] - v[0])
    ray = np.stack([(cols - cam.K[0, 2]) / cam.K[0, 0], (rows - cam.K[1, 2]) / cam.K[1, 1], np.ones(len(rows))], 1)
    np.testing.assert_allclose(depth[rows, cols], (n @ v[0]) / (ray @ n), rtol=1e-5)  # ray z = 1: depth = t
    assert abs(np.linalg.det(np.stack([v[1] - v[0], v[2] - v[0], v[3] - v[0]]))) < 1e-12  # coplanar indeed


@pytest.mark.parametrize("size", [96, 256])
def test_equals_the_ray_caster_on_the_body(body, size, monkeypatch):
    V, F = body.template_vertices, body.faces
    cams = [sample_camera(np.random.default_rng(s), V, size, size) for s in (3, 4)]
    dense = face_ids(V, F, cams[0])
    for cam in cams:
        want = rasterize_ids(V, F, cam)[0]
        got = face_ids(V, F, cam)
        assert (got >= 0).sum() > 500
        assert ((got >= 0) != (want >= 0)).sum() <= 2  # pixel centres on an outline edge may go either way
        both = (got >= 0) & (want >= 0)
        assert (got[both] == want[both]).mean() > 0.999
        # the depth of the winning face equals the ray caster's camera depth at the same pixel centres
        ids, depth = face_ids(V, F, cam, depth=True)
        np.testing.assert_array_equal(ids, got)
        want_d = rasterize_ids(V, F, cam)[2]
        same = both & (got == want)
        np.testing.assert_allclose(depth[same], want_d[same], rtol=1e-4, atol=1e-5)
        assert (depth[got < 0] == 0).all()
    # the per-candidate path for large boxes gives the same ids as the dense grids
    monkeypatch.setattr(raster, "SMALL_BOXES", ())
    per_candidate = face_ids(V, F, cams[0])
    assert (per_candidate != dense).sum() <= 2  # float32 ties on shared edges only


def test_too_many_candidates_fall_back_to_the_ray_caster(body, monkeypatch):
    V, F = body.template_vertices, body.faces
    cam = sample_camera(np.random.default_rng(3), V, 64, 64)
    monkeypatch.setattr(raster, "MAX_CANDIDATES", 0)
    monkeypatch.setattr(raster, "SMALL_BOXES", ())
    np.testing.assert_array_equal(face_ids(V, F, cam), rasterize_ids(V, F, cam)[0])


def test_bad_inputs_are_named():
    cam = _camera()
    with pytest.raises(ValueError, match="camera"):
        face_ids(np.zeros((3, 3)), np.array([[0, 1, 2]]), "camera")
    with pytest.raises(ValueError):
        face_ids(np.zeros((3, 3)), np.array([[0, 1, 5]]), cam)


def test_vertex_visibility_from_the_z_buffer_equals_the_ray_casters(body):
    """The colour sampling's visibility test (mgt.inference.colors.visible_vertices, z-buffer depth) against the same
    rule on the ray caster's depth image."""
    from mgt.inference.colors import visible_vertices

    V, F = body.template_vertices, body.faces
    for seed in (3, 4):
        cam = sample_camera(np.random.default_rng(seed), V, 256, 256)
        got = visible_vertices(V, F, cam)
        _, _, d = rasterize_ids(V, F, cam)
        uv, z = cam.project(V)
        px = np.rint(uv).astype(np.int64)
        want = np.zeros(len(V), bool)
        inside = (px[:, 0] >= 0) & (px[:, 0] < 256) & (px[:, 1] >= 0) & (px[:, 1] < 256) & (z > 0)
        dd = d[px[inside, 1], px[inside, 0]]
        want[inside] = (dd > 0) & (z[inside] <= dd + 0.02)
        assert 0.2 < got.mean() < 0.8 and (got != want).sum() <= 3  # outline pixels may go either way
