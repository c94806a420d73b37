"""SMPL body model read from a model file that the user supplies.

SMPL is licensed separately (https://smpl.is.tue.mpg.de), so this project never downloads or ships SMPL data.
Pass the path of your model file to ``SMPLBody`` or set ``MGT_SMPL_PATH``: the official ``.pkl`` release
(chumpy arrays and scipy sparse matrices inside are read without chumpy) or an ``.npz`` with plain numpy arrays.

Keys used (n = 6890 for the real model; any n is accepted as long as the keys agree):
    v_template (n, 3), shapedirs (n, 3, B) with B >= 10, posedirs (n, 3, 207), J_regressor (24, n) dense or
    scipy sparse, weights (n, 24), kintree_table (2, 24), f (m, 3).

Conventions, where they differ from the Anny backend:
    * Y is up (``up_axis = 1``), the body faces +Z and its left side is +X; units are metres.
    * ``phenotype`` holds the first 10 shape coefficients ``beta0..beta9``. They are unbounded (about N(0, 1)
      over the population), not values in [0, 1]; the default, and the template, is 0 (the mean shape).
    * ``bone_rotations`` are the axis-angle rotations of the 23 non-root joints (SMPL's ``body_pose``) and
      ``global_orient`` is the root (pelvis) rotation.
    * Joint positions and skinning weights have 24 entries ordered as ``joint_labels`` = ("pelvis",
      *bone_labels), i.e. ``bone_labels[k]`` is ``joint_labels[k + 1]``.
    * ``global_orient`` rotates about the model origin (the ``BodyModel`` convention) whereas SMPL rotates about
      the rest pelvis joint j: the translations differ by (I - R) j. ``from_smpl`` / ``to_smpl`` convert.
"""

from __future__ import annotations

import importlib
import logging
import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import scipy.sparse
import torch

from mesh_ops.rotations import exp_so3
from mgt.body.base import REGION_PREFIXES, BodyModel, BodyParams

log = logging.getLogger(__name__)

ENV_VAR = "MGT_SMPL_PATH"
N_JOINTS = 24
N_BETAS = 10  # shape coefficients exposed as the phenotype
N_POSE_BASIS = 9 * (N_JOINTS - 1)  # 207 pose blend shapes: (R - I) of joints 1..23, row-major
TEMPLATE_DECIMALS = 6  # template vertex precision (metres), as for Anny

SMPL_JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand",
    "right_hand",
)  # fmt: skip
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)

# Body part of the segment each joint moves (its vertices are the ones the joint dominates), named as in
# ``REGION_PREFIXES``; the hip joint moves the thigh, the knee the shin, the collar the shoulder girdle, etc.
_JOINT_REGION = {
    "pelvis": "pelvis", "spine1": "torso", "spine2": "torso", "spine3": "torso", "neck": "neck", "head": "head",
    "left_collar": "torso", "right_collar": "torso",
    "left_hip": "upper_leg", "right_hip": "upper_leg", "left_knee": "lower_leg", "right_knee": "lower_leg",
    "left_ankle": "foot", "right_ankle": "foot", "left_foot": "foot", "right_foot": "foot",
    "left_shoulder": "upper_arm", "right_shoulder": "upper_arm", "left_elbow": "lower_arm",
    "right_elbow": "lower_arm", "left_wrist": "hand", "right_wrist": "hand", "left_hand": "hand",
    "right_hand": "hand",
}  # fmt: skip

REQUIRED_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")

_HOW_TO = (
    "pass the path of an SMPL model file to SMPLBody(path) or set the environment variable "
    f"{ENV_VAR} to it (the official .pkl from https://smpl.is.tue.mpg.de, or an .npz holding plain numpy "
    "arrays). SMPL is licensed separately: this project never downloads or ships it"
)
_CONVERT = (
    "convert the file to .npz with plain numpy arrays (where chumpy is installed: load the pickle and "
    "np.savez(out, **{k: np.asarray(v.toarray() if scipy.sparse.issparse(v) else v) for k, v in model.items() "
    f"if k in {REQUIRED_KEYS}}}))"
)
_WEIGHT_SUM_TOL = 1e-4  # skinning-weight rows must sum to 1 within this


