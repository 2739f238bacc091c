"""The hrstereo command line: demo, match, errors and log format."""
import io
import json
import logging

import numpy as np
import pytest

from hrstereo.cli import main
from hrstereo.io import read_pfm
from hrstereo.log import setup_logging


def test_demo_writes_results(tmp_path):
    assert main(["demo", "--out", str(tmp_path), "--size", "320x240", "--seed", "3", "--guide", "simulated"]) == 0
    for name in ("left.png", "right.png", "disp0GT.pfm", "disparity.pfm", "disparity.png", "summary.json",
                 "result.json", "depth.png", "depth.pfm", "sigma.pfm", "valid.png", "occlusion.png", "cloud.ply"):
        assert (tmp_path / name).stat().st_size > 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["guide"] == "simulated"
    assert summary["valid_gt_pct"] > 80 and summary["bad2_pct"] < 5
    assert set(summary["timings_s"]) >= {"guidance", "upsample", "occlusion", "guided_filter", "sgbmp", "depth"}
    d = read_pfm(tmp_path / "disparity.pfm")
    assert d.shape == (240, 320) and np.isinf(d).any()  # PFM stores invalid as inf


def test_match_runs_on_files_and_matches_the_api(tmp_path):
    main(["demo", "--out", str(tmp_path), "--size", "320x240", "--seed", "4", "--guide", "simulated", "--no-ply"])
    out = tmp_path / "m.pfm"
    rc = main(["match", str(tmp_path / "left.png"), str(tmp_path / "right.png"), "-o", str(out),
               "--num-disparities", "64", "--preview", str(tmp_path / "m.png")])
    assert rc == 0
    d = read_pfm(out)
    gt = read_pfm(tmp_path / "disp0GT.pfm")
    ok = np.isfinite(d) & np.isfinite(gt)
    assert ok.mean() > 0.5 and np.median(np.abs(d[ok] - gt[ok])) < 0.5
    # the API on the same files: the command adds nothing and loses nothing (inf -> NaN aside)
    from hrstereo.io import read_image
    from hrstereo.sgbmp import SGBMP
    api = SGBMP(num_disparities=64).compute(read_image(tmp_path / "left.png"),
                                            read_image(tmp_path / "right.png"))
    np.testing.assert_array_equal(np.isfinite(d), np.isfinite(api))
    np.testing.assert_array_equal(d[np.isfinite(d)], api[np.isfinite(api)])


