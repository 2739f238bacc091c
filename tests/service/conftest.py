"""Fixtures of the service tests (helpers are in conftest_service.py)."""
import os
import shutil
import subprocess

import pytest

# pylon reads PYLON_CAMEMU when it enumerates; set it before anything imports pypylon.
if int(os.environ.get("PYLON_CAMEMU", "0") or 0) < 2:
    os.environ["PYLON_CAMEMU"] = "2"


@pytest.fixture
def small_fs(tmp_path):
    """Factory: ``small_fs(size_bytes)`` -> a folder on a fresh tmpfs of that size (unmounted
    afterwards); skips where mounting is not permitted (not root, no CAP_SYS_ADMIN)."""
    mounted = []

    def make(size):
        if shutil.which("mount") is None:
            pytest.skip("no mount command for the full-disk test's small filesystem")
        path = tmp_path / f"fs{len(mounted)}"
        path.mkdir()
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size},mode=0755", "tmpfs",
                            str(path)], capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a small tmpfs for the full-disk test: {r.stderr.strip()}")
        mounted.append(path)
        return path

    yield make
    for path in mounted:
        subprocess.run(["umount", "-l", str(path)], check=False)



@pytest.fixture(scope="session")
def pylon_serials():
    """Serial numbers of two emulated pylon cameras; skips where pypylon or the emulator is
    missing."""
    from hrstereo.camera.pylon import list_pylon_cameras
    from hrstereo.errors import CameraError
    try:
        cameras = list_pylon_cameras()
    except CameraError as e:
        pytest.skip(f"pypylon cannot be imported: {e}")
    serials = [serial for serial, _, kind in cameras if kind == "BaslerCamEmu"]
    if len(serials) < 2:
        pytest.skip("the pylon camera emulator did not enumerate two cameras")
    return serials[:2]


@pytest.fixture
def rig(tmp_path, pylon_serials):
    """A small stereo rig: scene images for the emulated cameras, a calibration, and a config
    writer (see conftest_service.write_config)."""
    from conftest_service import Rig
    return Rig(tmp_path, pylon_serials)
