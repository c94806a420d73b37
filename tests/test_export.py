import json
import struct
from collections import Counter

import numpy as np
import pytest
import trimesh

from mgt.inference.export import MAX_ANIMATION_FRAMES, read_animated_glb, save_colored_mesh, write_animated_glb

TETRA_V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
TETRA_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def _icosphere():
    """An icosphere with its vertices shuffled, so that a writer that reorders vertices is caught."""
    m = trimesh.creation.icosphere(1)
    perm = np.random.default_rng(0).permutation(len(m.vertices))
    return m.vertices[perm], np.argsort(perm)[m.faces]


MESHES = {"tetra": (TETRA_V, TETRA_F), "icosphere": _icosphere()}


def _load_single(path):
    """The one mesh in ``path`` as trimesh loads it, vertex order kept (a GLB's scene must hold it untransformed)."""
    loaded = trimesh.load(path, process=False, maintain_order=True)
    if isinstance(loaded, trimesh.Scene):
        assert len(loaded.geometry) == 1
        name = next(iter(loaded.geometry))
        nodes = loaded.graph.geometry_nodes[name]
        assert len(nodes) == 1
        np.testing.assert_allclose(loaded.graph[nodes[0]][0], np.eye(4))
        loaded = loaded.geometry[name]
    return loaded


def _frames(v, n_frames, rng):
    """A made-up animation: frame 0 is ``v``, later frames move, scale and jitter it."""
    k = np.arange(n_frames)[:, None, None]
    return v[None] * (1.0 + 0.1 * k) + 0.05 * k * np.array([1.0, -2.0, 0.5]) + 0.01 * rng.standard_normal(
        (n_frames, *v.shape)) * (k > 0)


def _snapshot(directory):
    return {p.name: p.read_bytes() for p in directory.iterdir()}


# ---------------------------------------------------------------------------- static coloured meshes


@pytest.mark.parametrize("ext", ["obj", "ply", "glb", "PLY"])
@pytest.mark.parametrize("name", list(MESHES))
@pytest.mark.parametrize("kind", ["uint8", "float", None])
def test_save_colored_mesh_round_trip(tmp_path, ext, name, kind, rng):
    v, f = MESHES[name]
    n = len(v)
    if kind == "uint8":
        colors = rng.integers(0, 256, (n, 3)).astype(np.uint8)
        expected = colors
    elif kind == "float":
        colors = rng.random((n, 3))
        colors[0] = [0.0, 1.0, 0.5]
        expected = np.rint(colors * 255).astype(np.uint8)
    else:
        colors = expected = None
    path = save_colored_mesh(tmp_path / f"m.{ext}", v, f, colors)
    assert path == tmp_path / f"m.{ext}"
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"m.{ext}"]
    back = _load_single(path)
    np.testing.assert_allclose(back.vertices, v, atol=1e-6)
    np.testing.assert_array_equal(back.faces, f)
    if expected is not None:
        assert back.visual.kind == "vertex"
        np.testing.assert_array_equal(back.visual.vertex_colors[:, :3], expected)
        np.testing.assert_array_equal(back.visual.vertex_colors[:, 3], 255)


def test_save_colored_mesh_overwrites_and_accepts_lists(tmp_path):
    path = tmp_path / "m.ply"
    path.write_text("old")
    save_colored_mesh(path, TETRA_V.tolist(), TETRA_F.tolist(), [[1.0, 0.0, 0.0]] * 4)
    back = _load_single(path)
    np.testing.assert_array_equal(back.visual.vertex_colors[:, :3], [[255, 0, 0]] * 4)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"path": "m.stl"}, "suffix"),
        ({"path": "m"}, "suffix"),
        ({"vertices": TETRA_V[:, :2]}, "vertices"),
        ({"vertices": np.where(np.eye(4, 3) == 1, np.nan, TETRA_V)}, "vertices.*NaN"),
        ({"vertices": TETRA_V.astype(complex)}, "vertices"),
        ({"faces": TETRA_F[:, :2]}, "faces"),
        ({"faces": TETRA_F + 1}, "faces"),
        ({"faces": TETRA_F + 0.5}, "faces"),
        ({"colors": np.zeros((3, 3))}, "colors"),
        ({"colors": np.zeros((4, 4))}, "colors"),
        ({"colors": np.full((4, 3), 1.5)}, r"colors.*\[0, 1\]"),
        ({"colors": np.full((4, 3), np.nan)}, "colors.*NaN"),
        ({"colors": np.zeros((4, 3), dtype=np.int32)}, "colors.*dtype"),
    ],
)
def test_save_colored_mesh_bad_input_keeps_old_file(tmp_path, kwargs, match):
    args = {"path": "m.obj", "vertices": TETRA_V, "faces": TETRA_F, "colors": None, **kwargs}
    path = tmp_path / args.pop("path")
    path.write_text("old")
    before = _snapshot(tmp_path)
    with pytest.raises(ValueError, match=match) as info:
        save_colored_mesh(path, **args)
    if match == "suffix":
        assert str(path) in str(info.value)
    assert _snapshot(tmp_path) == before


