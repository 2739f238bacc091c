"""Pairs on disk: find them, process one into its output folder, or a whole batch with resume.

A pair's folder is complete once its ``result.json`` exists (written last, atomically), so a batch
that is stopped and started again skips finished pairs and redoes at most the interrupted one.
The steps of a batch (plan, one pair's outcome, its manifest line) are shared with the Dask
batch (:mod:`hrstereo.cluster`), which runs the same :func:`run_pair` on its workers.
"""
from __future__ import annotations

import collections
import contextlib
import datetime
import fcntl
import json
import logging
import os
import shlex
import shutil
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..errors import ConfigError, HRStereoError, excerpt, not_text
from ..io.atomic import ensure_writable_dir, remove_stale_temporaries
from .load import LoadParams, load_pair
from .manifest import Manifest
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

    def resolved(self):
        """The pair with absolute paths, as its ``result.json`` records them (a cluster's
        workers do not share the client's working folder); links are kept, not followed, so
        a backlog pair still names its backlog link."""
        absolute = lambda p: Path(os.path.abspath(p)) if p is not None else None  # noqa: E731
        return PairSpec(self.name, absolute(self.left), absolute(self.right),
                        absolute(self.calib))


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


def clear_after_crash(folder):
    """Tidy a pair folder whose writer died (SIGKILL, power, a killed Dask worker): its
    temporary files and lock go; without ``result.json`` it was cut off mid-write, and the whole
    folder goes (its inputs are still there, so the pair is redone). Returns True if the
    folder was removed; raises PairBusy if a live process holds it."""
    folder = Path(folder)
    if not folder.is_dir():
        return False
    with pair_lock(folder):
        if not (folder / SIDECAR).exists():
            shutil.rmtree(folder, ignore_errors=True)
            return True
        remove_stale_temporaries(folder)
        # while still held, as process_pair does: a lock file unlinked after the release
        # could be one that a newcomer has just locked
        (folder / LOCK).unlink(missing_ok=True)
    return False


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
            # a writer killed in this folder (SIGKILL, power) left its temporary files
            remove_stale_temporaries(out)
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
    not_run: list = None  # never ended: the cluster was lost before them (run again to resume)

    def add(self, outcome):
        """Count one :func:`run_pair` outcome."""
        status, name = outcome["status"], outcome["pair"]
        if status == "failed":
            self.failed.append((name, outcome["error"]))
        else:
            {"done": self.done, "skipped": self.skipped, "busy": self.busy}[status].append(name)

    def line(self):
        busy, not_run = self.busy or [], self.not_run or []
        total = len(self.done) + len(self.skipped) + len(self.failed) + len(busy) + len(not_run)
        again = f" ({len(self.redone)} redone: done before with other parameters)" \
            if self.redone else ""
        text = (f"{total} pairs: {len(self.done)} processed{again}, {len(self.skipped)} already "
                f"done with these parameters, {len(self.failed)} failed")
        if busy:
            text += f", {len(busy)} being written by another process (run again later)"
        if not_run:
            text += f", {len(not_run)} not run (the cluster was lost: run again to resume)"
        return text + "".join(f"\n  {n}: {m}" for n, m in self.failed)


def done_with(folder, digest):
    """Whether the pair in ``folder`` was done with the parameters of ``digest``."""
    try:
        return json.loads((Path(folder) / SIDECAR).read_text()).get("params_sha256") == digest
    except (OSError, ValueError, AttributeError):
        return False


def plan_batch(pairs, out, digest, resume=True):
    """Split ``pairs`` into (to process, already done with ``digest``, done before with other
    parameters), with absolute paths; without ``resume`` every pair is to process."""
    seen = collections.Counter(p.name for p in pairs)
    shared = sorted(n for n, k in seen.items() if k > 1)
    if shared:  # left/a.png and left/a.jpg: one output folder for two pairs
        raise ConfigError(f"{len(shared)} output folder(s) would hold two pairs each, e.g. "
                          f"{shared[0]!r}: give the pairs distinct file names")
    todo, skipped, redone = [], [], []
    for spec in (p.resolved() for p in pairs):
        folder = Path(out) / spec.name
        if resume and (folder / SIDECAR).is_file():
            if done_with(folder, digest):
                skipped.append(spec)
                continue
            redone.append(spec.name)  # another guide, model or parameter: not "done"
        todo.append(spec)
    return todo, skipped, redone


def run_pair(pipeline, spec, folder, *, ply=False, outputs=OutputSpec(), log=True):
    """:func:`process_pair`, whatever it raises: the outcome as a small dict, ``status`` one of
    done, failed, busy (another process writes the folder), with ``started_utc``, ``seconds``
    and ``error``. ``log``: log a failed or busy pair here (a Dask worker leaves that to the
    client, whose log the user reads)."""
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds")
    t0 = time.perf_counter()
    status, text, known = "done", None, True
    try:
        process_pair(pipeline, spec, folder, ply=ply, outputs=outputs)
    except PairBusy as e:  # the service (or another batch) is on it: not ours to redo
        status, text = "busy", str(e)
    except Exception as e:  # a bad pair never stops a batch, whatever it raises
        known = isinstance(e, (ValueError, TypeError, OSError, HRStereoError))
        text = str(e) if known else f"{type(e).__name__}: {e}"
        status = "failed"
    outcome = {"pair": spec.name, "status": status, "seconds": time.perf_counter() - t0,
               "error": text, "started_utc": started}
    if log:
        log_outcome(outcome, traceback=status == "failed" and not known)
    return outcome


