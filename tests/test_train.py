import csv
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mesh_ops import encode
from mgt.checkpoints import load_checkpoint
from mgt.data.shards import write_shard
from mgt.model import ModelConfig
from mgt.training.train import TrainConfig, batch_indices, train

SMALL = dict(width=4, latent=8, heads=2, norm="instance", afen_width=4)


def fake_split(body, root: Path, split: str, count: int, seed: int, size: int = 24) -> None:
    """Tiny stand-in data: random images, bodies in random poses, 'clothes' as smooth offsets."""
    rng = np.random.default_rng(seed)
    p = body.default_params(count)
    p.bone_rotations = torch.from_numpy(0.2 * rng.normal(size=p.bone_rotations.shape))
    est = body.pose(p).numpy()
    gt = est + 0.01 * np.sin(4 * est[..., [1, 2, 0]])
    dr_est = encode(body.template_vertices, body.faces, est)
    dr_gt = encode(body.template_vertices, body.faces, gt, guide=dr_est)
    K = np.array([[size * 0.9, 0, size / 2], [0, size * 0.9, size / 2], [0, 0, 1.0]])
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    samples = [{
        "image": rng.integers(0, 255, (size, size, 3), dtype=np.uint8), "mask": np.ones((size, size), np.uint8),
        "K": K, "R": R, "t": np.array([0.0, 0.0, 2.5]), "dr_est": dr_est[k].astype(np.float32),
        "dr_gt": dr_gt[k].astype(np.float32), "est_body_vertices": est[k].astype(np.float32),
        "gt_vertices": gt[k].astype(np.float32), "gt_body_vertices": (est[k] + 0.003).astype(np.float32),
    } for k in range(count)]
    write_shard(root / split / "shard_00000", samples, [{"index": k} for k in range(count)])


