"""One checkpoint module: save / load / export of every model the project ships.

Two models, one file format (a ``torch.save`` dict of plain types and tensors):

    MGTNet            key ``model``          training checkpoints (``mgt train``) and shipped weights
                                             (``mgt export-weights``, format ``mgt-weights-1``)
    normal estimator  key ``normal_model``   ``mgt train-normals`` checkpoints and ``mgt export-normals``
                                             (format ``mgt-normals-1``)

Every file holds ``model_config`` (the network's config as a dict) and, for MGTNet, the template and
hierarchy hashes, checked on load. Loading is always ``torch.load(..., weights_only=True)``: a file that
would need to unpickle anything beyond tensors and plain containers (e.g. a pickled callable) is refused
with an error naming it, and nothing in it runs. Training checkpoints store their RNG states as tensors
and plain numbers for the same reason (``mgt.training.harness``).

May import mesh_ops, ``mgt.body``, ``mgt.nn``, ``mgt.model``, ``mgt.config`` and ``mgt.io``.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from mgt.errors import CheckpointError
from mgt.io import atomic_write

WEIGHTS_FORMAT = "mgt-weights-1"
NORMALS_FORMAT = "mgt-normals-1"
MAX_BYTES = 20 * 2**20  # shipped MGTNet weights cap
NORMAL_MAX_BYTES = 10 * 2**20  # shipped normal-estimator weights cap
ASSETS = Path(__file__).resolve().parent / "assets"
DEFAULT_WEIGHTS = ASSETS / "mgt_default.pt"
DEFAULT_NORMAL_WEIGHTS = ASSETS / "normals_default.pt"

MGT_KEY = "model"
NORMAL_KEY = "normal_model"


def _safe_load(path: Path) -> object:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - every failure becomes one clear message naming the file
        msg = str(exc)
        try:  # scans the pickle's opcodes; runs nothing
            unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(path)
        except Exception:  # noqa: BLE001 - not a zip / pickle at all
            unsafe = []
        if unsafe or "GLOBAL" in msg or "Unsupported global" in msg:
            names = f" ({', '.join(unsafe[:3])})" if unsafe else ""
            raise CheckpointError(
                f"{path}: refused to load: the file contains Python objects other than tensors and plain "
                f"containers{names}; mgt never writes such files and this one may be unsafe. Nothing in it was run."
            ) from None
        detail = msg.split("WeightsUnpickler error:", 1)[1] if "WeightsUnpickler error:" in msg else msg
        detail = next((line.strip() for line in detail.splitlines() if line.strip()), type(exc).__name__)
        raise CheckpointError(f"{path}: not a readable checkpoint ({detail[:200]})") from None


def load_checkpoint(path: str | Path, model_key: str = MGT_KEY, what: str = "an mgt checkpoint") -> dict:
    """Read a checkpoint or weights file safely and check its layout.

    Args:
        path: the ``.pt`` file.
        model_key: the key of the model's state dict (``"model"`` for MGTNet, ``"normal_model"``).
        what: how the expected file is named in errors.

    Returns:
        The file's dict; ``ckpt[model_key]`` is a ``{name: tensor}`` state dict, ``ckpt["model_config"]`` a dict.

    Raises:
        FileNotFoundError: no such file. CheckpointError: unsafe, unreadable or not ``what``.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, expected a checkpoint file (.pt)")
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    ckpt = _safe_load(path)
    if not isinstance(ckpt, dict) or model_key not in ckpt or "model_config" not in ckpt:
        raise CheckpointError(f"{path}: not {what}")
    state = ckpt[model_key]
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                              for k, v in state.items()):
        raise CheckpointError(f"{path}: {model_key!r} is not a state dict of named tensors")
    if not isinstance(ckpt["model_config"], dict):
        raise CheckpointError(f"{path}: 'model_config' is not a dict")
    bad = [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise CheckpointError(f"{path}: corrupt weights: NaN or inf in {', '.join(bad[:3])}"
                              + (f" and {len(bad) - 3} more" if len(bad) > 3 else ""))
    dead = dead_tensors(state)
    if dead:
        import logging

        logging.getLogger(__name__).warning(
            "%s: damaged weights? %s; the results will be poor. Use the original file (or retrain)", path,
            "; ".join(dead[:3]) + (f"; and {len(dead) - 3} more" if len(dead) > 3 else ""))
    return ckpt


MAX_WEIGHT_MAGNITUDE = 1e4  # trained layers stay far below this (the shipped ones below 100)


def dead_tensors(state: dict) -> list[str]:
    """``"NAME: why"`` for each tensor of a state dict that no training leaves so: a weight matrix (2+ axes) that is
    all zero or one constant, a scale (``*.weight``) that is all zero, or values over ``MAX_WEIGHT_MAGNITUDE``
    (biases and running means start at zero and are left alone)."""
    out = []
    for name, v in state.items():
        if not v.is_floating_point() or v.numel() < 2:
            continue
        v = v.detach().float()
        peak = float(v.abs().max())
        if peak == 0.0 and (v.ndim >= 2 or name.endswith(".weight")):
            out.append(f"{name} {tuple(v.shape)} is all zero")
        elif v.ndim >= 2 and float(v.min()) == float(v.max()):
            out.append(f"{name} {tuple(v.shape)} holds one value ({float(v.min()):g}) everywhere")
        elif peak > MAX_WEIGHT_MAGNITUDE:
            out.append(f"{name} {tuple(v.shape)} has values up to {peak:.3g}")
    return out


def save_checkpoint(path: str | Path, state: dict) -> Path:
    """Write ``state`` (tensors and plain containers only) atomically; a full disk leaves ``path`` untouched."""
    path = Path(path)
    try:
        return atomic_write(path, lambda tmp: torch.save(state, tmp))
    except (OSError, RuntimeError) as exc:
        raise OSError(f"{path}: could not write the checkpoint ({exc}); the previous file is unchanged "
                      "(disk full?)") from exc


def config_differences(saved: dict, current: dict, prefix: str = "") -> list[str]:
    """``key: saved -> current`` for every field that differs between two nested config dicts."""
    out = []
    for k in sorted(set(saved) | set(current)):
        a, b = saved.get(k, "<missing>"), current.get(k, "<missing>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: {a!r} -> {b!r}")
    return out


def load_state(model: torch.nn.Module, state: dict, path) -> None:
    """Load a (possibly half-precision) state dict; a mismatch names the differing parameters."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    extra = sorted(set(state) - set(own))
    shapes = [k for k in own if k in state and tuple(own[k].shape) != tuple(state[k].shape)]
    if missing or extra or shapes:
        parts = []
        if missing:
            parts.append(f"missing {', '.join(missing[:3])}" + (" ..." if len(missing) > 3 else ""))
        if extra:
            parts.append(f"unexpected {', '.join(extra[:3])}" + (" ..." if len(extra) > 3 else ""))
        if shapes:
            k = shapes[0]
            parts.append(f"shape of {k}: {tuple(state[k].shape)} in the file, {tuple(own[k].shape)} in the model")
        raise CheckpointError(f"{path}: weights do not match the model config stored with them ({'; '.join(parts)})")
    try:
        model.load_state_dict({k: v.to(own[k].dtype) if v.is_floating_point() else v for k, v in state.items()})
    except (RuntimeError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: weights cannot be loaded into the model ({str(exc).splitlines()[0]})") from None


def stored_model_config(ckpt: dict) -> dict:
    """``load_checkpoint``'s ``model_config`` without the never-read ``extra`` field of early weights files."""
    model_config = dict(ckpt["model_config"])
    if model_config.get("extra", None) in ({}, None):  # early weights files (shipped ones too) store it empty
        model_config.pop("extra", None)
    return model_config


def model_from_checkpoint(path: str | Path, template=None, ckpt: dict | None = None):
    """MGTNet (eval mode, float32) from a training checkpoint or shipped half-precision weights.

    Args:
        path: the file (named in errors). template: optional ``(vertices (n, 3), faces (m, 3))``; default:
            the template of the body model the file names. ckpt: the file's contents when already loaded.

    Raises:
        CheckpointError: another template topology or sampling hierarchy, or weights that do not fit the config.
    """
    from mgt.body import get_body_model
    from mgt.config import from_dict
    from mgt.model import MGTNet, ModelConfig

    ckpt = load_checkpoint(path) if ckpt is None else ckpt
    model_config = stored_model_config(ckpt)
    try:
        cfg = from_dict(ModelConfig, model_config)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: invalid model_config ({exc})") from None
    if template is None:
        name = ckpt.get("body_model", "anny")
        if not isinstance(name, str):
            raise CheckpointError(f"{path}: 'body_model' must be a name, got {type(name).__name__}")
        try:
            body = get_body_model(name)
        except ValueError as exc:
            raise CheckpointError(f"{path}: {exc}") from None
        template = (body.template_vertices, body.faces)
    try:
        model = MGTNet(cfg, template[0], template[1])
    except (ValueError, TypeError, RuntimeError, IndexError) as exc:
        raise CheckpointError(f"{path}: its model_config does not build a network ({exc})") from None
    check_same_mesh(ckpt, model, path)
    load_state(model, ckpt[MGT_KEY], path)
    return model.eval()


def check_same_mesh(ckpt: dict, model, path) -> None:
    """Raise CheckpointError unless the file's template topology and sampling hierarchy (where it records them)
    are those of ``model`` (an MGTNet): weights are only meaningful on the mesh they were trained on."""
    if ckpt.get("template") not in (None, model.topology):
        raise CheckpointError(f"{path}: trained on another template topology ({str(ckpt['template'])[:12]}...), "
                              f"this body model has {model.topology[:12]}...")
    if ckpt.get("hierarchy") not in (None, model.hierarchy_hash):
        raise CheckpointError(
            f"{path}: trained with another sampling hierarchy ({str(ckpt['hierarchy'])[:12]}...) than this machine "
            f"builds for the template ({model.hierarchy_hash[:12]}...): a different pymeshlab version? Install "
            "the pinned versions (see pyproject.toml) or retrain")


def load_normal_checkpoint(path: str | Path) -> dict:
    """A normal-estimator checkpoint or weights file (``load_checkpoint`` with the ``normal_model`` key)."""
    return load_checkpoint(path, model_key=NORMAL_KEY, what="a normal-estimator checkpoint")


def normal_model_from_checkpoint(path: str | Path, ckpt: dict | None = None):
    """NormalNet (eval mode, float32) from a ``mgt train-normals`` checkpoint or exported weights."""
    from mgt.config import from_dict
    from mgt.nn.unet import NormalNet, NormalNetConfig

    path = Path(path)
    if ckpt is None:
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no normal-estimator weights (train with `mgt train-normals`)")
        ckpt = load_normal_checkpoint(path)
    try:
        cfg = from_dict(NormalNetConfig, ckpt["model_config"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: invalid model_config ({exc})") from None
    try:
        model = NormalNet(cfg)
    except (ValueError, TypeError, RuntimeError, IndexError) as exc:
        raise CheckpointError(f"{path}: its model_config does not build a network ({exc})") from None
    load_state(model, ckpt[NORMAL_KEY], path)
    return model.eval()


load_normal_model = normal_model_from_checkpoint  # the name used before the checkpoint module existed


def _half(state: dict, path) -> dict:
    """float16 copies of the floating tensors; a value that overflows float16 is an error naming the tensor."""
    out = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    bad = [k for k, v in out.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise CheckpointError(f"{path}: {', '.join(bad[:3])} has values beyond float16's range (65504); "
                              "these weights cannot be exported in half precision")
    return out


def _check_out(checkpoint, out) -> None:
    if Path(out).resolve() == Path(checkpoint).resolve():
        raise ValueError(f"--out {out}: the same file as the checkpoint; choose another name")


def _check_size(state: dict, cap: int, path) -> None:
    n_bytes = sum(v.numel() * v.element_size() for v in state.values())
    if n_bytes > cap:
        raise CheckpointError(f"{path}: {n_bytes / 2**20:.1f} MiB of weights in float16, over the "
                              f"{cap >> 20} MiB cap")


def _check_metrics(metrics) -> dict:
    if metrics is None:
        return {}
    if not isinstance(metrics, dict) or not all(isinstance(k, str) for k in metrics):
        raise ValueError("metrics: expected a JSON object with string keys")
    for k, v in metrics.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"metrics: {k} is {v}")
    return metrics


def export_weights(checkpoint: str | Path, out: str | Path, metrics: dict | None = None) -> Path:
    """Write a checkpoint's MGTNet as float16 with its configs, template and hierarchy hashes and ``metrics``.

    The hierarchy hash is the checkpoint's, or (older checkpoints) that of the hierarchy this machine builds
    for the checkpoint's template and ratios.

    Raises:
        CheckpointError: if the result would exceed ``MAX_BYTES`` (20 MiB) or the checkpoint is unusable.
    """
    metrics = _check_metrics(metrics)
    _check_out(checkpoint, out)
    ckpt = load_checkpoint(checkpoint)
    model = model_from_checkpoint(checkpoint, ckpt=ckpt)  # validates config, template, hierarchy and weights
    state = _half(ckpt[MGT_KEY], checkpoint)
    _check_size(state, MAX_BYTES, checkpoint)
    payload = {
        "format": WEIGHTS_FORMAT,
        MGT_KEY: state,
        "model_config": ckpt["model_config"],
        "template": ckpt.get("template", model.topology),
        "hierarchy": model.hierarchy_hash,
        "body_model": (ckpt.get("config") or {}).get("body_model", ckpt.get("body_model", "anny")),
        "train_config": ckpt.get("config", ckpt.get("train_config")),
        "step": ckpt.get("step"),
        "metrics": metrics,
    }
    return save_checkpoint(out, payload)


def export_normal_weights(checkpoint: str | Path, out: str | Path, metrics: dict | None = None) -> Path:
    """Write a normal-estimator checkpoint as float16 weights (cap ``NORMAL_MAX_BYTES``)."""
    metrics = _check_metrics(metrics)
    _check_out(checkpoint, out)
    ckpt = load_normal_checkpoint(checkpoint)
    normal_model_from_checkpoint(checkpoint, ckpt=ckpt)  # validates config and weights
    state = _half(ckpt[NORMAL_KEY], checkpoint)
    _check_size(state, NORMAL_MAX_BYTES, checkpoint)
    payload = {"format": NORMALS_FORMAT, NORMAL_KEY: state, "model_config": ckpt["model_config"],
               "train_config": ckpt.get("config", ckpt.get("train_config")), "step": ckpt.get("step"),
               "metrics": metrics}
    return save_checkpoint(out, payload)
