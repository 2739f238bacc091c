"""hrstereo run and batch on files: outputs, resume, a bad pair, exit codes, one clear error."""
import json
import shutil

import cv2
import numpy as np
import pytest

from hrstereo.cli import main
from hrstereo.synthetic import make_scene


@pytest.fixture(scope="module")
def pair_dir(tmp_path_factory):
    """A Middlebury-style folder: two good scenes with calib.txt and one with a broken image."""
    root = tmp_path_factory.mktemp("pairs")
    for i, name in enumerate(("a_scene", "b_scene")):
        s = make_scene(96, 128, seed=20 + i)
        d = root / name
        d.mkdir()
        cv2.imwrite(str(d / "im0.png"), s.left[:, :, ::-1])
        cv2.imwrite(str(d / "im1.png"), s.right[:, :, ::-1])
        (d / "calib.txt").write_text("cam0=[300 0 64; 0 300 48; 0 0 1]\ncam1=[300 0 66; 0 300 48; 0 0 1]\n"
                                     "doffs=2\nbaseline=200\nwidth=128\nheight=96\nndisp=64\n")
    bad = root / "c_broken"
    bad.mkdir()
    shutil.copy(root / "a_scene" / "im0.png", bad / "im0.png")
    (bad / "im1.png").write_bytes(b"truncated")
    return root


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from conftest_models import build_model
    # a constant guide at 24 px (full resolution) with sigma ~ 10 px
    scale = 128 / 96
    return build_model(tmp_path_factory.mktemp("m") / "m.onnx", disparity=24 / scale,
                       log_variance=2 * np.log(10 / scale), max_disparity=48)


def test_run_writes_every_output(tmp_path, pair_dir, model):
    scene = pair_dir / "a_scene"
    rc = main(["run", str(scene / "im0.png"), str(scene / "im1.png"), "--calib", str(scene / "calib.txt"),
               "--model", str(model), "--out", str(tmp_path), "--ply", "--threads", "1",
               "--param", "occlusion_sigma=8"])
    assert rc == 0
    side = json.loads((tmp_path / "result.json").read_text())
    for f in side["files"].values():
        assert (tmp_path / f).stat().st_size > 0
    assert side["params"]["ppsr"]["occlusion_sigma"] == 8
    assert len(side["params"]["model"]["sha256"]) == 64
    assert side["calibration"]["baseline"] == pytest.approx(0.2) and side["valid_pct"] > 50


