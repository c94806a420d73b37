"""The README's photo-only figure: photo | detected keypoints and mask | mesh over the photo | side view.

Runs the photo-only chain (``mgt.inference.pipeline.reconstruct_photo``: detect -> fit-body -> network -> fit to
the mask) on each image and writes one row per image, each panel ``--size`` pixels high. Not a test.

Usage: python scripts/photo_figure.py [IMAGE ...] --out docs/photo_before_after.png
(default image: scikit-image's astronaut, a real photo that ships in its wheel)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    import cv2

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("images", nargs="*")
    p.add_argument("--out", required=True)
    p.add_argument("--size", type=int, default=256)
    args = p.parse_args()

    from mgt.detect.formats import draw_overlay
    from mgt.inference.api import Reconstructor
    from mgt.inference.inputs import read_image
    from mgt.inference.pipeline import reconstruct_photo
    from mgt.io import write_image
    from mgt.render.camera import Camera
    from mgt.render.views import headlight_image, overlay_image

    images = args.images
    if not images:
        import skimage

        images = [str(Path(skimage.__file__).parent / "data" / "astronaut.png")]
    rec = Reconstructor.from_pretrained()
    rows = []
    for path in images:
        img = read_image(path)
        out = reconstruct_photo(rec, img)
        people = out.photo_inputs["people"]
        v = out.vertices
        centre = v.mean(0)
        cam = out.camera
        # side view: a camera to the person's right, looking at the mesh centre, same up direction as the photo
        right = cam.R[0]  # camera x axis in world coordinates
        side = Camera.look_at(centre + 2.6 * right, centre, fov_deg=40.0, width=img.shape[1], height=img.shape[0],
                              up=-cam.R[1])
        panels = [img, draw_overlay(img, people), overlay_image(img, v, rec.faces, cam),
                  headlight_image(v, rec.faces, side, base=(0.45, 0.6, 0.95))]
        h = args.size
        panels = [cv2.resize(x, (round(x.shape[1] * h / x.shape[0]), h), interpolation=cv2.INTER_AREA)
                  for x in panels]
        rows.append(np.concatenate(panels, axis=1))
        f = out.fit_info
        print(f"{path}: {len(people)} people; fit IoU {f['iou_before']:.3f} -> {f['iou_after']:.3f}; "
              f"{out.timings['total']:.1f} s")
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    print(f"wrote {write_image(args.out, np.concatenate(rows, axis=0))}")


if __name__ == "__main__":
    main()
