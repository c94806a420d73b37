"""The checkpoint module: safe loading everywhere (no code runs from a weights file), clear errors, config checks."""

import os
import subprocess
import sys

import pytest
import torch

from mgt.checkpoints import (
    DEFAULT_NORMAL_WEIGHTS,
    DEFAULT_WEIGHTS,
    CheckpointError,
    config_differences,
    export_normal_weights,
    export_weights,
    load_checkpoint,
    model_from_checkpoint,
    normal_model_from_checkpoint,
)
from mgt.model import MGTNet, ModelConfig

SMALL = dict(width=4, latent=8, heads=2, norm="instance", afen_width=4)


class _Payload:
    """Unpickling this calls ``os.system(command)``: what a malicious weights file would carry."""

    def __init__(self, command: str):
        self.command = command

    def __reduce__(self):
        return os.system, (self.command,)


def _evil(path, marker, key="model"):
    torch.save({key: _Payload(f"touch {marker}"), "model_config": {}, "optimizer": {}, "scheduler": {}, "rng": {}},
               path)
    return path


@pytest.fixture()
def evil(tmp_path):
    marker = tmp_path / "PWNED"
    return _evil(tmp_path / "evil.pt", marker), _evil(tmp_path / "evil_normals.pt", marker, "normal_model"), marker


def test_the_payload_really_runs_with_an_unsafe_load(evil):
    """The test payload is live: an unrestricted torch.load executes it (so the refusals below mean something)."""
    path, _, marker = evil
    torch.load(path, weights_only=False)
    assert marker.exists()
    marker.unlink()


def test_every_python_loader_refuses_a_pickled_callable(evil):
    import mgt

    path, normals, marker = evil
    calls = [
        lambda: load_checkpoint(path),
        lambda: model_from_checkpoint(path),
        lambda: normal_model_from_checkpoint(normals),
        lambda: mgt.Reconstructor.from_pretrained(path),
        lambda: mgt.Reconstructor.from_pretrained(DEFAULT_WEIGHTS, normal_weights=normals),
        lambda: export_weights(path, path.with_name("out.pt")),
        lambda: export_normal_weights(normals, path.with_name("out_n.pt")),
    ]
    for call in calls:
        with pytest.raises(CheckpointError, match="refused to load") as info:
            call()
        assert "evil" in str(info.value)
    assert not marker.exists()
    assert not path.with_name("out.pt").exists() and not path.with_name("out_n.pt").exists()


def test_every_cli_entry_point_refuses_a_pickled_callable(evil, tmp_path, capsys):
    from mgt.cli import main

    path, normals, marker = evil
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.yaml").write_text("steps: 10\n")
    _evil(run / "checkpoints" / "last.pt", marker)
    nrun = tmp_path / "nrun"
    (nrun / "checkpoints").mkdir(parents=True)
    (nrun / "config.yaml").write_text("steps: 10\n")
    _evil(nrun / "checkpoints" / "last.pt", marker, "normal_model")
    out = str(tmp_path / "out")
    commands = [
        ["reconstruct", "img.png", "--body", "body.json", "--out", out, "--weights", str(path)],
        ["reconstruct", "img.png", "--body", "body.json", "--out", out, "--refine", "--normal-weights", str(normals)],
        ["video", "clip.mp4", "--bodies", "b.jsonl", "--out", out, "--weights", str(path)],
        ["demo", "--weights", str(path), "--out", out],
        ["evaluate", str(tmp_path / "nodata"), "--model", str(path), "--out", out],
        ["export-weights", str(path), "--out", str(tmp_path / "w.pt")],
        ["export-normals", str(normals), "--out", str(tmp_path / "n.pt")],
        ["train", "--resume", str(run)],
        ["train-normals", "--resume", str(nrun)],
    ]
    for argv in commands:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert "refused to load" in err and "Traceback" not in err, (argv, err)
    assert not marker.exists()
    assert not (tmp_path / "w.pt").exists() and not (tmp_path / "n.pt").exists()


