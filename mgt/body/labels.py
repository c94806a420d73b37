"""Per-vertex surface labels shared by the garment model, the renderer's materials and the data files."""

from __future__ import annotations

import numpy as np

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


def phenotype_vector(settings, labels, base=None):
    """(P,) float64 phenotype from what is known of a person, or None when nothing is.

    Args:
        settings: None; (name, value) pairs or a {name: value} mapping (values in [0, 1]) applied on ``base``
            (default 0.5 everywhere); or a full (P,) vector, returned as float64.
        labels: the body model's ``phenotype_labels`` (P names); base: (P,) values the settings start from.
    Raises:
        ValueError: an unknown name, a name given twice, or a vector of another length.
    """
    if settings is None or (not isinstance(settings, np.ndarray) and len(settings) == 0):
        return None
    if isinstance(settings, np.ndarray) or (settings and not isinstance(settings, dict)
                                            and all(not isinstance(x, (tuple, list)) for x in settings)):
        vec = np.asarray(settings, dtype=np.float64).reshape(-1)
        if vec.shape != (len(labels),):
            raise ValueError(f"phenotype: expected {len(labels)} values ({', '.join(labels)}), got {vec.size}")
        return vec
    pairs = settings.items() if isinstance(settings, dict) else settings
    ph = np.full(len(labels), 0.5) if base is None else np.array(base, dtype=np.float64).reshape(len(labels))
    seen = set()
    for name, value in pairs:
        if name not in labels:
            raise ValueError(f"phenotype {name}: not a phenotype of this body model ({', '.join(labels)})")
        if name in seen:
            raise ValueError(f"phenotype {name}: given twice")
        seen.add(name)
        ph[list(labels).index(name)] = value
    return ph
