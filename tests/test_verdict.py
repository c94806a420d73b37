"""mgt.inference.verdict: the verdict from each stage's figures, by hand."""

from __future__ import annotations

import numpy as np
import pytest

from mgt.inference.verdict import THRESHOLDS, figures_of, judge, torso_direction, turn_deg


def test_good_figures_are_ok_and_each_threshold_fires():
    good = {"detection_confidence": 0.95, "keypoints_used": 15, "reprojection_rel": 0.01, "torso_turn_deg": 5.0,
            "iou_final": 0.95, "stretched_share": 0.0, "height_mismatch": 0.01, "outside_image_share": 0.0}
    assert judge(good) == {"verdict": "ok", "reasons": [], "notes": [], "figures": good}
    for name, (doubtful, failed, direction) in THRESHOLDS.items():
        step = 1e-3 if direction == "above" else -1e-3
        for level, threshold in (("doubtful", doubtful), ("failed", failed)):
            if threshold is None:  # no such level for this figure
                continue
            fig = {**good, name: threshold + step}
            out = judge(fig)
            assert out["verdict"] == level, (name, level, out)
            assert len(out["reasons"]) == 1
        assert judge({**good, name: doubtful - step})["verdict"] == "ok"  # on the good side of the line


def test_missing_figures_are_not_judged_and_the_worst_reason_comes_first():
    assert judge({})["verdict"] == "ok"
    out = judge({"iou_final": 0.65, "torso_turn_deg": 170.0, "notes": ["a doubtful note"], "info": ["said only"]})
    assert out["verdict"] == "failed" and "upside down" in out["reasons"][0] and len(out["reasons"]) == 3
    assert "notes" not in out["figures"] and out["notes"] == ["said only"]


def test_figures_of_reads_the_stage_reports():
    photo = {"detection_confidence": 0.4, "body_fit": {"keypoints_used": 9, "reprojection_px": 20.0},
             "person_size_px": 400.0, "cut_off": ["left leg"]}
    fit = {"accepted": False, "reason": "the silhouette IoU did not improve", "iou_before": 0.7, "iou_after": 0.7,
           "checks": {"stretched_share": 0.5}}
    fig = figures_of(photo, fit, torso_turn=10.0)
    assert fig["reprojection_rel"] == pytest.approx(0.05) and fig["unseen"] == ["left leg"]
    assert any("from the body prior: left leg" in n for n in fig["info"])
    assert not figures_of({**photo, "cut_off": ["feet"]}, None)["info"]  # feet or an arm out of frame: common
    out = judge(fig)
    # unsure detection: doubtful; the refused fit and the unseen leg are said, not judged
    assert out["verdict"] == "doubtful" and len(out["reasons"]) == 1 and "unsure" in out["reasons"][0]
    assert any("not applied" in n for n in out["notes"]) and "info" not in out["figures"]
    assert figures_of(None, None) == {"notes": [], "info": []}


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


def test_landmarks_off_the_mask_by_hand():
    """The share of the body's landmarks in view (11-32) that lie off the person's mask; those outside the image
    are not counted, and with none in view there is no figure."""
    from mgt.inference.photo import landmarks_off_mask

    mask = np.zeros((10, 10), bool)
    mask[2:8, 2:8] = True
    lm = np.full((33, 2), 5.0)
    lm[11:15] = 0.0  # four in view, off the mask (hidden behind something)
    lm[15] = 20.0  # out of the image: not counted
    lm[0:11] = 0.0  # the face is not counted
    assert landmarks_off_mask(lm, mask) == pytest.approx(4 / 21)
    assert landmarks_off_mask(np.full((33, 2), 5.0), mask) == 0.0
    assert landmarks_off_mask(np.full((33, 2), -3.0), mask) is None


def test_eval_verdict_counts_recall_and_false_flags_by_hand(tmp_path):
    """scripts/eval_verdict.py: bad = Chamfer after ICP over twice the median; each row judged again from its kept
    figures (a failed IoU flags it), rows without figures by the verdict they carried."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "eval_verdict.py"
    spec = importlib.util.spec_from_file_location("eval_verdict", path)
    ev = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ev)

    def row(i, chamfer, iou, verdict=None):
        figures = None if iou is None else {"iou_final": iou}
        return {"index": i, "photo": {"chamfer_icp": chamfer, "verdict": verdict, "figures": figures}}

    # median 2.0: bad are 9.0 (flagged by its IoU) and 8.0 (carried "ok": missed); 2.0 is wrongly flagged
    rows = [row(0, 1.0, 0.9), row(1, 2.0, 0.3), row(2, 2.0, 0.95), row(3, 9.0, 0.2), row(4, 8.0, None, "ok"),
            row(5, 1.5, 0.9), row(6, 2.5, None, "doubtful")]
    (tmp_path / "r.json").write_text(json.dumps({"conditions": {"c": {"rows": rows}}}))
    loaded = ev.load_rows([str(tmp_path / "r.json")], "photo")
    s = ev.score(loaded, ev.judged(loaded), 2.0)
    assert (s["bad"], s["caught"], s["good"], s["false_flags"]) == (2, 1, 5, 2)
    assert s["recall"] == pytest.approx(0.5) and s["false_rate"] == pytest.approx(0.4)