def test_shipped_weights_load_safely():
    for p, key in ((DEFAULT_WEIGHTS, "model"), (DEFAULT_NORMAL_WEIGHTS, "normal_model")):
        assert isinstance(torch.load(p, weights_only=True)[key], dict)
        assert load_checkpoint(p, model_key=key)[key]


def test_unreadable_and_malformed_files_name_the_file(tmp_path, body):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\xff\xfe not a zip")
    with pytest.raises(CheckpointError, match="junk.pt: not a readable checkpoint"):
        load_checkpoint(junk)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")
    cases = {
        "list.pt": [1, 2, 3],
        "int_model.pt": {"model": 5, "model_config": {}},
        "no_config.pt": {"model": {}},
        "str_config.pt": {"model": {}, "model_config": "width=8"},
    }
    for name, payload in cases.items():
        torch.save(payload, tmp_path / name)
        with pytest.raises(CheckpointError, match=name):
            load_checkpoint(tmp_path / name)
    model = MGTNet(ModelConfig(**SMALL), body.template_vertices, body.faces)
    state = model.state_dict()
    nan_state = {k: v.clone() for k, v in state.items()}
    first = next(k for k, v in nan_state.items() if v.is_floating_point())
    nan_state[first].view(-1)[0] = float("nan")
    torch.save({"model": nan_state, "model_config": dict(model.cfg.__dict__)}, tmp_path / "nan.pt")
    with pytest.raises(CheckpointError, match=r"nan.pt: corrupt weights: NaN or inf in " + first.replace(".", r"\.")):
        load_checkpoint(tmp_path / "nan.pt")


def test_weights_of_another_config_say_what_differs(tmp_path, body):
    from dataclasses import asdict

    model = MGTNet(ModelConfig(**SMALL), body.template_vertices, body.faces)
    cfg = asdict(model.cfg)
    wider = dict(cfg, width=8)
    torch.save({"model": model.state_dict(), "model_config": wider}, tmp_path / "w8.pt")
    with pytest.raises(CheckpointError, match=r"w8.pt: weights do not match the model config .*shape of"):
        model_from_checkpoint(tmp_path / "w8.pt")
    state = dict(model.state_dict())
    state["extra.weight"] = torch.zeros(2)
    torch.save({"model": state, "model_config": cfg}, tmp_path / "extra.pt")
    with pytest.raises(CheckpointError, match="unexpected extra.weight"):
        model_from_checkpoint(tmp_path / "extra.pt")
    torch.save({"model": model.state_dict(), "model_config": dict(cfg, widht=4)}, tmp_path / "typo.pt")
    with pytest.raises(CheckpointError, match="typo.pt: invalid model_config.*widht"):
        model_from_checkpoint(tmp_path / "typo.pt")
    torch.save({"model": model.state_dict(), "model_config": cfg}, tmp_path / "ok.pt")
    assert model_from_checkpoint(tmp_path / "ok.pt").cfg.width == 4


def test_config_differences_lists_nested_fields():
    a = {"width": 16, "blocks": 2, "loss": {"w": 1.0}, "gone": 1}
    b = {"width": 8, "blocks": 2, "loss": {"w": 0.5}, "new": True}
    assert config_differences(a, b) == ["gone: 1 -> '<missing>'", "loss.w: 1.0 -> 0.5", "new: '<missing>' -> True",
                                        "width: 16 -> 8"]
    assert config_differences(a, a) == []


def test_a_refused_file_runs_nothing_in_a_fresh_process(tmp_path):
    """End to end through the installed command: the marker the payload would create never appears."""
    marker = tmp_path / "PWNED2"
    path = _evil(tmp_path / "evil2.pt", marker)
    proc = subprocess.run([sys.executable, "-m", "mgt.cli", "export-weights", str(path), "--out",
                           str(tmp_path / "o.pt")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "refused to load" in proc.stderr and "Traceback" not in proc.stderr
    assert not marker.exists()
