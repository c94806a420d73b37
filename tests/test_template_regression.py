"""Mesh-topology regression tests: the template and its hierarchy are pinned; outputs keep them.

A failure here means the template topology (or its down-sampling hierarchy) changed: shipped weights,
registered datasets and users' stored sequences no longer line up with new outputs. If the change is
intended, retrain, re-export the weights and update the pinned values below in the same commit.
"""

import ast
import os

import numpy as np
import pytest
import torch

from mesh_ops import DRDecoder, encode
from mesh_ops.topology import faces_hash

PINNED = {
    "vertices": 13348,
    "faces": 26692,
    "faces_hash": "9ff7658671deb303b02ad1371de4750182b31218e86b6be283be29b9b965dd15",
    "hierarchy_vertices": [13348, 3337, 834],
    "hierarchy_faces": [26692, 6670, 1664],
    "hierarchy_faces_hash": ["9ff7658671deb303", "f6888a4c062a9fd6", "de1066ae94519592"],
    # rest-pose template geometry (metres): the DR is relative to it, so weights depend on it too
    "centroid": [4.46e-05, -0.118162, 0.094612],
    "bbox_min": [-0.521657, -0.323680, -0.865999],
    "bbox_max": [0.521657, 0.101154, 0.759200],
}


def _changed(what, got, pinned):
    return (f"template regression: {what} changed ({got} != pinned {pinned}); the topology every output, "
            "weight file and dataset relies on is different now")


def test_template_topology_is_pinned(body):
    f = body.faces
    assert body.n_vertices == PINNED["vertices"], _changed("vertex count", body.n_vertices, PINNED["vertices"])
    assert len(f) == PINNED["faces"], _changed("face count", len(f), PINNED["faces"])
    assert faces_hash(f) == PINNED["faces_hash"], _changed("face array hash", faces_hash(f), PINNED["faces_hash"])


def test_template_geometry_is_pinned(body):
    v = np.asarray(body.template_vertices, dtype=np.float64)
    for key, got in (("centroid", v.mean(0)), ("bbox_min", v.min(0)), ("bbox_max", v.max(0))):
        assert np.allclose(got, PINNED[key], atol=1e-5), _changed(f"rest-pose {key}", got.round(6).tolist(),
                                                                  PINNED[key])


@pytest.mark.slow  # rebuilds the hierarchy in a fresh process (no cache)
@pytest.mark.parametrize("threads", [1, 2])
def test_hierarchy_is_pinned(body, threads):
    """Also independent of the thread count (torch's round-off in the rest pose once changed it)."""
    import subprocess
    import sys

    code = ("from mgt.body import get_body_model; from mesh_ops.sampling import build_hierarchy; "
            "from mesh_ops.topology import faces_hash; b = get_body_model('anny'); "
            "h = build_hierarchy(b.template_vertices, b.faces, (4, 4)); "
            "print([len(v) for v in h.vertices], [len(f) for f in h.faces], [faces_hash(f)[:16] for f in h.faces])")
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    sizes, fsizes, hashes = ast.literal_eval(proc.stdout.strip().splitlines()[-1].replace("] [", "], ["))
    assert sizes == PINNED["hierarchy_vertices"], _changed("hierarchy vertex counts", sizes,
                                                           PINNED["hierarchy_vertices"])
    assert fsizes == PINNED["hierarchy_faces"], _changed("hierarchy face counts", fsizes, PINNED["hierarchy_faces"])
    assert hashes == PINNED["hierarchy_faces_hash"], _changed("hierarchy face hashes", hashes,
                                                              PINNED["hierarchy_faces_hash"])


@pytest.fixture(scope="module")
def output(body, tiny_sample):
    from mgt.inference.api import Reconstructor
    from mgt.model import MGTNet, ModelConfig

    torch.manual_seed(0)
    model = MGTNet(ModelConfig(width=4, latent=8, heads=2, norm="instance", afen_width=4, out_init_scale=0.3),
                   body.template_vertices, body.faces)
    s = tiny_sample
    cam = {"K": s["K"].tolist(), "R": s["R"].tolist(), "t": s["t"].tolist()}
    return Reconstructor(model, body).reconstruct(s["image"], s["est_body_vertices"], camera=cam), s


def test_reconstruct_outputs_have_the_template_faces_and_round_trip(body, output):
    out, s = output
    assert faces_hash(out.faces) == PINNED["faces_hash"], "reconstruct returned faces other than the template's"
    assert all(b.shape == (body.n_vertices, 3) for b in out.blocks)
    assert np.abs(out.vertices - s["est_body_vertices"]).max() > 1e-3  # the network did change the body
    dr = encode(body.template_vertices, body.faces, out.vertices)
    rebuilt = DRDecoder(body.template_vertices, body.faces).decode(dr, translation=out.vertices.mean(0))
    np.testing.assert_allclose(rebuilt, out.vertices, atol=1e-8)


def test_exports_reimport_in_the_same_vertex_order(body, output, tmp_path):
    import trimesh

    out, s = output
    files = out.save(tmp_path, image=s["image"], overlay=False)
    for fmt in ("obj", "ply", "glb"):
        m = trimesh.load(files[fmt], process=False, force="mesh")
        assert len(m.vertices) == body.n_vertices, f"{fmt}: vertex count changed on re-import"
        np.testing.assert_allclose(m.vertices, out.vertices, atol=1e-5, err_msg=f"{fmt}: vertex order changed")
        assert np.array_equal(m.faces, body.faces), f"{fmt}: faces changed on re-import"


def test_refined_outputs_keep_the_template(body, output):
    from mgt.fitting.refine import RefineConfig
    from mgt.inference.api import Reconstructor
    from mgt.model import MGTNet, ModelConfig

    out, s = output
    model = MGTNet(ModelConfig(width=4, latent=8, heads=2, norm="instance", afen_width=4), body.template_vertices,
                   body.faces)
    normals = s["normal"].astype(np.float64) / 127.0
    refined = Reconstructor(model, body).refine(out, s["image"], mask=s["mask"], normals=normals,
                                                cfg=RefineConfig(iterations=5))
    assert faces_hash(refined.faces) == PINNED["faces_hash"] and refined.vertices.shape == (body.n_vertices, 3)
    assert np.isfinite(refined.vertices).all() and np.abs(refined.vertices - out.vertices).max() > 0
    assert refined.refine_info["pixels"] > 0 and "refine" in refined.timings
