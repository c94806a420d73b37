"""AFEN: the appearance feature extraction network of MGTNet.

A fully convolutional residual network that keeps the input resolution. A 3x3 stem lifts the image to
``width`` channels, ``n_blocks`` residual blocks of 3x3 convolutions follow, and after selected blocks
(``taps``, 1-based) a 1x1 head maps the running features to ``out_per_tap`` channels. The heads are
concatenated, so the default network turns a (B, 3, H, W) image into a (B, 9, H, W) feature map that the
projection layer (:mod:`mgt.nn.projection`) samples at projected mesh vertices.

Normalisation is per sample (GroupNorm by default, InstanceNorm optionally), so the output of one image
never depends on the rest of the batch, batch size 1 trains fine, and train and eval mode agree.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


def _num_groups(channels: int, max_groups: int = 8) -> int:
    """The largest divisor of ``channels`` that is at most ``max_groups``."""
    for g in range(min(max_groups, channels), 0, -1):
        if channels % g == 0:
            return g
    return 1


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "group":
        return nn.GroupNorm(_num_groups(channels), channels)
    if kind == "instance":
        return nn.InstanceNorm2d(channels, affine=True)
    raise ValueError(f"norm must be 'group' or 'instance', got {kind!r}")


class ResBlock(nn.Module):
    """conv3x3-norm-ReLU-conv3x3-norm, plus identity skip, then ReLU. (B, C, H, W) -> (B, C, H, W)."""

    def __init__(self, channels: int, norm: str = "group"):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.norm1 = _norm(norm, channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.norm2 = _norm(norm, channels)
        self.act = nn.ReLU(inplace=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.act(self.norm1(self.conv1(x)))
        y = self.norm2(self.conv2(y))
        return self.act(x + y)


class AFEN(nn.Module):
    """Appearance feature extraction network.

    Args:
        in_channels: channels of the input image (3 for RGB, 4 for RGB plus a mask, ...).
        width: channels of the stem and of every residual block.
        n_blocks: number of residual blocks.
        taps: 1-based indices of the blocks after which a 1x1 head reads the features; strictly
            increasing, each in ``[1, n_blocks]``.
        out_per_tap: output channels of each head.
        norm: ``"group"`` (GroupNorm with up to 8 groups) or ``"instance"`` (affine InstanceNorm).
        stride: the stem's stride s (1 keeps the input resolution): the blocks run at 1/s of it (s^2 fewer
            pixels, an s times larger receptive field in image pixels); feature pixel j is at image pixel s * j.

    Shapes:
        input ``(B, in_channels, H, W)`` -> output ``(B, len(taps) * out_per_tap, H, W)``, the heads'
        outputs concatenated in ``taps`` order (channels ``[k * out_per_tap, (k + 1) * out_per_tap)`` come
        from tap ``taps[k]``). Any H, W >= 1 works (convolutions use zero padding, stride 1).
    """

    def __init__(
        self,
        in_channels: int = 3,
        width: int = 16,
        n_blocks: int = 6,
        taps: Sequence[int] = (2, 4, 6),
        out_per_tap: int = 3,
        norm: str = "group",
        stride: int = 1,
    ):
        super().__init__()
        for name, value in (("in_channels", in_channels), ("width", width), ("n_blocks", n_blocks),
                            ("out_per_tap", out_per_tap), ("stride", stride)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        taps = tuple(int(t) for t in taps)
        if not taps or any(b <= a for a, b in zip(taps, taps[1:], strict=False)) or taps[0] < 1 \
                or taps[-1] > n_blocks:
            raise ValueError(f"taps must be strictly increasing block indices in [1, {n_blocks}], got {taps}")
        self.in_channels = in_channels
        self.width = width
        self.taps = taps
        self.out_per_tap = out_per_tap
        self.out_channels = len(taps) * out_per_tap
        self.stride = stride

        # stride s: a (2s+1)-wide kernel centred on input pixel s*j gives output pixel j, so feature pixel j sits at
        # image pixel s*j (the projection divides pixel coordinates by s)
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, width, 2 * stride + 1, stride=stride, padding=stride, bias=False),
            _norm(norm, width),
            nn.ReLU(inplace=False),
        )
        self.blocks = nn.ModuleList(ResBlock(width, norm) for _ in range(n_blocks))
        self.heads = nn.ModuleDict({str(t): nn.Conv2d(width, out_per_tap, 1) for t in taps})

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """(B, in_channels, H, W) image -> (B, out_channels, ceil(H / stride), ceil(W / stride)) features."""
        if not isinstance(image, torch.Tensor) or image.ndim != 4:
            shape = tuple(image.shape) if isinstance(image, torch.Tensor) else type(image).__name__
            raise ValueError(f"image must be a (B, {self.in_channels}, H, W) tensor, got {shape}")
        if image.shape[1] != self.in_channels:
            raise ValueError(f"image must have {self.in_channels} channels, got shape {tuple(image.shape)}")
        x = self.stem(image)
        outs = []
        for i, block in enumerate(self.blocks, start=1):
            x = block(x)
            if i in self.taps:
                outs.append(self.heads[str(i)](x))
        return torch.cat(outs, dim=1)


__all__ = ["AFEN", "ResBlock"]
