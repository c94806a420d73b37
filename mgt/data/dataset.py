"""Torch datasets over generated shards, with augmentation hooks that keep the camera consistent."""

from __future__ import annotations

import bisect
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from mgt.data.shards import Shard, list_shards

# Fields returned by ShardDataset (tensor dtype after conversion).
VERTEX_FIELDS = ("gt_vertices", "gt_body_vertices", "est_body_vertices", "dr_gt", "dr_est")


@dataclass
class Augment:
    """Training-time augmentation of a sample; all off by default.

    Attributes:
        brightness, contrast, saturation: maximum relative change (uniform in [-x, x]).
        hue: maximum channel-mixing rotation in radians about the grey axis.
        crop_scale: maximum zoom factor change (crop of size ``side / s`` for s in [1, 1 + crop_scale]),
            resized back; ``K`` is updated so that projections stay exact.
        shift: maximum crop-centre offset as a fraction of the image side.
        blur: maximum Gaussian blur sigma in pixels (uniform in [0, blur]; a soft or out-of-focus photo).
        noise: maximum standard deviation of additive Gaussian pixel noise, in [0, 1] image units (uniform in
            [0, noise], per pixel and channel; sensor noise).
        jpeg: lowest JPEG quality (uniform integer in [jpeg, 95]; 0: off): compression artefacts.
        mask_jitter: maximum change of the mask's outline in pixels (erosion or dilation by a disc of radius
            uniform in [-mask_jitter, mask_jitter]): a detected mask is never the render's exact outline.
    Photometric changes apply in this order after the crop: colour, blur, noise, JPEG; only ``image`` and
    ``mask`` change.
    """

    brightness: float = 0.0
    contrast: float = 0.0
    saturation: float = 0.0
    hue: float = 0.0
    crop_scale: float = 0.0
    shift: float = 0.0
    blur: float = 0.0
    noise: float = 0.0
    jpeg: int = 0
    mask_jitter: float = 0.0

    def __post_init__(self):
        for name in ("brightness", "contrast", "saturation", "hue", "crop_scale", "shift", "blur", "noise",
                     "mask_jitter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"augment.{name} must be a finite number >= 0, got {v!r}")
        j = self.jpeg
        if isinstance(j, bool) or not isinstance(j, int) or not (j == 0 or 1 <= j <= 95):
            raise ValueError(f"augment.jpeg must be 0 (off) or a JPEG quality in [1, 95], got {self.jpeg!r}")

    def __call__(self, sample: dict, rng: np.random.Generator) -> dict:
        sample = color_jitter(sample, rng, self)
        if self.crop_scale > 0 or self.shift > 0:
            sample = crop_and_scale(sample, rng, self.crop_scale, self.shift)
        if self.blur or self.noise or self.jpeg:
            sample = degrade(sample, rng, self.blur, self.noise, self.jpeg)
        if self.mask_jitter and "mask" in sample:
            sample = jitter_mask(sample, rng, self.mask_jitter)
        return sample


def color_jitter(sample: dict, rng: np.random.Generator, aug: Augment) -> dict:
    """Brightness / contrast / saturation / hue changes of ``sample["image"]`` (H, W, 3) uint8."""
    if not (aug.brightness or aug.contrast or aug.saturation or aug.hue):
        return sample
    img = sample["image"].astype(np.float32) / 255.0
    img = img * (1 + rng.uniform(-aug.brightness, aug.brightness))
    mean = img.mean()
    img = (img - mean) * (1 + rng.uniform(-aug.contrast, aug.contrast)) + mean
    grey = img.mean(axis=2, keepdims=True)
    img = (img - grey) * (1 + rng.uniform(-aug.saturation, aug.saturation)) + grey
    if aug.hue:
        a = rng.uniform(-aug.hue, aug.hue)
        axis = np.ones(3) / np.sqrt(3.0)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rot = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
        img = img @ rot.T.astype(np.float32)
    out = dict(sample)
    out["image"] = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    return out


colour_jitter = color_jitter  # the earlier spelling, kept for existing callers


def degrade(sample: dict, rng: np.random.Generator, blur: float, noise: float, jpeg: int) -> dict:
    """A photograph's defects on ``sample["image"]`` (H, W, 3) uint8: Gaussian blur (sigma uniform in
    [0, blur] px), additive Gaussian noise (std uniform in [0, noise], image units in [0, 1]) and JPEG
    compression (quality uniform in [jpeg, 95]; 0: none). Each draw is made whether or not its effect is on,
    so turning one on does not change the others' random numbers."""
    import cv2

    sigma = rng.uniform(0.0, blur)
    std = rng.uniform(0.0, noise)
    quality = int(rng.integers(jpeg, 96)) if jpeg else 0
    img = sample["image"]
    if sigma > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT)
    if std > 0:
        noisy = img.astype(np.float32) + rng.normal(0.0, std * 255.0, size=img.shape).astype(np.float32)
        img = np.clip(noisy + 0.5, 0, 255).astype(np.uint8)
    if quality:
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img), [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).reshape(img.shape)
    out = dict(sample)
    out["image"] = img
    return out


