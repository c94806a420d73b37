"""``mgt demo``: what the project can do today, on the embedded default body model.

Poses a random Anny body, encodes it with the 9D deformation representation, rebuilds it with the
prefactorized sparse solve, prints the round-trip error and timings, and writes the meshes (posed body,
rebuilt body, and the halfway blend of the canonical and posed DRs) in the template topology.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mgt.cli.args import float_in, output_folder, seed_int
from mgt.data.random_bodies import random_params  # light: torch loads on the first call
from mgt.io import atomic_write, save_mesh, write_image


def run_demo(out_dir: str | Path, seed: int = 0, bone_sigma: float = 0.3) -> dict:
    """Pose a random body, encode it to the DR, rebuild it; write the meshes and return the figures."""
    import numpy as np

    from mesh_ops import DRDecoder, encode, identity_dr
    from mgt.body import get_body_model

    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    body = get_body_model("anny")
    t_body = time.perf_counter() - t0
    ref, faces = body.template_vertices, body.faces
    posed = body.pose(random_params(body, 1, seed, bone_sigma))[0].numpy()

    t0 = time.perf_counter()
    rec = DRDecoder(ref, faces)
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


def run_reconstruction_demo(weights: str | Path, out_dir: str | Path, seed: int = 0) -> dict:
    """Reconstruct a held-out synthetic subject with trained weights; write meshes, a PNG and a report."""
    import numpy as np
    import torch

    from mgt.body import get_body_model
    from mgt.checkpoints import model_from_checkpoint
    from mgt.data.dataset import to_tensors
    from mgt.data.generate import GenerateConfig, synthesize
    from mgt.evaluation.metrics import evaluate_mesh, heatmap_colors, icp_align, per_vertex_error
    from mgt.model import model_inputs
    from mgt.render.camera import Camera
    from mgt.render.views import headlight_image

    out_dir = Path(out_dir)
    body = get_body_model("anny")
    model = model_from_checkpoint(weights)
    sample, meta = synthesize(body, GenerateConfig(), seed, "demo", 0)  # a split no training set uses
    batch = torch.utils.data.default_collate([to_tensors(dict(sample))])
    t0 = time.perf_counter()
    with torch.no_grad():
        out = model(**model_inputs(batch))
    t_net = time.perf_counter() - t0
    faces = body.faces
    pred = out["vertices"][-1][0].double().numpy()
    gt = sample["gt_vertices"].astype(np.float64)
    est = sample["est_body_vertices"].astype(np.float64)
    metrics = {"reconstruction": evaluate_mesh(pred, gt, faces, align=True),
               "body estimate": evaluate_mesh(est, gt, faces, align=True)}
    files = {
        "reconstruction_obj": save_mesh(out_dir / "reconstruction.obj", pred, faces),
        "reconstruction_glb": save_mesh(out_dir / "reconstruction.glb", pred, faces),
        "body_estimate": save_mesh(out_dir / "body_estimate.obj", est, faces),
        "ground_truth": save_mesh(out_dir / "ground_truth.obj", gt, faces),
    }
    h, w = sample["image"].shape[:2]
    cam = Camera(K=sample["K"], R=sample["R"], t=sample["t"], width=w, height=h)
    aligned, _, _ = icp_align(pred, gt, faces, init="centroid")  # errors of the shape, not of the depth guess
    err = per_vertex_error(aligned, gt, faces)
    panels = [sample["image"], headlight_image(est, faces, cam), headlight_image(pred, faces, cam),
              headlight_image(gt, faces, cam), headlight_image(aligned, faces, cam, heatmap_colors(err, 0.05))]
    files["panel_png"] = write_image(out_dir / "demo.png", np.concatenate(panels, axis=1))
    report = {"weights": str(weights), "seed": seed, "category": meta["category"],
              "network_seconds": t_net, "metrics": metrics, "files": {k: str(v) for k, v in files.items()},
              "panel": "input image | body estimate | reconstruction | ground truth | error after ICP (0-5 cm)"}
    atomic_write(out_dir / "report.json", lambda tmp: Path(tmp).write_text(json.dumps(report, indent=2)))
    return report


def run_image_demo(weights, image, body, out_dir: str | Path, camera=None, mask=None) -> dict:
    """Reconstruct the user's ``image`` with ``body`` (``mgt.inference.inputs``); write meshes, a PNG, a report."""
    import numpy as np

    from mgt.inference.api import Reconstructor
    from mgt.inference.inputs import read_image
    from mgt.render.views import overlay_image

    out_dir = Path(out_dir)
    recon = Reconstructor.from_pretrained(weights)
    img = read_image(image)
    out = recon.reconstruct(img, body, camera=camera, mask=mask)
    files = out.save(out_dir, image=img, mask=mask, overlay=False)
    panels = [img, overlay_image(img, out.body_vertices, out.faces, out.camera),
              overlay_image(img, out.vertices, out.faces, out.camera)]
    files["panel_png"] = write_image(out_dir / "demo.png", np.concatenate(panels, axis=1))
    report = {"weights": str(recon.source), "image": str(image), "network_seconds": out.timings["network"],
              "timings_s": out.timings, "files": {k: str(v) for k, v in files.items()},
              "panel": "input image | body estimate | reconstruction"}
    atomic_write(out_dir / "report.json", lambda tmp: Path(tmp).write_text(json.dumps(report, indent=2)))
    return report


