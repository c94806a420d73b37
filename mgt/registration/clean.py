"""Clean a scan before registration: read it, keep the person, bring it to metres with Z up.

``load_scan(path)`` reads OBJ / PLY / GLB (and whatever else trimesh reads) into one triangle mesh;
``clean_scan(mesh, units=None, up=None)`` keeps the largest connected part (and the parts near it), warns about
several people, non-manifold edges, holes and tiny pieces, detects the length unit from the height (m, cm, mm) and
the up axis from the principal axes, and checks the result against plausible human sizes. Its result, a
``CleanScan``, holds the cleaned mesh in the registration frame (metres, +Z up, the scan's feet at z = 0 is *not*
enforced) and the similarity transform from the file's frame into it, so that the registered mesh can be written
back in the file's frame.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
AXES = {"x": 0, "y": 1, "z": 2}
MIN_HEIGHT_M, MAX_HEIGHT_M = 0.4, 2.6  # plausible human extents along the up axis (a sitting child .. a tall adult)
NEAR_PART_M = 0.05  # a part this close to the largest one is kept (a hand or a strap cut off by the scanner)
OTHER_PERSON_SHARE = 0.2  # a far part with this share of the largest part's area counts as another person


class ScanError(ValueError):
    """A scan that cannot be registered (the message names the file and what is wrong)."""


@dataclass
class CleanScan:
    """A cleaned scan.

    Attributes:
        vertices: (n, 3) float64 metres, registration frame (+Z up).
        faces: (m, 3) int64.
        scale: metres per file unit; rotation: (3, 3) file axes -> registration axes;
            the map is ``x_reg = scale * rotation @ x_file``.
        units, up: what was used (given or detected), e.g. "cm", "+y".
        warnings: human-readable warnings; info: figures (parts kept / dropped, areas, height).
    """

    vertices: np.ndarray
    faces: np.ndarray
    scale: float
    rotation: np.ndarray
    units: str
    up: str
    warnings: list = field(default_factory=list)
    info: dict = field(default_factory=dict)

    def to_file_frame(self, points: np.ndarray) -> np.ndarray:
        """(k, 3) registration-frame points -> the scan file's frame and unit."""
        return (np.asarray(points, dtype=np.float64) @ self.rotation) / self.scale


