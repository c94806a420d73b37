"""Test conditions of the generator (``mgt.data.conditions``), their building blocks (``frame_camera``, ``varied_sh``,
``photo_background``), ``mgt generate --estimator/--condition`` and the robustness script's smoke run."""

import hashlib
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mgt.data import conditions as C
from mgt.data.estimator import ESTIMATOR_PRESETS, EstimatorErrorConfig
from mgt.data.generate import GenerateConfig, generate_split, synthesize
from mgt.render.camera import Camera, frame_camera, sample_camera
from mgt.render.lighting import VARIED_LIGHTS, varied_sh
from mgt.render.materials import PHOTO_BACKGROUNDS, photo_background

SIZE = dict(width=96, height=96, supersample=1)
NAMES = ("default", *C.CONDITIONS)
INDICES = (0, 1)


@pytest.fixture(scope="module")
def shots(body):
    """{(condition, index): (arrays, meta)} of seed 0, split "test", 96 x 96 pixels."""
    return {(n, i): synthesize(body, GenerateConfig(**SIZE, condition=n), 0, "test", i) for n in NAMES for i in INDICES}


def _camera(a) -> Camera:
    return Camera(K=a["K"], R=a["R"], t=a["t"], width=a["image"].shape[1], height=a["image"].shape[0])


def _levels(body, a) -> dict:
    """World heights of the GT body's keypoint levels."""
    kp = body.keypoint_regressor() @ a["gt_body_vertices"].astype(np.float64)
    return {k: float(kp[idx, 2].mean()) for k, idx in
            (("knee", [13, 14]), ("hip", [11, 12]), ("shoulder", [5, 6]), ("eye", [1, 2]))}


def _row_heights(a, row: int) -> np.ndarray:
    """World heights of the person's pixels in image row ``row`` (from the depth map)."""
    cols = np.nonzero(a["mask"][row] > 0)[0]
    uv1 = np.stack([cols, np.full_like(cols, row), np.ones_like(cols)], 1).astype(np.float64)
    pc = (np.linalg.inv(a["K"]) @ uv1.T).T * a["depth"][row, cols].astype(np.float64)[:, None]
    return ((pc - a["t"]) @ a["R"])[:, 2]


# ---------------------------------------------------------------------------- every condition


@pytest.mark.parametrize("name", NAMES)
def test_every_condition_gives_a_valid_sample_of_the_same_person(shots, name):
    for i in INDICES:
        a, meta = shots[(name, i)]
        ref, ref_meta = shots[("default", i)]
        assert sorted(a) == sorted(ref)
        for k in a:
            assert a[k].dtype == ref[k].dtype and a[k].shape == ref[k].shape, k
            assert np.isfinite(a[k].astype(np.float64)).all(), k
        assert a["mask"].sum() > 50
        assert (a["depth"][a["mask"] == 0] == 0).all() and (a["depth"][a["mask"] > 0] > 0).all()
        # the ground truth is the default sample's; so are the estimator's angle draws
        for k in ("gt_vertices", "gt_body_vertices", "gt_phenotype", "gt_bone_rotations", "gt_global_orient",
                  "labels", "est_bone_rotations", "est_global_orient"):
            np.testing.assert_array_equal(a[k], ref[k], err_msg=f"{name} {k}")
        assert {k: meta[k] for k in ref_meta} == ref_meta
        if name == "default":
            assert "condition" not in meta
        else:
            assert meta["condition"]["name"] == name
            assert not np.array_equal(a["image"], ref["image"])
            json.dumps(meta)  # the shard's meta.json


# (kept part, lower level, upper level) of each crop: the cut's height lies between the two levels
_CROP_RANGES = {"waist_up": ("hip", "chest"), "chest_up": ("belly", "shoulder"), "knee_up": ("knee", "hip"),
                "head_cut": ("shoulder", "eye")}


