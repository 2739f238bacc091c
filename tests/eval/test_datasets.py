"""Case sources: a MiddEval3 folder, a KITTI 2015 folder and generated scenes."""
import cv2
import numpy as np
import pytest

from hrstereo.errors import ConfigError
from hrstereo.eval.datasets import KITTI_NUM_DISPARITIES, open_cases
from hrstereo.io import write_pfm
from hrstereo.synthetic import make_scene


def _png(path, img):
    cv2.imwrite(str(path), img[..., ::-1] if img.ndim == 3 else img)


@pytest.fixture(scope="module")
def middlebury(tmp_path_factory):
    root = tmp_path_factory.mktemp("mb")
    s = make_scene(64, 96, seed=4)
    for name in ("Bravo", "Alpha"):
        d = root / name
        d.mkdir()
        _png(d / "im0.png", s.left)
        _png(d / "im1.png", s.right)
        gt = s.disparity_visible.copy()
        gt[0, 0] = np.inf
        write_pfm(d / "disp0GT.pfm", gt)
        mask = np.where(s.occlusion, 128, 255).astype(np.uint8)
        mask[0, 0] = 0
        _png(d / "mask0nocc.png", mask)
        (d / "calib.txt").write_text("cam0=[300 0 48; 0 300 32; 0 0 1]\ncam1=[300 0 50; 0 300 32;"
                                     " 0 0 1]\ndoffs=2\nbaseline=100\nwidth=96\nheight=64\n"
                                     "ndisp=40\n")
    (root / "notes").mkdir()  # a folder without ground truth is not a case
    return root, s


def test_middlebury(middlebury):
    root, s = middlebury
    src = open_cases(root)
    assert src.kind == "middlebury" and src.names == ("Alpha", "Bravo") and len(src) == 2
    case = src.load("Alpha")
    assert case.num_disparities == 40
    assert case.left.shape == (64, 96, 3) and np.array_equal(case.left, s.left)
    assert case.gt.dtype == np.float32 and np.isnan(case.gt[0, 0])  # inf -> NaN
    assert np.array_equal(case.gt[1:], s.disparity_visible[1:])
    assert case.mask[0, 0] == 0 and set(np.unique(case.mask)) <= {0, 128, 255}
    assert [c.name for c in src] == ["Alpha", "Bravo"]


def test_middlebury_without_calib_covers_gt(middlebury, tmp_path):
    root, s = middlebury
    d = tmp_path / "One"
    d.mkdir()
    for f in ("im0.png", "im1.png", "disp0GT.pfm"):
        (d / f).write_bytes((root / "Alpha" / f).read_bytes())
    case = open_cases(tmp_path).load("One")
    assert case.mask is None
    assert case.num_disparities == int(np.ceil(np.nanmax(case.gt))) + 1


def test_kitti(tmp_path):
    s = make_scene(48, 160, seed=5)
    root = tmp_path / "training"
    for sub in ("image_2", "image_3", "disp_occ_0", "disp_noc_0"):
        (root / sub).mkdir(parents=True)
    _png(root / "image_2" / "000000_10.png", s.left)
    _png(root / "image_3" / "000000_10.png", s.right)
    occ = np.round(s.disparity_visible * 256).astype(np.uint16)
    occ[:4] = 0  # no LiDAR there
    noc = np.where(s.occlusion, 0, occ).astype(np.uint16)
    cv2.imwrite(str(root / "disp_occ_0" / "000000_10.png"), occ)
    cv2.imwrite(str(root / "disp_noc_0" / "000000_10.png"), noc)
    src = open_cases(tmp_path)  # the folder above training/ works too
    assert src.kind == "kitti" and src.names == ("000000_10",)
    case = src.load("000000_10")
    assert case.num_disparities == KITTI_NUM_DISPARITIES
    assert np.isnan(case.gt[:4]).all()
    assert np.allclose(case.gt[4:], s.disparity_visible[4:], atol=1 / 512)
    assert (case.mask[:4] == 0).all()
    assert ((case.mask[4:] == 128) == s.occlusion[4:]).all()


def test_synthetic():
    src = open_cases("synthetic:2:96x64")
    assert src.kind == "synthetic" and src.names == ("scene000", "scene001")
    case = src.load("scene001")
    ref = make_scene(64, 96, seed=1)
    assert np.array_equal(case.left, ref.left) and np.array_equal(case.gt, ref.disparity_visible)
    assert ((case.mask == 128) == ref.occlusion).all() and not np.isnan(case.gt).any()
    assert case.num_disparities > np.nanmax(case.gt)
    assert len(open_cases("synthetic")) == 4


