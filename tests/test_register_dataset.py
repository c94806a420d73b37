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
