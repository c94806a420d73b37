"""mgt.training.run_config: a run folder's saved config, upgraded for fields added after the run started."""

from dataclasses import dataclass, field

import pytest
import yaml

from mgt.config import to_dict
from mgt.training.run_config import OLDER_RUN_DEFAULTS, load_run_config, older_run_defaults


@dataclass
class _Loss:
    vertex_weight: float = 1.0
    normal_weight: float = 2.0


@dataclass
class _Config:
    steps: int = 10
    loss: _Loss = field(default_factory=_Loss)


@dataclass
class _NoLoss:
    steps: int = 10


def _save(folder, data):
    (folder / "config.yaml").write_text(yaml.safe_dump(data))
    return folder / "config.yaml"


def test_a_run_older_than_a_field_resumes_with_what_it_trained_with(tmp_path):
    assert OLDER_RUN_DEFAULTS[("loss", "normal_weight")] == "0"
    old = to_dict(_Config(steps=7))
    del old["loss"]["normal_weight"]
    path = _save(tmp_path, old)
    assert older_run_defaults(_Config, path) == ["loss.normal_weight=0"]
    cfg = load_run_config(_Config, tmp_path)
    assert cfg.steps == 7 and cfg.loss.normal_weight == 0.0 and cfg.loss.vertex_weight == 1.0
    assert load_run_config(_Config, str(tmp_path), ["loss.normal_weight=1.5"]).loss.normal_weight == 1.5  # user wins


def test_a_new_run_or_another_config_class_needs_no_upgrade(tmp_path):
    path = _save(tmp_path, to_dict(_Config()))
    assert older_run_defaults(_Config, path) == []
    assert load_run_config(_Config, tmp_path).loss.normal_weight == 2.0
    assert older_run_defaults(_NoLoss, _save(tmp_path, {"steps": 3})) == []  # no 'loss' section of its own


def test_a_folder_without_a_config_is_not_a_run(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a run folder"):
        load_run_config(_Config, tmp_path)
