"""Guides by name: the registry, Pipeline(guide=name) and --guide on the commands."""
import json

import numpy as np
import pytest

from hrstereo.cli import main
from hrstereo.errors import ConfigError
from hrstereo.guidance import DEFAULT_GUIDE, GUIDES, CoarseGuide, FusedGuide, OnnxGuide, make_guide
from hrstereo.pipeline import Pipeline
from hrstereo.synthetic import make_scene


def test_names():
    assert GUIDES == ("psmnu", "coarse", "fused") and DEFAULT_GUIDE in GUIDES
    assert isinstance(make_guide("coarse", num_disparities=64), CoarseGuide)
    assert isinstance(make_guide("psmnu"), OnnxGuide)
    assert isinstance(make_guide("fused"), FusedGuide)
    with pytest.raises(ValueError, match="unknown guide 'sgm'; choose one of psmnu, coarse, fused"):
        make_guide("sgm")
    with pytest.raises(ValueError, match="coarse guide uses no model"):
        make_guide("coarse", model="m.onnx")


def test_pipeline_takes_a_name():
    s = make_scene(160, 256, seed=5)
    p = Pipeline(guide="coarse", num_disparities=80)
    assert p.guide.num_disparities == 80 and p.describe()["guide"] == "coarse"
    r = p.process(s.left, s.right)
    ok = np.isfinite(s.disparity) & np.isfinite(r.disparity)
    assert ok.sum() > 0.8 * np.isfinite(s.disparity).sum()
    assert np.median(np.abs(r.disparity - s.disparity)[ok]) < 0.5
    assert r.num_disparities == 80
    assert Pipeline().describe()["guide"] == DEFAULT_GUIDE
    with pytest.raises(ConfigError, match="unknown guide"):
        Pipeline(guide="nope")


def test_fused_pipeline_runs():
    s = make_scene(160, 256, seed=6)
    r = Pipeline(guide="fused", num_disparities=80).process(s.left, s.right)
    ok = np.isfinite(s.disparity) & np.isfinite(r.disparity)
    assert np.median(np.abs(r.disparity - s.disparity)[ok]) < 0.5


def test_demo_and_run_take_a_guide(tmp_path):
    assert main(["demo", "--out", str(tmp_path / "d"), "--size", "320x240", "--guide", "coarse",
                 "--no-ply"]) == 0
    summary = json.loads((tmp_path / "d" / "summary.json").read_text())
    assert summary["guide"] == "coarse" and summary["valid_gt_pct"] > 80
    d = tmp_path / "d"
    rc = main(["run", str(d / "left.png"), str(d / "right.png"), "--guide", "coarse",
               "--num-disparities", "96", "--out", str(tmp_path / "r")])
    assert rc == 0
    side = json.loads((tmp_path / "r" / "result.json").read_text())
    assert side["params"]["guide"] == "coarse"


def test_run_rejects_a_model_for_the_coarse_guide(tmp_path, capsys):
    a = tmp_path / "a.png"
    import cv2
    cv2.imwrite(str(a), np.zeros((32, 48), np.uint8))
    rc = main(["run", str(a), str(a), "--guide", "coarse", "--model", "m.onnx", "--out",
               str(tmp_path / "o")])
    assert rc == 2 and "coarse guide uses no model" in capsys.readouterr().err


def test_default_falls_back_to_coarse_without_the_built_in_model(monkeypatch, tmp_path, caplog):
    import hrstereo.guidance.onnx_guide as og
    from hrstereo.errors import ModelError
    monkeypatch.setattr(og, "DEFAULT_MODEL", tmp_path / "psmnu_small.onnx")
    with caplog.at_level("WARNING"):
        p = Pipeline()
    assert p.describe()["guide"] == "coarse" and "using the coarse guide instead" in caplog.text
    with pytest.raises(ModelError):  # a guide that needs the model, named: no fallback
        Pipeline(guide="fused")


def test_eval_methods_run():
    from hrstereo.eval.methods import build
    s = make_scene(128, 192, seed=9)
    for name, (method, run) in build("sgbmp-coarse,sgbmp-fused").items():
        d = run(s.left, s.right, 64).disparity
        ok = np.isfinite(d) & np.isfinite(s.disparity)
        assert d.shape == s.disparity.shape and ok.mean() > 0.7, name
        assert np.median(np.abs(d - s.disparity)[ok]) < 0.5, name
