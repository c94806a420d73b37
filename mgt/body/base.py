"""The body-model interface: a fixed template topology posed by parameters."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, fields

import numpy as np
import torch

from mesh_ops.topology import faces_hash
from mgt.keypoint_layouts import COCO17_NAMES as COCO17_NAMES  # keypoint_regressor's row order (re-exported)

# Body parts by bone-name stem (the name before the side suffix, digits and dashes stripped).
REGION_PREFIXES = {
    "head": ("head", "eye", "jaw", "tongue"),
    "neck": ("neck",),
    "torso": ("spine", "root", "clavicle", "breast"),
    "pelvis": ("pelvis",),
    "upper_arm": ("shoulder", "upperarm"),
    "lower_arm": ("lowerarm",),
    "hand": ("wrist", "finger", "metacarpal", "thumb"),
    "upper_leg": ("upperleg",),
    "lower_leg": ("lowerleg",),
    "foot": ("foot", "toe"),
}


@dataclass
class BodyParams:
    """Parameters of a batch of bodies (torch tensors, float64 by default).

    Attributes:
        phenotype: (B, P) shape values in [0, 1], ordered as ``BodyModel.phenotype_labels``.
        bone_rotations: (B, J, 3) local bone rotations as axis-angle vectors (radians), ordered as
            ``BodyModel.bone_labels``; zeros = rest pose.
        global_orient: (B, 3) axis-angle rotation of the whole body about the model origin.
        translation: (B, 3) translation in metres, applied after ``global_orient``.
    """

    phenotype: torch.Tensor
    bone_rotations: torch.Tensor
    global_orient: torch.Tensor
    translation: torch.Tensor

    @property
    def batch_size(self) -> int:
        return int(self.phenotype.shape[0])

    def to(self, dtype: torch.dtype) -> BodyParams:
        return BodyParams(**{f.name: getattr(self, f.name).to(dtype) for f in fields(self)})

    def index(self, i) -> BodyParams:
        """Select samples (int, slice or index tensor) keeping the batch dimension."""
        if isinstance(i, int):
            i = slice(i, i + 1)
        return BodyParams(**{f.name: getattr(self, f.name)[i] for f in fields(self)})

    def to_dict(self) -> dict:
        """JSON-ready nested lists."""
        return {f.name: getattr(self, f.name).detach().cpu().tolist() for f in fields(self)}

    @staticmethod
    def from_dict(d: dict, dtype: torch.dtype = torch.float64) -> BodyParams:
        """Read ``to_dict`` output, batched or for one body (then a batch dimension of 1 is added)."""
        if not isinstance(d, dict):
            raise ValueError(f"body parameters: expected a JSON object, got {type(d).__name__}")
        missing = [f.name for f in fields(BodyParams) if f.name not in d]
        if missing:
            raise ValueError(f"body parameters: missing keys {missing}")
        try:
            values = {f.name: torch.as_tensor(d[f.name], dtype=dtype) for f in fields(BodyParams)}
        except (TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(f"body parameters: cannot read values ({exc})") from exc
        if values["phenotype"].dim() == 1:  # one body without the batch dimension
            values = {k: v[None] for k, v in values.items()}
        return BodyParams(**values)


class BodyModel(ABC):
    """A parametric body with a template topology that never changes.

    Subclasses set ``name``, ``faces`` (m, 3) int64, ``template_vertices`` (n, 3) float64 (canonical:
    default phenotype, rest pose, metres), ``phenotype_labels``, ``bone_labels``, ``index_map`` (n,)
    (template vertex -> the backend's own vertex index) and implement ``_pose``.
    """

    name: str
    faces: np.ndarray
    template_vertices: np.ndarray
    phenotype_labels: tuple[str, ...]
    bone_labels: tuple[str, ...]
    index_map: np.ndarray
    up_axis: int = 2

    @property
    def n_vertices(self) -> int:
        return int(self.template_vertices.shape[0])

    def template_hash(self) -> str:
        """Stable hash of the template faces (and vertex count); keys caches and topology tests."""
        return faces_hash(self.faces)[:16] + f"-{self.n_vertices}"

    def default_params(self, batch: int = 1, dtype: torch.dtype = torch.float64) -> BodyParams:
        """Default phenotype (0.5 everywhere), rest pose, identity orientation, zero translation."""
        return BodyParams(
            phenotype=torch.full((batch, len(self.phenotype_labels)), 0.5, dtype=dtype),
            bone_rotations=torch.zeros(batch, len(self.bone_labels), 3, dtype=dtype),
            global_orient=torch.zeros(batch, 3, dtype=dtype),
            translation=torch.zeros(batch, 3, dtype=dtype),
        )

    def check_params(self, params: BodyParams) -> None:
        """Raise ``ValueError`` naming the field whose shape or values are wrong."""
        b = params.batch_size
        want = {
            "phenotype": (b, len(self.phenotype_labels)),
            "bone_rotations": (b, len(self.bone_labels), 3),
            "global_orient": (b, 3),
            "translation": (b, 3),
        }
        for key, shape in want.items():
            value = getattr(params, key)
            if not isinstance(value, torch.Tensor) or tuple(value.shape) != shape:
                got = tuple(value.shape) if hasattr(value, "shape") else type(value).__name__
                raise ValueError(f"body parameters: {key} must have shape {shape}, got {got}")
            if not torch.isfinite(value).all():
                raise ValueError(f"body parameters: {key} contains NaN or inf")

    def pose(self, params: BodyParams, rest_offsets: torch.Tensor | None = None) -> torch.Tensor:
        """Posed vertices in the template topology: (B, n, 3) float64, metres; differentiable.

        Args:
            params: ``BodyParams`` with batch B.
            rest_offsets: optional (B, n, 3) or (n, 3) displacements added to the rest-pose vertices before
                skinning (e.g. garments defined in the canonical pose), so they follow the pose.
        """
        return self.pose_with_joints(params, rest_offsets)[0]

    def pose_with_joints(self, params: BodyParams, rest_offsets: torch.Tensor | None = None):
        """Like ``pose`` and also the posed joint (bone head) positions: ((B, n, 3), (B, J, 3))."""
        self.check_params(params)
        if rest_offsets is not None:
            rest_offsets = torch.as_tensor(rest_offsets, dtype=torch.float64)
            if rest_offsets.dim() == 2:
                rest_offsets = rest_offsets.expand(params.batch_size, -1, -1)
            if tuple(rest_offsets.shape) != (params.batch_size, self.n_vertices, 3):
                raise ValueError(
                    f"rest_offsets: expected ({params.batch_size}, {self.n_vertices}, 3), "
                    f"got {tuple(rest_offsets.shape)}"
                )
            if not torch.isfinite(rest_offsets).all():
                raise ValueError("rest_offsets: contains NaN or inf")
        verts, joints = self._pose(params.to(torch.float64), rest_offsets)
        from mesh_ops.rotations import exp_so3

        rot = exp_so3(params.global_orient.to(torch.float64)).transpose(1, 2)  # (B, 3, 3), row-vector form
        shift = params.translation.to(torch.float64)[:, None]
        return verts @ rot + shift, joints @ rot + shift

    def pose_vertices(self, params: BodyParams, index) -> torch.Tensor:
        """``pose(params)[:, index]``: posed vertices (B, k, 3) of the template vertices ``index`` (k,) only;
        differentiable. Backends that can pose a subset without the rest (``_pose_subset``) do so (the fit)."""
        self.check_params(params)
        index = torch.as_tensor(index, dtype=torch.int64)
        if index.ndim != 1 or (index.numel() and (int(index.min()) < 0 or int(index.max()) >= self.n_vertices)):
            raise ValueError(f"index: expected vertex indices (k,) in [0, {self.n_vertices})")
        p = params.to(torch.float64)
        verts = self._pose_subset(p, index)
        if verts is None:
            return self.pose(params)[:, index]
        from mesh_ops.rotations import exp_so3

        rot = exp_so3(p.global_orient).transpose(1, 2)
        return verts @ rot + p.translation[:, None]

    def _pose_subset(self, params: BodyParams, index: torch.Tensor) -> torch.Tensor | None:
        """Model-space posed vertices (B, k, 3) at ``index`` without posing the rest, or None (the default)."""
        return None

    def skinning_weights(self) -> np.ndarray:
        """Dense linear-blend skinning weights (n, J) float64 in the template topology (rows sum to 1)."""
        raise NotImplementedError(f"{type(self).__name__} does not expose skinning weights")

    def keypoint_regressor(self) -> np.ndarray:
        """COCO-17 keypoint regressor: (17, n) float64 weights over the template vertices (rows sum to 1).

        ``keypoints = W @ vertices``, rows in ``COCO17_NAMES`` order; built once per body model and cached (the
        returned array is shared: do not modify it). Backends without one raise ``NotImplementedError``.
        """
        raise NotImplementedError(f"{type(self).__name__} has no COCO-17 keypoint regressor")

    def keypoint_kinematics(self):
        """Optional fast path for the COCO-17 keypoints of a fixed phenotype, or None (the default).

        Backends that have one return an object (cached per body model) whose
        ``keypoints(rotations (B, J, 3), phenotype (B, P), active=None) -> (B, 17, 3)`` float64 gives the
        model-space keypoints (no global orientation or translation) equal to ``keypoint_regressor() @ pose(...)``,
        differentiable in the rotations (only in those of the ``active`` bone indices when given: the others are
        constants) but not in the phenotype, without skinning every vertex.
        """
        return None

    def regions(self) -> dict[str, np.ndarray]:
        """Body-part masks over template vertices, by each vertex's dominant bone.

        Returns:
            dict part name -> (n,) bool, for the parts in ``REGION_PREFIXES`` (left/right merged and also
            split with ``.L`` / ``.R`` suffixes where the bones are sided).
        """
        dominant = self.skinning_weights().argmax(axis=1)  # (n,) bone index
        labels = [str(b) for b in self.bone_labels]
        stems = [b.split(".")[0].rstrip("0123456789-") for b in labels]
        out: dict[str, np.ndarray] = {}
        for part, prefixes in REGION_PREFIXES.items():
            bone_in = np.array([s in prefixes for s in stems], dtype=bool)  # per bone, then per vertex
            base = bone_in[dominant]
            out[part] = base
            for side in ("L", "R"):
                sided = base & np.array([b.endswith("." + side) for b in labels], dtype=bool)[dominant]
                if sided.any():
                    out[f"{part}.{side}"] = sided
        return out

    @abstractmethod
    def _pose(self, params: BodyParams, rest_offsets: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Vertices (B, n, 3) and joints (B, J, 3) before the global rotation and translation."""
