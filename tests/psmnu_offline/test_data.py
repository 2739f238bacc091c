"""Datasets on the real samples in ../shared/data, the synthetic generator and augmentation."""
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from psmnu.augment import Augment, colour_jitter, random_crop, to_grey  # noqa: E402
from psmnu.data import KITTI2015, Middlebury, Mixture, SceneFlow, Synthetic, parse_data_spec  # noqa: E402
from psmnu.synth import photometric, training_scene  # noqa: E402


def _check_sample(s, shape=None):
    assert s["left"].dtype == torch.float32 and s["left"].shape[0] == 3
    assert s["left"].shape == s["right"].shape
    assert s["disparity"].shape == s["left"].shape[1:]
    if shape is not None:
        assert tuple(s["disparity"].shape) == shape
    d = s["disparity"].numpy()
    assert np.isfinite(d).any() and np.nanmin(d) >= 0


def test_sceneflow(shared_data):
    ds = SceneFlow(shared_data / "sceneflow")
    assert len(ds) == 4
    assert all("frames_cleanpass" in s[0] and s[2].endswith(".pfm") for s in ds.samples)
    _check_sample(ds.get(0), (540, 960))
    assert len(SceneFlow(shared_data / "sceneflow", split="TEST")) < 4


def test_sceneflow_monkaa_layout(tmp_path):
    from hrstereo.io import write_pfm
    import cv2
    scene = tmp_path / "monkaa"
    for side in ("left", "right"):
        (scene / "frames_cleanpass" / "a_rain_of_stones_x2" / side).mkdir(parents=True)
        cv2.imwrite(str(scene / "frames_cleanpass" / "a_rain_of_stones_x2" / side / "0000.png"),
                    np.full((32, 48, 3), 100, np.uint8))
    (scene / "disparity" / "a_rain_of_stones_x2" / "left").mkdir(parents=True)
    write_pfm(scene / "disparity" / "a_rain_of_stones_x2" / "left" / "0000.pfm", np.full((32, 48), 3.5, np.float32))
    ds = SceneFlow(tmp_path)
    assert len(ds) == 1
    assert float(ds.get(0)["disparity"][0, 0]) == 3.5


def test_middlebury_inf_is_nan(shared_data):
    ds = Middlebury(shared_data / "MiddEval3" / "trainingQ")
    assert len(ds) == 15 and "Teddy" in ds.scene_names()
    left, right, disp = ds.read(ds.scene_names().index("Teddy"))
    assert left.shape[:2] == disp.shape and left.dtype == np.uint8
    assert np.isnan(disp).any() and not np.isinf(disp).any()


def test_eth3d_by_its_own_name_in_a_mixture(shared_data):
    from psmnu.data import ETH3D, Mixture
    if not (shared_data / "eth3d").is_dir():
        pytest.skip("no ../shared/data/eth3d")
    ds = parse_data_spec(f"synth@3+eth3d:{shared_data / 'eth3d'}", crop=(128, 160))
    assert isinstance(ds, Mixture) and isinstance(ds.datasets[1], ETH3D)
    eth = ds.datasets[1]
    assert len(eth) == 27 and "delivery_area_1l" in eth.scene_names()
    _, _, disp = eth.read(0)
    known = disp[np.isfinite(disp)]
    # ETH3D's ground truth: sparse (30-89% known) and within 0.6-61 px
    assert 0.3 < np.isfinite(disp).mean() < 0.9 and 0 < known.min() and known.max() < 62


def test_kitti_zero_is_nan(shared_data):
    ds = KITTI2015(shared_data / "kitti2015")
    assert len(ds) == 2
    s = ds.get(0)
    _check_sample(s, (375, 1242))
    assert np.isnan(s["disparity"].numpy()).mean() > 0.5  # sparse LiDAR


def test_missing_folder_raises(tmp_path):
    with pytest.raises(FileNotFoundError, match="no middlebury samples"):
        Middlebury(tmp_path)


def test_synthetic_deterministic_and_in_range():
    a = training_scene(5, 96, 160, max_disparity=60)
    b = training_scene(5, 96, 160, max_disparity=60)
    c = training_scene(6, 96, 160, max_disparity=60)
    assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])
    assert np.nanmax(a[2]) <= 60 + 1e-3 and np.isnan(a[2]).any()


def test_photometric_changes_views_independently():
    rng = np.random.default_rng(0)
    img = np.full((64, 80, 3), 128, np.uint8)
    out = photometric(img, rng)
    assert out.shape == img.shape and out.dtype == np.uint8 and not np.array_equal(out, img)
    assert np.array_equal(photometric(img, np.random.default_rng(1), strength=0.0), img)
    # Vignetting darkens the corners relative to the centre (noise averages out).
    out = photometric(np.full((128, 160, 3), 200, np.uint8), np.random.default_rng(3)).astype(float)
    assert out[:16, :16].mean() <= out[56:72, 72:88].mean() + 2
    with pytest.raises(ValueError, match="strength"):
        photometric(img, rng, -1)


def test_augment_crop_keeps_alignment():
    rng = np.random.default_rng(0)
    disp = np.arange(40 * 50, dtype=np.float32).reshape(40, 50)
    img = np.repeat((disp % 255).astype(np.uint8)[:, :, None], 3, axis=2)
    left, right, d = random_crop(rng, img, img, disp, 32, 32)
    assert d.shape == (32, 32) and np.array_equal(left[:, :, 0], (d % 255).astype(np.uint8))
    grey = to_grey(colour_jitter(rng, img))
    assert np.array_equal(grey[..., 0], grey[..., 2])
    with pytest.raises(ValueError, match="crop"):
        Augment(crop=(8, 8))


def test_mixture_and_spec():
    ds = parse_data_spec("synth@3+synth", augment=Augment(crop=(64, 96)), crop=(64, 96), max_disparity=40)
    assert isinstance(ds, Mixture)
    s = ds.get(3)
    _check_sample(s, (64, 96))
    assert torch.equal(s["left"], ds.get(3)["left"])
    assert isinstance(parse_data_spec("synth"), Synthetic)
    with pytest.raises(ValueError, match="unknown data source"):
        parse_data_spec("flying:/x")
