"""Test conditions of the synthetic generator beyond its defaults: framing, crops, an occluder, a second person, real
backgrounds, hard light (``GenerateConfig.condition``, ``mgt generate --condition NAME``).

A condition changes how a sample is shot, never who is shot. ``mgt.data.generate.synthesize`` draws the ground truth
(body, pose, garments), the default camera, colours, lighting and background from the sample's random stream exactly
as in the default condition; a condition then changes the camera, the look or the scene with draws from a stream of
its own (``SeedSequence([seed, split id, index, crc32(name)])``). A sample of any condition therefore shows the same
clothed person in the same colours as the default sample of that seed, split and index; only what the condition
changes differs (and the body estimate, whose depth error runs along the ray of the camera actually used).

Conditions (``CONDITIONS``; names joined by "+" combine, e.g. ``waist_up+real_background``, at most one of them
moving the camera):

* ``off_centre``: the person, at 45-60 % of the image side, pushed into a corner (still fully inside);
* ``wide`` / ``tele``: an 18-24 mm / 105-135 mm equivalent lens, camera near / far, the person framed as by default;
* ``waist_up``, ``chest_up``, ``knee_up``: the image's lower edge cuts the person at that height of the GT body (its
  COCO keypoints: 15-35 % / 55-75 % of the way from the hips to the shoulders; 0-35 % from the knees to the hips);
* ``head_cut``: the image's upper edge cuts the head (35-90 % of the way from the shoulders to the eyes);
* ``occluder``: a flat box or ellipse between the camera and the person hides 10-30 % of the person's pixels;
* ``decoy``: a second, smaller person (another body of the generator, 1.3-2.2 x further away, up to 3.6 x where a
  nearer one would not fit beside the first) beside the first, overlapping it by under 10 % of its pixels as far as
  the frame allows, partly out of the image at times; the metadata names the first one the intended person;
* ``crowd``: five to eight other people of the generator side by side across the image, 2.5-4.5 x further away
  than the first (neighbours overlapping), as behind a press photo's subject; the first is the intended person;
* ``real_background``: the background is a crop of a real photograph without people (``skimage.data``);
* ``light``: hard side light, back light, dim light or strongly coloured light (``mgt.render.lighting.varied_sh``).

Masks, normal and depth maps are always of the visible part of the intended person, as a renderer gives them (an
occluder's or a decoy's pixels are background there); the ground-truth meshes stay whole.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mgt.render.camera import Camera

# The renderer, cv2 and torch load with the first hook that needs them: the command-line parser lists the conditions
# (``condition_help``) without loading them.
DEFAULT = "default"


@dataclass
class Subject:
    """What a condition may look at: the shot's ground truth.

    Attributes:
        body: the ``BodyModel``; vertices: (n, 3) float64 clothed GT mesh (world, Z up, metres); faces: (m, 3) int;
        body_vertices: (n, 3) float64 GT body without clothes; width, height: image size in pixels;
        make_person: another person of the generator from a random stream: rng -> (vertices (n, 3), colours (n, 3)
            in [0, 1], JSON-ready description).
    """

    body: object
    vertices: np.ndarray
    faces: np.ndarray
    body_vertices: np.ndarray
    width: int
    height: int
    make_person: Callable | None = None
    _keypoints: np.ndarray | None = field(default=None, repr=False)

    @property
    def keypoints(self) -> np.ndarray:
        """(17, 3) COCO-17 keypoints of the GT body (``BodyModel.keypoint_regressor``)."""
        if self._keypoints is None:
            self._keypoints = self.body.keypoint_regressor() @ self.body_vertices
        return self._keypoints


@dataclass
class SceneObject:
    """A mesh shot together with the person: ``vertices`` (k, 3) world, ``faces`` (l, 3), ``colors`` (k, 3) albedo in
    [0, 1], ``role`` (e.g. "occluder", "decoy")."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    role: str


@dataclass(frozen=True)
class Condition:
    """A named test condition: one line of documentation and up to three hooks, each drawing from its own ``rng``.

    camera(rng, subject, camera) -> (Camera, info): reframes the default camera.
    look(rng, subject, camera, sh, background) -> (sh, background, info): changes the lighting / background.
    scene(rng, subject, camera) -> (list of SceneObject, info): adds meshes to the shot.
    """

    name: str
    doc: str
    camera: Callable | None = None
    look: Callable | None = None
    scene: Callable | None = None


