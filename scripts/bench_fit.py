"""Benchmark of the fit-to-image stage (``mgt.fitting.image_fit``): seconds per image and per warm-started video
frame (prints figures; not a test).

Usage: python scripts/bench_fit.py data/synth [--split test] [--count 10] [--weights W.pt] [--set KEY=VALUE ...]
       [--against REV [--against-set KEY=VALUE ...]]

``--against REV``: also time ``mgt/fitting/image_fit.py`` as it was at git revision REV (loaded beside the current
module), interleaved with the current code on the same images, and print the time ratio and both IoUs: the fair
comparison on a shared machine.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data")
    p.add_argument("--split", default="test")
    p.add_argument("--count", type=int, default=10)
    p.add_argument("--weights", default=None)
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="ImageFitConfig overrides")
    p.add_argument("--against", default=None, metavar="REV", help="git revision of image_fit.py to compare with")
    p.add_argument("--against-set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="ImageFitConfig overrides for the --against code")
    args = p.parse_args()
    if args.against:
        compare(args)
        return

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


def _module_at(rev: str):
    """``mgt.fitting.image_fit`` as it was at git revision ``rev``, loaded as a separate module."""
    import importlib.util
    import subprocess
    import sys
    import tempfile

    src = subprocess.run(["git", "show", f"{rev}:mgt/fitting/image_fit.py"], check=True, capture_output=True,
                         text=True).stdout
    path = Path(tempfile.mkdtemp(prefix="mgt-bench-fit-")) / "image_fit_at_rev.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("image_fit_at_rev", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def compare(args) -> None:
    """Current fit vs the one at ``args.against``: the same images, alternating, twice each."""
    import mgt.fitting.image_fit as cur
    from mgt.body import get_body_model
    from mgt.checkpoints import DEFAULT_WEIGHTS, model_from_checkpoint
    from mgt.config import apply_overrides, from_dict, to_dict
    from mgt.data.dataset import ShardDataset
    from mgt.inference.api import Reconstructor
    from mgt.render.camera import Camera

    old = _module_at(args.against)
    body = get_body_model("anny")
    rec = Reconstructor(model_from_checkpoint(args.weights or DEFAULT_WEIGHTS), body, source="bench")
    cfgs = {"current": from_dict(cur.ImageFitConfig, apply_overrides(to_dict(cur.ImageFitConfig()), args.set)),
            args.against: from_dict(old.ImageFitConfig,
                                    apply_overrides(to_dict(old.ImageFitConfig()), args.against_set))}
    mods = {"current": cur, args.against: old}
    # each revision builds its own operators (their types may differ between revisions)
    ops = {name: m.template_fit_operators(body, rec.model.cfg.ratios, cfgs[name]) for name, m in mods.items()}
    ds = ShardDataset(args.data, args.split)
    times = {k: [] for k in mods}
    for i in range(min(args.count, len(ds))):
        s = ds.raw(i)
        h, w = s["image"].shape[:2]
        cam = Camera(K=s["K"], R=s["R"], t=s["t"], width=w, height=h)
        out = rec.reconstruct(s["image"], s["est_body_vertices"].astype(np.float64), camera=cam, fit=False)
        ious = {}
        for name in [*mods, *mods]:
            t0 = time.perf_counter()
            _, info = mods[name].fit_to_image(out.vertices, body.faces, cam, s["mask"] > 0, ops[name],
                                              cfg=cfgs[name])
            times[name].append(time.perf_counter() - t0)
            ious[name] = info["iou_after"]
        print(f"{i}: IoU " + ", ".join(f"{k} {v:.4f}" for k, v in ious.items()), flush=True)
    med = {k: float(np.median(v)) for k, v in times.items()}
    print(f"{torch_threads()} threads; median s per fit: " + ", ".join(f"{k} {v:.2f}" for k, v in med.items())
          + f"; current / {args.against} = {med['current'] / med[args.against]:.3f}")


def torch_threads() -> int:
    import torch

    return torch.get_num_threads()


if __name__ == "__main__":
    main()
