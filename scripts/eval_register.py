"""Accuracy and time of ``mgt register`` on synthetic scans (issue 37's acceptance figures).

Each synthetic scan is a generator GT clothed mesh (template topology, from a ``mgt generate`` split) re-meshed
with another topology (pymeshlab isotropic remeshing), with noise along the normals, holes, an up-axis
convention (+Z or +Y), a random yaw, a small random tilt, a translation and a scale (a unit: m / cm / mm, times
a random size factor in [0.95, 1.05]). The registration does not see the transform; its result is mapped back
with the known transform and compared with the GT vertex by vertex.

Figures per scan: ``vertex_cm`` (mean distance of the registered vertices to the GT's corresponding vertices),
``reached`` (share of the scan within 1.5 cm of the result), ``stretched_fit`` (share of faces with an edge over
3x its length on the fitted body, what the report gives), ``stretched_gt`` (over 3x its length on the GT mesh:
distortion the registration added), ``seconds``; summarised over all scans and separately for loose garments
(skirts and dresses).

    python scripts/eval_register.py --data data/synth/test --start 0 --count 20 --out runs/register/eval.jsonl
    python scripts/eval_register.py --bench  # time only, 3 scans

``--diag`` adds where the fitted body's error is (per part, and placement / pose / phenotype by putting GT
parameters in; needs the split's GT body arrays); ``--set body_fit.w_inside=1.0 ...`` overrides ``RegisterConfig``.

Tuning was done on ``--start 150`` (samples 150-199 of the test split); report figures from ``--start 0``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

LOOSE = ("skirt", "dress")


_GT_BODY = ("gt_body_vertices", "gt_bone_rotations", "gt_phenotype", "gt_global_orient", "gt_translation")


def load_samples(data: Path, start: int, count: int, body: bool = False):
    """Yield (index, gt_vertices (n, 3), garments list[, gt body dict]) of samples start .. start + count - 1 of a
    split; with ``body`` also the GT body (``_GT_BODY`` arrays of that sample)."""
    shards = sorted(p for p in data.iterdir() if p.name.startswith("shard_") and ".tmp-" not in p.name)
    k = 0
    for sh in shards:
        meta = json.loads((sh / "meta.json").read_text())
        n = int(meta["count"])
        if k + n <= start:
            k += n
            continue
        gt = np.load(sh / "gt_vertices.npy", mmap_mode="r")
        for j in range(n):
            if start <= k + j < start + count:
                row = (k + j, np.asarray(gt[j], dtype=np.float64), list(meta["samples"][j]["outfit"]["garments"]))
                if body:
                    row += ({key: np.asarray(np.load(sh / f"{key}.npy", mmap_mode="r")[j], dtype=np.float64)
                             for key in _GT_BODY},)
                yield row
        k += n
        if k >= start + count:
            return


def make_scan(v: np.ndarray, f: np.ndarray, rng: np.random.Generator, edge_m: float = 0.012, noise_m: float = 0.002,
              holes: int = 3, hole_radius=(0.02, 0.05)):
    """A synthetic scan of a mesh: (scan vertices (k, 3) in the scan file's frame, faces, transform dict).

    The transform: ``x_file = scale * (A @ (Rz(yaw) Rtilt) @ x + t)`` with ``A`` the up-axis convention."""
    import pymeshlab
    from scipy.spatial.transform import Rotation

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, f))
    ms.meshing_isotropic_explicit_remeshing(iterations=4, targetlen=pymeshlab.PureValue(edge_m))
    m = ms.current_mesh()
    sv, sf = m.vertex_matrix().copy(), m.face_matrix().copy()
    vn = m.vertex_normal_matrix().copy()
    sv = sv + vn * rng.normal(0, noise_m, size=(len(sv), 1))
    keep = np.ones(len(sf), bool)
    centres = sv[sf].mean(1)
    for _ in range(holes):
        c = centres[rng.integers(len(centres))]
        keep &= np.linalg.norm(centres - c, axis=1) > rng.uniform(*hole_radius)
    sf = sf[keep]
    yaw = rng.uniform(-np.pi, np.pi)
    tilt = Rotation.from_rotvec(rng.normal(0, np.radians(4), size=3) * np.array([1, 1, 0]))
    rot = (Rotation.from_euler("z", yaw) * tilt).as_matrix()
    up = str(rng.choice(["z", "y"]))
    A = np.eye(3) if up == "z" else np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # +Z -> +Y
    unit = str(rng.choice(["m", "cm", "mm"], p=[0.5, 0.3, 0.2]))
    scale = {"m": 1.0, "cm": 100.0, "mm": 1000.0}[unit] * rng.uniform(0.95, 1.05)
    t = rng.uniform(-1, 1, size=3)
    M = A @ rot
    out = scale * (sv @ M.T + t)
    return out, sf, {"M": M, "t": t, "scale": scale, "up": up, "unit": unit, "yaw": yaw}


def undo(points: np.ndarray, tf: dict) -> np.ndarray:
    return (points / tf["scale"] - tf["t"]) @ tf["M"]


_PARTS = {"head": ("head", "neck"), "hands": ("hand",), "feet": ("foot",), "arms": ("upper_arm", "lower_arm"),
          "legs": ("upper_leg", "lower_leg"), "torso": ("torso", "pelvis")}


def _procrustes(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a`` (n, 3) moved by the rotation + translation that best fits it onto ``b`` (n, 3)."""
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(u @ vt))
    R = u @ np.diag([1.0, 1.0, d]) @ vt
    return (a - ca) @ R + cb


