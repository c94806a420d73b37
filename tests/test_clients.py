"""Our files opened by the programs users open them with (habit 15): the Khronos glTF validator, Blender and a
three.js page in headless Chromium.

The programs are installed by ``scripts/install_clients.sh`` (called by ``scripts/test.sh``): the validator and
three.js from npm into ``.tools/``, Blender and Chromium from Debian's archive. A test whose program is missing skips
and says how to get it.
"""

import base64
import io
import json
import os
import queue
import shutil
import subprocess
import threading
import urllib.parse
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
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
THREE = ROOT / ".tools" / "node_modules" / "three"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None or not (THREE / "build" / "three.module.js").is_file(),
    reason=f"the three.js render test needs chromium and .tools/node_modules/three ({INSTALL}, or apt-get "
           "install chromium and npm install --prefix .tools three)")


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
            "vertices": v, "rest_vertices": av.rest_vertices, "faces": av.faces}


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


class _Server(ThreadingHTTPServer):
    """Serves one folder on 127.0.0.1 (a free port) and takes the viewer page's POSTed result."""

    def __init__(self, folder: Path):
        self.results: queue.Queue = queue.Queue()
        super().__init__(("127.0.0.1", 0), partial(_Handler, directory=str(folder)))


class _Handler(SimpleHTTPRequestHandler):
    def do_POST(self):  # noqa: N802 (http.server's naming)
        body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
        self.server.results.put(json.loads(body))
        self.send_response(204)
        self.end_headers()

    def log_message(self, *args):
        pass


def _chromium_view(folder: Path, glb: str, timeout: float = 60.0, **query) -> dict:
    """Open ``scripts/avatar_viewer.html`` on ``glb`` (in ``folder``) in headless Chromium with software WebGL
    (SwiftShader) and return the page's result; the server and the browser stop before it returns."""
    server = _Server(folder)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    log = folder / f"chromium-{glb}.log"
    try:
        url = (f"http://127.0.0.1:{server.server_address[1]}/avatar_viewer.html?"
               + urllib.parse.urlencode({"glb": glb, "report": "/report", **query}))
        cmd = [CHROMIUM, "--headless", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
               "--ignore-gpu-blocklist", f"--user-data-dir={folder / 'profile'}", "--no-first-run",
               "--disable-extensions", "--disable-background-networking", "--disable-component-update",
               "--disable-sync", "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
               f"--window-size={query.get('w', 240)},{query.get('h', 320)}", url]
        if os.geteuid() == 0:
            cmd.insert(1, "--no-sandbox")  # Chromium's sandbox refuses to run as root
        with open(log, "wb") as err:
            proc = subprocess.Popen(cmd, stdout=err, stderr=subprocess.STDOUT)
            try:
                result = server.results.get(timeout=timeout)
            except queue.Empty:
                result = None
            finally:
                proc.terminate()
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        assert result is not None, f"no page result in {timeout} s:\n" + log.read_text(errors="replace")[-3000:]
        assert "error" not in result, result["error"]
        return result
    finally:
        server.shutdown()
        server.server_close()
        thread.join(10)


def _png(data_url: str) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(base64.b64decode(data_url.split(",", 1)[1]))).convert("RGB"))


@pytest.fixture(scope="module")
def viewer_folder(files, tmp_path_factory):
    """The page, three.js (a link to .tools/) and the avatar GLBs in one folder for the local server."""
    d = tmp_path_factory.mktemp("viewer")
    shutil.copy(ROOT / "scripts" / "avatar_viewer.html", d / "avatar_viewer.html")
    (d / "three").symlink_to(THREE, target_is_directory=True)
    for k in ("rest", "animated"):
        shutil.copy(files[k], d / f"{k}.glb")
    return d


@needs_chromium
def test_chromium_threejs_renders_rest_avatar_and_poses_knee(files, body, viewer_folder):
    """three.js's GLTFLoader in headless Chromium (WebGL on SwiftShader): one skinned mesh with the body's bones
    and the texture; the textured render fills the body's silhouette, which matches our own rasterizer's from the
    same camera; bending the knee by 60 degrees moves the skin and changes the silhouette in the leg only."""
    from mgt.render.camera import Camera
    from mgt.render.raster import face_ids

    W, H = 240, 320
    rest = files["rest_vertices"]
    centre = 0.5 * (rest.min(0) + rest.max(0))
    eye = centre + np.array([0.0, -2.4, 0.0])  # in front (-Y), the body filling most of the height
    to_gltf = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # Z-up world -> glTF Y-up (the file's root node)
    r = _chromium_view(viewer_folder, "rest.glb", w=W, h=H, hfov=40, bone="lowerleg01.L", angle=60,
                       eye=",".join(f"{x:.6f}" for x in to_gltf @ eye),
                       target=",".join(f"{x:.6f}" for x in to_gltf @ centre))
    assert r["meshes"] == 1 and r["skinned_meshes"] == 1 and r["bones"] == len(body.bone_labels)
    assert r["vertices"] >= body.n_vertices and r["textures"] == 1 and r["texture_size"] == [256, 256]

    image, mask = _png(r["rest_png"]), _png(r["rest_mask_png"])[..., 0] > 127
    assert image.shape == (H, W, 3)
    ours = face_ids(rest, files["faces"], Camera.look_at(eye=eye, target=centre, fov_deg=40, width=W,
                                                          height=H)) >= 0
    iou = (mask & ours).sum() / (mask | ours).sum()
    assert 0.05 < ours.mean() < 0.6 and iou > 0.95, (iou, ours.mean(), mask.mean())
    background = np.array([0x20, 0x30, 0x40])
    drawn = np.abs(image.astype(int) - background).sum(-1) > 6
    assert (drawn & mask).sum() > 0.98 * mask.sum() and (drawn & ~mask).sum() < 0.01 * mask.sum()

    assert r["posed_bone"] == "lowerleg01L" and r["max_moved_m"] > 0.05 and r["moved_vertices"] > 100
    posed = _png(r["posed_mask_png"])[..., 0] > 127
    changed = np.argwhere(posed != mask)
    assert len(changed) > 50
    rows = np.argwhere(mask)[:, 0]
    assert changed[:, 0].min() > rows.min() + 0.4 * (rows.max() - rows.min())  # the leg, not the upper body


@needs_chromium
def test_chromium_threejs_plays_animation(files, body, viewer_folder):
    """The animated avatar: its one clip plays in three.js's AnimationMixer and moves the skin."""
    r = _chromium_view(viewer_folder, "animated.glb", t=0.5)
    assert r["skinned_meshes"] == 1 and r["bones"] == len(body.bone_labels) and r["textures"] == 1
    assert len(r["animations"]) == 1 and r["animations"][0]["duration"] > 0.5
    assert r["animation_time"] == 0.5 and r["max_moved_m"] > 0.05
    image = _png(r["rest_png"])
    assert (np.abs(image.astype(int) - np.array([0x20, 0x30, 0x40])).sum(-1) > 6).mean() > 0.05
