"""Time the mesh hierarchy for the Anny body template: a fresh build, then loads from the on-disk cache.

Usage: python scripts/bench_sampling.py [--ratios 4 4] [--repeat 5] [--cache-dir DIR]
(without --cache-dir a temporary folder is used, so the first call always builds).
"""

from __future__ import annotations

import argparse
import tempfile
import time

from mesh_ops.sampling import build_hierarchy, hierarchy_cache_path, load_or_build_hierarchy
from mgt.body import get_body_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ratios", type=float, nargs="+", default=[4, 4])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--cache-dir", default=None)
    args = parser.parse_args()
    ratios = tuple(int(r) if float(r).is_integer() else r for r in args.ratios)

    t0 = time.perf_counter()
    body = get_body_model("anny")
    v, f = body.template_vertices, body.faces
    print(f"body model: {time.perf_counter() - t0:.2f} s, template {v.shape[0]} vertices, {f.shape[0]} faces")

    build_hierarchy(v, f, ratios)  # warm up imports (trimesh, pymeshlab, igl)
    builds = []
    for _ in range(args.repeat):
        t = time.perf_counter()
        h = build_hierarchy(v, f, ratios)
        builds.append(time.perf_counter() - t)
    print(f"levels: {' -> '.join(str(s) for s in h.sizes)} (faces {' -> '.join(str(len(x)) for x in h.faces)})")
    print(f"build_hierarchy: min {min(builds):.3f} s, median {sorted(builds)[len(builds) // 2]:.3f} s")

    with tempfile.TemporaryDirectory() as tmp:
        cache_dir = args.cache_dir or tmp
        path = hierarchy_cache_path(v, f, ratios, cache_dir)
        existed = path.exists()
        t = time.perf_counter()
        load_or_build_hierarchy(v, f, ratios, cache_dir)
        first = time.perf_counter() - t
        print(f"load_or_build_hierarchy, first call ({'cached' if existed else 'build + write'}): {first:.3f} s")
        loads = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            load_or_build_hierarchy(v, f, ratios, cache_dir)
            loads.append(time.perf_counter() - t)
        median = sorted(loads)[len(loads) // 2]
        print(f"load_or_build_hierarchy, from cache: min {min(loads):.3f} s, median {median:.3f} s")
        print(f"cache file: {path} ({path.stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