def log_outcome(outcome, traceback=False):
    """Log a failed or busy pair's outcome (one line; the traceback too with ``traceback``
    at DEBUG level, for an unexpected error)."""
    if outcome["status"] == "failed":
        _log.error("pair %s failed: %s", outcome["pair"], outcome["error"],
                   exc_info=traceback and _log.isEnabledFor(logging.DEBUG))
    elif outcome["status"] == "busy":
        _log.warning("pair %s skipped: %s", outcome["pair"], outcome["error"])


#: The outcome entries every manifest line has; an outcome's others are added to its line.
_OUTCOME_KEYS = ("pair", "status", "seconds", "worker", "model_sha256", "hrstereo", "error")


def manifest_record(outcome, model_sha256, redone=()):
    """The manifest line (:meth:`Manifest.record`) of a :func:`run_pair` outcome; what the
    outcome does not say (the model, the version) comes from this process."""
    extra = {k: v for k, v in outcome.items() if k not in _OUTCOME_KEYS}
    if outcome["pair"] in redone and outcome["status"] == "done":
        extra["redone"] = True
    return Manifest.record(outcome["pair"], outcome["status"], seconds=outcome.get("seconds"),
                           worker=outcome.get("worker"),
                           model_sha256=outcome.get("model_sha256", model_sha256),
                           version=outcome.get("hrstereo", __version__),
                           error=outcome.get("error"), **extra)


def record_outcomes(summary, manifest, outcomes, model_sha256, redone=()):
    """Count outcomes in ``summary`` and append their lines to ``manifest`` in one write. A
    manifest that cannot be written (a full disk) is logged: the pairs' own files say what
    was done, and the batch goes on."""
    for o in outcomes:
        summary.add(o)
    try:
        manifest.extend([manifest_record(o, model_sha256, redone) for o in outcomes])
    except OSError as e:
        _log.error("cannot append to %s: %s", manifest.path, e)


def serial_worker():
    """The manifest's ``worker`` of a pair processed in this process: host and pid."""
    return f"{socket.gethostname()}:{os.getpid()}"


@dataclass
class BatchStart:
    """What a batch knows once it is planned: the digest, the pairs to process, the summary
    and manifest (already holding the skipped pairs), the model's hash and the progress bar."""

    digest: str
    todo: list
    redone: list
    summary: BatchSummary
    manifest: Manifest
    model_sha256: str
    bar: object


def start_batch(params, pairs, out, *, ply, resume, progress, outputs):
    """Plan a batch of ``pairs`` into ``out`` with the pipeline parameters ``params``
    (:meth:`Pipeline.describe`): the skipped pairs are counted and recorded, and the bar
    (``progress(total)``, if given) is started past them."""
    ensure_writable_dir(out)
    digest = params_digest(params, outputs, ply)
    todo, skipped, redone = plan_batch(pairs, out, digest, resume)
    for spec in skipped:  # a writer killed after its result.json, before its lock went
        if (Path(out) / spec.name / LOCK).exists():
            with contextlib.suppress(PairBusy, OSError):
                clear_after_crash(Path(out) / spec.name)
    summary = BatchSummary([], [], [], [], redone, [])
    manifest = Manifest(out)
    sha = params["model"]["sha256"]
    record_outcomes(summary, manifest, [{"pair": s.name, "status": "skipped",
                                         "worker": serial_worker()} for s in skipped], sha)
    bar = progress(len(pairs)) if progress else None
    if bar is not None and skipped:
        bar.update(len(skipped))
    return BatchStart(digest, todo, redone, summary, manifest, sha, bar)


def run_batch(pipeline, pairs, out, *, ply=False, resume=True, progress=None,
              outputs=OutputSpec()):
    """Process ``pairs`` into ``out/<name>/`` in this process; a bad pair is logged and skipped.
    With ``resume``, a pair whose ``result.json`` records the same parameters
    (``params_sha256``) is skipped; one done with others is processed again and counted as
    redone. Each pair's end is appended to ``out/manifest.jsonl``.

    Parameters
    ----------
    progress : callable, optional
        ``progress(total)`` gives a bar with ``update(n)`` and ``close()`` (for example
        ``tqdm``); it advances as each pair ends.

    Returns
    -------
    BatchSummary
    """
    out = Path(out)
    b = start_batch(pipeline.describe(), pairs, out, ply=ply, resume=resume,
                    progress=progress, outputs=outputs)
    worker = serial_worker()
    try:
        for spec in b.todo:
            outcome = run_pair(pipeline, spec, out / spec.name, ply=ply, outputs=outputs)
            record_outcomes(b.summary, b.manifest, [{**outcome, "worker": worker}],
                            b.model_sha256, b.redone)
            if b.bar is not None:
                b.bar.update(1)
    finally:
        if b.bar is not None:
            b.bar.close()
    return b.summary