@pytest.fixture(scope="module")
def data(body, tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    fake_split(body, root, "train", 6, 0)
    fake_split(body, root, "val", 2, 1)
    return root


def _cfg(data, **kw):
    base = dict(data=str(data), model=ModelConfig(**SMALL), batch_size=2, steps=6, val_every=3, log_every=1,
                warmup_steps=2, val_samples=2, lr=3e-3)
    base.update(kw)
    return TrainConfig(**base)


def test_batch_schedule_is_a_permutation_per_epoch():
    seen = np.concatenate([batch_indices(s, 10, 5, seed=3)[0] for s in range(2)])
    assert sorted(seen.tolist()) == list(range(10))
    idx, ep = batch_indices(1, 4, 3, seed=0)  # samples 3..5 straddle epochs 0 and 1
    assert ep.tolist() == [0, 1, 1]
    np.testing.assert_array_equal(idx, batch_indices(1, 4, 3, seed=0)[0])


def test_training_runs_logs_and_checkpoints(data, tmp_path):
    summary = train(_cfg(data), tmp_path / "run", progress=False)
    assert summary["steps"] == 6 and np.isfinite(summary["train_losses"]).all()
    assert (tmp_path / "run" / "config.yaml").is_file()
    ckpt = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    assert ckpt["step"] == 6 and ckpt["config"]["model"]["width"] == 4
    assert (tmp_path / "run" / "checkpoints" / "best.pt").is_file()
    rows = list(csv.DictReader(open(tmp_path / "run" / "metrics.csv")))
    assert {r["split"] for r in rows} == {"train", "val"}
    with pytest.raises(ValueError, match="already holds a run"):
        train(_cfg(data), tmp_path / "run", progress=False)


def test_resume_continues_the_same_loss_curve(data, tmp_path):
    full = train(_cfg(data), tmp_path / "a", progress=False)["train_losses"]
    first = train(_cfg(data), tmp_path / "b", progress=False, stop_after=3)["train_losses"]
    rest = train(_cfg(data), tmp_path / "b", resume=True, progress=False)["train_losses"]
    np.testing.assert_allclose(first + rest, full, rtol=1e-6)


def test_ground_truth_body_inputs_change_the_loss_and_resume_keeps_the_setting(data, tmp_path):
    base = train(_cfg(data, steps=2), tmp_path / "a", progress=False)["train_losses"]
    swapped = train(_cfg(data, steps=2, gt_body_prob=1.0), tmp_path / "b", progress=False)["train_losses"]
    assert np.isfinite(swapped).all() and not np.allclose(base, swapped)
    with pytest.raises(Exception, match="gt_body_prob"):
        train(_cfg(data, steps=4, gt_body_prob=0.5), tmp_path / "b", resume=True, progress=False)


def _train_losses(run_dir: Path) -> list[float]:
    rows = csv.DictReader(open(run_dir / "metrics.csv"))
    return [float(r["value"]) for r in rows if r["split"] == "train" and r["key"] == "loss"]


@pytest.mark.slow
def test_two_process_ddp_matches_one_process(data, tmp_path, body):
    """torchrun with 2 gloo processes of batch 1 follows the curve of one process with batch 2."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    torchrun = Path(sys.executable).with_name("torchrun")
    overrides = [f"data={data}", "steps=4", "val_every=2", "log_every=1", "warmup_steps=2",
                 "val_samples=2", "lr=0.003"] + [f"model.{k}={v}" for k, v in SMALL.items()]
    # both runs single-threaded: the vertex term magnifies thread-order float32 round-off (~1e-3 relative)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "mgt.cli", "train", *overrides, "batch_size=2",
                           "--run-dir", str(tmp_path / "single"), "--no-progress"],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc = subprocess.run(
        [str(torchrun), "--nproc_per_node", "2", "--master_addr", "127.0.0.1", "--master_port", str(port),
         "-m", "mgt.cli", "train", *overrides, "batch_size=1", "--run-dir", str(tmp_path / "ddp"), "--no-progress"],
        capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    single = _train_losses(tmp_path / "single")
    ddp = _train_losses(tmp_path / "ddp")  # mean over both ranks = the loss of the global batch
    assert len(ddp) == 4
    np.testing.assert_allclose(ddp[0], single[0], rtol=2e-3)  # same weights and samples (float32 round-off)
    np.testing.assert_allclose(ddp, single, rtol=2e-2)  # then the same curve (Adam amplifies round-off)


@pytest.mark.slow
def test_sigterm_saves_a_resumable_checkpoint(data, tmp_path):
    """A background run killed with SIGTERM leaves last.pt at a finished step (SIGINT is ignored there)."""
    import signal
    import time

    overrides = [f"data={data}", "batch_size=1", "steps=100000", "val_every=100000", "log_every=1",
                 "val_samples=1"] + [f"model.{k}={v}" for k, v in SMALL.items()]
    run = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "mgt.cli", "train", *overrides, "--run-dir", str(run),
                             "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while time.time() < deadline and not (run / "metrics.csv").exists():
        time.sleep(0.5)
    assert (run / "metrics.csv").exists(), proc.stderr.read() if proc.poll() is not None else "no progress"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    ckpt = load_checkpoint(run / "checkpoints" / "last.pt")
    assert ckpt["step"] >= 1


def test_resume_refuses_another_model_config_a_weights_file_and_cleans_temporaries(data, tmp_path):
    from mgt.checkpoints import export_weights
    from mgt.errors import CheckpointError

    run = tmp_path / "r"
    train(_cfg(data, steps=3), run, progress=False)
    with pytest.raises(CheckpointError, match=r"another model config; differing fields: model\.width: 4 -> 8"):
        train(_cfg(data, model=ModelConfig(**{**SMALL, "width": 8})), run, resume=True, progress=False)
    stale = run / "checkpoints" / ".last.abc123xy.tmp.pt"  # as atomic_write names its temporaries
    stale.write_bytes(b"half a checkpoint")
    mine = run / "checkpoints" / ".notes.tmpl"
    mine.write_bytes(b"the user's file")
    os.utime(mine, (0, 0))
    weights = export_weights(run / "checkpoints" / "last.pt", tmp_path / "w.pt")
    (run / "checkpoints" / "last.pt").write_bytes(weights.read_bytes())
    with pytest.raises(CheckpointError, match="a weights file, not a training checkpoint"):
        train(_cfg(data), run, resume=True, progress=False)
    assert not stale.exists()  # temporaries of a killed save are removed at the next start
    assert mine.exists()  # files not named like atomic_write's temporaries stay


def _with_nan(src: Path, dst: Path, split: str) -> Path:
    """A copy of the data whose ``split`` has NaN in its ground-truth vertices."""
    import shutil

    shutil.copytree(src, dst)
    f = next((dst / split).glob("shard_*/gt_vertices.npy"))
    arr = np.load(f)
    arr[0, 0, 0] = np.nan
    np.save(f, arr)
    return dst


def test_non_finite_data_is_named_and_non_finite_losses_stop_with_the_step(data, tmp_path, monkeypatch):
    from mgt.errors import TrainingError
    from mgt.training import train as train_module

    # NaN in the data: refused when the data set is opened, naming the shard, the sample and the field
    for split, run in (("train", "r1"), ("val", "r2")):
        bad = _with_nan(data, tmp_path / f"bad_{split}", split)
        named = r"corrupt shard .*shard_\d+: sample 0 \(index \d+\): gt_vertices holds NaN"
        with pytest.raises(ValueError, match=named):
            train(_cfg(bad), tmp_path / run, progress=False)
    # a loss that turns non-finite in training (e.g. too high a learning rate) or in validation stops with the step
    loss, validate = train_module.MGTTask.loss, train_module.MGTTask.validate
    calls = {"n": 0}

    def nan_at_step_2(self, net, batch):
        out, parts = loss(self, net, batch)
        calls["n"] += 1
        return (out * float("nan"), {**parts, "loss": float("nan")}) if calls["n"] == 2 else (out, parts)

    monkeypatch.setattr(train_module.MGTTask, "loss", nan_at_step_2)
    with pytest.raises(TrainingError, match=r"non-finite training loss at step 2"):
        train(_cfg(data), tmp_path / "r3", progress=False)
    monkeypatch.setattr(train_module.MGTTask, "loss", loss)
    monkeypatch.setattr(train_module.MGTTask, "validate",
                        lambda self, model, val_ds: {**validate(self, model, val_ds), "p2s": float("nan")})
    with pytest.raises(TrainingError, match=r"non-finite validation value at step 3 .*'val' split"):
        train(_cfg(data), tmp_path / "r4", progress=False)


@pytest.mark.parametrize("kw, match", [
    ({"grad_clip": float("nan")}, "grad_clip must be a finite number"),
    ({"threads": -1}, "threads must be >= 0"),
    ({"steps": 0}, "steps must be >= 1"),
    ({"batch_size": 2.5}, "batch_size must be an integer"),
    ({"lr": -1.0}, "lr must be > 0"),
    ({"lr_min_ratio": 2.0}, r"lr_min_ratio must be in \[0, 1\]"),
    ({"gt_body_prob": 1.5}, r"gt_body_prob must be a number in \[0, 1\]"),
])
def test_config_values_are_checked(kw, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig(**kw)


def test_rng_state_round_trips_through_a_safe_load(tmp_path):
    import random

    from mgt.training.harness import rng_state, set_rng_state

    state = rng_state()
    torch.save(state, tmp_path / "rng.pt")
    expected = (torch.rand(3), np.random.rand(3), random.random())  # noqa: NPY002 - the global streams saved
    set_rng_state(torch.load(tmp_path / "rng.pt", weights_only=True))
    got = (torch.rand(3), np.random.rand(3), random.random())  # noqa: NPY002
    torch.testing.assert_close(got[0], expected[0])
    np.testing.assert_array_equal(got[1], expected[1])
    assert got[2] == expected[2]


def test_resuming_a_run_older_than_the_normal_term_keeps_its_loss(tmp_path):
    """A run folder whose config predates ``loss.normal_weight`` resumes with 0 (what it trained with)."""
    import argparse

    import yaml

    from mgt.cli.train import _run_config
    from mgt.config import to_dict
    from mgt.training.train import TrainConfig

    saved = to_dict(TrainConfig())
    del saved["loss"]["normal_weight"]
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(saved))
    args = argparse.Namespace(resume=str(tmp_path), overrides=[])
    assert _run_config(args, TrainConfig)[0].loss.normal_weight == 0.0
    args.overrides = ["loss.normal_weight=1.5"]  # the user's override still wins
    assert _run_config(args, TrainConfig)[0].loss.normal_weight == 1.5
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(to_dict(TrainConfig())))  # a new run: its own value
    args.overrides = []
    assert _run_config(args, TrainConfig)[0].loss.normal_weight == 2.0


def test_init_starts_from_given_weights_with_a_fresh_schedule(data, tmp_path):
    from mgt.checkpoints import export_weights
    from mgt.errors import CheckpointError

    base = train(_cfg(data, steps=4), tmp_path / "base", progress=False)
    weights = export_weights(tmp_path / "base" / "checkpoints" / "last.pt", tmp_path / "w.pt")
    fresh = train(_cfg(data, steps=2), tmp_path / "fresh", progress=False)["train_losses"]
    tuned = train(_cfg(data, steps=2, init=str(weights)), tmp_path / "tuned", progress=False)
    # the first step's loss is that of the trained weights (lower than a random start's), and the run is new
    assert tuned["train_losses"][0] < fresh[0] and tuned["train_losses"][0] < base["train_losses"][0]
    assert load_checkpoint(tmp_path / "tuned" / "checkpoints" / "last.pt")["step"] == 2
    with pytest.raises(CheckpointError, match=r"another model config; differing fields: model\.width: 4 -> 8"):
        train(_cfg(data, model=ModelConfig(**{**SMALL, "width": 8}), init=str(weights)), tmp_path / "x",
              progress=False)
    with pytest.raises(CheckpointError, match="does not exist"):
        train(_cfg(data, init=str(tmp_path / "nope.pt")), tmp_path / "y", progress=False)
    # weights trained on another sampling hierarchy (another pymeshlab's decimation) are refused, as when loaded
    import torch

    ckpt = torch.load(weights, weights_only=True)
    ckpt["hierarchy"] = "0" * 64
    torch.save(ckpt, tmp_path / "other_hierarchy.pt")
    with pytest.raises(CheckpointError, match="another sampling hierarchy"):
        train(_cfg(data, init=str(tmp_path / "other_hierarchy.pt")), tmp_path / "z", progress=False)