def body_diagnosis(res, tf: dict, gt_body: dict, reg: np.ndarray, gt: np.ndarray) -> dict:
    """Where the fitted body's error is (cm): per part of the registration and the body, and the body's error split
    into placement / pose / phenotype by swapping in GT parameters (each swap rigidly aligned to the GT body).

    Args: res: RegistrationResult; tf: make_scan's transform; gt_body: ``_GT_BODY`` arrays; reg, gt: (n, 3) the
    registration and the GT clothed mesh (GT frame)."""
    import torch

    from mgt.body import BodyParams, get_body_model

    body = get_body_model("anny")
    regions = body.regions()
    gb = gt_body["gt_body_vertices"]
    fit = undo(res.scan.to_file_frame(res.body_vertices), tf)

    def t(x):
        return torch.from_numpy(np.asarray(x, dtype=np.float64)[None])

    def posed(pheno, rot):
        p = BodyParams(phenotype=t(pheno), bone_rotations=t(rot), global_orient=t(gt_body["gt_global_orient"]),
                       translation=t(gt_body["gt_translation"]))
        with torch.no_grad():
            return body.pose(p)[0].numpy()

    fp, fr = res.params.phenotype[0].numpy(), res.params.bone_rotations[0].numpy()
    gp, gr = gt_body["gt_phenotype"], gt_body["gt_bone_rotations"]

    def err(a, b):
        return float(100 * np.linalg.norm(a - b, axis=1).mean())

    out = {"body_cm": err(fit, gb), "body_aligned_cm": err(_procrustes(fit, gb), gb),
           "body_pose_only_cm": err(_procrustes(posed(gp, fr), gb), gb),  # GT phenotype, fitted pose
           "body_pheno_only_cm": err(_procrustes(posed(fp, gr), gb), gb)}  # GT pose, fitted phenotype
    parts_reg, parts_body = {}, {}
    for name, keys in _PARTS.items():
        m = np.zeros(len(gb), bool)
        for k in keys:
            m |= regions[k]
        parts_reg[name] = float(100 * np.linalg.norm(reg[m] - gt[m], axis=1).mean())
        parts_body[name] = float(100 * np.linalg.norm(fit[m] - gb[m], axis=1).mean())
    torso = regions["torso"] | regions["pelvis"]
    a, b = fit[torso] - fit[torso].mean(0), gb[torso] - gb[torso].mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    R = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    out["torso_turn_deg"] = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    out["parts_cm"] = parts_reg
    out["parts_body_cm"] = parts_body
    out["parts_share"] = {name: float(np.linalg.norm(reg - gt, axis=1)[np.any([regions[k] for k in keys], 0)].sum()
                                      / np.linalg.norm(reg - gt, axis=1).sum()) for name, keys in _PARTS.items()}
    return out


def evaluate_one(index, gt, garments, faces, rng, cfg, tmp: Path, gt_body: dict | None = None) -> dict:
    import trimesh

    from mgt.fitting.quality import stretched_face_share
    from mgt.registration import register
    from mgt.registration.report import _mesh_distance

    sv, sf, tf = make_scan(gt, faces, rng)
    path = tmp / f"scan_{index:04d}.ply"
    trimesh.Trimesh(sv, sf, process=False).export(path)
    t0, c0 = time.perf_counter(), time.process_time()
    res = register(path, cfg=cfg)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    reg = undo(res.vertices_in("file"), tf)  # GT frame
    scan_gt = undo(sv, tf)
    mesh = trimesh.Trimesh(scan_gt, sf, process=False)
    samples = trimesh.sample.sample_surface(mesh, 20000, seed=index)[0]
    d_scan = _mesh_distance(samples, reg, faces)
    per_vertex = np.linalg.norm(reg - gt, axis=1)
    diag = {} if gt_body is None else body_diagnosis(res, tf, gt_body, reg, gt)
    return {**diag,
        "index": index, "garments": garments, "loose": any(g in LOOSE for g in garments),
        "vertex_cm": float(100 * per_vertex.mean()), "vertex_median_cm": float(100 * np.median(per_vertex)),
        "reached": float((d_scan <= 0.015).mean()),
        "stretched_fit": res.report["quality"]["stretched_faces"],
        "stretched_gt": stretched_face_share(gt, reg, faces, ratio=3.0),
        "verdict": res.report["verdict"], "seconds": seconds, "cpu_seconds": cpu, "units": tf["unit"], "up": tf["up"],
        "detected": {"units": res.scan.units, "up": res.scan.up}, "flipped": res.report["body_fit"]["flipped"],
        "fit_score_cm": 100 * res.report["body_fit"]["score_m"],
        "up_fits": [{k: (round(100 * v, 3) if isinstance(v, float) else v) for k, v in o.items()}
                    for o in res.report["body_fit"].get("orientations", [])],  # scores in cm
        "start": res.report["body_fit"].get("start"),
    }


