"""The fit's limb turns in the image plane only (``ImageFitConfig.pose_in_plane``): a turn about an axis parallel to
the optical axis moves no vertex along it (what a silhouette cannot tell), and the fit still finds an arm turned in
the image."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from mgt.fitting.image_fit import (
    ImageFitConfig,
    articulate,
    fit_to_image,
    segment_pivots,
    silhouette,
    template_fit_operators,
)
from mgt.render.camera import Camera

FAST = ImageFitConfig(shape_iters=(10, 0), pose_in_plane=True)


@pytest.fixture(scope="module")
def scene(body):
    ops = template_fit_operators(body, (4, 4), FAST)
    v = body.template_vertices.astype(np.float64)
    K = np.array([[260.0, 0, 79.5], [0, 260, 79.5], [0, 0, 1]])
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # Z up -> y down, the body faces the camera (-Y)
    # off-centre (the optical axis misses the body): an in-plane turn is about the axis, not the ray to the body
    cam = Camera(K=K, R=R, t=-R @ v.mean(0) + np.array([0.25, 0.1, 3.2]), width=160, height=160)
    return ops, v, cam


def _camera_depth(v: np.ndarray, cam: Camera) -> np.ndarray:
    return v @ cam.R[2] + cam.t[2]


def test_an_in_plane_turn_moves_no_vertex_along_the_optical_axis(scene):
    """Every segment turned by a random angle about the optical axis: each vertex's camera depth is unchanged (to
    rounding), though the vertices move by centimetres in the image plane; a turn about another axis does not."""
    ops, v, cam = scene
    w = ops.segment_weights
    piv = torch.from_numpy(segment_pivots(v, w.numpy(), ops.segment_parents))
    axis = torch.from_numpy(cam.R[2].copy())
    angles = torch.from_numpy(np.random.default_rng(0).uniform(-0.5, 0.5, (len(ops.segment_parents) - 1, 1)))
    out = articulate(torch.from_numpy(v), angles * axis, w, piv, ops.segment_parents).numpy()
    assert np.abs(out - v).max() > 0.05  # the limbs moved
    np.testing.assert_allclose(_camera_depth(out, cam), _camera_depth(v, cam), atol=1e-9)
    other = torch.from_numpy(cam.R[0].copy())  # the image's x axis: a turn toward the camera
    tilted = articulate(torch.from_numpy(v), angles * other, w, piv, ops.segment_parents).numpy()
    assert np.abs(_camera_depth(tilted, cam) - _camera_depth(v, cam)).max() > 0.05


def test_the_fit_turns_an_arm_in_the_image_and_keeps_the_depth(scene, body):
    """The mask of the template with one upper arm turned 20 deg in the image plane: the in-plane fit turns that
    segment most of the way (the IoU rises), and the mesh's centroid stays at its depth (< 3 mm)."""
    ops, v, cam = scene
    from mgt.body.groups import limb_segments

    names = limb_segments(body)[0]
    k = names.index("upperarm.L")
    w = ops.segment_weights
    piv = torch.from_numpy(segment_pivots(v, w.numpy(), ops.segment_parents))
    angles = torch.zeros((len(ops.segment_parents) - 1, 1), dtype=torch.float64)
    angles[k - 1] = np.radians(20.0)
    target = articulate(torch.from_numpy(v), angles * torch.from_numpy(cam.R[2].copy()), w, piv,
                        ops.segment_parents).numpy()
    mask, _ = silhouette(target, body.faces, cam)
    fitted, rep = fit_to_image(v, body.faces, cam, mask, ops, cfg=FAST)
    assert rep["accepted"] and rep["iou_after"] > rep["iou_before"] + 0.01
    assert rep["pose_deg"][k - 1] > 10.0  # the turned segment, found most of the way
    assert abs(float(_camera_depth(fitted, cam).mean() - _camera_depth(v, cam).mean())) < 0.003
    assert rep["state"]["rotations"].shape == (len(ops.segment_parents) - 1, 1)
    # a warm start from a 3-angle fit's state (another setting) is not taken: its shape differs, nothing breaks
    warm = {**rep["state"], "rotations": torch.zeros((len(ops.segment_parents) - 1, 3), dtype=torch.float64)}
    again, rep2 = fit_to_image(v, body.faces, cam, mask, ops, cfg=replace(FAST, shape_iters=(5, 0)), warm=warm)
    assert np.isfinite(again).all() and rep2["iou_fitted"] > rep["iou_before"]
