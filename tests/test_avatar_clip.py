"""mgt.avatar.clip_texture: one atlas from several frames of a clip, the textured sequence GLB, and the de-lighting
option of mgt.avatar.texture.bake_texture."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from mgt.avatar.clip_texture import (
    ClipSampler,
    bake_clip_texture,
    choose_frames,
    clip_texture_from_video,
    read_textured_sequence_glb,
    write_clip_sequence,
    write_textured_sequence_glb,
)
from mgt.avatar.texture import bake_texture, fit_shading, mirror_map, sample_texture, shading_ratio
from mgt.avatar.uv import split_seams, template_corner_uvs

ROOT = Path(__file__).resolve().parents[1]
VALIDATOR = ROOT / ".tools" / "node_modules" / "gltf-validator"
needs_validator = pytest.mark.skipif(shutil.which("node") is None or not VALIDATOR.is_dir(),
                                     reason="the Khronos glTF validator needs node and .tools/node_modules/"
                                            "gltf-validator (run scripts/install_clients.sh)")
SIZE = 256  # atlas side in these tests


def _albedo(body):
    tv = body.template_vertices
    return np.stack([0.5 + 0.4 * np.sin(tv[:, 2] * 12), 0.5 + 0.4 * np.sin(tv[:, 0] * 9 + 1),
                     0.5 + 0.4 * np.cos(tv[:, 1] * 11)], axis=1)


def _shot(verts, faces, cam, colors):
    """Unlit render of per-vertex ``colors``: (image uint8, mask, face ids, barycentrics)."""
    from mgt.render.raycast import render

    shot = render(verts, faces, cam, supersample=1)
    fid = np.maximum(shot.face_id, 0)
    col = np.einsum("hwk,hwkc->hwc", shot.bary.astype(np.float64), colors[faces[fid]])
    img = (np.where(shot.mask[..., None], col, 0.0) * 255 + 0.5).astype(np.uint8)
    return img, shot.mask, shot.face_id, shot.bary.astype(np.float64)


@pytest.fixture(scope="module")
def clip(body):
    """A person turning on the spot: 4 frames at 0, 90, 180, 270 degrees about the vertical, one fixed camera."""
    from mgt.render.camera import Camera

    p = body.default_params()
    p.translation[0] = torch.tensor([0.0, 0.0, 0.9])
    cam = Camera.look_at(eye=[0.0, -3.0, 0.9], target=[0.0, 0.0, 0.9], fov_deg=40, width=150, height=200)
    albedo = _albedo(body)
    frames, shots = [], []
    for deg in (0, 90, 180, 270):
        p.global_orient[0] = torch.tensor([0.0, 0.0, np.radians(deg)])
        with torch.no_grad():
            v = body.pose(p)[0].numpy()
        frames.append(v)
        shots.append(_shot(v, body.faces, cam, albedo))
    return {"frames": np.stack(frames), "camera": cam, "shots": shots, "albedo": albedo,
            "corner_uv": template_corner_uvs(body), "mirror": mirror_map(body.template_vertices)}


def _psnr(texture, corner_uv, shot):
    img, mask, fid, bary = shot
    uv = np.einsum("kc,kcd->kd", bary[mask], corner_uv[fid[mask]])
    got = sample_texture(texture, uv)
    return 10 * np.log10(1.0 / np.mean((got - img[mask] / 255.0) ** 2))


def test_clip_texture_sees_all_round(body, clip):
    """Baked from the 4 turned frames, each frame's re-render matches it (>= 25 dB), the back included, where one
    frame's texture only guesses the back; nothing is left unbaked."""
    cu, cam = clip["corner_uv"], clip["camera"]
    images = [s[0] for s in clip["shots"]]
    masks = [s[1] for s in clip["shots"]]
    tex, rep = bake_clip_texture(clip["frames"], body.faces, cu, [cam] * 4, images, masks, size=SIZE,
                                 mirror=clip["mirror"])
    single, rep1 = bake_texture(clip["frames"][0], body.faces, cu, cam, images[0], masks[0], size=SIZE,
                                mirror=clip["mirror"])
    assert tex.shape == (SIZE, SIZE, 3) and tex.dtype == np.uint8
    assert rep["seen"] > 0.8 > rep1["seen"] and rep["unreached"] == 0.0
    assert len(rep["frame_share"]) == 4 and all(s > 0.1 for s in rep["frame_share"])
    assert abs(sum(rep["frame_share"]) - 1.0) < 1e-9
    back = clip["shots"][2]
    p_clip, p_single = _psnr(tex, cu, back), _psnr(single, cu, back)
    assert p_clip >= 25.0 and p_clip > p_single + 3.0, (p_clip, p_single)
    for shot in clip["shots"]:
        assert _psnr(tex, cu, shot) >= 25.0
    blend, rep_b = bake_clip_texture(clip["frames"], body.faces, cu, [cam] * 4, images, masks, size=SIZE,
                                     mirror=clip["mirror"], mode="blend")
    assert rep_b["mode"] == "blend" and _psnr(blend, cu, back) >= 25.0
    # one frame: the clip bake is the single-photo bake
    one, _ = bake_clip_texture(clip["frames"][:1], body.faces, cu, [cam], images[:1], masks[:1], size=SIZE,
                               mirror=clip["mirror"])
    np.testing.assert_array_equal(one, single)


