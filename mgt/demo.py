"""``mgt demo``: what the project can do today, on the embedded default body model.

Poses a random Anny body, encodes it with the 9D deformation representation, rebuilds it with the
prefactorized sparse solve, prints the round-trip error and timings, and writes the meshes (posed body,
rebuilt body, and the halfway blend of the canonical and posed DRs) in the template topology.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from mgt.io import atomic_write, save_mesh


def random_params(body, count: int, seed: int, bone_sigma: float = 0.3):
    """Random phenotypes, per-bone rotations (per-axis sigma, radians) and a random yaw."""
    g = torch.Generator().manual_seed(seed)
    p = body.default_params(count)
    p.phenotype = torch.rand(count, len(body.phenotype_labels), generator=g, dtype=torch.float64)
    p.bone_rotations = bone_sigma * torch.randn(count, len(body.bone_labels), 3, generator=g, dtype=torch.float64)
    yaw = (2 * torch.rand(count, generator=g, dtype=torch.float64) - 1) * np.pi
    p.global_orient = torch.stack([torch.zeros_like(yaw), torch.zeros_like(yaw), yaw], dim=1)
    return p


def run_demo(out_dir: str | Path, seed: int = 0, bone_sigma: float = 0.3) -> dict:
    from mesh_ops import Reconstructor, encode, identity_dr
    from mgt.body import get_body_model

    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    body = get_body_model("anny")
    t_body = time.perf_counter() - t0
    ref, faces = body.template_vertices, body.faces
    posed = body.pose(random_params(body, 1, seed, bone_sigma))[0].numpy()

    t0 = time.perf_counter()
    rec = Reconstructor(ref, faces)
    t_factor = time.perf_counter() - t0
    t0 = time.perf_counter()
    dr = encode(ref, faces, posed)
    t_encode = time.perf_counter() - t0
    t0 = time.perf_counter()
    rebuilt = rec.decode(dr, translation=posed.mean(0))
    t_decode = time.perf_counter() - t0
    half = rec.decode(0.5 * (dr + identity_dr(body.n_vertices)), translation=posed.mean(0))
    err = np.linalg.norm(rebuilt - posed, axis=1)

    files = {
        "posed": save_mesh(out_dir / "posed_body.obj", posed, faces),
        "rebuilt": save_mesh(out_dir / "rebuilt_from_dr.obj", rebuilt, faces),
        "halfway": save_mesh(out_dir / "halfway_blend.obj", half, faces),
    }
    report = {
        "body_model": body.name,
        "template_hash": body.template_hash(),
        "vertices": body.n_vertices,
        "seed": seed,
        "round_trip_error_mm": {"mean": float(err.mean() * 1e3), "max": float(err.max() * 1e3)},
        "max_rotation_angle_deg": float(np.degrees(np.linalg.norm(dr[:, :3], axis=1).max())),
        "timings_s": {"body_model": t_body, "factor": t_factor, "encode": t_encode, "decode": t_decode},
        "files": {k: str(v) for k, v in files.items()},
    }
    atomic_write(out_dir / "report.json", lambda tmp: Path(tmp).write_text(json.dumps(report, indent=2)))
    return report


def print_report(report: dict) -> None:
    e, t = report["round_trip_error_mm"], report["timings_s"]
    print(f"body model {report['body_model']} ({report['vertices']} vertices, template {report['template_hash']})")
    print(f"DR round trip: mean {e['mean']:.2e} mm, max {e['max']:.2e} mm "
          f"(largest rotation {report['max_rotation_angle_deg']:.0f} deg)")
    print(f"times: body model {t['body_model']:.2f} s, factor {t['factor'] * 1e3:.0f} ms, "
          f"encode {t['encode'] * 1e3:.0f} ms, decode {t['decode'] * 1e3:.1f} ms")
    for name, path in report["files"].items():
        print(f"wrote {name:8s} {path}")
    print("(the full image-to-mesh reconstruction is not built yet; this shows the representation it rests on)")
