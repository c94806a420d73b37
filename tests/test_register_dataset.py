"""``mgt register-dataset``: a folder of scans into the registered-data layout; bad scans named; resumable."""

from __future__ import annotations

import numpy as np
import torch
import trimesh


def test_register_dataset_writes_skips_and_resumes(tmp_path, monkeypatch, capsys):
    from test_register import _fast_cfg

    from mgt.body import get_body_model
    from mgt.cli.main import main
    from mgt.data.registered import RegisteredDataset
    from mgt.registration import pipeline

    body = get_body_model("anny")
    with torch.no_grad():
        v = body.pose(body.default_params())[0].numpy()
    scans = tmp_path / "scans"
    scans.mkdir()
    trimesh.Trimesh(100.0 * v, body.faces, process=False).export(scans / "a.ply")  # centimetres
    (scans / "b.obj").write_bytes(b"")  # an empty file: named, the others go on
    real = pipeline.register
    monkeypatch.setattr(pipeline, "register", lambda *a, **k: real(*a, **{**k, "cfg": _fast_cfg()}))
    import mgt.registration as reg_pkg

    monkeypatch.setattr(reg_pkg, "register", pipeline.register, raising=False)
    out = tmp_path / "out"
    assert main(["register-dataset", str(scans), "--out", str(out), "--up", "z", "--no-progress"]) == 0
    io = capsys.readouterr()
    assert "b: not registered" in io.err and "empty" in io.err
    assert "1 scans registered, 1 failed" in io.out
    ds = RegisteredDataset(out)
    assert len(ds) == 1 and ds.raw(0)["gt_vertices"].shape == v.shape
    assert np.abs(ds.raw(0)["gt_vertices"] - v).mean() < 0.05  # metres, in the scan's axes
    # a rerun skips the finished sample (and tries the failed one again)
    stamp = (out / "meshes" / "a.ply").stat().st_mtime_ns
    # (exit code 1: every scan this run tried failed)
    assert main(["register-dataset", str(scans), "--out", str(out), "--up", "z", "--no-progress"]) == 1
    assert "0 scans registered, 1 failed" in capsys.readouterr().out
    assert (out / "meshes" / "a.ply").stat().st_mtime_ns == stamp


def test_registered_scans_round_trip_into_training_and_evaluation(tmp_path, monkeypatch, capsys):
    """Scans registered by ``mgt register-dataset`` into DIR/train and DIR/val are what ``mgt train data=DIR``
    fine-tunes on and what ``mgt evaluate DIR --split val`` scores (no ground-truth body there: no upper bound)."""
    import json

    from test_register import _fast_cfg

    from mgt.body import get_body_model
    from mgt.cli.main import main
    from mgt.registration import pipeline

    body = get_body_model("anny")
    rng = np.random.default_rng(0)
    p = body.default_params(6)
    knees = [body.bone_labels.index(n) for n in ("lowerleg01.L", "lowerleg01.R", "lowerarm01.L")]
    p.bone_rotations[:, knees, 0] = torch.from_numpy(rng.uniform(0.0, 0.6, size=(6, 3)))
    with torch.no_grad():
        verts = body.pose(p).numpy()
    for split, ids in (("train", range(4)), ("val", range(4, 6))):
        scans = tmp_path / "scans" / split
        scans.mkdir(parents=True)
        for k in ids:
            trimesh.Trimesh(verts[k], body.faces, process=False).export(scans / f"s{k}.ply")
    real = pipeline.register
    monkeypatch.setattr(pipeline, "register", lambda *a, **k: real(*a, **{**k, "cfg": _fast_cfg()}))
    import mgt.registration as reg_pkg

    monkeypatch.setattr(reg_pkg, "register", pipeline.register, raising=False)
    data = tmp_path / "registered"
    for split in ("train", "val"):
        assert main(["register-dataset", str(tmp_path / "scans" / split), "--out", str(data / split), "--up", "z",
                     "--no-progress"]) == 0
    run = tmp_path / "run"
    small = ["model.width=4", "model.latent=8", "model.heads=2", "model.norm=instance", "model.afen_width=4"]
    assert main(["train", f"data={data}", "steps=2", "batch_size=2", "val_every=2", "val_samples=2",
                 "warmup_steps=1", "gt_body_prob=0.0", *small, "--run-dir", str(run), "--no-progress"]) == 0
    ckpt = run / "checkpoints" / "last.pt"
    assert ckpt.is_file()
    out = tmp_path / "eval"
    assert main(["evaluate", str(data), "--split", "val", "--model", str(ckpt), "--out", str(out),
                 "--no-progress"]) == 0
    capsys.readouterr()
    results = json.loads(next(out.glob("*.json")).read_text())
    text = json.dumps(results)
    assert "body estimate" in text and "GT body" not in text
    # augmentation asked for registered data: a clear error naming the folder, not a silent no-op
    assert main(["train", f"data={data}", "steps=1", "augment.blur=1.0", *small, "--run-dir", str(tmp_path / "r2"),
                 "--no-progress"]) == 2
    assert "registered-data folder" in capsys.readouterr().err
