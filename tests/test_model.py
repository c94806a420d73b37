import numpy as np
import pytest
import torch
import trimesh

from mesh_ops import encode
from mgt.model import MGTNet, ModelConfig, count_parameters


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    m = trimesh.creation.icosphere(3)  # 642 vertices -> 160 -> 40
    v = m.vertices * [0.3, 0.3, 0.9]
    return v, m.faces, tmp_path_factory.mktemp("cache")


def _inputs(v, f, b, seed=0, size=48):
    g = torch.Generator().manual_seed(seed)
    image = torch.rand(b, 3, size, size, generator=g)
    targets = np.stack([v * (1 + 0.1 * k) + 0.02 * np.sin(5 * v[:, [1, 2, 0]] + k) for k in range(b)])
    body_dr = torch.from_numpy(encode(v, f, targets)).float()
    K = torch.tensor([[60.0, 0, size / 2], [0, 60.0, size / 2], [0, 0, 1]]).expand(b, 3, 3).contiguous()
    cam_t = torch.tensor([0.0, 0.0, 3.0]).expand(b, 3).contiguous()
    centroid = torch.from_numpy(targets.mean(1)).float()
    return dict(image=image, body_dr=body_dr, K=K, cam_t=cam_t, centroid=centroid)


def _model(small, **kw):
    v, f, cache = small
    torch.manual_seed(0)
    return MGTNet(ModelConfig(**kw), v, f, cache_dir=cache)


def test_shapes_and_levels(small):
    v, f, _ = small
    model = _model(small)
    assert model.level_sizes[0] == 642 and len(model.level_sizes) == 3
    out = model(**_inputs(v, f, 2))
    assert len(out["dr"]) == 2 and len(out["vertices"]) == 2
    assert out["dr"][0].shape == (2, 642, 9) and out["vertices"][1].shape == (2, 642, 3)
    assert out["valid"].shape == (2, 642) and out["valid"].all()
    assert torch.isfinite(out["vertices"][-1]).all()


def test_gradients_reach_every_parameter(small):
    v, f, _ = small
    model = _model(small)
    out = model(**_inputs(v, f, 2))
    loss = sum(d.square().mean() for d in out["dr"]) + out["vertices"][-1].square().mean()
    loss.backward()
    missing = [name for name, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing, missing


def test_batch_of_four_equals_four_single_calls(small):
    v, f, _ = small
    model = _model(small).eval()
    inp = _inputs(v, f, 4)
    with torch.no_grad():
        full = model(**inp)
        for k in range(4):
            one = model(**{key: val[k : k + 1] for key, val in inp.items()})
            torch.testing.assert_close(one["dr"][-1][0], full["dr"][-1][k], atol=2e-5, rtol=1e-4)
            torch.testing.assert_close(one["vertices"][-1][0], full["vertices"][-1][k], atol=2e-5, rtol=1e-4)


def test_output_depends_on_image_and_body(small):
    v, f, _ = small
    model = _model(small).eval()
    inp = _inputs(v, f, 1)
    with torch.no_grad():
        base = model(**inp)["vertices"][-1]
        other_image = model(**{**inp, "image": torch.rand_like(inp["image"])})["vertices"][-1]
        other_body = model(**{**inp, "body_dr": _inputs(v, f, 2, seed=1)["body_dr"][1:]})["vertices"][-1]
    assert (other_image - base).abs().max() > 1e-6
    assert (other_body - base).abs().max() > 1e-3


def test_residual_start_is_near_the_input_body(small):
    v, f, _ = small
    model = _model(small).eval()
    inp = _inputs(v, f, 1)
    with torch.no_grad():
        out = model(**inp)
    body = model.decode(inp["body_dr"].double(), inp["centroid"].double()).float()
    assert (out["vertices"][-1] - body).abs().max() < 0.05


@pytest.mark.parametrize("kw", [dict(representation="coords"), dict(blocks=1), dict(norm="instance")])
def test_ablation_variants(small, kw):
    v, f, _ = small
    model = _model(small, **kw)
    out = model(**_inputs(v, f, 2))
    assert len(out["vertices"]) == kw.get("blocks", 2)
    assert out["vertices"][-1].shape == (2, 642, 3)
    if kw.get("representation") == "coords":
        assert out["dr"] == []
    out["vertices"][-1].sum().backward()


def test_bad_inputs_raise(small):
    v, f, _ = small
    model = _model(small)
    inp = _inputs(v, f, 1)
    with pytest.raises(ValueError, match="image: expected"):
        model(**{**inp, "image": inp["image"][:, :2]})
    with pytest.raises(ValueError, match="body_dr: expected"):
        model(**{**inp, "body_dr": inp["body_dr"][:, :-1]})
    bad = inp["K"].clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="K: contains NaN"):
        model(**{**inp, "K": bad})
    with pytest.raises(ValueError, match="representation"):
        ModelConfig(representation="xyz")


def test_body_template_model_builds_and_runs(body, tmp_path):
    torch.manual_seed(0)
    model = MGTNet(ModelConfig(), body.template_vertices, body.faces, cache_dir=tmp_path).eval()
    assert model.level_sizes[0] == body.n_vertices
    n_params = count_parameters(model)
    assert 1e5 < n_params < 2e7
    b = 1
    dr = torch.from_numpy(encode(body.template_vertices, body.faces, body.template_vertices[None])).float()
    K = torch.tensor([[200.0, 0, 64], [0, 200.0, 64], [0, 0, 1]])[None]
    rot = torch.tensor([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])[None]  # Z-up body -> camera (y down)
    with torch.no_grad():
        out = model(torch.rand(b, 3, 128, 128), dr, K, cam_R=rot, cam_t=torch.tensor([[0.0, 0.0, 4.0]]))
    assert out["vertices"][-1].shape == (1, body.n_vertices, 3)
    assert out["valid"].all()


def test_model_config_has_no_unused_extra_field():
    """``ModelConfig.extra`` was never read: it is gone, and configs naming it are refused like any unknown key."""
    import dataclasses

    from mgt.config import from_dict

    assert "extra" not in {f.name for f in dataclasses.fields(ModelConfig)}
    with pytest.raises(ValueError, match="unknown key"):
        from_dict(ModelConfig, {"width": 4, "extra": {}})


def test_strided_afen_samples_the_same_image_point(small):
    """afen_stride s: the projection reads the feature map at (u / s, v / s), the pixel the strided stem centred on
    image pixel (u, v): a model whose features are the image itself (delta stem, stride 2) and one at stride 1
    sample the same values where u and v are even."""
    from mgt.nn.projection import project_features

    v, f, _ = small
    x = _inputs(v, f, 1)
    model = _model(small, afen_stride=2)
    out = model(**x)
    assert out["vertices"][-1].shape == (1, 642, 3) and torch.isfinite(out["vertices"][-1]).all()
    out["vertices"][-1].sum().backward()
    assert model.afen.stem[0].weight.grad is not None
    # the K the strided model uses, on an image-sized map vs its 2x-subsampled copy
    image = x["image"][:, :1]
    verts = torch.tensor([[[0.0, 0.0, 3.0], [0.1, -0.1, 3.0]]])  # project to (24, 24) and (26, 22)
    K = torch.tensor([[[60.0, 0.0, 24.0], [0.0, 60.0, 24.0], [0.0, 0.0, 1.0]]])
    full, _ = project_features(image, verts, K)
    half, _ = project_features(image[:, :, ::2, ::2], verts, K * torch.tensor([[0.5], [0.5], [1.0]]))
    assert torch.allclose(full, half)
