"""The unit file: `systemd-analyze verify` is clean and the offline security score is <= 2.5."""
import pathlib
import re
import shutil
import subprocess
import sys

import pytest

UNIT = pathlib.Path(__file__).resolve().parents[2] / "systemd" / "hrstereo.service"
INSTALLED = "/opt/hrstereo/venv/bin/hrstereo"
MAX_EXPOSURE = 2.5

needs_tool = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                reason="systemd-analyze not installed (Debian package systemd)")


@pytest.fixture
def unit(tmp_path):
    """The unit with ExecStart pointing at this checkout's `hrstereo` (verify wants the binary
    to exist; the shipped path is where the README installs it)."""
    text = UNIT.read_text()
    assert INSTALLED in text
    exe = pathlib.Path(sys.executable).with_name("hrstereo")
    if not exe.exists():
        pytest.skip(f"no hrstereo console script at {exe} (pip install -e .)")
    path = tmp_path / "hrstereo.service"
    path.write_text(text.replace(INSTALLED, str(exe)))
    return path


def test_unit_has_what_the_issue_asks():
    text = UNIT.read_text()
    for line in ("Type=notify", "NotifyAccess=main", "Restart=on-failure", "ProtectSystem=strict",
                 "ReadWritePaths=/var/lib/hrstereo", "DeviceAllow=char-ttyACM rw",
                 "DeviceAllow=char-ttyUSB rw", "DeviceAllow=char-usb_device rw",
                 "SupplementaryGroups=dialout video", "DevicePolicy=closed"):
        assert re.search(rf"^{re.escape(line)}$", text, re.M), line
    assert re.search(r"^WatchdogSec=\d+", text, re.M) and re.search(r"^TimeoutStopSec=\d+", text,
                                                                       re.M)


@needs_tool
def test_verify_is_clean(unit):
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True,
                       timeout=60)
    # verify exits 0 on warnings too: the output must be empty
    assert r.returncode == 0, r.stderr
    assert (r.stdout + r.stderr).strip() == ""


@needs_tool
def test_security_exposure(unit):
    r = subprocess.run(["systemd-analyze", "security", "--offline=true", str(unit)],
                       capture_output=True, text=True, timeout=60)
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", r.stdout)
    assert m, r.stdout + r.stderr
    assert float(m.group(1)) <= MAX_EXPOSURE, r.stdout
