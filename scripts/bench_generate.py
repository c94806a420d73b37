"""Benchmark of `mgt generate`: samples/s on this machine (prints figures; not a test).

Usage: python scripts/bench_generate.py [--count 32] [--workers 2] [--size 256]
Target on 2 cores: >= 3 samples/s at 256x256.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from mgt.data.generate import GenerateConfig, generate_split


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=32)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--size", type=int, default=256)
    args = ap.parse_args()
    cfg = GenerateConfig(width=args.size, height=args.size, shard_size=max(1, args.count // (2 * args.workers)))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        m = generate_split(tmp, "bench", args.count, seed=123, cfg=cfg, workers=args.workers, progress=False)
        total = time.perf_counter() - t0
    print(f"{args.count} samples at {args.size}x{args.size} with {args.workers} workers: {total:.1f} s wall "
          f"({args.count / total:.2f} samples/s including start-up; {m['bytes'] / args.count / 2**20:.2f} MiB/sample)")


if __name__ == "__main__":
    main()
