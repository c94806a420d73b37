"""How much a model's output depends on each image input (prints figures; not a test).

For the first ``--count`` samples of a split, in batches of 4: the output's mean per-vertex change from its input
body, and how far the output moves (mean per-vertex distance, cm) when one input is swapped for another sample's
(the next one in the batch) or the RGB image is replaced by flat grey. A network that reads the image moves with
it; one that ignores it does not.

    python scripts/eval_sensitivity.py data/synth mgt/assets/mgt_default.pt [runs/x/checkpoints/best.pt ...]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def _distance_cm(a: torch.Tensor, b: torch.Tensor) -> list[float]:
    """Mean per-vertex distance (cm) between two (B, n, 3) vertex sets, per sample."""
    return ((a - b).norm(dim=-1).mean(1) * 100.0).tolist()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data")
    ap.add_argument("weights", nargs="+", help="checkpoints or weights files")
    ap.add_argument("--split", default="val")
    ap.add_argument("--count", type=int, default=20, help="samples (a multiple of 4)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    if args.count < 4 or args.count % 4:
        raise SystemExit(f"--count must be a positive multiple of 4, got {args.count}")

    from mgt.checkpoints import model_from_checkpoint
    from mgt.data.dataset import ShardDataset
    from mgt.model import model_inputs

    torch.set_num_threads(args.threads)
    ds = ShardDataset(args.data, args.split)
    if len(ds) < args.count:
        raise SystemExit(f"{args.data}/{args.split} has {len(ds)} samples, fewer than --count {args.count}")
    swaps = {"other image": ("image",), "other mask": ("mask",), "other image + mask": ("image", "mask")}
    for path in args.weights:
        model = model_from_checkpoint(path)

        def run(batch, model=model):
            with torch.no_grad():
                return model(**model_inputs(batch))["vertices"][-1].double()

        rows: dict[str, list[float]] = {k: [] for k in ("from input body", *swaps, "grey image")}
        for first in range(0, args.count, 4):
            batch = torch.utils.data.default_collate([ds[i] for i in range(first, first + 4)])
            own = run(batch)
            rows["from input body"] += _distance_cm(own, batch["est_body_vertices"].double())
            for name, fields in swaps.items():
                if any(f not in batch for f in fields):
                    continue
                swapped = dict(batch)
                for f in fields:
                    swapped[f] = batch[f].roll(-1, 0)  # the next sample's
                rows[name] += _distance_cm(run(swapped), own)
            grey = dict(batch)
            grey["image"] = torch.full_like(batch["image"], 0.5)
            rows["grey image"] += _distance_cm(run(grey), own)
        print(f"{path} ({args.count} {args.split} samples, mean per-vertex cm)")
        for name, vals in rows.items():
            if vals:
                what = "output vs its input body" if name == "from input body" else f"{name}: output moves"
                print(f"  {what:34s} {np.mean(vals):6.3f}")


if __name__ == "__main__":
    main()
