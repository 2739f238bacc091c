"""Pairs on disk: find them, process one into its output folder, or a whole batch with resume.

A pair's folder is complete once its ``result.json`` exists (written last, atomically), so a batch
that is stopped and started again skips finished pairs and redoes at most the interrupted one.
"""
from __future__ import annotations

import collections
import contextlib
import fcntl
import json
import logging
import os
import shlex
from dataclasses import dataclass
from pathlib import Path

from ..errors import ConfigError, HRStereoError, excerpt, not_text
from ..io.atomic import ensure_writable_dir
from .load import LoadParams, load_pair
from .outputs import SIDECAR, OutputSpec, params_digest, write_outputs

_log = logging.getLogger(__name__)

_IMAGE_EXT = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
_CALIB_NAMES = ("calib.txt", "Q.dat", "calib.yaml", "calib.yml", "stereo.yaml", "stereo.yml")


@dataclass(frozen=True)
class PairSpec:
    """One pair to process: a name (its output folder), the two images and a calibration."""

    name: str
    left: Path
    right: Path
    calib: Path | None = None


def _named_by_file(pairs):
    """List pairs named after their left image, not their line, so that editing the list keeps
    each pair's output folder (and its resume): the file's stem; for Middlebury's ``im0`` its
    scene folder; where two would share a name, the path as written, ``/`` as ``__``."""
    def name(p):
        stem = Path(p.name).stem
        return Path(p.name).parent.name or stem if stem == "im0" else stem
    names = [name(p) for p in pairs]
    bad = [p.name for p, n in zip(pairs, names) if n in ("", ".", "..")]
    if bad:  # an output folder named ".." would be the parent of the output folder
        raise ConfigError(f"pair {bad[0]!r}: its left image is in no named folder; give the "
                          "list file's paths below its own folder")
    seen = collections.Counter(names)  # a campaign list holds thousands of pairs
    out = []
    for p, n in zip(pairs, names):
        if seen[n] > 1:
            n = str(Path(p.name).with_suffix("")).replace("\\", "/").strip("/").replace("/", "__")
        out.append(PairSpec(n, p.left, p.right, p.calib))
    return out


def _folder_calib(folder):
    return next((folder / n for n in _CALIB_NAMES if (folder / n).is_file()), None)


def _middlebury_image(folder, stem):
    return next((folder / (stem + e) for e in _IMAGE_EXT if (folder / (stem + e)).is_file()), None)


def find_pairs(source, calib=None, fallback_calib=None):
    """The pairs in ``source``, sorted by name.

    Layouts: a Middlebury folder of scene folders (``im0.*``, ``im1.*``, optional ``calib.txt``
    or ``Q.dat``); ``left/`` and ``right/`` folders with the same file names (a calibration file
    beside them applies to all); or a text file with one ``LEFT RIGHT [CALIB]`` per line (paths
    relative to the file; a line with a quote character is split as a shell would, so quoted
    paths may hold spaces; ``#`` starts a comment).
    ``calib`` overrides every pair's calibration; ``fallback_calib`` serves the pairs that have
    none of their own (a raw pair keeps the copy the service saved beside it at capture).

    Raises
    ------
    ConfigError
        If ``source`` holds none of these layouts, or a list line is malformed.
    """
    src = Path(source)
    override = Path(calib) if calib is not None else None
    pairs = []
    if src.is_file():
        try:
            text = src.read_text()
        except UnicodeDecodeError as e:
            raise not_text(src, e) from None
        for no, line in enumerate(text.splitlines(), 1):
            if '"' in line or "'" in line:  # quoted paths may hold spaces: "left 1.png"
                try:
                    parts = shlex.split(line, comments=True)
                except ValueError as e:
                    raise ConfigError(f"{src}:{no}: {e}: {excerpt(line.strip())}") from None
            else:  # plain words, backslashes kept (C:\data\im0.png)
                parts = line.split("#", 1)[0].split()
            if not parts:
                continue
            if len(parts) not in (2, 3):
                raise ConfigError(f"{src}:{no}: expected 'LEFT RIGHT [CALIB]', got {excerpt(line.strip())}")
            left, right = (src.parent / p for p in parts[:2])
            c = src.parent / parts[2] if len(parts) == 3 else None
            pairs.append(PairSpec(parts[0], left, right, override or c or fallback_calib))
        pairs = _named_by_file(pairs)
    elif (src / "left").is_dir() and (src / "right").is_dir():
        shared = override or _folder_calib(src) or fallback_calib
        for left in sorted((src / "left").iterdir()):
            if left.suffix.lower() in _IMAGE_EXT:
                pairs.append(PairSpec(left.stem, left, src / "right" / left.name, shared))
    elif src.is_dir():
        for scene in sorted(p for p in src.iterdir() if p.is_dir()):
            left = _middlebury_image(scene, "im0")
            if left is not None:
                right = _middlebury_image(scene, "im1") or scene / ("im1" + left.suffix)
                pairs.append(PairSpec(scene.name, left, right,
                                      override or _folder_calib(scene) or fallback_calib))
    else:
        raise ConfigError(f"batch input {src} does not exist")
    if not pairs:
        raise ConfigError(f"no stereo pairs in {src}: expected scene folders with im0/im1, "
                          "left/ and right/ folders, or a list file")
    return pairs


