"""``hrstereo cloud-eval`` end to end: files in, report out, one clear error per bad input."""
import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hrstereo.cli import main
from hrstereo.eval.cloud import point_to_plane
from hrstereo.eval.cloud_report import summarize
from hrstereo.io import read_pfm, read_ply, read_points, write_ply

from test_cloud import box_points
from test_cloud_icp import rigid

REPORT = ("cloud_eval.json", "error_histogram.png", "error_cloud.ply")


@pytest.fixture(scope="module")
def clouds(tmp_path_factory):
    """A box scan and a 2 mm noisy copy of part of it, as PLY (binary) and .xyz (ASCII)."""
    d = tmp_path_factory.mktemp("clouds")
    rng = np.random.default_rng(0)
    ref, _ = box_points(100_000, rng)
    pred = ref[:5000] + rng.normal(0, 0.002, (5000, 3))
    write_ply(d / "ref.ply", ref)
    np.savetxt(d / "pred.xyz", pred, fmt="%.6f")
    return d, pred, ref


def _err_lines(capsys):
    return [ln for ln in capsys.readouterr().err.splitlines() if "ERROR" in ln]


def test_writes_the_report(clouds, tmp_path):
    d, pred, ref = clouds
    assert main(["-q", "cloud-eval", str(d / "pred.xyz"), str(d / "ref.ply"),
                 "--report", str(tmp_path)]) == 0
    for name in REPORT:
        assert (tmp_path / name).stat().st_size > 0
    rec = json.loads((tmp_path / "cloud_eval.json").read_text())
    # the API on the same clouds as the files hold them (float32 PLY, 6-decimal .xyz)
    expect = summarize(point_to_plane(read_points(d / "pred.xyz"), read_points(d / "ref.ply")))
    assert rec["stats"] == pytest.approx(expect, rel=1e-12)
    assert rec["params"]["radius_m"] == 0.05 and rec["icp"] is None
    pts, cols = read_ply(tmp_path / "error_cloud.ply")
    assert pts.shape == pred.shape and cols.shape == pred.shape


def test_transform_and_icp(clouds, tmp_path):
    d, pred, ref = clouds
    truth = rigid([0.2, -0.1, 0.5], [3.0, -1.0, 0.2])
    write_ply(d / "moved.ply", (pred - truth[:3, 3]) @ truth[:3, :3])  # inverse of truth
    approx = truth @ rigid([0.004, 0, 0], [0.006, 0, -0.004])  # 0.2 deg and 7 mm off
    np.savetxt(tmp_path / "T.txt", approx)
    assert main(["-q", "cloud-eval", str(d / "moved.ply"), str(d / "ref.ply"), "--transform",
                 str(tmp_path / "T.txt"), "--icp", "--report", str(tmp_path / "r")]) == 0
    rec = json.loads((tmp_path / "r" / "cloud_eval.json").read_text())
    # 5000 points with 2 mm noise on a 1 m box pin the pose to a few 0.01 deg and 0.5 mm
    assert rec["icp"]["converged"] and rec["icp"]["rotation_deg"] == pytest.approx(0.23, abs=0.06)
    assert rec["icp"]["translation_norm_m"] > 0.004
    np.testing.assert_allclose(np.loadtxt(tmp_path / "r" / "transform_icp.txt"), truth, atol=1.5e-3)
    assert main(["-q", "cloud-eval", str(d / "moved.ply"), str(d / "ref.ply"), "--transform",
                 str(tmp_path / "T.txt"), "--report", str(tmp_path / "s")]) == 0
    plain = json.loads((tmp_path / "s" / "cloud_eval.json").read_text())
    assert rec["stats"]["rms_m"] < 0.8 * plain["stats"]["rms_m"]