# ---------------------------------------------------------------------------- helpers


def _projected_box(camera: Camera, points: np.ndarray) -> tuple[float, float, float, float]:
    """(left, top, right, bottom) of the projection of ``points`` in fractions of the image."""
    uv, _ = camera.project(points)
    lo, hi = uv.min(0) + 0.5, uv.max(0) + 0.5
    return (float(lo[0] / camera.width), float(lo[1] / camera.height), float(hi[0] / camera.width),
            float(hi[1] / camera.height))


def _person_mask(vertices: np.ndarray, faces: np.ndarray, camera: Camera) -> np.ndarray:
    """(H, W) bool: the pixel centres whose rays hit the mesh."""
    from mgt.render.raycast import rasterize_ids

    return rasterize_ids(vertices, faces, camera)[0] >= 0


def _bbox(mask: np.ndarray) -> list[int]:
    """[col0, row0, col1, row1] (inclusive) of a non-empty mask, [] for an empty one."""
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return []
    return [int(cols.min()), int(rows.min()), int(cols.max()), int(rows.max())]


def _back_project(camera: Camera, uv: np.ndarray, depth: float) -> np.ndarray:
    """World points (k, 3) at camera depth ``depth`` on the rays through pixels ``uv`` (k, 2)."""
    K = camera.K
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    cam = np.stack([x, y, np.ones_like(x)], axis=1) * depth
    return (cam - camera.t) @ camera.R  # R^T (x_cam - t)


# ---------------------------------------------------------------------------- camera conditions


def _off_centre(rng, subject: Subject, camera: Camera):
    from mgt.render.camera import frame_camera

    size = rng.uniform(0.45, 0.6)  # the person's box, a fraction of each image side
    corner = rng.integers(0, 2, 2).astype(np.float64)  # (right, bottom): which corner
    gap = rng.uniform(0.01, 0.04)
    lo = np.where(corner > 0, 1.0 - gap - size, gap)
    box = (lo[0], lo[1], lo[0] + size, lo[1] + size)
    cam = frame_camera(subject.vertices, camera.R, camera.K[0, 0], subject.width, subject.height, box=box,
                       anchor=corner)
    return cam, {"box": [float(b) for b in box]}


def _lens(lo_mm: float, hi_mm: float):
    def hook(rng, subject: Subject, camera: Camera):
        from mgt.render.camera import SENSOR_WIDTH_MM, frame_camera

        f_mm = math.exp(rng.uniform(math.log(lo_mm), math.log(hi_mm)))
        box = _projected_box(camera, subject.vertices)  # the default framing, with another lens
        cam = frame_camera(subject.vertices, camera.R, f_mm / SENSOR_WIDTH_MM * subject.width, subject.width,
                           subject.height, box=box)
        distance = float(np.linalg.norm(cam.center - subject.vertices.mean(0)))
        return cam, {"focal_mm": float(f_mm), "distance_m": distance}

    return hook


# (lower keypoint pair, upper keypoint pair, fraction range of the way between them); the kept part is above the cut
_CUTS = {
    "waist_up": ((11, 12), (5, 6), (0.15, 0.35)),
    "chest_up": ((11, 12), (5, 6), (0.55, 0.75)),
    "knee_up": ((13, 14), (11, 12), (0.0, 0.35)),
    "head_cut": ((5, 6), (1, 2), (0.35, 0.9)),  # the kept part is below the cut
}


def cut_height(keypoints: np.ndarray, kind: str, fraction: float) -> float:
    """World height (Z) of a crop's cut: ``fraction`` of the way between the two keypoint levels of ``kind``.

    Args:
        keypoints: (17, 3) COCO-17 keypoints; kind: one of "waist_up", "chest_up", "knee_up", "head_cut";
        fraction: in [0, 1] (the ranges the conditions draw from: ``_CUTS``).
    """
    lower, upper, _ = _CUTS[kind]
    z0, z1 = keypoints[list(lower), 2].mean(), keypoints[list(upper), 2].mean()
    return float(z0 + fraction * (z1 - z0))


