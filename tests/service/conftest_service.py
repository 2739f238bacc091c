"""Helpers of the service tests (frames, trigger events), imported by name."""
import os
import time

import numpy as np

from hrstereo.camera import Frame
from hrstereo.trigger.events import TriggerEvent


def make_frame(seed, side="left", shape=(48, 64, 3), frame_id=None):
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    return Frame(img, f"cam-{side}", frame_id if frame_id is not None else seed,
                 1_000_000 * seed, time.time(), exposure_us=1500.0, gain_db=2.0)


def make_event(seq):
    now = time.time()
    return TriggerEvent(seq=seq, board_time_us=1000 * seq, host_time=now - 0.002, received=now)


def free_of(path):
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


#: A 320x240 rig: small enough that the coarse guide and SGBMP take well under a second.
WIDTH, HEIGHT = 320, 240
CALIB = """cam0=[300 0 159.5; 0 300 119.5; 0 0 1]
cam1=[300 0 159.5; 0 300 119.5; 0 0 1]
doffs=0
baseline=100
width=320
height=240
ndisp=64
"""


def emulator_nodes(image_file):
    return {"Width": WIDTH, "Height": HEIGHT, "PixelFormat": "BGR8Packed",
            "TestImageSelector": "Off", "ImageFileMode": "On", "ImageFilename": str(image_file)}


def _toml(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + "}"
    return '"' + str(value).replace("\\", "\\\\").replace('"', '\\"') + '"'


class Rig:
    """Files of a test rig under ``root``: the emulator's images, calib.txt, config.toml."""

    def __init__(self, root, serials):
        import cv2

        from hrstereo.synthetic import make_scene
        self.root, self.serials = root, serials
        self.scene = make_scene(HEIGHT, WIDTH, seed=3, max_disparity=40)
        self.left_png, self.right_png = root / "left.png", root / "right.png"
        cv2.imwrite(str(self.left_png), self.scene.left)
        cv2.imwrite(str(self.right_png), self.scene.right)
        self.calib = root / "calib.txt"
        self.calib.write_text(CALIB)
        self.data = root / "data"

    def tables(self, port, **sections):
        t = {
            "service": {"data_dir": str(self.data), "queue_size": 2, "status_interval": 0.5,
                        "stop_timeout": 10.0},
            "disk": {"derived_min_free": "2MiB", "capture_min_free": "1MiB",
                     "check_interval": 0.1},
            "trigger": {"port": port, "rate_hz": 4.0, "software_trigger": True,
                        "match_tolerance": 0.2, "read_timeout": 0.1},
            "camera": {"source": "Software", "grab_timeout": 0.5, "pair_tolerance": 0.04},
            "camera.left": {"backend": "pylon", "serial": self.serials[0],
                            "nodes": emulator_nodes(self.left_png)},
            "camera.right": {"backend": "pylon", "serial": self.serials[1],
                             "nodes": emulator_nodes(self.right_png)},
            "pipeline": {"guide": "coarse", "calibration": str(self.calib)},
            "pipeline.params": {"num_disparities": 64},
        }
        for name, values in sections.items():
            t.setdefault(name.replace("__", "."), {}).update(values)
        return t

    def write_config(self, port, **sections):
        """config.toml for a board on ``port``; ``sections`` override keys (camera__left=...)."""
        path = self.root / "config.toml"
        lines = []
        for name, table in self.tables(port, **sections).items():
            lines.append(f"[{name}]")
            lines += [f"{k} = {_toml(v)}" for k, v in table.items()]
        path.write_text("\n".join(lines) + "\n")
        return path


class NotifyListener:
    """A fake service manager: a datagram socket (path or abstract) collecting sd_notify lines."""

    def __init__(self, folder, abstract=False):
        import socket
        import threading
        import uuid
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        if abstract:
            name = "hrstereo-test-" + uuid.uuid4().hex
            self.sock.bind("\0" + name)
            self.address = "@" + name
        else:
            self.address = str(folder / "notify.sock")
            self.sock.bind(self.address)
        self.sock.settimeout(0.2)
        self.messages = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except OSError:
                continue
            self.messages.append(data.decode())

    def has(self, prefix):
        return any(line.startswith(prefix) for m in self.messages for line in m.split("\n"))

    def close(self):
        self._stop.set()
        self._thread.join()
        self.sock.close()


def _default_sighup():
    import signal
    signal.signal(signal.SIGHUP, signal.SIG_DFL)


class Serve:
    """``hrstereo serve --config FILE`` as a real subprocess, stderr to a file."""

    def __init__(self, config, log_path, notify=None, watchdog_usec=None):
        import subprocess
        import sys
        env = dict(os.environ, PYLON_CAMEMU="2", PYTHONUNBUFFERED="1")
        env.pop("NOTIFY_SOCKET", None)
        if notify is not None:
            env["NOTIFY_SOCKET"] = notify
        if watchdog_usec is not None:
            env["WATCHDOG_USEC"] = str(watchdog_usec)
        self.log_path = log_path
        self._log = open(log_path, "ab")
        # SIGHUP at its default, as systemd starts a service: a test run under nohup would
        # otherwise hand the service an ignored SIGHUP, which it keeps ignored by design
        self.proc = subprocess.Popen([sys.executable, "-m", "hrstereo.cli", "serve", "--config",
                                      str(config)], stdout=self._log, stderr=subprocess.STDOUT,
                                     env=env, preexec_fn=_default_sighup)

    def log(self):
        return self.log_path.read_text()

    def wait(self, timeout):
        try:
            return self.proc.wait(timeout)
        finally:
            self._log.close()

    def wait_for(self, cond, timeout, what):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return
            if self.proc.poll() is not None:
                raise AssertionError(f"hrstereo serve exited ({self.proc.returncode}) while "
                                     f"waiting for {what}:\n{self.log()[-3000:]}")
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}:\n{self.log()[-3000:]}")

    def stop(self, sig=None, timeout=30):
        import signal
        self.proc.send_signal(sig or signal.SIGTERM)
        try:
            return self.proc.wait(timeout)
        finally:
            self._log.close()

    def kill(self):
        self.proc.kill()
        self.proc.wait(10)
        self._log.close()


def acked(data):
    """Names in raw/acks.log (the service's acknowledgements), in order."""
    import json
    path = data / "raw" / "acks.log"
    names = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                names.append(json.loads(line)["name"])
            except ValueError:
                pass  # a torn last line of a killed writer
    return names


def done(data):
    return sorted(p.parent.name for p in (data / "depth").glob("*/result.json"))


def backlog(data):
    folder = data / "backlog"
    return sorted(p.name for p in folder.iterdir()) if folder.is_dir() else []
