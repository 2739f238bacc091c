"""A campaign's manifest: ``OUT/manifest.jsonl``, one JSON line per pair as each one ends.

Lines are appended, never rewritten, and each is flushed to disk before the next pair is
counted, so the manifest of a campaign cut off by a crash or a lost cluster still reads: every
pair that ended before the cut has its line. Runs append to the same file; a pair's latest
line is its state (:func:`latest`).
"""
from __future__ import annotations

import datetime
import json
import os
from pathlib import Path

MANIFEST = "manifest.jsonl"

#: What a line's ``status`` may be.
STATUSES = ("done", "skipped", "failed", "busy")


class Manifest:
    """Appends pair records to ``folder/manifest.jsonl``; one line per :meth:`append`."""

    def __init__(self, folder):
        self.path = Path(folder) / MANIFEST

    def append(self, pair, status, *, seconds=None, worker=None, model_sha256=None,
               version=None, error=None, **more):
        """Write one line and fsync it. ``more``: further entries (``redone``, ...)."""
        if status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {status!r}")
        record = {"time_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(
                      timespec="milliseconds"),
                  "pair": pair, "status": status,
                  "seconds": None if seconds is None else round(float(seconds), 3),
                  "worker": worker, "model_sha256": model_sha256, "hrstereo": version,
                  "error": error, **more}
        line = (json.dumps(record) + "\n").encode()
        # O_APPEND: one write() of a line lands whole at the end, even beside another writer
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)
        return record


def read_manifest(path):
    """The records of a manifest, oldest first; a last line cut off mid-write is left out."""
    records = []
    with open(path, encoding="utf-8") as f:
        for no, line in enumerate(f, 1):
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                if line.endswith("\n"):  # a torn line can only be the last one
                    raise ValueError(f"{path}:{no}: not a JSON line") from None
    return records


def latest(records):
    """``{pair: its last record}``: each pair's state after every run so far."""
    return {r["pair"]: r for r in records}
