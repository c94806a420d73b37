"""``mgt generate --clips``: short video clips of one synthetic person with ground truth in every frame.

A clip is one person of the generator (phenotype, outfit: ``mgt.data.generate._ground_truth``) moving smoothly: key
poses of ``mgt.data.poses.sample_pose`` joined by minimum-jerk easing in the joints' anatomical angles (a convex mix of
poses within the joint limits stays within them), on a global path (walking forward, turning on the spot, arm swings,
sitting down), feet kept on the floor; a still or slowly trucking camera frames the whole path. Each frame is
ray-cast (``mgt.render.raycast``), and a body *estimate* with errors correlated over time
(``mgt.data.estimator.estimator_error_sequence``) stands for what a per-frame tracker would return.

Layout (``docs/formats.md``, "Video clips with ground truth")::

    ROOT/SPLIT/manifest.json          settings and the finished clips
    ROOT/SPLIT/clip_NNNNN/video.mp4   the frames (mp4v, at ``fps``)
                          masks/NNNNNN.png    the person's mask per frame (0 / 255)
                          bodies.jsonl        the estimate per frame (body parameters; ``mgt video --bodies``)
                          cameras.jsonl       the camera per frame (``mgt video --camera``)
                          camera.json         the camera of every frame (still cameras only)
                          gt.npz              ground-truth arrays (``CLIP_ARRAYS``)
                          clip.json           what the clip shows (motion, camera, outfit, timings)

Clip ``i`` of split ``s`` with seed ``k`` is drawn from ``SeedSequence([k, split_id(s), i, CLIP_STREAM])``; a clip is
written into ``clip_NNNNN.partial/`` and renamed into place when whole, so a rerun skips finished clips and redoes an
interrupted one. ``crossing_clip`` writes a clip of two people walking past each other (the tracking test's input).
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from mgt.config import to_dict
from mgt.data.estimator import EstimatorErrorConfig, TemporalErrorConfig, estimator_error_sequence
from mgt.data.generate import GenerateConfig, _ground_truth, read_manifest, split_id
from mgt.io import atomic_write, require_free_space

log = logging.getLogger(__name__)

CLIP_VERSION = 1
CLIP_STREAM = 36  # the clips' seed streams differ from the photo samples' (issue 36)
MOTIONS = ("walk", "turn", "arm_swing", "sit_down")
CAMERAS = ("still", "truck")
# gt.npz: name -> shape ("F" frames, "n" vertices, "J" bones, "P" phenotype values); float32 vertex arrays
CLIP_ARRAYS = {
    "gt_vertices": "F x n x 3 float32: the clothed mesh (template topology)",
    "gt_body_vertices": "F x n x 3 float32: the unclothed GT body",
    "gt_joints": "F x 17 x 3 float32: COCO-17 keypoints of the GT body (body.keypoint_regressor())",
    "est_vertices": "F x n x 3 float32: the estimate's body (what bodies.jsonl poses to)",
    "est_joints": "F x 17 x 3 float32: COCO-17 keypoints of the estimate",
    "gt_phenotype": "P float64 (one for the clip)",
    "gt_bone_rotations": "F x J x 3 float64", "gt_global_orient": "F x 3", "gt_translation": "F x 3",
    "est_phenotype": "F x P float64 (the estimate's shape changes per frame)",
    "est_bone_rotations": "F x J x 3", "est_global_orient": "F x 3", "est_translation": "F x 3",
    "K": "F x 3 x 3", "R": "F x 3 x 3", "t": "F x 3", "labels": "n int8 garment labels", "fps": "float64",
}


@dataclass
class ClipConfig:
    """Settings of the clip generator (defaults: short, cheap clips for tests and evaluations)."""

    frames: int = 50  # frames per clip (2 s at 25 fps)
    fps: float = 25.0
    width: int = 256
    height: int = 256
    supersample: int = 1  # s x s rays per pixel for the RGB image
    motions: tuple = MOTIONS  # the motions drawn from (uniformly)
    cameras: tuple = CAMERAS  # the camera kinds drawn from (uniformly)
    key_seconds: tuple = (0.45, 0.6)  # time between two key poses of a walk (uniform range)
    slow_key_seconds: tuple = (0.8, 1.3)  # the same for the other motions (larger pose changes)
    walk_speed: tuple = (0.4, 0.9)  # m/s
    turn_deg: tuple = (60.0, 180.0)  # total yaw change of a "turn" clip
    truck_m: tuple = (0.15, 0.4)  # sideways camera travel of a "truck" camera over the clip
    body_model: str = "anny"
    estimator: EstimatorErrorConfig = field(default_factory=lambda: EstimatorErrorConfig.preset("accurate"))
    temporal: TemporalErrorConfig = field(default_factory=TemporalErrorConfig)
    person: GenerateConfig = field(default_factory=GenerateConfig)  # phenotype, clothing of the person

    def __post_init__(self):
        if not (3 <= int(self.frames) <= 100_000):
            raise ValueError(f"frames: expected 3 .. 100000 frames per clip, got {self.frames}")
        if not (1.0 <= float(self.fps) <= 240.0):
            raise ValueError(f"fps: expected 1 .. 240, got {self.fps}")
        if not (16 <= self.width <= 1024 and 16 <= self.height <= 1024):
            raise ValueError(f"width/height must be in [16, 1024], got {self.width}x{self.height}")
        if self.supersample < 1:
            raise ValueError("supersample: must be >= 1")
        self.motions, self.cameras = tuple(self.motions), tuple(self.cameras)
        for name, values, known in (("motions", self.motions, MOTIONS), ("cameras", self.cameras, CAMERAS)):
            bad = [v for v in values if v not in known]
            if not values or bad:
                raise ValueError(f"{name}: expected some of {known}, got {values!r}")
        for name in ("key_seconds", "slow_key_seconds", "walk_speed", "turn_deg", "truck_m"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (0 <= lo <= hi and np.isfinite(hi)) or (name.endswith("key_seconds") and lo <= 0):
                raise ValueError(f"{name}: expected a range 0 <= low <= high, got {getattr(self, name)!r}")


def clip_rng(seed: int, split: str, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), split_id(split), int(index), CLIP_STREAM]))


def clip_name(index: int) -> str:
    return f"clip_{int(index):05d}"


# ---------------------------------------------------------------------------------------------------- motion


def smootherstep(x: np.ndarray) -> np.ndarray:
    """Minimum-jerk easing ``6x^5 - 15x^4 + 10x^3`` on [0, 1] (zero velocity and acceleration at both ends)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def ease_keys(keys: np.ndarray, key_times: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Values at ``times`` (F,) of a path through ``keys`` (K, ...) at increasing ``key_times`` (K,), each segment
    eased by ``smootherstep`` (held before the first and after the last key). Returns (F, ...)."""
    keys, key_times, times = np.asarray(keys, np.float64), np.asarray(key_times, np.float64), np.asarray(times)
    seg = np.clip(np.searchsorted(key_times, times, side="right") - 1, 0, len(keys) - 2)
    span = np.maximum(key_times[seg + 1] - key_times[seg], 1e-12)
    w = smootherstep((times - key_times[seg]) / span).reshape(-1, *([1] * (keys.ndim - 1)))
    return (1.0 - w) * keys[seg] + w * keys[seg + 1]


def _key_times(rng, duration: float, spacing: tuple) -> np.ndarray:
    t = [0.0]
    while t[-1] < duration:
        t.append(t[-1] + rng.uniform(*spacing))
    return np.array(t)


def _categories(motion: str, n_keys: int, rng) -> list[str]:
    if motion == "walk":
        return ["walking"] * n_keys
    if motion == "turn":
        return [str(rng.choice(["standing", "standing", "arms_crossed"]))] * n_keys
    if motion == "arm_swing":
        first = int(rng.integers(2))
        return ["arms_raised" if (k + first) % 2 else "standing" for k in range(n_keys)]
    # sit_down: standing first, then sitting from a random key on
    sit = int(rng.integers(1, max(2, n_keys - 1)))
    return ["standing" if k < sit else "sitting" for k in range(n_keys)]


def sample_motion(body, rng: np.random.Generator, phenotype: np.ndarray, cfg: ClipConfig,
                  motion: str | None = None) -> dict:
    """One smooth motion of ``cfg.frames`` frames.

    Returns:
        dict: ``motion`` name, ``bone_rotations`` (F, J, 3) local axis-angle within the joint limits,
        ``global_orient`` (F, 3), ``translation`` (F, 3) (feet on the floor z = 0 before the camera is placed),
        ``key_times`` (K,) seconds, ``categories`` (K,) pose categories of the keys.
    """
    from mgt.body import BodyParams
    from mgt.body.skeleton import _skeleton
    from mgt.data.poses import sample_global, sample_pose

    motion = str(rng.choice(cfg.motions)) if motion is None else motion
    if motion not in MOTIONS:
        raise ValueError(f"motion: expected one of {MOTIONS}, got {motion!r}")
    sk = _skeleton(body)
    f, fps = int(cfg.frames), float(cfg.fps)
    times = np.arange(f) / fps
    key_t = _key_times(rng, times[-1], cfg.key_seconds if motion == "walk" else cfg.slow_key_seconds)
    cats = _categories(motion, len(key_t), rng)
    anat = np.stack([sk.to_anatomical(sample_pose(body, rng, c, phenotype=phenotype)[0]) for c in cats])
    rot = sk.to_local(np.clip(ease_keys(anat, key_t, times), sk.lo, sk.hi))  # (F, J, 3)

    yaw0 = float(rng.uniform(-np.pi, np.pi))
    tilt = Rotation.from_rotvec(sample_global(rng, (0.0, 0.0), tilt_sigma_deg=2.0))
    yaw = np.full(f, yaw0)
    path = np.zeros((f, 3))
    if motion == "turn":
        total = np.radians(rng.uniform(*cfg.turn_deg)) * rng.choice([-1.0, 1.0])
        yaw = yaw0 + total * smootherstep(times / max(times[-1], 1e-9))
    elif motion == "walk":
        speed = rng.uniform(*cfg.walk_speed)
        yaw = yaw0 + np.radians(rng.uniform(-30.0, 30.0)) * smootherstep(times / max(times[-1], 1e-9))
        ramp = smootherstep(times / 0.3)  # start from rest
        forward = np.stack([np.sin(yaw), -np.cos(yaw), np.zeros(f)], axis=1)  # yaw 0 faces -Y
        vel = forward * (speed * ramp)[:, None]
        path = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (vel[1:] + vel[:-1]) / fps, axis=0)])
    glob = (Rotation.from_rotvec(np.stack([np.zeros(f), np.zeros(f), yaw], 1)) * tilt).as_rotvec()

    params = BodyParams(phenotype=torch.as_tensor(np.tile(phenotype, (f, 1)), dtype=torch.float64),
                        bone_rotations=torch.as_tensor(rot), global_orient=torch.as_tensor(glob),
                        translation=torch.zeros(f, 3, dtype=torch.float64))
    with torch.no_grad():
        z_min = body.pose(params)[..., 2].min(dim=1).values.numpy()  # (F,)
    # feet on the floor: lift each frame by its lowest point (smoothed: the lowest vertex jumps between the feet)
    path[:, 2] = -gaussian_filter1d(z_min, sigma=max(1.0, 0.08 * fps), mode="nearest")
    return {"motion": motion, "bone_rotations": rot, "global_orient": glob, "translation": path,
            "key_times": key_t, "categories": cats}


def _params(phenotype, rot, glob, trans):
    from mgt.body import BodyParams

    f = len(rot)
    ph = np.asarray(phenotype, np.float64)
    return BodyParams(phenotype=torch.as_tensor(np.tile(ph, (f, 1)) if ph.ndim == 1 else ph, dtype=torch.float64),
                      bone_rotations=torch.as_tensor(rot, dtype=torch.float64),
                      global_orient=torch.as_tensor(glob, dtype=torch.float64),
                      translation=torch.as_tensor(trans, dtype=torch.float64))


def _clip_cameras(rng, points: np.ndarray, cfg: ClipConfig, kind: str) -> list:
    """One camera per frame framing ``points`` (F, k, 3) world points of every frame: a still camera, or one trucking
    sideways with minimum-jerk easing (shortened until every frame's points stay in the image)."""
    from mgt.render.camera import Camera, sample_camera

    f = len(points)
    base = sample_camera(rng, points.reshape(-1, 3), cfg.width, cfg.height, margin=(0.12, 0.22),
                         elevation_deg=(-5.0, 15.0), roll_deg=(-2.0, 2.0), offset=0.3)
    if kind == "still":
        return [base] * f
    travel = rng.uniform(*cfg.truck_m) * rng.choice([-1.0, 1.0])
    ease = smootherstep(np.arange(f) / max(f - 1, 1)) - 0.5
    for _ in range(8):
        cams = []
        for k in range(f):
            centre = base.center + base.R[0] * (travel * ease[k])  # along the camera's x axis
            cams.append(Camera(K=base.K, R=base.R, t=-base.R @ centre, width=cfg.width, height=cfg.height))
        if all(c.in_image(*c.project(p)).all() for c, p in zip(cams, points, strict=True)):
            return cams
        travel *= 0.5
    return [base] * f


# ---------------------------------------------------------------------------------------------------- one clip


def synthesize_clip(body, cfg: ClipConfig, seed: int, split: str, index: int, motion: str | None = None,
                    progress: bool = False) -> tuple[dict, dict, list]:
    """One clip: (arrays of ``CLIP_ARRAYS``, metadata, frames). Deterministic in (seed, split, index).

    ``frames`` is a list of per-frame dicts ``{"rgb": (H, W, 3) uint8, "mask": (H, W) bool}``.
    """
    from tqdm import tqdm

    from mgt.render.lighting import random_sh
    from mgt.render.materials import random_background, surface_albedo
    from mgt.render.raycast import render

    t0 = time.perf_counter()
    rng = clip_rng(seed, split, index)
    person = _ground_truth(body, cfg.person, rng)
    phenotype = person["params"].phenotype[0].numpy()
    offsets, labels, outfit = person["offsets"], person["labels"], person["outfit"]
    m = sample_motion(body, rng, phenotype, cfg, motion)
    f = int(cfg.frames)
    gt = _params(phenotype, m["bone_rotations"], m["global_orient"], m["translation"])
    with torch.no_grad():
        gt_body = body.pose(gt).numpy()
        clothed = body.pose(gt, rest_offsets=torch.from_numpy(offsets)).numpy()
    kind = str(rng.choice(cfg.cameras))
    cams = _clip_cameras(rng, clothed[:, ::7], cfg, kind)
    centres = np.stack([c.center for c in cams])
    est = estimator_error_sequence(body, gt, rng, cfg.estimator, cfg.temporal, camera_center=centres)
    with torch.no_grad():
        est_body = body.pose(est).numpy()
    reg = body.keypoint_regressor()
    albedo = surface_albedo(body.template_vertices + offsets, labels, rng, faces=body.faces)
    sh = random_sh(rng)
    background = random_background(rng, cfg.height, cfg.width)
    t1 = time.perf_counter()
    frames = []
    for k in tqdm(range(f), unit="frame", desc=f"render {clip_name(index)}", disable=not progress, leave=False):
        shot = render(clothed[k], body.faces, cams[k], vertex_colors=albedo, sh=sh, background=background,
                      supersample=cfg.supersample)
        frames.append({"rgb": shot.rgb, "mask": shot.mask})
    t2 = time.perf_counter()
    arrays = {
        "gt_vertices": clothed.astype(np.float32),
        "gt_body_vertices": gt_body.astype(np.float32),
        "gt_joints": np.einsum("kn,fnc->fkc", reg, gt_body).astype(np.float32),
        "est_vertices": est_body.astype(np.float32),
        "est_joints": np.einsum("kn,fnc->fkc", reg, est_body).astype(np.float32),
        "gt_phenotype": phenotype.astype(np.float64),
        "gt_bone_rotations": m["bone_rotations"], "gt_global_orient": m["global_orient"],
        "gt_translation": m["translation"],
        "K": np.stack([c.K for c in cams]), "R": np.stack([c.R for c in cams]), "t": np.stack([c.t for c in cams]),
        "labels": labels.astype(np.int8), "fps": np.float64(cfg.fps),
    }
    for key in ("phenotype", "bone_rotations", "global_orient", "translation"):
        arrays["est_" + key] = getattr(est, key).detach().numpy().astype(np.float64)
    meta = {"index": int(index), "name": clip_name(index), "frames": f, "fps": float(cfg.fps),
            "width": cfg.width, "height": cfg.height, "motion": m["motion"], "camera": kind,
            "key_times": [round(float(x), 4) for x in m["key_times"]], "key_categories": m["categories"],
            "outfit": outfit, "seconds": {"motion": round(t1 - t0, 3), "render": round(t2 - t1, 3)}}
    return arrays, meta, frames


def _body_line(k: int, arrays: dict, prefix: str, body_model: str) -> str:
    ph = arrays[prefix + "phenotype"]
    return json.dumps({"frame": k, "body_model": body_model,
                       "phenotype": np.round(ph[k] if ph.ndim == 2 else ph, 7).tolist(),
                       "bone_rotations": np.round(arrays[prefix + "bone_rotations"][k], 7).tolist(),
                       "global_orient": np.round(arrays[prefix + "global_orient"][k], 7).tolist(),
                       "translation": np.round(arrays[prefix + "translation"][k], 7).tolist()})


def _camera_dict(arrays: dict, k: int, width: int, height: int) -> dict:
    return {"K": arrays["K"][k].tolist(), "R": arrays["R"][k].tolist(), "t": arrays["t"][k].tolist(),
            "width": int(width), "height": int(height)}


def write_video(path: Path, frames: list, fps: float) -> Path:
    """``frames`` ((H, W, 3) uint8 RGB each) as an mp4v video at ``fps``, atomically."""
    import cv2

    from mgt.io import opencv_path

    def write(tmp):
        h, w = frames[0].shape[:2]
        with opencv_path(Path(tmp)) as name:
            writer = cv2.VideoWriter(name, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
            if not writer.isOpened():
                raise ValueError(f"{path}: OpenCV cannot write MP4 (mp4v) files here")
            for fr in frames:
                writer.write(cv2.cvtColor(fr, cv2.COLOR_RGB2BGR))
            writer.release()

    return atomic_write(path, write)


def write_clip(folder: Path, arrays: dict, meta: dict, frames: list, body_model: str,
               gt_bodies: bool = True) -> Path:
    """Write one clip's files into ``folder`` (see the module docstring); returns ``folder``."""
    from mgt.io import write_image

    folder.mkdir(parents=True, exist_ok=True)
    write_video(folder / "video.mp4", [fr["rgb"] for fr in frames], meta["fps"])
    for k, fr in enumerate(frames):
        write_image(folder / "masks" / f"{k:06d}.png", fr["mask"].astype(np.uint8) * 255)
    f, w, h = meta["frames"], meta["width"], meta["height"]
    lines = "\n".join(_body_line(k, arrays, "est_", body_model) for k in range(f)) + "\n"
    atomic_write(folder / "bodies.jsonl", lambda tmp: Path(tmp).write_text(lines))
    if gt_bodies:  # the GT body per frame, in the same format (an upper bound for --bodies runs)
        lines = "\n".join(_body_line(k, arrays, "gt_", body_model) for k in range(f)) + "\n"
        atomic_write(folder / "gt_bodies.jsonl", lambda tmp: Path(tmp).write_text(lines))
    cams = "\n".join(json.dumps({"frame": k, **_camera_dict(arrays, k, w, h)}) for k in range(f)) + "\n"
    atomic_write(folder / "cameras.jsonl", lambda tmp: Path(tmp).write_text(cams))
    if meta["camera"] == "still":
        text = json.dumps(_camera_dict(arrays, 0, w, h))
        atomic_write(folder / "camera.json", lambda tmp: Path(tmp).write_text(text))
    atomic_write(folder / "gt.npz", lambda tmp: np.savez(tmp, **arrays))
    text = json.dumps(meta, indent=2)
    atomic_write(folder / "clip.json", lambda tmp: Path(tmp).write_text(text))
    return folder


# ---------------------------------------------------------------------------------------------------- a split


def list_clips(split_dir: str | Path) -> list[Path]:
    """The finished clip folders of a split (``clip_NNNNN`` with a ``clip.json``), in index order."""
    d = Path(split_dir)
    if not d.is_dir():
        return []
    return sorted(p for p in d.iterdir() if p.is_dir() and p.name.startswith("clip_") and "." not in p.name
                  and (p / "clip.json").is_file())


def generate_clips(root: str | Path, split: str, count: int, seed: int, cfg: ClipConfig | None = None,
                   progress: bool = True) -> dict:
    """Generate (or resume) ``count`` clips of ``split`` under ``root``; returns the split's manifest.

    Finished clips are skipped; an interrupted clip (``clip_NNNNN.partial/``) is made again. The manifest
    (``ROOT/SPLIT/manifest.json``, atomic) is written first with the run's settings (``"complete": false``) and again
    at the end with the clip list; a rerun with other settings into the same folder is refused.
    """
    from tqdm import tqdm

    from mgt.body import get_body_model

    cfg = ClipConfig() if cfg is None else cfg
    if not isinstance(cfg, ClipConfig):
        raise ValueError(f"cfg: expected a ClipConfig, got {type(cfg).__name__}")
    if isinstance(count, bool) or int(count) < 1:
        raise ValueError(f"--count must be >= 1, got {count}")
    split_dir = Path(root) / split
    split_dir.mkdir(parents=True, exist_ok=True)
    manifest_path = split_dir / "manifest.json"
    body = get_body_model(cfg.body_model)
    settings = {"kind": "clips", "seed": int(seed), "config": to_dict(cfg), "version": CLIP_VERSION,
                "template_hash": body.template_hash(), "body_model": cfg.body_model}
    if manifest_path.exists():
        old = read_manifest(manifest_path)
        differ = [k for k in ("kind", "seed", "config", "version", "template_hash") if old.get(k) != settings[k]]
        if differ:
            raise ValueError(f"{manifest_path}: existing clips were made with other settings ({', '.join(differ)} "
                             "differ); use another folder")
    atomic_write(manifest_path, lambda tmp: Path(tmp).write_text(json.dumps(
        {**settings, "split": split, "count": int(count), "complete": False}, indent=2)))
    for p in split_dir.glob("clip_*.partial"):
        shutil.rmtree(p, ignore_errors=True)
        log.info("removed the unfinished clip %s", p)
    done = {p.name for p in list_clips(split_dir)}
    todo = [i for i in range(int(count)) if clip_name(i) not in done]
    if todo:
        per_clip = cfg.frames * (3 * body.n_vertices * 12 + cfg.width * cfg.height + 2048) + (8 << 20)
        require_free_space(split_dir, 2 * per_clip, "a clip", "free some space (finished clips are kept) and rerun")
    t0 = time.perf_counter()
    bar = tqdm(total=int(count), initial=int(count) - len(todo), unit="clip", desc=f"clips {split}",
               disable=not progress)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # results must not depend on the thread count (float reduction order)
    try:
        for i in todo:
            arrays, meta, frames = synthesize_clip(body, cfg, seed, split, i, progress=progress)
            part = split_dir / f"{clip_name(i)}.partial"
            shutil.rmtree(part, ignore_errors=True)
            write_clip(part, arrays, meta, frames, cfg.body_model)
            part.rename(split_dir / clip_name(i))
            bar.update(1)
    finally:
        torch.set_num_threads(threads)
        bar.close()
    clips = list_clips(split_dir)
    manifest = {**settings, "split": split, "count": int(count), "complete": True,
                "clips": [{"name": p.name, **{k: json.loads((p / "clip.json").read_text())[k]
                                               for k in ("frames", "motion", "camera")}} for p in clips],
                "bytes": int(sum(f.stat().st_size for p in clips for f in p.rglob("*") if f.is_file())),
                "last_run": {"generated": len(todo), "seconds": round(time.perf_counter() - t0, 2)}}
    atomic_write(manifest_path, lambda tmp: Path(tmp).write_text(json.dumps(manifest, indent=2)))
    return manifest


def load_clip(folder: str | Path) -> dict:
    """A clip's ``gt.npz`` arrays and ``clip.json`` metadata (key ``meta``); ValueError naming the file if absent."""
    folder = Path(folder)
    for name in ("gt.npz", "clip.json"):
        if not (folder / name).is_file():
            raise ValueError(f"{folder}: not a clip folder (no {name}); make clips with `mgt generate --clips`")
    with np.load(folder / "gt.npz") as data:
        out = {k: data[k] for k in data.files}
    out["meta"] = json.loads((folder / "clip.json").read_text())
    return out


# ---------------------------------------------------------------------------------------------------- crossing


def crossing_clip(out_dir: str | Path, frames: int = 40, fps: float = 25.0, width: int = 256, height: int = 256,
                  seed: int = 0, body=None, supersample: int = 1) -> dict:
    """Two people walking past each other across the image, the nearer one hiding the farther one for a few frames.

    Writes into ``out_dir``: ``video.mp4``, ``camera.json`` (a still camera), ``masks_a/`` and ``masks_b/`` (each
    person's *visible* pixels per frame), ``bodies_a.jsonl`` / ``bodies_b.jsonl`` (each person's GT body per frame),
    ``gt.npz`` (``vertices_a`` / ``vertices_b`` F x n x 3 float32 clothed meshes, ``box_a`` / ``box_b`` F x 4 image
    boxes of the whole person (x0, y0, x1, y1; visible or not), ``visible_a`` / ``visible_b`` F visible pixel
    counts) and ``clip.json``. Person ``a`` starts on the left of the image and walks right, nearer the camera;
    ``b`` starts on the right, farther away.

    Returns:
        dict with ``folder``, ``frames``, ``occluded_frames`` (frames where b shows less than half its pixels),
        ``start_a`` / ``start_b`` (frame-0 box centres, pixels).
    """
    from mgt.body import get_body_model
    from mgt.render.camera import Camera
    from mgt.render.lighting import random_sh
    from mgt.render.materials import random_background, surface_albedo
    from mgt.render.raycast import render

    body = get_body_model("anny") if body is None else body
    out = Path(out_dir)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), CLIP_STREAM, 2]))
    cfg = ClipConfig(frames=frames, fps=fps, width=width, height=height, motions=("walk",))
    times = np.arange(frames) / fps
    people = []
    for side, (x0, y0, direction) in enumerate(((-1.2, -0.6, 1.0), (1.2, 0.6, -1.0))):
        person = _ground_truth(body, GenerateConfig(), rng)
        ph = person["params"].phenotype[0].numpy()
        m = sample_motion(body, rng, ph, cfg, "walk")
        yaw = np.full(frames, np.pi / 2 if direction > 0 else -np.pi / 2)  # facing +X / -X (yaw 0 faces -Y)
        glob = Rotation.from_rotvec(np.stack([np.zeros(frames), np.zeros(frames), yaw], 1)).as_rotvec()
        speed = 2.4 / max(times[-1], 1e-9)  # each crosses 2.4 m in the clip
        trans = np.stack([x0 + direction * speed * times, np.full(frames, y0), m["translation"][:, 2]], 1)
        params = _params(ph, m["bone_rotations"], glob, trans)
        with torch.no_grad():
            verts = body.pose(params, rest_offsets=torch.from_numpy(person["offsets"])).numpy()
        albedo = surface_albedo(body.template_vertices + person["offsets"], person["labels"], rng, faces=body.faces)
        people.append({"params": params, "vertices": verts, "albedo": albedo, "side": side})
    cam = Camera.look_at(eye=(0.0, -5.0, 1.1), target=(0.0, 0.0, 0.9), fov_deg=45.0, width=width, height=height)
    sh, background = random_sh(rng), random_background(rng, height, width)
    faces = np.asarray(body.faces, np.int64)
    nf = len(faces)
    rgb, visible, boxes, masks = [], {"a": [], "b": []}, {"a": [], "b": []}, {"a": [], "b": []}
    for k in range(frames):
        v = np.concatenate([people[0]["vertices"][k], people[1]["vertices"][k]])
        shot = render(v, np.concatenate([faces, faces + body.n_vertices]), cam,
                      vertex_colors=np.concatenate([people[0]["albedo"], people[1]["albedo"]]), sh=sh,
                      background=background, supersample=supersample)
        rgb.append(shot.rgb)
        for name, lo in (("a", 0), ("b", nf)):
            mk = (shot.face_id >= lo) & (shot.face_id < lo + nf)
            masks[name].append(mk)
            visible[name].append(int(mk.sum()))
            uv, _ = cam.project(people[0 if name == "a" else 1]["vertices"][k])
            boxes[name].append([*uv.min(0), *uv.max(0)])
    from mgt.io import write_image

    out.mkdir(parents=True, exist_ok=True)
    write_video(out / "video.mp4", rgb, fps)
    for name in ("a", "b"):
        for k, mk in enumerate(masks[name]):
            write_image(out / f"masks_{name}" / f"{k:06d}.png", mk.astype(np.uint8) * 255)
        p = people[0 if name == "a" else 1]["params"]
        arr = {f"x_{key}": getattr(p, key).numpy() for key in ("phenotype", "bone_rotations", "global_orient",
                                                                "translation")}
        lines = "\n".join(_body_line(k, arr, "x_", body.name) for k in range(frames)) + "\n"
        atomic_write(out / f"bodies_{name}.jsonl", lambda tmp, text=lines: Path(tmp).write_text(text))
    atomic_write(out / "camera.json", lambda tmp: Path(tmp).write_text(json.dumps(cam.to_dict())))
    arrays = {"vertices_a": people[0]["vertices"].astype(np.float32), "vertices_b": people[1]["vertices"].astype(
        np.float32), "box_a": np.array(boxes["a"]), "box_b": np.array(boxes["b"]),
        "visible_a": np.array(visible["a"]), "visible_b": np.array(visible["b"]), "fps": np.float64(fps)}
    atomic_write(out / "gt.npz", lambda tmp: np.savez(tmp, **arrays))
    full_b = max(visible["b"]) or 1
    occluded = [k for k in range(frames) if visible["b"][k] < 0.5 * full_b]
    info = {"folder": str(out), "frames": frames, "fps": fps, "occluded_frames": occluded,
            "start_a": [float(np.mean(boxes["a"][0][0::2])), float(np.mean(boxes["a"][0][1::2]))],
            "start_b": [float(np.mean(boxes["b"][0][0::2])), float(np.mean(boxes["b"][0][1::2]))]}
    atomic_write(out / "clip.json", lambda tmp: Path(tmp).write_text(json.dumps(info, indent=2)))
    return info


__all__ = ["CAMERAS", "CLIP_ARRAYS", "MOTIONS", "ClipConfig", "crossing_clip", "ease_keys", "generate_clips",
           "list_clips", "load_clip", "sample_motion", "smootherstep", "synthesize_clip", "write_clip"]
