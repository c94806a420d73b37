"""``mgt evaluate``: the field's metrics on a data split, for trained models and baselines in one table.

Predictors:
    body estimate       the network's input body (no network)
    <name>              a checkpoint (``--model name=path.pt``), e.g. two blocks, one block, w/o DR
    <name> (GT body)    the same checkpoint fed the ground-truth body instead of the estimate (upper bound)

For each predictor and sample: P2S and Chamfer (cm), the 4-view normal error and the face-normal error (every
face against its GT counterpart: roughness the renders may miss), without and with rigid ICP
alignment (``mgt.evaluation.metrics.evaluate_mesh``). Outputs ``results.json`` (per sample and summary),
``results.md`` (mean +- std table) and optional error heat maps (per-vertex distance to the GT surface after ICP).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from mgt.checkpoints import model_from_checkpoint
from mgt.config import apply_overrides, from_dict, to_dict
from mgt.io import atomic_write, write_image

# s2p: prediction -> GT (p2s: GT -> prediction); face_deg: mean angle between corresponding face normals
METRICS = ("p2s_cm", "s2p_cm", "chamfer_cm", "normal_deg", "face_deg")
GT_BODY = "GT body (unclothed)"  # the ground-truth body itself as a predictor: what clothing adds


def _predict(model, batch: dict, body_dr: torch.Tensor, body_vertices: torch.Tensor) -> np.ndarray:
    """Final-block vertices (B, n, 3) for the given input body (its DR and vertices, for the centroid)."""
    from mgt.model import model_inputs

    inputs = model_inputs(batch)
    inputs["body_dr"] = body_dr.float()
    inputs["centroid"] = body_vertices.double().mean(1).float()
    with torch.no_grad():
        out = model(**inputs)
    return out["vertices"][-1].double().numpy()


def degrade_from_settings(items: list[str], name: str = "degrade"):
    """The ``Augment`` that ``evaluate(degrade=...)`` takes, from ``KEY=VALUE`` settings of its fields.

    Args:
        items: e.g. ``["blur=1.2", "jpeg=50"]``; keys are ``mgt.data.dataset.Augment`` field names, values are
            parsed as ``mgt.config`` overrides; fields not named keep ``Augment()``'s defaults.
        name: how error messages name the settings (``mgt evaluate`` passes ``"--degrade"``).
    Returns:
        a validated ``mgt.data.dataset.Augment``.
    Raises:
        ValueError: an unknown key or a bad value, as ``"{name} {' '.join(items)}: {reason}"``.
    """
    from mgt.data.dataset import Augment

    try:
        return from_dict(Augment, apply_overrides(to_dict(Augment()), items))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{name} {' '.join(items)}: {exc}") from None


def evaluate(data: str | Path, split: str, models: dict[str, str], count: int | None = None,
             gt_body_upper_bound: bool = True, heatmaps: tuple[int, ...] = (), out_dir: str | Path | None = None,
             progress: bool = True, batch_size: int = 4, start: int = 0, degrade=None,
             degrade_seed: int = 0) -> dict:
    """Evaluate predictors on ``count`` samples of a split from index ``start`` (default: all from the first);
    returns the results dict. Disjoint ``start`` ranges in several processes split the work.

    ``degrade``: an optional ``mgt.data.dataset.Augment`` applied to every input (image and mask) before the
    predictors see it, seeded per sample by ``(degrade_seed, index)``: the same degraded inputs in every run and
    for every predictor, e.g. photo-like blur / noise / JPEG and a mask that is not the render's exact outline.
    The ground truth is never changed (a crop only changes the camera, not the geometry)."""
    from tqdm import tqdm

    from mesh_ops import encode
    from mgt.body import get_body_model
    from mgt.data.registered import RegisteredDataset, open_split
    from mgt.evaluation.metrics import evaluate_mesh, icp_align, per_vertex_error, render_heatmap

    if count is not None and (isinstance(count, bool) or not isinstance(count, int) or count < 1):
        raise ValueError(f"count: expected an integer >= 1, got {count!r}")
    if isinstance(start, bool) or not isinstance(start, int) or start < 0:
        raise ValueError(f"start: expected an integer >= 0, got {start!r}")
    loaded = {name: model_from_checkpoint(path) for name, path in models.items()}  # bad files fail before any work
    ds = open_split(data, split, augment=degrade, seed=degrade_seed)
    if isinstance(ds, RegisteredDataset):  # users' own data: no ground-truth body to give an upper bound with
        gt_body_upper_bound = False
    body = get_body_model(ds.body_model)
    faces = body.faces
    if start >= len(ds):
        raise ValueError(f"start {start}: the split {split!r} has {len(ds)} samples")
    stop = len(ds) if count is None else min(start + count, len(ds))
    n = stop - start
    bad = [i for i in heatmaps if not start <= i < stop]
    if bad:
        raise ValueError(f"heatmaps: sample indices {bad} outside the evaluated samples [{start}, {stop})")
    names = (["body estimate"] + list(loaded) + ([GT_BODY] if gt_body_upper_bound else [])
             + [f"{k} (GT body)" for k in loaded if gt_body_upper_bound])
    garments = []
    per_sample: dict[str, list[dict]] = {k: [] for k in names}
    heat = {}
    for first in tqdm(range(start, stop, batch_size), desc=f"evaluate {split}", disable=not progress, unit="batch"):
        idx = list(range(first, min(stop, first + batch_size)))
        batch = torch.utils.data.default_collate([ds[i] for i in idx])
        preds = {"body estimate": batch["est_body_vertices"].double().numpy()}
        garments += [list(ds.raw(i)["meta"].get("outfit", {}).get("garments", [])) for i in idx]
        if gt_body_upper_bound:
            preds[GT_BODY] = batch["gt_body_vertices"].double().numpy()
        if gt_body_upper_bound and loaded:
            gt_body = batch["gt_body_vertices"]
            dr_gt_body = torch.from_numpy(encode(body.template_vertices, faces, gt_body.double().numpy()))
        for name, model in loaded.items():
            preds[name] = _predict(model, batch, batch["dr_est"], batch["est_body_vertices"])
            if gt_body_upper_bound:
                preds[f"{name} (GT body)"] = _predict(model, batch, dr_gt_body, gt_body)
        gt = batch["gt_vertices"].double().numpy()
        for k, i in enumerate(idx):
            for name in names:
                raw = evaluate_mesh(preds[name][k], gt[k], faces, align=False)
                icp = evaluate_mesh(preds[name][k], gt[k], faces, align=True)
                per_sample[name].append({"index": i, **{m: raw[m] for m in METRICS},
                                         **{f"{m}_icp": icp[m] for m in METRICS}})
            if i in heatmaps and out_dir is not None:
                for name in names:  # errors of the shape after ICP, not of the estimate's depth
                    aligned, _, _ = icp_align(preds[name][k], gt[k], faces, init="centroid")
                    err = per_vertex_error(aligned, gt[k], faces)
                    heat[(i, name)] = render_heatmap(aligned, faces, err, vmax=0.05)
    summary = {}
    for name in names:
        rows = per_sample[name]
        summary[name] = {
            key: {"mean": float(np.mean([r[key] for r in rows])), "std": float(np.std([r[key] for r in rows]))}
            for key in rows[0] if key != "index"
        }
    per_garment = {}
    for g in sorted({g for gs in garments for g in gs}):
        sel = [k for k, gs in enumerate(garments) if g in gs]
        per_garment[g] = {"count": len(sel), **{
            name: {key: float(np.mean([per_sample[name][k][key] for k in sel])) for key in summary[name]}
            for name in names}}
    for name in names:
        for row, gs in zip(per_sample[name], garments, strict=True):
            row["garments"] = gs
    results = {"data": str(data), "split": split, "start": start, "count": n, "models": models,
               **({"degrade": to_dict(degrade), "degrade_seed": degrade_seed} if degrade is not None else {}),
               "summary": summary,
               "per_garment": per_garment, "per_sample": per_sample}
    if out_dir is not None:
        write_outputs(results, heat, Path(out_dir))
    return results


def markdown_table(results: dict) -> str:
    """Mean +- std per predictor, without and with ICP alignment; then per garment (means after ICP)."""
    labels = ("P2S cm", "pred->GT cm", "Chamfer cm", "normal deg", "face-normal deg")
    head = ["predictor"] + [f"{m} {a}" for a in ("", "(ICP)") for m in labels]
    lines = ["| " + " | ".join(h.strip() for h in head) + " |", "|" + " --- |" * len(head)]
    for name, s in results["summary"].items():
        cells = [name]
        for suffix in ("", "_icp"):
            for m in METRICS:
                v = s[m + suffix]
                cells.append(f"{v['mean']:.3f} +- {v['std']:.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines) + f"\n\n{results['count']} samples of split `{results['split']}` in `{results['data']}`.\n"
    per_garment = results.get("per_garment") or {}
    if per_garment:
        names = list(results["summary"])
        lines = ["", "Per garment, after ICP (P2S / pred->GT / normal deg):", "",
                 "| garment | samples | " + " | ".join(names) + " |", "|" + " --- |" * (len(names) + 2)]
        for g, row in per_garment.items():
            cells = [f"{row[n]['p2s_cm_icp']:.3f} / {row[n]['s2p_cm_icp']:.3f} / {row[n]['normal_deg_icp']:.2f}"
                     for n in names]
            lines.append(f"| {g} | {row['count']} | " + " | ".join(cells) + " |")
        text += "\n".join(lines) + "\n"
    return text


def write_outputs(results: dict, heat: dict, out_dir: Path) -> None:

    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write(out_dir / "results.json", lambda tmp: Path(tmp).write_text(json.dumps(results, indent=1)))
    atomic_write(out_dir / "results.md", lambda tmp: Path(tmp).write_text(markdown_table(results)))
    for (i, name), img in heat.items():
        safe = "".join(c if c.isalnum() else "_" for c in name).strip("_")
        path = out_dir / "heatmaps" / f"sample{i:04d}_{safe}.png"
        write_image(path, img)
