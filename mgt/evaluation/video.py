"""Video metrics on clips with ground truth (``mgt generate --clips``): accuracy per frame, jitter, shape drift.

Every prediction shares the template topology with the GT, so trajectories are compared vertex by vertex. For a
clip of F frames, prediction ``P`` and ground truth ``G`` (F, n, 3) in metres:

* accuracy per frame: P2S and Chamfer (cm, ``mgt.evaluation.metrics``) of the raw prediction and after rigid ICP
  onto the GT (``icp_align``, centroid start); V2V (mm, mean distance of corresponding vertices); silhouette IoU of
  the prediction rasterised with the frame's camera against the GT mask;
* acceleration error (mm / frame^2): ``mean |a(P) - a(G)|`` over the interior frames and the vertices (``accel_mm``)
  or the COCO-17 joints (``accel_joints_mm``), ``a_t = x_{t+1} - 2 x_t + x_{t-1}``; the joints are the body model's
  keypoint regressor applied to both clothed meshes (the same regressor on both sides);
* jitter (mm / frame^2): the prediction's own mean acceleration magnitude ``mean |a(P)|`` against the GT's
  ``mean |a(G)|`` (``jitter_mm``, ``gt_jitter_mm``; ``jitter_excess_mm`` their difference, 0 for a prediction as
  smooth as the truth);
* shape drift (mm): the spread over the frames (standard deviation, ``height_spread_mm``; ``height_range_mm``: max -
  min) of the person's height as the rigid parts of the body tell it: the RMS radius ``s_t`` of the vertices of the
  rigid cores (``rigid_parts``: per bone, the template vertices it skins with weight > 0.97: head, pelvis, thighs,
  shins, feet, ...; each core centred on its own mean) is unchanged by any pose, so ``h_t = H s_t / mean(s_gt)`` with
  ``H`` the GT body's rest height (its phenotype, unclothed) is a height in mm that moves only when the predicted
  shape (or scale) does. The GT's own spread (``gt_height_spread_mm``, ~0.02 mm: skinning blends) is the floor;
* a heat map over time (``heatmap_png``): frames x body regions of the per-vertex V2V error and the acceleration
  error.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mgt.evaluation.metrics import icp_align, surface_distances

SUMMARY = ("accel_mm", "accel_joints_mm", "jitter_mm", "gt_jitter_mm", "jitter_excess_mm", "v2v_mm", "p2s_cm",
           "chamfer_cm", "p2s_icp_cm", "chamfer_icp_cm", "iou", "height_spread_mm", "height_range_mm",
           "gt_height_spread_mm", "chain_spread_mm", "gt_chain_spread_mm")


def _trajectory(x, name: str, shape: tuple | None = None) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise ValueError(f"{name}: expected a (frames, points, 3) array, got shape {a.shape}")
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name}: shape {a.shape} does not match the ground truth's {shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return a


def acceleration(x) -> np.ndarray:
    """Second differences ``x[t+1] - 2 x[t] + x[t-1]``: (F, k, 3) -> (F - 2, k, 3)."""
    x = _trajectory(x, "x")
    return x[2:] - 2.0 * x[1:-1] + x[:-2]


def acceleration_error(pred, gt) -> np.ndarray:
    """Per-frame acceleration error ``mean_k |a(pred) - a(gt)|`` over the points: (F, k, 3) twice -> (F - 2,), in the
    input units per frame^2 (needs F >= 3)."""
    gt = _trajectory(gt, "gt")
    pred = _trajectory(pred, "pred", gt.shape)
    if len(gt) < 3:
        raise ValueError(f"acceleration needs >= 3 frames, got {len(gt)}")
    return np.linalg.norm(acceleration(pred) - acceleration(gt), axis=-1).mean(axis=1)


def jitter(x) -> np.ndarray:
    """Per-frame mean acceleration magnitude ``mean_k |a(x)|``: (F, k, 3) -> (F - 2,)."""
    return np.linalg.norm(acceleration(x), axis=-1).mean(axis=1)


def rigid_parts(body, threshold: float = 0.97, min_vertices: int = 30) -> list[np.ndarray]:
    """Vertex indices of the rigid cores of ``body``'s parts (``mgt.inference.temporal.rigid_cores`` of its skinning
    weights: the parts the video pipeline's one-size step measures too)."""
    from mgt.inference.temporal import rigid_cores

    return rigid_cores(body.skinning_weights(), threshold, min_vertices)


