"""Normal-map estimator: network shapes, training / exact resume / export, estimation on odd sizes."""

import numpy as np
import pytest
import torch

from mgt.checkpoints import export_normal_weights, load_normal_model
from mgt.nn.unet import NormalNet, NormalNetConfig, angular_error_deg, estimate_normals
from mgt.training.normals import NormalTrainConfig, evaluate_normals, train_normals

SMALL = NormalNetConfig(base=8, levels=3, groups=4, scale=0.5)


@pytest.fixture(scope="module")
def data(tiny_data):
    return tiny_data  # the session's shared generated data (64 x 64, 4 train / 2 val samples)


def _cfg(data, **kw):
    return NormalTrainConfig(**{**dict(data=str(data), model=SMALL, batch_size=2, steps=4, val_every=2,
                                       log_every=1, warmup_steps=1, val_samples=2, lr=3e-3), **kw})


def test_output_is_unit_normals_and_error_is_zero_on_itself():
    net = NormalNet(SMALL)
    n = net(torch.rand(2, 3, 32, 32))
    assert n.shape == (2, 3, 32, 32)
    torch.testing.assert_close(n.norm(dim=1), torch.ones(2, 32, 32))
    mask = torch.ones(2, 1, 32, 32)
    assert angular_error_deg(n, n, mask).max() < 0.5  # arccos round-off
    assert angular_error_deg(n, -n, mask).min() > 179
    with pytest.raises(ValueError, match="divisible"):
        net(torch.rand(1, 3, 30, 30))


def test_training_resume_export_and_estimation(data, tmp_path):
    full = train_normals(_cfg(data), tmp_path / "a", progress=False)
    train_normals(_cfg(data), tmp_path / "b", progress=False, stop_after=2)
    train_normals(_cfg(data), tmp_path / "b", resume=True, progress=False)
    a = torch.load(tmp_path / "a" / "checkpoints" / "last.pt", weights_only=False)["normal_model"]
    b = torch.load(tmp_path / "b" / "checkpoints" / "last.pt", weights_only=False)["normal_model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6)  # resume continues exactly
    assert np.isfinite(full["best_val_angular_error_deg"])
    with pytest.raises(ValueError, match="already holds a run"):
        train_normals(_cfg(data), tmp_path / "a", progress=False)
    w = export_normal_weights(tmp_path / "a" / "checkpoints" / "best.pt", tmp_path / "n.pt", {"x": 1})
    model = load_normal_model(w)
    assert all(v.dtype == torch.float16 for v in torch.load(w, weights_only=False)["normal_model"].values())
    from mgt.data.dataset import ShardDataset

    e = evaluate_normals(model, ShardDataset(data, "val"))
    assert 0 <= e["angular_error_deg"] <= 180 and e["samples"] == 2
    n = estimate_normals(model, np.zeros((30, 45, 3), np.uint8))  # padded internally to a multiple of 8
    assert n.shape == (30, 45, 3) and np.allclose(np.linalg.norm(n, axis=2), 1, atol=1e-3)
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(ValueError, match="not a readable"):
        load_normal_model(tmp_path / "junk.pt")
