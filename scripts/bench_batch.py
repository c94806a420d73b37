"""Paired benchmark of batch reconstruction: N photos as one `mgt reconstruct` batch vs N separate commands.

    python scripts/bench_batch.py [--count 20] [--rounds 1] [--ray] [--generate 32] [--keep DIR]

The photos: scikit-image's astronaut and her mirror image (real photos, head to waist), then renders of the
project's own test split (data/synth/test, 256 x 256) when present, else renders made here by the generator
(``mgt.data.generate.synthesize``, seed 0, split "bench"). Both arms run the command as a user does, in fresh
processes with every output (meshes, overlay, reports): the separate arm `mgt reconstruct IMAGE --out DIR` once per
photo (torch's default threads: 2 here), the separate_1t arm the same with OMP_NUM_THREADS=1 (torch on one thread,
as a batch runs it: it tells the batch's gain from that of the thread count, which matters on a loaded machine),
the batch arm `mgt reconstruct IMAGE... --out DIR` once (the weights load once; the next photos' detection and
body fit run in a worker process beside the current one's network and fit). The arms alternate (ABBA over rounds),
and each round prints both walls, photos per minute and their ratio; ``--ray`` adds the batch on a local Ray cluster
(`--ray`, when Ray is installed). ``--generate N`` adds `mgt generate` of N samples (256 x 256, shards of 4) with 1
and 2 workers (and on Ray with ``--ray``), as samples per second including start-up. Prints figures; not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def make_photos(folder: Path, count: int) -> list[Path]:
    """``count`` photos in ``folder``: the astronaut, mirrored, then test-split (or freshly generated) renders."""
    import numpy as np
    import skimage.data

    from mgt.io import write_image

    folder.mkdir(parents=True, exist_ok=True)
    img = skimage.data.astronaut()
    paths = [write_image(folder / "astronaut.png", img),
             write_image(folder / "astronaut_mirrored.png", np.ascontiguousarray(img[:, ::-1]))][:count]
    need = count - len(paths)
    if need > 0 and Path("data/synth/test/manifest.json").is_file():
        from mgt.data.dataset import ShardDataset

        ds = ShardDataset("data/synth", "test")
        for i in range(min(need, len(ds))):
            paths.append(write_image(folder / f"render_{i:03d}.png", ds.raw(i)["image"]))
    need = count - len(paths)
    if need > 0:
        from mgt.body import get_body_model
        from mgt.data.generate import GenerateConfig, synthesize

        body, cfg = get_body_model("anny"), GenerateConfig()
        for i in range(need):
            arrays, _ = synthesize(body, cfg, 0, "bench", i)
            paths.append(write_image(folder / f"generated_{i:03d}.png", arrays["image"]))
    return paths


def _mgt(args: list[str], env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mgt.cli", "reconstruct", *args], capture_output=True, text=True,
                          env=None if env is None else {**os.environ, **env})


def separate(photos: list[Path], out: Path, one_thread: bool = False) -> tuple[float, int]:
    """One fresh `mgt reconstruct` per photo (with ``one_thread``: ``OMP_NUM_THREADS=1``, torch on one thread as in
    a batch): (wall seconds, photos reconstructed)."""
    t0 = time.perf_counter()
    ok = 0
    for k, p in enumerate(photos):
        ok += _mgt([str(p), "--out", str(out / f"{k:03d}")],
                   env={"OMP_NUM_THREADS": "1"} if one_thread else None).returncode in (0, 3)
    return time.perf_counter() - t0, ok


def batched(photos: list[Path], out: Path, ray: bool = False) -> tuple[float, int]:
    """One `mgt reconstruct PHOTO...` batch: (wall seconds, photos reconstructed)."""
    t0 = time.perf_counter()
    res = _mgt([*map(str, photos), "--out", str(out), "--no-progress", *(["--ray"] if ray else [])])
    wall = time.perf_counter() - t0
    if res.returncode not in (0, 2, 3):
        raise SystemExit(f"the batch failed (exit code {res.returncode}): {res.stderr[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    return wall, summary["counts"]["done"]


def generation(root: Path, count: int, ray: bool) -> None:
    """`mgt generate` of ``count`` samples with 1 and 2 workers (and ``--ray``): samples/s including start-up; the
    arms' shards compared byte for byte."""
    arms = [("1 worker", ["--workers", "1"]), ("2 workers", ["--workers", "2"])] + ([("ray", ["--ray"])] if ray else [])
    made = {}
    for name, flags in arms:
        data = root / name.replace(" ", "_")
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, "-m", "mgt.cli", "generate", str(data), "--split", "bench", "--count",
                              str(count), "--seed", "3", "--set", "shard_size=4", "--no-progress", *flags],
                             capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if res.returncode != 0:
            raise SystemExit(f"mgt generate {' '.join(flags)} failed: {res.stderr[-2000:]}")
        made[name] = {str(p.relative_to(data)): p.read_bytes() for p in sorted((data / "bench").rglob("*.npy"))}
        print(f"generate {count} samples, {name:9s}: {wall:6.1f} s wall, {count / wall:.2f} samples/s")
    same = all(m == made["1 worker"] for m in made.values())
    print(f"generate: the arms' shards are {'byte-identical' if same else 'DIFFERENT'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=20, help="photos (default: %(default)s)")
    ap.add_argument("--rounds", type=int, default=1, help="rounds of both arms, alternating order (ABBA)")
    ap.add_argument("--ray", action="store_true", help="also the batch on a local Ray cluster")
    ap.add_argument("--arms", default="separate,batch,separate_1t",
                    help="the arms of each round, in round 0's order (default: %(default)s)")
    ap.add_argument("--generate", type=int, default=0, metavar="N", help="also time `mgt generate` of N samples")
    ap.add_argument("--keep", default=None, help="folder for the photos and outputs (default: a temporary one)")
    args = ap.parse_args()
    root = Path(args.keep or tempfile.mkdtemp(prefix="mgt-bench-batch-"))
    if args.generate:
        generation(root / "generate", args.generate, args.ray)
    photos = make_photos(root / "photos", args.count)
    n = len(photos)
    print(f"{n} photos in {root / 'photos'}")
    arms = {"separate": [], "batch": [], "separate_1t": [], "ray": []}
    ratios, ratios_1t = [], []
    for r in range(args.rounds):
        chosen = [a.strip() for a in args.arms.split(",") if a.strip()]
        if "batch" not in chosen or not set(chosen) <= {"separate", "batch", "separate_1t"}:
            raise SystemExit(f"--arms: batch and any of separate, separate_1t; got {args.arms!r}")
        order = chosen if r % 2 == 0 else chosen[::-1]
        walls = {}
        for arm in order:
            out = root / f"round{r}" / arm
            wall, ok = (batched(photos, out) if arm == "batch" else
                        separate(photos, out, one_thread=arm == "separate_1t"))
            walls[arm] = wall
            arms[arm].append(wall)
            print(f"round {r}: {arm:11s} {wall:7.1f} s wall, {ok}/{n} reconstructed, {60 * n / wall:5.1f} photos/min")
        if args.ray:
            wall, ok = batched(photos, root / f"round{r}" / "ray", ray=True)
            arms["ray"].append(wall)
            print(f"round {r}: ray         {wall:7.1f} s wall, {ok}/{n} reconstructed, {60 * n / wall:5.1f} photos/min")
        for arm, into in (("separate", ratios), ("separate_1t", ratios_1t)):
            if arm in walls:
                into.append(walls[arm] / walls["batch"])
                print(f"round {r}: batch throughput / {arm} commands' = {into[-1]:.2f}x")
    print("\nmedian over rounds:")
    for arm, walls in arms.items():
        if walls:
            w = statistics.median(walls)
            print(f"  {arm:11s} {w:7.1f} s for {n} photos: {60 * n / w:5.1f} photos/min")
    for arm, values in (("separate", ratios), ("separate_1t", ratios_1t)):
        if values:
            print(f"  batch / {arm} throughput: {statistics.median(values):.2f}x (rounds: "
                  f"{', '.join(f'{x:.2f}' for x in values)})")


if __name__ == "__main__":
    main()
