"""Benchmark of training: samples/s of forward+backward+step for a model config (prints figures; not a test).

Uses a generated split if given (--data), else random inputs on the body template.
Usage: python scripts/bench_train.py [--data data/synth] [--batch 4] [--steps 5] [KEY=VALUE model overrides]
       [loss.KEY=VALUE loss overrides, e.g. loss.normal_weight=2]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from mgt.config import from_dict, to_dict
from mgt.model import MGTNet, ModelConfig, count_parameters
from mgt.training.train import LossConfig, TrainConfig, compute_loss, model_inputs, uniform_laplacian


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--split", default="train", help="split of --data whose first samples are used (default train)")
    ap.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="ModelConfig overrides, e.g. afen_width=8")
    args = ap.parse_args()
    from mgt.body import get_body_model
    from mgt.config import apply_overrides
    from mgt.data.dataset import ShardDataset

    body = get_body_model("anny")
    model_over = [o for o in args.overrides if not o.startswith("loss.")]
    loss_over = [o[len("loss."):] for o in args.overrides if o.startswith("loss.")]
    mcfg = from_dict(ModelConfig, apply_overrides(to_dict(ModelConfig()), model_over))
    lcfg = from_dict(LossConfig, apply_overrides(to_dict(LossConfig()), loss_over))
    cfg = TrainConfig(model=mcfg, loss=lcfg, batch_size=args.batch)
    faces = torch.as_tensor(body.faces, dtype=torch.int64)
    laplacian = uniform_laplacian(len(body.template_vertices), body.faces) if lcfg.laplacian_weight else None
    torch.manual_seed(0)
    model = MGTNet(mcfg, body.template_vertices, body.faces)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    ds = ShardDataset(args.data, args.split) if args.data else None
    if ds is None:
        raise SystemExit("--data is required (a folder written by `mgt generate`)")
    batch = torch.utils.data.default_collate([ds[i] for i in range(args.batch)])
    times = []
    for _ in range(args.steps + 1):
        t0 = time.perf_counter()
        out = model(**model_inputs(batch))
        loss, _ = compute_loss(out, batch, cfg, mcfg.representation, laplacian, faces)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    step = statistics.median(times[1:])
    print(f"model {to_dict(mcfg)}")
    print(f"loss {to_dict(lcfg)}")
    print(f"parameters {count_parameters(model):,}; image {tuple(batch['image'].shape[2:])}; "
          f"torch threads {torch.get_num_threads()}")
    print(f"batch {args.batch}: {step * 1e3:.0f} ms per step, {args.batch / step:.2f} samples/s")


if __name__ == "__main__":
    main()
