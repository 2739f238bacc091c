"""ONNX guidance (tiny models with PSMNU's interface) and the up-sampling of y and sigma."""
import numpy as np
import pytest

from hrstereo.errors import ConfigError, ModelError
from hrstereo.guidance import OnnxGuide, available_providers
from hrstereo.pipeline import GuidanceParams, UpsampleParams, upsample


class TestOnnxGuide:
    def test_constant_model_scales_y_and_sigma_linearly(self, tiny_model):
        sigma_low = 1.5
        guide = OnnxGuide(tiny_model(disparity=7.0, log_variance=2 * np.log(sigma_low)), threads=1)
        img = np.zeros((240, 320, 3), np.uint8)
        low = guide.predict(img, img)
        # 240x320 fits 64x96 at 64x85 (aspect kept), padded, cropped back
        assert low.y.shape == (64, 85) and low.scale == pytest.approx(320 / 85)
        np.testing.assert_allclose(low.y, 7.0)
        np.testing.assert_allclose(low.sigma, sigma_low, rtol=1e-5)
        y, sigma = upsample(low.y, low.sigma, (240, 320), low.scale)
        assert y.shape == sigma.shape == (240, 320) and y.dtype == sigma.dtype == np.float32
        np.testing.assert_allclose(y, 7.0 * 320 / 85, rtol=1e-5)
        # sigma is a standard deviation: linear in the scale, not sqrt(exp(delta) * s^2) garbled
        np.testing.assert_allclose(sigma, sigma_low * 320 / 85, rtol=1e-5)
        assert low.max_disparity == pytest.approx(32 * 320 / 85)

    def test_sigma_scale_metadata(self, tiny_model):
        guide = OnnxGuide(tiny_model(log_variance=0.0, metadata={"sigma_scale": "2.5"}))
        img = np.zeros((64, 96), np.uint8)
        np.testing.assert_allclose(guide.predict(img, img).sigma, 2.5, rtol=1e-6)

    @pytest.mark.parametrize("order", ["RGB", "BGR"])
    def test_normalisation_channel_order_and_crop(self, tiny_model, order):
        guide = OnnxGuide(tiny_model(mode="echo", metadata={"channel_order": order}))
        rng = np.random.default_rng(0)
        img = rng.integers(0, 256, (40, 96, 3), dtype=np.uint8)  # fits exactly in width: no resize
        low = guide.predict(img, img)
        assert low.y.shape == (40, 96) and low.scale == 1.0
        c = 0 if order == "RGB" else 2
        # the model's first input channel is R (RGB) or B (BGR), normalised with channel 0's numbers
        expect = (img[:, :, c].astype(np.float32) / 255 - 0.485) / 0.229
        np.testing.assert_allclose(low.y, expect, rtol=1e-5, atol=1e-5)

    def test_grey_and_uint16(self, tiny_model):
        guide = OnnxGuide(tiny_model(mode="echo"))
        grey = np.full((64, 96), 1000, np.uint16)
        low = guide.predict(grey, grey)  # 16 bit: scaled by the pair's common maximum
        np.testing.assert_allclose(low.y, (1.0 - 0.485) / 0.229, rtol=1e-5)

    def test_providers_and_threads(self, tiny_model):
        assert available_providers()[-1] == "CPUExecutionProvider"
        guide = OnnxGuide(tiny_model(), threads=1, providers=["CPUExecutionProvider"])
        assert guide.session.get_providers() == ["CPUExecutionProvider"]
        assert len(guide.sha256) == 64

    def test_error_missing_model(self, tmp_path):
        with pytest.raises(ModelError, match="no PSMNU model at .*nope.onnx"):
            OnnxGuide(tmp_path / "nope.onnx")

    def test_error_corrupt_model(self, tmp_path):
        p = tmp_path / "bad.onnx"
        p.write_bytes(b"not a model")
        with pytest.raises(ModelError, match="cannot load the PSMNU model"):
            OnnxGuide(p)

    def test_error_missing_metadata(self, tiny_model):
        with pytest.raises(ModelError, match="metadata lacks mean"):
            OnnxGuide(tiny_model(metadata={"mean": None}))

    def test_error_bad_metadata(self, tiny_model):
        with pytest.raises(ModelError, match="disagrees with the metadata"):
            OnnxGuide(tiny_model(metadata={"input_height": "32"}))
        with pytest.raises(ModelError, match="channel_order"):
            OnnxGuide(tiny_model(metadata={"channel_order": "YUV"}))

    def test_error_wrong_interface(self, tiny_model):
        with pytest.raises(ModelError, match="expected inputs left, right"):
            OnnxGuide(tiny_model(input_names=("a", "b")))

    def test_error_params(self):
        with pytest.raises(ConfigError, match="threads"):
            GuidanceParams(threads=0)
        with pytest.raises(TypeError, match="threads"):
            GuidanceParams(threads=1.5)


class TestUpsample:
    def test_identity_at_scale_one(self):
        y = np.arange(6, dtype=np.float32).reshape(2, 3)
        uy, us = upsample(y, y, (2, 3), 1.0)
        np.testing.assert_array_equal(uy, y)
        assert uy is not y

    def test_linear_interpolation_of_a_ramp(self):
        y = np.tile(np.arange(8, dtype=np.float32), (4, 1))
        uy, _ = upsample(y, y, (8, 16), 2.0, UpsampleParams(upsample_interpolation="linear"))
        # x at full res maps to (x + 0.5) / 2 - 0.5 at low res; times the scale 2
        x = np.arange(16)
        expect = 2 * np.clip((x + 0.5) / 2 - 0.5, 0, 7)
        np.testing.assert_allclose(uy[3], expect, atol=1e-5)

    def test_error_scale(self):
        with pytest.raises(ValueError, match="scale"):
            upsample(np.zeros((2, 2), np.float32), np.zeros((2, 2), np.float32), (4, 4), 0)

    def test_error_params(self):
        with pytest.raises(ConfigError, match="upsample_interpolation"):
            UpsampleParams(upsample_interpolation="area")  # not a resampling name
