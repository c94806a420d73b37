"""JSON inputs: one safe parser and one declared schema per format (body, camera, keypoints, video lines).

The parser refuses what ``json`` would turn into surprises: NaN / Infinity, numbers that do not fit a float64
(``1e400``, a 400-digit integer), nesting deeper than ``MAX_DEPTH``, texts over ``MAX_JSON_BYTES``. A schema
names every allowed key (an unknown key is an error with a did-you-mean: a typo never silently falls back to
a default), its JSON type, array shape and range. Errors start with ``where`` (the file, and the line or frame)
and name the key. Shapes may use symbolic sizes (``"n"``, ``"bones"``, ``"phenotype"``) filled from the body
model by the caller.
"""

from __future__ import annotations

import difflib
import json
import math
from dataclasses import dataclass

MAX_JSON_BYTES = 512 * 2**20
MAX_DEPTH = 16
_MAX_INT_DIGITS = 19  # integers beyond int64 are not plausible anywhere in our formats


def _bad_constant(name: str):
    raise ValueError(f"{name} is not allowed (numbers must be finite)")


def _parse_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"the number {text[:24]}{'...' if len(text) > 24 else ''} does not fit a float64")
    return value


def _parse_int(text: str) -> int:
    digits = text.lstrip("-")
    if len(digits) > _MAX_INT_DIGITS:
        raise ValueError(f"the integer {text[:24]}... ({len(digits)} digits) is out of range")
    return int(text)


def _unique_keys(pairs: list) -> dict:
    out = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"the key {k!r} appears twice in one object")
        out[k] = v
    return out


def _depth(obj) -> int:
    """Nesting depth of parsed JSON (iterative: no recursion limit to hit)."""
    best, stack = 0, [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, (list, dict)):
            best = max(best, d)
            if d > MAX_DEPTH:
                return d
            children = o.values() if isinstance(o, dict) else o
            stack.extend((c, d + 1) for c in children if isinstance(c, (list, dict)))
    return best


def parse_json(text: str | bytes, where: str) -> object:
    """Parse JSON text with the limits above; errors start with ``where``."""
    if isinstance(text, str):
        text = text.encode("utf-8", "surrogatepass")
    if len(text) > MAX_JSON_BYTES:
        raise ValueError(f"{where}: {len(text) / 2**20:.0f} MiB of JSON, over the {MAX_JSON_BYTES >> 20} MiB limit")
    try:
        obj = json.loads(text, parse_float=_parse_float, parse_int=_parse_int, parse_constant=_bad_constant,
                         object_pairs_hook=_unique_keys)
    except RecursionError:
        raise ValueError(f"{where}: JSON nested deeper than {MAX_DEPTH} levels") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{where}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{where}: malformed JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    except ValueError as exc:  # from the hooks
        raise ValueError(f"{where}: {exc}") from None
    if _depth(obj) > MAX_DEPTH:
        raise ValueError(f"{where}: JSON nested deeper than {MAX_DEPTH} levels")
    return obj


def parse_json_object(text: str | bytes, where: str) -> dict:
    """``parse_json`` that must give an object."""
    obj = parse_json(text, where)
    if not isinstance(obj, dict):
        raise ValueError(f"{where}: expected a JSON object, got {_json_type(obj)}")
    return obj


def _json_type(v) -> str:
    return {dict: "an object", list: "an array", str: "a string", bool: "true/false", type(None): "null",
            int: "a number", float: "a number"}.get(type(v), type(v).__name__)


# ---------------------------------------------------------------------------------------------- schemas
@dataclass(frozen=True)
class Field:
    """One key of a schema.

    kind: ``"number"`` (a JSON number), ``"int"``, ``"str"``, ``"bool"`` or ``"array"`` (nested arrays of numbers).
    shape: for arrays, the sizes per axis (ints, symbolic names, or None for any); a leading batch axis of 1 is
        accepted when ``batch1``.
    low / high: inclusive bounds of numbers (and of every array entry); ``open_low``: low itself excluded.
    """

    kind: str
    shape: tuple | None = None
    low: float | None = None
    high: float | None = None
    open_low: bool = False
    batch1: bool = False
    choices: tuple | None = None


def _suggest(key: str, known) -> str:
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


