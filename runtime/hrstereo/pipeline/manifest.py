"""A campaign's manifest: ``OUT/manifest.jsonl``, one JSON line per pair as each one ends.

Lines are appended, never rewritten, and each is flushed to disk before the next pair is
counted, so the manifest of a campaign cut off by a crash or a lost cluster still reads: every
pair that ended before the cut has its line. Runs append to the same file; a pair's latest
line is its state (:func:`latest`).
"""
from __future__ import annotations

import datetime
import json
import logging
import os
from pathlib import Path

_log = logging.getLogger(__name__)

MANIFEST = "manifest.jsonl"

#: What a line's ``status`` may be.
STATUSES = ("done", "skipped", "failed", "busy")


class Manifest:
    """Appends pair records to ``folder/manifest.jsonl``, one line each."""

    def __init__(self, folder):
        self.path = Path(folder) / MANIFEST

    @staticmethod
    def record(pair, status, *, seconds=None, worker=None, model_sha256=None, version=None,
               error=None, **more):
        """One line's dict. ``more``: further entries (``redone``, ``started_utc``, ...)."""
        if status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {status!r}")
        return {"time_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(
                    timespec="milliseconds"),
                "pair": pair, "status": status,
                "seconds": None if seconds is None else round(float(seconds), 3),
                "worker": worker, "model_sha256": model_sha256, "hrstereo": version,
                "error": error, **more}

    def append(self, pair, status, **entries):
        """Write one record (:meth:`record`) and fsync it; returns it."""
        record = self.record(pair, status, **entries)
        self.extend([record])
        return record

    def extend(self, records):
        """Write records in one go, with one fsync (a resumed campaign's skipped pairs)."""
        if not records:
            return
        text = "".join(json.dumps(r) + "\n" for r in records).encode()
        # O_APPEND: one write() lands whole at the end, even beside another writer
        fd = os.open(self.path, os.O_RDWR | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            size = os.fstat(fd).st_size
            if size and os.pread(fd, 1, size - 1) != b"\n":
                text = b"\n" + text  # a line cut off by a crash stays a line of its own
            os.write(fd, text)
            os.fsync(fd)
        finally:
            os.close(fd)


def read_manifest(path):
    """The records of a manifest, oldest first. A line cut off by a crash mid-write is left
    out, with a warning."""
    records = []
    with open(path, encoding="utf-8") as f:
        for no, line in enumerate(f, 1):
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                _log.warning("%s:%d: not a JSON line (cut off by a crash?); left out", path, no)
    return records


def latest(records):
    """``{pair: its last record}``: each pair's state after every run so far."""
    return {r["pair"]: r for r in records}
