import json

import pytest

from mgt.checkpoints import model_from_checkpoint
from mgt.evaluation.evaluate import evaluate, markdown_table
from mgt.model import ModelConfig
from mgt.training.train import TrainConfig, train

TINY = ModelConfig(width=4, latent=8, heads=2, norm="instance", afen_width=4)


@pytest.fixture(scope="module")
def run(tmp_path_factory, tiny_data):
    out = tmp_path_factory.mktemp("evalrun")
    tcfg = TrainConfig(data=str(tiny_data), model=TINY, batch_size=2, steps=2, val_every=2, val_samples=2,
                       warmup_steps=1)
    train(tcfg, out / "run", progress=False)
    return tiny_data, out / "run" / "checkpoints" / "last.pt"


def test_evaluate_table_json_and_heatmaps(run, tmp_path):
    root, ckpt = run
    res = evaluate(root, "val", {"tiny": str(ckpt)}, count=2, heatmaps=(1,), out_dir=tmp_path, progress=False)
    assert set(res["summary"]) == {"body estimate", "tiny", "GT body (unclothed)", "tiny (GT body)"}
    for name, s in res["summary"].items():
        for key in ("p2s_cm", "s2p_cm", "chamfer_cm", "normal_deg", "face_deg", "p2s_cm_icp", "s2p_cm_icp",
                    "face_deg_icp"):
            assert s[key]["mean"] >= 0, (name, key)
        assert s["p2s_cm_icp"]["mean"] <= 1.05 * s["p2s_cm"]["mean"] + 0.05  # alignment does not make it worse
    # per garment: the means of the samples that wear it; every sample wears something
    assert res["per_garment"] and all(r["garments"] for r in res["per_sample"]["tiny"])
    for g, row in res["per_garment"].items():
        sel = [r for r in res["per_sample"]["tiny"] if g in r["garments"]]
        assert row["count"] == len(sel)
        assert row["tiny"]["s2p_cm_icp"] == pytest.approx(sum(r["s2p_cm_icp"] for r in sel) / len(sel))
    for r in res["per_sample"]["tiny"]:  # Chamfer is the mean of both directions
        assert (r["p2s_cm"] + r["s2p_cm"]) / 2 == pytest.approx(r["chamfer_cm"])
    table = markdown_table(res)
    assert table.count("\n|") >= 4 and "body estimate" in table and "Per garment" in table
    saved = json.loads((tmp_path / "results.json").read_text())
    assert len(saved["per_sample"]["tiny"]) == 2
    assert len(list((tmp_path / "heatmaps").glob("sample0001_*.png"))) == 4


def test_model_from_checkpoint_restores_weights_and_checks_topology(run, body):
    _, ckpt = run
    model = model_from_checkpoint(ckpt)
    assert model.cfg.width == 4 and not model.training
    import torch

    bad = torch.load(ckpt, weights_only=False)
    bad["template"] = "0" * 64
    torch.save(bad, ckpt.with_name("bad.pt"))
    with pytest.raises(ValueError, match="another template topology"):
        model_from_checkpoint(ckpt.with_name("bad.pt"))
    bad = torch.load(ckpt, weights_only=False)
    assert bad["hierarchy"] == model.hierarchy_hash
    bad["hierarchy"] = "1" * 64
    torch.save(bad, ckpt.with_name("bad_h.pt"))
    with pytest.raises(ValueError, match="another sampling hierarchy"):
        model_from_checkpoint(ckpt.with_name("bad_h.pt"))
    ckpt.with_name("junk.pt").write_bytes(b"junk")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        model_from_checkpoint(ckpt.with_name("junk.pt"))


