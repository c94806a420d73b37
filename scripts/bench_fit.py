"""Benchmark of the fit-to-image stage (``mgt.fitting.image_fit``): seconds per image and per warm-started video
frame (prints figures; not a test).

Usage: python scripts/bench_fit.py data/synth [--split test] [--count 10] [--weights W.pt]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data")
    p.add_argument("--split", default="test")
    p.add_argument("--count", type=int, default=10)
    p.add_argument("--weights", default=None)
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="ImageFitConfig overrides")
    args = p.parse_args()

    from mgt.checkpoints import DEFAULT_WEIGHTS, model_from_checkpoint
    from mgt.data.dataset import ShardDataset
    from mgt.inference.api import Reconstructor
    from mgt.render.camera import Camera

    model = model_from_checkpoint(args.weights or DEFAULT_WEIGHTS)
    from mgt.body import get_body_model

    rec = Reconstructor(model, get_body_model("anny"), source="bench")
    from mgt.config import apply_overrides, from_dict, to_dict
    from mgt.fitting.image_fit import ImageFitConfig

    cfg = from_dict(ImageFitConfig, apply_overrides(to_dict(ImageFitConfig()), args.set))
    t0 = time.perf_counter()
    rec.fit_operators(cfg)
    print(f"operators (once per template): {time.perf_counter() - t0:.2f} s")
    ds = ShardDataset(args.data, args.split)
    cold, warm_t, net = [], [], []
    for i in range(min(args.count, len(ds))):
        s = ds.raw(i)
        h, w = s["image"].shape[:2]
        cam = Camera(K=s["K"], R=s["R"], t=s["t"], width=w, height=h)
        t0 = time.perf_counter()
        out = rec.reconstruct(s["image"], s["est_body_vertices"].astype(np.float64), camera=cam, fit=False)
        net.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fitted = rec.fit(out, s["mask"] > 0, cfg=cfg)
        cold.append(time.perf_counter() - t0)
        # the next "frame": the same image, started from this fit (a video's consecutive frames are this close)
        t0 = time.perf_counter()
        rec.fit(out, s["mask"] > 0, cfg=cfg, warm=fitted.fit_info["state"])
        warm_t.append(time.perf_counter() - t0)
    print(f"{len(cold)} images of {w} x {h}, {torch_threads()} threads:")
    print(f"  network + rebuild      {np.median(net):.2f} s (median)")
    print(f"  fit, cold              {np.median(cold):.2f} s (median), max {np.max(cold):.2f} s")
    print(f"  fit, warm-started      {np.median(warm_t):.2f} s (median), max {np.max(warm_t):.2f} s")


def torch_threads() -> int:
    import torch

    return torch.get_num_threads()


if __name__ == "__main__":
    main()
