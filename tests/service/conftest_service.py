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
            "camera": {"source": "Software", "grab_timeout": 0.5, "pair_tolerance": 0.1},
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