# ---------------------------------------------------------------------------------------------------
# reading the model file
# ---------------------------------------------------------------------------------------------------
def smpl_model_path(path: str | os.PathLike | None = None) -> Path:
    """The SMPL model file: ``path`` if given, else ``$MGT_SMPL_PATH``.

    Raises:
        FileNotFoundError: neither is set, or the file does not exist (the message says how to provide one).
        ValueError: the file is neither ``.pkl`` nor ``.npz``.
    """
    if path is None:
        env = os.environ.get(ENV_VAR, "").strip()
        if not env:
            raise FileNotFoundError(f"no SMPL model file given ({ENV_VAR} is not set): {_HOW_TO}")
        path, source = env, f" (from {ENV_VAR})"
    else:
        source = ""
    path = Path(path).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such SMPL model file{source}; {_HOW_TO}")
    if path.suffix.lower() not in (".pkl", ".npz"):
        raise ValueError(f"{path}: unsupported SMPL model file type {path.suffix!r}; expected .pkl or .npz")
    return path


class _ChumpyStandIn:
    """Holds the pickled state of a chumpy object, so that SMPL pickles load without chumpy installed."""

    chumpy_class = "chumpy"

    def __new__(cls, *args, **kwargs):
        return object.__new__(cls)

    def __setstate__(self, state):
        self.state = state


class _Refused(pickle.UnpicklingError):
    pass


_NUMPY_MODULES = ("numpy._core.multiarray", "numpy._core.numeric", "numpy.core.multiarray", "numpy.core.numeric")
_NUMPY_NAMES = frozenset({"_reconstruct", "scalar", "_frombuffer", "ndarray", "dtype"})
_BUILTIN_NAMES = frozenset({"object", "set", "frozenset", "list", "dict", "tuple", "slice", "complex", "bytearray"})


def _numpy_attr(name: str):
    if name in ("ndarray", "dtype"):
        return getattr(np, name)
    for module in _NUMPY_MODULES:  # numpy >= 2 (or 1.26's aliases) first, then numpy 1.x
        try:
            mod = importlib.import_module(module)
        except ImportError:
            continue
        if hasattr(mod, name):
            return getattr(mod, name)
    raise _Refused(f"numpy has no {name}")


class _SMPLUnpickler(pickle.Unpickler):
    """Unpickles numpy arrays, scipy sparse matrices and chumpy stand-ins; refuses every other class."""

    def __init__(self, file):
        super().__init__(file, encoding="latin1")

    def find_class(self, module: str, name: str):
        root = module.split(".")[0]
        if root == "chumpy":
            return type(name, (_ChumpyStandIn,), {"chumpy_class": f"{module}.{name}"})
        if root == "numpy" and name in _NUMPY_NAMES:
            return _numpy_attr(name)
        if module.startswith("scipy.sparse") and (name.endswith("_matrix") or name.endswith("_array")):
            cls = getattr(scipy.sparse, name, None)
            if isinstance(cls, type):
                return cls
        if module in ("copyreg", "copy_reg") and name == "_reconstructor":
            return super().find_class(module, name)
        if module in ("builtins", "__builtin__") and name in _BUILTIN_NAMES:
            return super().find_class(module, name)
        if module == "_codecs" and name == "encode":  # bytes in protocol 0-2 pickles written by Python 3
            return super().find_class(module, name)
        raise _Refused(f"it refers to {module}.{name}, which an SMPL model pickle does not need")


def _plain(value, path: Path, key: str):
    """A numpy-convertible value for ``value`` (chumpy stand-ins and sparse matrices become arrays)."""
    if isinstance(value, _ChumpyStandIn):
        state = getattr(value, "state", None)
        x = state.get("x") if isinstance(state, dict) else None
        if x is None:
            raise ValueError(
                f"{path}: {key!r} is a chumpy expression ({value.chumpy_class}) that cannot be evaluated without "
                f"chumpy; {_CONVERT}"
            )
        return _plain(x, path, key)
    if scipy.sparse.issparse(value):
        try:
            return np.asarray(value.toarray())
        except Exception as exc:  # noqa: BLE001 - an old scipy state that this scipy cannot rebuild
            raise ValueError(f"{path}: {key!r}: cannot read the sparse matrix ({exc}); {_CONVERT}") from exc
    return value


