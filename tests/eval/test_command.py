"""``hrstereo eval`` end to end on generated scenes: every report file, the schema, the ordering."""
import csv
import json

import cv2
import numpy as np
import pytest

from hrstereo import __version__
from hrstereo.cli import main
from hrstereo.eval.runner import ROW_KEYS

SCENES = "synthetic:2:128x96"


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    assert main(["-q", "eval", SCENES, "--methods", "gt,gt-noisy,sgbm,sgbmur", "--report",
                 str(out), "--tile-width", "64"]) == 0
    return out


def test_every_file(report):
    for f in ("results.json", "table1.md", "metrics.csv", "table1_all.csv", "table1_nonocc.csv",
              "index.html", "figures/grid.png", "figures/scene000.png", "figures/scene001.png",
              "figures/bad_vs_threshold.png", "figures/error_histogram.png"):
        assert (report / f).is_file(), f


def test_results_schema(report):
    r = json.loads((report / "results.json").read_text())
    assert r["software"]["hrstereo"] == __version__
    assert len(r["model"]["sha256"]) == 64
    assert r["data"] == SCENES and r["cases"] == ["scene000", "scene001"]
    rows = r["results"]
    assert len(rows) == 2 * 4 * 2
    assert all(list(row) == list(ROW_KEYS) for row in rows)
    assert {row["mask"] for row in rows} == {"all", "nonocc"}
    assert all(isinstance(row[k], (int, float)) for row in rows for k in ROW_KEYS[3:])
    assert r["counts"]["all"] is None  # no sgbmp in this run


def test_ground_truth_beats_noisy(report):
    rows = json.loads((report / "results.json").read_text())["results"]
    by = {(x["scene"], x["method"], x["mask"]): x for x in rows}
    for scene in ("scene000", "scene001"):
        for mask in ("all", "nonocc"):
            gt, noisy = by[(scene, "gt", mask)], by[(scene, "gt-noisy", mask)]
            assert all(gt[k] == 0 for k in ROW_KEYS[3:-1])
            for k in ("bad0.5", "bad1", "invalid", "avgErr", "rms", "stdErr", "A50"):
                assert gt[k] < noisy[k], (scene, mask, k)
            assert noisy["avgErr"] == pytest.approx(0.8, abs=0.05)  # E|N(0, 1)|
            # OpenCV leaves its leftmost columns and occlusions invalid
            assert by[(scene, "sgbm", mask)]["invalid"] > noisy["invalid"]