def jitter_mask(sample: dict, rng: np.random.Generator, max_px: float) -> dict:
    """Erode or dilate ``sample["mask"]`` (H, W) by a disc of radius r uniform in [-max_px, max_px] pixels
    (r > 0 grows the mask; |r| < 0.5 leaves it as it is); the dtype is kept."""
    import cv2

    r = rng.uniform(-max_px, max_px)
    k = int(round(abs(r)))
    if k == 0:
        return sample
    src = sample["mask"]
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    m = (np.asarray(src) > 0.5).astype(np.uint8)
    m = cv2.dilate(m, kernel) if r > 0 else cv2.erode(m, kernel)
    out = dict(sample)
    out["mask"] = m.astype(src.dtype)
    return out


def crop_and_scale(sample: dict, rng: np.random.Generator, crop_scale: float, shift: float) -> dict:
    """Crop a window of ``side / s`` pixels, resize it back to the image size, and update ``K``.

    Pixel centres are at integer coordinates, so the image spans ``[-0.5, w - 0.5]``. With the window's left
    edge at ``ex`` (top edge ``ey``), an input coordinate maps to ``u' = s (u - ex) - 0.5``; the same affine
    map applied to ``K`` keeps every projection exact: ``K' = A K`` with ``A = [[s, 0, -s ex - 0.5],
    [0, s, -s ey - 0.5], [0, 0, 1]]``.
    """
    import cv2

    h, w = sample["image"].shape[:2]
    s = 1.0 + rng.uniform(0.0, crop_scale)
    ex = -0.5 + (w - w / s) / 2 + rng.uniform(-shift, shift) * w
    ey = -0.5 + (h - h / s) / 2 + rng.uniform(-shift, shift) * h
    a = np.array([[s, 0.0, -s * ex - 0.5], [0.0, s, -s * ey - 0.5]])
    out = dict(sample)
    out["image"] = cv2.warpAffine(sample["image"], a, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    for key in ("mask", "normal", "depth"):
        if key in sample:
            src = sample[key]
            warped = cv2.warpAffine(src.astype(np.float32), a, (w, h), flags=cv2.INTER_NEAREST,
                                    borderMode=cv2.BORDER_CONSTANT)
            out[key] = warped.astype(src.dtype)
    out["K"] = np.vstack([a, [0.0, 0.0, 1.0]]) @ sample["K"]
    return out


class GroundTruthBodyInput:
    """With probability ``prob``, make a sample's input body the unclothed ground-truth body.

    The network then learns from inputs without pose or shape error too (it must add clothing and no
    roughness), besides the simulated estimates. ``dr_est`` becomes the GT body's DR (encoded with the
    estimate's DR as the rotation-branch guide, like ``dr_gt``, so input and target stay on one branch)
    and ``est_body_vertices`` the GT body (its centroid is the rebuild's translation).

    Args:
        prob: probability in [0, 1] per sample (and epoch).
        ref_vertices: (n, 3) template vertices; faces: (m, 3) template faces.
    """

    def __init__(self, prob: float, ref_vertices, faces):
        self.prob = self.check_prob(prob)
        self.ref = np.asarray(ref_vertices, dtype=np.float64)
        self.faces = np.asarray(faces)

    @staticmethod
    def check_prob(prob) -> float:
        """``prob`` as a float, or a ValueError naming ``gt_body_prob`` (its setting in ``TrainConfig``)."""
        if isinstance(prob, bool) or not isinstance(prob, (int, float)) or not 0.0 <= prob <= 1.0:
            raise ValueError(f"gt_body_prob must be a number in [0, 1], got {prob!r}")
        return float(prob)

    def __call__(self, sample: dict, rng: np.random.Generator) -> dict:
        if rng.uniform() >= self.prob:
            return sample
        from mesh_ops.deformation import encode

        body = np.asarray(sample["gt_body_vertices"], dtype=np.float64)
        out = dict(sample)
        out["dr_est"] = encode(self.ref, self.faces, body, guide=sample["dr_est"]).astype(np.float32)
        out["est_body_vertices"] = body.astype(np.float32)
        return out


class ShardDataset(Dataset):
    """Samples of one generated split, read lazily from memory-mapped shards.

    Args:
        root: data folder given to ``mgt generate``; split: e.g. "train".
        augment: optional ``Augment`` (or any callable (sample, rng) -> sample) applied on the fly.
        seed: base seed of the augmentation random numbers (sample i uses SeedSequence([seed, i, epoch])).
        input_body: optional callable (sample, rng) -> sample that changes the input body (e.g.
            ``GroundTruthBodyInput``), applied before ``augment`` with its own random numbers
            (SeedSequence([seed, i, epoch, 1])), so turning it on leaves the augmentation's draws as they were.
    Each item is a dict of tensors: ``image`` (3, H, W) float in [0, 1], ``mask`` (1, H, W), ``normal``
    (3, H, W) in [-1, 1], ``depth`` (1, H, W), ``K``/``R`` (3, 3), ``t`` (3,), the vertex fields
    ``VERTEX_FIELDS`` (n, 3) / (n, 9) float32, ``labels`` (n,), body parameters, and ``index``.
    """

    def __init__(self, root: str | Path, split: str, augment=None, seed: int = 0, input_body=None):
        self.root, self.split = Path(root), split
        split_dir = self.root / split
        if not split_dir.is_dir():
            raise FileNotFoundError(f"no split folder {split_dir} (run `mgt generate {root} --split {split}`)")
        self.shards = [Shard(p) for p in list_shards(split_dir)]
        if not self.shards:
            raise ValueError(f"{split_dir}: no complete shards")
        self.offsets = np.cumsum([0] + [len(s) for s in self.shards])
        manifest = split_dir / "manifest.json"
        self.manifest = None
        if manifest.exists():
            try:
                self.manifest = json.loads(manifest.read_text())
            except (ValueError, UnicodeDecodeError) as exc:
                raise ValueError(f"{manifest}: unreadable manifest ({exc})") from None
            if not isinstance(self.manifest, dict):
                raise ValueError(f"{manifest}: not a JSON object")
        self.augment = augment
        self.input_body = input_body
        self.seed = seed
        self.epoch = 0
        self.defects = check_images(self.shards)  # [(shard path, sample, why)], each warned about once here

    def __len__(self) -> int:
        return int(self.offsets[-1])

    @property
    def body_model(self) -> str:
        """The name of the body model the split was generated with (``anny`` when its manifest does not say)."""
        return (self.manifest or {}).get("body_model", "anny")

    def raw(self, i: int) -> dict:
        """Sample ``i`` as numpy arrays (no augmentation), with ``meta``."""
        if not 0 <= i < len(self):
            raise IndexError(f"index {i} out of range [0, {len(self)})")
        s = bisect.bisect_right(self.offsets, i) - 1
        return self.shards[s].get(i - int(self.offsets[s]))

    def __getitem__(self, i: int) -> dict:
        return self.item(i, self.epoch)

    def item(self, i: int, epoch: int = 0) -> dict:
        """Sample ``i`` as tensors, augmented with random numbers seeded by (seed, i, epoch)."""
        sample = self.raw(i)
        meta = sample.pop("meta")
        if self.input_body is not None:
            sample = self.input_body(sample, np.random.default_rng(np.random.SeedSequence([self.seed, i, epoch, 1])))
        if self.augment is not None:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, i, epoch]))
            sample = self.augment(sample, rng)
        return to_tensors(sample, index=meta.get("index", i))