def print_reconstruction_report(report: dict) -> None:
    what = f"a held-out synthetic subject ({report['category']})" if "category" in report else report["image"]
    print(f"reconstructed {what} with {report['weights']} in {report['network_seconds'] * 1e3:.0f} ms")
    for name, m in report.get("metrics", {}).items():
        print(f"  {name:15s} P2S {m['p2s_cm']:.2f} cm, Chamfer {m['chamfer_cm']:.2f} cm, "
              f"normal {m['normal_deg']:.1f} deg (after ICP)")
    for name, path in report["files"].items():
        print(f"wrote {name:18s} {path}")
    print(f"({report['panel']})")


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


def _cmd_demo(args: argparse.Namespace) -> int:
    from mgt.checkpoints import DEFAULT_WEIGHTS

    weights = args.weights or (DEFAULT_WEIGHTS if DEFAULT_WEIGHTS.is_file() else None)
    if args.image is not None or args.body is not None:
        if args.image is None or args.body is None:
            raise ValueError("--image and --body go together")
        print_reconstruction_report(run_image_demo(weights, args.image, args.body, args.out, camera=args.camera,
                                                   mask=args.mask))
    elif weights is not None:
        print_reconstruction_report(run_reconstruction_demo(weights, args.out, seed=args.seed))
    else:
        print_report(run_demo(args.out, seed=args.seed, bone_sigma=args.bone_sigma))
    return 0


def add_parsers(sub) -> None:
    demo = sub.add_parser(
        "demo",
        help="run the main job on the embedded default body model",
        description="With the shipped weights: reconstruct a held-out synthetic subject (or --image with --body), "
        "write the mesh (OBJ, GLB) and a PNG (input | body estimate | reconstruction | ground truth | error after "
        "ICP), print the metrics. Without weights: the deformation-representation round trip on a random body.",
    )
    demo.add_argument("--out", type=output_folder, default="outputs/demo", help="output folder (default: %(default)s)")
    demo.add_argument("--seed", type=seed_int, default=0, help="random seed of the body (default: %(default)s)")
    demo.add_argument("--weights", default=None,
                      help="trained weights or checkpoint; default: the shipped weights if present, else the "
                      "deformation-representation demo")
    demo.add_argument("--image", default=None, help="reconstruct this image instead of a synthetic subject")
    demo.add_argument("--body", default=None, help="body estimate for --image (docs/formats.md)")
    demo.add_argument("--camera", default=None, help="camera JSON for --image (default: a field-of-view guess)")
    demo.add_argument("--mask", default=None, help="person mask for --image")
    demo.add_argument("--bone-sigma", type=float_in(0.0, 10.0), default=0.3,
                      help="per-axis std of the random bone rotations in radians (default: %(default)s)")
    demo.set_defaults(func=_cmd_demo)