@pytest.mark.parametrize("name", list(_CROP_RANGES))
def test_crops_cut_the_person_at_the_height_they_name(body, shots, name):
    for i in INDICES:
        a, meta = shots[(name, i)]
        lv = _levels(body, a)
        lv["chest"] = lv["hip"] + 0.75 * (lv["shoulder"] - lv["hip"])
        lv["belly"] = lv["hip"] + 0.4 * (lv["shoulder"] - lv["hip"])
        mask = a["mask"] > 0
        rows = np.nonzero(mask.any(1))[0]
        if name == "head_cut":  # the top row is cut, the feet are in view
            assert rows.min() == 0 and rows.max() < mask.shape[0] - 1
            edge = 0
        else:
            assert rows.max() == mask.shape[0] - 1 and rows.min() > 0
            edge = mask.shape[0] - 1
        z = float(np.median(_row_heights(a, edge)))
        lo, hi = sorted((lv[_CROP_RANGES[name][0]], lv[_CROP_RANGES[name][1]]))  # a sitting person's knees: ~hips
        assert lo - 0.04 <= z <= hi + 0.04, (name, i, z, lv)
        assert lo - 1e-9 <= meta["condition"]["cut_height_m"] <= hi + 1e-9
        # the kept part fills the frame more than the whole person does by default
        assert mask.sum() > (shots[("default", i)][0]["mask"] > 0).sum()


def test_off_centre_keeps_the_person_inside_and_far_from_the_centre(shots):
    for i in INDICES:
        mask = shots[("off_centre", i)][0]["mask"] > 0
        h, w = mask.shape
        assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
        rows, cols = np.nonzero(mask)
        offset = np.abs([cols.mean() - (w - 1) / 2, rows.mean() - (h - 1) / 2]) / [w, h]
        assert offset.max() > 0.15, offset
        assert offset.max() > 2 * np.abs(_centroid_offset(shots[("default", i)][0]["mask"] > 0)).max()


def _centroid_offset(mask):
    rows, cols = np.nonzero(mask)
    return np.array([cols.mean() - (mask.shape[1] - 1) / 2, rows.mean() - (mask.shape[0] - 1) / 2]) / mask.shape[::-1]


def test_wide_and_tele_lenses_frame_the_person_alike(shots):
    for i in INDICES:
        ref = shots[("default", i)][0]
        dist = {}
        for name, (lo, hi) in (("wide", (18, 24)), ("tele", (105, 135)), ("default", (35, 85))):
            a = shots[(name, i)][0]
            f_mm = a["K"][0, 0] * 36.0 / a["image"].shape[1]
            assert lo - 1e-6 <= f_mm <= hi + 1e-6, (name, f_mm)
            dist[name] = float(np.linalg.norm(_camera(a).center - a["gt_vertices"].mean(0)))
            rows = np.nonzero((a["mask"] > 0).any(1))[0]
            ref_rows = np.nonzero((ref["mask"] > 0).any(1))[0]
            assert abs(np.ptp(rows) - np.ptp(ref_rows)) <= 0.2 * np.ptp(ref_rows) + 2, name
        assert dist["wide"] < dist["default"] < dist["tele"]


def test_occluder_hides_ten_to_thirty_percent_of_the_person(shots):
    for i in INDICES:
        a, meta = shots[("occluder", i)]
        ref = shots[("default", i)][0]["mask"] > 0
        mask = a["mask"] > 0
        c = meta["condition"]
        assert c["occluder"] in ("box", "ellipse")
        assert 0.07 <= c["coverage"] <= 0.35, c
        assert c["person_pixels"] == mask.sum() and c["unoccluded_pixels"] == ref.sum()
        assert (mask & ~ref).sum() <= 0.01 * ref.sum()  # the mask is the visible part of the same person


def test_decoy_is_smaller_beside_the_person_and_the_metadata_names_the_main_one(shots):
    for i in INDICES:
        a, meta = shots[("decoy", i)]
        c = meta["condition"]
        assert c["intended"] == "main"
        main, decoy = c["people"]
        assert main["role"] == "main" and main["intended"] is True
        assert decoy["role"] == "decoy" and decoy["intended"] is False
        assert decoy["overlap"] < 0.1 and 0 < c["visible_pixels"]["decoy"] < main["pixels"]
        ref = shots[("default", i)][0]["mask"] > 0
        mask = a["mask"] > 0
        assert (mask & ref).sum() / (mask | ref).sum() > 0.97  # the mask: the main person only
        c0, r0, c1, r1 = decoy["bbox"]
        out = ~ref[r0:r1 + 1, c0:c1 + 1]  # the decoy shows in the image where the main person is not
        diff = np.abs(a["image"][r0:r1 + 1, c0:c1 + 1].astype(int) - shots[("default", i)][0]["image"][r0:r1 + 1,
                                                                                                       c0:c1 + 1])
        assert (diff.sum(-1)[out] > 0).mean() > 0.2


