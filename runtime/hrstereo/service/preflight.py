"""What can be known to fail on every pair, checked before READY and by ``serve --check``.

Each check raises one :class:`ConfigError` that names the table and key (or the device) and the
file; none needs the cameras or the board, except :func:`probe_hardware` (``--check --probe``).
"""
from __future__ import annotations

import logging
import os
import re
from pathlib import Path

from ..errors import ConfigError, HRStereoError
from ..io.atomic import ensure_writable_dir

__all__ = ["check_calibration", "check_data_dir", "check_frame_size", "check_pipeline",
           "check_rate", "preflight", "probe_hardware"]

#: the share of the raw writer's measured capacity a configured rate may use: the rest absorbs
#: the disk's and the encoder's jitter, so the in-memory raw queue does not grow
RATE_HEADROOM = 0.8

_log = logging.getLogger(__name__)


def check_data_dir(config, *, create=True):
    """``[service] data_dir``: absolute, a folder that this user can write. ``create``: make it
    if missing (at start); otherwise (``--check``) its nearest existing parent must be writable
    and nothing is created."""
    where = f"{config.path}: [service] data_dir"
    raw = Path(config.service.data_dir)
    if not raw.is_absolute():
        raise ConfigError(f"{where} {raw} is relative; give an absolute path (under systemd the "
                          "working directory is /)")
    if raw.exists() and not raw.is_dir():
        raise ConfigError(f"{where} {raw} is a file, not a folder")
    if not create:
        probe = next(p for p in (raw, *raw.parents) if p.exists())
        if not os.access(probe, os.W_OK | os.X_OK):
            raise ConfigError(f"{where} {raw}: {probe} is not writable by this user (uid "
                              f"{os.getuid()}; the service runs as its own user)")
        return
    try:
        ensure_writable_dir(raw)
    except OSError as e:
        raise ConfigError(f"{where}: {e.strerror}") from None


def check_calibration(config):
    """``[pipeline] calibration`` parses (and, for a raw YAML rig, can be rectified)."""
    path = config.pipeline.calibration
    if path is None:
        return None
    from ..pipeline import read_calibration
    try:
        calib, _ = read_calibration(path)
    except ValueError as e:
        raise ConfigError(f"{config.path}: [pipeline] calibration: {e}") from None
    return calib


def check_frame_size(config, calib, cameras):
    """Each open camera's frame size (where it can say) is the calibration's: a calibration for
    another size fails on every pair, so it is refused before READY."""
    if calib is None or calib.width is None or calib.height is None:
        return
    want = (calib.width, calib.height)
    for side, cam in cameras.items():
        got = cam.image_size()
        if got is not None and tuple(got) != want:
            raise ConfigError(f"[camera.{side}] {cam.name} delivers {got[0]}x{got[1]} frames, "
                              f"but {config.pipeline.calibration} ([pipeline] calibration) is "
                              f"for {want[0]}x{want[1]}")


def check_pipeline(config):
    """The guide, the model and every ``[pipeline.params]`` key: the pipeline builds."""
    from ..pipeline import Pipeline
    p = config.pipeline
    try:
        return Pipeline(model=p.model, guide=p.guide, **p.params)
    except ConfigError as e:
        raise ConfigError(f"{config.path}: [pipeline.params]: {e}") from None


def _frame_format(config, calib):
    """(width, height, channels, bits) the cameras will deliver, as far as the files say (bits
    from a Mono PixelFormat such as Mono12); None where they do not (no calibration size and
    no Width/Height nodes)."""
    nodes = config.camera.left.get("nodes") or {}
    pixels = str(nodes.get("PixelFormat", ""))
    channels = 1 if pixels.startswith("Mono") else 3  # colour and Bayer arrive as BGR
    depth = re.search(r"(\d+)p?$", pixels)
    bits = int(depth.group(1)) if channels == 1 and depth and int(depth.group(1)) > 8 else 8
    if calib is not None and calib.width and calib.height:
        return calib.width, calib.height, channels, bits
    if isinstance(nodes.get("Width"), int) and isinstance(nodes.get("Height"), int):
        return nodes["Width"], nodes["Height"], channels, bits
    return None


def check_rate(config, calib):
    """Time the raw store on ``data_dir`` for the configured frames; warn when ``[trigger]
    rate_hz`` asks more than it sustains. Returns the sustainable rate in Hz (None: unknown)."""
    fmt = _frame_format(config, calib)
    rate = config.trigger.rate_hz
    if fmt is None:
        _log.info("[trigger] rate_hz %g: frame size unknown (no calibration size, no Width/Height "
                  "nodes), raw write rate not checked", rate)
        return None
    from .raw_store import time_save
    w, h, c, bits = fmt
    svc = config.service
    probe = next(p for p in (config.data_dir, *config.data_dir.parents) if p.exists())
    seconds = time_save(probe, w, h, c, svc.raw_format, svc.png_compression, bits=bits)
    limit = RATE_HEADROOM / seconds
    kind = "colour" if c == 3 else "mono" if bits == 8 else f"{bits}-bit mono"
    what = f"{w}x{h} {kind} {svc.raw_format}"
    if rate > limit:
        _log.warning("[trigger] rate_hz %g is more than this machine sustains: one %s raw pair "
                     "takes %.0f ms to write on %s, so at most %.1f Hz (%.0f%% of %.1f); pairs "
                     "beyond it wait in memory ([service] raw_queue %d) and a crash loses them",
                     rate, what, 1e3 * seconds, probe, limit, 100 * RATE_HEADROOM, 1 / seconds,
                     svc.raw_queue)
    else:
        _log.info("[trigger] rate_hz %g: a %s raw pair takes %.0f ms to write on %s (at most "
                  "%.1f Hz)", rate, what, 1e3 * seconds, probe, limit)
    return limit


def preflight(config, *, pipeline=True, rate=False):
    """Every check that needs no hardware (creating nothing); returns the pipeline it built.
    ``rate``: also time the raw store against ``[trigger] rate_hz`` (:func:`check_rate`)."""
    check_data_dir(config, create=False)
    calib = check_calibration(config)
    built = check_pipeline(config) if pipeline and config.service.process else None
    if rate:  # last: it only warns, and only once everything else holds
        check_rate(config, calib)
    return built


def probe_hardware(config):
    """Open both cameras and the trigger board's port, then close them (``--check --probe``)."""
    from ..trigger.board import TriggerBoard
    from .service import make_cameras
    opened = []
    try:
        cameras = make_cameras(config)
        for side, cam in cameras.items():
            try:
                cam.open()
            except HRStereoError as e:
                raise ConfigError(f"[camera.{side}]: {e}") from None
            opened.append(cam)
        check_frame_size(config, check_calibration(config), cameras)
        trig = config.trigger
        board = TriggerBoard(trig.port, baudrate=trig.baudrate, read_timeout=trig.read_timeout)
        try:
            board.open()
        except (HRStereoError, OSError) as e:
            raise ConfigError(f"[trigger] port {trig.port}: {e}") from None
        opened.append(board)
    finally:
        for dev in reversed(opened):
            try:
                dev.close()
            except HRStereoError as e:
                _log.warning("closing %r: %s", dev, e)
    _log.info("cameras and trigger board %s opened and closed", config.trigger.port)
    return os.EX_OK