# ---------------------------------------------------------------------------- animated GLB: helpers


def _glb_chunks(data: bytes):
    """Independent minimal GLB parse: (header fields, JSON chunk bytes, BIN chunk bytes)."""
    magic, version, length = struct.unpack_from("<III", data, 0)
    json_len, json_type = struct.unpack_from("<II", data, 12)
    json_chunk = data[20:20 + json_len]
    bin_len, bin_type = struct.unpack_from("<II", data, 20 + json_len)
    bin_chunk = data[28 + json_len:28 + json_len + bin_len]
    assert json_type == 0x4E4F534A and bin_type == 0x004E4942
    assert 28 + json_len + bin_len == len(data)
    return (magic, version, length), json_chunk, bin_chunk


def _accessor(gltf, binary, index):
    acc = gltf["accessors"][index]
    view = gltf["bufferViews"][acc["bufferView"]]
    dtype = {5126: "<f4", 5125: "<u4", 5121: "u1"}[acc["componentType"]]
    ncomp = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc["type"]]
    assert view.get("byteStride", np.dtype(dtype).itemsize * ncomp) == np.dtype(dtype).itemsize * ncomp  # packed
    start = view["byteOffset"] + acc.get("byteOffset", 0)
    out = np.frombuffer(binary, dtype=dtype, count=acc["count"] * ncomp, offset=start)
    assert start + out.nbytes <= view["byteOffset"] + view["byteLength"]
    return out.reshape(acc["count"], ncomp)


# ---------------------------------------------------------------------------- animated GLB


@pytest.mark.parametrize("n_frames", [1, 2, 5])
@pytest.mark.parametrize("name", list(MESHES))
@pytest.mark.parametrize("kind", [None, "uint8", "float"])
def test_animated_glb_round_trip(tmp_path, n_frames, name, kind, rng):
    v, f = MESHES[name]
    frames = _frames(v, n_frames, rng)
    colors = {None: None, "uint8": rng.integers(0, 256, (len(v), 3)).astype(np.uint8),
              "float": rng.random((len(v), 3))}[kind]
    path = write_animated_glb(tmp_path / "anim.glb", f, frames, fps=24.0, colors=colors)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["anim.glb"]
    back, faces, fps = read_animated_glb(path)
    assert back.dtype == np.float32 and back.shape == frames.shape
    np.testing.assert_allclose(back, frames, atol=1e-6)
    np.testing.assert_array_equal(faces, f)
    assert fps == 24.0

    # trimesh reads the base mesh (frame 0), the faces and the colours
    mesh = _load_single(path)
    np.testing.assert_allclose(mesh.vertices, frames[0], atol=1e-6)
    np.testing.assert_array_equal(mesh.faces, f)
    if kind is not None:
        expected = colors if kind == "uint8" else np.rint(colors * 255)
        np.testing.assert_allclose(mesh.visual.vertex_colors[:, :3], expected, atol=1)


