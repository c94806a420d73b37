"""Tests for mesh_ops.sampling: the COMA-style down / up-sampling hierarchy."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh

from mesh_ops import sampling
from mesh_ops.sampling import Hierarchy, build_hierarchy, hierarchy_cache_path, load_or_build_hierarchy
from mesh_ops.topology import connected_components


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(4)  # 2562 vertices
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


@pytest.fixture(scope="module")
def sphere_h(sphere):
    return build_hierarchy(*sphere)


def assert_same(a: Hierarchy, b: Hierarchy) -> None:
    assert a.ratios == b.ratios
    assert a.sizes == b.sizes
    for name in ("vertices", "faces", "edges", "kept"):
        for x, y in zip(getattr(a, name), getattr(b, name), strict=True):
            assert x.dtype == y.dtype and np.array_equal(x, y), name
    for name in ("adjacency", "down", "up"):
        for x, y in zip(getattr(a, name), getattr(b, name), strict=True):
            assert x.shape == y.shape, name
            assert np.array_equal(x.indptr, y.indptr) and np.array_equal(x.indices, y.indices), name
            assert np.array_equal(x.data, y.data), name


def assert_clean_levels(h: Hierarchy, watertight: bool) -> None:
    for l in range(1, h.num_levels):
        v, f = h.vertices[l], h.faces[l]
        assert sampling._manifold_problem(v, f, watertight) is None
        assert connected_components(len(v), f)[0] == 1
        mesh = trimesh.Trimesh(v, f, process=False)
        assert mesh.is_winding_consistent
        assert mesh.is_watertight == watertight


def test_level_sizes(sphere_h):
    assert sphere_h.sizes == (2562, 640, 160)
    assert sphere_h.num_levels == 3
    for l in range(2):
        assert sphere_h.down[l].shape == (sphere_h.sizes[l + 1], sphere_h.sizes[l])
        assert sphere_h.up[l].shape == (sphere_h.sizes[l], sphere_h.sizes[l + 1])
        assert sphere_h.adjacency[l].shape == (sphere_h.sizes[l],) * 2


def test_down_is_selection(sphere_h):
    h = sphere_h
    for l in range(2):
        d = h.down[l]
        assert d.format == "csr"
        assert np.array_equal(np.diff(d.indptr), np.ones(d.shape[0]))
        assert np.array_equal(d.data, np.ones(d.shape[0]))
        assert np.array_equal(d.indices, h.kept[l])
        assert len(np.unique(d.indices)) == d.shape[0]  # each fine vertex chosen at most once
        assert np.all(np.diff(h.kept[l]) > 0)
        # the coarse positions are a subset of the fine ones: no new positions
        assert np.array_equal(d @ h.vertices[l], h.vertices[l + 1])
    assert np.array_equal(h.vertices[0][h.original_index(2)], h.vertices[2])


def test_up_rows_are_barycentric(sphere_h):
    for up in sphere_h.up:
        assert up.format == "csr"
        assert np.diff(up.indptr).max() <= 3 and np.diff(up.indptr).min() >= 1
        assert up.data.min() >= 0.0
        np.testing.assert_allclose(np.asarray(up.sum(axis=1)).ravel(), 1.0, atol=1e-12)


def test_up_down_reproduces_kept(sphere_h):
    h = sphere_h
    rng = np.random.default_rng(0)
    for l in range(2):
        for x in (h.vertices[l], rng.normal(size=(h.sizes[l], 5))):
            y = h.up[l] @ (h.down[l] @ x)
            assert np.array_equal(y[h.kept[l]], x[h.kept[l]])
        # non-kept vertices land close to the surface they came from
        err = np.linalg.norm(h.up[l] @ (h.down[l] @ h.vertices[l]) - h.vertices[l], axis=1)
        assert err.max() < 0.1


def test_upsampler_chains_the_levels(sphere_h):
    """``upsampler(l)`` interpolates level l to the input mesh: the product of the ``up`` steps, identity at 0."""
    h = sphere_h
    x = np.random.default_rng(1).normal(size=(h.sizes[2], 3))
    assert np.allclose(h.upsampler(2) @ x, h.up[0] @ (h.up[1] @ x), atol=1e-14)
    assert h.upsampler(2).shape == (h.sizes[0], h.sizes[2]) and h.upsampler(2).format == "csr"
    assert np.array_equal(h.upsampler(0).toarray(), np.eye(h.sizes[0]))
    assert np.allclose(h.upsampler(1) @ h.vertices[1][:, :1], h.up[0] @ h.vertices[1][:, :1])
    for bad in (-1, 3):
        with pytest.raises(ValueError, match="not a level"):
            h.upsampler(bad)


def test_levels_are_watertight_single_component(sphere_h):
    assert_clean_levels(sphere_h, watertight=True)


def test_torus_keeps_genus():
    m = trimesh.creation.torus(1.0, 0.3, major_sections=48, minor_sections=24)
    h = build_hierarchy(m.vertices, m.faces, ratios=(4, 2))
    assert h.sizes == (1152, 288, 144)
    assert_clean_levels(h, watertight=True)
    for v, f in zip(h.vertices, h.faces, strict=True):
        assert trimesh.Trimesh(v, f, process=False).euler_number == 0


def test_open_surface():
    m = trimesh.creation.icosphere(4)
    keep = m.vertices[:, 2] < 0.7
    faces = m.faces[keep[m.faces].all(axis=1)]
    used = np.unique(faces)
    remap = np.full(len(m.vertices), -1)
    remap[used] = np.arange(len(used))
    h = build_hierarchy(m.vertices[used], remap[faces])
    assert_clean_levels(h, watertight=False)
    assert abs(h.sizes[1] - h.sizes[0] // 4) <= 1 and abs(h.sizes[2] - h.sizes[1] // 4) <= 1


def test_deterministic(sphere, sphere_h):
    assert_same(build_hierarchy(*sphere), sphere_h)


def test_independent_of_earlier_pymeshlab_calls(sphere, sphere_h):
    # pymeshlab reuses the previous call's parameter values as defaults; a foreign call must not leak in
    pymeshlab = pytest.importorskip("pymeshlab")
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(*sphere))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=1000,
        optimalplacement=True,
        preservetopology=False,
        planarquadric=False,
        qualitythr=0.9,
        planarweight=0.5,
    )
    assert_same(build_hierarchy(*sphere), sphere_h)


def test_accepts_torch_and_int32(sphere, sphere_h):
    torch = pytest.importorskip("torch")
    v, f = sphere
    assert_same(build_hierarchy(torch.from_numpy(v), f.astype(np.int32), ratios=[4.0, 4]), sphere_h)


def test_cache_round_trip(sphere, sphere_h, tmp_path):
    path = hierarchy_cache_path(*sphere, (4, 4), tmp_path)
    assert not path.exists()
    first = load_or_build_hierarchy(*sphere, (4, 4), tmp_path)
    assert path.exists()
    assert_same(first, sphere_h)
    assert sorted(os.listdir(tmp_path)) == [path.name]  # no temp files left behind
    mtime = path.stat().st_mtime_ns
    second = load_or_build_hierarchy(*sphere, (4, 4), tmp_path)
    assert_same(second, sphere_h)
    assert path.stat().st_mtime_ns == mtime  # read, not rewritten


def test_corrupt_cache_is_rebuilt(sphere, sphere_h, tmp_path, caplog):
    path = hierarchy_cache_path(*sphere, (4, 4), tmp_path)
    path.write_bytes(b"not a zip file")
    with caplog.at_level("WARNING", logger="mesh_ops.sampling"):
        assert_same(load_or_build_hierarchy(*sphere, (4, 4), tmp_path), sphere_h)
    assert "rebuilding hierarchy cache" in caplog.text
    with np.load(path) as z:  # replaced by a valid file
        assert int(z["format_version"]) == sampling.FORMAT_VERSION
    # truncated file
    path.write_bytes(path.read_bytes()[:500])
    assert_same(load_or_build_hierarchy(*sphere, (4, 4), tmp_path), sphere_h)


def test_stale_cache_is_rebuilt(sphere, sphere_h, tmp_path):
    other = hierarchy_cache_path(*sphere, (4,), tmp_path)
    load_or_build_hierarchy(*sphere, (4,), tmp_path)
    path = hierarchy_cache_path(*sphere, (4, 4), tmp_path)
    os.replace(other, path)  # a valid file for other inputs under this name
    assert_same(load_or_build_hierarchy(*sphere, (4, 4), tmp_path), sphere_h)


def test_cache_key_depends_on_inputs(sphere, tmp_path):
    v, f = sphere
    base = hierarchy_cache_path(v, f, (4, 4), tmp_path)
    assert hierarchy_cache_path(v, f, (4, 2), tmp_path) != base
    assert hierarchy_cache_path(v * 1.01, f, (4, 4), tmp_path) != base
    assert hierarchy_cache_path(v, f[:, [0, 2, 1]], (4, 4), tmp_path) != base
    assert hierarchy_cache_path(v, f, (4.0, 4.0), tmp_path) == base
    load_or_build_hierarchy(v, f, (4, 4), tmp_path)
    load_or_build_hierarchy(v, f, (4, 2), tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 2


def test_default_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("MGT_CACHE_DIR", str(tmp_path / "c"))
    assert sampling.default_cache_dir() == tmp_path / "c"
    monkeypatch.delenv("MGT_CACHE_DIR")
    assert sampling.default_cache_dir() == sampling.Path.home() / ".cache" / "mgt"


def _bad_inputs(v, f):
    v_nan = v.copy()
    v_nan[7, 1] = np.nan
    f_out = f.copy()
    f_out[3, 2] = len(v)
    two = np.vstack([v, v + 5.0]), np.vstack([f, f + len(v)])
    return {
        "nan vertices": (v_nan, f, (4, 4)),
        "out-of-range faces": (v, f_out, (4, 4)),
        "negative face": (v, f - 1, (4, 4)),
        "ratio 0": (v, f, (4, 0)),
        "ratio below 1": (v, f, (0.5,)),
        "no ratios": (v, f, ()),
        "too few vertices": (v, f, (64, 64)),
        "bad shape": (v[:, :2], f, (4, 4)),
        "disconnected": (*two, (4, 4)),
    }


@pytest.mark.parametrize(
    "case",
    [
        "nan vertices",
        "out-of-range faces",
        "negative face",
        "ratio 0",
        "ratio below 1",
        "no ratios",
        "too few vertices",
        "bad shape",
        "disconnected",
    ],
)
def test_bad_input_raises(sphere, tmp_path, case):
    v, f, ratios = _bad_inputs(*sphere)[case]
    with pytest.raises(ValueError):
        build_hierarchy(v, f, ratios)
    with pytest.raises(ValueError):
        load_or_build_hierarchy(v, f, ratios, tmp_path)
    assert not any(tmp_path.iterdir())


@pytest.mark.slow
def test_body_template(tmp_path):
    from mgt.body import get_body_model

    body = get_body_model("anny")
    v, f = body.template_vertices, body.faces
    h = load_or_build_hierarchy(v, f, (4, 4), tmp_path)
    print("body hierarchy levels:", " -> ".join(str(s) for s in h.sizes))
    assert h.sizes == (13348, 3337, 834)
    assert_clean_levels(h, watertight=True)
    for l in range(2):
        x = h.vertices[l]
        assert np.array_equal((h.up[l] @ (h.down[l] @ x))[h.kept[l]], x[h.kept[l]])
        assert np.diff(h.up[l].indptr).max() <= 3 and h.up[l].data.min() >= 0
    assert_same(load_or_build_hierarchy(v, f, (4, 4), tmp_path), h)