def test_clip_sampler_picks_the_squarest_frame():
    """Two frames see the same point, at 60 and 10 degrees: ``best`` takes the second's colour, ``blend`` weights
    cos^power."""

    class Fixed:
        def __init__(self, colour, cos):
            self.colour, self.cos = colour, cos

        def __call__(self, tri, bary, min_facing):
            k = len(tri)
            return (np.tile(self.colour, (k, 1)), np.full(k, self.cos >= min_facing), np.full(k, self.cos),
                    np.zeros((k, 3)))

    a, b = Fixed([1.0, 0.0, 0.0], np.cos(np.radians(60))), Fixed([0.0, 1.0, 0.0], np.cos(np.radians(10)))
    tri, bary = np.zeros((2, 3), np.int64), np.tile([1.0, 0, 0], (2, 1))
    col, seen = ClipSampler([a, b])(tri, bary, 0.15)
    np.testing.assert_array_equal(col, [[0, 1, 0], [0, 1, 0]])
    assert seen.all()
    s = ClipSampler([a, b], mode="blend", power=2.0)
    col, _ = s(tri, bary, 0.15)
    wa, wb = 0.5 ** 2, np.cos(np.radians(10)) ** 2
    np.testing.assert_allclose(col[0], [wa / (wa + wb), wb / (wa + wb), 0.0])
    assert list(s.last_frame) == [1, 1]
    col, seen = ClipSampler([a, b])(tri, bary, 0.99)  # neither passes
    assert not seen.any()
    with pytest.raises(ValueError, match="mode"):
        ClipSampler([a], mode="max")


def test_choose_frames_prefers_new_views(body, clip):
    """Of the turning clip and copies of its first frame, the greedy choice takes the distinct views first."""
    cam = clip["camera"]
    fr = clip["frames"]
    seq = np.stack([fr[0], fr[0], fr[1], fr[0], fr[2], fr[0], fr[3], fr[0]])
    picked = choose_frames(seq, body.faces, [cam] * len(seq), count=4)
    views = {tuple(np.round(seq[i][0], 6)) for i in picked}
    assert len(picked) == 4 and len(views) == 4
    assert list(choose_frames(seq[:1], body.faces, [cam], count=3)) == [0]
    with pytest.raises(ValueError, match="cameras"):
        choose_frames(seq, body.faces, [cam], count=2)


def test_clip_texture_from_video(body, clip, tmp_path):
    """Frames written to a video file and read back: the texture is baked from the chosen frames."""
    import cv2

    path = tmp_path / "clip.avi"
    cam = clip["camera"]
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (cam.width, cam.height))
    assert w.isOpened()
    for s in clip["shots"]:
        w.write(cv2.cvtColor(s[0], cv2.COLOR_RGB2BGR))
    w.release()
    tex, rep = clip_texture_from_video(path, clip["frames"], body.faces, clip["corner_uv"], [cam] * 4, count=4,
                                       size=SIZE, mirror=clip["mirror"])
    assert rep["frame_indices"] == [0, 1, 2, 3] and rep["seen"] > 0.7
    assert _psnr(tex, clip["corner_uv"], clip["shots"][2]) >= 20.0  # MJPEG-compressed frames, no mask
    with pytest.raises(FileNotFoundError):
        clip_texture_from_video(tmp_path / "none.mp4", clip["frames"], body.faces, clip["corner_uv"], [cam] * 4)
    # the video writer's one call: texture + textured sequence GLB
    out, rep2 = write_clip_sequence(tmp_path / "sequence_textured.glb", path, clip["frames"], body.faces, [cam] * 4,
                                    fps=10, body=body, count=4, size=SIZE)
    got = read_textured_sequence_glb(out)
    assert got["frames"].shape[0] == 4 and got["texture"].shape == (SIZE, SIZE, 3)
    assert got["extras"]["texture"]["frame_indices"] == [0, 1, 2, 3] and rep2["seconds"] > 0
    with pytest.raises(ValueError, match="template faces"):
        write_clip_sequence(tmp_path / "x.glb", path, clip["frames"], body.faces[:-1], [cam] * 4, fps=10, body=body)


