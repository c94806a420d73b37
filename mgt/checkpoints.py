"""Shipped-weights files: half-precision model state plus everything needed to rebuild and describe it."""

from __future__ import annotations

from pathlib import Path

import torch

from mgt.io import atomic_write

WEIGHTS_FORMAT = "mgt-weights-1"
MAX_BYTES = 20 * 2**20
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "assets" / "mgt_default.pt"


def export_weights(checkpoint: str | Path, out: str | Path, metrics: dict | None = None) -> Path:
    """Write a checkpoint's model as float16 with its configs, template and hierarchy hashes and ``metrics``.

    The hierarchy hash is the checkpoint's, or (older checkpoints) that of the hierarchy this machine builds
    for the checkpoint's template and ratios.

    Raises:
        ValueError: if the result would exceed ``MAX_BYTES`` (20 MiB) or the checkpoint is unreadable.
    """
    from mgt.train import load_checkpoint

    ckpt = load_checkpoint(checkpoint)
    hierarchy = ckpt.get("hierarchy")
    if hierarchy is None:
        from mgt.evaluate import model_from_checkpoint

        hierarchy = model_from_checkpoint(checkpoint, ckpt=ckpt).hierarchy_hash
    state = {k: v.half() if v.is_floating_point() else v for k, v in ckpt["model"].items()}
    payload = {
        "format": WEIGHTS_FORMAT,
        "model": state,
        "model_config": ckpt["model_config"],
        "template": ckpt["template"],
        "hierarchy": hierarchy,
        "body_model": ckpt.get("config", {}).get("body_model", "anny"),
        "train_config": ckpt.get("config"),
        "step": ckpt.get("step"),
        "metrics": metrics or {},
    }
    n_bytes = sum(v.numel() * v.element_size() for v in state.values())
    if n_bytes > MAX_BYTES:
        raise ValueError(
            f"{checkpoint}: {n_bytes / 2**20:.1f} MiB of weights in float16, over the {MAX_BYTES >> 20} MiB cap"
        )
    return atomic_write(out, lambda tmp: torch.save(payload, tmp))
