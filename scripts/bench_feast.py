"""Benchmark mgt.nn.feast.FeaStConv against torch_geometric.nn.FeaStConv on the body template.

Both layers hold the same weights and see the same batch: ours takes (B, n, C) with the template's neighbour
index, torch_geometric takes the flattened (B n, C) batch with the template edges (both directions) repeated
per sample with vertex offsets. Forward is timed under ``torch.no_grad()``; forward+backward includes the
gradients w.r.t. the input and all parameters. Timings are medians over ``--repeats`` runs after a warm-up,
the two implementations alternating so that load on the machine affects both alike.

    .venv/bin/python scripts/bench_feast.py [--batch 8] [--channels 16 16] [--heads 8] [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def _median_ms(fns: dict, repeats: int) -> dict:
    for f in fns.values():  # warm-up
        f()
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            times[k].append(1e3 * (time.perf_counter() - t0))
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--channels", type=int, nargs=2, default=(16, 16), metavar=("C_IN", "C_OUT"))
    ap.add_argument("--heads", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--chunk-rows", type=int, nargs="*", default=[], help="also time ours with these block sizes")
    ap.add_argument("--no-pyg", action="store_true", help="skip torch_geometric (only time ours)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    from mesh_ops.topology import unique_edges
    from mgt.body import get_body_model
    from mgt.nn.feast import DEFAULT_CHUNK_ROWS, FeaStConv

    body = get_body_model("anny")
    edges = unique_edges(body.faces)
    n = int(body.faces.max()) + 1
    B, (c_in, c_out), M = args.batch, args.channels, args.heads
    torch.manual_seed(0)
    x = torch.randn(B, n, c_in)
    gy = torch.randn(B, n, c_out)
    ours = FeaStConv(c_in, c_out, M, edges, n)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads; template n={n}, E={len(edges)}, "
        f"K={ours.num_neighbours}; B={B}, {c_in}->{c_out} channels, {M} heads; median of {args.repeats}"
    )

    def fwd(layer):
        def run():
            with torch.no_grad():
                layer(x)

        return run

    def fwd_bwd(layer):
        def run():
            xg = x.detach().requires_grad_()
            layer.zero_grad(set_to_none=True)
            layer(xg).backward(gy)

        return run

    layers = {f"ours (chunk_rows={DEFAULT_CHUNK_ROWS})": ours}
    for r in args.chunk_rows:
        layers[f"ours (chunk_rows={r})"] = FeaStConv(c_in, c_out, M, neighbours=(ours.idx, ours.mask), chunk_rows=r)
        layers[f"ours (chunk_rows={r})"].load_state_dict(ours.state_dict())

    fns_f = {k: fwd(v) for k, v in layers.items()}
    fns_fb = {k: fwd_bwd(v) for k, v in layers.items()}
    ref_key = None
    if not args.no_pyg:
        from torch_geometric.nn import FeaStConv as PygFeaStConv

        pyg = PygFeaStConv(c_in, c_out, M)
        ours.load_torch_geometric(pyg)
        for layer in layers.values():
            layer.load_state_dict(ours.state_dict())
        both = np.concatenate([edges, edges[:, ::-1]]).T  # (2, 2E)
        offsets = (np.arange(B) * n)[:, None, None]
        edge_index = torch.from_numpy(np.ascontiguousarray((both[None] + offsets).transpose(1, 0, 2).reshape(2, -1)))

        class _Batched(torch.nn.Module):
            def __init__(self, conv):
                super().__init__()
                self.conv = conv

            def forward(self, xb):
                return self.conv(xb.reshape(B * n, c_in), edge_index).view(B, n, c_out)

        pyg_b = _Batched(pyg)
        with torch.no_grad():
            err = (pyg_b(x) - ours(x)).abs().max().item()
        print(f"max |ours - torch_geometric| on the forward output: {err:.2e}")
        ref_key = "torch_geometric"
        fns_f[ref_key] = fwd(pyg_b)
        fns_fb[ref_key] = fwd_bwd(pyg_b)

    t_f = _median_ms(fns_f, args.repeats)
    t_fb = _median_ms(fns_fb, args.repeats)
    print(f"{'':32s} {'forward ms':>11s} {'fwd+bwd ms':>11s}" + ("   speed-up fwd / fwd+bwd" if ref_key else ""))
    for k in fns_f:
        line = f"{k:32s} {t_f[k]:11.1f} {t_fb[k]:11.1f}"
        if ref_key and k != ref_key:
            line += f"   {t_f[ref_key] / t_f[k]:6.1f}x / {t_fb[ref_key] / t_fb[k]:.1f}x"
        print(line)


if __name__ == "__main__":
    main()
