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
