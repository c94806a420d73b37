"""The avatar's figure: photo | textured avatar from the front | from the side | from the back, one row per photo.

Each photo goes through the public API as a user runs it: ``mgt.PhotoPipeline().run`` (detect -> body fit ->
network -> fit to the mask), then ``mgt.avatar.build.build_avatar`` with the body fit's parameters, the fit's
translation, the camera, the photo and the detected mask, as ``mgt reconstruct --avatar`` does. The avatar is
ray-cast with its UVs and baked texture, unlit (``scripts/eval_avatar.py``'s ``textured_render``: the texture
holds the photo's shaded colours):

* front: the photo's own camera;
* side / back: that camera turned 90 / 180 degrees about the person's vertical axis through the centre of the
  avatar's bounding box. ``--up photo`` (default): the photo's up direction (minus the camera's y axis; the
  vertical for a level camera, as the side view of ``scripts/photo_figure.py``); ``--up body``: the fitted body's
  own up (``global_orient`` applied to the body model's Z), which tilts with a leaning person. With
  ``--whole`` (default) the turned cameras keep their rotation and the photo's focal length and are placed so
  that the whole avatar fills 92 % of the panel (``mgt.render.camera.frame_camera``: the legs of a waist-up photo
  in view); ``--no-whole`` keeps the turned photo camera as it is.

Not a test. Usage: python scripts/avatar_figure.py [IMAGE ...] --out docs/avatar_views.jpg
(default images: scikit-image's astronaut and camera, real photos that ship in its wheel)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def person_up(out, which: str) -> np.ndarray:
    """(3,) the person's vertical axis in the world: "photo": the camera's up (its image's -y axis); "body": the
    fitted body's ``global_orient`` applied to the body model's Z up."""
    from scipy.spatial.transform import Rotation

    if which == "photo":
        return -np.asarray(out.camera.R[1], dtype=np.float64)
    params = out.photo_inputs["params"]
    rotvec = np.asarray(params.global_orient, dtype=np.float64).reshape(3)
    return Rotation.from_rotvec(rotvec).as_matrix() @ np.array([0.0, 0.0, 1.0])


def photo_avatar(pipe, path: str):
    """(avatar, reconstruction) of the photo at ``path``: the photo pipeline, then the avatar as the CLI builds it."""
    from mgt.avatar.build import build_avatar
    from mgt.body import get_body_model

    out = pipe.run(path)
    inputs = out.photo_inputs
    shift = None
    if out.fit_info is not None and out.fit_info.get("accepted") and out.fit_info.get("translation_m") is not None:
        shift = np.asarray(out.fit_info["translation_m"], dtype=np.float64)
    av = build_avatar(get_body_model("anny"), inputs["params"], out.vertices, out.faces, extra_translation=shift,
                      camera=out.camera, image=inputs["image"], mask=inputs["mask"])
    return av, out


def views(av, cam, up: np.ndarray, whole: bool, background: float) -> list[np.ndarray]:
    """[front, side, back] (H, W, 3) uint8 unlit textured renders of the avatar (module docstring)."""
    from eval_avatar import textured_render, turned_camera

    from mgt.render.camera import frame_camera

    v = av.vertices
    centre = 0.5 * (v.min(0) + v.max(0))
    cams = [cam]
    for deg in (90.0, 180.0):
        c = turned_camera(cam, centre, deg, axis=up)
        if whole:  # the same rotation and focal length, placed so that the whole avatar fills 92 % of the height
            c = frame_camera(v, c.R, float(cam.K[0, 0]), cam.width, cam.height, box=(0.04, 0.04, 0.96, 0.96))
        cams.append(c)
    out = []
    for c in cams:
        rgb, m = textured_render(v, av, c)
        img = np.full(rgb.shape, background)
        img[m] = rgb[m]
        out.append(np.clip(np.rint(img * 255), 0, 255).astype(np.uint8))
    return out


def main() -> None:
    import cv2

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("images", nargs="*")
    p.add_argument("--out", required=True, help="the grid (JPEG, PNG, ...)")
    p.add_argument("--size", type=int, default=360, help="panel height in pixels (default 360)")
    p.add_argument("--quality", type=int, default=85, help="JPEG quality (default 85)")
    p.add_argument("--whole", action=argparse.BooleanOptionalAction, default=True,
                   help="frame the whole avatar in the side and back views (default); --no-whole: the photo's "
                   "distance")
    p.add_argument("--up", choices=("photo", "body"), default="photo",
                   help="the vertical axis the side and back views turn about (default: the photo's)")
    args = p.parse_args()

    import mgt

    images = args.images
    if not images:
        import skimage

        data = Path(skimage.__file__).parent / "data"
        images = [str(data / "astronaut.png"), str(data / "camera.png")]
    pipe = mgt.PhotoPipeline()
    rows = []
    for path in images:
        av, out = photo_avatar(pipe, path)
        img = out.photo_inputs["image"]
        panels = [img, *views(av, out.camera, person_up(out, args.up), args.whole, 1.0)]
        h = args.size
        panels = [cv2.resize(x, (round(x.shape[1] * h / x.shape[0]), h), interpolation=cv2.INTER_AREA)
                  for x in panels]
        rows.append(np.concatenate(panels, axis=1))
        t = av.report["texture"]
        print(f"{path}: fit IoU {out.fit_info['iou_before']:.3f} -> {out.fit_info['iou_after']:.3f}; texels seen "
              f"{100 * t['seen']:.0f} %, mirrored {100 * t['mirrored']:.0f} %, diffused {100 * t['diffused']:.0f} %; "
              f"{out.timings['total']:.1f} s")
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    grid = np.concatenate(rows, axis=0)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(args.out, np.ascontiguousarray(grid[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, args.quality]):
        raise SystemExit(f"could not write {args.out}")
    print(f"wrote {args.out} ({grid.shape[1]} x {grid.shape[0]} px, {Path(args.out).stat().st_size / 1024:.0f} KB)")


if __name__ == "__main__":
    main()