def test_crowd_stands_far_behind_the_person_across_the_image(shots):
    for i in INDICES:
        a, meta = shots[("crowd", i)]
        c = meta["condition"]
        main, *crowd = c["people"]
        assert c["intended"] == "main" and main["intended"] is True and 5 <= len(crowd) <= 8
        assert all(not p["intended"] and 2.5 <= p["depth_ratio"] <= 4.5 for p in crowd)
        assert all(p["pixels"] < main["pixels"] for p in crowd)  # further away: smaller
        centres = sorted(0.5 * (p["bbox"][0] + p["bbox"][2]) for p in crowd if p["bbox"])
        assert centres[0] < 0.35 * 96 and centres[-1] > 0.65 * 96  # across the image, not in a heap
        ref = shots[("default", i)][0]["mask"] > 0
        np.testing.assert_array_equal(a["mask"] > 0, ref)  # behind the person: the mask is theirs, whole
        assert sum(c["visible_pixels"][p["role"]] > 0 for p in crowd) >= 4


def test_real_background_and_light_change_only_the_look(shots):
    for i in INDICES:
        ref = shots[("default", i)][0]
        for name in ("real_background", "light"):
            a, meta = shots[(name, i)]
            np.testing.assert_array_equal(a["mask"], ref["mask"])
            np.testing.assert_array_equal(a["normal"], ref["normal"])
        bg, meta = shots[("real_background", i)]
        m = ref["mask"] > 0
        assert meta["condition"]["background"] in PHOTO_BACKGROUNDS
        np.testing.assert_array_equal(bg["image"][m], ref["image"][m])  # no supersampling: edges are the person's
        assert (bg["image"][~m] != ref["image"][~m]).any(-1).mean() > 0.5
        light, meta = shots[("light", i)]
        assert meta["condition"]["light"] in VARIED_LIGHTS
        assert (light["image"][m] != ref["image"][m]).any(-1).mean() > 0.5


def test_conditions_are_deterministic_and_combine(body):
    for name in ("decoy", "occluder", "waist_up+real_background+light"):
        a, ma = synthesize(body, GenerateConfig(width=48, height=48, supersample=1, condition=name), 2, "val", 3)
        b, mb = synthesize(body, GenerateConfig(width=48, height=48, supersample=1, condition=name), 2, "val", 3)
        assert ma == mb
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{name} {k}")
    assert {"cut_height_m", "background", "light"} <= set(ma["condition"])


# ---------------------------------------------------------------------------- the default stays as it was


def _digest(arrays: dict, meta: dict) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    h.update(json.dumps(meta, sort_keys=True).encode())
    return h.hexdigest()[:20]


# Samples 0 and 1 (seed 0, split "test", 64 x 64, supersample 1) of the generator before the conditions and presets
# existed, with today's body model and garments. A deliberate change of the default data (body, garments, renderer)
# changes them too: then update them here and bump ``mgt.data.generate.DATA_VERSION``.
_DEFAULT_PINS = ("6e76078e96be9253633e", "e6227b3fdb676258d5de")


def test_default_condition_and_preset_are_bit_identical_to_before(body):
    small = dict(width=64, height=64, supersample=1)
    for cfg in (GenerateConfig(**small), GenerateConfig(**small, condition="default",
                                                        estimator=EstimatorErrorConfig.preset("default"))):
        got = tuple(_digest(*synthesize(body, cfg, 0, "test", i)) for i in (0, 1))
        assert got == _DEFAULT_PINS, "the default generator's data changed (see _DEFAULT_PINS)"


def test_a_split_made_before_the_condition_key_existed_resumes(tmp_path, body):
    cfg = GenerateConfig(width=32, height=32, supersample=1, shard_size=1)
    generate_split(tmp_path, "test", 1, seed=4, cfg=cfg, progress=False)
    path = tmp_path / "test" / "manifest.json"
    m = json.loads(path.read_text())
    del m["config"]["condition"]  # as the generator wrote it before
    path.write_text(json.dumps(m))
    assert len(generate_split(tmp_path, "test", 2, seed=4, cfg=cfg, progress=False)["shards"]) == 2
    with pytest.raises(ValueError, match="other settings"):
        generate_split(tmp_path, "test", 2, seed=4, progress=False,
                       cfg=GenerateConfig(width=32, height=32, supersample=1, shard_size=1, condition="light"))