def test_bad_clip_inputs(body, clip):
    cu, cam = clip["corner_uv"], clip["camera"]
    images = [s[0] for s in clip["shots"]]
    with pytest.raises(ValueError, match="cameras / images"):
        bake_clip_texture(clip["frames"], body.faces, cu, [cam] * 3, images)
    with pytest.raises(ValueError, match="frames_vertices"):
        bake_clip_texture(clip["frames"][0], body.faces, cu, [cam], images[:1])
    with pytest.raises(ValueError, match="frame 1: image"):
        bake_clip_texture(clip["frames"][:2], body.faces, cu, [cam] * 2, [images[0], images[1][:10]])
    with pytest.raises(ValueError, match="masks"):
        bake_clip_texture(clip["frames"], body.faces, cu, [cam] * 4, images, masks=[None])
    bad = clip["frames"].copy()
    bad[1, 5, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        bake_clip_texture(bad, body.faces, cu, [cam] * 4, images)


# ------------------------------------------------------------------------------------ the textured sequence GLB


def test_textured_sequence_glb_round_trip(body, clip, tmp_path):
    """Every frame, the UVs (seams split as the avatar's) and the texture come back exactly (float32)."""
    frames = clip["frames"][:3]
    cu = clip["corner_uv"]
    tex = (np.random.default_rng(0).random((64, 64, 3)) * 255).astype(np.uint8)
    path = write_textured_sequence_glb(tmp_path / "seq.glb", body.faces, frames, cu, tex, fps=12.5,
                                       extras={"texture": {"seen": 0.5}})
    got = read_textured_sequence_glb(path)
    source, uv, faces = split_seams(body.faces, cu, body.n_vertices)
    assert got["frames"].shape == (3, len(source), 3)
    np.testing.assert_allclose(got["frames"], frames[:, source], atol=1e-6)  # float32: 1 micrometre
    np.testing.assert_array_equal(got["faces"], faces)
    np.testing.assert_allclose(got["uv"], uv, atol=1e-7)
    np.testing.assert_array_equal(got["texture"], tex)
    assert got["fps"] == 12.5 and got["extras"]["texture"] == {"seen": 0.5} and got["extras"]["frames"] == 3
    one = read_textured_sequence_glb(write_textured_sequence_glb(tmp_path / "one.glb", body.faces, frames[:1], cu,
                                                                 tex))
    assert one["frames"].shape == (1, len(source), 3)
    mm = np.lib.format.open_memmap(tmp_path / "seq.npy", mode="w+", dtype=np.float32, shape=frames.shape)
    mm[:] = frames
    mm.flush()
    again = read_textured_sequence_glb(write_textured_sequence_glb(tmp_path / "mm.glb", body.faces, mm, cu, tex))
    np.testing.assert_allclose(again["frames"], got["frames"], atol=1e-6)


@needs_validator
def test_textured_sequence_glb_passes_the_validator(body, clip, tmp_path):
    tex = (np.random.default_rng(1).random((64, 64, 3)) * 255).astype(np.uint8)
    paths = [write_textured_sequence_glb(tmp_path / "seq.glb", body.faces, clip["frames"], clip["corner_uv"], tex),
             write_textured_sequence_glb(tmp_path / "one.glb", body.faces, clip["frames"][:1], clip["corner_uv"],
                                         tex)]
    run = subprocess.run(["node", str(ROOT / "scripts" / "gltf_validate.js"), *map(str, paths)],
                         capture_output=True, text=True, timeout=120)
    reports = [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]
    assert len(reports) == 2, run.stdout + run.stderr
    for r in reports:
        assert r["errors"] == 0, r["messages"]
        assert r["warnings"] == 0, r["messages"]


def test_textured_sequence_glb_bad_inputs(body, clip, tmp_path):
    frames, cu = clip["frames"][:2], clip["corner_uv"]
    tex = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match=r"\.glb"):
        write_textured_sequence_glb(tmp_path / "x.gltf", body.faces, frames, cu, tex)
    with pytest.raises(ValueError, match="corner_uv"):
        write_textured_sequence_glb(tmp_path / "x.glb", body.faces, frames, cu[:10], tex)
    with pytest.raises(ValueError, match="texture"):
        write_textured_sequence_glb(tmp_path / "x.glb", body.faces, frames, cu, tex.astype(np.float32))
    with pytest.raises(ValueError, match="fps"):
        write_textured_sequence_glb(tmp_path / "x.glb", body.faces, frames, cu, tex, fps=0)
    bad = frames.copy()
    bad[1, 0, 0] = np.inf
    with pytest.raises(ValueError, match=r"frames\[1\]"):
        write_textured_sequence_glb(tmp_path / "x.glb", body.faces, bad, cu, tex)
    assert not (tmp_path / "x.glb").exists()  # nothing half-written
    with pytest.raises(ValueError, match="faces"):
        write_textured_sequence_glb(tmp_path / "x.glb", body.faces + 10**6, frames, cu, tex)