def load_scan(path: str | Path):
    """A trimesh.Trimesh of every triangle in ``path`` (scenes are flattened); ScanError naming the file when it is
    missing, empty, unreadable or holds no triangles (a point cloud)."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise ScanError(f"{path}: scan file not found")
    if path.stat().st_size == 0:
        raise ScanError(f"{path}: the file is empty")
    try:
        loaded = trimesh.load(path, process=False, force=None)
    except Exception as exc:  # noqa: BLE001 - any parser failure becomes one clear message
        raise ScanError(f"{path}: cannot read the scan ({type(exc).__name__}: {exc})") from exc
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
        if not geoms:
            raise ScanError(f"{path}: the scene holds no triangle mesh")
        loaded = trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh):
        raise ScanError(f"{path}: not a triangle mesh ({type(loaded).__name__}; point clouds are not supported)")
    if len(loaded.faces) == 0 or len(loaded.vertices) < 3:
        raise ScanError(f"{path}: the mesh has no triangles")
    return loaded


def _parse_up(up: str | None) -> tuple[int, float] | None:
    if up is None:
        return None
    s = str(up).strip().lower()
    sign = -1.0 if s.startswith("-") else 1.0
    s = s.lstrip("+-")
    if s not in AXES:
        raise ScanError(f"up: expected one of x, y, z, -x, -y, -z, got {up!r}")
    return AXES[s], sign


def _rotation_to_z(axis: int, sign: float) -> np.ndarray:
    """(3, 3) proper rotation taking ``sign * e_axis`` to +Z."""
    others = [a for a in range(3) if a != axis]
    R = np.zeros((3, 3))
    R[2, axis] = sign
    R[0, others[0]] = 1.0
    R[1, others[1]] = 1.0
    if np.linalg.det(R) < 0:
        R[1] *= -1.0
    return R


def _components(mesh) -> list:
    import trimesh

    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    parts = []
    for k in np.unique(labels):
        fidx = np.flatnonzero(labels == k)
        parts.append(fidx)
    areas = mesh.area_faces
    parts.sort(key=lambda f: -areas[f].sum())
    return parts


def _up_from_shape(v: np.ndarray) -> tuple[int, float, str]:
    """Up axis guess from the file axes: the coordinate axis closest to the principal direction of largest extent
    (a standing person), its sign from where the mass sits (more below the middle: feet and legs are thinner than
    the torso, so the centroid lies above the middle of the extent). Returns (axis, sign, how sure: "pca")."""
    c = v - v.mean(0)
    w, vecs = np.linalg.eigh(c.T @ c / len(c))
    main = vecs[:, -1]
    axis = int(np.argmax(np.abs(main)))
    x = v[:, axis]
    mid = 0.5 * (x.min() + x.max())
    sign = 1.0 if np.median(x) > mid - 0.0 * (x.max() - x.min()) else -1.0
    return axis, sign, "pca"


def clean_scan(mesh, units: str | None = None, up: str | None = None, name: str = "scan") -> CleanScan:
    """Keep the person in ``mesh`` and bring it to metres, +Z up.

    Args:
        mesh: trimesh.Trimesh (``load_scan``).
        units: "m", "cm" or "mm" (None: detected from the extent along the up axis).
        up: "x", "y", "z" with an optional sign (None: detected; a standing person's longest principal axis).
        name: how messages refer to the scan.
    Returns:
        CleanScan. Raises ScanError when nothing plausible is left (no area, no human size in any unit).
    """
    import trimesh

    if units is not None and units not in UNITS:
        raise ScanError(f"units: expected one of {sorted(UNITS)}, got {units!r}")
    parsed_up = _parse_up(up)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    if not np.isfinite(v).all():
        keep = np.isfinite(v).all(1)
        f = f[keep[f].all(1)]
        v = np.where(np.isfinite(v), v, 0.0)
    notes: list[str] = []
    m = trimesh.Trimesh(v, f, process=True, validate=True)
    if len(m.faces) == 0 or m.area <= 0:
        raise ScanError(f"{name}: the mesh has no triangles of non-zero area")
    # non-manifold edges: more than two faces on one edge
    edges_sorted = np.sort(m.edges, axis=1)
    _, counts = np.unique(edges_sorted, axis=0, return_counts=True)
    n_nonmanifold = int((counts > 2).sum())
    if n_nonmanifold:
        notes.append(f"{n_nonmanifold} non-manifold edges (more than two faces on an edge): registered anyway, "
                     "correspondences there may be poor")
    parts = _components(m)
    areas = np.array([m.area_faces[p].sum() for p in parts])
    main = parts[0]
    main_pts = m.vertices[np.unique(m.faces[main])]
    from scipy.spatial import cKDTree

    tree = cKDTree(main_pts)
    extent = float(np.linalg.norm(np.ptp(main_pts, axis=0)))
    kept, dropped, others = [main], 0, 0
    for p, a in zip(parts[1:], areas[1:], strict=True):
        pts = m.vertices[np.unique(m.faces[p])]
        d = tree.query(pts, k=1)[0].min()
        if d <= NEAR_PART_M * max(extent, 1e-9) / 1.8:  # NEAR_PART_M for a 1.8 m person, in the file's units
            kept.append(p)
        else:
            dropped += 1
            if a >= OTHER_PERSON_SHARE * areas[0]:
                others += 1
    if others:
        notes.append(f"{others + 1} separate large parts: the scan may hold several people; only the largest "
                     "(and the pieces touching it) is registered")
    if dropped - others > 0:
        notes.append(f"{dropped - others} small detached pieces dropped (floor, noise)")
    fk = np.concatenate(kept)
    sub = trimesh.Trimesh(m.vertices, m.faces[fk], process=False)
    sub.remove_unreferenced_vertices()
    v, f = np.asarray(sub.vertices, dtype=np.float64), np.asarray(sub.faces, dtype=np.int64)
    # boundary edges = holes
    es = np.sort(sub.edges, axis=1)
    _, c2 = np.unique(es, axis=0, return_counts=True)
    n_boundary = int((c2 == 1).sum())
    if n_boundary:
        notes.append(f"{n_boundary} boundary edges (holes or an open scan): tolerated")
    # up axis
    if parsed_up is None:
        axis, sign, _ = _up_from_shape(v)
        up_used = ("+" if sign > 0 else "-") + "xyz"[axis]
        up_note = "detected"
    else:
        axis, sign = parsed_up
        up_used = ("+" if sign > 0 else "-") + "xyz"[axis]
        up_note = "given"
    R = _rotation_to_z(axis, sign)
    height_file = float(np.ptp(v[:, axis]))
    # units
    if units is None:
        fits = [u for u, s in UNITS.items() if MIN_HEIGHT_M <= height_file * s <= MAX_HEIGHT_M]
        if not fits:
            raise ScanError(f"{name}: height {height_file:.4g} file units is no human size in m, cm or mm "
                            f"({MIN_HEIGHT_M}-{MAX_HEIGHT_M} m); pass --units (and --up) if the scan is right")
        units_used = fits[0]
        if units_used != "m":
            notes.append(f"units detected as {units_used} (height {height_file:.4g} {units_used}); converted to m")
    else:
        units_used = units
        h = height_file * UNITS[units]
        if not MIN_HEIGHT_M <= h <= MAX_HEIGHT_M:
            raise ScanError(f"{name}: height {h:.3g} m in the given units {units!r} is no human size "
                            f"({MIN_HEIGHT_M}-{MAX_HEIGHT_M} m)")
    scale = UNITS[units_used]
    out = scale * v @ R.T
    info = {"parts": len(parts), "parts_kept": len(kept), "parts_dropped": dropped, "other_people": others,
            "non_manifold_edges": n_nonmanifold, "boundary_edges": n_boundary, "height_m": float(np.ptp(out[:, 2])),
            "units": units_used, "units_source": "given" if units else "detected", "up": up_used,
            "up_source": up_note, "vertices": len(out), "faces": len(f)}
    for note in notes:
        warnings.warn(f"{name}: {note}", stacklevel=2)
    return CleanScan(vertices=out, faces=f, scale=scale, rotation=R, units=units_used, up=up_used,
                     warnings=notes, info=info)
