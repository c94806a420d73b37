"""The one training harness behind ``mgt train`` and ``mgt train-normals``.

A task (``Task``) supplies its model, datasets, batches, loss and validation; the harness owns the rest:
run folder and config snapshot, exact resume (model, optimizer, scheduler, step, best value and RNG
states in ``checkpoints/last.pt``), warm-up + cosine schedule, gradient clipping, a stop with an error on
a non-finite loss or gradient, CSV + TensorBoard logging, SIGTERM / Ctrl-C (``last.pt`` saved), DDP through
``torchrun`` (gloo), and ``best.pt`` by the task's validation key.

Exact resume: the batch of step s is a pure function of (seed, s) (epoch-wise permutations of the training
set, split over ranks), augmentations are seeded by (seed, index, epoch), and RNG states are restored.
Checkpoints hold only tensors and plain containers (RNG states included), so they load with
``torch.load(weights_only=True)`` (``mgt.checkpoints``).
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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mgt.checkpoints import CheckpointError, config_differences, load_checkpoint, save_checkpoint
from mgt.config import to_dict
from mgt.errors import TrainingError
from mgt.io import atomic_write, remove_stale_temporaries, require_free_space

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 2  # 2: RNG states as tensors / plain numbers (weights_only-loadable)
MIN_FREE_BYTES = 256 * 2**20  # refuse to start a run on a disk with less free space than this
# settings that define the batch schedule and the samples: a resume must keep them (steps, lr... may change)
RESUME_FIXED = ("data", "train_split", "seed", "batch_size", "augment", "body_model", "gt_body_prob")


@dataclass
class RunConfig:
    """Settings every training task shares (each task's config extends this)."""

    data: str = "data/synth"  # folder written by `mgt generate`
    train_split: str = "train"
    val_split: str = "val"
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
    init: str = ""  # weights to start from (a checkpoint or exported weights of the same model config; "" = random)

    def __post_init__(self):
        ints = ("batch_size", "steps", "val_every", "val_samples", "log_every", "warmup_steps", "seed", "num_workers",
                "threads")
        for name in ints:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name} must be an integer, got {value!r}")
        for name in ("batch_size", "steps", "val_every", "val_samples", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("warmup_steps", "seed", "num_workers", "threads"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("lr", "lr_min_ratio", "weight_decay", "grad_clip"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if not 0 <= self.lr_min_ratio <= 1:
            raise ValueError(f"lr_min_ratio must be in [0, 1], got {self.lr_min_ratio}")
        if self.weight_decay < 0 or self.grad_clip < 0:
            raise ValueError("weight_decay and grad_clip must be >= 0 (grad_clip 0 = off)")
        for name in ("data", "train_split", "val_split"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ValueError(f"{name} must be a non-empty string")
        if not isinstance(self.init, str):
            raise ValueError(f"init must be a file path or empty, got {self.init!r}")


class Task:
    """What a training task supplies to ``run``. Subclasses set the attributes and implement the methods."""

    name = "train"  # progress bar and messages
    model_key = "model"  # key of the model's state dict in checkpoints
    val_key = "loss"  # validation value that selects best.pt (lower is better)

    def __init__(self, cfg: RunConfig):
        self.cfg = cfg

    def datasets(self) -> tuple:
        """(train dataset, validation dataset); the train set's ``item(i, epoch)`` seeds augmentation."""
        raise NotImplementedError

    def check_data(self, train_ds) -> None:
        """Raise a clear error when the data does not fit the task (e.g. another template)."""

    def build_model(self) -> torch.nn.Module:
        raise NotImplementedError

    def optimizer(self, model: torch.nn.Module) -> torch.optim.Optimizer:
        return torch.optim.Adam(model.parameters(), lr=self.cfg.lr, weight_decay=self.cfg.weight_decay)

    def collate(self, items: list) -> dict:
        return torch.utils.data.default_collate(items)

    def loss(self, net, batch: dict) -> tuple[torch.Tensor, dict]:
        """(scalar loss with grad, {name: float} parts incl. ``"loss"``)."""
        raise NotImplementedError

    def validate(self, model, val_ds) -> dict:
        """{name: float} with ``val_key``; the model is in eval mode here and put back into train mode after."""
        raise NotImplementedError

    def checkpoint_meta(self, model) -> dict:
        """Extra entries of every checkpoint (e.g. template and hierarchy hashes)."""
        return {}

    def check_resume(self, ckpt: dict, model, path: Path) -> None:
        """Raise when ``ckpt`` cannot continue into ``model``."""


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


def lr_factor(step: int, cfg: RunConfig) -> float:
    """Linear warm-up over ``warmup_steps``, then cosine decay to ``lr_min_ratio`` at ``steps``."""
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    t = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr_min_ratio + (1 - cfg.lr_min_ratio) * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


class _Indexed(torch.utils.data.Dataset):
    """Wraps a dataset so items are addressed by (index, epoch) (seeds the augmentation)."""

    def __init__(self, ds):
        self.ds = ds

    def __len__(self):
        return len(self.ds)

    def __getitem__(self, key):
        i, epoch = key
        return self.ds.item(int(i), int(epoch)) if hasattr(self.ds, "item") else self.ds[int(i)]


def raise_on_sigterm():
    """Make SIGTERM (``kill``, job schedulers) interrupt training like Ctrl-C, so last.pt is saved.

    Returns the previous handler (None when not in the main thread, where handlers cannot be set).
    """
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    return signal.signal(signal.SIGTERM, handler)


def rng_state() -> dict:
    """Torch, numpy and Python RNG states as tensors and plain numbers (safe to load with weights_only)."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()  # noqa: NPY002 - the global state is what we save
    version, internal, py_gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"kind": str(kind), "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "gauss": float(gauss)},
        "python": {"version": int(version), "state": torch.tensor(internal, dtype=torch.int64), "gauss": py_gauss},
    }


def set_rng_state(s: dict) -> None:
    """Restore what ``rng_state`` saved."""
    torch.set_rng_state(s["torch"])
    n = s["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))  # noqa: NPY002
    p = s["python"]
    random.setstate((p["version"], tuple(int(v) for v in p["state"].tolist()), p["gauss"]))


class Logger:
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


def _finite_parts(parts: dict) -> bool:
    return all(math.isfinite(v) for v in parts.values())


def load_init(task: Task, model: torch.nn.Module, path: Path) -> None:
    """Start ``model`` from the weights in ``path`` (``cfg.init``): a checkpoint or an exported (float16) file.

    Only the weights are taken: the optimizer, schedule and step start afresh (a fine-tune), unlike ``--resume``.

    Raises:
        CheckpointError: the file is unreadable, has another model config or template, or its weights do not fit.
    """
    from mgt.checkpoints import load_state, stored_model_config

    if not path.is_file():
        raise CheckpointError(f"init: {path} does not exist (a checkpoint or weights file to start from)")
    ckpt = load_checkpoint(path, model_key=task.model_key, what=f"weights for `mgt {task.name}` (init)")
    saved = stored_model_config(ckpt)
    own = to_dict(task.cfg.model) if hasattr(task.cfg, "model") else saved
    diff = config_differences(saved, own)
    if diff:
        raise CheckpointError(f"init: {path} holds another model config; differing fields: "
                              + "; ".join(f"model.{d}" for d in diff) + " (set them to the file's values)")
    task.check_resume(ckpt, model, path)
    load_state(model, ckpt[task.model_key], path)


def run(task: Task, run_dir: str | Path, resume: bool = False, progress: bool = True,
        stop_after: int | None = None) -> dict:
    """Train (or resume) ``task`` into ``run_dir``.

    Args:
        task: the task (its ``cfg`` is the resolved config).
        run_dir: output folder (``config.yaml``, ``metrics.csv``, ``tensorboard/``, ``checkpoints/{last,best}.pt``,
            ``summary.json``).
        resume: continue from ``run_dir/checkpoints/last.pt``.
        progress: show a progress bar (rank 0).
        stop_after: stop (with a checkpoint) after this many steps of this run, e.g. to time-box a session.

    Returns:
        {"steps", "best_val", "val_key", "train_losses", "run_dir"}.

    Raises:
        TrainingError: non-finite loss, gradient or validation value (names the step).
        CheckpointError / ValueError: an unusable ``last.pt`` or a config that differs from it in the model.
    """
    import torch.distributed as dist

    if stop_after is not None and (isinstance(stop_after, bool) or int(stop_after) < 1):
        raise ValueError(f"stop_after must be >= 1, got {stop_after}")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    owns_group = world > 1 and not dist.is_initialized()
    if owns_group:
        dist.init_process_group("gloo")
    try:
        return _run(task, run_dir, resume, progress, stop_after, world, rank)
    finally:
        # a gloo group left alive at interpreter exit can abort a rank ("terminate called without an active
        # exception") after the run itself succeeded; torn down here, by the code that created it
        if owns_group and dist.is_initialized():
            dist.destroy_process_group()


def _run(task: Task, run_dir, resume: bool, progress: bool, stop_after, world: int, rank: int) -> dict:
    """The body of :func:`run` once the process group (if any) exists."""
    import torch.distributed as dist
    from tqdm import tqdm

    cfg = task.cfg
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    run_dir = Path(run_dir)
    main = rank == 0
    ckpt_dir = run_dir / "checkpoints"
    last_path, best_path = ckpt_dir / "last.pt", ckpt_dir / "best.pt"
    if main:
        require_free_space(run_dir, MIN_FREE_BYTES, "training", "for its checkpoints; free some space")
        if ckpt_dir.is_dir():
            remove_stale_temporaries(ckpt_dir, stale_after_s=0.0)  # one run per folder: any temporary is dead

    ckpt = None
    if resume:  # checked before any data is read, so a bad file fails at once
        ckpt = load_checkpoint(last_path, model_key=task.model_key, what=f"a `mgt {task.name}` checkpoint")
        if not all(isinstance(ckpt.get(k), dict) for k in ("optimizer", "scheduler", "rng")):
            raise CheckpointError(f"{last_path}: a weights file, not a training checkpoint (no optimizer / RNG "
                                  "state); --resume needs the last.pt a run wrote")
        diff = config_differences(ckpt.get("model_config", {}), to_dict(cfg.model))
        if diff:
            raise CheckpointError(f"{last_path}: the run was trained with another model config; differing "
                                  "fields: " + "; ".join(f"model.{d}" for d in diff))
        saved = ckpt.get("config", {}) if isinstance(ckpt.get("config"), dict) else {}
        now = to_dict(cfg)
        schedule = [d for d in config_differences({k: saved.get(k) for k in RESUME_FIXED if k in saved},
                                                  {k: now.get(k) for k in RESUME_FIXED if k in saved})]
        if schedule:
            raise CheckpointError(f"{last_path}: an exact resume needs the run's data, seed, batch and augmentation; "
                                  "differing: " + "; ".join(schedule) + " (start a new run to change them)")
    train_ds, val_ds = task.datasets()
    task.check_data(train_ds)
    torch.manual_seed(cfg.seed)
    model = task.build_model()
    optimizer = task.optimizer(model)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, cfg))
    step, best = 0, float("inf")
    if ckpt is not None:
        task.check_resume(ckpt, model, last_path)
        model.load_state_dict(ckpt[task.model_key])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        step, best = int(ckpt["step"]), float(ckpt["best_val"])
        set_rng_state(ckpt["rng"])
    elif main and last_path.exists():
        raise ValueError(f"{run_dir} already holds a run; pass --resume to continue it or choose another folder")
    elif cfg.init:
        load_init(task, model, Path(cfg.init))
    if main:
        run_dir.mkdir(parents=True, exist_ok=True)
        import yaml

        atomic_write(run_dir / "config.yaml", lambda tmp: Path(tmp).write_text(yaml.safe_dump(to_dict(cfg))))

    def save(path: Path) -> None:
        save_checkpoint(path, {
            "version": CHECKPOINT_VERSION,
            task.model_key: model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "step": step,
            "best_val": best,
            "config": to_dict(cfg),
            "model_config": to_dict(cfg.model),
            "rng": rng_state(),
            **task.checkpoint_meta(model),
        })

    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model)
    logger = Logger(run_dir, main)

    global_batch = cfg.batch_size * world
    schedule = []
    end = cfg.steps if stop_after is None else min(cfg.steps, step + int(stop_after))
    for s in range(step, end):
        idx, ep = batch_indices(s, len(train_ds), global_batch, cfg.seed)
        sl = slice(rank * cfg.batch_size, (rank + 1) * cfg.batch_size)
        schedule.append(list(zip(idx[sl].tolist(), ep[sl].tolist(), strict=True)))
    loader = torch.utils.data.DataLoader(_Indexed(train_ds), batch_sampler=schedule, num_workers=cfg.num_workers,
                                         collate_fn=task.collate)
    bar = tqdm(total=cfg.steps, initial=step, disable=not (progress and main), unit="step", desc=task.name)
    t_last, seen = time.perf_counter(), 0
    history = []
    previous_handler = raise_on_sigterm()
    try:
        model.train()
        for batch in loader:
            loss, parts = task.loss(net, batch)
            finite = bool(torch.isfinite(loss.detach())) and _finite_parts(parts)
            if world > 1:  # every rank stops together (one rank waiting in an all-reduce would hang)
                flag = torch.tensor([1.0 if finite else 0.0])
                dist.all_reduce(flag, op=dist.ReduceOp.MIN)
                finite = bool(flag.item() > 0)
            if not finite:
                raise TrainingError(f"{task.name}: non-finite training loss at step {step + 1} "
                                    f"({', '.join(f'{k}={v:.4g}' for k, v in parts.items())}); the last good "
                                    f"checkpoint is {last_path} (check the data or lower lr)")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            # the norm is computed either way (max_norm inf: no clipping) to catch a non-finite gradient
            norm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip if cfg.grad_clip > 0 else math.inf)
            if not bool(torch.isfinite(norm)):
                raise TrainingError(f"{task.name}: non-finite gradient at step {step + 1}; the last good "
                                    f"checkpoint is {last_path}")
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
                val_ok = True
                if main:
                    model.eval()
                    with torch.no_grad():
                        val = task.validate(model, val_ds)
                    model.train()
                    val_ok = _finite_parts(val)
                if world > 1:  # rank 0's verdict reaches every rank before anyone waits at the barrier
                    flag = torch.tensor([1.0 if val_ok else 0.0])
                    dist.broadcast(flag, 0)
                    val_ok = bool(flag.item() > 0)
                if not val_ok:
                    detail = ", ".join(f"{k}={v:.4g}" for k, v in val.items()) if main else "on rank 0"
                    raise TrainingError(f"{task.name}: non-finite validation value at step {step} ({detail}); "
                                        f"check the {cfg.val_split!r} split of {cfg.data}")
                if main:
                    logger.write(step, "val", val)
                    if val[task.val_key] < best:
                        best = val[task.val_key]
                        save(best_path)
                    save(last_path)
                if world > 1:
                    dist.barrier()
    except KeyboardInterrupt:
        if main:
            save(last_path)
            log.warning("interrupted at step %d; saved %s (continue with --resume)", step, last_path)
        raise
    finally:
        bar.close()
        logger.close()
        if previous_handler is not None:
            signal.signal(signal.SIGTERM, previous_handler)
    summary = {"steps": step, "best_val": best, "val_key": task.val_key, "train_losses": history,
               "run_dir": str(run_dir)}
    if main:
        atomic_write(run_dir / "summary.json", lambda tmp: Path(tmp).write_text(
            json.dumps({k: v for k, v in summary.items() if k != "train_losses"}, indent=2)))
    if world > 1:  # no rank leaves (and tears the group down) while another still uses it
        dist.barrier()
    return summary
