"""Per-vertex surface labels shared by the garment model, the renderer's materials and the data files."""

from __future__ import annotations

# Label of the outermost layer at each template vertex (stored as int8 per vertex).
SURFACE_LABELS = {
    "skin": 0,
    "hair": 1,
    "top": 2,
    "jacket": 3,
    "trousers": 4,
    "shorts": 5,
    "skirt": 6,
    "dress": 7,
    "shoes": 8,
}
LABEL_NAMES = {v: k for k, v in SURFACE_LABELS.items()}
