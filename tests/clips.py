"""Tiny video clips and tiny exported weights for the video, resume and batch tests (plain helpers, no fixtures)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def write_turning_clip(mp4: Path, sample: dict, frames: int, shift_px: int, turn_rad: float, decimals: int,
                       mask_dir: Path | None = None) -> list[str]:
    """Write an MP4 of ``sample``'s image shifted ``shift_px`` more each frame and return the matching body lines
    (JSONL: the body estimate turned ``turn_rad`` more each frame about its centre, rounded to ``decimals``); with
    ``mask_dir``, the shifted mask of each frame as ``m<k:03d>.png`` there."""
    import cv2

    from mgt.io import write_image

    h, w = sample["image"].shape[:2]
    writer = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (w, h))
    est = sample["est_body_vertices"].astype(np.float64)
    c = est.mean(0)
    lines = []
    for k in range(frames):
        writer.write(cv2.cvtColor(np.roll(sample["image"], shift_px * k, axis=1), cv2.COLOR_RGB2BGR))
        a = turn_rad * k
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        lines.append(json.dumps({"frame": k, "vertices": np.round((est - c) @ rot.T + c, decimals).tolist()}))
        if mask_dir is not None:
            write_image(Path(mask_dir) / f"m{k:03d}.png",
                        np.roll(sample["mask"] > 0, shift_px * k, axis=1).astype(np.uint8) * 255)
    writer.release()
    return lines


def write_camera(path: Path, sample: dict) -> None:
    """``sample``'s camera as a camera JSON file."""
    Path(path).write_text(json.dumps({"K": sample["K"].tolist(), "R": sample["R"].tolist(),
                                      "t": sample["t"].tolist()}))


def tiny_weights(root: Path, body) -> Path:
    """``root/w.pt``: exported weights of a tiny untrained network (seed 0; its checkpoint ``root/ckpt.pt``)."""
    import torch

    from mgt.checkpoints import export_weights
    from mgt.config import to_dict
    from mgt.model import MGTNet, ModelConfig

    torch.manual_seed(0)
    model = MGTNet(ModelConfig(blocks=1, width=4, latent=8, heads=2, norm="instance", afen_width=4, afen_stride=4,
                               out_init_scale=0.1), body.template_vertices, body.faces)
    torch.save({"model": model.state_dict(), "model_config": to_dict(model.cfg), "template": model.topology,
                "config": {"body_model": "anny"}}, root / "ckpt.pt")
    export_weights(root / "ckpt.pt", root / "w.pt")
    return root / "w.pt"
