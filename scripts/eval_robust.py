"""Robustness of the reconstruction under test conditions (``mgt.data.conditions``), side by side (prints figures; not a
test).

    python scripts/eval_robust.py ROOT --conditions default,waist_up,decoy --count 20 [--estimator accurate]
        [--out runs/robust.json] [--no-photo] [--threads 1] [--points 3000]

For each condition, ``--count`` test samples (seed 0, split "test") are generated with
``mgt.data.generate.generate_split`` under ``ROOT/<condition>/<estimator>/`` (reused when there; a larger count extends
them), then for each sample, through the public API only (``Reconstructor.from_pretrained()``):

* ``estimate``: the simulated body estimate itself (what the network starts from; a reference);
* ``network``: ``rec.reconstruct(image, est_body_vertices, camera=Camera(K, R, t, w, h), fit=False)`` (the GT mask goes
  in only where the network reads one: ``rec.needs_mask``);
* ``fit``: the same with ``mask=<GT mask>, fit=True``;
* ``photo``: ``mgt.inference.pipeline.reconstruct_photo(rec, image, camera=camera)``: detector on, no body given;
  a ``ValueError`` (no person found, too few keypoints) is
  counted in ``photo_failed``.

Figures per stage (cm unless said; GT = the sample's clothed mesh): ``chamfer`` and ``p2s`` (GT -> prediction) without
and after rigid ICP (``_icp``); ``sizefree`` (the Chamfer after scaling the prediction about its centroid to the GT's
RMS radius, then ICP: the shape without its size); ``depth_err`` (|centroid camera z of the prediction - the GT's|) and
``depth`` (signed, + = too far); ``scale`` (RMS radius prediction / GT; 1 = right size); ``iou`` (silhouette IoU with
the sample's mask: the visible person) and ``iou_full`` (with the GT mesh's whole silhouette, occluded parts included).
The photo chain also: ``upright_deg`` (angle between its body's mid-hip -> mid-shoulder axis and the GT body's; > 90:
``upside_down``), ``mpjpe_vis`` (COCO-17 joints whose GT projects inside the image, both sets translated to their
centroid) and ``on_target`` (the final silhouette's IoU with the intended person's mask or whole silhouette > 0.5; under
``decoy`` and ``crowd`` also ``on_decoy``: most of the silhouette inside another person's box). Where the API gives one,
each stage's own ``verdict`` (ok / doubtful / failed, with its reasons) is kept beside the figures; ``worse`` marks a
result that is off (network, fit: a Chamfer over 1.1 x the estimate's + 0.5 cm, i.e. 3D made worse than the input
body; photo: upside down or off target) and ``silent`` one that is off while its verdict says "ok". Stage errors
other than the photo chain's ``ValueError`` are kept in the rows (``error``) and counted, never fatal.

Output: one table per stage, a row per condition, each cell "median/mean"; with ``--out`` a JSON of the arguments,
the per-condition summaries ({stage: {figure: {median, mean, n}}}, counts) and every sample's row.
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path

import numpy as np
import torch

STAGES = ("estimate", "network", "fit", "photo")
MESH_FIGURES = ("chamfer", "chamfer_icp", "p2s", "p2s_icp", "sizefree", "depth_err", "depth", "scale", "iou",
                "iou_full")
PHOTO_FIGURES = ("upright_deg", "mpjpe_vis", "on_target")
HIP, SHOULDER = [11, 12], [5, 6]  # COCO-17 rows of the keypoint regressor


def silhouette(vertices: np.ndarray, faces: np.ndarray, camera) -> np.ndarray:
    """(H, W) bool: the pixel centres whose rays hit the mesh."""
    from mgt.render.raycast import rasterize_ids

    return rasterize_ids(vertices, faces, camera)[0] >= 0


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def mesh_figures(pred: np.ndarray, gt: np.ndarray, faces: np.ndarray, camera, mask: np.ndarray, full: np.ndarray,
                 points: int) -> tuple[dict, np.ndarray]:
    """The figures of one predicted mesh (n, 3) against the GT mesh (n, 3) (see the module docstring), and its
    silhouette (H, W) bool."""
    from mgt.evaluation.metrics import icp_align, surface_distances

    def distances(v):
        g2p, p2g = surface_distances(v, gt, faces, count=points)
        return 100 * g2p, 100 * 0.5 * (g2p + p2g)

    p2s, chamfer = distances(pred)
    aligned, _, _ = icp_align(pred, gt, faces, count=2000, init="centroid")
    p2s_icp, chamfer_icp = distances(aligned)
    cp, cg = pred.mean(0), gt.mean(0)
    rp, rg = (float(np.sqrt(((v - c) ** 2).sum(1).mean())) for v, c in ((pred, cp), (gt, cg)))
    scaled, _, _ = icp_align(cp + (pred - cp) * (rg / rp), gt, faces, count=2000, init="centroid")
    _, sizefree = distances(scaled)
    depth = 100 * float(camera.to_camera(cp)[0, 2] - camera.to_camera(cg)[0, 2])
    sil = silhouette(pred, faces, camera)
    return {"chamfer": chamfer, "chamfer_icp": chamfer_icp, "p2s": p2s, "p2s_icp": p2s_icp, "sizefree": sizefree,
            "depth_err": abs(depth), "depth": depth, "scale": rp / rg, "iou": iou(sil, mask),
            "iou_full": iou(sil, full)}, sil


def photo_figures(body_vertices: np.ndarray, gt_body: np.ndarray, regressor: np.ndarray, camera, sil: np.ndarray,
                  mask: np.ndarray, full: np.ndarray, meta: dict) -> dict:
    """Upright angle, visible-joint MPJPE and whether the photo chain's result lies on the intended person."""
    jp, jg = regressor @ body_vertices, regressor @ gt_body  # (17, 3)
    up_p, up_g = (j[SHOULDER].mean(0) - j[HIP].mean(0) for j in (jp, jg))
    cos = float(up_p @ up_g / max(np.linalg.norm(up_p) * np.linalg.norm(up_g), 1e-12))
    upright = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    uv, z = camera.project(jg)
    vis = (z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= camera.width - 0.5) & (uv[:, 1] >= -0.5) & \
        (uv[:, 1] <= camera.height - 0.5)
    mpjpe = None
    if vis.any():
        dp, dg = jp[vis] - jp[vis].mean(0), jg[vis] - jg[vis].mean(0)
        mpjpe = 100 * float(np.linalg.norm(dp - dg, axis=1).mean())
    out = {"upright_deg": upright, "upside_down": upright > 90.0, "mpjpe_vis": mpjpe, "visible_joints": int(vis.sum()),
           "on_target": bool(max(iou(sil, mask), iou(sil, full)) > 0.5)}
    people = (meta.get("condition") or {}).get("people") or []
    decoys = [p for p in people if not p.get("intended") and p.get("bbox")]
    if decoys:  # most of the silhouette inside one other person's box
        def inside(box):
            c0, r0, c1, r1 = box
            return float(sil[r0:r1 + 1, c0:c1 + 1].sum())
        out["on_decoy"] = bool(sil.sum() and max(inside(p["bbox"]) for p in decoys) / sil.sum() > 0.5)
    return out


