"""The photo front end stays torch-free: ``mgt.detect``, the keypoint layouts and the ``mgt detect`` command never
load torch (a fresh interpreter each, as a user's process starts)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mgt.detect import models

# What ``mgt detect`` imports: the package, its modules, the layouts and the command's own chain (mgt.cli.main builds
# every command group's parser).
_MODULES = ("mgt.detect", "mgt.detect.blazepose", "mgt.detect.detector", "mgt.detect.formats", "mgt.detect.models",
            "mgt.keypoint_layouts", "mgt.io", "mgt.errors", "mgt.cli.args", "mgt.cli.detect", "mgt.cli.main")


def _run(args: list[str], timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, env=env)


def _torch_imports(importtime_log: str) -> list[str]:
    """Modules named torch / torch.* in a ``-X importtime`` log (one line per first import)."""
    names = re.findall(r"^import time:\s*\d+\s*\|\s*\d+\s*\|\s*(\S+)\s*$", importtime_log, re.MULTILINE)
    assert names, "no -X importtime lines"
    return [n for n in names if n == "torch" or n.startswith("torch.")]


def test_importing_the_detector_and_its_command_leaves_torch_out():
    code = ("import importlib, sys\n"
            f"for name in {_MODULES!r}:\n"
            "    importlib.import_module(name)\n"
            "from mgt.cli.main import build_parser\n"
            "build_parser()\n"
            "print(sorted(n for n in sys.modules if n == 'torch' or n.startswith('torch.')))\n")
    res = _run(["-c", code])
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "[]"


def test_detect_help_leaves_torch_out():
    res = _run(["-X", "importtime", "-m", "mgt.cli", "detect", "--help"])
    assert res.returncode == 0, res.stderr[-2000:]
    assert "--max-people" in res.stdout
    assert _torch_imports(res.stderr) == []


@pytest.mark.skipif(not models.models_present(), reason="the detector's model files are not cached (mgt fetch-models)")
def test_detect_on_a_photo_leaves_torch_out(tmp_path):
    pytest.importorskip("ai_edge_litert")
    pytest.importorskip("cv2")
    skimage = pytest.importorskip("skimage")
    image = Path(skimage.__file__).parent / "data" / "astronaut.png"
    if not image.is_file():  # a scikit-image without its bundled copy: write one
        import cv2
        from skimage import data

        image = tmp_path / "astronaut.png"
        cv2.imwrite(str(image), data.astronaut()[..., ::-1])
    out = tmp_path / "out"
    res = _run(["-X", "importtime", "-m", "mgt.cli", "detect", str(image), "--out", str(out)], timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "1 person" in res.stdout and (out / "keypoints.json").is_file()
    assert _torch_imports(res.stderr) == []