class PairBusy(HRStereoError):
    """Another process is writing this pair's outputs (the service and a batch over the same
    backlog, or two batches)."""


#: Lock file in each output folder while a process writes it (flock, so a crash releases it).
LOCK = ".hrstereo.lock"


@contextlib.contextmanager
def pair_lock(out):
    """Hold the OS lock of the output folder ``out`` for the block; PairBusy if another has it."""
    # read-only is enough for flock, and opens a lock another user created
    fd = os.open(Path(out) / LOCK, os.O_RDONLY | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise PairBusy(f"{out} is being written by another process") from None
        yield
    finally:
        os.close(fd)  # releases the lock


def process_pair(pipeline, spec, out, *, ply=False, load_params=LoadParams(), pair=None,
                 before_write=None, outputs=OutputSpec()):
    """Load, process and write one pair into ``out``; returns the sidecar dict.

    ``pair``: the pair already loaded from ``spec`` (it is not read again). ``before_write``:
    called between processing and writing (the service checks the disk there: capture may have
    taken the room meanwhile); what it raises stops the pair before anything is written.

    Raises PairBusy if another process holds the pair's folder (an OS lock in it). A folder
    this call created is removed again if the pair fails; the lock file goes when it is done."""
    out = Path(out)
    created = not out.exists()
    ensure_writable_dir(out)  # before the computation, not after it
    try:
        with pair_lock(out):
            pair = pair if pair is not None else load_pair(spec.left, spec.right, spec.calib,
                                                           load_params)
            result = pipeline.process(pair.left, pair.right, pair.calibration)
            if before_write is not None:
                before_write()
            inputs = {"left": str(spec.left), "right": str(spec.right),
                      "calibration": str(spec.calib) if spec.calib else None,
                      "rectified_here": pair.rectified_here}
            side = write_outputs(out, result, pair.left, params=pipeline.describe(),
                                 inputs=inputs, ply=ply, spec=outputs,
                                 extra={"rectification": pair.rectification_record()},
                                 rectified=pair.rectified_here)
            (out / LOCK).unlink(missing_ok=True)
            return side
    except BaseException as e:
        if not isinstance(e, PairBusy):
            (out / LOCK).unlink(missing_ok=True)
            if created:
                with contextlib.suppress(OSError):
                    out.rmdir()  # only if nothing else is in it
        raise


@dataclass
class BatchSummary:
    done: list
    skipped: list
    failed: list  # (name, message)
    busy: list = None  # being written by another process (the service, another batch)
    redone: list = None  # done before with other parameters (or a model): processed again

    def line(self):
        busy = self.busy or []
        total = len(self.done) + len(self.skipped) + len(self.failed) + len(busy)
        again = f" ({len(self.redone)} redone: done before with other parameters)" \
            if self.redone else ""
        text = (f"{total} pairs: {len(self.done)} processed{again}, {len(self.skipped)} already "
                f"done with these parameters, {len(self.failed)} failed")
        if busy:
            text += f", {len(busy)} being written by another process (run again later)"
        return text + "".join(f"\n  {n}: {m}" for n, m in self.failed)


def _done_with(folder, digest):
    """Whether the pair in ``folder`` was done with the parameters of ``digest``."""
    try:
        return json.loads((folder / SIDECAR).read_text()).get("params_sha256") == digest
    except (OSError, ValueError, AttributeError):
        return False


def run_batch(pipeline, pairs, out, *, ply=False, resume=True, progress=None,
              outputs=OutputSpec()):
    """Process ``pairs`` into ``out/<name>/``; a bad pair is logged and skipped. With ``resume``,
    a pair whose ``result.json`` records the same parameters (``params_sha256``) is skipped;
    one done with others is processed again and counted as redone.

    Parameters
    ----------
    progress : callable, optional
        Wraps the pair list for display (for example ``tqdm``).

    Returns
    -------
    BatchSummary
    """
    out = Path(out)
    summary = BatchSummary([], [], [], [], [])
    digest = params_digest(pipeline.describe(), outputs, ply)
    for spec in (progress(pairs) if progress else pairs):
        folder = out / spec.name
        if resume and (folder / SIDECAR).is_file():
            if _done_with(folder, digest):
                summary.skipped.append(spec.name)
                continue
            summary.redone.append(spec.name)  # another guide, model or parameter: not "done"
        try:
            process_pair(pipeline, spec, folder, ply=ply, outputs=outputs)
        except PairBusy as e:  # the service (or another batch) is on it: not ours to redo
            _log.warning("pair %s skipped: %s", spec.name, e)
            summary.busy.append(spec.name)
        except Exception as e:  # a bad pair never stops a batch, whatever it raises
            known = isinstance(e, (ValueError, TypeError, OSError, HRStereoError))
            text = str(e) if known else f"{type(e).__name__}: {e}"
            _log.error("pair %s failed: %s", spec.name, text,
                       exc_info=not known and _log.isEnabledFor(logging.DEBUG))
            summary.failed.append((spec.name, text))
        else:
            summary.done.append(spec.name)
    return summary
