"""The config of a run folder to resume, upgraded for fields added after the run was started.

This module's one job is the migration of a saved ``config.yaml``: a field that a run's snapshot predates must
resume with the value that run trained with (``OLDER_RUN_DEFAULTS``), not with today's default, or the resume
would not be exact. ``load_run_config`` reads the snapshot with those values filled in, under the user's
overrides; ``older_run_defaults`` lists them as ``key=value`` overrides.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import TypeVar

from mgt.config import load_config, read_yaml

T = TypeVar("T")

# Loss terms added after runs were started, with the value those runs trained with (a resume stays exact).
OLDER_RUN_DEFAULTS = {("loss", "normal_weight"): "0"}


def older_run_defaults(cls: type, cfg_path: str | Path) -> list[str]:
    """``key=value`` overrides for the fields of ``cls`` a run's saved config predates (``OLDER_RUN_DEFAULTS``).

    Args:
        cls: the run's config dataclass (``TrainConfig``, ``NormalTrainConfig``); only its own sections count.
        cfg_path: the run's saved ``config.yaml``.
    Returns:
        ``"section.key=value"`` strings, in ``OLDER_RUN_DEFAULTS`` order, one per entry whose section is a field of
        ``cls`` and a mapping in the saved file that lacks the key (empty for a run as new as the code).
    """
    saved = read_yaml(cfg_path, "run config") or {}
    if not isinstance(saved, dict):
        raise ValueError(f"{cfg_path}: expected a mapping of config sections, got {type(saved).__name__}; "
                         "restore the run's config.yaml or start a new run")
    own = {f.name for f in fields(cls)}
    return [f"{section}.{key}={value}" for (section, key), value in OLDER_RUN_DEFAULTS.items()
            if section in own and isinstance(saved.get(section), dict) and key not in saved[section]]


def load_run_config(cls: type[T], run_dir: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> T:
    """The config of the run in ``run_dir`` (its ``config.yaml``), upgraded by ``older_run_defaults``.

    Args:
        cls: the run's config dataclass.
        run_dir: a run folder written by the training harness.
        overrides: the user's ``key=value`` overrides; they are applied after the upgrade, so they win.
    Returns:
        an instance of ``cls``.
    Raises:
        FileNotFoundError: ``run_dir`` has no ``config.yaml``.
        ValueError / KeyError / TypeError: as ``mgt.config.load_config`` for a bad file or override.
    """
    cfg_path = Path(run_dir) / "config.yaml"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{cfg_path}: not a run folder (no config.yaml)")
    upgrade = older_run_defaults(cls, cfg_path)
    try:
        return load_config(cls, cfg_path, upgrade + list(overrides))
    except ValueError as exc:
        text = str(exc)
        raise ValueError(text if str(cfg_path) in text else f"{cfg_path}: {text}") from None