def _crop(kind: str):
    def hook(rng, subject: Subject, camera: Camera):
        from mgt.render.camera import frame_camera

        frac = rng.uniform(*_CUTS[kind][2])
        z_cut = cut_height(subject.keypoints, kind, frac)
        side, edge = rng.uniform(0.05, 0.15), rng.uniform(0.04, 0.12)  # free space at the sides / the uncut edge
        over = 0.02  # the cut lies this fraction of the image beyond its edge: the part there is out of view
        z = subject.vertices[:, 2]
        if kind == "head_cut":
            keep, box, anchor = z <= z_cut, (side, -over, 1.0 - side, 1.0 - edge), (0.5, 0.0)
        else:
            keep, box, anchor = z >= z_cut, (side, edge, 1.0 - side, 1.0 + over), (0.5, 1.0)
        cam = frame_camera(subject.vertices[keep], camera.R, camera.K[0, 0], subject.width, subject.height,
                           box=box, anchor=anchor)
        return cam, {"cut_height_m": z_cut, "cut_fraction": float(frac)}

    return hook


# ---------------------------------------------------------------------------- look conditions


def _real_background(rng, subject: Subject, camera: Camera, sh, background):
    from mgt.render.materials import photo_background

    bg, name = photo_background(rng, subject.height, subject.width)
    return sh, bg, {"background": name}


def _light(rng, subject: Subject, camera: Camera, sh, background):
    from mgt.render.lighting import varied_sh

    new, mode = varied_sh(rng, camera.R[0], camera.R[2])
    info = {"light": mode}
    if mode == "dim":  # the whole photo is dark, not only the person
        gain = rng.uniform(0.3, 0.5)
        background, info["background_gain"] = background * gain, float(gain)
    return new, background, info


# ---------------------------------------------------------------------------- scene conditions


def _texture_colors(rng, st: np.ndarray) -> np.ndarray:
    """(k, 3) colours of a random procedural texture (``random_background``) at unit-square coordinates ``st``."""
    from mgt.render.materials import random_background

    tex = random_background(rng, 32, 32)
    ij = np.clip(np.round(st * 31), 0, 31).astype(np.int64)
    return tex[ij[:, 1], ij[:, 0]]


def _occluder_outline(shape: str, centre, size: float, aspect: float, angle: float, n: int = 64):
    """(points (k, 2) pixel outline in drawing order, unit-square coordinates (k, 2), faces (l, 3)) of a
    triangulated box / ellipse: a centre vertex plus rings (ellipse) or a grid (box)."""
    a, b = size * math.sqrt(aspect), size / math.sqrt(aspect)
    c, s = math.cos(angle), math.sin(angle)
    if shape == "ellipse":
        rings, th = 6, np.linspace(0.0, 2 * math.pi, n, endpoint=False)
        r = np.arange(1, rings + 1) / rings
        p = np.concatenate([[[0.0, 0.0]], (r[:, None, None] * np.stack([np.cos(th), np.sin(th)], -1)).reshape(-1, 2)])
        faces = [(0, 1 + k, 1 + (k + 1) % n) for k in range(n)]
        for i in range(rings - 1):
            o0, o1 = 1 + i * n, 1 + (i + 1) * n
            for k in range(n):
                k1 = (k + 1) % n
                faces += [(o0 + k, o1 + k, o1 + k1), (o0 + k, o1 + k1, o0 + k1)]
    else:
        g = 9
        u = np.linspace(-1.0, 1.0, g)
        p = np.stack(np.meshgrid(u, u), -1).reshape(-1, 2)
        faces = []
        for i in range(g - 1):
            for j in range(g - 1):
                v = i * g + j
                faces += [(v, v + 1, v + g + 1), (v, v + g + 1, v + g)]
    q = p * [a, b]
    uv = np.stack([c * q[:, 0] - s * q[:, 1], s * q[:, 0] + c * q[:, 1]], axis=1) + np.asarray(centre, dtype=float)
    return uv, 0.5 * (p + 1.0), np.asarray(faces, dtype=np.int64)


def _shape_mask(shape: str, centre, size: float, aspect: float, angle: float, hw) -> np.ndarray:
    """(H, W) bool raster of the box / ellipse (cv2, pixel centres)."""
    import cv2

    m = np.zeros(hw, np.uint8)
    a, b = size * math.sqrt(aspect), size / math.sqrt(aspect)
    if shape == "ellipse":
        cv2.ellipse(m, ((float(centre[0]), float(centre[1])), (2 * a, 2 * b), math.degrees(angle)), 1, -1)
    else:
        box = cv2.boxPoints(((float(centre[0]), float(centre[1])), (2 * a, 2 * b), math.degrees(angle)))
        cv2.fillPoly(m, [np.round(box).astype(np.int32)], 1)
    return m > 0


