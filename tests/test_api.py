"""mgt.Reconstructor / mgt reconstruct: inputs, crop geometry, outputs, exports and bad input."""

import json

import numpy as np
import pytest
import torch
from test_template_regression import PINNED

from mesh_ops.topology import faces_hash
from mgt.inference.api import BODY_FILL, Reconstructor, crop_to_body
from mgt.inference.inputs import DEFAULT_FOV_DEG, body_vertices, read_camera
from mgt.model import MGTNet, ModelConfig
from mgt.render.camera import Camera

SMALL = dict(width=4, latent=8, heads=2, norm="instance", afen_width=4)


@pytest.fixture
def sample(tiny_sample):
    """A generated 64 x 64 sample (the session's shared ``tiny_data``)."""
    return tiny_sample


def _recon(body, scale=0.01, seed=0):
    torch.manual_seed(seed)
    model = MGTNet(ModelConfig(**SMALL, out_init_scale=scale), body.template_vertices, body.faces)
    return Reconstructor(model, body)


def _camera(s):
    return {"K": s["K"].tolist(), "R": s["R"].tolist(), "t": s["t"].tolist()}


def test_identity_network_returns_the_input_body(body, sample):
    """With the last layers zeroed the network is the identity on the DR: output = body estimate."""
    recon = _recon(body, scale=0.0)
    est = sample["est_body_vertices"].astype(np.float64)
    out = recon.reconstruct(sample["image"], est, camera=_camera(sample))
    assert out.vertices.shape == (body.n_vertices, 3)
    assert faces_hash(out.faces) == PINNED["faces_hash"]  # the template's faces, unchanged (not just body.faces)
    assert np.abs(out.vertices - est).max() < 2e-4  # float32 network path, exact DR encode
    assert len(out.blocks) == 2 and np.array_equal(out.blocks[-1], out.vertices)
    assert set(out.timings) >= {"body", "encode", "network", "total"}


def test_crop_frames_the_body_and_keeps_projections_exact(body, sample, rng):
    img = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    cam = Camera(K=[[150.0, 0, 70.0], [0, 150.0, 64.0], [0, 0, 1]], R=sample["R"], t=sample["t"], width=160,
                 height=120)
    verts = sample["est_body_vertices"].astype(np.float64)
    crop, K = crop_to_body(img, cam, verts, size=64)
    assert crop.shape == (64, 64, 3)
    c = Camera(K=K, R=cam.R, t=cam.t, width=64, height=64)
    uv, _ = c.project(verts)
    span = (uv.max(0) - uv.min(0)).max()
    np.testing.assert_allclose(span, BODY_FILL * 64, rtol=1e-9)  # the body's extent fills BODY_FILL of the side
    np.testing.assert_allclose((uv.max(0) + uv.min(0)) / 2, [31.5, 31.5], atol=1e-9)  # centred
    # a crop pixel shows the image at the corresponding point: map crop pixel centres back and compare
    a = K @ np.linalg.inv(cam.K)  # crop = a * image (an axis-aligned scale + shift)
    u0, v0 = (np.array([20.0, 40.0]) - a[:2, 2]) / np.diag(a)[:2]
    assert 0 <= u0 < 159 and 0 <= v0 < 119, (u0, v0)  # the checked pixel lies inside the image
    import cv2

    ref = cv2.getRectSubPix(img.astype(np.float32), (1, 1), (float(u0), float(v0)))[0, 0]
    assert np.abs(crop[40, 20].astype(np.float64) - ref).max() <= 60  # area-averaged random pixels


def test_default_camera_is_the_documented_fov_guess():
    cam = read_camera(None, 200, 100)
    assert cam.fov_deg[0] == pytest.approx(DEFAULT_FOV_DEG)
    assert np.array_equal(cam.R, np.eye(3)) and np.array_equal(cam.t, np.zeros(3))
    assert read_camera({"fov_deg": 60}, 200, 100).fov_deg[0] == pytest.approx(60)
    assert read_camera({"focal_px": 123.0}, 200, 100).K[0, 0] == 123.0


def test_body_inputs_agree(body, tmp_path):
    from mgt.io import save_mesh

    p = body.default_params(1)
    p.bone_rotations[0, 5] = torch.tensor([0.3, 0.0, 0.1], dtype=p.bone_rotations.dtype)
    v = body.pose(p)[0].numpy()
    d = {k: val[0] for k, val in p.to_dict().items()}
    (tmp_path / "b.json").write_text(json.dumps(d))
    (tmp_path / "v.json").write_text(json.dumps({"vertices": v.tolist()}))
    save_mesh(tmp_path / "b.ply", v, body.faces)
    for src in (p, d, tmp_path / "b.json", tmp_path / "v.json", tmp_path / "b.ply", v):
        np.testing.assert_allclose(body_vertices(src, body), v, atol=1e-6)


