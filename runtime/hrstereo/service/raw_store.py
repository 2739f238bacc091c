"""Raw pairs on disk, saved before anything else touches them.

Each pair gets a folder ``raw/<name>/`` laid out as a Middlebury scene, so ``hrstereo batch`` reads
it as it is: ``im0.png`` (left), ``im1.png`` (right), lossless (PNG, or TIFF), a copy of the
calibration, and ``meta.json`` (trigger seq, host and camera timestamps, exposure, gain). Every
file is written atomically (temporary sibling, fsync, rename, directory fsync) and ``meta.json``
last: a folder with ``meta.json`` is a complete, acknowledged pair. After it, one line goes to
``raw/acks.log`` (appended, fsynced), the record of what was acknowledged.

After a crash, :meth:`RawStore.recover` deletes leftover temporary files and moves folders
without ``meta.json`` (never acknowledged) to ``incomplete/``, so no partial pair is left among
the raw pairs.
"""
from __future__ import annotations

import concurrent.futures
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..io import atomic_write
from ..io.atomic import _fsync_dir, remove_stale_temporaries

__all__ = ["RawStore", "RawPair", "META", "ACKS", "time_save"]

_log = logging.getLogger(__name__)

META = "meta.json"
ACKS = "acks.log"
_CALIB_NAME = {".txt": "calib.txt", ".dat": "Q.dat", ".yaml": "calib.yaml", ".yml": "calib.yaml"}


@dataclass(frozen=True)
class RawPair:
    """One acknowledged raw pair: its name, folder and the two image files."""

    name: str
    folder: Path
    left: Path
    right: Path
    calib: Path | None
    nbytes: int


def _frame_meta(frame):
    img = frame.image
    return {"camera": frame.camera, "frame_id": frame.frame_id,
            "camera_time_ns": frame.camera_time_ns, "host_time": frame.host_time,
            "exposure_us": frame.exposure_us, "gain_db": frame.gain_db,
            "width": int(img.shape[1]), "height": int(img.shape[0]),
            "channels": 1 if img.ndim == 2 else int(img.shape[2]), "dtype": str(img.dtype)}


def _event_meta(event):
    if event is None:
        return None
    return {"seq": event.seq, "board_time_us": event.board_time_us,
            "host_time": event.host_time, "received": event.received}