def _occluder(rng, subject: Subject, camera: Camera):
    person = _person_mask(subject.vertices, subject.faces, camera)
    n = int(person.sum())
    target = rng.uniform(0.10, 0.30)
    shape = ("box", "ellipse")[int(rng.integers(2))]
    aspect = math.exp(rng.uniform(math.log(0.35), math.log(2.8)))
    angle = rng.uniform(0.0, math.pi)
    rows, cols = np.nonzero(person)
    k = int(rng.integers(len(rows)))
    centre = (float(cols[k]), float(rows[k]))
    frac = rng.uniform(0.35, 0.75)  # the occluder's depth, a fraction of the person's nearest depth
    lo, hi = 0.0, 2.0 * max(subject.width, subject.height)
    for _ in range(24):  # the size whose raster covers ``target`` of the person's pixels
        mid = 0.5 * (lo + hi)
        cover = (_shape_mask(shape, centre, mid, aspect, angle, person.shape) & person).sum() / max(n, 1)
        lo, hi = (mid, hi) if cover < target else (lo, mid)
    size = 0.5 * (lo + hi)
    uv, st, faces = _occluder_outline(shape, centre, size, aspect, angle)
    z_near = float(camera.to_camera(subject.vertices)[:, 2].min())
    verts = _back_project(camera, uv, frac * z_near)
    obj = SceneObject(verts, faces, _texture_colors(rng, st), "occluder")
    return [obj], {"occluder": shape, "target_coverage": float(target), "depth_m": float(frac * z_near),
                   "unoccluded_pixels": n}


def _decoy(rng, subject: Subject, camera: Camera):
    if subject.make_person is None:
        raise ValueError("decoy: the subject has no make_person (a second person of the generator)")
    verts, colors, desc = subject.make_person(rng)
    main = _person_mask(subject.vertices, subject.faces, camera)
    n_main = int(main.sum())
    box = _bbox(main)
    centre_cam = camera.to_camera(0.5 * (subject.vertices.min(0) + subject.vertices.max(0)))[0]
    right = camera.R[0, :2] / max(float(np.linalg.norm(camera.R[0, :2])), 1e-9)  # the image's right on the ground
    main_w_m = float(np.ptp(subject.vertices[:, :2] @ right))
    own = 0.5 * (verts.min(0) + verts.max(0))
    floor = float(subject.vertices[:, 2].min()) - float(verts[:, 2].min())  # both stand on one floor
    f, h, w = camera.K[0, 0], subject.height, subject.width
    v = camera.K[1, 2] + camera.K[1, 1] * centre_cam[1] / centre_cam[2]
    first_side, ratio0 = float(rng.choice([-1.0, 1.0])), rng.uniform(1.3, 2.2)
    gaps = rng.permutation([-0.2, 0.1, 0.4, 0.8])
    best, best_score = None, -np.inf
    # candidates: both sides, a few gaps and depths; scored on the projected vertices (in view, off the main person)
    for ratio in (ratio0, ratio0 + 0.6, ratio0 + 1.4):
        for side in (first_side, -first_side):
            for gap in gaps:
                depth = centre_cam[2] * ratio
                u = (box[2] if side > 0 else box[0]) + side * (gap + 0.5) * f * main_w_m / depth
                target = _back_project(camera, np.array([[u, v]]), depth)[0]
                shift = np.array([target[0] - own[0], target[1] - own[1], floor])
                uv, z = camera.project(verts + shift)
                ij = np.round(uv[:, ::-1]).astype(np.int64)
                inside = (z > 0) & (ij[:, 0] >= 0) & (ij[:, 0] < h) & (ij[:, 1] >= 0) & (ij[:, 1] < w)
                on_main = np.zeros(len(uv), bool)
                on_main[inside] = main[ij[inside, 0], ij[inside, 1]]
                score = min(inside.mean(), 0.6) - 4.0 * on_main.mean()
                if score > best_score:
                    best, best_score = (shift, ratio, float(inside.mean())), score
                if inside.mean() >= 0.6 and on_main.mean() < 0.03:
                    break
            else:
                continue
            break
        else:
            continue
        break
    shift, ratio, in_view = best
    placed = verts + shift
    decoy = _person_mask(placed, subject.faces, camera)
    info = {"intended": "main", "people": [
        {"role": "main", "intended": True, "bbox": box, "pixels": n_main},
        {"role": "decoy", "intended": False, "bbox": _bbox(decoy), "pixels": int(decoy.sum()),
         "overlap": float((decoy & main).sum()) / max(n_main, 1), "depth_ratio": float(ratio),
         "in_view": in_view, **desc}]}
    return [SceneObject(placed, subject.faces, colors, "decoy")], info


