"""mgt.inference.pipeline: the photo pipeline object (detect -> body fit -> network -> fit -> files)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from mgt.io import write_image


@pytest.fixture(scope="module")
def astronaut(tmp_path_factory) -> Path:
    skimage_data = pytest.importorskip("skimage.data")
    path = tmp_path_factory.mktemp("photo") / "astronaut.png"
    write_image(path, skimage_data.astronaut())
    return path


def test_the_pipeline_module_loads_no_torch():
    """``run`` forks its body-fit child before torch is imported: the module itself must not import it."""
    code = "import sys, mgt.inference.pipeline; print('torch' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "False"


def test_a_photo_command_decodes_the_image_and_reads_the_mask_once(astronaut, tmp_path, monkeypatch, capsys):
    """Counting wrappers around OpenCV's decoder: `mgt reconstruct photo --mask M` decodes the photo once and the
    mask once (the stages get arrays), and the pipeline's files are the CLI's."""
    from mgt.cli import main
    from mgt.detect.detector import PoseDetector, detect_people
    from mgt.inference.inputs import read_json

    img = cv2.cvtColor(cv2.imread(str(astronaut)), cv2.COLOR_BGR2RGB)
    mask = detect_people(img, PoseDetector())[0].binary_mask()
    write_image(tmp_path / "mask.png", mask.astype(np.uint8) * 255, rgb=False)
    calls = {"image": 0, "mask": 0}
    real = cv2.imdecode

    def counting(buf, flags):
        calls["mask" if flags == cv2.IMREAD_UNCHANGED else "image"] += 1  # masks keep every channel
        return real(buf, flags)

    monkeypatch.setattr(cv2, "imdecode", counting)
    out = tmp_path / "out"
    assert main(["reconstruct", str(astronaut), "--mask", str(tmp_path / "mask.png"), "--out", str(out),
                 "--no-overlay"]) == 0
    assert calls == {"image": 1, "mask": 1}
    rep = read_json(out / "reconstruction.json")
    assert rep["photo"]["mask_source"] == "given" and rep["photo"]["front_end"] == "this process"
    monkeypatch.setattr(cv2, "imdecode", real)
    capsys.readouterr()

    # the same through the library object gives the same mesh
    import trimesh

    from mgt.inference.pipeline import PhotoPipeline

    pipe = PhotoPipeline(overlap=False)
    res = pipe.run(str(astronaut), mask=str(tmp_path / "mask.png"))
    files = pipe.save(res, tmp_path / "lib", overlay=False)
    assert {"body fit", "detect keypoints", "report", "ply"} <= set(files)
    a = trimesh.load(out / "reconstruction.ply", process=False).vertices
    b = trimesh.load(files["ply"], process=False).vertices
    np.testing.assert_allclose(a, b, atol=1e-6)
    with pytest.raises(ValueError, match="person_index: expected an integer"):
        pipe.run(str(astronaut), person_index=-1)
    with pytest.raises(ValueError, match="phenotype shoe: not a phenotype"):
        pipe.run(str(astronaut), phenotype={"shoe": 1.0})


def test_every_report_has_a_verdict_and_strict_exits_3_on_failed(astronaut, tmp_path, monkeypatch, capsys):
    """The report JSON carries the verdict with its figures; a doubtful or failed one is printed as a warning, and
    ``--strict`` makes a failed one exit 3 (the files are written either way)."""
    from mgt.cli import main
    from mgt.inference import verdict
    from mgt.inference.inputs import read_json

    out = tmp_path / "ok"
    assert main(["reconstruct", str(astronaut), "--out", str(out), "--no-overlay", "--strict"]) == 0
    rep = read_json(out / "reconstruction.json")
    v = rep["verdict"]
    assert v["verdict"] in verdict.VERDICTS and isinstance(v["reasons"], list)
    fig = v["figures"]
    assert {"detection_confidence", "keypoints_used", "reprojection_rel", "torso_turn_deg", "iou_final"} <= set(fig)
    assert fig["torso_turn_deg"] < 30 and "left leg" in fig["unseen"]  # the astronaut: waist-up, upright
    assert rep["photo"]["body_fit"]["torso_turn_deg"] == fig["torso_turn_deg"]
    capsys.readouterr()
    # the same photo judged against an impossible IoU line: failed, warned, exit 3 with --strict, 0 without
    monkeypatch.setitem(verdict.THRESHOLDS, "iou_final", (1.5, 1.2, "below"))
    assert main(["reconstruct", str(astronaut), "--out", str(tmp_path / "f"), "--no-overlay", "--strict"]) == 3
    err = capsys.readouterr().err
    assert "warning: the result is FAILED" in err and "outline matches the person mask poorly" in err
    assert (tmp_path / "f" / "reconstruction.ply").is_file()
    assert read_json(tmp_path / "f" / "reconstruction.json")["verdict"]["verdict"] == "failed"