def part_size(vertices, parts: list[np.ndarray]) -> np.ndarray:
    """Pose-independent size per frame (``mgt.inference.temporal.part_size`` of each frame): the RMS distance of the
    ``parts``' vertices to their own part's centroid. (F, n, 3) -> (F,), in the input units."""
    from mgt.inference.temporal import part_size as frame_size

    v = _trajectory(vertices, "vertices")
    return np.array([frame_size(f, parts) for f in v])


def rest_height(body, phenotype) -> float:
    """Rest-pose height (metres, extent along the model's up axis Z) of the unclothed body of ``phenotype`` (P,)."""
    import torch

    p = body.default_params(1)
    p.phenotype = torch.as_tensor(np.asarray(phenotype, np.float64).reshape(1, -1))
    with torch.no_grad():
        return float(np.ptp(body.pose(p)[0, :, 2].numpy()))


def stature_chain(joints) -> np.ndarray:
    """Stature proxy per frame from COCO-17 keypoints (F, 17, 3) -> (F,): the chain nose -> mid-shoulder -> mid-hip
    -> knee -> ankle (the legs averaged)."""
    j = _trajectory(joints, "joints")
    if j.shape[1] != 17:
        raise ValueError(f"joints: expected COCO-17 keypoints (F, 17, 3), got {j.shape}")
    sh, hip = j[:, [5, 6]].mean(1), j[:, [11, 12]].mean(1)
    d = np.linalg.norm
    legs = np.mean([d(j[:, h] - j[:, k], axis=-1) + d(j[:, k] - j[:, a], axis=-1)
                    for h, k, a in ((11, 13, 15), (12, 14, 16))], axis=0)
    return d(j[:, 0] - sh, axis=-1) + d(sh - hip, axis=-1) + legs


def silhouette_iou(vertices, faces, camera, mask) -> float:
    """IoU of the mesh rasterised through ``camera`` with a boolean ``mask`` (H, W) (1.0 when both are empty)."""
    from mgt.render.raster import face_ids

    pred = face_ids(vertices, faces, camera) >= 0
    mask = np.asarray(mask, dtype=bool)
    if pred.shape != mask.shape:
        raise ValueError(f"mask: shape {mask.shape} does not match the camera's image {pred.shape}")
    union = np.logical_or(pred, mask).sum()
    return 1.0 if union == 0 else float(np.logical_and(pred, mask).sum() / union)