def test_export_weights_and_reconstruction_demo(run, tmp_path):
    from mgt.checkpoints import export_weights
    from mgt.cli import main

    _, ckpt = run
    w = export_weights(ckpt, tmp_path / "w.pt", metrics={"p2s_cm": 1.0})
    import torch

    payload = torch.load(w, weights_only=False)
    assert all(v.dtype == torch.float16 for v in payload["model"].values() if v.is_floating_point())
    assert payload["metrics"] == {"p2s_cm": 1.0}
    assert payload["hierarchy"] == model_from_checkpoint(ckpt).hierarchy_hash
    assert main(["demo", "--weights", str(w), "--out", str(tmp_path / "demo")]) == 0
    for name in ("reconstruction.obj", "reconstruction.glb", "demo.png", "report.json"):
        assert (tmp_path / "demo" / name).is_file(), name
    assert main(["demo", "--weights", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "d2")]) == 2


def test_a_start_offset_evaluates_the_same_samples_as_a_full_run(run):
    root, ckpt = run
    full = evaluate(root, "val", {"tiny": str(ckpt)}, count=2, gt_body_upper_bound=False, progress=False)
    part = evaluate(root, "val", {"tiny": str(ckpt)}, start=1, count=5, gt_body_upper_bound=False, progress=False)
    assert part["start"] == 1 and part["count"] == len(full["per_sample"]["tiny"]) - 1
    got, want = part["per_sample"]["tiny"][0], full["per_sample"]["tiny"][1]  # (another batch: float32 rounding)
    assert got["index"] == want["index"] == 1 and got["garments"] == want["garments"]
    # ICP iterates to a tolerance, so it can turn the float32 rounding of another batch into ~1e-4 relative
    tol = {k: 1e-3 if k.endswith("_icp") else 1e-5 for k in want}
    bad = {k: (got[k], want[k]) for k in want
           if k not in ("index", "garments") and got[k] != pytest.approx(want[k], rel=tol[k])}
    assert not bad, bad
    with pytest.raises(ValueError, match="start 99"):
        evaluate(root, "val", {"tiny": str(ckpt)}, start=99, progress=False)
    with pytest.raises(ValueError, match="outside the evaluated samples"):
        evaluate(root, "val", {"tiny": str(ckpt)}, start=1, heatmaps=(0,), progress=False)


def test_degraded_inputs_change_only_what_reads_the_image(run):
    from mgt.data.dataset import Augment

    root, ckpt = run
    kw = dict(count=2, gt_body_upper_bound=False, progress=False)
    clean = evaluate(root, "val", {"tiny": str(ckpt)}, **kw)
    aug = Augment(blur=2.0, noise=0.1, jpeg=20, brightness=0.5)
    bad = evaluate(root, "val", {"tiny": str(ckpt)}, degrade=aug, degrade_seed=3, **kw)
    again = evaluate(root, "val", {"tiny": str(ckpt)}, degrade=aug, degrade_seed=3, **kw)
    assert bad["degrade"]["jpeg"] == 20 and bad["degrade_seed"] == 3 and "degrade" not in clean
    # the body estimate does not read the image; the network does; a seed gives the same inputs again
    assert bad["summary"]["body estimate"] == clean["summary"]["body estimate"]
    assert bad["summary"]["tiny"]["p2s_cm"]["mean"] != clean["summary"]["tiny"]["p2s_cm"]["mean"]
    assert again["summary"] == bad["summary"]


def test_degrade_from_settings_names_a_bad_setting():
    from mgt.data.dataset import Augment
    from mgt.evaluation.evaluate import degrade_from_settings

    with pytest.raises(ValueError, match="--degrade blurr=1"):
        degrade_from_settings(["blurr=1"], "--degrade")  # as `mgt evaluate --degrade` says it
    with pytest.raises(ValueError, match="^degrade jpeg=120: .*augment.jpeg"):
        degrade_from_settings(["jpeg=120"])
    aug = degrade_from_settings(["blur=1", "jpeg=40"])
    assert isinstance(aug, Augment) and (aug.blur, aug.jpeg) == (1.0, 40)
    assert aug.noise == Augment().noise  # the fields not named keep their defaults