def data_root(root: Path, condition: str, estimator: str, count: int) -> Path:
    """Generate (or reuse and extend) the condition's test split; returns its data root."""
    from mgt.data.estimator import EstimatorErrorConfig
    from mgt.data.generate import GenerateConfig, generate_split

    folder = root / condition / estimator
    have = 0
    manifest = folder / "test" / "manifest.json"
    if manifest.is_file():
        m = json.loads(manifest.read_text())
        have = sum(s["count"] for s in m.get("shards", [])) if m.get("complete") else 0
    cfg = GenerateConfig(condition=condition, estimator=EstimatorErrorConfig.preset(estimator))
    generate_split(folder, "test", max(count, have), seed=0, cfg=cfg, workers=1, progress=False)
    return folder


def judged_figures(out) -> dict:
    """The numbers a verdict can be judged from (for choosing its thresholds): the verdict's own figures, the photo
    front end's scores and the fit's checks, plus, for the photo chain, the chosen read's landmark visibilities."""
    def numbers(d: dict, prefix: str = "") -> dict:
        return {prefix + k: float(v) for k, v in (d or {}).items()
                if isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)}

    fig = numbers((out.verdict or {}).get("figures"))
    photo = out.photo or {}
    fig.update(numbers(photo, "photo."))
    fig.update(numbers(photo.get("body_fit"), "body_fit."))
    fig.update(numbers((out.fit_info or {}).get("checks"), "checks."))
    fig["cut_off_parts"] = float(len(photo.get("cut_off") or ()))
    inputs = out.photo_inputs or {}
    people = inputs.get("people") or []
    if people and photo.get("person_index") is not None:
        lm = people[int(photo["person_index"])].landmarks
        vis = lm[:, 3]
        fig["lm.visibility_body"] = float(vis[11:33].mean())
        fig["lm.visibility_min_trunk"] = float(vis[[11, 12, 23, 24]].min())
        fig["lm.invisible_share"] = float((vis[:33] < 0.5).mean())
    return fig