@pytest.mark.parametrize("n_frames", [1, 5])
@pytest.mark.parametrize("kind", [None, "uint8", "float"])
def test_animated_glb_layout(tmp_path, n_frames, kind, rng):
    v, f = MESHES["icosphere"]
    n = len(v)
    frames = _frames(v, n_frames, rng)
    colors = {None: None, "uint8": rng.integers(0, 256, (n, 3)).astype(np.uint8), "float": rng.random((n, 3))}[kind]
    fps = 25.0
    data = write_animated_glb(tmp_path / "anim.glb", f, frames, fps=fps, colors=colors).read_bytes()

    (magic, version, length), json_chunk, binary = _glb_chunks(data)
    assert magic == 0x46546C67 and data[:4] == b"glTF"
    assert version == 2
    assert length == len(data)
    assert len(json_chunk) % 4 == 0 and len(binary) % 4 == 0
    text = json_chunk.decode("utf-8")
    stripped = text.rstrip(" ")
    assert len(text) - len(stripped) < 4 and stripped.endswith("}")
    gltf = json.loads(json_chunk)

    assert gltf["asset"]["version"] == "2.0"
    (buffer,) = gltf["buffers"]
    assert "uri" not in buffer
    assert buffer["byteLength"] <= len(binary) < buffer["byteLength"] + 4
    assert set(binary[buffer["byteLength"]:]) <= {0}
    for view in gltf["bufferViews"]:
        assert view["byteOffset"] % 4 == 0
        assert view["byteOffset"] + view["byteLength"] <= buffer["byteLength"]
    for acc in gltf["accessors"]:
        assert acc.get("byteOffset", 0) % 4 == 0
    users = Counter(acc["bufferView"] for acc in gltf["accessors"])
    for i, view in enumerate(gltf["bufferViews"]):
        if users[i] > 1:  # glTF: vertex accessors sharing a view need byteStride
            assert view.get("target") == 34962 and view["byteStride"] == 12

    (node,) = gltf["nodes"]
    (mesh,) = gltf["meshes"]
    assert gltf["scenes"][gltf["scene"]]["nodes"] == [0] and node["mesh"] == 0
    (prim,) = mesh["primitives"]
    assert prim.get("mode", 4) == 4
    assert "NORMAL" not in prim["attributes"]
    assert gltf["accessors"][prim["indices"]]["componentType"] == 5125  # uint32
    np.testing.assert_array_equal(_accessor(gltf, binary, prim["indices"]).reshape(-1, 3), f)

    def check_bounds(index, data):
        acc = gltf["accessors"][index]
        np.testing.assert_array_equal(np.float32(acc["min"]), data.min(axis=0))
        np.testing.assert_array_equal(np.float32(acc["max"]), data.max(axis=0))

    base = _accessor(gltf, binary, prim["attributes"]["POSITION"])
    check_bounds(prim["attributes"]["POSITION"], base)
    np.testing.assert_allclose(base, frames[0], atol=1e-6)

    if kind is None:
        assert "COLOR_0" not in prim["attributes"]
    else:
        col = gltf["accessors"][prim["attributes"]["COLOR_0"]]
        got = _accessor(gltf, binary, prim["attributes"]["COLOR_0"])
        if kind == "uint8":
            assert col["componentType"] == 5121 and col["type"] == "VEC4" and col["normalized"] is True
            np.testing.assert_array_equal(got[:, :3], colors)
            np.testing.assert_array_equal(got[:, 3], 255)
        else:
            assert col["componentType"] == 5126 and col["type"] == "VEC3"
            np.testing.assert_array_equal(got, colors.astype(np.float32))

    if n_frames == 1:
        assert "targets" not in prim and "weights" not in mesh and "animations" not in gltf
        return
    assert len(prim["targets"]) == n_frames - 1
    assert mesh["weights"] == [0.0] * (n_frames - 1)
    for j, target in enumerate(prim["targets"]):
        assert set(target) == {"POSITION"}
        disp = _accessor(gltf, binary, target["POSITION"])
        check_bounds(target["POSITION"], disp)
        np.testing.assert_allclose(base + disp, frames[j + 1], atol=1e-6)

    (anim,) = gltf["animations"]
    (channel,) = anim["channels"]
    assert channel["target"] == {"node": 0, "path": "weights"}
    sampler = anim["samplers"][channel["sampler"]]
    assert sampler["interpolation"] == "STEP"
    times = _accessor(gltf, binary, sampler["input"])
    np.testing.assert_array_equal(times[:, 0], (np.arange(n_frames) / fps).astype(np.float32))
    check_bounds(sampler["input"], times)
    weights = _accessor(gltf, binary, sampler["output"]).reshape(n_frames, n_frames - 1)
    np.testing.assert_array_equal(weights, np.eye(n_frames, n_frames - 1, k=-1))


def test_animated_glb_memmap_input(tmp_path, rng):
    v, f = MESHES["icosphere"]
    frames = _frames(v, 7, rng).astype(np.float32)
    mm = np.memmap(tmp_path / "frames.f32", dtype=np.float32, mode="w+", shape=frames.shape)
    mm[:] = frames
    mm.flush()
    del mm
    ro = np.memmap(tmp_path / "frames.f32", dtype=np.float32, mode="r", shape=frames.shape)
    a = write_animated_glb(tmp_path / "a.glb", f, ro, fps=30)
    b = write_animated_glb(tmp_path / "b.glb", f, frames, fps=30)
    assert a.read_bytes() == b.read_bytes()
    back, _, fps = read_animated_glb(a)
    np.testing.assert_allclose(back, frames, atol=1e-6)
    assert fps == 30.0


