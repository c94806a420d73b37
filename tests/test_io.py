import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

from mgt.io import atomic_write, save_mesh

REPO = Path(__file__).resolve().parents[1]


def test_atomic_write_keeps_the_old_file_on_error(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old")

    def fail(tmp):
        Path(tmp).write_text("half")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        atomic_write(path, fail)
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]
    atomic_write(path, lambda tmp: Path(tmp).write_text("new"))
    assert path.read_text() == "new"
    assert os.stat(path).st_mode & 0o044  # readable by others, not mkstemp's 0600


def test_save_mesh_keeps_vertex_order(tmp_path):
    m = trimesh.creation.icosphere(1)
    perm = np.random.default_rng(0).permutation(len(m.vertices))
    v = m.vertices[perm]
    f = np.argsort(perm)[m.faces]
    for ext in ("obj", "ply"):
        back = trimesh.load(save_mesh(tmp_path / f"m.{ext}", v, f), process=False, maintain_order=True)
        np.testing.assert_allclose(back.vertices, v, atol=1e-6)
        np.testing.assert_array_equal(back.faces, f)


def test_shipped_registered_example_loads(body):
    from mgt.data.registered import RegisteredDataset

    ds = RegisteredDataset(REPO / "datasets" / "example_registered")
    assert len(ds) == 2
    item = ds[1]
    assert item["gt_vertices"].shape == (body.n_vertices, 3) and item["mask"].sum() > 100


def test_stale_temporaries_are_removed_only_when_named_like_ours_and_old(tmp_path):
    import os

    from mgt.io import remove_stale_temporaries

    old = tmp_path / ".mesh.ab12CD34.tmp.obj"
    fresh = tmp_path / ".mesh.zz99yy88.tmp.obj"
    user = tmp_path / ".bashrc.tmp.bak"
    for p in (old, fresh, user):
        p.write_bytes(b"x")
    os.utime(old, (0, 0))
    os.utime(user, (0, 0))
    assert remove_stale_temporaries(tmp_path) == [old]
    assert fresh.exists() and user.exists()
    assert remove_stale_temporaries(tmp_path, stale_after_s=0.0) == [fresh]
