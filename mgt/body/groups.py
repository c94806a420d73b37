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


# Limb segments for the fit's articulation stage: name -> (parent segment or None = the torso, bone-name stems).
# A bone belongs to the first segment one of whose stems starts its label (side suffix ".L" / ".R" kept apart).
LIMB_SEGMENTS = (
    ("upperarm", None, ("upperarm",)),
    ("forearm", "upperarm", ("lowerarm", "wrist", "finger", "metacarpal")),
    ("thigh", None, ("upperleg",)),
    ("shin", "thigh", ("lowerleg", "foot", "toe")),
)


def limb_segments(body_model) -> tuple[list[str], np.ndarray, list[int]]:
    """Per-vertex weights of the limb segments (upper arms, forearms + hands, thighs, shins + feet, each side).

    From the skinning weights: a segment's weight at a vertex is the sum of its bones' weights; column 0 is the
    torso (every other bone: pelvis, spine, clavicles, neck, head).

    Returns:
        (names ["torso", "upperarm.L", ...], weights (n, S + 1) rows summing to 1, parents (S + 1,): the
        column of each segment's parent, -1 for the torso; parents come before their children). Only the torso
        when the body model's bones match no stem.
    """
    labels = list(body_model.bone_labels)
    w = np.asarray(body_model.skinning_weights(), dtype=np.float64)
    names, parents, cols = ["torso"], [-1], [np.zeros(len(labels), bool)]
    for side in (".L", ".R"):
        for seg, parent, stems in LIMB_SEGMENTS:
            member = np.array([b.endswith(side) and b.startswith(stems) for b in labels])
            if member.any():
                names.append(seg + side)
                parents.append(names.index(parent + side) if parent is not None and parent + side in names else 0)
                cols.append(member)
    used = np.any(cols[1:], axis=0) if len(cols) > 1 else np.zeros(len(labels), bool)
    cols[0] = ~used
    weights = np.stack([w[:, c].sum(1) for c in cols], axis=1)
    return names, weights / weights.sum(1, keepdims=True), parents
