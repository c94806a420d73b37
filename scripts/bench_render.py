"""Benchmark of the CPU ray-cast renderer on the 13348-vertex Anny body (prints figures; not a test).

Usage: python scripts/bench_render.py [--repeats 7]
Times one full ``render`` (BVH build, centre rays, s x s RGB rays, shading) of the template body with random
materials, lighting and background, framed by ``sample_camera``; plus the face ids at the pixel centres
(``rasterize_ids`` against the z-buffer ``mgt.render.raster.face_ids``) and the inputs.
"""

from __future__ import annotations

import argparse

import numpy as np
from _bench import timed

from mgt.body import get_body_model
from mgt.body.labels import SURFACE_LABELS
from mgt.render.camera import sample_camera
from mgt.render.lighting import random_sh
from mgt.render.materials import random_background, surface_albedo
from mgt.render.raster import face_ids
from mgt.render.raycast import rasterize_ids, render


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    body = get_body_model("anny")
    V, F = body.template_vertices, body.faces
    reg = body.regions()
    labels = np.zeros(len(V), np.int64)
    labels[reg["torso"] | reg["upper_arm"] | reg["pelvis"]] = SURFACE_LABELS["top"]
    labels[reg["upper_leg"] | reg["lower_leg"]] = SURFACE_LABELS["trousers"]
    labels[reg["foot"]] = SURFACE_LABELS["shoes"]
    rng = np.random.default_rng(0)
    print(f"vertices {len(V)}, faces {len(F)}")
    print(f"surface_albedo: {timed(lambda: surface_albedo(V, labels, rng, faces=F), args.repeats):.1f} ms; "
          f"random_sh: {timed(lambda: random_sh(rng), args.repeats):.2f} ms; "
          f"random_background 256x256: {timed(lambda: random_background(rng, 256, 256), args.repeats):.1f} ms")
    albedo = surface_albedo(V, labels, rng, faces=F)
    sh = random_sh(rng)
    for size, s in ((256, 1), (256, 2), (512, 1), (512, 2)):
        cam = sample_camera(np.random.default_rng(1), V, size, size)
        bg = random_background(rng, size, size)
        ms = timed(lambda cam=cam, bg=bg, s=s: render(V, F, cam, albedo, sh, bg, supersample=s), args.repeats)
        hits = int(render(V, F, cam, albedo, sh, bg, supersample=1).mask.sum())
        print(f"render {size}x{size} supersample {s}: {ms:.1f} ms  ({hits} body pixels)")
    for size in (256, 320, 512):  # face ids at the pixel centres: the ray caster against the z-buffer
        cam = sample_camera(np.random.default_rng(1), V, size, size)
        ray = timed(lambda cam=cam: rasterize_ids(V, F, cam), args.repeats)
        zbuf = timed(lambda cam=cam: face_ids(V, F, cam), args.repeats)
        print(f"face ids {size}x{size}: rasterize_ids (ray caster) {ray:.1f} ms, raster.face_ids (z-buffer) "
              f"{zbuf:.1f} ms ({zbuf / ray:.2f}x)")


if __name__ == "__main__":
    main()
