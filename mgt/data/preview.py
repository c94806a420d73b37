"""``mgt preview``: a contact sheet of generated samples (image | mask | normal map | ground-truth mesh)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def sample_panels(sample: dict, faces: np.ndarray, size: int) -> np.ndarray:
    """One row of four panels (size, 4 * size, 3) uint8 for a raw sample."""
    import cv2

    from mgt.render.camera import Camera
    from mgt.render.views import headlight_image

    h, w = sample["image"].shape[:2]
    mask = np.repeat(sample["mask"][..., None] * 255, 3, axis=2).astype(np.uint8)
    normal = sample["normal"].astype(np.float32) / 127.0
    normal_img = np.where(sample["mask"][..., None] > 0, (normal * 0.5 + 0.5) * 255, 0).astype(np.uint8)
    cam = Camera(K=sample["K"], R=sample["R"], t=sample["t"], width=w, height=h)
    mesh_img = headlight_image(sample["gt_vertices"], faces, cam)
    panels = [sample["image"], mask, normal_img, mesh_img]
    return np.concatenate([cv2.resize(p, (size, size), interpolation=cv2.INTER_AREA) for p in panels], axis=1)


def contact_sheet(root: str | Path, split: str, out: str | Path, count: int = 16, columns: int = 2,
                  size: int = 128, start: int = 0) -> Path:
    """Write a PNG grid of ``count`` samples, ``columns`` samples per row, each as four panels."""
    import cv2

    from mgt.body import get_body_model
    from mgt.data.dataset import ShardDataset
    from mgt.io import write_image

    for name, value in (("count", count), ("columns", columns), ("size", size)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"--{name} must be an integer >= 1, got {value!r}")
    ds = ShardDataset(root, split)
    if not 0 <= start < len(ds):
        raise ValueError(f"start: {start} outside the {len(ds)} samples of {split}")
    count = min(count, len(ds) - start)
    faces = get_body_model(ds.body_model).faces
    rows = [sample_panels(ds.raw(start + k), faces, size) for k in range(count)]
    blank = np.zeros_like(rows[0])
    while len(rows) % columns:
        rows.append(blank)
    grid = np.concatenate([np.concatenate(rows[r:r + columns], axis=1) for r in range(0, len(rows), columns)], axis=0)
    return write_image(out, grid, params=(cv2.IMWRITE_PNG_COMPRESSION, 9))
