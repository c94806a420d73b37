from dataclasses import dataclass, field

import pytest

from mgt.config import load_config, to_dict


@dataclass
class Inner:
    a: float = 1.0
    sizes: tuple = (4, 4)


@dataclass
class Outer:
    name: str = "x"
    count: int = 3
    inner: Inner = field(default_factory=Inner)


def test_defaults_yaml_and_overrides(tmp_path):
    assert load_config(Outer) == Outer()
    f = tmp_path / "c.yaml"
    f.write_text("count: 5\ninner:\n  a: 2.5\n")
    cfg = load_config(Outer, f, ["inner.sizes=[2, 8]", "name=abc"])
    assert cfg.count == 5 and cfg.inner.a == 2.5 and cfg.inner.sizes == (2, 8) and cfg.name == "abc"
    assert to_dict(cfg) == {"name": "abc", "count": 5, "inner": {"a": 2.5, "sizes": [2, 8]}}


def test_unknown_keys_and_bad_files_raise(tmp_path):
    with pytest.raises(ValueError, match="unknown key 'inner.b'"):
        load_config(Outer, None, ["inner.b=1"])
    with pytest.raises(ValueError, match="expected key=value"):
        load_config(Outer, None, ["count"])
    f = tmp_path / "c.yaml"
    f.write_text("cuont: 5\n")
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['cuont'\]"):
        load_config(Outer, f)
    f.write_text("count: [1\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_config(Outer, f)
    with pytest.raises(FileNotFoundError):
        load_config(Outer, tmp_path / "missing.yaml")


def test_shipped_default_yaml_equals_code_defaults():
    from pathlib import Path

    from mgt.training.train import TrainConfig

    path = Path(__file__).resolve().parents[1] / "configs" / "default.yaml"
    assert load_config(TrainConfig, path) == TrainConfig()
