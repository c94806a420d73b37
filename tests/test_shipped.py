"""The shipped weights: present, small, half precision, matching this template and hierarchy, loadable."""

import torch
from test_template_regression import PINNED

from mesh_ops.topology import faces_hash
from mgt.checkpoints import DEFAULT_NORMAL_WEIGHTS, DEFAULT_WEIGHTS, MAX_BYTES


def test_shipped_reconstruction_weights_load_and_match_the_template(body):
    import mgt

    assert DEFAULT_WEIGHTS.is_file() and DEFAULT_WEIGHTS.stat().st_size <= MAX_BYTES
    payload = torch.load(DEFAULT_WEIGHTS, weights_only=False)
    assert all(v.dtype == torch.float16 for v in payload["model"].values() if v.is_floating_point())
    assert payload["metrics"]["test_split_200"]["MGTNet (2 blocks, shipped)"]["p2s_cm_icp"]["mean"] > 0
    rec = mgt.Reconstructor.from_pretrained()  # checks template topology and hierarchy hash
    assert rec.model.hierarchy_hash == payload["hierarchy"]
    assert faces_hash(rec.faces) == PINNED["faces_hash"] == rec.model.topology
    # early weights files (the shipped one too) store the since-removed, never-read ModelConfig.extra: still loads
    assert payload["model_config"].get("extra", {}) == {}
    assert (DEFAULT_WEIGHTS.parent / "MODEL_CARD.md").is_file()


def test_shipped_normal_estimator_is_small_and_loads():
    from mgt.checkpoints import NORMAL_MAX_BYTES as NORMAL_MAX
    from mgt.checkpoints import load_normal_model

    assert DEFAULT_NORMAL_WEIGHTS.is_file() and DEFAULT_NORMAL_WEIGHTS.stat().st_size <= NORMAL_MAX
    model = load_normal_model(DEFAULT_NORMAL_WEIGHTS)
    n = model(torch.rand(1, 3, 64, 64))
    torch.testing.assert_close(n.norm(dim=1), torch.ones(1, 64, 64))


def test_representation_demo_still_runs(tmp_path):
    from mgt.cli.demo import run_demo

    report = run_demo(tmp_path, seed=1)
    assert report["round_trip_error_mm"]["max"] < 1e-6