def check_images(shards) -> list[tuple[str, str, str]]:
    """Warn (``logging``) about every sample whose image is blank or partly blank (``Shard.image_defects``),
    naming its shard and sample; returns ``[(shard path, sample name, why)]``."""
    import logging

    found = [(str(sh.path), sh.sample_name(i), why) for sh in shards for i, why in sh.image_defects()]
    log = logging.getLogger(__name__)
    for path, sample, why in found[:10]:
        log.warning("%s: %s: %s; training or evaluating on it is meaningless (regenerate the shard or remove it)",
                    path, sample, why)
    if len(found) > 10:
        log.warning("... and %d more damaged images in %s", len(found) - 10, Path(found[0][0]).parent)
    return found


def to_tensors(sample: dict, index: int = 0) -> dict:
    """Convert a numpy sample to the tensors described in ``ShardDataset``."""
    out = {"index": torch.tensor(index)}
    for key, val in sample.items():
        if key == "image":
            out[key] = torch.from_numpy(np.ascontiguousarray(val)).permute(2, 0, 1).float() / 255.0
        elif key == "mask":
            out[key] = torch.from_numpy(np.ascontiguousarray(val)).float()[None]
        elif key == "normal":
            out[key] = torch.from_numpy(np.ascontiguousarray(val)).permute(2, 0, 1).float() / 127.0
        elif key == "depth":
            out[key] = torch.from_numpy(np.ascontiguousarray(val).astype(np.float32))[None]
        elif key == "labels":
            out[key] = torch.from_numpy(np.ascontiguousarray(val)).long()
        else:
            arr = np.ascontiguousarray(val)
            out[key] = torch.from_numpy(arr.astype(np.float32) if arr.dtype == np.float16 else arr)
    return out
