"""The README's before/after figure of the fit to the image (writes a PNG; not a test).

Panels per sample: input | network output over the image (mask outline in red) | after the fit | side view of
network (grey) and fit (blue) against the ground truth (white outline).

Usage: python scripts/fit_figure.py data/synth --split test --samples 0 27 --out docs/fit_before_after.png
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def main() -> None:
    import cv2

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data")
    p.add_argument("--split", default="test")
    p.add_argument("--samples", type=int, nargs="+", default=[0])
    p.add_argument("--out", required=True)
    args = p.parse_args()

    from mgt.body import get_body_model
    from mgt.checkpoints import DEFAULT_WEIGHTS, model_from_checkpoint
    from mgt.data.dataset import ShardDataset
    from mgt.inference.api import Reconstructor
    from mgt.io import write_image
    from mgt.model import model_inputs
    from mgt.render.camera import Camera
    from mgt.render.views import headlight_image, overlay_image

    rec = Reconstructor(model_from_checkpoint(DEFAULT_WEIGHTS), get_body_model("anny"))
    ds = ShardDataset(args.data, args.split)
    rows = []
    for i in args.samples:
        s = ds.raw(i)
        h, w = s["image"].shape[:2]
        cam = Camera(K=s["K"], R=s["R"], t=s["t"], width=w, height=h)
        with torch.no_grad():
            pred = rec.model(**model_inputs(torch.utils.data.default_collate([ds[i]])))["vertices"][-1][0]
        from mgt.inference.api import Reconstruction

        out = Reconstruction(vertices=pred.double().numpy(), faces=rec.faces, blocks=[], body_vertices=pred.numpy(),
                             camera=cam, crop_K=cam.K, visible=np.ones(len(pred), bool))
        fitted = rec.fit(out, s["mask"] > 0)
        edge = cv2.morphologyEx((s["mask"] > 0).astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0

        def with_outline(img, edge=edge):
            img = img.copy()
            img[edge] = (255, 40, 40)
            return img

        gt = s["gt_vertices"].astype(np.float64)
        centre = gt.mean(0)
        side = Camera.look_at(centre + np.array([2.6, 0.0, 0.0]), centre, fov_deg=40.0, width=w, height=h)
        gt_sil = headlight_image(gt, rec.faces, side)
        gt_edge = cv2.morphologyEx((gt_sil.sum(2) < 3 * 250).astype(np.uint8), cv2.MORPH_GRADIENT,
                                   np.ones((3, 3), np.uint8)) > 0
        views = []
        for v, color in ((out.vertices, (0.7, 0.7, 0.7)), (fitted.vertices, (0.45, 0.6, 0.95))):
            img = headlight_image(v, rec.faces, side, base=color)
            img[gt_edge] = (20, 20, 20)
            views.append(img)
        rows.append(np.concatenate([s["image"], with_outline(overlay_image(s["image"], out.vertices, rec.faces, cam)),
                                    with_outline(overlay_image(s["image"], fitted.vertices, rec.faces, cam)),
                                    *views], axis=1))
        info = fitted.fit_info
        print(f"sample {i}: IoU {info['iou_before']:.3f} -> {info['iou_after']:.3f}")
    print(f"wrote {write_image(args.out, np.concatenate(rows, axis=0))}")


if __name__ == "__main__":
    main()