def test_animated_glb_fps_without_extras(tmp_path, rng):
    """A file without the ``extras`` fps (another writer) gets its fps from the keyframe times."""
    v, f = MESHES["tetra"]
    data = bytearray(write_animated_glb(tmp_path / "a.glb", f, _frames(v, 3, rng), fps=20).read_bytes())
    json_len = struct.unpack_from("<I", data, 12)[0]
    gltf = json.loads(bytes(data[20:20 + json_len]))
    del gltf["extras"]
    new = json.dumps(gltf, separators=(",", ":")).encode()
    assert len(new) <= json_len
    new += b" " * (json_len - len(new))
    data[20:20 + json_len] = new
    path = tmp_path / "b.glb"
    path.write_bytes(bytes(data))
    assert read_animated_glb(path)[2] == pytest.approx(20.0, rel=1e-6)


BAD_FRAMES = np.zeros((3, 4, 3))
BAD_FRAMES[2, 1, 0] = np.nan


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"path": "a.gltf"}, "suffix"),
        ({"path": "a.obj"}, "suffix"),
        ({"frames": np.zeros((3, 4, 2))}, "frames"),
        ({"frames": np.zeros((4, 3))}, "frames"),
        ({"frames": np.zeros((0, 4, 3))}, "frames"),
        ({"frames": BAD_FRAMES}, r"frames\[2\].*NaN"),
        ({"frames": np.full((2, 4, 3), 1e300)}, r"frames\[0\]"),
        ({"frames": np.broadcast_to(TETRA_V, (MAX_ANIMATION_FRAMES + 1, 4, 3))}, "5000"),
        ({"frames": np.zeros((3, 3, 3))}, "faces"),
        ({"faces": TETRA_F[:2, :2]}, "faces"),
        ({"faces": TETRA_F - 1}, "faces"),
        ({"fps": 0.0}, "fps"),
        ({"fps": -30}, "fps"),
        ({"fps": float("nan")}, "fps"),
        ({"fps": "30"}, "fps"),
        ({"colors": np.zeros((3, 3))}, "colors"),
        ({"colors": np.full((4, 3), -0.1)}, "colors"),
    ],
)
def test_animated_glb_bad_input_keeps_old_file(tmp_path, kwargs, match):
    args = {"path": "a.glb", "faces": TETRA_F, "frames": np.stack([TETRA_V] * 3), "fps": 30.0, "colors": None,
            **kwargs}
    path = tmp_path / args.pop("path")
    path.write_text("old")
    before = _snapshot(tmp_path)
    with pytest.raises(ValueError, match=match) as info:
        write_animated_glb(path, **args)
    if match == "suffix":
        assert str(path) in str(info.value)
    assert _snapshot(tmp_path) == before


def test_animated_glb_allows_5000_frames(tmp_path):
    """The limit itself is accepted (a tiny mesh keeps the 100 MB weights matrix the only big part)."""
    frames = np.broadcast_to(TETRA_V, (MAX_ANIMATION_FRAMES, 4, 3))
    path = write_animated_glb(tmp_path / "a.glb", TETRA_F, frames)
    assert path.stat().st_size > MAX_ANIMATION_FRAMES * (MAX_ANIMATION_FRAMES - 1) * 4


def test_read_animated_glb_rejects_malformed_files(tmp_path, rng):
    v, f = MESHES["tetra"]
    good = write_animated_glb(tmp_path / "good.glb", f, _frames(v, 4, rng)).read_bytes()
    json_len = struct.unpack_from("<I", good, 12)[0]
    cases = {
        "empty.glb": b"",
        "text.glb": b"hello, this is not a GLB file at all",
        "truncated.glb": good[:-8],
        "version1.glb": good[:4] + struct.pack("<I", 1) + good[8:],
        "badjson.glb": good[:20] + b"{" * json_len + good[20 + json_len:],
        "nobin.glb": good[:8] + struct.pack("<I", 20 + json_len) + good[12:20 + json_len],
    }
    for name, data in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(ValueError, match="not a valid animated GLB") as info:
            read_animated_glb(path)
        assert str(path) in str(info.value), name
    with pytest.raises(FileNotFoundError):
        read_animated_glb(tmp_path / "missing.glb")