def _crowd(rng, subject: Subject, camera: Camera):
    """Five to eight other people of the generator in a band 2.5-4.5 x further away than the first, side by side
    across the whole image (neighbours overlapping), all on one floor: the background of a press photo, where a
    detector may read a "person" out of several."""
    if subject.make_person is None:
        raise ValueError("crowd: the subject has no make_person (other people of the generator)")
    count = int(rng.integers(5, 9))
    centre_cam = camera.to_camera(0.5 * (subject.vertices.min(0) + subject.vertices.max(0)))[0]
    ground = float(subject.vertices[:, 2].min())
    v = camera.K[1, 2] + camera.K[1, 1] * centre_cam[1] / centre_cam[2]
    main = _person_mask(subject.vertices, subject.faces, camera)
    objects, people = [], [{"role": "main", "intended": True, "bbox": _bbox(main), "pixels": int(main.sum())}]
    slots = (np.arange(count) + rng.uniform(0.2, 0.8, count)) / count  # across the image, one person a slot
    for k, x in enumerate(rng.permutation(slots)):
        verts, colors, desc = subject.make_person(rng)
        ratio = float(rng.uniform(2.5, 4.5))
        target = _back_project(camera, np.array([[x * camera.width, v]]), centre_cam[2] * ratio)[0]
        own = 0.5 * (verts.min(0) + verts.max(0))
        shift = np.array([target[0] - own[0], target[1] - own[1], ground - float(verts[:, 2].min())])
        placed = verts + shift
        mask = _person_mask(placed, subject.faces, camera)
        objects.append(SceneObject(placed, subject.faces, colors, f"crowd_{k}"))
        people.append({"role": f"crowd_{k}", "intended": False, "bbox": _bbox(mask), "pixels": int(mask.sum()),
                       "depth_ratio": ratio, **desc})
    return objects, {"intended": "main", "people": people}


# ---------------------------------------------------------------------------- registry and plan

CONDITIONS: dict[str, Condition] = {c.name: c for c in (
    Condition("off_centre", "the person at 45-60 % of the image side, pushed into a corner (fully inside)",
              camera=_off_centre),
    Condition("wide", "an 18-24 mm equivalent lens, camera near, the person framed as by default",
              camera=_lens(18.0, 24.0)),
    Condition("tele", "a 105-135 mm equivalent lens, camera far, the person framed as by default",
              camera=_lens(105.0, 135.0)),
    Condition("waist_up", "the lower image edge cuts the person 15-35 % of the way from the hips to the shoulders",
              camera=_crop("waist_up")),
    Condition("chest_up", "the lower image edge cuts the person 55-75 % of the way from the hips to the shoulders",
              camera=_crop("chest_up")),
    Condition("knee_up", "the lower image edge cuts the person 0-35 % of the way from the knees to the hips",
              camera=_crop("knee_up")),
    Condition("head_cut", "the upper image edge cuts the head 35-90 % of the way from the shoulders to the eyes",
              camera=_crop("head_cut")),
    Condition("occluder", "a flat box or ellipse in front hides 10-30 % of the person's pixels", scene=_occluder),
    Condition("decoy", "a second, smaller person beside the first (under 10 % overlap); the first is the intended",
              scene=_decoy),
    Condition("crowd", "five to eight smaller people side by side far behind the first (a press photo's "
              "background); the first is the intended", scene=_crowd),
    Condition("real_background", "a crop of a real photograph without people (skimage.data) as background",
              look=_real_background),
    Condition("light", "hard side light, back light, dim light or strongly coloured light", look=_light),
)}


def condition_help() -> str:
    """One line per condition: ``name: what it does``."""
    return "\n".join([f"{DEFAULT}: the generator's defaults"] + [f"{c.name}: {c.doc}" for c in CONDITIONS.values()])