class RawStore:
    """Writes and recovers raw pairs under ``root``.

    Parameters
    ----------
    root : str or os.PathLike
        The ``raw`` folder (created).
    calibration : str or os.PathLike, optional
        Copied into every pair folder, so each pair can be processed on its own later.
    fmt : {"png", "tiff"}
        Lossless image format: PNG (Huffman-coded, about half the bytes) or uncompressed TIFF
        (the least CPU, for high rates when the disk is fast).
    png_compression : int
        0 (stored, no compression) or 1-9 (OpenCV's IMWRITE_PNG_COMPRESSION; with Huffman-only
        coding the level changes little).
    """

    def __init__(self, root, calibration=None, fmt="png", png_compression=1):
        if fmt not in ("png", "tiff"):
            raise ValueError(f"fmt must be 'png' or 'tiff', got {fmt!r}")
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.incomplete = self.root.parent / "incomplete"
        self.ext = ".png" if fmt == "png" else ".tiff"
        # PNG: row filters + Huffman coding only (Z_HUFFMAN_ONLY) is within ~5% of deflate level
        # 1's size at under half its time; TIFF: uncompressed, nearly free, twice the bytes
        self._params = ([cv2.IMWRITE_PNG_COMPRESSION, int(png_compression),
                         cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
                        if fmt == "png" else [cv2.IMWRITE_TIFF_COMPRESSION, 1])
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="encode")
        self._calib_bytes = None
        self._calib_name = None
        if calibration is not None:
            calibration = Path(calibration)
            self._calib_bytes = calibration.read_bytes()
            self._calib_name = _CALIB_NAME.get(calibration.suffix.lower(), "calib.txt")

    def _encode(self, image, what):
        img = np.ascontiguousarray(image)
        ok, buf = cv2.imencode(self.ext, img, self._params)
        if not ok:
            raise ValueError(f"cannot encode the {what} image ({img.dtype}, shape {img.shape})")
        return buf

    def save(self, name, left, right, event=None, extra=None):
        """Write one pair; returns its :class:`RawPair` once it is durable (the acknowledgement).

        Parameters
        ----------
        name : str
            Folder name (unique; an existing complete pair is never overwritten).
        left, right : Frame
            ``hrstereo.camera.Frame`` (image BGR or grey, as OpenCV writes it).
        event : TriggerEvent, optional
            The trigger pulse the pair belongs to.
        extra : dict, optional
            More metadata.

        Raises
        ------
        FileExistsError
            If ``name`` is already a complete pair.
        OSError
            On a write failure (disk full); the folder then holds no ``meta.json``.
        """
        folder = self.root / name
        if (folder / META).exists():
            raise FileExistsError(f"raw pair {name} already exists in {self.root}")
        # the two encodes run side by side (OpenCV releases the GIL): half the latency
        job = self._pool.submit(self._encode, right.image, "right")
        bufs = {"im0" + self.ext: self._encode(left.image, "left"), "im1" + self.ext: job.result()}
        folder.mkdir(exist_ok=True)
        _fsync_dir(self.root)
        try:
            nbytes, calib = self._write_files(folder, bufs)
        except OSError:
            # not acknowledged: leave no partial pair behind (a full disk gets its space back)
            shutil.rmtree(folder, ignore_errors=True)
            raise
        meta = {"name": name, "trigger": _event_meta(event), "left": _frame_meta(left),
                "right": _frame_meta(right), "files": {"left": "im0" + self.ext,
                                                        "right": "im1" + self.ext,
                                                        "calibration": self._calib_name},
                "written": time.time(), **(extra or {})}
        try:
            with atomic_write(folder / META, "w") as f:
                json.dump(meta, f, indent=1)
        except OSError:
            shutil.rmtree(folder, ignore_errors=True)
            raise
        acked = time.time()
        try:
            self._journal({"name": name, "seq": event.seq if event else None,
                           "trigger_time": event.host_time if event else None, "acked": acked})
        except OSError as e:  # the pair itself is safe (meta.json is durable); say so and go on
            _log.error("raw pair %s saved, but %s could not record it: %s", name, ACKS, e)
        return RawPair(name, folder, folder / ("im0" + self.ext), folder / ("im1" + self.ext),
                       calib, nbytes)

    def _write_files(self, folder, bufs):
        nbytes = 0
        for fname, buf in bufs.items():
            with atomic_write(folder / fname) as f:
                f.write(buf.tobytes())
            nbytes += buf.size
        calib = None
        if self._calib_bytes is not None:
            calib = folder / self._calib_name
            with atomic_write(calib) as f:
                f.write(self._calib_bytes)
        return nbytes, calib

    def _journal(self, record):
        fd = os.open(self.root / ACKS, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            os.write(fd, (json.dumps(record) + "\n").encode())
            os.fsync(fd)
        finally:
            os.close(fd)

    def _end_journal(self):
        # a kill during the append leaves a torn last line: end it, so the next record is whole
        path = self.root / ACKS
        if path.exists() and path.stat().st_size:
            with open(path, "rb+") as f:
                f.seek(-1, os.SEEK_END)
                if f.read(1) != b"\n":
                    f.write(b"\n")
                    f.flush()
                    os.fsync(f.fileno())

    def acks(self):
        """The acknowledgement records in ``acks.log``, oldest first (a torn line is skipped)."""
        path = self.root / ACKS
        out = []
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    out.append(json.loads(line))
                except ValueError:
                    continue
        return out

    def pair(self, name):
        """The :class:`RawPair` of an acknowledged pair ``name`` (KeyError if it is not one)."""
        folder = self.root / name
        try:
            meta = json.loads((folder / META).read_text())
        except (OSError, ValueError) as e:
            raise KeyError(f"no acknowledged raw pair {name}") from e
        files = meta["files"]
        calib = folder / files["calibration"] if files.get("calibration") else None
        left, right = folder / files["left"], folder / files["right"]
        return RawPair(name, folder, left, right, calib,
                       left.stat().st_size + right.stat().st_size)

    def names(self):
        """Names of every acknowledged pair, sorted."""
        with os.scandir(self.root) as it:
            return sorted(e.name for e in it if e.is_dir() and os.path.exists(
                os.path.join(e.path, META)))

    def recover(self):
        """Clean up after a crash: delete temporary files, set unacknowledged folders aside.

        Complete pairs missing from ``acks.log`` (a crash between their ``meta.json`` and their
        line) are appended to it, flagged ``"recovered": true``.

        Returns the number of (temporary files removed, folders moved to ``incomplete/``).
        """
        temps = moved = 0
        for folder in sorted(p for p in self.root.iterdir() if p.is_dir()):
            temps += remove_stale_temporaries(folder)
            if not (folder / META).exists():
                self.incomplete.mkdir(exist_ok=True)
                target = self.incomplete / folder.name
                if target.exists():
                    shutil.rmtree(target)
                os.replace(folder, target)
                moved += 1
        self._end_journal()
        try:
            journaled = self._journal_missing()
        except OSError as e:  # the pairs are safe (meta.json); the log is a record, not the data
            _log.error("%s: cannot add the complete pairs missing from it: %s", ACKS, e)
            journaled = 0
        if temps or moved:
            _fsync_dir(self.root)
            _log.warning("recovered %s after an unclean stop: %d temporary files removed, %d "
                         "unacknowledged pair folders moved to %s", self.root, temps, moved,
                         self.incomplete)
        if journaled:
            _log.warning("%s: %d complete pairs (meta.json written, then a crash) were missing "
                         "and are added", ACKS, journaled)
        return temps, moved

    def _journal_missing(self):
        # a crash between the durable meta.json and the acks.log line leaves a complete pair
        # unrecorded: acks.log promises every acknowledged pair, so add it (flagged recovered)
        listed = {r.get("name") for r in self.acks()}
        added = 0
        for name in self.names():
            if name in listed:
                continue
            try:
                meta = json.loads((self.root / name / META).read_text())
            except (OSError, ValueError):
                continue
            trig = meta.get("trigger") or {}
            self._journal({"name": name, "seq": trig.get("seq"),
                           "trigger_time": trig.get("host_time"), "acked": meta.get("written"),
                           "recovered": True})
            added += 1
        return added


def _camera_like(width, height, channels, seed, bits=8):
    # a smooth scene plus sensor noise: PNG codes it about as fast as a camera frame (pure noise
    # or a flat image would time the encoder far from what the service sees)
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    base = 128 + 60 * np.sin(xx / 37.0) * np.cos(yy / 23.0)
    img = np.clip(base + rng.normal(0, 6, (height, width)), 0, 255)
    if bits > 8:  # a 10-16 bit mono camera: the same scene at its depth, stored as uint16
        return (img * (2 ** (bits - 8))).astype(np.uint16)
    img = img.astype(np.uint8)
    return img if channels == 1 else np.ascontiguousarray(
        np.stack([img, np.roll(img, 3, 1), np.roll(img, 5, 0)], axis=2))


def time_save(folder, width, height, channels=3, fmt="png", png_compression=1, repeat=3,
              bits=8):
    """Median seconds that :meth:`RawStore.save` takes per pair of this size and format, in a
    temporary folder under ``folder`` (removed after): what bounds the sustainable trigger rate,
    since raw pairs are written one at a time before anything else. ``bits`` > 8: a mono
    camera's 10-16 bit frames (uint16)."""
    from ..camera import Frame
    tmp = Path(folder) / f".hrstereo-rate-probe-{os.getpid()}"
    store = RawStore(tmp / "raw", fmt=fmt, png_compression=png_compression)
    left = _camera_like(width, height, channels, 1, bits)
    right = np.ascontiguousarray(np.roll(left, -8, axis=1))
    times = []
    try:
        for i in range(repeat):
            now = time.time()
            t0 = time.perf_counter()
            store.save(f"probe{i}", Frame(left, "probe-left", i, None, now),
                       Frame(right, "probe-right", i, None, now))
            times.append(time.perf_counter() - t0)
    finally:
        store._pool.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    return float(np.median(times))