@pytest.mark.parametrize("spec", ["synthetic:x", "synthetic:0", "synthetic:2:96",
                                  "synthetic:1:2:3"])
def test_error_synthetic_spec(spec):
    with pytest.raises(ConfigError, match="synthetic"):
        open_cases(spec)


def test_error_not_a_folder(tmp_path):
    with pytest.raises(ConfigError, match="is not a folder"):
        open_cases(tmp_path / "missing")


def test_error_no_cases(tmp_path):
    with pytest.raises(ConfigError, match="no evaluation cases"):
        open_cases(tmp_path)


def test_error_size_mismatch(middlebury, tmp_path):
    root, s = middlebury
    d = tmp_path / "Bad"
    d.mkdir()
    for f in ("im0.png", "disp0GT.pfm"):
        (d / f).write_bytes((root / "Alpha" / f).read_bytes())
    _png(d / "im1.png", s.right[:, :80])
    with pytest.raises(ConfigError, match="disagree in size"):
        open_cases(tmp_path).load("Bad")


def test_trainingq(middlebury_q):
    src = open_cases(middlebury_q)
    assert len(src) == 15
    case = src.load("Adirondack")
    assert case.num_disparities == 73 and case.left.shape[:2] == case.gt.shape == (496, 718)
    assert 0 < np.isnan(case.gt).mean() < 0.2 and (case.mask == 128).any()


def _scene(root, name, gt, calib=True):
    import cv2
    from hrstereo.io import write_pfm
    d = root / name
    d.mkdir(parents=True)
    img = np.random.default_rng(0).integers(0, 255, (*gt.shape, 3), np.uint8)
    cv2.imwrite(str(d / "im0.png"), img)
    cv2.imwrite(str(d / "im1.png"), img)
    write_pfm(d / "disp0GT.pfm", gt)
    if calib:
        (d / "calib.txt").write_text("cam0=[100 0 20; 0 100 15; 0 0 1]\ncam1=[100 0 20; 0 100 15; "
                                     "0 0 1]\ndoffs=0\nbaseline=100\nwidth=40\nheight=30\n"
                                     "ndisp=16\n")
    return d


@pytest.mark.parametrize("gt, match", [
    (np.full((30, 40), np.nan, np.float32), "case bad: the ground truth holds no known"),
    (np.full((30, 40), 1e30, np.float32), r"case bad: ground-truth disparities 1e\+30\.\.1e\+30 "
                                          r"are outside \[0, 40\)"),
    (np.full((30, 40), -3, np.float32), r"case bad: ground-truth disparities -3\.\.-3"),
], ids=["all-nan-no-calib", "1e30", "negative"])
def test_bad_ground_truth_is_one_error_naming_the_case(tmp_path, gt, match):
    # before: all-NaN without calib.txt gave "cannot convert float NaN to integer", and 1e30 or
    # negative ground truth was scored (avgErr 1e30 in the table)
    _scene(tmp_path, "bad", gt, calib=False)
    src = open_cases(tmp_path)
    with pytest.raises(ConfigError, match=match):
        src.load("bad")


def test_folders_without_ground_truth_are_named(tmp_path, caplog):
    _scene(tmp_path, "good", np.full((30, 40), 5, np.float32))
    (tmp_path / "stray").mkdir()
    src = open_cases(tmp_path)
    assert src.names == ("good",)
    assert "1 folders without disp0GT.pfm are not evaluated: stray" in caplog.text


def test_one_bad_case_is_reported_and_the_rest_evaluated(tmp_path, capsys):
    import json
    from hrstereo.cli import main
    _scene(tmp_path / "data", "a_bad", np.full((30, 40), 1e30, np.float32))
    _scene(tmp_path / "data", "b_good", np.full((30, 40), 5, np.float32))
    rc = main(["-q", "eval", str(tmp_path / "data"), "--methods", "gt,sgbm", "--report",
               str(tmp_path / "out"), "--tile-width", "32"])
    assert rc == 1
    r = json.loads((tmp_path / "out" / "results.json").read_text())
    assert r["cases"] == ["b_good"] and [f["case"] for f in r["failed"]] == ["a_bad"]
    assert "case a_bad: ground-truth disparities" in r["failed"][0]["error"]
    err = capsys.readouterr().err
    assert "1 of 2 cases failed and are not in the report: a_bad" in err