def summarise(rows: list[dict]) -> dict:
    def block(rs):
        if not rs:
            return {"n": 0}
        a = {k: np.array([r[k] for r in rs], dtype=float) for k in ("vertex_cm", "reached", "stretched_fit",
                                                                     "stretched_gt", "seconds", "cpu_seconds")}
        return {"n": len(rs), "vertex_cm_mean": a["vertex_cm"].mean(), "vertex_cm_median": np.median(a["vertex_cm"]),
                "scans_vertex_le_1cm": float((a["vertex_cm"] <= 1.0).mean()),
                "reached_mean": a["reached"].mean(), "scans_reached_ge_99": float((a["reached"] >= 0.99).mean()),
                "not_stretched_fit_mean": 1 - a["stretched_fit"].mean(),
                "not_stretched_gt_mean": 1 - a["stretched_gt"].mean(),
                "seconds_mean": a["seconds"].mean(), "seconds_max": a["seconds"].max(),
                "cpu_seconds_mean": a["cpu_seconds"].mean()}

    def diag(rs):
        rs = [r for r in rs if "body_cm" in r]
        if not rs:
            return {}
        out = {k: float(np.mean([r[k] for r in rs])) for k in ("body_cm", "body_aligned_cm", "body_pose_only_cm",
                                                              "body_pheno_only_cm")}
        for key in ("parts_cm", "parts_body_cm", "parts_share"):
            out[key] = {p: float(np.mean([r[key][p] for r in rs])) for p in _PARTS}
        return out

    if any("body_cm" in r for r in rows):
        return {"all": block(rows), "diag": diag(rows), "loose": block([r for r in rows if r["loose"]]),
                "fitted": block([r for r in rows if not r["loose"]])}
    return {"all": block(rows), "loose": block([r for r in rows if r["loose"]]),
            "fitted": block([r for r in rows if not r["loose"]])}


def set_option(cfg, item: str) -> None:
    """Apply one ``key=value`` override (dotted keys into nested dataclasses; the value parsed as a Python literal
    where it is one) to ``cfg`` in place."""
    import ast

    key, _, value = item.partition("=")
    obj = cfg
    parts = key.split(".")
    for p in parts[:-1]:
        obj = getattr(obj, p)
    if not hasattr(obj, parts[-1]):
        raise SystemExit(f"--set {item}: no option {key!r}")
    try:
        val = ast.literal_eval(value)
    except (ValueError, SyntaxError):
        val = value
    setattr(obj, parts[-1], val)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default="data/synth/test")
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument("--out", default="runs/register/eval.jsonl")
    ap.add_argument("--seed", type=int, default=37)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--bench", action="store_true", help="time 3 scans only")
    ap.add_argument("--diag", action="store_true", help="also where the fitted body's error is (needs the GT body)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="RegisterConfig overrides, e.g. body_fit.full_rounds=5 nonrigid.iters_per_level=4")
    args = ap.parse_args(argv)
    import tempfile

    import torch

    from mgt.body import get_body_model
    from mgt.registration import RegisterConfig

    torch.set_num_threads(args.threads)
    if args.bench:
        args.count = 3
    faces = get_body_model("anny").faces
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    done = set()
    if out.is_file() and not args.bench:  # resume
        for line in out.read_text().splitlines():
            r = json.loads(line)
            if "error" not in r:  # failed scans are tried again
                rows.append(r)
                done.add(r["index"])
    cfg = RegisterConfig()
    for item in args.set:
        set_option(cfg, item)
    with tempfile.TemporaryDirectory() as tmp:
        for index, gt, garments, *gt_body in load_samples(Path(args.data), args.start, args.count, body=args.diag):
            if index in done:
                continue
            rng = np.random.default_rng([args.seed, index])
            try:
                row = evaluate_one(index, gt, garments, faces, rng, cfg, Path(tmp), gt_body[0] if gt_body else None)
            except Exception as exc:  # noqa: BLE001 - a failed scan is a figure too
                row = {"index": index, "garments": garments, "loose": any(g in LOOSE for g in garments),
                       "error": f"{type(exc).__name__}: {exc}", "vertex_cm": float("nan"), "reached": 0.0,
                       "stretched_fit": 1.0, "stretched_gt": 1.0, "seconds": float("nan"), "cpu_seconds": float("nan")}
            rows.append(row)
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
            if not args.bench:
                with out.open("a") as fh:
                    fh.write(json.dumps(row) + "\n")
    summary = summarise([r for r in rows if "error" not in r])
    summary["errors"] = sum("error" in r for r in rows)
    print(json.dumps(summary, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
