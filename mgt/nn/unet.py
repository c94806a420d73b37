"""A small U-Net that estimates the camera-space front normal map of a person from an RGB image."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F


@dataclass
class NormalNetConfig:
    base: int = 16  # channels of the first level (doubles per level)
    levels: int = 4  # resolution levels (the input side must be divisible by 2 ** (levels - 1))
    groups: int = 8  # GroupNorm groups
    scale: float = 0.5  # the U-Net runs at this fraction of the input resolution; the output is upsampled

    def __post_init__(self):
        if self.base < 4 or self.levels < 2 or self.base % self.groups:
            raise ValueError("base must be >= 4 and divisible by groups, levels >= 2")
        if not 0.0 < self.scale <= 1.0:
            raise ValueError(f"scale must be in (0, 1], got {self.scale}")


def _block(cin: int, cout: int, groups: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.GroupNorm(groups, cout), nn.ReLU(True),
                         nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.GroupNorm(groups, cout), nn.ReLU(True))


class NormalNet(nn.Module):
    """(B, 3, H, W) RGB in [0, 1] -> (B, 3, H, W) unit camera-space normals (OpenCV axes)."""

    def __init__(self, cfg: NormalNetConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or NormalNetConfig()
        ch = [cfg.base * 2 ** k for k in range(cfg.levels)]
        self.enc = nn.ModuleList([_block(3 if k == 0 else ch[k - 1], ch[k], cfg.groups) for k in range(cfg.levels)])
        self.dec = nn.ModuleList([_block(ch[k + 1] + ch[k], ch[k], cfg.groups) for k in range(cfg.levels - 1)])
        self.out = nn.Conv2d(ch[0], 3, 1)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        m = round(2 ** (self.cfg.levels - 1) / self.cfg.scale)
        if image.dim() != 4 or image.shape[1] != 3 or image.shape[2] % m or image.shape[3] % m:
            raise ValueError(f"image: expected (B, 3, H, W) with H, W divisible by {m}, got {tuple(image.shape)}")
        size = image.shape[2:]
        h = image * 2.0 - 1.0
        if self.cfg.scale != 1.0:
            h = F.interpolate(h, scale_factor=self.cfg.scale, mode="bilinear", align_corners=False, antialias=True)
        skips = []
        for k, enc in enumerate(self.enc):
            h = enc(h if k == 0 else F.max_pool2d(h, 2))
            skips.append(h)
        for k in reversed(range(len(self.dec))):
            h = F.interpolate(h, scale_factor=2.0, mode="bilinear", align_corners=False)
            h = self.dec[k](torch.cat([h, skips[k]], dim=1))
        n = self.out(h)
        if n.shape[2:] != size:
            n = F.interpolate(n, size=size, mode="bilinear", align_corners=False)
        return n / n.norm(dim=1, keepdim=True).clamp_min(1e-6)


def angular_error_deg(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B,) mean angle in degrees between (B, 3, H, W) normal maps over ``mask`` (B, 1, H, W) pixels."""
    cos = (pred * target).sum(1, keepdim=True).clamp(-1.0, 1.0)
    ang = torch.rad2deg(torch.arccos(cos)) * mask
    return ang.sum((1, 2, 3)) / mask.sum((1, 2, 3)).clamp_min(1.0)


def estimate_normals(model: NormalNet, image: np.ndarray) -> np.ndarray:
    """(H, W, 3) float camera-space normals for an (H, W, 3) uint8 RGB image (H, W padded internally)."""
    h, w = image.shape[:2]
    m = round(2 ** (model.cfg.levels - 1) / model.cfg.scale)
    ph, pw = (-h) % m, (-w) % m
    x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None].float() / 255.0
    x = F.pad(x, (0, pw, 0, ph), mode="replicate")
    with torch.no_grad():
        n = model(x)[0, :, :h, :w]
    return n.permute(1, 2, 0).double().numpy()
