import json
import shutil

import numpy as np
import pytest
from shapes import fillpoly_silhouette

from mesh_ops import DRDecoder
from mgt.config import from_dict
from mgt.data.dataset import ShardDataset
from mgt.data.generate import GenerateConfig, generate_split, synthesize
from mgt.data.registered import RegisteredDataset, export_registered
from mgt.render.camera import Camera

SMALL = dict(width=64, height=64, shard_size=2)


@pytest.fixture
def data(tiny_data):
    """The shared data set (conftest ``tiny_data``); its ``test`` split: 3 samples, shards of 2, seed 5."""
    return tiny_data


def test_same_seed_gives_the_identical_sample(body):
    cfg = GenerateConfig(**SMALL)
    a, meta_a = synthesize(body, cfg, 11, "train", 4)
    b, meta_b = synthesize(body, cfg, 11, "train", 4)
    assert meta_a == meta_b
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    c, _ = synthesize(body, cfg, 11, "train", 5)
    assert not np.array_equal(a["gt_vertices"], c["gt_vertices"])


def test_split_layout_manifest_and_loader(data, body):
    m = json.loads((data / "test" / "manifest.json").read_text())
    assert m["template_hash"] == body.template_hash() and [s["count"] for s in m["shards"]] == [2, 1]
    ds = ShardDataset(data, "test")
    assert len(ds) == 3
    item = ds[2]
    assert item["image"].shape == (3, 64, 64) and item["dr_gt"].shape == (body.n_vertices, 9)
    assert int(item["index"]) == 2


def test_ground_truth_is_in_template_topology_and_dr_rebuilds_it(data, body):
    ds = ShardDataset(data, "test")
    s = ds.raw(0)
    rec = DRDecoder(body.template_vertices, body.faces)
    gt = s["gt_vertices"].astype(np.float64)
    out = rec.decode(s["dr_gt"].astype(np.float64), translation=gt.mean(0))
    assert np.abs(out - gt).max() < 1e-3  # float32 storage of the DR
    est = s["est_body_vertices"].astype(np.float64)
    assert np.abs(rec.decode(s["dr_est"].astype(np.float64), translation=est.mean(0)) - est).max() < 1e-3
    # the clothed mesh differs from the body by garment offsets (bounded), not by a different pose
    d = np.linalg.norm(gt - s["gt_body_vertices"], axis=1)
    assert d.max() <= 0.25 * 1.01 and d.mean() > 1e-3


def test_mask_matches_the_projected_ground_truth(data, body):
    ds = ShardDataset(data, "test")
    for i in range(len(ds)):
        s = ds.raw(i)
        cam = Camera(K=s["K"], R=s["R"], t=s["t"], width=64, height=64)
        ref = fillpoly_silhouette(cam, s["gt_vertices"].astype(np.float64), body.faces, 15)
        mask = s["mask"].astype(bool)
        iou = (mask & ref).sum() / (mask | ref).sum()
        assert iou >= 0.98, (i, iou)
        assert mask.sum() > 200  # the person fills a good part of the image


def test_resume_and_workers_give_the_same_data(data, tiny_data_config, tmp_path):
    cfg = tiny_data_config
    root = tmp_path / "again"
    generate_split(root, "test", 3, seed=5, cfg=cfg, workers=2, progress=False)
    shutil.rmtree(root / "test" / "shard_00001")  # as if interrupted before the last shard
    (root / "test" / "shard_00001.tmp-x").mkdir()  # a half-written leftover
    m = generate_split(root, "test", 3, seed=5, cfg=cfg, workers=1, progress=False)
    assert m["last_run"]["generated"] == 1 and not (root / "test" / "shard_00001.tmp-x").exists()
    a, b = ShardDataset(data, "test"), ShardDataset(root, "test")
    for i in range(3):
        for k, v in a.raw(i).items():
            if k != "meta":
                np.testing.assert_array_equal(v, b.raw(i)[k], err_msg=k)
    with pytest.raises(ValueError, match="other settings"):
        generate_split(root, "test", 3, seed=6, cfg=cfg, workers=1, progress=False)


def test_a_larger_count_extends_a_split_whose_last_shard_was_short(data, tiny_data_config, tmp_path):
    """1 sample (one short shard of 2), then 3: the short shard is made again whole and a new one added, the same
    samples as a split made with 3 at once; a smaller count afterwards keeps what is there."""
    cfg = tiny_data_config
    root = tmp_path / "grow"
    generate_split(root, "test", 1, seed=5, cfg=cfg, workers=1, progress=False)
    m = generate_split(root, "test", 3, seed=5, cfg=cfg, workers=1, progress=False)
    assert [s["count"] for s in m["shards"]] == [2, 1] and m["last_run"]["generated"] == 3
    a, b = ShardDataset(data, "test"), ShardDataset(root, "test")
    assert len(b) == 3
    for i in range(3):
        np.testing.assert_array_equal(a.raw(i)["image"], b.raw(i)["image"])
    m = generate_split(root, "test", 2, seed=5, cfg=cfg, workers=1, progress=False)
    assert m["last_run"]["generated"] == 0 and len(ShardDataset(root, "test")) == 3


