"""Fixtures of the service tests (helpers are in conftest_service.py)."""
import shutil
import subprocess

import pytest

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



@pytest.fixture
def rig(tmp_path, pylon_serials):
    """A small stereo rig: scene images for the emulated cameras, a calibration, and a config
    writer (see conftest_service.write_config)."""
    from conftest_service import Rig
    return Rig(tmp_path, pylon_serials)