def evaluate_sample(rec, s: dict, regressor: np.ndarray, photo: bool, detector, points: int,
                    given: bool = True) -> dict:
    """One sample's row: {stage: figures or {"error": ...}}, the photo chain's failure, seconds per stage."""
    from mgt.render.camera import Camera

    faces = rec.faces
    h, w = s["image"].shape[:2]
    cam = Camera(K=s["K"], R=s["R"], t=s["t"], width=w, height=h)
    mask = s["mask"].reshape(h, w) > 0
    gt = s["gt_vertices"].astype(np.float64)
    full = silhouette(gt, faces, cam)
    est = s["est_body_vertices"].astype(np.float64)
    meta = s["meta"]
    row = {"index": int(meta.get("index", -1)), "category": meta.get("category"), "seconds": {},
           "condition": {k: v for k, v in (meta.get("condition") or {}).items() if k != "people"}}
    row["estimate"], _ = mesh_figures(est, gt, faces, cam, mask, full, points)

    def stage(name, call):
        t0 = time.perf_counter()
        try:
            out = call()
            row[name], sil = mesh_figures(out.vertices, gt, faces, cam, mask, full, points)
            info = out.fit_info or {}
            if "accepted" in info:
                row[name]["fit_accepted"] = bool(info["accepted"])
            verdict = getattr(out, "verdict", None)
            if isinstance(verdict, dict):
                row[name]["verdict"] = verdict.get("verdict")
                row[name]["reasons"] = list(verdict.get("reasons") or [])
                row[name]["figures"] = judged_figures(out)
            return out, sil
        except ValueError as exc:
            if name != "photo":
                row[name] = {"error": f"ValueError: {exc}"}
                return None, None
            row["photo_failed"] = str(exc)
            return None, None
        except Exception as exc:  # noqa: BLE001 - the chain is changing under us: a row, not a crash
            row[name] = {"error": f"{type(exc).__name__}: {exc}"}
            return None, None
        finally:
            row["seconds"][name] = time.perf_counter() - t0

    net_mask = mask if getattr(rec, "needs_mask", False) else None
    if given:
        stage("network", lambda: rec.reconstruct(s["image"], est, camera=cam, mask=net_mask, fit=False))
        stage("fit", lambda: rec.reconstruct(s["image"], est, camera=cam, mask=mask, fit=True))
    if photo:
        kwargs = {"camera": cam} if detector is None else {"camera": cam, "detector": detector}
        out, sil = stage("photo", lambda: photo_entry(rec)(s["image"], **kwargs))
        if out is not None:
            try:
                row["photo"].update(photo_figures(np.asarray(out.body_vertices, np.float64),
                                                  s["gt_body_vertices"].astype(np.float64), regressor, cam, sil, mask,
                                                  full, meta))
            except Exception as exc:  # noqa: BLE001
                row["photo"]["figures_error"] = f"{type(exc).__name__}: {exc}"
    for name in ("network", "fit", "photo"):
        r = row.get(name)
        if isinstance(r, dict) and "error" not in r:
            if name == "photo":
                r["worse"] = bool(r.get("upside_down") or r.get("on_target") is False)
            else:
                r["worse"] = bool(r["chamfer"] > 1.1 * row["estimate"]["chamfer"] + 0.5)
            r["silent"] = bool(r["worse"] and r.get("verdict") == "ok")
    return row