def check_keys(obj: dict, known, where: str) -> None:
    """Unknown keys -> ValueError naming the key, a did-you-mean and the known keys."""
    for key in obj:
        if key not in known:
            raise ValueError(f"{where}: unknown key {key!r}{_suggest(str(key), known)}; known keys: "
                             f"{', '.join(sorted(known))}")


def _array_shape(value, where: str) -> tuple:
    """Shape of a rectangular nested list of JSON numbers (errors for ragged arrays or non-numbers)."""
    if not isinstance(value, list):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: expected numbers, got {_json_type(value)}")
        return ()
    if not value:
        return (0,)
    shapes = {_array_shape(v, where) for v in value}
    if len(shapes) != 1:
        raise ValueError(f"{where}: ragged array (rows of different lengths)")
    return (len(value), *shapes.pop())


def _leaves(value):
    if isinstance(value, list):
        for v in value:
            yield from _leaves(v)
    else:
        yield value


def check_field(value, field: Field, where: str, dims: dict | None = None) -> None:
    """Check one value against its field (``where`` names the key)."""
    kind = field.kind
    if kind == "str":
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {_json_type(value)}")
        if field.choices is not None and value not in field.choices:
            raise ValueError(f"{where}: {value!r} is not one of {', '.join(map(repr, field.choices))}"
                             f"{_suggest(value, field.choices)}")
        return
    if kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true or false, got {_json_type(value)}")
        return
    if kind in ("number", "int"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: expected {'an integer' if kind == 'int' else 'a number'}, got "
                             f"{_json_type(value)}")
        if kind == "int" and not isinstance(value, int):
            if not float(value).is_integer():
                raise ValueError(f"{where}: expected an integer, got {value}")
        values = [value]
    elif kind == "array":
        if hasattr(value, "shape") and hasattr(value, "dtype"):  # numpy array / tensor given through the Python API
            import numpy as np

            arr = np.asarray(value)
            if not (np.issubdtype(arr.dtype, np.number) and not np.issubdtype(arr.dtype, np.complexfloating)):
                raise ValueError(f"{where}: expected numbers, got an array of {arr.dtype}")
            if not np.isfinite(arr).all():
                raise ValueError(f"{where}: contains NaN or inf")
            shape, value = tuple(arr.shape), arr.ravel().tolist()
        else:
            shape = _array_shape(value, where)
        if field.shape is not None:
            want = tuple((dims or {}).get(s, s) if isinstance(s, str) else s for s in field.shape)
            ok = len(shape) == len(want) and all(w is None or w == s for w, s in zip(want, shape, strict=True))
            if not ok and field.batch1 and len(shape) == len(want) + 1 and shape[0] == 1:
                ok = all(w is None or w == s for w, s in zip(want, shape[1:], strict=True))
            if not ok:
                pretty = "(" + ", ".join("*" if w is None else str(w) for w in want) + ")"
                raise ValueError(f"{where}: expected an array of shape {pretty}, got {shape}")
        values = _leaves(value)
    else:  # pragma: no cover - schema definitions are ours
        raise ValueError(f"unknown field kind {kind!r}")
    if field.low is not None or field.high is not None:
        for v in values:
            if field.low is not None and (v < field.low or (field.open_low and v == field.low)):
                raise ValueError(f"{where}: {v} is below the allowed range "
                                 f"({'>' if field.open_low else '>='} {field.low})")
            if field.high is not None and v > field.high:
                raise ValueError(f"{where}: {v} is above the allowed range (<= {field.high})")


def validate(obj, schema: dict[str, Field], where: str, dims: dict | None = None,
             required: tuple = ()) -> dict:
    """Check a parsed JSON object against ``schema`` (allowed keys -> fields); returns it unchanged."""
    if not isinstance(obj, dict):
        raise ValueError(f"{where}: expected a JSON object, got {_json_type(obj)}")
    check_keys(obj, schema, where)
    missing = [k for k in required if k not in obj]
    if missing:
        raise ValueError(f"{where}: missing keys {', '.join(missing)}")
    for key, value in obj.items():
        check_field(value, schema[key], f"{where}: {key}", dims)
    return obj


