"""Users' own registered data (D2Human-style): images with meshes already in the template topology.

Folder layout (documented with an example in ``datasets/README.md``)::

    <folder>/cameras.json        {"<id>": {"K": 3x3, "R": 3x3, "t": [3], "width": W, "height": H}, ...}
                                 (a "default" entry applies to every id without its own)
    <folder>/images/<id>.png     (or .jpg / .jpeg) RGB image
    <folder>/masks/<id>.png      optional; non-zero pixels = the person
    <folder>/meshes/<id>.ply     (or .obj) clothed mesh registered to the template: same vertex count,
                                 vertex order and faces as the body model's template; world frame, metres
    <folder>/bodies/<id>.json    body-model parameters of the body estimate (the network's input):
                                 {"phenotype": [P], "bone_rotations": [[3] x J], "global_orient": [3],
                                  "translation": [3]}

Camera convention: ``x_cam = R x_world + t`` (OpenCV: x right, y down, z forward), ``K`` in pixels with
pixel centres at integer coordinates.

Training and evaluation take such folders as splits: ``mgt train data=DIR`` (and ``mgt evaluate DIR --split S``)
read ``DIR/<split>`` as a registered folder where it has this layout (``mgt register-dataset SCANS --out
DIR/train``), and as generated shards otherwise (``open_split``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
MESH_SUFFIXES = (".ply", ".obj")


def _find(folder: Path, stem: str, suffixes) -> Path | None:
    for suf in suffixes:
        p = folder / f"{stem}{suf}"
        if p.is_file():
            return p
    return None


def read_image(path: Path) -> np.ndarray:
    """RGB uint8 (H, W, 3); raises ValueError naming the file if it cannot be decoded."""
    from mgt.io import decode_image, read_bytes

    return decode_image(read_bytes(path, "image"), str(path))[0]


def read_mask(path: Path, shape: tuple[int, int]) -> np.ndarray:
    from mgt.io import decode_image, read_bytes

    m = decode_image(read_bytes(path, "mask image"), str(path), color=False)[0]
    if m.shape != shape:
        raise ValueError(f"{path}: mask is {m.shape[1]}x{m.shape[0]}, image is {shape[1]}x{shape[0]}")
    return (m > 0).astype(np.uint8)


def read_registered_mesh(path: Path, faces: np.ndarray) -> np.ndarray:
    """Vertices (n, 3) of a mesh that must have exactly the template's vertex count and faces."""
    import trimesh

    try:
        mesh = trimesh.load(path, process=False, maintain_order=True, force="mesh")
    except Exception as exc:  # noqa: BLE001 - any parser failure becomes a clear message
        raise ValueError(f"{path}: cannot read the mesh ({exc})") from exc
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    f = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    n = int(faces.max()) + 1
    if len(v) != n:
        raise ValueError(f"{path}: {len(v)} vertices, the template has {n} (mesh not registered to the template?)")
    if f.shape != faces.shape or not np.array_equal(f, faces):
        raise ValueError(f"{path}: faces differ from the template's ({len(f)} vs {len(faces)} faces); "
                         "registered meshes must keep the template's faces and vertex order")
    if not np.isfinite(v).all():
        raise ValueError(f"{path}: vertices contain NaN or inf")
    return v


def read_camera(entry: dict, where: str) -> dict:
    try:
        cam = {
            "K": np.asarray(entry["K"], dtype=np.float64),
            "R": np.asarray(entry.get("R", np.eye(3)), dtype=np.float64),
            "t": np.asarray(entry.get("t", np.zeros(3)), dtype=np.float64),
        }
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{where}: bad camera entry ({exc!r})") from exc
    for k, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,))):
        if cam[k].shape != shape or not np.isfinite(cam[k]).all():
            raise ValueError(f"{where}: camera {k} must be a finite array of shape {shape}")
    return cam


