"""``mgt train-normals``: train the normal-map estimator (``mgt.nn.unet.NormalNet``) on generated renders.

Loss: mean ``1 - cos`` between predicted and rendered camera-space normals over the person mask. Batches
are a pure function of (seed, step) like ``mgt train``; ``last.pt`` (model, optimizer, scheduler, step,
RNG) is written atomically at every validation and on Ctrl-C / SIGTERM, so ``--resume`` continues exactly.
``mgt export-normals`` writes the float16 weights file (``mgt/assets/normals_default.pt``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from mgt.config import to_dict
from mgt.io import atomic_write
from mgt.nn.unet import NormalNet, NormalNetConfig, angular_error_deg


@dataclass
class NormalTrainConfig:
    data: str = "data/synth"
    train_split: str = "train"
    val_split: str = "val"
    model: NormalNetConfig = field(default_factory=NormalNetConfig)
    batch_size: int = 8
    steps: int = 1000
    lr: float = 2e-3
    lr_min_ratio: float = 0.05
    warmup_steps: int = 50
    weight_decay: float = 1e-4
    val_every: int = 250
    val_samples: int = 64
    log_every: int = 10
    seed: int = 0
    threads: int = 0

    def __post_init__(self):
        if self.batch_size < 1 or self.steps < 1 or self.val_every < 1 or self.log_every < 1:
            raise ValueError("batch_size, steps, val_every and log_every must be >= 1")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")


def _batch(ds, indices) -> dict:
    items = [ds.item(int(i), int(e)) for i, e in indices]
    return {k: torch.stack([it[k] for it in items]) for k in ("image", "normal", "mask")}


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


def train_normals(cfg: NormalTrainConfig, run_dir: str | Path, resume: bool = False, progress: bool = True,
                  stop_after: int | None = None) -> dict:
    """Train (or resume) the normal estimator into ``run_dir``; returns a summary."""
    import yaml
    from tqdm import tqdm

    from mgt.data.dataset import ShardDataset
    from mgt.training.train import _Logger, _raise_on_sigterm, _rng_state, _set_rng_state, batch_indices, lr_factor

    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    run_dir = Path(run_dir)
    train_ds, val_ds = ShardDataset(cfg.data, cfg.train_split, seed=cfg.seed), ShardDataset(cfg.data, cfg.val_split)
    torch.manual_seed(cfg.seed)
    model = NormalNet(cfg.model)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, cfg))
    last, best_path = run_dir / "checkpoints" / "last.pt", run_dir / "checkpoints" / "best.pt"
    step, best = 0, float("inf")
    if resume:
        ck = _load(last)
        model.load_state_dict(ck["normal_model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        step, best = int(ck["step"]), float(ck["best_val"])
        _set_rng_state(ck["rng"])
    elif last.exists():
        raise ValueError(f"{run_dir} already holds a run; pass --resume to continue it or choose another folder")
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write(run_dir / "config.yaml", lambda tmp: Path(tmp).write_text(yaml.safe_dump(to_dict(cfg))))

    def save(path: Path) -> None:
        state = {"normal_model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                 "step": step, "best_val": best, "rng": _rng_state(), "config": to_dict(cfg),
                 "model_config": to_dict(cfg.model)}
        atomic_write(path, lambda tmp: torch.save(state, tmp))

    logger = _Logger(run_dir, True)
    end = cfg.steps if stop_after is None else min(cfg.steps, step + int(stop_after))
    bar = tqdm(total=cfg.steps, initial=step, disable=not progress, unit="step", desc="train-normals")
    previous = _raise_on_sigterm()
    t_last, seen = time.perf_counter(), 0
    try:
        model.train()
        while step < end:
            idx, ep = batch_indices(step, len(train_ds), cfg.batch_size, cfg.seed)
            b = _batch(train_ds, zip(idx.tolist(), ep.tolist(), strict=True))
            loss = normal_loss(model(b["image"]), b["normal"], b["mask"])
            if not torch.isfinite(loss):
                raise ValueError(f"train-normals: non-finite loss at step {step}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            seen += cfg.batch_size
            loss = float(loss.detach())
            bar.update(1)
            if step % cfg.log_every == 0 or step == end:
                rate = seen / max(time.perf_counter() - t_last, 1e-9)
                t_last, seen = time.perf_counter(), 0
                logger.write(step, "train", {"loss": loss, "lr": sched.get_last_lr()[0], "samples_per_s": rate})
                bar.set_postfix(loss=f"{loss:.4f}", sps=f"{rate:.1f}")
            if step % cfg.val_every == 0 or step == end:
                val = evaluate_normals(model, val_ds, cfg.val_samples, cfg.batch_size)
                model.train()
                logger.write(step, "val", val)
                if val["angular_error_deg"] < best:
                    best = val["angular_error_deg"]
                    save(best_path)
                save(last)
    except KeyboardInterrupt:
        save(last)
        raise
    finally:
        bar.close()
        logger.close()
        if previous is not None:
            import signal

            signal.signal(signal.SIGTERM, previous)
    summary = {"steps": step, "best_val_angular_error_deg": best, "run_dir": str(run_dir)}
    atomic_write(run_dir / "summary.json", lambda tmp: Path(tmp).write_text(json.dumps(summary, indent=2)))
    return summary
