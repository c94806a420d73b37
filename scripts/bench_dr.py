"""Benchmark of the deformation representation on the 13348-vertex Anny body (prints figures; not a test).

Usage: python scripts/bench_dr.py [--repeats 7]
Targets on 2 cores: encode <= 60 ms, decode <= 10 ms per mesh, decode of a batch of 16 <= 60 ms.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from _bench import timed

from mesh_ops import DRDecoder, encode
from mgt.body import get_body_model
from mgt.cli.demo import random_params


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    body = get_body_model("anny")
    ref, faces = body.template_vertices, body.faces
    verts = body.pose(random_params(body, 16, seed=3)).numpy()
    t0 = time.perf_counter()
    rec = DRDecoder(ref, faces)
    print(f"factor (once per template): {(time.perf_counter() - t0) * 1e3:.0f} ms")
    print(f"torch threads: {torch.get_num_threads()}; vertices: {body.n_vertices}")
    for exact in (True, False):
        tag = "exact" if exact else "fit  "
        enc1 = timed(lambda exact=exact: encode(ref, faces, verts[0], exact=exact), args.repeats)
        enc16 = timed(lambda exact=exact: encode(ref, faces, verts, exact=exact), max(2, args.repeats // 3))
        print(f"encode {tag}: batch 1 {enc1:.1f} ms; batch 16 {enc16:.0f} ms ({enc16 / 16:.1f} ms per mesh)")
    dr = torch.from_numpy(encode(ref, faces, verts))
    dec1 = timed(lambda: rec.decode(dr[:1]), args.repeats)
    dec16 = timed(lambda: rec.decode(dr), args.repeats)
    grad_dr = dr.clone().requires_grad_()
    fb16 = timed(lambda: rec.decode(grad_dr).square().sum().backward(), max(2, args.repeats // 2))
    print(f"decode: batch 1 {dec1:.1f} ms; batch 16 {dec16:.1f} ms ({dec16 / 16:.1f} ms per mesh); "
          f"batch 16 forward+backward {fb16:.0f} ms")
    for exact in (True, False):
        out = rec.decode(encode(ref, faces, verts, exact=exact), translation=verts.mean(1))
        err = np.linalg.norm(out - verts, axis=-1) * 1e3
        tag = "exact" if exact else "fit"
        print(f"round trip ({tag}), 16 bodies: mean {err.mean():.3g} mm, max {err.max():.3g} mm")


if __name__ == "__main__":
    main()