class RegisteredDataset(Dataset):
    """A user's registered data folder (layout in the module docstring), as training samples.

    Items have the same keys as ``ShardDataset`` items (``image``, ``mask``, ``K``, ``R``, ``t``,
    ``gt_vertices``, ``est_body_vertices``, ``dr_gt``, ``dr_est``, ``est_*`` body parameters); the DRs
    are computed on load. Every sample's files are checked when the dataset is opened.

    Args:
        folder: the data folder; body_model: name for ``mgt.body.get_body_model``.
    """

    def __init__(self, folder: str | Path, body_model: str = "anny"):
        from mgt.body import get_body_model

        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise FileNotFoundError(f"data folder not found: {self.folder}")
        self.body_model = body_model
        self.body = get_body_model(body_model)
        cam_path = self.folder / "cameras.json"
        if not cam_path.is_file():
            raise FileNotFoundError(f"{cam_path}: missing (one camera per image id, or a 'default' entry)")
        try:
            cams = json.loads(cam_path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{cam_path}: not valid JSON ({exc})") from exc
        images = self.folder / "images"
        if not images.is_dir():
            raise FileNotFoundError(f"{images}: missing")
        ids = sorted(p.stem for p in images.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not ids:
            raise ValueError(f"{images}: no images ({', '.join(IMAGE_SUFFIXES)})")
        self.items = []
        for sid in ids:
            mesh = _find(self.folder / "meshes", sid, MESH_SUFFIXES)
            if mesh is None:
                raise FileNotFoundError(f"{self.folder / 'meshes' / sid}.ply (or .obj): missing for image {sid}")
            body = self.folder / "bodies" / f"{sid}.json"
            if not body.is_file():
                raise FileNotFoundError(f"{body}: missing for image {sid}")
            entry = cams.get(sid, cams.get("default"))
            if entry is None:
                raise ValueError(f"{cam_path}: no camera for image {sid} and no 'default' entry")
            self.items.append({
                "id": sid, "image": _find(images, sid, IMAGE_SUFFIXES), "mesh": mesh, "body": body,
                "mask": _find(self.folder / "masks", sid, (".png",)),
                "camera": read_camera(entry, f"{cam_path} [{sid}]"),
            })

    def __len__(self) -> int:
        return len(self.items)

    def raw(self, i: int) -> dict:
        from mesh_ops import encode
        from mgt.body import BodyParams

        item = self.items[i]
        image = read_image(item["image"])
        verts = read_registered_mesh(item["mesh"], self.body.faces)
        try:
            params = BodyParams.from_dict(json.loads(item["body"].read_text()))
        except (json.JSONDecodeError, ValueError) as exc:
            raise ValueError(f"{item['body']}: {exc}") from exc
        try:
            with torch.no_grad():
                est = self.body.pose(params)[0].numpy()
        except ValueError as exc:
            raise ValueError(f"{item['body']}: {exc}") from exc
        ref, faces = self.body.template_vertices, self.body.faces
        dr_est = encode(ref, faces, est)
        out = {
            "image": image, **item["camera"],
            "gt_vertices": verts.astype(np.float32), "est_body_vertices": est.astype(np.float32),
            "dr_est": dr_est.astype(np.float32),
            "dr_gt": encode(ref, faces, verts, guide=dr_est).astype(np.float32),
        }
        if item["mask"] is not None:
            out["mask"] = read_mask(item["mask"], image.shape[:2])
        for key in ("phenotype", "bone_rotations", "global_orient", "translation"):
            out["est_" + key] = getattr(params, key)[0].numpy()
        out["meta"] = {"id": item["id"]}
        return out

    def __getitem__(self, i: int) -> dict:
        from mgt.data.dataset import to_tensors

        sample = self.raw(i)
        sample.pop("meta")
        return to_tensors(sample, index=i)


def is_registered(folder: str | Path) -> bool:
    """Whether ``folder`` has the registered-data layout (``cameras.json``, ``images/``, ``meshes/``)."""
    f = Path(folder)
    return (f / "cameras.json").is_file() and (f / "images").is_dir() and (f / "meshes").is_dir()


def open_split(root: str | Path, split: str, augment=None, seed: int = 0, input_body=None, body_model: str = "anny"):
    """The dataset of ``root/split``: a ``RegisteredDataset`` where that folder has the registered layout, else the
    generated shards (``mgt.data.dataset.ShardDataset``, with ``augment``, ``seed``, ``input_body``).

    Registered data has no ground-truth body and no augmentation yet: ``augment`` or ``input_body`` with a
    registered split is an error naming the split (rather than silently training without them)."""
    folder = Path(root) / split
    if is_registered(folder):
        active = augment is not None and augment != type(augment)()  # an Augment with everything off is no augmentation
        asked = [name for name, v in (("augment", active), ("input_body (gt_body_prob)", input_body)) if v]
        if asked:
            raise ValueError(f"{folder}: a registered-data folder has no ground-truth body and takes no augmentation "
                             f"yet; turn off {', '.join(asked)} for it")
        return RegisteredDataset(folder, body_model=body_model)
    from mgt.data.dataset import ShardDataset

    return ShardDataset(root, split, augment=augment, seed=seed, input_body=input_body)


def export_registered(samples, out_dir: str | Path, faces: np.ndarray) -> Path:
    """Write generated samples (dicts as from ``ShardDataset.raw``) in the registered-data layout."""
    from mgt.io import atomic_write, save_mesh, write_image

    out = Path(out_dir)
    cams = {}
    for k, s in enumerate(samples):
        sid = f"{k:04d}"
        for sub in ("images", "masks", "meshes", "bodies"):
            (out / sub).mkdir(parents=True, exist_ok=True)
        write_image(out / "images" / f"{sid}.png", s["image"])
        write_image(out / "masks" / f"{sid}.png", (s["mask"] > 0).astype(np.uint8) * 255)
        save_mesh(out / "meshes" / f"{sid}.ply", s["gt_vertices"].astype(np.float64), faces)
        body = {key: np.asarray(s["est_" + key]).tolist()
                for key in ("phenotype", "bone_rotations", "global_orient", "translation")}
        atomic_write(out / "bodies" / f"{sid}.json", lambda tmp, body=body: Path(tmp).write_text(json.dumps(body)))
        h, w = s["image"].shape[:2]
        cams[sid] = {"K": s["K"].tolist(), "R": s["R"].tolist(), "t": s["t"].tolist(), "width": w, "height": h}
    atomic_write(out / "cameras.json", lambda tmp: Path(tmp).write_text(json.dumps(cams, indent=1)))
    return out
