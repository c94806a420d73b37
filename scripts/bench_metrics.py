"""Benchmark of the reconstruction metrics (mgt.evaluation.metrics) on the 13348-vertex Anny body (not a test).

Usage: python scripts/bench_metrics.py [--repeats 5] [--count 10000] [--size 256]
Times P2S and Chamfer (``count`` surface samples, libigl AABB distances), surface sampling alone, ICP (5 degrees +
3 cm offset, with and without Anderson acceleration), normal_error (4 views), the whole evaluate_mesh and a
two-view heatmap; prediction = the template rigidly moved and perturbed by a few millimetres.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy.spatial.transform import Rotation

from mgt.body import get_body_model
from mgt.evaluation import metrics as M


def timed(fn, repeats: int) -> tuple[float, object]:
    out = fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--count", type=int, default=10000)
    ap.add_argument("--size", type=int, default=256)
    args = ap.parse_args()
    body = get_body_model("anny")
    V, F = np.asarray(body.template_vertices, np.float64), np.asarray(body.faces, np.int64)
    rng = np.random.default_rng(0)
    R = Rotation.from_rotvec(np.radians(5.0) * np.array([0.0, 0.0, 1.0])).as_matrix()
    c = V.mean(0)
    P = (V - c) @ R.T + c + np.array([0.02, 0.01, -0.02]) + rng.normal(0.0, 0.002, V.shape)
    n, r = args.count, args.repeats
    print(f"vertices {len(V)}, faces {len(F)}, samples {n}, repeats {r} (median)")

    ms, _ = timed(lambda: M.sample_surface(V, F, n, 0), r)
    print(f"sample_surface ({n}): {ms:.1f} ms")
    pts = M.sample_surface(V, F, n, 0)
    ms, _ = timed(lambda: M.point_to_surface(pts, P, F), r)
    print(f"point_to_surface ({n} points, incl. AABB build): {ms:.1f} ms")
    ms, val = timed(lambda: M.p2s(P, V, F, count=n), r)
    print(f"p2s: {ms:.1f} ms  ({100 * val:.3f} cm)")
    ms, val = timed(lambda: M.chamfer(P, V, F, count=n), r)
    print(f"chamfer: {ms:.1f} ms  ({100 * val:.3f} cm)")
    for acc in (True, False):
        ms, out = timed(lambda acc=acc: M.icp_align(P, V, F, accelerate=acc, return_info=True), r)
        info = out[3]
        print(f"icp_align (30 it max, 5000 samples, accelerate={acc}): {ms:.1f} ms, {info['iterations']} iterations, "
              f"rmse {100 * info['rmse_initial']:.3f} -> {100 * info['rmse']:.4f} cm")
    ms, ne = timed(lambda: M.normal_error(P, V, F, size=args.size), r)
    print(f"normal_error (4 views at {args.size}, 8 renders): {ms:.1f} ms  ({ne['normal_deg']:.2f} deg, "
          f"l2 {ne['normal_l2']:.4f}, IoU {ne['mask_iou']:.4f})")
    for align in (False, True):
        ms, ev = timed(lambda align=align: M.evaluate_mesh(P, V, F, align=align, size=args.size), r)
        print(f"evaluate_mesh(align={align}): {ms:.1f} ms  " + ", ".join(f"{k} {v:.4g}" for k, v in ev.items()))
    e = M.per_vertex_error(P, V, F)
    ms, img = timed(lambda: M.render_heatmap(P, F, e, vmax=0.05), r)
    print(f"render_heatmap (2 views at 384, supersample 2): {ms:.1f} ms, image {img.shape}")


if __name__ == "__main__":
    main()
