"""How much of the photo chain's 3D error is the body's size, and can the detector's outputs tell a child's size?

    python scripts/eval_phenotype_cues.py data/synth --split val --count 40 [--oracle] [--out runs/pheno/val.json]

For each sample (the largest detected person; misses skipped):
* ``--oracle``: ``fit_body`` as the photo chain runs it (detected keypoints + mask + world landmarks, the sample's
  camera) against the same fit started from, and held at, the GT phenotype; MPJPE / PA-MPJPE (cm, mid-hip aligned),
  split into children (Anny age value < 0.42, about 12 years) and the others;
* always: scale-free cues a phenotype regressor could read - segment lengths of BlazePose's world landmarks (over
  torso + legs), of its 2D landmarks (over the 2D torso), and the mask's area within 0.35 / 0.6 torso lengths of the
  nose (over the squared 2D torso) - with their separation d' (difference of the means over the pooled standard
  deviation, log values) between children and adults (age value > 0.77, 18 years).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

# MediaPipe-33 indices: shoulders 11 / 12, elbows 13 / 14, wrists 15 / 16, hips 23 / 24, knees 25 / 26, ankles 27 / 28,
# nose 0, eyes 2 / 5, ears 7 / 8; "sh" / "hp" the mid-shoulder / mid-hip
SEGMENTS = {"shoulders": (11, 12), "hips": (23, 24), "torso": ("sh", "hp"), "upper arm": (11, 13),
            "forearm": (13, 15), "thigh": (23, 25), "shin": (25, 27), "ears": (7, 8), "eyes": (2, 5),
            "nose-neck": (0, "sh"), "ear-shoulder": (7, 11)}
CHILD, ADULT = 0.42, 0.77


def _point(x: np.ndarray, k) -> np.ndarray:
    if k == "sh":
        return x[[11, 12]].mean(0)
    if k == "hp":
        return x[[23, 24]].mean(0)
    return x[k]


def cues(person) -> dict:
    """Scale-free log cues of one detection (see the module docstring)."""
    lm, world, mask = person.landmarks[:, :2], person.world, person.binary_mask()
    seg3 = {k: np.linalg.norm(_point(world, a) - _point(world, b)) for k, (a, b) in SEGMENTS.items()}
    seg2 = {k: np.linalg.norm(_point(lm, a) - _point(lm, b)) for k, (a, b) in SEGMENTS.items()}
    norm3 = seg3["torso"] + seg3["thigh"] + seg3["shin"]
    torso2 = max(seg2["torso"], 1e-6)
    out = {f"world {k}": np.log(v / norm3 + 1e-3) for k, v in seg3.items()}
    out.update({f"2d {k}": np.log(v / torso2 + 1e-3) for k, v in seg2.items() if k != "torso"})
    vv, uu = np.nonzero(mask)
    d = np.hypot(uu - lm[0, 0], vv - lm[0, 1])
    for r in (0.35, 0.6):
        out[f"mask within {r} torso of the nose"] = np.log((d < r * torso2).sum() / torso2 ** 2 + 1e-3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data")
    ap.add_argument("--split", default="val")
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--count", type=int, default=40)
    ap.add_argument("--oracle", action="store_true", help="also fit with the GT phenotype (two fits per sample)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    from mgt.body import get_body_model
    from mgt.body.base import BodyParams
    from mgt.data.dataset import ShardDataset
    from mgt.detect.detector import PoseDetector, detect_people
    from mgt.detect.formats import coco17, coco17_world
    from mgt.evaluation.fit_benchmark import body_errors
    from mgt.fitting.config import FitConfig
    from mgt.fitting.optimise import fit_body
    from mgt.render.camera import Camera

    torch.set_num_threads(args.threads)
    ds = ShardDataset(args.data, args.split)
    body = get_body_model(ds.body_model)
    det = PoseDetector(threads=args.threads)
    rows = []
    for i in range(args.start, min(args.start + args.count, len(ds))):
        a = ds.raw(i)
        people = detect_people(a["image"], det, max_people=1)
        if not people:
            continue
        p = people[0]
        row = {"index": i, "age": float(a["gt_phenotype"][1]), "cues": {k: float(v) for k, v in cues(p).items()}}
        if args.oracle:
            h, w = a["image"].shape[:2]
            cam = Camera(K=a["K"], R=a["R"], t=a["t"], width=w, height=h)
            gt = BodyParams(**{k: torch.as_tensor(a["gt_" + k])[None] for k in
                               ("phenotype", "bone_rotations", "global_orient", "translation")})
            kp, mask, world = coco17(p), p.binary_mask(), coco17_world(p)
            fitted, _ = fit_body(kp, cam, body, mask=mask, world=world, cfg=FitConfig(refine_silhouette=False))
            oracle, _ = fit_body(kp, cam, body, mask=mask, world=world, phenotype=a["gt_phenotype"],
                                 cfg=FitConfig(refine_silhouette=False, fit_phenotype=False))
            for tag, params in (("fitted", fitted), ("gt_phenotype", oracle)):
                e = body_errors(body, params, gt, p2s_count=2000)
                row[tag] = {"mpjpe_cm": e["mpjpe_cm"], "pa_mpjpe_cm": e["pa_mpjpe_cm"]}
            print(f"{i:3d} age {row['age']:.2f}  mpjpe fitted {row['fitted']['mpjpe_cm']:5.1f}  "
                  f"GT phenotype {row['gt_phenotype']['mpjpe_cm']:5.1f}", flush=True)
        rows.append(row)

    summary = {"samples": len(rows)}
    ages = np.array([r["age"] for r in rows])
    groups = {"children": ages < CHILD, "others": ages >= CHILD}
    if args.oracle:
        for g, sel in groups.items():
            sub = [r for r, s in zip(rows, sel, strict=True) if s]
            summary[g] = {"count": len(sub), **{f"{tag} {m}": float(np.mean([r[tag][m] for r in sub])) if sub else None
                                                 for tag in ("fitted", "gt_phenotype")
                                                 for m in ("mpjpe_cm", "pa_mpjpe_cm")}}
        summary["all"] = {f"{tag} {m}": float(np.mean([r[tag][m] for r in rows]))
                          for tag in ("fitted", "gt_phenotype") for m in ("mpjpe_cm", "pa_mpjpe_cm")}
    child, adult = ages < CHILD, ages > ADULT
    if child.sum() > 1 and adult.sum() > 1:
        sep = {}
        for k in rows[0]["cues"]:
            x = np.array([r["cues"][k] for r in rows])
            pooled = np.sqrt(0.5 * (x[child].var() + x[adult].var())) + 1e-12
            sep[k] = round(float((x[child].mean() - x[adult].mean()) / pooled), 3)
        summary["d_prime_children_vs_adults"] = sep
        summary["children"] = {**summary.get("children", {}), "count": int(child.sum())}
        summary["adults_count"] = int(adult.sum())
    print(json.dumps(summary, indent=1))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
