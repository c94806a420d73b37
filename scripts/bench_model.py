"""Benchmark of MGTNet on the 13348-vertex Anny template (prints figures; not a test).

Forward ms per sample at batch 1 and 8, forward+backward ms per batch of 8, parameter count, and the
peak resident memory of this process. Usage: python scripts/bench_model.py [--size 256] [--repeats 3]
"""

from __future__ import annotations

import argparse
import resource

import torch
from _bench import timed

from mesh_ops import encode
from mgt.body import get_body_model
from mgt.cli.demo import random_params
from mgt.model import MGTNet, ModelConfig, count_parameters


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256, help="image side in pixels")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--blocks", type=int, default=2)
    args = ap.parse_args()
    torch.manual_seed(0)
    body = get_body_model("anny")
    model = MGTNet(ModelConfig(blocks=args.blocks), body.template_vertices, body.faces)
    verts = body.pose(random_params(body, 8, seed=1)).numpy()
    dr = torch.from_numpy(encode(body.template_vertices, body.faces, verts)).float()
    centroid = torch.from_numpy(verts.mean(1)).float()
    s = args.size
    K = torch.tensor([[1.2 * s, 0, s / 2], [0, 1.2 * s, s / 2], [0, 0, 1]]).expand(8, 3, 3).contiguous()
    rot = torch.tensor([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]).expand(8, 3, 3).contiguous()
    cam_t = torch.tensor([0.0, 0.0, 2.5]) - centroid @ rot[0].T  # body centred 2.5 m in front
    image = torch.rand(8, 3, s, s)

    def run(b: int, backward: bool = False):
        out = model(image[:b], dr[:b], K[:b], rot[:b], cam_t[:b], centroid[:b])
        if backward:
            loss = sum(d.square().mean() for d in out["dr"])
            model.zero_grad(set_to_none=True)
            loss.backward()

    print(f"MGTNet blocks={args.blocks}, template {body.n_vertices} vertices, levels {model.level_sizes}, "
          f"image {s}x{s}, torch threads {torch.get_num_threads()}")
    print(f"parameters: {count_parameters(model):,} ({count_parameters(model) * 2 / 2**20:.1f} MiB in half precision)")
    model.eval()
    with torch.no_grad():
        f1 = timed(lambda: run(1), args.repeats)
        f8 = timed(lambda: run(8), args.repeats)
    model.train()
    fb8 = timed(lambda: run(8, backward=True), args.repeats)
    print(f"forward (eval): batch 1 {f1:.0f} ms per sample; batch 8 {f8 / 8:.0f} ms per sample ({f8:.0f} ms)")
    print(f"forward+backward (train), batch 8: {fb8:.0f} ms per batch ({8000 / fb8:.1f} samples/s)")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process: {peak:.0f} MiB")


if __name__ == "__main__":
    main()
