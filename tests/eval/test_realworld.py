"""The real-world check: a field pair through ``hrstereo run``'s path and SGBM, side by side."""
import json

import cv2
import numpy as np
import pytest

from hrstereo.errors import ConfigError
from hrstereo.io import read_pfm
from hrstereo.eval.methods import make_pipeline
from hrstereo.eval.realworld import find_pair, run_realworld
from hrstereo.guidance import FixedGuide, simulated_guide
from hrstereo.synthetic import make_scene


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    """A generated pair named as the rig names them, with an OpenCV Q matrix."""
    s = make_scene(96, 320, seed=8, min_disparity=8, max_disparity=40)
    d = tmp_path_factory.mktemp("rw") / "Beam"
    d.mkdir()
    cv2.imwrite(str(d / "Rectified_L_color_ds.png"), s.left[..., ::-1])
    cv2.imwrite(str(d / "Rectified_R_color_ds.png"), s.right[..., ::-1])
    np.savetxt(d / "Q.dat", [[1, 0, 0, -160], [0, 1, 0, -48], [0, 0, 0, 300], [0, 0, 10, 0]])
    return d, s


@pytest.mark.parametrize("left,right", [("im0.png", "im1.png"), ("a_left.jpg", "a_right.jpg"),
                                        ("Rectified_L_color_ds.jpg", "Rectified_R_color_ds.jpg")])
def test_find_pair_names(tmp_path, left, right):
    for n in (left, right, "Label.png"):
        (tmp_path / n).write_bytes(b"")
    spec = find_pair(tmp_path)
    assert (spec.left.name, spec.right.name, spec.calib) == (left, right, None)


def test_run_realworld(field, tmp_path):
    d, s = field
    y, sigma = simulated_guide(s.disparity_visible)
    pipe = make_pipeline(guide=FixedGuide(y, sigma))
    r = run_realworld(d, tmp_path, pipe, tile_width=80)
    assert r["name"] == "Beam" and r["calibration"].endswith("Q.dat")
    side = json.loads((tmp_path / "Beam" / "sgbmp" / "result.json").read_text())
    assert side["valid_pct"] == pytest.approx(r["valid_pct"]["sgbmp"], abs=1e-3)
    assert (tmp_path / "Beam" / "sgbmp" / "depth.png").is_file()  # the Q matrix gave depth
    assert 0 < r["valid_pct"]["sgbm"] < r["valid_pct"]["sgbmp"] <= 100
    fig = cv2.imread(str(tmp_path / r["figure"]))
    assert fig.shape[1] == 4 * 80  # left, SGBM, SGBMP and, with the Q matrix, SGBMP's depth
    # the keys under the tiles: the TURBO bar the tiles use, over the figure's scale, and the
    # depth tile's own
    from hrstereo.eval.figures import colour_bar
    key = fig[-28:, :, ::-1]
    bar_w = min(240, max(32, 3 * 80 - 200))
    np.testing.assert_array_equal(key[4:14, 6:6 + bar_w], colour_bar(cv2.COLORMAP_TURBO, bar_w, 10))
    bar_d = min(240, max(32, 80 - 200))
    np.testing.assert_array_equal(key[4:14, 240 + 6:240 + 6 + bar_d],
                                  colour_bar(cv2.COLORMAP_TURBO, bar_d, 10))
    # the depth scale is the pipeline's depth (f B / d, Q's f = 300, B = 0.1) of its valid pixels
    d_valid = s.disparity_visible  # near 8-40 px: 0.75-3.75 m
    near, far = r["depth_scale_m"]
    assert 30 / d_valid.max() - 0.05 < near < far < 30 / d_valid.min() + 0.2
    # the depth tile: the nearest pixels red-ish (TURBO's high end), the farthest blue-ish
    tile = fig[:-28, 240:, ::-1].astype(int)
    z = 30 / np.where(np.isfinite(read_pfm(tmp_path / "Beam" / "sgbmp" / "disparity.pfm")),
                      read_pfm(tmp_path / "Beam" / "sgbmp" / "disparity.pfm"), np.nan)
    zs = cv2.resize(z.astype(np.float32), (80, tile.shape[0]), interpolation=cv2.INTER_NEAREST)
    near_px, far_px = tile[zs < np.nanpercentile(zs, 5)], tile[zs > np.nanpercentile(zs, 95)]
    assert near_px[:, 0].mean() > near_px[:, 2].mean() and far_px[:, 2].mean() > far_px[:, 0].mean()
    assert r["num_disparities"] == side["num_disparities"]


def test_error_no_pair(tmp_path):
    (tmp_path / "photo.png").write_bytes(b"")
    with pytest.raises(ConfigError, match="no stereo pair"):
        find_pair(tmp_path)


def test_error_missing_folder(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        find_pair(tmp_path / "nope")


def test_shimizu_beam_pair(shared_data):
    d = shared_data / "realworld" / "ShimizuBeam08"
    if not d.is_dir():
        pytest.skip(f"{d} not found")
    spec = find_pair(d)
    assert spec.left.name.startswith("Rectified_L") and spec.calib.name == "Q.dat"