# ---------------------------------------------------------------------------- names, checks, command line


@pytest.mark.parametrize("bad, match", [("nope", "unknown"), ("waist_up+waist_up", "repeats"),
                                        ("waist_up+wide", "more than one"), ("default+light", "unknown"),
                                        ("", "expected a name"), (3, "expected a name")])
def test_bad_condition_names_are_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        C.parse_condition(bad)
    with pytest.raises(ValueError, match=match):
        GenerateConfig(condition=bad)


def test_condition_help_lists_every_condition_and_the_parser_stays_torch_free():
    text = C.condition_help()
    assert all(f"{n}:" in text for n in NAMES) and len(text.splitlines()) == len(NAMES)
    code = "import sys; import mgt.data.conditions; print('torch' in sys.modules, 'cv2' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.split() == ["False",
                                                                                                          "False"]


def test_generate_flags_set_the_preset_and_condition_under_set(tmp_path):
    from mgt.cli.data import generate_overrides
    from mgt.cli.main import build_parser
    from mgt.config import load_config

    yaml = tmp_path / "gen.yaml"
    yaml.write_text("estimator:\n  limb_sigma_deg: 9.0\ncondition: light\n")
    cfg = load_config(GenerateConfig, yaml, generate_overrides("accurate", "waist_up"))
    assert cfg.estimator == EstimatorErrorConfig.preset("accurate") and cfg.condition == "waist_up"
    cfg = load_config(GenerateConfig, yaml, generate_overrides("accurate", None) + ["estimator.limb_sigma_deg=1.0"])
    assert cfg.estimator.limb_sigma_deg == 1.0 and cfg.estimator.depth_range == (0.0, 0.03)
    assert cfg.condition == "light"
    cfg = load_config(GenerateConfig, None, generate_overrides(None, None))
    assert cfg.estimator == EstimatorErrorConfig() and cfg.condition == "default"
    with pytest.raises(ValueError, match="accurate"):
        generate_overrides("exact", None)
    parser = build_parser()
    args = parser.parse_args(["generate", str(tmp_path), "--estimator", "accurate", "--condition", "decoy"])
    assert (args.estimator, args.condition) == ("accurate", "decoy")
    with pytest.raises(SystemExit):
        parser.parse_args(["generate", str(tmp_path), "--condition", "nope"])
    gen = parser._subparsers._group_actions[0].choices["generate"]
    helptext = gen.format_help()
    assert all(n in helptext for n in (*NAMES, *ESTIMATOR_PRESETS))


# ---------------------------------------------------------------------------- building blocks


def test_frame_camera_places_the_points_in_the_box(rng):
    pts = rng.normal(size=(400, 3)) * [0.25, 0.15, 0.8] + [0.3, -0.2, 1.0]
    R = sample_camera(rng, pts, 128, 96).R
    for box, anchor in (((0.1, 0.1, 0.9, 0.9), (0.5, 0.5)), ((0.02, 0.02, 0.55, 0.55), (0.0, 0.0)),
                        ((0.1, 0.05, 0.9, 1.02), (0.5, 1.0)), ((0.3, -0.02, 0.98, 0.9), (1.0, 0.0))):
        for focal in (60.0, 400.0):
            cam = frame_camera(pts, R, focal, 128, 96, box=box, anchor=anchor)
            uv, z = cam.project(pts)
            assert (z > 0).all() and np.allclose(cam.R, R) and cam.K[0, 0] == focal
            lo, hi = uv.min(0) + 0.5, uv.max(0) + 0.5
            bl, bh = np.array(box[:2]) * [128, 96], np.array(box[2:]) * [128, 96]
            assert (lo >= bl - 1.0).all() and (hi <= bh + 1.0).all(), (box, lo, hi)
            fill = (hi - lo) / (bh - bl)
            assert abs(fill.max() - 1.0) < 0.02, fill  # the limiting dimension spans the box
            k = int(np.argmin(fill))  # the other one sits at the anchor
            want = bl[k] + anchor[k] * ((bh - bl)[k] - (hi - lo)[k])
            assert abs(lo[k] - want) < 1.0