def _read_pickle(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            data = _SMPLUnpickler(fh).load()
    except _Refused as exc:
        raise ValueError(f"{path}: not a plain SMPL model pickle: {exc}; {_CONVERT}") from exc
    except (pickle.UnpicklingError, EOFError, AttributeError, TypeError, ValueError, IndexError, KeyError,
            ImportError) as exc:
        raise ValueError(f"{path}: not a readable SMPL model pickle ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a pickled dict of SMPL arrays, got {type(data).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise ValueError(f"{path}: missing keys {missing} (an SMPL model needs {list(REQUIRED_KEYS)})")
    return {k: _plain(data[k], path, k) for k in REQUIRED_KEYS}


def _read_npz(path: Path) -> dict:
    try:
        archive = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a readable .npz file ({exc})") from exc
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: not an .npz archive (a single array); save the SMPL keys with np.savez")
    with archive:
        missing = [k for k in REQUIRED_KEYS if k not in archive.files]
        if missing:
            raise ValueError(f"{path}: missing keys {missing} (an SMPL model needs {list(REQUIRED_KEYS)})")
        out = {}
        for key in REQUIRED_KEYS:
            try:
                out[key] = archive[key]
            except (ValueError, OSError, zipfile.BadZipFile) as exc:
                raise ValueError(f"{path}: cannot read {key!r} as a plain numeric array ({exc})") from exc
    return out


def _numeric(value, path: Path, key: str, shape: tuple, integer: bool = False) -> np.ndarray:
    """``value`` as a float64 (or int64) array of ``shape`` (None = any size), or a ValueError naming the key."""
    try:
        arr = np.asarray(value)
    except Exception as exc:  # noqa: BLE001 - whatever the file held
        raise ValueError(f"{path}: {key!r} is not an array ({exc})") from exc
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise ValueError(f"{path}: {key!r} must be a numeric array, got dtype {arr.dtype}")
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape, strict=True)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{path}: {key!r} must have shape {want}, got {arr.shape}")
    if integer:
        if np.issubdtype(arr.dtype, np.integer):
            return arr.astype(np.int64)
        if not (np.isfinite(arr).all() and (arr == np.round(arr)).all()):
            raise ValueError(f"{path}: {key!r} must hold integers")
        return arr.astype(np.int64)
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.isfinite(arr).all():
        raise ValueError(f"{path}: {key!r} contains NaN or inf")
    return arr


def _parents(kintree: np.ndarray, path: Path) -> tuple[int, ...]:
    """Parent index per joint from ``kintree_table`` (2, 24): row 0 the parents, row 1 the joint ids."""
    ids = kintree[1]
    if sorted(ids.tolist()) != list(range(N_JOINTS)):
        raise ValueError(f"{path}: 'kintree_table' row 1 must list the joints 0..{N_JOINTS - 1}, got {ids.tolist()}")
    parents = np.empty(N_JOINTS, dtype=np.int64)
    parents[ids] = kintree[0]
    if 0 <= parents[0] < N_JOINTS:
        raise ValueError(f"{path}: 'kintree_table': joint 0 must be the root, but has parent {parents[0]}")
    for k in range(1, N_JOINTS):
        if not 0 <= parents[k] < k:
            raise ValueError(
                f"{path}: 'kintree_table': joint {k} has parent {parents[k]}; each non-root joint needs a parent "
                "with a smaller index"
            )
    out = (-1, *(int(p) for p in parents[1:]))
    if out != SMPL_PARENTS:
        log.warning("%s: the kinematic tree differs from SMPL's; joint names assume SMPL's joint order", path)
    return out


def load_smpl_model(path: str | os.PathLike | None = None) -> dict:
    """Read and validate an SMPL model file (``path``, else ``$MGT_SMPL_PATH``).

    Returns:
        dict with float64 arrays ``v_template`` (n, 3), ``shapedirs`` (n, 3, B), ``posedirs`` (n, 3, 207),
        ``J_regressor`` (24, n) dense, ``weights`` (n, 24); int64 ``kintree_table`` (2, 24), ``f`` (m, 3);
        ``parents`` (24,) tuple (-1 for the root) and ``path``.
    Raises:
        FileNotFoundError: no file (see ``smpl_model_path``); ValueError: a key is missing, has the wrong shape,
        holds NaN / inf or inconsistent values (the message names the file and the key).
    """
    path = smpl_model_path(path)
    raw = _read_pickle(path) if path.suffix.lower() == ".pkl" else _read_npz(path)
    v = _numeric(raw["v_template"], path, "v_template", (None, 3))
    n = v.shape[0]
    if n < 3:
        raise ValueError(f"{path}: 'v_template' has {n} vertices")
    out = {"path": path, "v_template": v}
    out["shapedirs"] = _numeric(raw["shapedirs"], path, "shapedirs", (n, 3, None))
    if out["shapedirs"].shape[2] < N_BETAS:
        raise ValueError(f"{path}: 'shapedirs' has {out['shapedirs'].shape[2]} shape components, need >= {N_BETAS}")
    out["posedirs"] = _numeric(raw["posedirs"], path, "posedirs", (n, 3, N_POSE_BASIS))
    out["J_regressor"] = _numeric(raw["J_regressor"], path, "J_regressor", (N_JOINTS, n))
    w = _numeric(raw["weights"], path, "weights", (n, N_JOINTS))
    if w.min() < -1e-8 or np.abs(w.sum(axis=1) - 1.0).max() > _WEIGHT_SUM_TOL:
        raise ValueError(f"{path}: 'weights' must be non-negative with rows summing to 1")
    out["weights"] = w
    out["kintree_table"] = _numeric(raw["kintree_table"], path, "kintree_table", (2, N_JOINTS), integer=True)
    out["parents"] = _parents(out["kintree_table"], path)
    f = _numeric(raw["f"], path, "f", (None, 3), integer=True)
    if len(f) == 0 or f.min() < 0 or f.max() >= n:
        raise ValueError(f"{path}: 'f' must hold triangles with vertex indices in [0, {n})")
    out["f"] = f
    return out


# ---------------------------------------------------------------------------------------------------
# the body model
# ---------------------------------------------------------------------------------------------------
class SMPLBody(BodyModel):
    """SMPL (standard linear blend skinning with shape and pose blend shapes) from a user-supplied file.

    The template is the SMPL mesh itself at betas 0: ``template_vertices`` = ``v_template`` rounded to 1
    micrometre (the model poses that rounded template, so rest pose and template agree), ``faces`` = ``f``,
    ``index_map`` the identity. See the module docstring for the conventions.

    Args:
        path: the model file (``.pkl`` or ``.npz``); default ``$MGT_SMPL_PATH``.
    """

    name = "smpl"
    up_axis = 1
    phenotype_labels = tuple(f"beta{i}" for i in range(N_BETAS))
    bone_labels = SMPL_JOINT_NAMES[1:]
    joint_labels = SMPL_JOINT_NAMES

    def __init__(self, path: str | os.PathLike | None = None):
        m = load_smpl_model(path)
        self.path = m["path"]
        log.info("SMPL body model from %s", self.path)
        v_template = np.round(m["v_template"], TEMPLATE_DECIMALS)
        n = len(v_template)
        self.template_vertices = v_template
        self.faces = np.ascontiguousarray(m["f"], dtype=np.int64)
        self.index_map = np.arange(n, dtype=np.int64)
        self.parents = m["parents"]
        self._v_template = torch.from_numpy(v_template.copy())
        self._shapedirs = torch.from_numpy(np.ascontiguousarray(m["shapedirs"][:, :, :N_BETAS]))  # (n, 3, 10)
        self._posedirs = torch.from_numpy(m["posedirs"].reshape(n * 3, N_POSE_BASIS).T.copy())  # (207, 3n)
        self._j_regressor = torch.from_numpy(m["J_regressor"])  # (24, n)
        self._lbs_weights = torch.from_numpy(m["weights"])  # (n, 24)
        self._weights = None

    def default_params(self, batch: int = 1, dtype: torch.dtype = torch.float64) -> BodyParams:
        """Mean shape (betas 0), rest pose, identity orientation, zero translation."""
        params = super().default_params(batch, dtype)
        params.phenotype = torch.zeros_like(params.phenotype)
        return params

    def skinning_weights(self) -> np.ndarray:
        """Dense (n, 24) skinning weights, columns ordered as ``joint_labels`` (rows renormalised to sum 1)."""
        if self._weights is None:
            w = self._lbs_weights.numpy()
            self._weights = w / w.sum(axis=1, keepdims=True)
        return self._weights

    def regions(self) -> dict[str, np.ndarray]:
        """Body-part masks over template vertices, by each vertex's dominant joint (see ``_JOINT_REGION``).

        Returns:
            dict part name -> (n,) bool for every part of ``REGION_PREFIXES``, plus ``part.L`` / ``part.R``
            where left_* / right_* joints dominate vertices of that part.
        """
        dominant = np.asarray(self.joint_labels, dtype=object)[self.skinning_weights().argmax(axis=1)]
        part_of = np.array([_JOINT_REGION[j] for j in dominant])
        side = np.array(["L" if j.startswith("left_") else "R" if j.startswith("right_") else "" for j in dominant])
        out: dict[str, np.ndarray] = {}
        for part in REGION_PREFIXES:
            base = part_of == part
            out[part] = base
            for s in ("L", "R"):
                sided = base & (side == s)
                if sided.any():
                    out[f"{part}.{s}"] = sided
        return out

    def shaped(self, betas: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Rest-pose vertices (B, n, 3) and joints (B, 24, 3) for betas (B, 10), float64, differentiable."""
        betas = betas.to(torch.float64)
        v_shaped = self._v_template + torch.einsum("vck,bk->bvc", self._shapedirs, betas)
        return v_shaped, torch.einsum("jv,bvc->bjc", self._j_regressor, v_shaped)

    def rest_vertices(self, phenotype: torch.Tensor) -> torch.Tensor:
        """Rest-pose vertices for betas (B, 10): (B, n, 3) float64."""
        params = self.default_params(int(phenotype.shape[0]))
        params.phenotype = phenotype.to(torch.float64)
        return self.pose(params)

    def _pose(self, params: BodyParams, rest_offsets: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        b, n = params.batch_size, self.n_vertices
        v_shaped, joints = self.shaped(params.phenotype)  # (b, n, 3), (b, 24, 3)
        rot = exp_so3(params.bone_rotations)  # (b, 23, 3, 3)
        eye = torch.eye(3, dtype=torch.float64)
        pose_feature = (rot - eye).reshape(b, N_POSE_BASIS)
        v_posed = v_shaped + (pose_feature @ self._posedirs).reshape(b, n, 3)
        if rest_offsets is not None:
            v_posed = v_posed + rest_offsets
        # Forward kinematics: joint k maps x to A_k (x - j_k) + p_k (A_k world rotation, p_k posed joint).
        # The root keeps the identity: the base class applies global_orient and translation afterwards.
        world_rot = [eye.expand(b, 3, 3)]
        world_pos = [joints[:, 0]]
        for k in range(1, N_JOINTS):
            p = self.parents[k]
            world_rot.append(world_rot[p] @ rot[:, k - 1])
            world_pos.append(world_pos[p] + (world_rot[p] @ (joints[:, k] - joints[:, p])[..., None])[..., 0])
        a = torch.stack(world_rot, 1)  # (b, 24, 3, 3)
        posed_joints = torch.stack(world_pos, 1)  # (b, 24, 3)
        shift = posed_joints - (a @ joints[..., None])[..., 0]  # (b, 24, 3)
        # Linear blend skinning: per-vertex weighted sums of the joint transforms.
        w = self._lbs_weights
        blend_rot = (w @ a.reshape(b, N_JOINTS, 9)).reshape(b, n, 3, 3)
        verts = (blend_rot @ v_posed[..., None])[..., 0] + w @ shift
        return verts, posed_joints

    # -- conversion from / to SMPL's own parameters ----------------------------------------------------
    def from_smpl(self, betas, body_pose, global_orient, transl=None) -> BodyParams:
        """``BodyParams`` for SMPL parameters (SMPL's root rotation about the pelvis becomes the origin's).

        Args:
            betas: (B, k) with k <= 10 (missing ones are 0; more are accepted only if those beyond 10 are 0).
            body_pose: (B, 69) or (B, 23, 3) axis-angle of joints 1..23.
            global_orient: (B, 3) root axis-angle; transl: optional (B, 3) SMPL translation (default 0).
            Unbatched inputs ((k,), (69,) / (23, 3), (3,)) give a batch of one.
        Returns:
            ``BodyParams`` (float64) with ``pose(params)`` equal to SMPL's vertices for these parameters.
        """
        betas = _as_float(betas, "betas")
        body_pose = _as_float(body_pose, "body_pose")
        global_orient = _as_float(global_orient, "global_orient")
        transl = None if transl is None else _as_float(transl, "transl")
        if betas.dim() == 1:  # one body without the batch dimension
            betas, body_pose, global_orient = betas[None], body_pose[None], global_orient[None]
            transl = None if transl is None else transl[None]
        if betas.dim() != 2:
            raise ValueError(f"betas: expected shape (B, k), got {tuple(betas.shape)}")
        b, k = betas.shape
        if k > N_BETAS:
            if (betas[:, N_BETAS:] != 0).any():
                raise ValueError(f"betas: this backend uses the first {N_BETAS} shape coefficients, got {k} with "
                                 f"non-zero values beyond the {N_BETAS}th")
            betas = betas[:, :N_BETAS]
        betas = torch.cat([betas, betas.new_zeros(b, N_BETAS - betas.shape[1])], 1)
        if tuple(body_pose.shape) == (b, 3 * len(self.bone_labels)):
            body_pose = body_pose.reshape(b, -1, 3)
        if tuple(body_pose.shape) != (b, len(self.bone_labels), 3):
            raise ValueError(f"body_pose: expected shape ({b}, 69) or ({b}, 23, 3), got {tuple(body_pose.shape)}")
        transl = torch.zeros(b, 3, dtype=torch.float64) if transl is None else transl
        for name, value in (("global_orient", global_orient), ("transl", transl)):
            if tuple(value.shape) != (b, 3):
                raise ValueError(f"{name}: expected shape ({b}, 3), got {tuple(value.shape)}")
        pelvis = self.shaped(betas)[1][:, 0]
        rotated = (exp_so3(global_orient) @ pelvis[..., None])[..., 0]
        params = BodyParams(phenotype=betas, bone_rotations=body_pose, global_orient=global_orient,
                            translation=transl + pelvis - rotated)
        self.check_params(params)
        return params

    def to_smpl(self, params: BodyParams) -> dict[str, torch.Tensor]:
        """SMPL parameters for ``params``: dict betas (B, 10), body_pose (B, 23, 3), global_orient (B, 3),
        transl (B, 3), float64 (the inverse of ``from_smpl``)."""
        self.check_params(params)
        p = params.to(torch.float64)
        pelvis = self.shaped(p.phenotype)[1][:, 0]
        rotated = (exp_so3(p.global_orient) @ pelvis[..., None])[..., 0]
        return {"betas": p.phenotype, "body_pose": p.bone_rotations, "global_orient": p.global_orient,
                "transl": p.translation - pelvis + rotated}


def _as_float(x, name: str) -> torch.Tensor:
    try:
        t = torch.as_tensor(x, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{name}: cannot read values ({exc})") from exc
    if not torch.isfinite(t).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return t
