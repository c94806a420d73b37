"""``mgt train``: train MGTNet on generated (or registered) data, single process or DDP via ``torchrun``.

Loss (paper eq. 3): the sum over blocks of the mean squared DR error against the ground-truth DR, plus an
vertex term (mean squared vertex error in cm^2 of every block's rebuilt mesh, by default with each mesh's
centroid removed: the rebuild keeps the body estimate's centroid, so its depth error is not the network's to
fix and would otherwise dominate the term). The ``coords`` variant (w/o DR) has no DR, so it trains on the
vertex term only (weight ``loss.coords_vertex_weight``).

Exact resume: the batch of step s is a pure function of (seed, s) (epoch-wise permutations of the
training set, split over ranks), augmentations are seeded by (seed, index, epoch), and the checkpoint
holds model, optimizer, scheduler, step and RNG states, so ``--resume`` continues the same loss curve.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import random
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mgt.config import to_dict
from mgt.data.dataset import Augment
from mgt.io import atomic_write
from mgt.model import MGTNet, ModelConfig

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 1


@dataclass
class LossConfig:
    dr_weight: float = 1.0  # weight of the per-block DR error (paper eq. 3)
    vertex_weight: float = 0.01  # weight of the per-block vertex error in cm^2 (DR models)
    coords_vertex_weight: float = 1.0  # vertex error weight for the coords (w/o DR) variant
    center_vertices: bool = True  # vertex term after removing each mesh's centroid (translation-free)


@dataclass
class TrainConfig:
    """Training settings; saved resolved in the run folder and in every checkpoint."""

    data: str = "data/synth"  # folder written by `mgt generate`
    train_split: str = "train"
    val_split: str = "val"
    body_model: str = "anny"
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    augment: Augment = field(default_factory=Augment)
    batch_size: int = 4  # per process
    steps: int = 3000
    lr: float = 1e-3
    lr_min_ratio: float = 0.05  # cosine decay to lr * lr_min_ratio
    warmup_steps: int = 100
    weight_decay: float = 0.0
    grad_clip: float = 1.0  # max gradient norm (0 = off)
    val_every: int = 250
    val_samples: int = 64
    log_every: int = 10
    seed: int = 0
    num_workers: int = 0  # DataLoader worker processes
    threads: int = 0  # torch threads per process (0 = torch's default)

    def __post_init__(self):
        if self.batch_size < 1 or self.steps < 1 or self.val_every < 1 or self.log_every < 1:
            raise ValueError("batch_size, steps, val_every and log_every must be >= 1")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")


# ---------------------------------------------------------------------------------------------------
def batch_indices(step: int, n: int, global_batch: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices and epochs of the global batch of ``step`` (epoch-wise seeded permutations)."""
    pos = step * global_batch + np.arange(global_batch)
    epochs = pos // n
    idx = np.empty(global_batch, dtype=np.int64)
    for e in np.unique(epochs):
        perm = np.random.default_rng(np.random.SeedSequence([seed, int(e)])).permutation(n)
        sel = epochs == e
        idx[sel] = perm[pos[sel] % n]
    return idx, epochs


class _Indexed(torch.utils.data.Dataset):
    """Wraps a dataset so items are addressed by (index, epoch) (seeds the augmentation)."""

    def __init__(self, ds):
        self.ds = ds

    def __len__(self):
        return len(self.ds)

    def __getitem__(self, key):
        i, epoch = key
        return self.ds.item(int(i), int(epoch)) if hasattr(self.ds, "item") else self.ds[int(i)]


def _raise_on_sigterm():
    """Make SIGTERM (``kill``, job schedulers) interrupt training like Ctrl-C, so last.pt is saved.

    Returns the previous handler (None when not in the main thread, where handlers cannot be set).
    """
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    return signal.signal(signal.SIGTERM, handler)


def lr_factor(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    t = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr_min_ratio + (1 - cfg.lr_min_ratio) * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def compute_loss(out: dict, batch: dict, cfg: TrainConfig, representation: str) -> tuple[torch.Tensor, dict]:
    """Total loss and its parts (floats) for one batch."""
    parts = {}
    total = torch.zeros((), dtype=torch.float32)
    gt_v = batch["gt_vertices"].float()
    if cfg.loss.center_vertices:
        gt_v = gt_v - gt_v.mean(1, keepdim=True)
    for k, v in enumerate(out["vertices"]):
        v = v.float()
        if cfg.loss.center_vertices:
            v = v - v.mean(1, keepdim=True)
        if representation == "dr":
            dr_err = (out["dr"][k] - batch["dr_gt"].float()).square().mean()
            parts[f"dr_{k}"] = float(dr_err.detach())
            total = total + cfg.loss.dr_weight * dr_err
        weight = cfg.loss.vertex_weight if representation == "dr" else cfg.loss.coords_vertex_weight
        v_err = ((v - gt_v) * 100.0).square().sum(-1).mean()  # cm^2
        parts[f"v_{k}"] = float(v_err.detach())
        if weight:
            total = total + weight * v_err
    parts["loss"] = float(total.detach())
    return total, parts


def _rng_state() -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}  # noqa: NPY002