# ------------------------------------------------------------------------------------ de-lighting (texture.py)


def test_fit_shading_recovers_a_linear_light():
    """Colours that are exactly albedo x an order-1 SH shading: the fit reproduces the shading, and the ratio
    divides it out (the albedo comes back up to its mean scale), clamped where it would blow up."""
    from mgt.render.lighting import sh_basis

    rng = np.random.default_rng(0)
    n = rng.normal(size=(400, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    coeffs = np.array([[2.0, 1.8, 1.5], [0.2, 0.1, 0.0], [0.5, 0.4, 0.3], [-0.1, 0.0, 0.1]])
    shading = sh_basis(n)[:, :4] @ coeffs
    got = fit_shading(shading, n, order=1, ridge=0.0)
    np.testing.assert_allclose(got, coeffs, atol=1e-9)
    ratio = shading_ratio(got, n, shading.mean(0), clamp=(0.01, 100.0))
    np.testing.assert_allclose(ratio * shading.mean(0), shading, rtol=1e-9)
    assert fit_shading(shading, n, order=2).shape == (9, 3)
    r = shading_ratio(got, -np.tile([0.0, 0.0, 1.0], (1, 1)), shading.mean(0), clamp=(0.5, 2.0))
    assert np.all((r >= 0.5) & (r <= 2.0))
    with pytest.raises(ValueError, match="order"):
        fit_shading(shading, n, order=3)
    with pytest.raises(ValueError, match="colors / normals"):
        fit_shading(shading[:3], n[:3])


def test_delight_divides_out_the_photos_shading(body, clip):
    """A flat grey body lit by a light from above-front: the de-lit texture's seen texels are nearly flat (the
    spread of the shading removed), its mean the photo's; ``relight`` keeps the seen texels as photographed."""
    from mesh_ops.normals import vertex_normals
    from mgt.render.camera import Camera
    from mgt.render.lighting import directional_sh, sh_irradiance

    cam = Camera.look_at(eye=[0.0, -3.0, 0.9], target=[0.0, 0.0, 0.9], fov_deg=40, width=300, height=400)
    v = clip["frames"][0]

    sh = directional_sh([0.0, -0.6, 0.8], power=1.0, softness=0.3)
    shade = sh_irradiance(vertex_normals(v, body.faces), sh) / np.pi
    colours = 0.1 + 0.8 * shade / shade.max()  # albedo 0.8 (grey) times the shading, unclipped
    img, mask, fid, bary = _shot(v, body.faces, cam, colours)
    cu = clip["corner_uv"]
    plain, rp = bake_texture(v, body.faces, cu, cam, img, mask, size=SIZE)
    flat, rd = bake_texture(v, body.faces, cu, cam, img, mask, size=SIZE, shading="delight", shading_order=2)
    relit, rr = bake_texture(v, body.faces, cu, cam, img, mask, size=SIZE, shading="relight", shading_order=2)
    uv = np.einsum("kc,kcd->kd", bary[mask], cu[fid[mask]])
    p, d, r = (sample_texture(t, uv) for t in (plain, flat, relit))
    # (the fit's R^2 is below 1 where silhouette samples blend the black background)
    assert rd["shading"] == "delight" and rd["shading_fit_r2"] > 0.6
    assert d.std() < 0.4 * p.std(), (d.std(), p.std())  # measured 0.039 against 0.136
    assert abs(d.mean() - p.mean()) < 0.05
    assert np.abs(r - p).mean() < 0.02  # relit: the seen texels as photographed
    assert rp["seen_mean_rgb"] == rd["seen_mean_rgb"]  # the flat baseline's colour is the photo's
    with pytest.raises(ValueError, match="shading"):
        bake_texture(v, body.faces, cu, cam, img, mask, size=SIZE, shading="unlit")
    with pytest.raises(ValueError, match="shading_clamp"):
        bake_texture(v, body.faces, cu, cam, img, mask, size=SIZE, shading="delight", shading_clamp=(2.0, 3.0))