@pytest.mark.parametrize("case, message", [
    ("empty", "empty cloud"),
    ("nan", "points are not finite"),
    ("malformed", "truncated PLY file"),
    ("nonrigid", "not rigid"),
    ("apart", "do not overlap"),
])
def test_error_is_one_clear_line(clouds, tmp_path, capsys, case, message):
    d, pred, ref = clouds
    args = [str(d / "pred.xyz"), str(d / "ref.ply")]
    if case == "empty":
        write_ply(tmp_path / "e.ply", np.zeros((0, 3)))
        args[0] = str(tmp_path / "e.ply")
    elif case == "nan":
        p = pred.copy()
        p[7] = np.nan
        np.save(tmp_path / "n.npy", p)
        args[0] = str(tmp_path / "n.npy")
    elif case == "malformed":
        raw = (d / "ref.ply").read_bytes()
        (tmp_path / "m.ply").write_bytes(raw[: len(raw) // 2])
        args[1] = str(tmp_path / "m.ply")
    elif case == "nonrigid":
        np.savetxt(tmp_path / "T.txt", np.diag([1.1, 1.1, 1.1, 1]))
        args += ["--transform", str(tmp_path / "T.txt")]
    else:
        np.save(tmp_path / "far.npy", pred + 10)
        args[0] = str(tmp_path / "far.npy")
    rc = main(["cloud-eval", *args, "--report", str(tmp_path / "out")])
    assert rc == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "out").exists()  # nothing half-written


def _true_normals(gt, f, cx, cy, fb):
    """Unit normals of the exact scene at each pixel (NaN off the planes' interiors), from the
    ground-truth disparity alone: its surfaces are planes in disparity, so a pixel whose 3x3
    disparities have zero second differences lies inside one plane."""
    h, w = gt.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = fb / gt
    p = np.stack([(u - cx) * z / f, (v - cy) * z / f, z], -1)
    n = np.cross(np.gradient(p, axis=1), np.gradient(p, axis=0))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    flat = np.zeros((h, w), bool)
    d2u = np.abs(gt[1:-1, 2:] - 2 * gt[1:-1, 1:-1] + gt[1:-1, :-2])
    d2v = np.abs(gt[2:, 1:-1] - 2 * gt[1:-1, 1:-1] + gt[:-2, 1:-1])
    flat[1:-1, 1:-1] = (d2u < 1e-3) & (d2v < 1e-3)
    n[~flat] = np.nan
    return n


def _on_a_line(p):
    s = np.linalg.svd(p - p.mean(0), compute_uv=False)
    return s[1] < 1e-4 * s[0]


@pytest.mark.slow
def test_demo_cloud_agrees_with_its_disparity_errors(tmp_path):
    """The demo's cloud against its exact scene: errors as the printed disparity errors predict.

    A disparity error dd at depth Z moves a point along its ray r = ((u - cx) / f,
    (v - cy) / f, 1) by dZ = Z^2 / (f B) * dd (to first order: dd / d relative, under 5% for the
    points kept), so its distance to the true plane with unit normal n is dZ * |r . n|. The demo's
    planes are slanted up to ~75 deg to the rays at range, so |r . n| matters and comes from the
    ground truth's own geometry. Kept: points inside one plane with dZ < radius / 2, whose ball
    then crosses their own plane; the median must agree within 1% and 95% of the points within
    5% (balls near a plane's border also see its neighbour; the first-order dZ). Points with
    dZ * |r . n| > radius have no plane within reach and must be unmatched; others only where the
    reference is sparse (fewer than 3 of its points in the ball, or all from one image row, on a
    line: on grazing far planes).
    """
    demo = tmp_path / "demo"
    assert main(["-q", "demo", "--out", str(demo), "--size", "512x384", "--seed", "5",
                 "--guide", "simulated"]) == 0
    assert main(["-q", "cloud-eval", str(demo / "cloud.ply"), str(demo / "cloud0GT.ply"),
                 "--report", str(tmp_path / "ce")]) == 0
    rec = json.loads((tmp_path / "ce" / "cloud_eval.json").read_text())
    summary = json.loads((demo / "summary.json").read_text())
    c = json.loads((demo / "result.json").read_text())["calibration"]
    f, fb = c["f"], c["f"] * c["baseline"]

    d, gt, z = (read_pfm(demo / f) for f in ("disparity.pfm", "disp0GT.pfm", "depth.pfm"))
    d[~np.isfinite(d)] = gt[~np.isfinite(gt)] = np.nan  # PFM stores invalid as inf
    both = np.isfinite(d) & np.isfinite(gt)
    assert np.abs(d - gt)[both].mean() == pytest.approx(summary["avg_err_px"], abs=1e-3)

    rows, cols = np.nonzero(np.isfinite(z))  # the order of cloud.ply's points
    g = gt[rows, cols]
    dz = (fb / g) ** 2 / fb * np.abs(d[rows, cols] - g)  # NaN where occluded in the right view
    ray = np.stack([(cols - c["cx0"]) / f, (rows - c["cy"]) / f, np.ones(len(rows))], 1)
    n = _true_normals(gt, f, c["cx0"], c["cy"], fb)[rows, cols]
    expect = dz * np.abs(np.einsum("ij,ij->i", ray, n))

    pred, _ = read_ply(demo / "cloud.ply")
    ref, _ = read_ply(demo / "cloud0GT.ply")
    e = point_to_plane(pred, ref, 0.05).error
    assert rec["stats"]["mean_m"] == pytest.approx(np.nanmean(e), rel=1e-9)  # CLI = API
    keep = np.isfinite(expect) & (dz < 0.025) & (expect > 1e-4)  # (a ratio to 0 says nothing)
    assert keep.sum() > 20_000
    ratio = e[keep] / expect[keep]
    assert np.isfinite(ratio).mean() > 0.99
    assert np.nanmedian(ratio) == pytest.approx(1, abs=0.01)
    assert np.mean(np.abs(ratio - 1) < 0.05) > 0.95
    # unmatched: every point whose true plane is out of reach, and where it is in reach, only
    # points whose ball holds fewer than 3 reference points (grazing far planes are sparse)
    known = np.isfinite(expect)
    far = known & (expect > 0.05)
    assert np.isnan(e[far]).mean() > 0.99
    lost = np.flatnonzero(known & (expect < 0.025) & np.isnan(e))
    balls = cKDTree(ref).query_ball_point(pred[lost], 0.05)
    no_plane = [len(b) < 3 or _on_a_line(ref[b]) for b in balls]
    assert np.mean(no_plane) > 0.99


def test_a_full_disk_leaves_no_part_of_the_report(clouds, tmp_path, small_fs, capsys):
    # room for the histogram but not for the error cloud (about 75 KB): the histogram must go
    # too, and the one message names the file that failed
    d, _, _ = clouds
    disk = small_fs("60k")
    report = disk / "report"
    capsys.readouterr()
    assert main(["cloud-eval", str(d / "pred.xyz"), str(d / "ref.ply"),
                 "--report", str(report)]) == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and "No space left on device" in err[0] and \
        "error_cloud.ply" in err[0] and "nothing of this report was kept" in err[0], err
    assert not report.exists()  # this run made the folder, so it takes it away too


def test_an_unwritable_report_folder_fails_before_the_matching(clouds, tmp_path, capsys,
                                                               monkeypatch):
    import hrstereo.eval.cloud_command as command
    d, _, _ = clouds
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    monkeypatch.setattr(command, "point_to_plane", lambda *a, **k: pytest.fail("matched first"))
    assert main(["cloud-eval", str(d / "pred.xyz"), str(d / "ref.ply"),
                 "--report", str(blocker / "report")]) == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and str(blocker) in err[0], err