def _set_rng_state(s: dict) -> None:
    torch.set_rng_state(s["torch"])
    np.random.set_state(s["numpy"])  # noqa: NPY002
    random.setstate(s["python"])


def save_checkpoint(path: Path, model: MGTNet, optimizer, scheduler, step: int, best: float, cfg: TrainConfig):
    state = {
        "version": CHECKPOINT_VERSION,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "step": step,
        "best_val": best,
        "config": to_dict(cfg),
        "model_config": to_dict(cfg.model),
        "template": model.topology,
        "hierarchy": model.hierarchy_hash,
        "rng": _rng_state(),
    }
    atomic_write(path, lambda tmp: torch.save(state, tmp))


def load_checkpoint(path: str | Path, model_key: str = "model", what: str = "an mgt checkpoint") -> dict:
    """A checkpoint or weights dict (``model_key`` and ``model_config`` present), with clear errors."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - unreadable file -> clear message
        raise ValueError(f"{path}: not a readable checkpoint ({exc})") from exc
    if not isinstance(ckpt, dict) or model_key not in ckpt or "model_config" not in ckpt:
        raise ValueError(f"{path}: not {what}")
    return ckpt


class _Logger:
    """CSV (always) and TensorBoard (when installed) metrics; rank 0 only."""

    def __init__(self, run_dir: Path, enabled: bool):
        self.enabled = enabled
        self.path = run_dir / "metrics.csv"
        self.tb = None
        if enabled:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(run_dir / "tensorboard"))
            except ImportError:
                log.warning("tensorboard is not installed; logging to metrics.csv only")

    def write(self, step: int, split: str, values: dict) -> None:
        if not self.enabled:
            return
        new = not self.path.exists()
        with open(self.path, "a", newline="") as fh:
            w = csv.writer(fh)
            if new:
                w.writerow(["step", "split", "key", "value"])
            for k, v in values.items():
                w.writerow([step, split, k, f"{v:.6g}"])
        if self.tb is not None:
            for k, v in values.items():
                self.tb.add_scalar(f"{split}/{k}", v, step)
            self.tb.flush()

    def close(self):
        if self.tb is not None:
            self.tb.close()


@torch.no_grad()
def validate(model: MGTNet, ds, cfg: TrainConfig) -> dict:
    """Mean loss parts and final-block vertex error (cm) over the first ``val_samples`` items."""
    model.eval()
    n = min(cfg.val_samples, len(ds))
    sums: dict[str, float] = {}
    v_err = []
    for start in range(0, n, cfg.batch_size):
        batch = torch.utils.data.default_collate([ds[i] for i in range(start, min(n, start + cfg.batch_size))])
        out = model(**model_inputs(batch))
        _, parts = compute_loss(out, batch, cfg, cfg.model.representation)
        b = batch["image"].shape[0]
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + v * b
        v_err.append(((out["vertices"][-1].float() - batch["gt_vertices"].float()).norm(dim=-1) * 100).mean(1))
    model.train()
    res = {k: v / n for k, v in sums.items()}
    res["vertex_cm"] = float(torch.cat(v_err).mean())
    return res


def train(cfg: TrainConfig, run_dir: str | Path, resume: bool = False, template=None, progress: bool = True,
          stop_after: int | None = None) -> dict:
    """Train (or resume) into ``run_dir``; returns a summary.

    Args:
        cfg: resolved ``TrainConfig``; run_dir: output folder (checkpoints, metrics, config).
        resume: continue from ``run_dir/checkpoints/last.pt``.
        template: optional (vertices, faces) instead of the body model's template.
        stop_after: stop (with a checkpoint) after this many steps of this run, e.g. to time-box a session.
    """
    import torch.distributed as dist
    from tqdm import tqdm

    from mgt.data.dataset import ShardDataset

    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("gloo")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    run_dir = Path(run_dir)
    main = rank == 0
    if template is None:
        from mgt.body import get_body_model

        body = get_body_model(cfg.body_model)
        template = (body.template_vertices, body.faces)
    train_ds = ShardDataset(cfg.data, cfg.train_split, augment=cfg.augment, seed=cfg.seed)
    val_ds = ShardDataset(cfg.data, cfg.val_split)
    n_vertices = train_ds.shards[0].fields["dr_gt"]["shape"][0]
    if n_vertices != len(template[0]):
        raise ValueError(f"{cfg.data}: samples have {n_vertices} vertices, the template has {len(template[0])}")

    torch.manual_seed(cfg.seed)
    model = MGTNet(cfg.model, template[0], template[1])
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, cfg))
    step, best = 0, float("inf")
    last_path, best_path = run_dir / "checkpoints" / "last.pt", run_dir / "checkpoints" / "best.pt"
    if resume:
        ckpt = load_checkpoint(last_path)
        if ckpt["template"] != model.topology:
            raise ValueError(f"{last_path}: trained on another template topology")
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        step, best = int(ckpt["step"]), float(ckpt["best_val"])
        _set_rng_state(ckpt["rng"])
    elif main and last_path.exists():
        raise ValueError(f"{run_dir} already holds a run; pass --resume to continue it or choose another folder")
    if main:
        run_dir.mkdir(parents=True, exist_ok=True)
        import yaml

        atomic_write(run_dir / "config.yaml", lambda tmp: Path(tmp).write_text(yaml.safe_dump(to_dict(cfg))))
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model)
    logger = _Logger(run_dir, main)

    global_batch = cfg.batch_size * world
    schedule = []
    end = cfg.steps if stop_after is None else min(cfg.steps, step + int(stop_after))
    for s in range(step, end):
        idx, ep = batch_indices(s, len(train_ds), global_batch, cfg.seed)
        sl = slice(rank * cfg.batch_size, (rank + 1) * cfg.batch_size)
        schedule.append(list(zip(idx[sl].tolist(), ep[sl].tolist(), strict=True)))
    loader = torch.utils.data.DataLoader(_Indexed(train_ds), batch_sampler=schedule, num_workers=cfg.num_workers)
    bar = tqdm(total=cfg.steps, initial=step, disable=not (progress and main), unit="step", desc="train")
    t_last, seen = time.perf_counter(), 0
    history = []
    previous_handler = _raise_on_sigterm()
    try:
        for batch in loader:
            out = net(**model_inputs(batch))
            loss, parts = compute_loss(out, batch, cfg, cfg.model.representation)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            optimizer.step()
            scheduler.step()
            step += 1
            seen += global_batch
            if world > 1:  # log the mean over all ranks (= the loss of the global batch)
                keys = sorted(parts)
                t = torch.tensor([parts[k] for k in keys], dtype=torch.float64)
                dist.all_reduce(t)
                parts = {k: float(v) / world for k, v in zip(keys, t, strict=True)}
            history.append(parts["loss"])
            bar.update(1)
            if step % cfg.log_every == 0 or step == end:
                rate = seen / max(time.perf_counter() - t_last, 1e-9)
                t_last, seen = time.perf_counter(), 0
                logger.write(step, "train", {**parts, "lr": scheduler.get_last_lr()[0], "samples_per_s": rate})
                bar.set_postfix(loss=f"{parts['loss']:.4g}", sps=f"{rate:.1f}")
            if step % cfg.val_every == 0 or step == end:
                if main:
                    val = validate(model, val_ds, cfg)
                    logger.write(step, "val", val)
                    key = val["loss"]
                    if key < best:
                        best = key
                        save_checkpoint(best_path, model, optimizer, scheduler, step, best, cfg)
                    save_checkpoint(last_path, model, optimizer, scheduler, step, best, cfg)
                if world > 1:
                    dist.barrier()
    except KeyboardInterrupt:
        if main:
            save_checkpoint(last_path, model, optimizer, scheduler, step, best, cfg)
            log.warning("interrupted at step %d; saved %s (continue with --resume)", step, last_path)
        raise
    finally:
        bar.close()
        logger.close()
        if previous_handler is not None:
            signal.signal(signal.SIGTERM, previous_handler)
    summary = {"steps": step, "best_val_loss": best, "train_losses": history, "run_dir": str(run_dir)}
    if main:
        atomic_write(run_dir / "summary.json", lambda tmp: Path(tmp).write_text(
            json.dumps({k: v for k, v in summary.items() if k != "train_losses"}, indent=2)))
    return summary