@pytest.mark.parametrize("kwargs, match", [(dict(box=(0.5, 0.1, 0.4, 0.9)), "box"), (dict(box=(0, 0, 1)), "box"),
                                           (dict(anchor=(0.5, 1.5)), "anchor"), (dict(focal_px=-1.0), "focal_px"),
                                           (dict(points=np.full((3, 3), np.nan)), "points")])
def test_frame_camera_checks_its_arguments(kwargs, match):
    args = dict(points=np.eye(3), R=np.eye(3), focal_px=100.0, width=64, height=64)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        frame_camera(args.pop("points"), args.pop("R"), args.pop("focal_px"), args.pop("width"), args.pop("height"),
                     **args)


def test_varied_sh_modes(rng):
    from mgt.render.lighting import random_sh, sh_irradiance

    right, forward = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    normals = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, -1.0, 0], [0, 1.0, 0]])  # right, left, front, back
    seen = set()
    for _ in range(40):
        sh, mode = varied_sh(rng, right, forward)
        seen.add(mode)
        assert sh.shape == (9, 3) and np.isfinite(sh).all()
    assert seen == set(VARIED_LIGHTS)
    e = {m: sh_irradiance(normals, varied_sh(np.random.default_rng(0), right, forward, m)[0]).mean(1) / math.pi
         for m in VARIED_LIGHTS}
    assert max(e["side"][0], e["side"][1]) > 4 * min(e["side"][0], e["side"][1])  # one side in shadow
    assert e["back"][3] > 2 * e["back"][2]  # lit from behind
    assert e["dim"].max() < 0.6 * (sh_irradiance(normals, random_sh(np.random.default_rng(5))).mean(1) / math.pi).min()
    tint = sh_irradiance(normals, varied_sh(np.random.default_rng(0), right, forward, "coloured")[0]) / math.pi
    assert (tint.max(1) / tint.min(1) > 1.2).all()
    with pytest.raises(ValueError, match="mode"):
        varied_sh(rng, right, forward, "neon")
    with pytest.raises(ValueError, match="rng"):
        varied_sh(0, right, forward)


def test_photo_background(rng):
    seen = set()
    for _ in range(12):
        img, name = photo_background(rng, 40, 70)
        seen.add(name)
        assert img.shape == (40, 70, 3) and img.dtype == np.float64 and 0 <= img.min() <= img.max() <= 1
        assert img.std() > 0.01
    assert len(seen) > 3 and not {"astronaut", "camera"} & set(PHOTO_BACKGROUNDS)  # no people
    a, _ = photo_background(np.random.default_rng(1), 16, 16, names=("coffee",))
    b, _ = photo_background(np.random.default_rng(1), 16, 16, names=("coffee",))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="names"):
        photo_background(rng, 16, 16, names=("astronaut",))
    with pytest.raises(ValueError, match="height"):
        photo_background(rng, 0, 16)


# ---------------------------------------------------------------------------- the robustness script


@pytest.mark.slow
def test_eval_robust_runs_end_to_end(tmp_path):
    """One sample of two conditions through the network, the fit and the photo chain (about 30-60 s)."""
    script = Path(__file__).resolve().parents[1] / "scripts" / "eval_robust.py"
    out = tmp_path / "robust.json"
    proc = subprocess.run([sys.executable, str(script), str(tmp_path / "data"), "--conditions", "default,occluder",
                           "--count", "1", "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(out.read_text())["conditions"]
    assert set(res) == {"default", "occluder"}
    for cond, r in res.items():
        assert len(r["rows"]) == 1 and r["summary"]["count"] == 1
        row = r["rows"][0]
        for stage in ("estimate", "network", "fit"):
            assert "error" not in row[stage], (cond, stage, row[stage])
            assert row[stage]["chamfer_icp"] <= row[stage]["chamfer"] + 0.5 and 0 < row[stage]["iou"] <= 1
        assert "photo" in row or "photo_failed" in row
        if "photo" in row:  # what its verdict was judged from, for choosing the thresholds
            assert {"detection_confidence", "iou_final", "lm.visibility_body"} <= set(row["photo"]["figures"])
    assert "== network" in proc.stdout and "occluder" in proc.stdout