# ---------------------------------------------------------------------------------------------- formats
_VEC3 = Field("array", (3,), batch1=True)
BODY_PARAMS = {
    "phenotype": Field("array", ("phenotype",), batch1=True),
    "bone_rotations": Field("array", ("bones", 3), batch1=True),
    "global_orient": _VEC3,
    "translation": _VEC3,
}
BODY = {
    **BODY_PARAMS,
    "vertices": Field("array", ("n", 3), batch1=True),
    "body_model": Field("str"),
    "frame": Field("int", low=0),  # frame number (checked against the line's position in a video's bodies file)
}
VIDEO_BODY = BODY
CAMERA = {
    "K": Field("array", (3, 3)),
    "fov_deg": Field("number", low=0.0, high=179.0, open_low=True),
    "focal_px": Field("number", low=0.0, high=1e7, open_low=True),
    "R": Field("array", (3, 3)),
    "t": Field("array", (3,), low=-1e6, high=1e6),
    "width": Field("int", low=1, high=1_000_000),
    "height": Field("int", low=1, high=1_000_000),
}
VIDEO_CAMERA = {**CAMERA, "frame": Field("int", low=0)}


PHENOTYPE_RANGE = (0.0, 1.0)  # Anny's phenotype values, the range --phenotype checks
PHENOTYPE_RANGES = {"smpl": (-5.0, 5.0)}  # SMPL's betas: about N(0, 1); beyond 5 sigma is no human shape


def check_phenotype_range(value, where: str, labels: list[str] | None = None, model: str | None = None) -> None:
    """Raise ``ValueError`` naming ``where``, the key and the entry (its label where known) when a phenotype value
    lies outside the body model's range (``PHENOTYPE_RANGES``, else ``PHENOTYPE_RANGE``): a body far outside what
    the model was built for, e.g. 1e6 or -50."""
    import numpy as np

    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    low, high = PHENOTYPE_RANGES.get(model or "", PHENOTYPE_RANGE)
    bad = np.flatnonzero((arr < low) | (arr > high))
    if bad.size:
        i = int(bad[0])
        label = f" ({labels[i]})" if labels is not None and i < len(labels) else ""
        note = ", as --phenotype takes them" if (low, high) == PHENOTYPE_RANGE else f" for {model}"
        raise ValueError(f"{where}: phenotype[{i}]{label} is {arr[i]:g}, outside [{low:g}, {high:g}] (phenotype "
                         f"values lie in [{low:g}, {high:g}]{note}); fix the body file")


def validate_body(obj, where: str, body_model=None, video: bool = False, vertex_count: bool = True) -> dict:
    """Check a body object (``docs/formats.md``): parameters or ``vertices``, shapes from ``body_model``
    (``vertex_count=False`` leaves the number of vertex rows to the caller)."""
    dims = {"n": None}
    if body_model is not None:
        dims = {"n": body_model.n_vertices if vertex_count else None, "bones": len(body_model.bone_labels),
                "phenotype": len(body_model.phenotype_labels)}
    validate(obj, VIDEO_BODY if video else BODY, where, dims)
    if "phenotype" in obj:
        model = body_model.name if body_model is not None else obj.get("body_model")
        check_phenotype_range(obj["phenotype"], where,
                              None if body_model is None else list(body_model.phenotype_labels),
                              model if isinstance(model, str) else None)
    if "vertices" in obj:
        extra = [k for k in BODY_PARAMS if k in obj]
        if extra:
            raise ValueError(f"{where}: give either 'vertices' or body parameters, not both (also has "
                             f"{', '.join(extra)})")
    else:
        missing = [k for k in BODY_PARAMS if k not in obj]
        if missing:
            raise ValueError(f"{where}: expected body parameters or 'vertices'; missing keys {', '.join(missing)}")
    return obj


def validate_camera(obj, where: str, video: bool = False) -> dict:
    """Check a camera object (``docs/formats.md``): at most one of K / fov_deg / focal_px."""
    validate(obj, VIDEO_CAMERA if video else CAMERA, where)
    given = [k for k in ("K", "fov_deg", "focal_px") if k in obj]
    if len(given) > 1:
        raise ValueError(f"{where}: give one of K, fov_deg, focal_px (got {', '.join(given)})")
    return obj
