"""``mgt train-normals``: train the normal-map estimator (``mgt.nn.unet.NormalNet``) on generated renders.

Loss: mean ``1 - cos`` between predicted and rendered camera-space normals over the person mask. The run
(batches a pure function of (seed, step), ``last.pt`` at every validation and on Ctrl-C / SIGTERM, exact
``--resume``) is the shared harness of ``mgt.training.harness``. ``mgt export-normals`` writes the float16
weights file (``mgt/assets/normals_default.pt``, see ``mgt.checkpoints``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from mgt.nn.unet import NormalNet, NormalNetConfig, angular_error_deg
from mgt.training.harness import RunConfig, Task, run


@dataclass
class NormalTrainConfig(RunConfig):
    """Normal-estimator training settings (shared ones in ``RunConfig``, with this task's defaults)."""

    model: NormalNetConfig = field(default_factory=NormalNetConfig)
    batch_size: int = 8
    steps: int = 1000
    lr: float = 2e-3
    warmup_steps: int = 50
    weight_decay: float = 1e-4
    grad_clip: float = 0.0  # max gradient norm (0 = off)


def _collate(items: list) -> dict:
    return {k: torch.stack([it[k] for it in items]) for k in ("image", "normal", "mask")}


def _batch(ds, indices) -> dict:
    return _collate([ds.item(int(i), int(e)) for i, e in indices])


def normal_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean (1 - cos) over mask pixels of the batch."""
    cos = (pred * target).sum(1, keepdim=True)
    return ((1.0 - cos) * mask).sum() / mask.sum().clamp_min(1.0)


def evaluate_normals(model: NormalNet, ds, count: int | None = None, batch_size: int = 8) -> dict:
    """Mean +- std over samples of the mean angular error (degrees) inside the mask, and the median pixel error."""
    model.eval()
    n = len(ds) if count is None else min(count, len(ds))
    errs = []
    with torch.no_grad():
        for start in range(0, n, batch_size):
            b = _batch(ds, [(i, 0) for i in range(start, min(n, start + batch_size))])
            errs.append(angular_error_deg(model(b["image"]), b["normal"], b["mask"]))
    e = torch.cat(errs).numpy()
    return {"angular_error_deg": float(e.mean()), "angular_error_std": float(e.std()), "samples": int(n)}


class NormalTask(Task):
    """``mgt train-normals``: NormalNet on the renders' images, masks and normal maps."""

    name = "train-normals"
    model_key = "normal_model"
    val_key = "angular_error_deg"

    def datasets(self):
        from mgt.data.dataset import ShardDataset

        cfg = self.cfg
        return ShardDataset(cfg.data, cfg.train_split, seed=cfg.seed), ShardDataset(cfg.data, cfg.val_split)

    def build_model(self) -> NormalNet:
        return NormalNet(self.cfg.model)

    def optimizer(self, model):
        return torch.optim.AdamW(model.parameters(), lr=self.cfg.lr, weight_decay=self.cfg.weight_decay)

    def collate(self, items: list) -> dict:
        return _collate(items)

    def loss(self, net, batch):
        loss = normal_loss(net(batch["image"]), batch["normal"], batch["mask"])
        return loss, {"loss": float(loss.detach())}

    def validate(self, model, val_ds) -> dict:
        return evaluate_normals(model, val_ds, self.cfg.val_samples, self.cfg.batch_size)


def train_normals(cfg: NormalTrainConfig, run_dir: str | Path, resume: bool = False, progress: bool = True,
                  stop_after: int | None = None) -> dict:
    """Train (or resume) the normal estimator into ``run_dir``; returns {"steps", "best_val_angular_error_deg",
    "run_dir"}."""
    summary = run(NormalTask(cfg), run_dir, resume=resume, progress=progress, stop_after=stop_after)
    return {"steps": summary["steps"], "best_val_angular_error_deg": summary["best_val"],
            "run_dir": summary["run_dir"]}