def photo_entry(rec):
    """The photo chain's public entry: ``mgt.inference.pipeline.reconstruct_photo(rec, image, **kwargs)``."""
    from mgt.inference.pipeline import reconstruct_photo

    return functools.partial(reconstruct_photo, rec)


def _stat(values: list) -> dict:
    v = np.asarray([float(x) for x in values if x is not None], dtype=np.float64)
    if len(v) == 0:
        return {"median": None, "mean": None, "n": 0}
    return {"median": float(np.median(v)), "mean": float(v.mean()), "n": int(len(v))}


def summarize(rows: list) -> dict:
    """{stage: {figure: {median, mean, n}}, counts}: over the rows where the stage ran."""
    out = {"count": len(rows)}
    for st in STAGES:
        ok = [r[st] for r in rows if isinstance(r.get(st), dict) and "error" not in r[st]]
        figures = MESH_FIGURES + (PHOTO_FIGURES if st == "photo" else ())
        out[st] = {k: _stat([r.get(k) for r in ok]) for k in figures}
        out[st]["errors"] = sum(1 for r in rows if isinstance(r.get(st), dict) and "error" in r[st])
        if st != "estimate":
            out[st]["worse"] = sum(1 for r in ok if r.get("worse"))
            out[st]["silent"] = sum(1 for r in ok if r.get("silent"))
            out[st]["verdicts"] = {v: sum(1 for r in ok if r.get("verdict") == v) for v in ("ok", "doubtful", "failed")}
        if st in ("fit", "photo"):
            out[st]["fit_rejected"] = sum(1 for r in ok if r.get("fit_accepted") is False)
    photo = [r["photo"] for r in rows if isinstance(r.get("photo"), dict) and "error" not in r["photo"]]
    out["photo_failed"] = sum(1 for r in rows if "photo_failed" in r)
    out["photo"]["upside_down"] = sum(1 for r in photo if r.get("upside_down"))
    out["photo"]["off_target"] = sum(1 for r in photo if r.get("on_target") is False)
    if any("on_decoy" in r for r in photo):
        out["photo"]["on_decoy"] = sum(1 for r in photo if r.get("on_decoy"))
    out["seconds_per_sample"] = float(np.mean([sum(r["seconds"].values()) for r in rows])) if rows else None
    return out