def test_tables_and_csv(report):
    md = (report / "table1.md").read_text()
    assert md.count("## Table I") == 2 and "| scene000 | gt | **0.00** |" in md
    with open(report / "table1_all.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["scene", "method", "bad1", "invalid", "avgErr", "stdErr", "time"]
    assert len(rows) == 3 * 4 and rows[-1]["scene"] == "average"
    with open(report / "metrics.csv") as f:
        assert len(list(csv.DictReader(f))) == 16
    html = (report / "index.html").read_text()
    assert "figures/grid.png" in html and html.count("<table>") == 4
    # the summary (the mean over the cases) comes first; the per-case tables fold away
    summary, rest = html.split("<h2>Table I", 1)
    assert "Summary" in summary and summary.count("<table>") == 2
    assert summary.count("average") == 2 * 4  # one row per method and mask, the means only
    assert rest.count("<details>") == 2
    assert 'href="figures/scene000.png"' in html and 'href="figures/scene001.png"' in html


def test_grid_layout(report):
    from hrstereo.eval.figures import colour_bar
    grid = cv2.imread(str(report / "figures/grid.png"))
    row = cv2.imread(str(report / "figures/scene000.png"))
    assert row.shape[1] == 64 * (2 + 2 * 4)
    assert grid.shape[1] == max(row.shape[1], 1100)  # padded to the key's width
    # header, two rows, one separator, and the key under them
    assert grid.shape[0] == 28 + 2 * row.shape[0] + 2 + 44
    np.testing.assert_array_equal(grid[:28 + row.shape[0], row.shape[1]:], 255)  # white padding
    key = grid[-44:, :, ::-1]  # the key, RGB: both colour bars as colour_error/_disparity use
    np.testing.assert_array_equal(key[6:18, 6:166], colour_bar(cv2.COLORMAP_TURBO, 160))
    assert any(np.array_equal(key[6:18, x:x + 160], colour_bar(cv2.COLORMAP_VIRIDIS, 160))
               for x in range(166, 600))


@pytest.mark.slow
def test_pipeline_methods(tmp_path):
    # the built-in model on one small scene; both guided methods and the guide alone
    assert main(["-q", "eval", "synthetic:1:160x96", "--methods", "psmnu,sgbmp,sgbmp-noprior,sgbm",
                 "--report", str(tmp_path), "--no-warmup", "--threads", "1"]) == 0
    r = json.loads((tmp_path / "results.json").read_text())
    by = {(x["method"], x["mask"]): x for x in r["results"]}
    assert by[("psmnu", "all")]["invalid"] == 0       # dense
    assert by[("sgbmp", "all")]["invalid"] < 100 and by[("sgbmp", "all")]["time"] > 0
    assert r["counts"]["all"]["rivals"] == ["psmnu", "sgbm"]


def test_list_methods(capsys):
    assert main(["eval", "--list-methods"]) == 0
    assert "sgbmp-noprior" in capsys.readouterr().out


def test_error_unknown_method(tmp_path, capsys):
    assert main(["eval", SCENES, "--methods", "sgbm,nope", "--report", str(tmp_path)]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err


def test_error_unknown_case(tmp_path, capsys):
    assert main(["eval", SCENES, "--cases", "scene009", "--report", str(tmp_path)]) == 2
    assert "no case scene009" in capsys.readouterr().err


def test_error_no_report(capsys):
    assert main(["eval", SCENES]) == 2
    assert "--report OUT is required" in capsys.readouterr().err


def test_error_nothing_to_do(tmp_path, capsys):
    assert main(["eval", "--report", str(tmp_path)]) == 2
    assert "give DATA, --realworld DIR, or both" in capsys.readouterr().err


def test_error_tile_width(tmp_path, capsys):
    assert main(["eval", SCENES, "--methods", "gt", "--report", str(tmp_path),
                 "--tile-width", "8"]) == 2
    assert "tile_width must be in [32, 4096], got 8" in capsys.readouterr().err


@pytest.mark.slow
def test_realworld_only(tmp_path, shared_data):
    d = shared_data / "realworld" / "ShimizuBeam08"
    if not d.is_dir():
        pytest.skip(f"{d} not found")
    assert main(["-q", "eval", "--realworld", str(d), "--report", str(tmp_path),
                 "--no-warmup"]) == 0
    r = json.loads((tmp_path / "results.json").read_text())
    assert r["results"] == [] and r["realworld"][0]["name"] == "ShimizuBeam08"
    v = r["realworld"][0]["valid_pct"]
    assert 0 < v["sgbm"] < v["sgbmp"] <= 100
    assert (tmp_path / "realworld" / "ShimizuBeam08" / "sgbmp" / "depth.png").is_file()
    assert "ShimizuBeam08/side_by_side.png" in (tmp_path / "index.html").read_text()


def test_sdk_layout_is_what_the_middlebury_tools_read(tmp_path):
    # disp0<NAME>.pfm per case and method, scored again here from the files alone: the same
    # numbers as the report's
    from hrstereo.eval.datasets import open_cases
    from hrstereo.eval.metrics import disparity_metrics
    from hrstereo.io import read_pfm
    assert main(["-q", "eval", "synthetic:1:128x96", "--methods", "gt-noisy,sgbm", "--out",
                 str(tmp_path), "--sdk-layout", "--no-warmup"]) == 0
    r = json.loads((tmp_path / "results.json").read_text())
    (name,) = r["cases"]
    case = open_cases("synthetic:1:128x96").load(name)
    folder = tmp_path / "sdk" / name
    assert sorted(f.name for f in folder.iterdir()) == [
        "disp0gtnoisy.pfm", "disp0sgbm.pfm", "timegtnoisy.txt", "timesgbm.txt"]
    for method, sdk in (("gt-noisy", "gtnoisy"), ("sgbm", "sgbm")):
        d = read_pfm(folder / f"disp0{sdk}.pfm")
        m = disparity_metrics(d, case.gt, case.mask, max_disparity=case.num_disparities)
        row = next(x for x in r["results"] if x["method"] == method and x["mask"] == "all")
        assert m["bad1"] == pytest.approx(row["bad1"]) and m["avgErr"] == pytest.approx(row["avgErr"])
        assert float((folder / f"time{sdk}.txt").read_text()) == pytest.approx(row["time"], abs=1e-5)


def test_bad_chart_draws_the_reports_own_means(report):
    # the chart from results.json's rows, recomputed here: pixel for pixel what the report holds
    import numpy as np

    from hrstereo.eval.figures import plot_bad_against_threshold
    r = json.loads((report / "results.json").read_text())
    methods = list(dict.fromkeys(x["method"] for x in r["results"]))
    keys = ("bad0.5", "bad1", "bad2", "bad4")
    means = {m: [float(np.mean([x[k] for x in r["results"] if x["method"] == m
                                and x["mask"] == "all"])) for k in keys] for m in methods}
    want = plot_bad_against_threshold(means, [0.5, 1.0, 2.0, 4.0])
    got = cv2.imread(str(report / "figures" / "bad_vs_threshold.png"))[..., ::-1]
    np.testing.assert_array_equal(got, want)
    assert "figures/bad_vs_threshold.png" in (report / "index.html").read_text()


def test_error_histogram_counts_the_predicted_pixels():
    # the chart's shares: 100 % in the first bin for exact predictions, nothing else
    import numpy as np

    from hrstereo.eval.figures import ERROR_BINS, plot_error_histogram
    exact = np.zeros(len(ERROR_BINS) - 1, int)
    exact[0] = 500
    far = np.zeros(len(ERROR_BINS) - 1, int)
    far[-1] = 10  # everything beyond 8 px
    img = plot_error_histogram({"exact": exact, "far": far})
    assert img.shape == (340, 500, 3)
    blue, red = (31, 119, 180), (214, 39, 40)
    assert (img == blue).all(axis=2).sum() > 50 and (img == red).all(axis=2).sum() > 50
