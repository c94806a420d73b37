"""Python API: reconstruct clothed meshes in the template topology from images and body estimates.

    >>> import mgt
    >>> rec = mgt.Reconstructor.from_pretrained()          # the shipped weights
    >>> out = rec.reconstruct("photo.png", "body.json")     # camera: a field-of-view guess
    >>> out.vertices.shape, out.faces.shape                 # ((13348, 3), (26692, 3)) for the Anny template
    >>> out.save("outputs/photo", image="photo.png")        # OBJ, PLY, GLB, overlay PNG, report JSON

The network sees a square crop of ``input_size`` pixels around the projected body (the body fills
``BODY_FILL`` of its side, as in the training renders); the camera intrinsics follow the crop exactly, so the
output lives in the coordinates of the given body and camera. Input formats: ``mgt.inference.inputs`` and
``docs/formats.md``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mgt.inference.inputs import body_vertices, check_body_in_view, check_body_on_mask, read_camera
from mgt.io import read_image, read_mask
from mgt.render.camera import Camera

INPUT_SIZE = 256  # side of the network's input crop (the training renders' size)
OVERLAY_MAX_SIDE = 2048  # the overlay PNG of a larger image is written at this longer side
BODY_FILL = 0.85  # fraction of the crop side the body's projection spans (training: 80-90 %)


@dataclass
class Reconstruction:
    """One reconstructed mesh.

    Attributes:
        vertices: (n, 3) float64 final mesh, world (body/camera) coordinates; faces: (m, 3) template faces.
        blocks: list over the network's blocks of (n, 3) meshes (the last equals ``vertices``).
        body_vertices: (n, 3) the input body estimate.
        camera: the ``Camera`` of the input image; crop_K: (3, 3) intrinsics of the network's crop.
        visible: (n,) bool, body vertices that project inside the crop.
        timings: seconds per stage (``body``, ``encode``, ``network``, ``total``; ``refine`` when refined).
        network_vertices: (n, 3) the network's output before the fit / refinement (None: neither ran).
        refine_info: losses before/after and pixels of the refinement (None: not refined).
        fit_info: the fit-to-image report (``mgt.fitting.image_fit``: IoU before/after, accepted, reason;
            None: no mask, or ``fit=False``).
        photo: the photo front end's report (``mgt.inference.photo``; None: a body estimate was given);
        photo_inputs: what it detected and fitted (people, body params, keypoints, mask), not saved in the report.
        verdict: how sure the output is (``mgt.inference.verdict``): "verdict", "reasons", "figures".
    """

    vertices: np.ndarray
    faces: np.ndarray
    blocks: list[np.ndarray]
    body_vertices: np.ndarray
    camera: Camera
    crop_K: np.ndarray
    visible: np.ndarray
    timings: dict = field(default_factory=dict)
    network_vertices: np.ndarray | None = None
    refine_info: dict | None = None
    fit_info: dict | None = None
    photo: dict | None = None
    photo_inputs: dict | None = field(default=None, repr=False)
    verdict: dict | None = None  # ``mgt.inference.verdict.judge``: "verdict" (ok / doubtful / failed), "reasons"

    def vertex_colors(self, image, mask=None) -> np.ndarray:
        """(n, 3) float colours in [0, 1] sampled from ``image`` (path or array) where vertices are visible, inside
        ``mask`` when given. See ``mgt.inference.colors``."""
        img = read_image(image)
        return self._vertex_colors(img, read_mask(mask, img.shape[:2]))

    def _vertex_colors(self, img: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
        from mgt.inference.colors import vertex_colors_from_image

        return vertex_colors_from_image(self.vertices, self.faces, self.camera, img, mask)

    def save(self, out_dir: str | Path, image=None, mask=None, formats=("obj", "ply", "glb"),
             overlay: bool = True, stem: str = "reconstruction") -> dict[str, Path]:
        """Write the mesh (vertex colours from ``image`` when given), an overlay PNG and a report JSON.

        ``image`` / ``mask``: paths or arrays (read here). Each file is written atomically; returns {kind: path}.
        """
        img = read_image(image) if image is not None else None
        m = read_mask(mask, img.shape[:2]) if img is not None else None
        return self.save_arrays(out_dir, img, m, formats=formats, overlay=overlay, stem=stem)

    def save_arrays(self, out_dir: str | Path, image: np.ndarray | None = None, mask: np.ndarray | None = None,
                    formats=("obj", "ply", "glb"), overlay: bool = True,
                    stem: str = "reconstruction") -> dict[str, Path]:
        """``save`` with the image (H, W, 3) uint8 and mask (H, W) bool already read (``mgt.io.read_image`` /
        ``read_mask``)."""
        from concurrent.futures import ThreadPoolExecutor

        from mgt.inference.export import save_colored_mesh
        from mgt.io import atomic_write, remove_stale_temporaries, write_image
        from mgt.render.views import overlay_image

        out_dir = Path(out_dir)
        for fmt in formats:
            if fmt not in ("obj", "ply", "glb"):
                raise ValueError(f"formats: unknown mesh format {fmt!r} (obj, ply, glb)")
        remove_stale_temporaries(out_dir)
        t0 = time.perf_counter()
        with ThreadPoolExecutor(max_workers=1) as pool:
            # the overlay's ray casting releases the interpreter lock: rendered beside the colours and mesh files
            over = (pool.submit(overlay_image, image, self.vertices, self.faces, self.camera,
                                max_side=OVERLAY_MAX_SIDE) if overlay and image is not None else None)
            colors = self._vertex_colors(image, mask) if image is not None else None
            files = {fmt: save_colored_mesh(out_dir / f"{stem}.{fmt}", self.vertices, self.faces, colors)
                     for fmt in formats}
            files["body"] = save_colored_mesh(out_dir / "body_estimate.obj", self.body_vertices, self.faces)
            if over is not None:
                files["overlay"] = write_image(out_dir / f"{stem}_overlay.png", over.result())
        t_save = time.perf_counter() - t0
        report = {"vertices": len(self.vertices), "faces": len(self.faces), "timings_s": {**self.timings,
                  "save": t_save}, "camera": self.camera.to_dict(), "files": {k: str(v) for k, v in files.items()}}
        if self.fit_info is not None:
            report["fit"] = {k: v for k, v in self.fit_info.items() if k != "state"}
        if self.photo is not None:
            report["photo"] = self.photo
        if self.verdict is not None:
            report["verdict"] = self.verdict
        files["report"] = atomic_write(out_dir / f"{stem}.json",
                                       lambda tmp: Path(tmp).write_text(json.dumps(report, indent=2)))
        return files


def crop_to_body(image: np.ndarray, camera: Camera, vertices: np.ndarray, size: int = INPUT_SIZE,
                 fill: float = BODY_FILL) -> tuple[np.ndarray, np.ndarray]:
    """Square crop around the projected body, resized to ``size``, and the intrinsics that go with it.

    Args:
        image: (H, W, 3) uint8; camera: its Camera; vertices: (n, 3) world body vertices.
    Returns:
        crop (size, size, 3) uint8 and K (3, 3): projecting with K (and the camera's R, t) lands on the crop.
    Raises:
        ValueError: if part of the body is behind the camera.
    """
    uv, z = camera.project(vertices)
    if not (z > 1e-6).all():
        raise ValueError("body: part of the body is behind the camera (check the body translation and camera)")
    lo, hi = uv.min(0), uv.max(0)
    side = max(float((hi - lo).max()) / fill, 8.0)
    cx, cy = (lo + hi) / 2
    ex, ey = cx - side / 2, cy - side / 2  # window edges in the frame where pixel i spans [i - 0.5, i + 0.5]
    s = size / side
    a = np.array([[s, 0.0, -s * ex - 0.5], [0.0, s, -s * ey - 0.5]])
    return warp_crop(image, a, size), np.vstack([a, [0.0, 0.0, 1.0]]) @ camera.K


def warp_crop(image: np.ndarray, a: np.ndarray, size: int, nearest: bool = False) -> np.ndarray:
    """The (size, size) crop of ``image`` under the image -> crop pixel map ``a`` (2, 3) (scale + shift).

    Images are area-averaged when shrunk and bilinear otherwise, with replicated borders; ``nearest`` (masks)
    picks pixels and fills outside with 0.
    """
    import cv2

    if nearest:
        return cv2.warpAffine(image, a, (size, size), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
    return cv2.warpAffine(image, a, (size, size), flags=cv2.INTER_AREA if a[0, 0] < 1 else cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)


class Reconstructor:
    """Trained network plus its body model; turns (image, body, camera) into template-topology meshes.

    Args:
        model: an ``mgt.model.MGTNet`` (eval mode is set); body_model: the ``BodyModel`` of its template.
        input_size: crop side in pixels; source: where the weights came from (for reports).
    """

    def __init__(self, model, body_model, input_size: int = INPUT_SIZE, source: str | None = None,
                 normal_model=None):
        if model.topology != _topology(body_model):
            raise ValueError("model: trained on another template topology than this body model's")
        self.model = model.eval()
        self.body_model = body_model
        self.input_size = int(input_size)
        self.source = source
        self._normal_model = normal_model
        self._fixed: dict[tuple[str, ...], np.ndarray] = {}  # fixed-vertex masks per ``RefineConfig.exclude``
        self._fit_ops: dict[tuple, object] = {}  # fit-to-image operators per (exclude, levels)
        self._refine_up: dict[tuple, list] = {}  # the refinement's coarse-level interpolations per levels
        self._body_masks = None  # finds the detected person under a body (a mask-reading network without a mask)

    @property
    def normal_model(self):
        """The normal-map estimator (loaded on first use from ``mgt/assets/normals_default.pt``)."""
        if self._normal_model is None:
            from mgt.checkpoints import DEFAULT_NORMAL_WEIGHTS, load_normal_model

            self._normal_model = load_normal_model(DEFAULT_NORMAL_WEIGHTS)
        return self._normal_model

    @classmethod
    def from_pretrained(cls, path: str | Path | None = None, normal_weights: str | Path | None = None) -> Reconstructor:
        """Load shipped weights (default ``mgt/assets/mgt_default.pt``) or any ``mgt train`` checkpoint.

        ``normal_weights``: the normal estimator for ``refine`` (default: the shipped one, loaded on first use).
        """
        from mgt.body import get_body_model
        from mgt.checkpoints import DEFAULT_WEIGHTS, load_checkpoint, model_from_checkpoint
        from mgt.errors import CheckpointError

        path = Path(path) if path is not None else DEFAULT_WEIGHTS
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no weights file (train with `mgt train`, export with "
                                    "`mgt export-weights`, or pass a checkpoint path)")
        meta = load_checkpoint(path)
        body_name, input_size = meta.get("body_model", "anny"), meta.get("input_size", INPUT_SIZE)
        if not isinstance(body_name, str):
            raise CheckpointError(f"{path}: 'body_model' must be a name, got {type(body_name).__name__}")
        if isinstance(input_size, bool) or not isinstance(input_size, int) or not 16 <= input_size <= 4096:
            raise CheckpointError(f"{path}: 'input_size' must be an integer of 16 to 4096 pixels, got {input_size!r}")
        try:
            body = get_body_model(body_name)
        except ValueError as exc:
            raise CheckpointError(f"{path}: {exc}") from None
        model = model_from_checkpoint(path, template=(body.template_vertices, body.faces), ckpt=meta)
        normal_model = None
        if normal_weights is not None:
            from mgt.checkpoints import load_normal_model

            normal_model = load_normal_model(normal_weights)
        return cls(model, body, input_size=int(input_size), source=str(path),
                   normal_model=normal_model)

    @property
    def faces(self) -> np.ndarray:
        return self.body_model.faces

    def reconstruct(self, image, body, camera=None, mask=None, refine: bool = False, normals=None,
                    refine_cfg=None, fit: bool | None = None, fit_cfg=None, keypoints=None) -> Reconstruction:
        """Reconstruct one image.

        Args:
            image: path or (H, W, 3) RGB array; body: body parameters (``BodyParams``/dict/JSON path) or a
            body mesh in template topology (array/mesh path); camera: None (``mgt.inference.inputs.DEFAULT_FOV_DEG``
            guess, body in camera coordinates), a dict/JSON path or a ``Camera``; mask: optional person mask
            (path or (H, W) array), used where colours are sampled and (with ``refine``) where normals count.
            refine: add detail with the normal-map stage (``mgt.fitting.refine``); normals: the target normal map
            for it (path or (H, W, 3) array of the image's size, encoding in ``mgt.fitting.refine``); default: the
            shipped normal estimator on the network's crop. refine_cfg: ``mgt.fitting.refine.RefineConfig`` (default:
            ``RefineConfig()`` for the estimated map, ``RefineConfig.for_given_map()`` for a given one).
            fit: fit the result to the mask (and ``keypoints``) with ``mgt.fitting.image_fit`` (default: whenever a
            mask is given); fit_cfg: its ``ImageFitConfig``; keypoints: optional (17, 3) COCO-17 pixels +
            confidence (or a keypoint file, ``mgt.fitting.keypoints``) for the fit.

        A network that reads the person mask (``needs_mask``) and gets none reads the detected person the body lies
        on (``mgt.inference.photo.BodyMasks``), or, when nobody is detected there, the body's own outline.
        Every input is read and checked once, here.
        """
        t0 = time.perf_counter()
        img, cam, m = self._read_image(image, camera, mask)
        if fit is None:
            fit = m is not None
        if fit and m is None:
            raise ValueError("fit: needs a person mask (mask=...)")
        kp = self._keypoints(keypoints, cam) if fit and keypoints is not None else None
        target = self._normal_map(normals, img.shape[:2]) if normals is not None else None
        body_name = str(body) if isinstance(body, (str, Path)) else "body"
        verts = self._read_body(body, cam, name=body_name)
        m_net, t_detect = m, None
        if m is not None:
            check_body_on_mask(verts, cam, m, name=body_name, mask_name=f"the mask {mask}" if isinstance(
                mask, (str, Path)) else "the mask")
        elif self.needs_mask:
            t1 = time.perf_counter()
            m_net = self.body_masks.find(img, cam, verts, name=image if isinstance(image, (str, Path)) else "image")
            t_detect = time.perf_counter() - t1
            if self.body_masks.last_source == "detected":
                check_body_on_mask(verts, cam, m_net, name=body_name, mask_name="the detected person")
        else:
            check_body_on_mask(verts, cam, None, name=body_name)  # warns about a body tiny in the image
        prepared = self._prepare_arrays(img, cam, verts, m_net, t_read=time.perf_counter() - t0)
        if t_detect is not None:
            prepared["t_detect"] = t_detect
        out = self._reconstruct_prepared([prepared])[0]
        if fit:
            out = self.fit_arrays(out, m, keypoints=kp, cfg=fit_cfg)
            if kp is not None and out.fit_info is not None:  # given keypoints: on the given person's mask?
                from dataclasses import replace

                from mgt.inference.keypoint_match import keypoint_match

                out = replace(out, fit_info={**out.fit_info, "keypoint_match": keypoint_match(kp, m)})
        if refine or target is not None:
            out = self.refine_arrays(out, img, mask=m, normals=target, cfg=refine_cfg)
        return with_verdict(out)

    @property
    def body_masks(self):
        """The ``mgt.inference.photo.BodyMasks`` finder of this reconstructor (its detector loaded on first use)."""
        if self._body_masks is None:
            from mgt.inference.photo import BodyMasks

            self._body_masks = BodyMasks(self.faces)
        return self._body_masks

    def _keypoints(self, keypoints, camera: Camera) -> np.ndarray:
        from mgt.fitting.keypoints import read_keypoints

        return read_keypoints(keypoints, image_size=(camera.width, camera.height))

    @staticmethod
    def _normal_map(normals, shape: tuple[int, int]) -> np.ndarray:
        from mgt.fitting.refine import read_normal_map

        return read_normal_map(normals, shape)

    def warm_up(self, fit_cfg=None) -> None:
        """Build now what the first reconstruction would build on the way: the exact DR encoder's factorisation and
        the fit-to-image operators for ``fit_cfg`` (default ``ImageFitConfig()``), and import the later stages'
        code; e.g. while another process detects and fits the body (``mgt reconstruct`` from a photo)."""
        import scipy.spatial.transform  # noqa: F401 - the DR encoding's rotation log

        import mgt.fitting.image_fit
        import mgt.inference.export
        import mgt.render.raster
        import mgt.render.raycast
        import mgt.render.views  # noqa: F401 - imported here, not on the way
        from mesh_ops.deformation import get_system

        get_system(self.body_model.template_vertices, self.faces).correction_solver()
        self.fit_operators(fit_cfg if fit_cfg is not None else mgt.fitting.image_fit.ImageFitConfig())

    def fit_operators(self, cfg):
        """The fit-to-image operators of this template for ``cfg`` (built once, cached)."""
        from mgt.fitting.image_fit import template_fit_operators

        key = (tuple(cfg.exclude), tuple(cfg.levels))
        if key not in self._fit_ops:
            self._fit_ops[key] = template_fit_operators(self.body_model, self.model.cfg.ratios, cfg)
        return self._fit_ops[key]

    def fit(self, out: Reconstruction, mask, keypoints=None, cfg=None, warm: dict | None = None) -> Reconstruction:
        """``out`` fitted to the person ``mask`` (path or (H, W) array of the image's size) and optional COCO-17
        ``keypoints`` (file or (17, 3) array); topology unchanged. When the fit's own check fails, the vertices stay
        the network's and ``fit_info["reason"]`` says why. ``warm``: ``fit_info["state"]`` of the previous video
        frame."""
        m = read_mask(mask, (out.camera.height, out.camera.width))
        if m is None:
            raise ValueError("mask: the fit to the image needs a person mask")
        kp = self._keypoints(keypoints, out.camera) if keypoints is not None else None
        return self.fit_arrays(out, m, keypoints=kp, cfg=cfg, warm=warm)

    def fit_arrays(self, out: Reconstruction, mask: np.ndarray, keypoints: np.ndarray | None = None, cfg=None,
                   warm: dict | None = None) -> Reconstruction:
        """``fit`` with the mask (H, W) bool and keypoints (17, 3) already read and checked."""
        from mgt.fitting.image_fit import ImageFitConfig, fit_to_image

        cfg = cfg if cfg is not None else ImageFitConfig()
        t0 = time.perf_counter()
        regressor = self.body_model.keypoint_regressor() if keypoints is not None else None
        verts, info = fit_to_image(out.vertices, self.faces, out.camera, mask, self.fit_operators(cfg),
                                   keypoints=keypoints, regressor=regressor, cfg=cfg, warm=warm)
        return _after_stage(out, verts, "fit", time.perf_counter() - t0, fit_info=info)

    def refine(self, out: Reconstruction, image, mask=None, normals=None, cfg=None) -> Reconstruction:
        """``out`` with its vertices refined against a normal map (see ``reconstruct``); topology unchanged."""
        img = read_image(image)
        m = read_mask(mask, img.shape[:2])
        target = self._normal_map(normals, img.shape[:2]) if normals is not None else None
        return self.refine_arrays(out, img, mask=m, normals=target, cfg=cfg)

    def refine_arrays(self, out: Reconstruction, image: np.ndarray, mask: np.ndarray | None = None,
                      normals: np.ndarray | None = None, cfg=None) -> Reconstruction:
        """``refine`` with the image (H, W, 3) uint8, mask (H, W) bool and normal map (H, W, 3) already read."""
        from mgt.fitting.refine import RefineConfig, fixed_vertices
        from mgt.fitting.refine import refine as refine_mesh

        if cfg is None:  # a map of the caller's own is trusted more than the shipped estimator's
            cfg = RefineConfig.for_given_map() if normals is not None else RefineConfig()
        t0 = time.perf_counter()
        img, m = image, mask
        groups = tuple(cfg.exclude)
        if groups not in self._fixed:
            self._fixed[groups] = fixed_vertices(self.body_model, groups)
        fixed = self._fixed[groups]
        if normals is not None:
            cam = out.camera
            target = normals
        else:
            from mgt.nn.unet import estimate_normals

            # the network's crop again: its intrinsics are crop_K = A K with A the image -> crop pixel map
            a = (out.crop_K @ np.linalg.inv(out.camera.K))[:2]
            cam = Camera(K=out.crop_K, R=out.camera.R, t=out.camera.t, width=self.input_size,
                         height=self.input_size)
            target = estimate_normals(self.normal_model, warp_crop(img, a, self.input_size))
            if m is not None:
                m = warp_crop(m.astype(np.uint8), a, self.input_size, nearest=True) > 0
        levels = tuple(cfg.levels)
        if levels not in self._refine_up:
            from mesh_ops.sampling import load_or_build_hierarchy
            from mgt.fitting.refine import refine_upsamplers

            hierarchy = load_or_build_hierarchy(self.body_model.template_vertices, self.faces,
                                                tuple(self.model.cfg.ratios)) if levels else None
            self._refine_up[levels] = refine_upsamplers(hierarchy, levels)
        verts, info = refine_mesh(out.vertices, self.faces, cam, target, m, fixed, cfg, up=self._refine_up[levels])
        return _after_stage(out, verts, "refine", time.perf_counter() - t0, refine_info=info)

    def prepare(self, image, body, camera=None, mask=None, name: str = "body") -> dict:
        """Read, check and crop one input (the CPU-side work that ``reconstruct_batch`` does per frame).

        A network that reads the person mask (``needs_mask``) needs ``mask`` here (``body_masks.find`` finds the
        detected person a body lies on)."""
        t0 = time.perf_counter()
        img, cam, m = self._read_image(image, camera, mask)
        verts = self._read_body(body, cam, name=name)
        if m is None and self.needs_mask:
            raise ValueError(f"{name}: this network reads the person mask (model.mask_input): give a mask")
        return self._prepare_arrays(img, cam, verts, m, t_read=time.perf_counter() - t0)

    @staticmethod
    def _read_image(image, camera, mask) -> tuple[np.ndarray, Camera, np.ndarray | None]:
        """The public boundary's readers: image (H, W, 3) uint8, its ``Camera``, the mask (H, W) bool or None."""
        img = read_image(image)
        h, w = img.shape[:2]
        return img, read_camera(camera, w, h), read_mask(mask, (h, w))

    def _read_body(self, body, camera: Camera, name: str) -> np.ndarray:
        """(n, 3) float64 vertices of any body input, checked to lie in front of ``camera``."""
        verts = body_vertices(body, self.body_model, name=name)
        check_body_in_view(verts, camera, name=name)
        return verts

    def _prepare_arrays(self, img: np.ndarray, cam: Camera, verts: np.ndarray, mask: np.ndarray | None,
                        t_read: float = 0.0) -> dict:
        """The network's crop of an already read input: image (H, W, 3) uint8, its camera, body vertices (n, 3),
        person mask (H, W) bool (read by networks with ``needs_mask``)."""
        t0 = time.perf_counter()
        crop, K = crop_to_body(img, cam, verts, self.input_size)
        crop_mask = None
        if mask is not None and self.needs_mask:
            crop_mask = warp_crop(mask.astype(np.uint8), (K @ np.linalg.inv(cam.K))[:2], self.input_size,
                                  nearest=True)
        return {"crop": crop, "K": K, "camera": cam, "body": verts, "mask_crop": crop_mask, "t_detect": None,
                "t_body": t_read + time.perf_counter() - t0}

    @property
    def needs_mask(self) -> bool:
        """Whether the network reads the person mask (``ModelConfig.mask_input``)."""
        return bool(getattr(self.model.cfg, "mask_input", False))

    def reconstruct_batch(self, items) -> list[Reconstruction]:
        """Reconstruct several inputs in one network pass; ``items``: (image, body, camera, mask) tuples
        or dicts from ``prepare``."""

        t_start = time.perf_counter()
        prepared = [it if isinstance(it, dict) else self.prepare(*it) for it in items]
        return self._reconstruct_prepared(prepared, t_start)

    def _reconstruct_prepared(self, prepared: list, t_start: float | None = None) -> list[Reconstruction]:
        """The network pass over ``prepare``'s dicts."""
        from mesh_ops import encode

        t_start = time.perf_counter() if t_start is None else t_start
        if not prepared:
            return []
        bodies = np.stack([p["body"] for p in prepared])
        t0 = time.perf_counter()
        dr = encode(self.body_model.template_vertices, self.faces, bodies)
        t_encode = time.perf_counter() - t0
        inputs = {
            "image": torch.from_numpy(np.stack([p["crop"] for p in prepared])).permute(0, 3, 1, 2).float() / 255.0,
            "body_dr": torch.from_numpy(dr).float(),
            "K": torch.from_numpy(np.stack([p["K"] for p in prepared])).float(),
            "cam_R": torch.from_numpy(np.stack([p["camera"].R for p in prepared])).float(),
            "cam_t": torch.from_numpy(np.stack([p["camera"].t for p in prepared])).float(),
            "centroid": torch.from_numpy(bodies.mean(1)).float(),
        }
        if self.needs_mask:
            if any(p.get("mask_crop") is None for p in prepared):
                raise ValueError("this model reads the person mask (model.mask_input): every input needs a mask")
            inputs["mask"] = torch.from_numpy(np.stack([p["mask_crop"] for p in prepared])).float()[:, None]
        t0 = time.perf_counter()
        with torch.no_grad():
            out = self.model(**inputs)
        t_net = time.perf_counter() - t0
        blocks = [b.double().numpy() for b in out["vertices"]]
        if not all(np.isfinite(b).all() for b in blocks):
            raise ValueError("reconstruction: the network produced non-finite vertices for this input")
        n = len(prepared)
        total = time.perf_counter() - t_start
        return [Reconstruction(
            vertices=blocks[-1][k], faces=self.faces, blocks=[b[k] for b in blocks], body_vertices=p["body"],
            camera=p["camera"], crop_K=p["K"], visible=out["valid"][k].numpy().astype(bool),
            timings={"body": p["t_body"], "encode": t_encode / n, "network": t_net / n, "total": total / n,
                     **({"detect_mask": p["t_detect"]} if p.get("t_detect") is not None else {})},
        ) for k, p in enumerate(prepared)]


def with_verdict(out: Reconstruction, torso_turn: float | None = None) -> Reconstruction:
    """``out`` with its ``verdict`` (``mgt.inference.verdict.judge`` of its photo and fit reports)."""
    from dataclasses import replace

    from mgt.inference.verdict import figures_of, judge

    return replace(out, verdict=judge(figures_of(out.photo, out.fit_info, torso_turn)))


def _after_stage(out: Reconstruction, vertices: np.ndarray, stage: str, seconds: float, **info) -> Reconstruction:
    """``out`` with the vertices of a later stage (fit, refine): its time added, the network's output kept."""
    from dataclasses import replace

    timings = {**out.timings, stage: seconds, "total": out.timings.get("total", 0.0) + seconds}
    network = out.vertices if out.network_vertices is None else out.network_vertices
    return replace(out, vertices=vertices, timings=timings, network_vertices=network, **info)


def _topology(body_model) -> str:
    from mesh_ops.topology import faces_hash

    return faces_hash(body_model.faces)