def parse_condition(text: str) -> tuple[Condition, ...]:
    """The conditions of ``text`` ("default", a name of ``CONDITIONS`` or names joined by "+"); () for "default".

    Raises:
        ValueError: an unknown or repeated name, "default" inside a combination, or two that move the camera.
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"condition: expected a name, got {text!r}")
    if text.strip() == DEFAULT:
        return ()
    names = [p.strip() for p in text.split("+")]
    unknown = [n for n in names if n not in CONDITIONS]
    if unknown:
        raise ValueError(f"condition: unknown name(s) {unknown} in {text!r}; known: {[DEFAULT, *CONDITIONS]}")
    if len(set(names)) != len(names):
        raise ValueError(f"condition: a name repeats in {text!r}")
    conds = tuple(CONDITIONS[n] for n in names)
    if sum(c.camera is not None for c in conds) > 1:
        raise ValueError(f"condition: {text!r} combines more than one condition that moves the camera")
    return conds


def plan(text: str, key) -> list[tuple[Condition, np.random.Generator]]:
    """The conditions of ``text``, each with its own random stream ``SeedSequence([*key, crc32(name)])``.

    Args:
        text: as ``parse_condition``; key: the sample's integer seed key (e.g. [seed, split id, index]).
    """
    return [(c, np.random.default_rng(np.random.SeedSequence([*map(int, key), zlib.crc32(c.name.encode())])))
            for c in parse_condition(text)]


def reframe(steps, subject: Subject, camera: Camera, info: dict) -> Camera:
    """The camera after the camera hooks of ``steps`` (``plan``); their reports go into ``info``."""
    for cond, rng in steps:
        if cond.camera is not None:
            camera, report = cond.camera(rng, subject, camera)
            info.update(report)
    return camera


def dress(steps, subject: Subject, camera: Camera, sh, background, info: dict):
    """(sh, background, objects) after the look and scene hooks of ``steps``; their reports go into ``info``."""
    objects = []
    for cond, rng in steps:
        if cond.look is not None:
            sh, background, report = cond.look(rng, subject, camera, sh, background)
            info.update(report)
        if cond.scene is not None:
            more, report = cond.scene(rng, subject, camera)
            objects += more
            info.update(report)
    return sh, background, objects


def render_scene(vertices, faces, camera: Camera, colors, objects, sh, background, supersample: int = 2):
    """Ray-cast the person with ``objects`` (``SceneObject``) in one scene.

    Returns:
        (RenderOutput, visible): ``rgb`` shows everything; ``mask``, ``normal``, ``depth``, ``face_id`` (the person's
        faces) and ``bary`` cover only the person's visible pixels (background elsewhere); ``visible``: the count of
        visible pixels per object, in order.
    """
    from mgt.render.raycast import render

    v, f, c = [np.asarray(vertices, np.float64)], [np.asarray(faces, np.int64)], [np.asarray(colors, np.float64)]
    bounds, n = [len(faces)], len(vertices)
    for obj in objects:
        v.append(np.asarray(obj.vertices, np.float64))
        f.append(np.asarray(obj.faces, np.int64) + n)
        c.append(np.clip(np.asarray(obj.colors, np.float64), 0.0, 1.0))
        n += len(obj.vertices)
        bounds.append(bounds[-1] + len(obj.faces))
    shot = render(np.concatenate(v), np.concatenate(f), camera, vertex_colors=np.concatenate(c), sh=sh,
                  background=background, supersample=supersample)
    fid = shot.face_id
    visible = [int(((fid >= a) & (fid < b)).sum()) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    person = (fid >= 0) & (fid < bounds[0])
    shot.mask = person
    shot.normal = np.where(person[..., None], shot.normal, 0).astype(np.float32)
    shot.depth = np.where(person, shot.depth, 0).astype(np.float32)
    shot.bary = np.where(person[..., None], shot.bary, 0).astype(np.float32)
    shot.face_id = np.where(person, fid, -1).astype(np.int32)
    return shot, visible


def report_render(info: dict, objects, visible, mask: np.ndarray) -> None:
    """Add the render's figures to a condition report ``info``: the person's visible pixels, each object's visible
    pixels (``visible_pixels``: role -> count) and, after an occluder, the fraction of the person it hides."""
    info["person_pixels"] = int(mask.sum())
    info["visible_pixels"] = {obj.role: int(n) for obj, n in zip(objects, visible, strict=True)}
    if info.get("unoccluded_pixels"):
        info["coverage"] = 1.0 - info["person_pixels"] / info["unoccluded_pixels"]


__all__ = ["CONDITIONS", "DEFAULT", "Condition", "SceneObject", "Subject", "condition_help", "cut_height", "dress",
           "parse_condition", "plan", "reframe", "render_scene", "report_render"]