def test_missing_file_is_one_clear_error(tmp_path, capsys):
    rc = main(["match", str(tmp_path / "nope.png"), str(tmp_path / "nope.png"), "-o", str(tmp_path / "x.pfm")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot read image" in err[0] and "nope.png" in err[0]
    assert not (tmp_path / "x.pfm").exists()


def test_bad_matcher_option_is_reported(tmp_path, capsys):
    main(["demo", "--out", str(tmp_path), "--size", "320x240", "--guide", "simulated", "--no-ply"])
    rc = main(["match", str(tmp_path / "left.png"), str(tmp_path / "right.png"), "-o", str(tmp_path / "x.pfm"),
               "--block-size", "4"])
    assert rc == 2
    assert "block_size must be odd" in capsys.readouterr().err


def test_journald_priorities(monkeypatch):
    monkeypatch.setenv("JOURNAL_STREAM", "8:1234")
    buf = io.StringIO()
    log = setup_logging(0, stream=buf)
    logging.getLogger("hrstereo.test").warning("disk nearly full")
    logging.getLogger("hrstereo.test").error("camera timeout")
    lines = buf.getvalue().splitlines()
    assert lines == ["<4>hrstereo.test: disk nearly full", "<3>hrstereo.test: camera timeout"]
    log.handlers.clear()


def _garbage(path, seed=7):
    path.write_bytes(np.random.default_rng(seed).bytes(3000))
    return path


def test_binary_garbage_is_quoted_short(tmp_path, capsys):
    # every file a user names that should be text: one line naming the file, a short escaped
    # excerpt at most (it once quoted 300 raw bytes, or said only "'utf-8' codec can't decode")
    import cv2
    img = tmp_path / "im.png"
    cv2.imwrite(str(img), np.zeros((24, 32), np.uint8))
    runs = [
        ["run", str(img), str(img), "--calib", str(_garbage(tmp_path / "calib.txt")), "--out",
         str(tmp_path / "o1")],
        ["run", str(img), str(img), "--calib", str(_garbage(tmp_path / "Q.dat", 8)), "--out",
         str(tmp_path / "o2")],
        ["serve", "--config", str(_garbage(tmp_path / "config.toml")), "--check"],
        ["batch", str(_garbage(tmp_path / "pairs.txt")), "--out", str(tmp_path / "o3")],
    ]
    for argv in runs:
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        named = next(a for a in argv if a.startswith(str(tmp_path)) and not a.endswith("im.png"))
        assert len(err) == 1 and named in err[0], (argv, err)
        assert len(err[0]) - len(named) < 200 and err[0].isascii(), err[0]


def test_verbosity_goes_before_or_after_the_subcommand(tmp_path, capsys):
    args = ["--out", str(tmp_path), "--size", "96x64", "--guide", "simulated", "--no-ply"]
    for argv in (["-q", "demo", *args], ["demo", *args, "-q"]):
        capsys.readouterr()
        assert main(argv) == 0
        assert capsys.readouterr().err == ""  # errors only
    assert main(["demo", *args]) == 0
    assert "INFO" in capsys.readouterr().err
    assert main(["demo", *args, "-v"]) == 0
    from hrstereo.cli import build_parser
    assert build_parser().parse_args(["-v", "serve", "--config", "c.toml"]).verbose == 1
    assert build_parser().parse_args(["serve", "--config", "c.toml", "-vv"]).verbose == 2


def test_info_reports_the_installation(capsys):
    assert main(["info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["hrstereo"] and "CPUExecutionProvider" in info["providers"]
    assert info["model"]["present"] and len(info["model"]["sha256"]) == 64
    assert info["openmp_threads"] >= 1


def test_threads_sets_the_matcher_too(tmp_path):
    # one --threads for onnxruntime and the kernels' OpenMP, not OMP_NUM_THREADS
    from hrstereo import _sgbmp, cli, sgbmp
    before = sgbmp.get_num_threads()
    seen = []
    real = cli.cmd_demo
    cli_demo = lambda args: (seen.append((sgbmp.get_num_threads(),  # noqa: E731
                                          _sgbmp.parallel_threads())), real(args))[1]
    import unittest.mock
    with unittest.mock.patch.object(cli, "cmd_demo", cli_demo):
        assert main(["demo", "--out", str(tmp_path), "--size", "96x64", "--guide", "simulated",
                     "--no-ply", "--threads", "1"]) == 0
    assert seen == [(1, 1)]  # during the command
    assert sgbmp.get_num_threads() == before  # and back afterwards


def test_ply_without_calibration_is_refused_before_computing(tmp_path, capsys):
    import cv2
    img = tmp_path / "im.png"
    cv2.imwrite(str(img), np.zeros((24, 32), np.uint8))
    assert main(["run", str(img), str(img), "--out", str(tmp_path / "o"), "--ply"]) == 2
    assert "--ply needs --calib" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_bash_completion_completes_commands_and_options(tmp_path, capsys):
    # sourced into a real bash: the subcommand, then its own options
    import shutil
    import subprocess
    if shutil.which("bash") is None:
        pytest.skip("no bash")
    assert main(["completion"]) == 0
    script = tmp_path / "hrstereo.bash"
    script.write_text(capsys.readouterr().out)
    probe = (f'source {script}; COMP_WORDS=(hrstereo ser); COMP_CWORD=1; _hrstereo; '
             'echo "${COMPREPLY[@]}"; COMP_WORDS=(hrstereo serve --pr); COMP_CWORD=2; _hrstereo; '
             'echo "${COMPREPLY[@]}"')
    out = subprocess.run(["bash", "-c", probe], capture_output=True, text=True, cwd=tmp_path,
                         check=True).stdout.splitlines()
    assert out[0] == "serve" and out[1].split() == ["--probe"]
