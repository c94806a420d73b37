"""mgt.fitting.quality: the figures of the fits' "never worse" checks, by hand and against brute force."""

from __future__ import annotations

import numpy as np
import pytest

from mgt.fitting.quality import depth_and_scale, edge_stretch, stretched_face_share

SQUARE = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
TRIS = np.array([[0, 1, 2], [0, 2, 3]])


def test_edge_stretch_by_hand():
    moved = SQUARE.copy()
    moved[1] = [4.0, 0, 0]  # edges 0-1 (1 -> 4) and 1-2 (1 -> sqrt(9 + 1))
    ratio, face_edges = edge_stretch(SQUARE, moved, TRIS)
    assert len(ratio) == 5 and face_edges.shape == (2, 3)
    lengths = {(0, 1): 4.0, (1, 2): np.sqrt(10.0), (0, 2): np.sqrt(2.0), (2, 3): 1.0, (0, 3): 1.0}
    # brute force over the faces' sides
    for f, sides in zip(TRIS, face_edges, strict=True):
        for (a, b), e in zip(((f[0], f[1]), (f[1], f[2]), (f[2], f[0])), sides, strict=True):
            key = (min(a, b), max(a, b))
            ref = np.linalg.norm(SQUARE[a] - SQUARE[b])
            assert ratio[e] == pytest.approx(lengths[key] / ref)
    assert stretched_face_share(SQUARE, moved, TRIS, ratio=3.0) == 0.5  # only face 0 has the 4x edge
    assert stretched_face_share(SQUARE, moved, TRIS, ratio=5.0) == 0.0
    assert stretched_face_share(SQUARE, SQUARE, TRIS) == 0.0


def test_a_collapsed_reference_edge_that_opens_counts_as_stretched():
    ref = SQUARE.copy()
    ref[1] = ref[0]
    ratio, _ = edge_stretch(ref, SQUARE, TRIS)
    assert np.isinf(ratio).sum() == 1 and stretched_face_share(ref, SQUARE, TRIS) == 0.5
    assert edge_stretch(ref, ref, TRIS)[0].min() == 1.0  # zero to zero: not stretched


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="two \\(n, 3\\) arrays"):
        edge_stretch(SQUARE, SQUARE[:3], TRIS)


def test_depth_and_scale_by_hand():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3)) * 0.3 + [0.0, 0.0, 3.0]
    cam = np.zeros(3)
    same = depth_and_scale(v, v, cam)
    assert same["depth_change_m"] == 0 and same["scale"] == pytest.approx(1.0)
    c = v.mean(0)
    nearer = c + (v - c) * 1.2 - 0.5 * c / np.linalg.norm(c)  # 0.5 m toward the camera, 1.2x larger
    q = depth_and_scale(v, nearer, cam)
    assert q["depth_change_m"] == pytest.approx(-0.5)
    assert q["depth_change_rel"] == pytest.approx(-0.5 / np.linalg.norm(c))
    assert q["scale"] == pytest.approx(1.2)
    sideways = v + [0.7, 0.0, 0.0]  # across the ray at the start: the distance grows only to second order
    assert depth_and_scale(v, sideways, cam)["depth_change_m"] == pytest.approx(
        np.linalg.norm(c + [0.7, 0, 0]) - np.linalg.norm(c))