def read_prediction(path: str | Path, frames: int, n: int) -> np.ndarray:
    """``vertices`` (frames, n, 3) of a ``vertices.npz`` as ``mgt video`` writes it; ValueError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such prediction (run `mgt video ... --out {path.parent}`)")
    try:
        with np.load(path) as data:
            v = np.asarray(data["vertices"], dtype=np.float64)
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"{path}: not a vertices.npz with a 'vertices' array ({exc})") from None
    if v.shape != (frames, n, 3):
        raise ValueError(f"{path}: vertices have shape {v.shape}, expected ({frames}, {n}, 3) (the clip's frames and "
                         "the template's vertices)")
    if not np.isfinite(v).all():
        raise ValueError(f"{path}: vertices contain NaN or inf")
    return v


def _region_index(body) -> tuple[list[str], list[np.ndarray]]:
    """Unsided body regions (name, vertex indices), for the heat maps."""
    regions = body.regions()
    names = [k for k in regions if "." not in k and regions[k].any()]
    return names, [np.flatnonzero(regions[k]) for k in names]


def evaluate_clip(clip: str | Path, pred, *, body=None, samples: int = 3000, icp: bool = True, stride: int = 1,
                  seed: int = 0, iou: bool = True) -> dict:
    """All video metrics of one prediction on one clip.

    Args:
        clip: a clip folder (``mgt.data.clips``); pred: (F, n, 3) vertices or a ``vertices.npz`` path.
        samples: surface samples per frame for P2S / Chamfer (and the ICP); icp: also the ICP-aligned figures.
        stride: the surface metrics (P2S, Chamfer, ICP, IoU) on every ``stride``-th frame only (the trajectory
            metrics always use every frame).
    Returns:
        dict: the ``SUMMARY`` figures (means over the clip; ``p2s_icp_cm`` etc. None without ``icp``) and
        ``per_frame``: lists ``accel_mm`` (F - 2, frame t+1's), ``v2v_mm`` (F), ``height_mm`` (F), ``gt_height_mm``,
        ``p2s_cm`` / ``chamfer_cm`` / ``p2s_icp_cm`` / ``chamfer_icp_cm`` / ``iou`` at ``frames_measured``.
    """
    from mgt.body import get_body_model
    from mgt.data.clips import load_clip
    from mgt.io import read_mask
    from mgt.render.camera import Camera

    c = load_clip(clip)
    body = get_body_model("anny") if body is None else body
    gt = c["gt_vertices"].astype(np.float64)
    f, n = gt.shape[:2]
    if n != body.n_vertices:
        raise ValueError(f"{clip}: {n} vertices per frame, the body model has {body.n_vertices}")
    p = read_prediction(pred, f, n) if isinstance(pred, (str, Path)) else _trajectory(pred, "pred", gt.shape)
    if isinstance(stride, bool) or int(stride) < 1:
        raise ValueError(f"stride: expected >= 1, got {stride}")
    faces = np.asarray(body.faces)
    reg = body.keypoint_regressor()
    jp, jg = np.einsum("kn,fnc->fkc", reg, p), np.einsum("kn,fnc->fkc", reg, gt)
    acc = 1000.0 * acceleration_error(p, gt)
    parts = rigid_parts(body)
    s_gt = part_size(gt, parts)
    scale = 1000.0 * rest_height(body, c["gt_phenotype"]) / s_gt.mean()
    h, hg = scale * part_size(p, parts), scale * s_gt
    v2v = 1000.0 * np.linalg.norm(p - gt, axis=-1).mean(1)
    per = {"accel_mm": acc.tolist(), "v2v_mm": v2v.tolist(), "height_mm": h.tolist(), "gt_height_mm": hg.tolist()}
    measured = list(range(0, f, int(stride)))
    surf = {k: [] for k in ("p2s_cm", "chamfer_cm", "p2s_icp_cm", "chamfer_icp_cm", "iou")}
    meta = c["meta"]
    for k in measured:
        g2p, p2g = surface_distances(p[k], gt[k], faces, count=samples, seed=seed + k)
        surf["p2s_cm"].append(100.0 * g2p)
        surf["chamfer_cm"].append(50.0 * (g2p + p2g))
        if icp:
            aligned, _, _ = icp_align(p[k], gt[k], faces, count=min(samples, 2000), seed=seed + k, init="centroid")
            g2p, p2g = surface_distances(aligned, gt[k], faces, count=samples, seed=seed + k)
            surf["p2s_icp_cm"].append(100.0 * g2p)
            surf["chamfer_icp_cm"].append(50.0 * (g2p + p2g))
        if iou:
            cam = Camera(K=c["K"][k], R=c["R"][k], t=c["t"][k], width=meta["width"], height=meta["height"])
            mask = read_mask(Path(clip) / "masks" / f"{k:06d}.png", (meta["height"], meta["width"]),
                             name=f"{clip}: mask {k}")
            surf["iou"].append(silhouette_iou(p[k], faces, cam, mask))
    per.update({k: v for k, v in surf.items() if v})
    per["frames_measured"] = measured

    def mean(v):
        return float(np.mean(v)) if len(v) else None

    jit = 1000.0 * jitter(p).mean()
    gjit = 1000.0 * jitter(gt).mean()
    out = {"clip": Path(clip).name, "frames": f, "motion": meta.get("motion"), "camera": meta.get("camera"),
           "accel_mm": float(acc.mean()), "accel_joints_mm": float(1000.0 * acceleration_error(jp, jg).mean()),
           "jitter_mm": float(jit), "gt_jitter_mm": float(gjit), "jitter_excess_mm": float(jit - gjit),
           "v2v_mm": float(v2v.mean()), "height_spread_mm": float(np.std(h)), "height_range_mm": float(np.ptp(h)),
           "gt_height_spread_mm": float(np.std(hg)), "chain_spread_mm": float(1000.0 * np.std(stature_chain(jp))),
           "gt_chain_spread_mm": float(1000.0 * np.std(stature_chain(jg))), **{k: mean(v) for k, v in surf.items()},
           "per_frame": per}
    return out


def method_folders(pred_root: str | Path) -> list[str]:
    """The method folders under ``pred_root`` (those holding ``clip_*/vertices.npz``)."""
    root = Path(pred_root)
    return sorted(p.name for p in root.iterdir() if p.is_dir() and any(p.glob("clip_*/vertices.npz")))


EVAL_VERSION = 2


def _cached_clip(clip: Path, pred: Path, body, cache: bool, **options) -> dict:
    """``evaluate_clip`` of ``pred``, kept beside it in ``video_eval.json`` (reused while the prediction file, the
    clip's ``gt.npz`` and the options are the same)."""
    from mgt.io import atomic_write

    st, gst = pred.stat(), (clip / "gt.npz").stat()
    key = {"version": EVAL_VERSION, "pred": [st.st_size, st.st_mtime_ns], "gt": [gst.st_size, gst.st_mtime_ns],
           **options}
    path = pred.with_name("video_eval.json")
    if cache and path.is_file():
        try:
            old = json.loads(path.read_text())
            if old.get("key") == key:
                return old["result"]
        except (ValueError, KeyError):
            pass
    res = evaluate_clip(clip, pred, body=body, **options)
    if cache:
        text = json.dumps({"key": key, "result": res})
        atomic_write(path, lambda tmp: Path(tmp).write_text(text))
    return res


def evaluate_methods(clips_dir: str | Path, pred_root: str | Path, methods=None, *, limit: int | None = None,
                     samples: int = 3000, icp: bool = True, stride: int = 1, progress: bool = True,
                     cache: bool = True) -> dict:
    """``evaluate_clip`` for every method and clip: ``pred_root/<method>/<clip>/vertices.npz`` (or, when
    ``pred_root`` itself holds ``clip_*/`` folders, one method named after it). With ``cache`` each clip's result is
    kept beside its prediction (``video_eval.json``) and reused while nothing changed.

    Only the clips every named method has finished are used (so the means compare like with like); the result says
    which. Returns {"clips": [names], "missing": {method: [names]}, "methods": {method: {"mean": {...}, "clips":
    [per-clip results]}}}.
    """
    from tqdm import tqdm

    from mgt.body import get_body_model
    from mgt.data.clips import list_clips

    clips_dir, pred_root = Path(clips_dir), Path(pred_root)
    clips = list_clips(clips_dir)
    if not clips:
        raise ValueError(f"{clips_dir}: no clips (make them with `mgt generate ROOT --clips --split SPLIT`)")
    if not pred_root.is_dir():
        raise FileNotFoundError(f"{pred_root}: no such prediction folder")
    direct = any(pred_root.glob("clip_*/vertices.npz"))
    if methods is None or not list(methods):
        methods = [pred_root.name] if direct else method_folders(pred_root)
    methods = list(methods)
    if not methods:
        raise ValueError(f"{pred_root}: no predictions (expected <method>/clip_NNNNN/vertices.npz)")

    def folder(m):
        return pred_root if direct and m == pred_root.name else pred_root / m

    if limit:
        clips = clips[: int(limit)]
    missing = {m: [c.name for c in clips if not (folder(m) / c.name / "vertices.npz").is_file()] for m in methods}
    common = [c for c in clips if all(c.name not in missing[m] for m in methods)]
    if not common:
        raise ValueError(f"{pred_root}: no clip of {clips_dir} has predictions of every method {methods}")
    body = get_body_model("anny")
    res = {"clips": [c.name for c in common], "missing": {m: v for m, v in missing.items() if v}, "methods": {}}
    bar = tqdm(total=len(common) * len(methods), unit="clip", desc="video eval", disable=not progress)
    for m in methods:
        rows = []
        for c in common:
            rows.append(_cached_clip(c, folder(m) / c.name / "vertices.npz", body, cache, samples=int(samples),
                                     icp=bool(icp), stride=int(stride)))
            bar.update(1)
        mean = {k: (float(np.mean([r[k] for r in rows])) if all(r[k] is not None for r in rows) else None)
                for k in SUMMARY}
        res["methods"][m] = {"mean": mean, "clips": rows}
    bar.close()
    return res


def _fmt(v, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


ACCEPTANCE = (
    # (label, method, metric, reference method, reference metric, bound factor)
    ("acceleration error, photo-only <= 0.3x per-frame", "photo", "accel_mm", "perframe", "accel_mm", 0.3),
    ("accuracy after ICP (Chamfer), photo-only <= 1.05x per-frame", "photo", "chamfer_icp_cm", "perframe",
     "chamfer_icp_cm", 1.05),
    ("acceleration error, --bodies <= 0.5x the input bodies'", "bodies", "accel_mm", "input", "accel_mm", 0.5),
    ("acceleration error, --bodies (no fit) <= 0.5x the input bodies'", "bodies_nofit", "accel_mm", "input",
     "accel_mm", 0.5),
    ("acceleration error, --bodies (no fit; derived) <= 0.5x the input bodies'", "perframe_temporal", "accel_mm",
     "input", "accel_mm", 0.5),
    ("accuracy after ICP (Chamfer), --bodies (no fit; derived) <= 1.05x per-frame", "perframe_temporal",
     "chamfer_icp_cm", "perframe", "chamfer_icp_cm", 1.05),
)


def acceptance_table(res: dict) -> str:
    """Markdown: one row per method (means over the common clips), then the acceptance lines of issue 36 that the
    evaluated methods allow (ratio and pass / miss)."""
    cols = [("accel_mm", "accel mm/f²"), ("accel_joints_mm", "accel joints"), ("jitter_mm", "jitter"),
            ("v2v_mm", "V2V mm"), ("p2s_cm", "P2S cm"), ("chamfer_cm", "Chamfer cm"), ("p2s_icp_cm", "P2S ICP"),
            ("chamfer_icp_cm", "Chamfer ICP"), ("iou", "IoU"), ("height_spread_mm", "height spread mm"),
            ("chain_spread_mm", "chain spread mm")]
    n = len(res["clips"])
    lines = [f"{n} clips; GT jitter {_fmt(_first(res, 'gt_jitter_mm'))} mm/f², GT height spread "
             f"{_fmt(_first(res, 'gt_height_spread_mm'))} mm, GT chain spread "
             f"{_fmt(_first(res, 'gt_chain_spread_mm'))} mm (the metrics' floors)", "",
             "| method | " + " | ".join(c[1] for c in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for m, r in res["methods"].items():
        lines.append(f"| {m} | " + " | ".join(_fmt(r["mean"][k], 3 if k == "iou" else 2) for k, _ in cols) + " |")
    checks = []
    for label, m, k, ref, rk, factor in ACCEPTANCE:
        if m in res["methods"] and ref in res["methods"]:
            a, b = res["methods"][m]["mean"][k], res["methods"][ref]["mean"][rk]
            if a is not None and b:
                ratio = a / b
                checks.append(f"- {label}: {a:.3f} / {b:.3f} = {ratio:.2f}x -> "
                              + ("pass" if ratio <= factor else f"MISSED by {ratio / factor:.2f}x"))
    for m, r in res["methods"].items():
        v = r["mean"]["height_spread_mm"]
        if m in ("photo", "bodies", "bodies_nofit", "perframe_temporal") and v is not None:
            checks.append(f"- shape drift ({m}): height spread {v:.2f} mm <= 5 mm -> "
                          + ("pass" if v <= 5.0 else f"MISSED by {v - 5.0:.2f} mm"))
    if checks:
        lines += ["", "Acceptance (issue 36):", *checks]
    return "\n".join(lines)


def _first(res: dict, key: str):
    for r in res["methods"].values():
        return r["mean"][key]
    return None


def heatmap_png(clip: str | Path, pred, out: str | Path, vmax_mm: float = 60.0, accel_vmax_mm: float = 20.0,
                body=None) -> Path:
    """A PNG of two panels, frames along x and body regions along y: the mean V2V error (mm, 0 .. ``vmax_mm``) and
    the acceleration error (mm / frame^2, 0 .. ``accel_vmax_mm``) of each region in each frame."""
    import cv2

    from mgt.body import get_body_model
    from mgt.data.clips import load_clip
    from mgt.io import write_image

    body = get_body_model("anny") if body is None else body
    c = load_clip(clip)
    gt = c["gt_vertices"].astype(np.float64)
    p = read_prediction(pred, *gt.shape[:2]) if isinstance(pred, (str, Path)) else _trajectory(pred, "pred",
                                                                                                 gt.shape)
    names, idx = _region_index(body)
    err = 1000.0 * np.linalg.norm(p - gt, axis=-1)  # (F, n)
    acc = 1000.0 * np.linalg.norm(acceleration(p) - acceleration(gt), axis=-1)  # (F - 2, n)
    acc = np.concatenate([acc[:1] * np.nan, acc, acc[:1] * np.nan])  # frame-aligned, ends blank
    panels = []
    cell_w, cell_h, label_w = max(4, 600 // len(gt)), 16, 110
    for title, data, vmax in (("V2V error (mm)", err, vmax_mm), ("acceleration error (mm/frame^2)", acc,
                                                                   accel_vmax_mm)):
        grid = np.stack([data[:, i].mean(1) for i in idx])  # (regions, F)
        scaled = np.nan_to_num(np.clip(grid / vmax, 0, 1) * 255, nan=0).astype(np.uint8)
        img = cv2.applyColorMap(cv2.resize(scaled, (cell_w * grid.shape[1], cell_h * grid.shape[0]),
                                           interpolation=cv2.INTER_NEAREST), cv2.COLORMAP_VIRIDIS)
        img[np.repeat(np.repeat(np.isnan(grid), cell_h, 0), cell_w, 1)] = 255
        canvas = np.full((img.shape[0] + 24, img.shape[1] + label_w, 3), 255, np.uint8)
        canvas[24:, label_w:] = img
        cv2.putText(canvas, f"{title}, 0..{vmax:g}; frames ->", (label_w, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1, cv2.LINE_AA)
        for r, name in enumerate(names):
            cv2.putText(canvas, name, (4, 24 + r * cell_h + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1,
                        cv2.LINE_AA)
        panels.append(canvas)
    width = max(x.shape[1] for x in panels)
    sheet = np.concatenate([np.pad(x, ((0, 8), (0, width - x.shape[1]), (0, 0)), constant_values=255)
                            for x in panels])
    return write_image(Path(out), sheet, rgb=False)


_PLOT_COLOURS = ((40, 40, 220), (200, 120, 0), (0, 160, 0), (160, 0, 160), (0, 140, 220), (90, 90, 90))  # BGR


def jitter_plot_png(series: dict, out: str | Path, fps: float | None = None, title: str = "acceleration error",
                    size: tuple = (640, 280), unit: str = "mm/frame^2") -> Path:
    """A line plot (PNG, OpenCV-drawn) of per-frame curves, e.g. ``evaluate_clip(...)["per_frame"]["accel_mm"]`` of
    several methods: ``series`` name -> (T,) values (frame t + 1 for an acceleration curve); x in frames (or seconds
    with ``fps``), y from 0 to the largest value, a legend in the corner."""
    import cv2

    from mgt.io import write_image

    if not series:
        raise ValueError("series: nothing to plot")
    curves = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in series.items()}
    w, h = int(size[0]), int(size[1])
    left, right, top, bottom = 56, 12, 26, 34
    img = np.full((h, w, 3), 255, np.uint8)
    top_v = max(float(np.nanmax(c)) for c in curves.values() if c.size) or 1.0
    top_v *= 1.05
    n = max(len(c) for c in curves.values())
    pw, ph = w - left - right, h - top - bottom

    def xy(i, v):
        return int(left + pw * (i + 1) / max(n + 1, 1)), int(top + ph * (1 - min(v, top_v) / top_v))

    cv2.rectangle(img, (left, top), (left + pw, top + ph), (0, 0, 0), 1)
    for frac in (0.0, 0.5, 1.0):
        y = int(top + ph * (1 - frac))
        cv2.putText(img, f"{frac * top_v:.1f}", (4, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    step = max(1, n // 5)
    digits = 1 if not fps or step / fps >= 0.1 else 2  # ticks closer than 0.1 s apart: two decimals (none equal)
    for i in range(0, n, step):
        x, _ = xy(i, 0)
        label = f"{(i + 1) / fps:.{digits}f}s" if fps else str(i + 1)
        cv2.putText(img, label, (x - 8, top + ph + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"{title} ({unit})", (left, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    labels = [f"{name}: mean {np.nanmean(c):.1f}" for name, c in curves.items()]
    lx = left + pw - 30 - max(cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, 0.38, 1)[0][0] for t in labels)
    for j, c in enumerate(curves.values()):
        colour = _PLOT_COLOURS[j % len(_PLOT_COLOURS)]
        pts = np.array([xy(i, v) for i, v in enumerate(c) if np.isfinite(v)], np.int32)
        if len(pts) > 1:
            cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        ly = top + 14 + 16 * j
        cv2.line(img, (lx, ly - 4), (lx + 20, ly - 4), colour, 2)
        cv2.putText(img, labels[j], (lx + 24, ly), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    return write_image(Path(out), img, rgb=False)


def write_results(res: dict, out_dir: str | Path) -> tuple[Path, Path]:
    """``video_results.json`` and ``video_results.md`` (``acceptance_table``) in ``out_dir``, atomically."""
    from mgt.io import atomic_write

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(res, indent=2)
    a = atomic_write(out / "video_results.json", lambda tmp: Path(tmp).write_text(text))
    table = acceptance_table(res) + "\n"
    b = atomic_write(out / "video_results.md", lambda tmp: Path(tmp).write_text(table))
    return a, b


__all__ = ["SUMMARY", "acceleration", "acceleration_error", "acceptance_table", "evaluate_clip", "evaluate_methods",
           "heatmap_png", "jitter", "jitter_plot_png", "method_folders", "part_size", "read_prediction", "rest_height",
           "rigid_parts", "silhouette_iou", "stature_chain", "write_results"]
