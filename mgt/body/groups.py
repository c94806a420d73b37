"""Named vertex groups of a body model's template (which vertices keep their shape in the image stages)."""

from __future__ import annotations

import numpy as np

from mesh_ops.normals import vertex_normals


def vertex_groups(body_model, groups=("face", "hand")) -> np.ndarray:
    """(n,) bool: the template vertices of the named groups.

    Groups: ``face`` (head-region vertices whose rest-pose normal points forward, i.e. towards -Y for Anny, by
    more than 0.3) and any region name of ``body_model.regions()`` (e.g. ``hand``, ``head``, ``foot``).
    """
    regions = body_model.regions()
    out = np.zeros(body_model.n_vertices, dtype=bool)
    for g in groups:
        if g == "face":
            nrm = vertex_normals(body_model.template_vertices, body_model.faces)
            out |= regions["head"] & (nrm[:, 1] < -0.3)
        elif g in regions:
            out |= regions[g]
        else:
            raise ValueError(f"exclude: unknown vertex group {g!r} (face or one of {sorted(regions)})")
    return out
