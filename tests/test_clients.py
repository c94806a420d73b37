"""Our files opened by the programs users open them with (habit 15): the Khronos glTF validator and Blender.

The programs are installed by ``scripts/install_clients.sh`` (called by ``scripts/test.sh``): the validator from
npm into ``.tools/``, Blender from Debian's archive. A test whose program is missing skips and says how to get it.
"""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
VALIDATOR = ROOT / ".tools" / "node_modules" / "gltf-validator"
INSTALL = "run scripts/install_clients.sh"

needs_validator = pytest.mark.skipif(
    shutil.which("node") is None or not VALIDATOR.is_dir(),
    reason=f"the Khronos glTF validator needs node and .tools/node_modules/gltf-validator ({INSTALL})")
needs_blender = pytest.mark.skipif(shutil.which("blender") is None,
                                   reason=f"Blender is not installed ({INSTALL}, or apt-get install blender)")


@pytest.fixture(scope="module")
def files(body, tmp_path_factory):
    """Every kind of GLB the project writes: the rigged avatar (posed, with texture), its rest pose, an animated
    avatar, a coloured static mesh and a morph-target sequence (``mgt.inference.export``)."""
    from mgt.avatar.animate import animate_avatar
    from mgt.avatar.build import build_avatar, save_avatar
    from mgt.inference.export import save_colored_mesh, write_animated_glb
    from mgt.render.camera import Camera

    out = tmp_path_factory.mktemp("clients")
    p = body.default_params()
    p.bone_rotations[0, body.bone_labels.index("lowerarm01.L")] = torch.tensor([0.5, 0.0, 0.0])
    with torch.no_grad():
        v = body.pose(p)[0].numpy()
    v = v + np.where(v[:, 2:3] < -0.1, 0.04, 0.0) * np.array([[1.0, 1.0, 0.0]]) * np.sign(v)  # loose trousers
    cam = Camera.look_at(eye=[0.0, -3.0, 0.0], target=[0.0, 0.0, 0.0], fov_deg=40, width=120, height=160)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (160, 120, 3), dtype=np.uint8)
    av = build_avatar(body, p, v, camera=cam, image=image, texture_size=256)
    saved = save_avatar(av, out, rest_pose=True, obj=False)
    anim = animate_avatar(saved["avatar glb"], "wave", out / "wave.glb", fps=10, body=body)
    return {"posed": saved["avatar glb"], "rest": saved["avatar_rest glb"], "animated": anim["glb"],
            "colored": save_colored_mesh(out / "colored.glb", v, body.faces, np.full((len(v), 3), 0.5)),
            "sequence": write_animated_glb(out / "sequence.glb", body.faces, np.stack([v, v + 0.01, v - 0.01])),
            "vertices": v, "rest_vertices": av.rest_vertices}


@needs_validator
def test_gltf_validator_finds_no_errors(files):
    paths = [str(files[k]) for k in ("posed", "rest", "animated", "colored", "sequence")]
    run = subprocess.run(["node", str(ROOT / "scripts" / "gltf_validate.js"), *paths], capture_output=True, text=True,
                         timeout=120)
    reports = [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]
    assert len(reports) == len(paths), run.stdout + run.stderr
    for rep in reports:
        assert rep["errors"] == 0, rep["messages"]
    rigged = reports[:3]
    for rep in rigged:
        assert rep["warnings"] == 0, rep["messages"]
        assert rep["info"]["hasSkins"] and rep["info"]["hasTextures"] and rep["info"]["maxInfluences"] == 4
    assert reports[2]["info"]["animationCount"] == 1
    assert run.returncode == 0


def _blender(path: Path, bone: str = "lowerleg01.L") -> dict:
    run = subprocess.run(["blender", "-b", "--factory-startup", "--python",
                          str(ROOT / "scripts" / "blender_check_glb.py"), "--", str(path), bone],
                         capture_output=True, text=True, timeout=180)
    lines = [ln for ln in run.stdout.splitlines() if ln.startswith("MGT_BLENDER ")]
    assert lines, run.stdout[-3000:] + run.stderr[-3000:]
    return json.loads(lines[-1][len("MGT_BLENDER "):])


@needs_blender
def test_blender_imports_poses_and_deforms(files, body):
    """Blender's own glTF importer: one armature with the body's bones, the skinned mesh with a vertex group per
    bone and an armature modifier, the texture on its material, the rest mesh where we put it; posing the knee
    moves the vertices it influences and no others."""
    r = _blender(files["rest"])
    assert r["armatures"] == 1 and r["meshes"] == 1 and r["bones"] == len(body.bone_labels)
    assert r["armature_modifier"] and r["vertex_groups"] > 50
    assert r["images"] == [[256, 256]]
    assert r["vertices"] >= body.n_vertices  # seams split for the UVs
    rest = files["rest_vertices"]
    np.testing.assert_allclose(r["bbox"], [rest.min(0), rest.max(0)], atol=1e-4)  # Blender's Z-up is ours
    assert r["max_moved_m"] > 0.05 and r["moved_vertices"] > 100
    assert r["uninfluenced_max_moved_m"] < 1e-6
    a = _blender(files["animated"], "upperarm01.R")
    assert a["armatures"] == 1 and a["images"] == [[256, 256]] and a["max_moved_m"] > 0.05
