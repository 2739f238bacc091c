"""Shared fixtures."""

import os
import pathlib
import shutil
import subprocess

import pytest

_REPO = pathlib.Path(__file__).resolve().parent.parent
_SHARED_DATA = _REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data():
    """The real stereo data at ``../shared/data``; skips the test where it is absent."""
    if not _SHARED_DATA.is_dir():
        pytest.skip(f"real stereo data not found at {_SHARED_DATA} (see its README.md)")
    return _SHARED_DATA


@pytest.fixture(scope="session")
def middlebury_q(shared_data):
    """MiddEval3 trainingQ; skips where it is absent."""
    path = shared_data / "MiddEval3" / "trainingQ"
    if not path.is_dir():
        pytest.skip(f"Middlebury trainingQ not found at {path}")
    return path


# pylon reads PYLON_CAMEMU when it enumerates: set it before anything imports pypylon, so the
# camera and service tests run against two emulated cameras.
if int(os.environ.get("PYLON_CAMEMU", "0") or 0) < 2:
    os.environ["PYLON_CAMEMU"] = "2"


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


@pytest.fixture(autouse=True)
def _kernel_threads_restored():
    """A test that sets the kernels' threads (Pipeline(threads=...), set_num_threads) leaves the
    setting as it found it: a later test may count on every core."""
    from hrstereo import sgbmp
    before = sgbmp.get_num_threads()
    yield
    sgbmp.set_num_threads(before)