def print_tables(results: dict) -> None:
    """One table per stage: a row per condition, each cell median/mean."""
    for st in STAGES:
        figures = MESH_FIGURES + (PHOTO_FIGURES if st == "photo" else ())
        if all(results[c]["summary"][st]["chamfer"]["n"] == 0 for c in results):
            continue
        extra = (("failed", "upside", "off_tgt") if st == "photo" else ("errors",)) + \
            (("worse", "silent") if st != "estimate" else ())
        head = f"{'condition':16s} {'n':>3s} " + " ".join(f"{k:>13s}" for k in figures) + " " + \
            " ".join(f"{k:>7s}" for k in extra)
        print(f"\n== {st} (median/mean; cm, scale and IoU as ratios)\n{head}")
        for cond, res in results.items():
            sm = res["summary"][st]

            def cell(k, sm=sm):
                m = sm[k]
                return "-" if m["n"] == 0 else f"{m['median']:.2f}/{m['mean']:.2f}"

            counts = ((res["summary"]["photo_failed"], sm["upside_down"], sm["off_target"]) if st == "photo"
                      else (sm["errors"],)) + ((sm["worse"], sm["silent"]) if st != "estimate" else ())
            print(f"{cond:16s} {sm['chamfer']['n']:3d} " + " ".join(f"{cell(k):>13s}" for k in figures) + " " +
                  " ".join(f"{c:7d}" for c in counts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("root", help="data folder: ROOT/<condition>/<estimator>/test")
    ap.add_argument("--conditions", default="default", help="comma-separated conditions (mgt.data.conditions; "
                    "'+' combines)")
    ap.add_argument("--count", type=int, default=20, help="samples per condition")
    ap.add_argument("--start", type=int, default=0, help="first sample index (samples start .. start + count - 1)")
    ap.add_argument("--photo-only", action="store_true", help="only the photo chain (not the network and the fit "
                    "of the given body estimate)")
    ap.add_argument("--estimator", default="default", help="EstimatorErrorConfig preset: default, accurate")
    ap.add_argument("--out", default=None, help="JSON of the summaries and every sample's row")
    ap.add_argument("--no-photo", action="store_true", help="skip the photo chain")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--points", type=int, default=3000, help="surface samples per distance")
    args = ap.parse_args()
    if args.count < 1 or args.start < 0:
        raise SystemExit("--count: expected >= 1, --start: expected >= 0")
    if args.photo_only and args.no_photo:
        raise SystemExit("--photo-only and --no-photo: nothing would run")

    from mgt.data.conditions import parse_condition
    from mgt.data.dataset import ShardDataset
    from mgt.data.estimator import EstimatorErrorConfig
    from mgt.inference.api import Reconstructor

    conditions = [c.strip() for c in args.conditions.split(",") if c.strip()]
    try:
        for c in conditions:
            parse_condition(c)
        EstimatorErrorConfig.preset(args.estimator)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    torch.set_num_threads(args.threads)
    rec = Reconstructor.from_pretrained()
    regressor = rec.body_model.keypoint_regressor()
    detector = None
    if not args.no_photo:
        try:  # one loaded detector for every call (the public photo front end's)
            from mgt.detect import PoseDetector

            detector = PoseDetector()
        except Exception as exc:  # noqa: BLE001 - the chain then loads its own
            print(f"(no shared detector: {type(exc).__name__}: {exc})")
    results = {}
    for cond in conditions:
        t0 = time.perf_counter()
        folder = data_root(Path(args.root), cond, args.estimator, args.start + args.count)
        t_gen = time.perf_counter() - t0
        ds = ShardDataset(folder, "test")
        rows = []
        for i in range(args.start, min(args.start + args.count, len(ds))):
            row = evaluate_sample(rec, ds.raw(i), regressor, not args.no_photo, detector, args.points,
                                  given=not args.photo_only)
            rows.append(row)
            net, ph = row.get("network", {}), row.get("photo", {})
            print(f"{cond:16s} {i:3d} net chamfer {net.get('chamfer', float('nan')):6.2f} ICP "
                  f"{net.get('chamfer_icp', float('nan')):5.2f} iou {net.get('iou', float('nan')):.2f} | fit iou "
                  f"{row.get('fit', {}).get('iou', float('nan')):.2f} | photo "
                  + (f"failed ({row['photo_failed'][:60]})" if "photo_failed" in row else
                     f"chamfer {ph.get('chamfer', float('nan')):6.2f} upright "
                     f"{ph.get('upright_deg', float('nan')):5.1f} on target {ph.get('on_target')}")
                  + f" | {sum(row['seconds'].values()):.1f} s", flush=True)
        results[cond] = {"summary": {**summarize(rows), "generate_s": t_gen}, "rows": rows}
    print_tables(results)
    secs = [sum(r["seconds"].values()) for res in results.values() for r in res["rows"]]
    print(f"\n{len(secs)} samples, {np.mean(secs):.1f} s per sample (reconstructions and figures; generation apart)")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"args": vars(args), "weights": rec.source, "conditions": results}, indent=1,
                                  default=lambda x: x.item() if hasattr(x, "item") else str(x)))
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