@pytest.mark.parametrize("bad, match", [
    ({"phenotype": [0.5] * 6}, "missing keys"),
    ({"vertices": [[0, 0, 0]] * 10}, "13348"),
    ({"vertices": [[float("nan"), 0, 0]] * 13348}, "NaN"),
    ({"body_model": "smpl", "vertices": []}, "weights use 'anny'"),
    ("not a body", "mesh file|no such file"),
])
def test_bad_bodies_are_named(body, bad, match):
    with pytest.raises((ValueError, FileNotFoundError), match=match):
        body_vertices(bad, body, name="frame 3")


def test_wrong_topology_mesh_is_refused(body, tmp_path):
    import trimesh

    trimesh.creation.icosphere().export(tmp_path / "sphere.obj")
    with pytest.raises(ValueError, match="sphere.obj: not in the anny template topology"):
        body_vertices(tmp_path / "sphere.obj", body)


def test_bad_camera_and_image(tmp_path):
    (tmp_path / "cam.json").write_text("{ not json")
    with pytest.raises(ValueError, match="cam.json: malformed JSON"):
        read_camera(tmp_path / "cam.json", 10, 10)
    with pytest.raises(ValueError, match="does not match the image"):
        read_camera({"fov_deg": 40, "width": 11}, 10, 10)
    with pytest.raises(ValueError, match="rotation"):
        read_camera({"fov_deg": 40, "R": np.ones((3, 3)).tolist()}, 10, 10)
    from mgt.inference.inputs import read_image

    (tmp_path / "x.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="x.png: not a readable image"):
        read_image(tmp_path / "x.png")


def test_save_writes_all_exports_with_the_template_order(body, sample, tmp_path):
    import trimesh

    out = _recon(body).reconstruct(sample["image"], sample["est_body_vertices"], camera=_camera(sample),
                                   mask=sample["mask"])
    files = out.save(tmp_path / "o", image=sample["image"], mask=sample["mask"])
    assert {"obj", "ply", "glb", "overlay", "report"} <= set(files)
    for fmt in ("obj", "ply", "glb"):
        m = trimesh.load(files[fmt], process=False, force="mesh")
        np.testing.assert_allclose(m.vertices, out.vertices, atol=1e-5)
        assert np.array_equal(m.faces, body.faces), f"{fmt} export changed the face order"
    colors = trimesh.load(files["ply"], process=False).visual.vertex_colors[:, :3]
    assert colors.std() > 1  # sampled from the image, not one flat colour
    report = json.loads(files["report"].read_text())
    assert report["vertices"] == body.n_vertices and "network" in report["timings_s"]


def test_cli_reconstruct_and_errors(body, sample, tmp_path, capsys):
    import cv2

    from mgt.checkpoints import export_weights
    from mgt.cli import main
    from mgt.config import to_dict

    recon = _recon(body)
    ckpt = tmp_path / "ckpt.pt"
    torch.save({"model": recon.model.state_dict(), "model_config": to_dict(recon.model.cfg),
                "template": recon.model.topology, "config": {"body_model": "anny"}}, ckpt)
    weights = export_weights(ckpt, tmp_path / "w.pt")
    cv2.imwrite(str(tmp_path / "img.png"), cv2.cvtColor(sample["image"], cv2.COLOR_RGB2BGR))
    (tmp_path / "cam.json").write_text(json.dumps(_camera(sample)))
    (tmp_path / "body.json").write_text(json.dumps({"vertices": sample["est_body_vertices"].tolist()}))
    args = ["reconstruct", str(tmp_path / "img.png"), "--body", str(tmp_path / "body.json"), "--camera",
            str(tmp_path / "cam.json"), "--weights", str(weights), "--out", str(tmp_path / "out")]
    assert main(args) == 0
    demo = ["demo", "--weights", str(weights), "--image", str(tmp_path / "img.png"), "--body",
            str(tmp_path / "body.json"), "--camera", str(tmp_path / "cam.json"), "--out", str(tmp_path / "demo")]
    assert main(demo) == 0 and (tmp_path / "demo" / "demo.png").is_file()
    before = {p.name: p.read_bytes() for p in (tmp_path / "out").iterdir()}
    assert {"reconstruction.obj", "reconstruction.ply", "reconstruction.glb", "reconstruction_overlay.png",
            "reconstruction.json"} <= set(before)
    (tmp_path / "body.json").write_text(json.dumps({"vertices": [[0, 0, 0]]}))
    assert main(args) == 2
    assert "body.json" in capsys.readouterr().err
    after = {p.name: p.read_bytes() for p in (tmp_path / "out").iterdir()}
    assert after == before  # the failed run left the earlier outputs intact and no temporary files


def test_refine_uses_the_configs_fixed_vertex_groups(body, sample):
    """``RefineConfig.exclude`` decides which vertices stay fixed (it used to be ignored for the defaults)."""
    from mgt.fitting.refine import RefineConfig, fixed_vertices

    recon = _recon(body)
    out = recon.reconstruct(sample["image"], sample["est_body_vertices"], camera=_camera(sample))
    normals = sample["normal"].astype(np.float64) / 127.0
    face_hand = fixed_vertices(body, ("face", "hand"))

    def moved(exclude):
        r = recon.refine(out, sample["image"], mask=sample["mask"], normals=normals,
                         cfg=RefineConfig(iterations=3, exclude=exclude))
        return np.abs(r.vertices - out.vertices).max(axis=1) > 0

    default = moved(("face", "hand"))
    assert default.any() and not default[face_hand].any()
    free = moved(())
    assert free[face_hand].any()  # nothing fixed: face and hand vertices move too
    head = fixed_vertices(body, ("head",))
    assert not moved(("head",))[head].any()
    with pytest.raises(ValueError, match="unknown vertex group 'nope'"):
        moved(("nope",))
    given = recon.refine(out, sample["image"], mask=sample["mask"], normals=normals).refine_info
    assert given["smooth_weight"] == RefineConfig.for_given_map().smooth_weight  # the caller's map: weaker priors
    assert given["levels"] == [2, 1] and given["after"]["total"] < given["before"]["total"]  # coarse levels too


def test_mask_reading_network_gets_the_cropped_mask(body, sample):
    """A ``mask_input`` network needs a mask; the API crops it like the image, so a changed mask changes the output."""
    torch.manual_seed(0)
    model = MGTNet(ModelConfig(**SMALL, out_init_scale=1.0, mask_input=True), body.template_vertices, body.faces)
    recon = Reconstructor(model, body)
    assert recon.needs_mask and not _recon(body).needs_mask
    est = sample["est_body_vertices"].astype(np.float64)
    mask = sample["mask"] > 0
    prepared = recon.prepare(sample["image"], est, camera=_camera(sample), mask=mask)
    crop_mask = prepared["mask_crop"]
    assert crop_mask.shape == (recon.input_size, recon.input_size)
    # the cropped mask lies where the cropped image's person lies: the body's projection into the crop is inside it
    c = Camera(K=prepared["K"], R=sample["R"], t=sample["t"], width=recon.input_size, height=recon.input_size)
    uv, _ = c.project(sample["gt_body_vertices"].astype(np.float64))
    ij = np.clip(np.round(uv).astype(int), 0, recon.input_size - 1)
    assert crop_mask[ij[:, 1], ij[:, 0]].mean() > 0.9
    a = recon.reconstruct(sample["image"], est, camera=_camera(sample), mask=mask, fit=False)
    b = recon.reconstruct(sample["image"], est, camera=_camera(sample), mask=np.ones_like(mask), fit=False)
    assert np.isfinite(a.vertices).all() and np.abs(a.vertices - b.vertices).max() > 1e-5


def test_mask_for_body_picks_the_person_the_body_lies_on(monkeypatch, body, sample):
    """Without a mask a mask-reading network uses the detected person covering the body (fakes for the detector)."""
    from types import SimpleNamespace

    import mgt.detect.detector as det
    from mgt.inference.photo import mask_for_body

    cam = read_camera(_camera(sample), 64, 64)
    verts = sample["gt_body_vertices"].astype(np.float64)
    right = sample["mask"] > 0
    other = np.zeros_like(right)
    other[:4, :4] = True
    people = [SimpleNamespace(binary_mask=lambda m=m: m) for m in (other, right)]
    monkeypatch.setattr(det, "PoseDetector", lambda: None)
    monkeypatch.setattr(det, "detect_people", lambda *a, **k: people)
    assert mask_for_body(sample["image"], cam, verts) is right
    monkeypatch.setattr(det, "detect_people", lambda *a, **k: people[:1])
    with pytest.raises(ValueError, match="no detected person covers the body"):
        mask_for_body(sample["image"], cam, verts)
    monkeypatch.setattr(det, "detect_people", lambda *a, **k: [])
    with pytest.raises(ValueError, match="no person found"):
        mask_for_body(sample["image"], cam, verts, name="photo.jpg")


def test_mask_reading_network_without_a_mask_falls_back_to_the_body_outline(monkeypatch, caplog, body, sample):
    """Nobody detected under the body: the network reads the body's own silhouette, with a warning, not an error."""
    import mgt.detect.detector as det

    monkeypatch.setattr(det, "PoseDetector", lambda: None)
    monkeypatch.setattr(det, "detect_people", lambda *a, **k: [])
    torch.manual_seed(0)
    model = MGTNet(ModelConfig(**SMALL, mask_input=True), body.template_vertices, body.faces)
    recon = Reconstructor(model, body)
    est = sample["est_body_vertices"].astype(np.float64)
    with caplog.at_level("WARNING"):
        out = recon.reconstruct(sample["image"], est, camera=_camera(sample))
    assert "silhouette instead" in caplog.text and np.isfinite(out.vertices).all()
    assert "detect_mask" in out.timings and out.fit_info is None  # no user mask: no fit