def test_corrupt_shard_is_reported_with_its_file(data, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(data, root)
    (root / "test" / "shard_00000" / "dr_gt.npy").write_bytes(b"garbage")
    ds = ShardDataset(root, "test")
    with pytest.raises(ValueError, match=r"shard_00000/dr_gt\.npy"):
        ds[0]
    with pytest.raises(FileNotFoundError, match="no split folder"):
        ShardDataset(root, "nope")


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="width/height"):
        GenerateConfig(width=4)
    with pytest.raises(ValueError, match="unknown key"):
        from_dict(GenerateConfig, {"widht": 3})


def test_registered_export_and_loader(data, body, tmp_path):
    ds = ShardDataset(data, "test")
    samples = [ds.raw(0), ds.raw(1)]
    folder = export_registered(samples, tmp_path / "reg", body.faces)
    reg = RegisteredDataset(folder)
    assert len(reg) == 2
    item = reg.raw(1)
    np.testing.assert_allclose(item["gt_vertices"], samples[1]["gt_vertices"], atol=1e-6)
    np.testing.assert_allclose(item["est_body_vertices"], samples[1]["est_body_vertices"], atol=1e-5)
    np.testing.assert_array_equal(item["image"], samples[1]["image"])
    np.testing.assert_allclose(item["K"], samples[1]["K"])
    t = reg[0]
    assert t["image"].shape == (3, 64, 64) and t["dr_gt"].shape == (body.n_vertices, 9)


def test_registered_bad_inputs_name_the_file(data, body, tmp_path):
    import trimesh

    ds = ShardDataset(data, "test")
    folder = export_registered([ds.raw(0)], tmp_path / "reg", body.faces)
    (folder / "bodies" / "0000.json").rename(folder / "bodies" / "x.json")
    with pytest.raises(FileNotFoundError, match=r"bodies/0000\.json: missing"):
        RegisteredDataset(folder)
    (folder / "bodies" / "x.json").write_text("{not json")
    (folder / "bodies" / "x.json").rename(folder / "bodies" / "0000.json")
    with pytest.raises(ValueError, match=r"0000\.json"):
        RegisteredDataset(folder).raw(0)
    mesh = trimesh.load(folder / "meshes" / "0000.ply", process=False)
    trimesh.Trimesh(mesh.vertices[:-1], mesh.faces[:10], process=False).export(folder / "meshes" / "0000.ply")
    with pytest.raises(ValueError, match=r"0000\.ply: 13347 vertices, the template has 13348"):
        RegisteredDataset(folder).raw(0)
    trimesh.Trimesh(mesh.vertices, mesh.faces[:, ::-1], process=False).export(folder / "meshes" / "0000.ply")
    with pytest.raises(ValueError, match="faces differ from the template"):
        RegisteredDataset(folder).raw(0)
    (folder / "cameras.json").write_text(json.dumps({"0000": {"K": [[1, 0], [0, 1]]}}))
    with pytest.raises(ValueError, match=r"camera K must be a finite array of shape \(3, 3\)"):
        RegisteredDataset(folder)
    (folder / "images" / "0000.png").write_bytes(b"not an image")
    (folder / "cameras.json").write_text(json.dumps({"default": {"K": np.eye(3).tolist()}}))
    with pytest.raises(ValueError, match=r"0000\.png: not a readable image"):
        RegisteredDataset(folder).raw(0)


_SAMPLE_IN_FRESH_PROCESS = """
import sys
import numpy as np
from mgt.body import get_body_model
from mgt.data.generate import GenerateConfig, synthesize

out, warm = sys.argv[1], sys.argv[2] == "warm"
cfg = GenerateConfig(width=64, height=64, supersample=1)
body = get_body_model("anny")
if warm:  # touch every cache and global generator a sample could (wrongly) depend on
    import random

    import torch
    import trimesh

    from mgt.render.camera import Camera
    from mgt.render.raycast import render

    sphere = trimesh.creation.icosphere(2)
    cam = Camera(K=[[60.0, 0, 31.5], [0, 60.0, 31.5], [0, 0, 1]], R=np.eye(3), t=[0.0, 0.0, 3.0], width=64, height=64)
    render(sphere.vertices, sphere.faces, cam, vertex_colors=np.full((len(sphere.vertices), 3), 0.3))
    synthesize(body, cfg, 99, "val", 1)  # another sample first (other seed, split and index)
    np.random.seed(1)
    torch.manual_seed(1)
    random.seed(1)
arrays, meta = synthesize(body, cfg, 7, "train", 2)
np.savez(out, **arrays)
"""


def test_sample_is_a_pure_function_of_seed_split_index_and_config(tmp_path):
    """A sample is bit-identical in a fresh process and in one that has rendered other things first."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    files = {mode: tmp_path / f"{mode}.npz" for mode in ("fresh", "warm")}
    procs = [subprocess.Popen([sys.executable, "-c", _SAMPLE_IN_FRESH_PROCESS, str(f), mode], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for mode, f in files.items()]  # both at once: independent processes
    for proc in procs:
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-3000:]
    a, b = np.load(files["fresh"]), np.load(files["warm"])
    assert set(a.files) == set(b.files) >= {"image", "mask", "normal", "depth", "dr_gt", "dr_est", "gt_vertices"}
    for k in a.files:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        assert a[k].tobytes() == b[k].tobytes(), f"{k} differs between a fresh and a used process"
