"""mgt.inference.photo: the photo front end's body stage (pick a person, fit the body, guard its orientation)."""

from __future__ import annotations

import numpy as np
import torch


def _upright(body, sign: float = 1.0):
    """BodyParams of the rest pose 3 m in front of an OpenCV camera, upright (sign 1: Z up -> image up) or upside
    down (sign -1)."""
    from scipy.spatial.transform import Rotation

    from mgt.body import BodyParams

    turn = Rotation.from_euler("x", sign * 90, degrees=True).as_rotvec()
    return BodyParams(phenotype=torch.full((1, len(body.phenotype_labels)), 0.5, dtype=torch.float64),
                      bone_rotations=torch.zeros((1, len(body.bone_labels), 3), dtype=torch.float64),
                      global_orient=torch.as_tensor(turn)[None],
                      translation=torch.tensor([[0.0, 0.0, 3.0]], dtype=torch.float64))


def test_an_upside_down_body_fit_is_fitted_again_without_world_landmarks(body, monkeypatch):
    from mgt.detect.detector import Person
    from mgt.fitting.fit import body_keypoints
    from mgt.inference import photo
    from mgt.inference.inputs import read_camera

    cam = read_camera(None, 256, 256)
    up, down = _upright(body, 1.0), _upright(body, -1.0)
    with torch.no_grad():
        joints = {k: body_keypoints(body, p)[0].numpy() for k, p in (("up", up), ("down", down))}
    uv, _ = cam.project(joints["up"])
    kp = np.c_[uv, np.ones(17)]
    assert photo.torso_turn(joints["up"], cam, kp) < 5 and photo.torso_turn(joints["down"], cam, kp) > 170
    calls = []

    def info(which):
        return {"keypoints_used": 17, "reprojection_px": 1.0, "depth_m": 3.0, "keypoints3d": joints[which].tolist()}

    def fake_fit_body(keypoints, camera, body_model, world=None, **kw):
        calls.append(world)
        return (down, info("down")) if len(calls) == 1 else (up, info("up"))

    import mgt.fitting.fit

    monkeypatch.setattr(mgt.fitting.fit, "fit_body", fake_fit_body)
    lms = np.zeros((33, 5))
    lms[:, :2], lms[:, 3:] = 128.0, 0.9
    person = Person(landmarks=lms, world=np.zeros((33, 3)), mask=np.ones((256, 256), np.float32), score=0.9,
                    presence=1.0, box=np.array([0.0, 0, 255, 255]), roi=(np.array([128.0, 128]), 256.0, 0.0),
                    aux=np.zeros((6, 5)))
    image = np.zeros((256, 256, 3), np.uint8)
    front = photo.photo_body(body, image, [person], keypoints=kp)
    assert len(calls) == 2 and calls[1] is None  # fitted again on the 2D keypoints alone
    assert front.params is up
    fit = front.report["body_fit"]
    assert fit["torso_turn_deg"] < 5 and fit["upright_refit"]["kept"] == "refit"
    assert fit["upright_refit"]["torso_turn_deg"] > 170
    calls.clear()
    monkeypatch.setattr(mgt.fitting.fit, "fit_body", lambda *a, **k: (calls.append(1) or up, info("up")))
    front = photo.photo_body(body, image, [person], keypoints=kp)
    assert len(calls) == 1 and front.report["body_fit"]["upright_refit"] is None  # upright at once: one fit
