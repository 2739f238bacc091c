"""TriggerConfig and Frame: the values every backend passes around."""

import numpy as np
import pytest

from hrstereo.camera import Frame, TriggerConfig
from hrstereo.camera.base import check_timeout


class TestTriggerConfig:
    def test_defaults_are_a_hardware_trigger(self):
        t = TriggerConfig()
        assert (t.mode, t.source, t.activation, t.exposure_us, t.gain_db) == (
            "On", "Line1", "RisingEdge", None, None)

    @pytest.mark.parametrize("kw, msg", [
        ({"mode": "on"}, "trigger mode"), ({"source": "Line 1"}, "trigger source"),
        ({"source": 1}, "trigger source"), ({"activation": "Rising"}, "activation"),
        ({"exposure_us": 0}, "exposure_us"), ({"exposure_us": float("nan")}, "exposure_us"),
        ({"exposure_us": True}, "exposure_us"), ({"gain_db": -1.0}, "gain_db"),
        ({"gain_db": "3"}, "gain_db")])
    def test_error_values(self, kw, msg):
        with pytest.raises(ValueError, match=msg):
            TriggerConfig(**kw)


class TestFrame:
    @pytest.mark.parametrize("shape, dtype", [((4, 6), np.uint8), ((4, 6), np.uint16),
                                              ((4, 6, 3), np.uint8)])
    def test_accepted_images(self, shape, dtype):
        f = Frame(np.zeros(shape, dtype), "cam", 3, None, 1.5)
        assert f.image.dtype == dtype and f.exposure_us is None

    @pytest.mark.parametrize("image, exc", [
        (np.zeros((4, 6, 4), np.uint8), ValueError), (np.zeros(6, np.uint8), ValueError),
        (np.zeros((4, 6), np.float32), ValueError), (np.zeros((4, 6, 3), np.uint16), ValueError),
        ([[0, 1]], TypeError)])
    def test_error_images(self, image, exc):
        with pytest.raises(exc, match="Frame.image"):
            Frame(image, "cam", None, None, 0.0)


@pytest.mark.parametrize("value", [0, -1, float("inf"), "1", None])
def test_error_timeout(value):
    with pytest.raises(ValueError, match="timeout"):
        check_timeout(value)
