"""Per-pair outputs: round trips through the files, the sidecar, and crash-safe writes."""
import json
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from hrstereo.guidance import FixedGuide, simulated_guide
from hrstereo.io import Calibration, read_depth_png, read_pfm, read_ply
from hrstereo.pipeline import Pipeline, write_outputs
from hrstereo.synthetic import make_scene


@pytest.fixture(scope="module")
def result():
    s = make_scene(96, 128, seed=2)
    y, sigma = simulated_guide(s.disparity_visible, seed=2)
    p = Pipeline(guide=FixedGuide(y, sigma))
    calib = Calibration(f=300.0, cx0=64.0, cy=48.0, cx1=64.0, baseline=0.3)
    return p, p.process(s.left, s.right, calib), s


def test_files_round_trip(tmp_path, result):
    p, r, s = result
    side = write_outputs(tmp_path, r, s.left, params=p.describe(), inputs={"left": "l.png"}, ply=True)
    d = read_pfm(tmp_path / "disparity.pfm")
    np.testing.assert_array_equal(np.isinf(d), np.isnan(r.disparity))
    np.testing.assert_array_equal(d[np.isfinite(d)], r.disparity[np.isfinite(r.disparity)])
    z = read_depth_png(tmp_path / "depth.png")
    ok = np.isfinite(r.depth)
    np.testing.assert_array_equal(np.isfinite(z), ok)
    assert np.abs(z[ok] - r.depth[ok]).max() <= 0.0005 + 1e-6  # millimetres
    zf = read_pfm(tmp_path / "depth.pfm")
    np.testing.assert_array_equal(zf[ok], r.depth[ok])
    # on disk, read as raw floats (not through read_pfm): invalid depth is NaN (REP 117: +inf
    # would mean "too far"), invalid disparity is Middlebury's inf
    raw = lambda name: np.frombuffer((tmp_path / name).read_bytes()[-4 * r.depth.size:], "<f4")  # noqa: E731
    raw_depth, raw_disp = raw("depth.pfm"), raw("disparity.pfm")
    assert (~ok).any() and np.isnan(raw_depth).sum() == (~ok).sum()
    assert not np.isinf(raw_depth).any() and np.isinf(raw_disp).sum() == np.isnan(r.disparity).sum()
    pts, cols = read_ply(tmp_path / "cloud.ply")
    assert len(pts) == ok.sum() and cols.dtype == np.uint8
    np.testing.assert_allclose(pts[:, 2], r.depth[ok], rtol=1e-6)
    # the cloud says what it is, and each point names its pixel: z there is the depth map's
    data = (tmp_path / "cloud.ply").read_bytes()
    head = data[:data.index(b"end_header\n")].decode().splitlines()
    assert any(h.startswith("comment frame: rectified left camera") for h in head)
    assert any("metres" in h for h in head if h.startswith("comment"))
    body = np.frombuffer(data[data.index(b"end_header\n") + 11:], np.dtype(
        [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1"),
         ("u", "<u2"), ("v", "<u2")]))
    np.testing.assert_array_equal(body["z"], r.depth[body["v"], body["u"]])
    assert set(zip(body["v"].tolist(), body["u"].tolist())) == set(zip(*np.nonzero(ok)))
    on_disk = json.loads((tmp_path / "result.json").read_text())
    assert on_disk == side
    assert on_disk["valid_pct"] == pytest.approx(100 * np.isfinite(r.disparity).mean(), abs=1e-3)
    assert set(on_disk["timings_s"]) >= {"guidance", "sgbmp", "depth"}
    assert on_disk["calibration"]["f"] == 300.0 and on_disk["software"]["hrstereo"]
    assert on_disk["schema_version"] == 2 and on_disk["created_utc"].endswith("+00:00")
    # every matcher parameter as it ran (not only the overrides), with OpenCV's names
    assert on_disk["params"]["sgbmp"]["P2"] > on_disk["params"]["sgbmp"]["P1"] > 0
    assert {"block_size", "disp12_max_diff", "lambda_b", "paths"} <= set(on_disk["params"]["sgbmp"])
    dep = on_disk["depth"]
    assert dep["valid_pct"] == pytest.approx(100 * ok.mean(), abs=1e-3)
    assert dep["png_clipped_pixels"] == int((r.depth[ok] > 65.535).sum())
    assert dep["max_depth_m"] == r.meta["max_depth_m"]
    assert {"disparity", "depth_png", "depth", "sigma", "valid", "occlusion", "preview", "cloud",
            "confidence", "confidence_preview", "dense"} == set(on_disk["files"])
    assert not list(tmp_path.glob(".*.tmp"))


_CHILD = textwrap.dedent("""
    import sys, time
    from hrstereo.io import atomic_write
    with atomic_write(sys.argv[1], "wb") as f:
        f.write(b"x" * 100000)
        f.flush()
        print("half", flush=True)
        time.sleep(60)
        f.write(b"y" * 100000)
""")


