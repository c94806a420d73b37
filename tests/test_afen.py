"""AFEN: shapes, gradients, sensitivity to the image and per-sample independence."""

from __future__ import annotations

import math

import pytest
import torch

from mgt.nn.afen import AFEN


@pytest.mark.parametrize("B,H,W", [(1, 8, 8), (2, 17, 23), (1, 5, 7), (3, 32, 20), (1, 1, 3)])
def test_output_shape(B, H, W):
    torch.manual_seed(0)
    net = AFEN()
    out = net(torch.rand(B, 3, H, W))
    assert out.shape == (B, 9, H, W)
    assert net.out_channels == 9
    assert torch.isfinite(out).all()


def test_configurable_channels():
    torch.manual_seed(0)
    net = AFEN(in_channels=4, width=8, n_blocks=3, taps=(1, 3), out_per_tap=2)
    assert len(net.blocks) == 3
    out = net(torch.rand(2, 4, 11, 9))
    assert out.shape == (2, 4, 11, 9)
    assert net.out_channels == 4


def test_instance_norm_variant():
    torch.manual_seed(0)
    net = AFEN(norm="instance")
    assert net(torch.rand(1, 3, 9, 13)).shape == (1, 9, 9, 13)


def test_gradients_reach_every_parameter():
    torch.manual_seed(0)
    net = AFEN(in_channels=4)
    image = torch.rand(2, 4, 12, 10, requires_grad=True)
    out = net(image)
    (out * torch.randn_like(out)).sum().backward()
    params = dict(net.named_parameters())
    assert len(params) > 0
    for name, p in params.items():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name
    assert image.grad is not None and image.grad.abs().sum() > 0


def test_every_head_contributes():
    torch.manual_seed(0)
    net = AFEN()
    out = net(torch.rand(1, 3, 10, 10))
    for k in range(3):
        assert out[:, 3 * k : 3 * k + 3].abs().sum() > 0


def test_changing_the_image_changes_the_output():
    torch.manual_seed(0)
    net = AFEN().eval()
    image = torch.rand(1, 3, 16, 16)
    other = image.clone()
    other[:, :, 5:9, 5:9] += 0.5
    with torch.no_grad():
        a, b = net(image), net(other)
    assert (a - b).abs().max() > 1e-4
    with torch.no_grad():
        assert torch.equal(net(image), a)  # deterministic


@pytest.mark.parametrize("mode", ["eval", "train"])
def test_batch_equals_single_calls(mode):
    torch.manual_seed(0)
    net = AFEN()
    net.train(mode == "train")
    images = torch.rand(2, 3, 13, 15)
    with torch.no_grad():
        batched = net(images)
        singles = torch.cat([net(images[i : i + 1]) for i in range(2)])
    torch.testing.assert_close(batched, singles, rtol=1e-5, atol=1e-5)


def test_input_checks():
    net = AFEN()
    with pytest.raises(ValueError, match="image"):
        net(torch.rand(3, 8, 8))
    with pytest.raises(ValueError, match="channels"):
        net(torch.rand(1, 4, 8, 8))
    with pytest.raises(ValueError, match="taps"):
        AFEN(taps=(2, 7))
    with pytest.raises(ValueError, match="taps"):
        AFEN(taps=(4, 2))
    with pytest.raises(ValueError, match="norm"):
        AFEN(norm="batch")
    with pytest.raises(ValueError, match="width"):
        AFEN(width=0)


@pytest.mark.parametrize("stride", [2, 4])
def test_strided_stem_keeps_feature_pixel_j_at_image_pixel_s_j(stride):
    """With a centre-delta stem kernel the strided stem samples the input at s*j exactly (what the projection
    layer assumes when it divides pixel coordinates by s), and the output has ceil(H/s) x ceil(W/s) pixels."""
    net = AFEN(in_channels=1, width=1, n_blocks=1, taps=(1,), out_per_tap=1, stride=stride)
    conv = net.stem[0]
    with torch.no_grad():
        conv.weight.zero_()
        conv.weight[0, 0, stride, stride] = 1.0
    x = torch.randn(2, 1, 37, 30)
    y = conv(x)
    assert y.shape[-2:] == (math.ceil(37 / stride), math.ceil(30 / stride))
    assert torch.allclose(y, x[:, :, ::stride, ::stride])
    assert net(x).shape == (2, 1, math.ceil(37 / stride), math.ceil(30 / stride))


def test_bad_stride_is_refused():
    with pytest.raises(ValueError, match="stride"):
        AFEN(stride=0)
