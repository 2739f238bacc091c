"""Table I and the paper's counts on hand-built rows."""
import math

import pytest

from hrstereo.eval.runner import ROW_KEYS
from hrstereo.eval.tables import averages, paper_counts, table1, table1_markdown


def _row(scene, method, mask="all", **kw):
    r = {k: 0.0 for k in ROW_KEYS[3:]}
    r.update(scene=scene, method=method, mask=mask, **kw)
    return r


# s1: sgbmp lowest invalid (among the matchers) and stdErr, and avgErr -> both counts
# s2: sgbmp lowest invalid and stdErr, but sgbm lower avgErr -> first count only
# s3: sgbmur lower invalid -> neither
ROWS = [
    _row("s1", "sgbm", invalid=30, stdErr=9, avgErr=3, bad1=20),
    _row("s1", "psmnu", invalid=0, stdErr=8, avgErr=2.5, bad1=25),
    _row("s1", "sgbmp", invalid=10, stdErr=4, avgErr=1, bad1=22),
    _row("s1", "sgbmp-noprior", invalid=5, stdErr=3, avgErr=0.5, bad1=21),
    _row("s2", "sgbm", invalid=30, stdErr=9, avgErr=1, bad1=20),
    _row("s2", "psmnu", invalid=0, stdErr=8, avgErr=3, bad1=25),
    _row("s2", "sgbmp", invalid=10, stdErr=4, avgErr=2, bad1=22),
    _row("s2", "sgbmp-noprior", invalid=10, stdErr=4, avgErr=2, bad1=22),
    _row("s3", "sgbm", invalid=8, stdErr=9, avgErr=1, bad1=20),
    _row("s3", "psmnu", invalid=0, stdErr=8, avgErr=3, bad1=25),
    _row("s3", "sgbmp", invalid=10, stdErr=4, avgErr=0.5, bad1=22),
    _row("s3", "sgbmp-noprior", invalid=10, stdErr=4, avgErr=2, bad1=22),
]


def test_counts_by_hand():
    c = paper_counts(ROWS, "all", dense=["psmnu"])
    # psmnu's invalid (0) is not compared; sgbmp-noprior is a variant, not a rival
    assert c["rivals"] == ["sgbm", "psmnu"]
    assert (c["cases"], c["lowest_invalid_and_stdErr"], c["also_lowest_avgErr"]) == (3, 2, 1)
    assert c["scenes"] == ["s1", "s2"] and c["scenes_avgErr"] == ["s1"]


def test_counts_compare_dense_invalid_if_not_told():
    assert paper_counts(ROWS, "all")["lowest_invalid_and_stdErr"] == 0


def test_counts_exclude_and_missing_target():
    assert paper_counts(ROWS, "all", ["psmnu"], exclude=["sgbm"])["rivals"] == ["psmnu"]
    assert paper_counts([r for r in ROWS if r["method"] != "sgbmp"], "all") is None
    assert paper_counts(ROWS, "nonocc") is None  # no rows for that mask


def test_averages():
    a = {r["method"]: r for r in averages(ROWS, "all")}
    assert a["sgbm"]["invalid"] == pytest.approx(68 / 3)
    assert a["sgbmp"]["avgErr"] == pytest.approx(3.5 / 3)
    rows = ROWS + [_row("s4", "sgbm", avgErr=float("nan"))]
    assert {r["method"]: r for r in averages(rows, "all")}["sgbm"]["avgErr"] == \
        pytest.approx(5 / 3)


def test_table1_layout_and_bold():
    header, body = table1(ROWS, "all", dense=["psmnu"])
    assert header == ["case", "method", "bad1.0", "invalid", "avgErr", "stdErr", "time(s)"]
    assert len(body) == 4 * 4  # 3 cases + the average, 4 methods each
    cells = {(c[0][0], c[1][0]): c for c in body}
    assert cells[("s1", "psmnu")][3] == ("(0.00)", False)           # bracketed, never bold
    assert cells[("s1", "sgbmp-noprior")][3] == ("5.00", True)      # lowest invalid
    assert cells[("s1", "sgbm")][2] == ("20.00", True)              # lowest bad1.0
    assert cells[("average", "sgbm")][0][0] == "average"
    md = table1_markdown(ROWS, "all", ["psmnu"])
    assert "| s1 | sgbmp-noprior | 21.00 | **5.00** | **0.50** | **3.00** | 0.00 |" in md
    assert md.count("\n") == 1 + 16


def test_table1_nan_cell():
    _, body = table1([_row("s", "m", avgErr=math.nan)], "all")
    assert body[0][4] == ("-", False)
