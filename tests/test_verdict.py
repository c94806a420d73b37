"""mgt.inference.verdict: the verdict from each stage's figures, by hand."""

from __future__ import annotations

import numpy as np
import pytest

from mgt.inference.verdict import THRESHOLDS, figures_of, judge, torso_direction, turn_deg


def test_good_figures_are_ok_and_each_threshold_fires():
    good = {"detection_confidence": 0.95, "keypoints_used": 15, "reprojection_rel": 0.01, "torso_turn_deg": 5.0,
            "iou_final": 0.95, "stretched_share": 0.0}
    assert judge(good) == {"verdict": "ok", "reasons": [], "figures": good}
    for name, (doubtful, failed, direction) in THRESHOLDS.items():
        step = 1e-3 if direction == "above" else -1e-3
        for level, threshold in (("doubtful", doubtful), ("failed", failed)):
            fig = {**good, name: threshold + step}
            out = judge(fig)
            assert out["verdict"] == level, (name, level, out)
            assert len(out["reasons"]) == 1
        assert judge({**good, name: doubtful - step})["verdict"] == "ok"  # on the good side of the line


def test_missing_figures_are_not_judged_and_the_worst_reason_comes_first():
    assert judge({})["verdict"] == "ok"
    out = judge({"iou_final": 0.7, "torso_turn_deg": 170.0, "notes": ["the fit was not applied"]})
    assert out["verdict"] == "failed" and "upside down" in out["reasons"][0] and len(out["reasons"]) == 3
    assert "notes" not in out["figures"]


def test_figures_of_reads_the_stage_reports():
    photo = {"detection_confidence": 0.4, "body_fit": {"keypoints_used": 9, "reprojection_px": 20.0},
             "person_size_px": 400.0, "cut_off": ["left leg"]}
    fit = {"accepted": False, "reason": "the silhouette IoU did not improve", "iou_before": 0.7, "iou_after": 0.7,
           "checks": {"stretched_share": 0.5}}
    fig = figures_of(photo, fit, torso_turn=10.0)
    assert fig["reprojection_rel"] == pytest.approx(0.05) and fig["unseen"] == ["left leg"]
    assert "stretched_share" not in fig  # a refused fit's figures are not the output's
    out = judge(fig)
    assert out["verdict"] == "doubtful" and any("not applied" in r for r in out["reasons"])
    assert figures_of(None, None) == {"notes": []}


def test_torso_direction_by_hand():
    kp = np.zeros((17, 3))
    kp[[5, 6], :2] = [[90, 100], [110, 100]]  # shoulders at y = 100
    kp[[11, 12], :2] = [[95, 200], [105, 200]]  # hips below (image y grows downward)
    kp[[5, 6, 11, 12], 2] = 1.0
    np.testing.assert_allclose(torso_direction(kp), [0.0, -1.0])
    flipped = kp.copy()
    flipped[:, 1] = 300 - flipped[:, 1]
    flipped[:, 2] = kp[:, 2]
    assert turn_deg(torso_direction(kp), torso_direction(flipped)) == pytest.approx(180.0)
    waist_up = kp.copy()
    waist_up[[11, 12], 2] = 0.0  # hips cut off: shoulders -> face
    waist_up[0] = [100, 60, 1.0]
    np.testing.assert_allclose(torso_direction(waist_up), [0.0, -1.0])
    assert torso_direction(np.zeros((17, 3))) is None and turn_deg(None, [0, 1]) is None