@pytest.mark.parametrize("existing", [False, True])
def test_killed_mid_write_leaves_no_partial_file(tmp_path, existing):
    target = tmp_path / "disparity.pfm"
    if existing:
        target.write_bytes(b"old complete content")
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(target)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "half"
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    finally:
        child.kill()
        child.stdout.close()
    assert child.returncode == -signal.SIGKILL
    if existing:
        assert target.read_bytes() == b"old complete content"
    else:
        assert not target.exists()
    # only a hidden temporary sibling can remain, never the target name
    assert all(p.name.startswith(".disparity.pfm.") and p.name.endswith(".tmp")
               for p in tmp_path.iterdir() if p != target)


def test_reused_folder_keeps_no_stale_products(tmp_path, result):
    # before: a run without calibration into a folder of a run with one kept the old depth and
    # cloud beside the new disparity, and result.json did not list them
    import dataclasses
    p, r, s = result
    write_outputs(tmp_path, r, s.left, params=p.describe(), ply=True)
    assert (tmp_path / "cloud.ply").exists() and (tmp_path / "depth.png").exists()
    bare = dataclasses.replace(r, depth=None, calibration=None)
    side = write_outputs(tmp_path, bare, s.left, params=p.describe())
    on_disk = {f.name for f in tmp_path.iterdir()}
    assert on_disk == set(side["files"].values()) | {"result.json"}
    assert not {"depth.png", "depth.pfm", "cloud.ply"} & on_disk


def test_a_failed_write_leaves_nothing_and_names_the_file(tmp_path, result, monkeypatch):
    import errno
    from hrstereo.pipeline import outputs
    p, r, s = result
    real = outputs.write_pfm

    def full(path, array, *rest):
        if path.name == "depth.pfm":
            raise OSError(errno.ENOSPC, "No space left on device")
        real(path, array, *rest)
    monkeypatch.setattr(outputs, "write_pfm", full)
    with pytest.raises(OSError, match=r"cannot write .*depth\.pfm: No space left on device; "
                                      r"nothing of this pair was kept"):
        write_outputs(tmp_path, r, s.left, ply=True)
    assert list(tmp_path.iterdir()) == []


def test_unwritable_output_is_found_before_the_computation(tmp_path, result):
    from hrstereo.pipeline.files import PairSpec, process_pair
    p, r, s = result
    calls = []

    class Spy:
        def process(self, *a, **kw):
            calls.append(1)
            return r

        def describe(self):
            return {}
    (tmp_path / "blocker").write_text("a file where the output folder should go")
    spec = PairSpec("x", tmp_path / "l.png", tmp_path / "r.png")
    with pytest.raises(OSError, match=r"cannot write in .*blocker/out"):
        process_pair(Spy(), spec, tmp_path / "blocker" / "out")
    assert calls == []


def test_a_failed_rerun_keeps_the_earlier_products(tmp_path, result, monkeypatch):
    # review: clearing the folder first lost a complete earlier run when the re-run hit ENOSPC
    import errno
    from hrstereo.pipeline import outputs
    p, r, s = result
    write_outputs(tmp_path, r, s.left, ply=True)
    before = (tmp_path / "cloud.ply").read_bytes()
    real = outputs.write_ply

    def full(path, *a):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(outputs, "write_ply", full)
    with pytest.raises(OSError, match="cloud.ply"):
        write_outputs(tmp_path, r, s.left, ply=True)
    assert not (tmp_path / "result.json").exists()  # the folder no longer claims completeness
    assert (tmp_path / "cloud.ply").read_bytes() == before
    monkeypatch.setattr(outputs, "write_ply", real)


def test_chosen_outputs_in_float_tiff(tmp_path, result):
    # the onboard choice: a few files, float maps as LZW TIFF, bit for bit what PFM holds
    from hrstereo.errors import ConfigError
    from hrstereo.io import read_float_tiff
    from hrstereo.pipeline import OutputSpec
    p, r, s = result
    write_outputs(tmp_path, r, s.left, ply=True)  # an earlier run with every file, in PFM
    spec = OutputSpec(("disparity", "confidence", "depth_png"), "tiff")
    side = write_outputs(tmp_path, r, s.left, params=p.describe(), spec=spec)
    assert side["files"] == {"disparity": "disparity.tiff", "confidence": "confidence.tiff",
                             "depth_png": "depth.png"}
    assert sorted(f.name for f in tmp_path.iterdir()) == [
        "confidence.tiff", "depth.png", "disparity.tiff", "result.json"]  # nothing stale left
    d = read_float_tiff(tmp_path / "disparity.tiff")
    np.testing.assert_array_equal(np.isnan(d), np.isnan(r.disparity))  # NaN stored as NaN
    np.testing.assert_array_equal(d[np.isfinite(d)], r.disparity[np.isfinite(r.disparity)])
    c = read_float_tiff(tmp_path / "confidence.tiff")
    np.testing.assert_array_equal(np.nan_to_num(c, nan=-1), np.nan_to_num(r.confidence, nan=-1))
    side = write_outputs(tmp_path / "b", r, s.left, ply=True, spec=spec)  # ply adds the cloud
    assert set(side["files"]) == {"disparity", "confidence", "depth_png", "cloud"}
    side = write_outputs(tmp_path / "c", r, s.left, spec=OutputSpec(("cloud",)))  # and naming it
    assert set(side["files"]) == {"cloud"}
    with pytest.raises(ConfigError, match="unknown output 'disparty'"):
        OutputSpec(("disparty",))
    with pytest.raises(ConfigError, match="float_format"):
        OutputSpec(float_format="exr")