def test_run_missing_model_is_one_clear_error(tmp_path, pair_dir, capsys):
    scene = pair_dir / "a_scene"
    rc = main(["run", str(scene / "im0.png"), str(scene / "im1.png"), "--model", str(tmp_path / "x.onnx"),
               "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no PSMNU model at" in err[0]


def test_run_bad_param(tmp_path, pair_dir, model, capsys):
    scene = pair_dir / "a_scene"
    rc = main(["run", str(scene / "im0.png"), str(scene / "im1.png"), "--model", str(model),
               "--out", str(tmp_path), "--param", "lamda_b=3"])
    assert rc == 2 and "Invalid field 'lamda_b'" in capsys.readouterr().err


def test_batch_resumes_and_reports_the_bad_pair(tmp_path, pair_dir, model, capsys):
    args = ["batch", str(pair_dir), "--out", str(tmp_path), "--model", str(model), "--threads", "1"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "3 pairs: 2 processed, 0 already done with these parameters, 1 failed" in err
    assert "c_broken" in err
    assert (tmp_path / "a_scene" / "result.json").exists() and not (tmp_path / "c_broken" / "result.json").exists()
    stamp = (tmp_path / "a_scene" / "result.json").stat().st_mtime_ns
    assert main(args) == 1
    assert "2 already done with these parameters, 1 failed" in capsys.readouterr().err
    assert (tmp_path / "a_scene" / "result.json").stat().st_mtime_ns == stamp
    # another guide (as after a serve run with other settings): not "already done", redone
    assert main([*args, "--guide", "fused"]) == 1
    err = capsys.readouterr().err
    assert "2 processed (2 redone: done before with other parameters)" in err
    side = json.loads((tmp_path / "a_scene" / "result.json").read_text())
    assert side["params"]["guide"] == "fused" and len(side["params_sha256"]) == 64
    assert main([*args, "--guide", "fused"]) == 1
    assert "2 already done with these parameters" in capsys.readouterr().err


def test_batch_left_right_folders_and_list(tmp_path, pair_dir, model):
    lr = tmp_path / "lr"
    (lr / "left").mkdir(parents=True)
    (lr / "right").mkdir()
    shutil.copy(pair_dir / "a_scene" / "im0.png", lr / "left" / "0001.png")
    shutil.copy(pair_dir / "a_scene" / "im1.png", lr / "right" / "0001.png")
    assert main(["batch", str(lr), "--out", str(tmp_path / "o1"), "--model", str(model)]) == 0
    assert (tmp_path / "o1" / "0001" / "result.json").exists()
    lst = tmp_path / "pairs.txt"
    lst.write_text("# left right calib\nlr/left/0001.png lr/right/0001.png\n")
    assert main(["batch", str(lst), "--out", str(tmp_path / "o2"), "--model", str(model)]) == 0
    assert len(list((tmp_path / "o2").glob("*/result.json"))) == 1


def test_batch_empty_input(tmp_path, model, capsys):
    assert main(["batch", str(tmp_path), "--out", str(tmp_path / "o"), "--model", str(model)]) == 2
    assert "no stereo pairs" in capsys.readouterr().err


def test_min_confidence_reaches_the_pipeline(tmp_path, pair_dir, model):
    scene = pair_dir / "a_scene"
    args = ["run", str(scene / "im0.png"), str(scene / "im1.png"), "--calib",
            str(scene / "calib.txt"), "--model", str(model), "--threads", "1"]
    assert main(args + ["--out", str(tmp_path / "strict"), "--min-confidence", "0.9"]) == 0
    assert main(args + ["--out", str(tmp_path / "all"), "--min-confidence", "0"]) == 0
    strict = json.loads((tmp_path / "strict" / "result.json").read_text())
    dense = json.loads((tmp_path / "all" / "result.json").read_text())
    assert strict["confidence"]["min_confidence"] == 0.9 == strict["params"]["confidence"][
        "min_confidence"]
    assert dense["confidence"] == {"min_confidence": 0, "kept_pct": 100.0,
                                   "dense_valid_pct": dense["valid_pct"],
                                   "disparity_floor_px": strict["confidence"]["disparity_floor_px"]}
    assert strict["valid_pct"] < dense["valid_pct"] == strict["confidence"]["dense_valid_pct"]
    assert "dense" in strict["files"] and "dense" not in dense["files"]


@pytest.mark.parametrize("value", ["1.5", "-0.2"])
def test_bad_min_confidence_is_one_clear_error(tmp_path, pair_dir, capsys, value):
    scene = pair_dir / "a_scene"
    rc = main(["run", str(scene / "im0.png"), str(scene / "im1.png"), "--out", str(tmp_path),
               "--guide", "coarse", "--min-confidence", value])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "min_confidence must be in [0, 1]" in err[0]
    assert not list(tmp_path.iterdir())


def test_batch_goes_on_whatever_a_pair_raises(tmp_path, pair_dir, caplog):
    # before: only ValueError, TypeError, OSError and HRStereoError were caught, so a cv2.error
    # from a bad calibration (or any bug on one pair) ended the batch before the good pairs
    from hrstereo.pipeline import Pipeline
    from hrstereo.pipeline.files import find_pairs, run_batch

    class Boom(Exception):
        pass

    pipe = Pipeline(guide="coarse")
    real = pipe.process

    def process(left, right, calib=None, **kw):
        if process.calls == 0:
            process.calls += 1
            raise Boom("cv2.error in stereoRectify")
        return real(left, right, calib, **kw)
    process.calls = 0
    pipe.process = process
    pairs = [p for p in find_pairs(pair_dir) if p.name != "c_broken"]
    summary = run_batch(pipe, pairs, tmp_path)
    assert summary.done == ["b_scene"]
    assert summary.failed == [("a_scene", "Boom: cv2.error in stereoRectify")]
    assert "pair a_scene failed: Boom: cv2.error in stereoRectify" in caplog.text
    assert (tmp_path / "b_scene" / "result.json").is_file()


def test_list_file_paths_may_hold_spaces(tmp_path, pair_dir):
    from hrstereo.errors import ConfigError
    from hrstereo.pipeline.files import find_pairs
    folder = tmp_path / "survey 2026"
    folder.mkdir()
    for n in ("im0.png", "im1.png", "calib.txt"):
        shutil.copy(pair_dir / "a_scene" / n, folder / n.replace("im", "view "))
    lst = tmp_path / "pairs.txt"
    lst.write_text('"survey 2026/view 0.png" \'survey 2026/view 1.png\' '
                   '"survey 2026/calib.txt"  # one pair\n')
    (spec,) = find_pairs(lst)
    assert spec.left == folder / "view 0.png" and spec.right == folder / "view 1.png"
    assert spec.calib == folder / "calib.txt" and spec.left.is_file()
    lst.write_text('"survey 2026/view 0.png survey\n')
    with pytest.raises(ConfigError, match=r"pairs.txt:1: No closing quotation"):
        find_pairs(lst)


def test_a_pair_another_process_writes_is_skipped_not_redone(tmp_path, pair_dir, caplog):
    # the service and `hrstereo batch` over its backlog must never write one pair's files at
    # once: an OS lock in the output folder (flock: per open file, so this process can hold it)
    import fcntl
    import os
    from hrstereo.pipeline import Pipeline
    from hrstereo.pipeline.files import LOCK, find_pairs, run_batch
    from hrstereo.service.process import clean_outputs
    busy = tmp_path / "a_scene"
    busy.mkdir()
    fd = os.open(busy / LOCK, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        pairs = [p for p in find_pairs(pair_dir) if p.name != "c_broken"]
        summary = run_batch(Pipeline(guide="coarse"), pairs, tmp_path)
        assert summary.done == ["b_scene"] and summary.busy == ["a_scene"] and not summary.skipped
        assert summary.line().endswith("1 being written by another process (run again later)")
        assert "pair a_scene skipped:" in caplog.text and "being written by another process" \
            in caplog.text
        assert clean_outputs(tmp_path) == 0 and busy.is_dir()  # not a crash's leftover
    finally:
        os.close(fd)
    assert clean_outputs(tmp_path) == 1 and not busy.exists()


def test_match_to_an_unwritable_preview_writes_nothing(tmp_path, pair_dir, capsys):
    scene = pair_dir / "a_scene"
    (tmp_path / "blocker").write_text("a file where a folder should be")
    out = tmp_path / "d.pfm"
    rc = main(["match", str(scene / "im0.png"), str(scene / "im1.png"), "-o", str(out),
               "--num-disparities", "32", "--preview", str(tmp_path / "blocker" / "p.png")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "blocker" in err[0]
    assert not out.exists()


def test_demo_with_a_bad_size_leaves_no_folder(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--size", "8x8", "--guide", "coarse"]) == 2
    assert not out.exists()


def test_a_failed_pair_leaves_no_folder(tmp_path, pair_dir):
    # review: the writability check and the lock made the output folder before loading, so a
    # bad pair left a folder holding only the lock file
    from hrstereo.pipeline import Pipeline
    from hrstereo.pipeline.files import LOCK, find_pairs, run_batch
    summary = run_batch(Pipeline(guide="coarse"), find_pairs(pair_dir), tmp_path)
    assert [n for n, _ in summary.failed] == ["c_broken"]
    assert not (tmp_path / "c_broken").exists()
    assert not (tmp_path / "a_scene" / LOCK).exists()  # no lock left in finished folders


def test_list_file_keeps_backslashes_of_unquoted_paths(tmp_path):
    from hrstereo.pipeline.files import find_pairs
    lst = tmp_path / "pairs.txt"
    lst.write_text("a\\\\im0.png b\\\\im1.png\n")
    (spec,) = find_pairs(lst)
    assert spec.left.name == "a\\\\im0.png"


def test_list_pairs_are_named_by_file_not_by_line(tmp_path):
    # editing the list (a comment, a blank line, a pair removed) keeps every output folder name,
    # so resume still finds them
    from hrstereo.pipeline.files import find_pairs
    lst = tmp_path / "pairs.txt"
    lst.write_text("flight1/Adirondack/im0.png flight1/Adirondack/im1.png\n"
                   "cam/left_0007.png cam/right_0007.png\n"
                   "a/im0.png a/im1.png\nb/a/im0.png b/a/im1.png\n")
    names = [p.name for p in find_pairs(lst)]
    assert names == ["Adirondack", "left_0007", "a__im0", "b__a__im0"]
    lst.write_text("# the survey of 17 December\n\ncam/left_0007.png cam/right_0007.png\n"
                   "flight1/Adirondack/im0.png flight1/Adirondack/im1.png\n")
    assert [p.name for p in find_pairs(lst)] == ["left_0007", "Adirondack"]
    from hrstereo.errors import ConfigError
    lst.write_text("../im0.png ../im1.png\n")  # would name the output folder ".."
    with pytest.raises(ConfigError, match="in no named folder"):
        find_pairs(lst)


def test_batch_with_the_services_config_reproduces_its_pipeline(tmp_path, pair_dir):
    # a serve run configured with coarse / 64 disparities: batch --config processes the backlog
    # with the same guide and parameters (it once used the defaults, fused / 144)
    from pathlib import Path
    example = Path(__file__).resolve().parents[2] / "systemd" / "config.example.toml"
    text = example.read_text().replace('# guide = "fused"', 'guide = "coarse"')
    text = text.replace('calibration = "/etc/hrstereo/calib.yaml"',
                        f'calibration = "{pair_dir / "a_scene" / "calib.txt"}"')
    text = text.replace("# num_disparities = 512", "num_disparities = 64")
    config = tmp_path / "config.toml"
    config.write_text(text)
    out = tmp_path / "depth"
    assert main(["batch", str(pair_dir), "--out", str(out), "--config", str(config)]) == 1
    side = json.loads((out / "a_scene" / "result.json").read_text())
    assert side["params"]["guide"] == "coarse" and side["num_disparities"] == 64
    # each pair's own calibration, as the service used the copy beside each raw pair
    assert side["inputs"]["calibration"].endswith("a_scene/calib.txt")
    b = json.loads((out / "b_scene" / "result.json").read_text())
    assert b["inputs"]["calibration"].endswith("b_scene/calib.txt")
    assert side["depth"] is not None
    # the service's outputs: its default subset, float maps as TIFF
    from hrstereo.service.config import PipelineSection
    assert set(side["files"]) <= set(PipelineSection().outputs)
    assert side["files"]["disparity"] == "disparity.tiff"
    assert not (out / "a_scene" / "sigma.pfm").exists()


def test_resume_follows_what_decides_the_files_not_how_it_ran(tmp_path, pair_dir, model, capsys):
    args = ["batch", str(pair_dir), "--out", str(tmp_path), "--model", str(model)]
    main([*args, "--threads", "2"])
    capsys.readouterr()
    main([*args, "--threads", "1"])  # threads change the speed, not the files
    assert "2 already done with these parameters" in capsys.readouterr().err
    main([*args, "--float-format", "tiff"])  # other files asked for: made, not skipped
    assert "2 processed (2 redone" in capsys.readouterr().err
    assert (tmp_path / "a_scene" / "disparity.tiff").is_file()
    assert not (tmp_path / "a_scene" / "disparity.pfm").exists()
    main([*args, "--float-format", "tiff", "--outputs", "disparity,depth_png"])
    assert "2 processed (2 redone" in capsys.readouterr().err
    assert sorted(f.name for f in (tmp_path / "a_scene").iterdir()) == [
        "depth.png", "disparity.tiff", "result.json"]
