"""The report folder: results.json, Table I (Markdown and CSV), the figure grid, index.html."""
from __future__ import annotations

import json
import math
import platform
from pathlib import Path

import cv2
import numpy as np

from .. import __version__
from ..io import atomic_write
from .html import index_html
from .metrics import MASKS
from .runner import ROW_KEYS
from .tables import counts_markdown, paper_counts, table1_markdown, write_csv, write_table1_csv

__all__ = ["FILES", "software", "write_report"]

#: Files of a report folder, by role.
FILES = {"results": "results.json", "markdown": "table1.md", "metrics_csv": "metrics.csv",
         "table1_all": "table1_all.csv", "table1_nonocc": "table1_nonocc.csv",
         "grid": "figures/grid.png", "bad_chart": "figures/bad_vs_threshold.png",
         "error_histogram": "figures/error_histogram.png",
         "html": "index.html"}


def software():
    return {"hrstereo": __version__, "python": platform.python_version(),
            "numpy": np.__version__, "opencv": cv2.__version__}


def _json_number(v):
    return None if isinstance(v, float) and math.isnan(v) else v


def write_report(out, rows, *, methods, meta, grid_written=True, realworld=()):
    """Write every report file into ``out`` (created); returns the paths written.

    Parameters
    ----------
    rows : list of dict
        From :func:`hrstereo.eval.runner.evaluate`.
    methods : dict of name to Method
    meta : dict
        ``data``, ``model`` ({path, sha256}) and anything else for results.json's top level.
    grid_written : bool
        Whether ``figures/grid.png`` exists (the page links it).
    realworld : list of dict
        Real-world summaries.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dense = [n for n, m in methods.items() if m.dense]
    checks = [n for n, m in methods.items() if m.needs_gt]
    counts = {mask: paper_counts(rows, mask, dense, exclude=checks) for mask in MASKS} \
        if rows else {}
    meta = {"software": software(), **meta}
    results = {**meta,
               "methods": {n: {"description": m.description, "dense": m.dense}
                           for n, m in methods.items()},
               "results": [{k: _json_number(r[k]) for k in ROW_KEYS} for r in rows],
               "counts": counts, "realworld": list(realworld)}
    with atomic_write(out / FILES["results"], "w") as f:
        json.dump(results, f, indent=1)
    written = [out / FILES["results"]]
    if rows:
        md = [f"# hrstereo eval: {meta.get('data')}", "",
              f"hrstereo {meta['software']['hrstereo']}, model sha256 "
              f"`{meta.get('model', {}).get('sha256')}`. bad1.0 and invalid in % of the evaluated "
              "pixels, avgErr and stdErr in px over the predicted ones, time in s. Bold: lowest "
              "of the case; a bracketed invalid belongs to a dense method and is not compared.", ""]
        for mask in MASKS:
            md += [f"## Table I, mask `{mask}`", "", table1_markdown(rows, mask, dense), "",
                   counts_markdown(counts[mask]), ""]
        for r in realworld:
            md += [f"## Real world: {r['name']}", "",
                   f"SGBM {r['valid_pct']['sgbm']:.1f}% valid ({r['time']['sgbm']:.2f} s), "
                   f"SGBMP {r['valid_pct']['sgbmp']:.1f}% valid ({r['time']['sgbmp']:.2f} s, "
                   "whole pipeline).", ""]
        with atomic_write(out / FILES["markdown"], "w") as f:
            f.write("\n".join(md))
        write_csv(out / FILES["metrics_csv"], rows, ROW_KEYS)
        write_table1_csv(out / FILES["table1_all"], rows, "all")
        write_table1_csv(out / FILES["table1_nonocc"], rows, "nonocc")
        written += [out / FILES[k] for k in ("markdown", "metrics_csv", "table1_all",
                                             "table1_nonocc")]
    page = index_html(rows, methods={n: m.description for n, m in methods.items()}, dense=dense,
                      counts=counts, meta=meta, grid=FILES["grid"] if grid_written else None,
                      realworld=realworld)
    with atomic_write(out / FILES["html"], "w") as f:
        f.write(page)
    written.append(out / FILES["html"])
    return written
