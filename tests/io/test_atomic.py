import os
import signal
import subprocess
import sys
import textwrap

import pytest

from hrstereo.io import atomic_write


class TestAtomicWrite:
    def test_writes_and_replaces(self, tmp_path):
        p = tmp_path / "a.bin"
        p.write_bytes(b"old")
        with atomic_write(p) as f:
            f.write(b"new")
        assert p.read_bytes() == b"new"
        assert os.listdir(tmp_path) == ["a.bin"]

    def test_text_mode(self, tmp_path):
        with atomic_write(tmp_path / "a.txt", "w") as f:
            f.write("hello")
        assert (tmp_path / "a.txt").read_text() == "hello"

    def test_exception_keeps_old_file(self, tmp_path):
        p = tmp_path / "a.bin"
        p.write_bytes(b"old")
        with pytest.raises(RuntimeError), atomic_write(p) as f:
            f.write(b"partial")
            raise RuntimeError("boom")
        assert p.read_bytes() == b"old"
        assert os.listdir(tmp_path) == ["a.bin"]  # temp file removed

    def test_error_mode(self, tmp_path):
        with pytest.raises(ValueError, match="mode"), atomic_write(tmp_path / "a", "ab"):
            pass

    @pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX SIGKILL")
    def test_sigkill_mid_write_leaves_no_partial_file(self, tmp_path):
        dest = tmp_path / "out.bin"
        ready = tmp_path / "ready"
        code = textwrap.dedent(f"""
            import pathlib, time
            from hrstereo.io import atomic_write
            with atomic_write({str(dest)!r}) as f:
                f.write(b"x" * 1_000_000)
                f.flush()
                pathlib.Path({str(ready)!r}).touch()
                time.sleep(60)
        """)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
        proc = subprocess.Popen([sys.executable, "-c", code], env=env)
        try:
            for _ in range(300):
                if ready.exists() or proc.poll() is not None:
                    break
                subprocess.run([sys.executable, "-c", "import time; time.sleep(0.02)"])
            assert ready.exists(), "child never reached the write"
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == -signal.SIGKILL
        assert not dest.exists()


def test_atomic_file_gets_the_usual_mode(tmp_path):
    old = os.umask(0o022)
    try:
        target = tmp_path / "mode.bin"
        with atomic_write(target) as f:
            f.write(b"x")
        assert (target.stat().st_mode & 0o777) == 0o644
    finally:
        os.umask(old)
