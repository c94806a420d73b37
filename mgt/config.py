"""Configuration: dataclasses of documented defaults, a YAML file on top, then ``key=value`` overrides.

Nested dataclasses are addressed with dots (``clothing.skirt_max=0.2``). Values of overrides are parsed as
YAML scalars (``3``, ``0.5``, ``true``, ``[4, 4]``, ``anny``). Unknown keys raise ``ValueError`` naming
the key, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


def to_dict(cfg) -> dict:
    """Plain nested dict of a config dataclass (tuples become lists), ready for JSON / YAML."""

    def conv(x):
        if dataclasses.is_dataclass(x):
            return {f.name: conv(getattr(x, f.name)) for f in dataclasses.fields(x)}
        if isinstance(x, (list, tuple)):
            return [conv(v) for v in x]
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        return x

    return conv(cfg)


def from_dict(cls: type[T], data: dict, where: str = "") -> T:
    """Build dataclass ``cls`` from a nested dict, rejecting unknown keys."""
    if not isinstance(data, dict):
        raise ValueError(f"config{where}: expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"config{where}: unknown key(s) {unknown}; known: {sorted(fields)}")
    kwargs = {}
    defaults = cls()
    for name, value in data.items():
        current = getattr(defaults, name)
        if dataclasses.is_dataclass(current):
            kwargs[name] = from_dict(type(current), value, f"{where}.{name}")
            continue
        value = _check_type(value, fields[name].type, current, f"{where}.{name}".lstrip("."))
        if isinstance(current, tuple) and isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"config{where}: {exc}") from exc


# what a field's annotation (a string, under ``from __future__ import annotations``) accepts from YAML
_ACCEPTS = {"int": (int,), "float": (int, float), "bool": (bool,), "str": (str,), "tuple": (list, tuple),
            "list": (list, tuple), "dict": (dict,)}


def _check_type(value, annotation, default, key: str):
    """``value``, or a ``ValueError`` naming ``key`` when it is not of the field's declared kind (``int``, ``float``,
    ``bool``, ``str``, ``tuple``, ``dict``, optionally ``| None``); other annotations are left to the dataclass.
    A float field takes the strings YAML leaves unparsed (``1e-3``, ``nan``) as the numbers they spell (the
    dataclass's own checks then judge their range)."""
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    kinds = [part.strip().split("[")[0] for part in text.split("|")]
    if value is None and ("None" in kinds or "Optional" in text or default is None):
        return value
    accepted = [_ACCEPTS[k] for k in kinds if k in _ACCEPTS]
    if not accepted or len(accepted) != len([k for k in kinds if k != "None"]):
        return value  # an annotation this check does not know: the dataclass's own checks decide
    if "float" in kinds and isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            pass
    ok = any(isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
             for types in accepted)
    if not ok:
        want = " or ".join(k for k in kinds if k in _ACCEPTS)
        raise ValueError(f"config key {key!r}: expected {'a' if want[0] not in 'aeiou' else 'an'} {want}, got "
                         f"{value!r} ({type(value).__name__}); fix it in the config file or with {key}=VALUE")
    if isinstance(value, (list, tuple)) and isinstance(default, tuple) and default:
        kind = type(default[0])
        if kind in (int, float, str) and all(type(x) is kind for x in default):
            accepts = (int, float) if kind is float else (kind,)
            bad = [x for x in value if not isinstance(x, accepts) or isinstance(x, bool)]
            if bad:
                raise ValueError(f"config key {key!r}: expected a list of {kind.__name__}s (like {list(default)}), "
                                 f"got {list(value)!r}; fix it in the config file or with {key}=VALUE")
    return value


def yaml_error_text(path, exc) -> str:
    """``"PATH, line L, column C: not valid YAML (problem)"`` for a ``yaml.YAMLError`` raised reading ``path``."""
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    where = f"{path}, line {mark.line + 1}, column {mark.column + 1}" if mark is not None else f"{path}"
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return f"{where}: not valid YAML ({problem}); fix or remove the file"


def read_yaml(path: str | Path, what: str = "config file"):
    """Parse the YAML file at ``path``: ``FileNotFoundError`` / ``ValueError`` naming the file (and the line of a
    syntax error), never yaml's own exception."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such {what}" if not path.is_dir() else f"{path}: is a folder, "
                                f"expected a {what}")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file (not valid UTF-8); expected a YAML {what}") from None
    except OSError as exc:
        raise OSError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(yaml_error_text(path, exc)) from None


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``key=value`` strings (dotted keys for nesting) to a nested dict; returns a new dict."""
    out = yaml.safe_load(yaml.safe_dump(data))
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r}: expected key=value")
        key, raw = item.split("=", 1)
        try:
            value: Any = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ValueError(f"override {item!r}: cannot parse the value ({exc})") from exc
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            if not isinstance(node.get(p), dict):
                raise ValueError(f"override {item!r}: {p!r} is not a section")
            node = node[p]
        if parts[-1] not in node:
            raise ValueError(f"override {item!r}: unknown key {key!r}")
        node[parts[-1]] = value
    return out


def load_config(cls: type[T], path: str | Path | None = None, overrides: list[str] | None = None) -> T:
    """Defaults of ``cls``, updated by the YAML file at ``path`` (if any), then by ``overrides``."""
    data = to_dict(cls())
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"config file not found: {path}")
        loaded = read_yaml(path) or {}
        try:
            from_dict(cls, loaded)  # validate keys against the schema before merging
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
        data = _merge(data, loaded)
    data = apply_overrides(data, overrides or [])
    return from_dict(cls, data)


def _merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for k, v in update.items():
        out[k] = _merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out
