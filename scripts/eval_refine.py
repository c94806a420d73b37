"""Evaluation and benchmark of the normal-map refinement on a generated split (prints figures; not a test).

For the first ``--count`` samples: the network's mesh (``--weights``), then the refinement against the
ground-truth normal map (``--source gt``) or the estimator's (``--source estimated``, ``--normal-weights``),
with the rendered person mask. Prints mean P2S / Chamfer / 3D normal error after ICP before and after, the
image-space normal error (rendered mesh normals vs the ground-truth normal map inside the ground-truth mask),
and the refinement's seconds per image.

Usage: python scripts/eval_refine.py data/synth --weights W [--split test] [--count 50] [--source gt]
       [--set smooth_weight=0.5 position_weight=0.05 iterations=40]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch


def image_normal_error(vertices, faces, camera, target, mask) -> float:
    """Mean angle (degrees) between the mesh's rendered normals and ``target`` where both exist in ``mask``."""
    from mgt.render.raycast import render

    shot = render(vertices, faces, camera, supersample=1)
    use = shot.mask & mask & (np.linalg.norm(target, axis=2) > 0.5)
    t = target[use] / np.linalg.norm(target[use], axis=1, keepdims=True)
    cos = np.clip((shot.normal[use] * t).sum(1), -1.0, 1.0)
    return float(np.degrees(np.arccos(cos)).mean())


def main() -> None:
    from mgt.body import get_body_model
    from mgt.checkpoints import model_from_checkpoint
    from mgt.config import load_config
    from mgt.data.dataset import ShardDataset
    from mgt.evaluation.metrics import evaluate_mesh
    from mgt.fitting.refine import RefineConfig, fixed_vertices, refine
    from mgt.model import model_inputs
    from mgt.render.camera import Camera

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--weights", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument("--start", type=int, default=0, help="first sample of the split (disjoint ranges in several runs)")
    ap.add_argument("--source", choices=("gt", "estimated"), default="gt")
    ap.add_argument("--normal-weights", default=None)
    ap.add_argument("--json", default=None, help="also write the summary here")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="RefineConfig fields")
    ap.add_argument("--fit", action="store_true",
                    help="fit the network's output to the mask first (mgt.fitting.image_fit), then refine")
    ap.add_argument("--cache", default=None, metavar="DIR",
                    help="keep each sample's network (+ fit) mesh here and reuse it (for sweeps of --set)")
    args = ap.parse_args()
    cfg = load_config(RefineConfig, None, args.set)
    body = get_body_model("anny")
    model = model_from_checkpoint(args.weights)
    normal_model = None
    if args.source == "estimated":
        from mgt.checkpoints import DEFAULT_NORMAL_WEIGHTS, load_normal_model
        from mgt.nn.unet import estimate_normals

        normal_model = load_normal_model(args.normal_weights or DEFAULT_NORMAL_WEIGHTS)
    fixed = fixed_vertices(body, cfg.exclude)
    ds = ShardDataset(args.data, args.split)
    rows = []
    ops = None
    up = None
    if cfg.levels:
        from mesh_ops.sampling import load_or_build_hierarchy
        from mgt.fitting.refine import refine_upsamplers

        up = refine_upsamplers(load_or_build_hierarchy(body.template_vertices, body.faces, tuple(model.cfg.ratios)),
                               cfg.levels)
    cache = None
    if args.cache:
        from pathlib import Path

        from mgt.io import sha256_file

        tag = "net"
        if args.fit:  # the fitted meshes depend on the fit's settings too: a changed default is not served stale
            import hashlib

            from mgt.config import to_dict
            from mgt.fitting.image_fit import ImageFitConfig

            tag = "fit" + hashlib.sha256(json.dumps(to_dict(ImageFitConfig()), sort_keys=True).encode()).hexdigest()[:8]
        cache = Path(args.cache) / f"{sha256_file(args.weights)[:12]}_{args.split}_{tag}"
        cache.mkdir(parents=True, exist_ok=True)
    for i in range(args.start, min(args.start + args.count, len(ds))):
        s = ds[i]
        cached = None if cache is None else cache / f"{i:05d}.npy"
        if cached is not None and cached.exists():
            pred = np.load(cached)
        else:
            batch = torch.utils.data.default_collate([s])
            with torch.no_grad():
                pred = model(**model_inputs(batch))["vertices"][-1][0].double().numpy()
        gt = s["gt_vertices"].double().numpy()
        h, w = s["image"].shape[1:]
        cam = Camera(K=s["K"].numpy(), R=s["R"].numpy(), t=s["t"].numpy(), width=w, height=h)
        gt_normals = s["normal"].permute(1, 2, 0).double().numpy()
        mask = s["mask"][0].numpy() > 0.5
        if normal_model is None:
            target = gt_normals
        else:
            image = (s["image"].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
            target = estimate_normals(normal_model, image)
        if args.fit and not (cached is not None and cached.exists()):
            from mgt.fitting.image_fit import ImageFitConfig, fit_to_image, template_fit_operators

            if ops is None:
                fit_cfg = ImageFitConfig()
                ops = template_fit_operators(body, model.cfg.ratios, fit_cfg)
            pred, _ = fit_to_image(pred, body.faces, cam, mask, ops, cfg=fit_cfg)
        if cached is not None and not cached.exists():
            np.save(cached.with_suffix(".tmp.npy"), pred)
            cached.with_suffix(".tmp.npy").replace(cached)
        out, info = refine(pred, body.faces, cam, target, mask, fixed, cfg, up=up)
        before, after = evaluate_mesh(pred, gt, body.faces, align=True), evaluate_mesh(out, gt, body.faces, align=True)
        rows.append({
            "p2s": (before["p2s_cm"], after["p2s_cm"]), "chamfer": (before["chamfer_cm"], after["chamfer_cm"]),
            "normal3d": (before["normal_deg"], after["normal_deg"]),
            "normal_img": (image_normal_error(pred, body.faces, cam, gt_normals, mask),
                           image_normal_error(out, body.faces, cam, gt_normals, mask)),
            "seconds": info["seconds"], "index": i,
        })
        print(f"{i}: P2S {rows[-1]['p2s'][0]:.3f} -> {rows[-1]['p2s'][1]:.3f} cm, image normal error "
              f"{rows[-1]['normal_img'][0]:.2f} -> {rows[-1]['normal_img'][1]:.2f} deg, {info['seconds']:.1f} s",
              flush=True)
    summary = {k: [float(np.mean([r[k][j] for r in rows])) for j in (0, 1)]
               for k in ("p2s", "chamfer", "normal3d", "normal_img")}
    summary["seconds_per_image"] = float(np.mean([r["seconds"] for r in rows]))
    summary.update({"samples": len(rows), "start": args.start, "source": args.source, "config": vars(cfg),
                    "rows": rows})
    print(f"{args.split}, {len(rows)} samples from {args.start}, {args.source} normals ({cfg}):")
    for k, name in (("p2s", "P2S cm (ICP)"), ("chamfer", "Chamfer cm (ICP)"), ("normal3d", "normal error 3D deg"),
                    ("normal_img", "normal error in the image deg")):
        print(f"  {name:32s} {summary[k][0]:.3f} -> {summary[k][1]:.3f}")
    print(f"  refinement {summary['seconds_per_image']:.2f} s per image")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(summary, fh, indent=2, default=str)


if __name__ == "__main__":
    main()
