"""Fixtures of the service tests (helpers are in conftest_service.py)."""
import pytest


@pytest.fixture
def rig(tmp_path, pylon_serials):
    """A small stereo rig: scene images for the emulated cameras, a calibration, and a config
    writer (see conftest_service.write_config)."""
    from conftest_service import Rig
    return Rig(tmp_path, pylon_serials)
