"""The paper's Table I (bad1.0, invalid, avgErr, stdErr, time) per case and method, its counts,
and the CSV files; from the rows :func:`hrstereo.eval.runner.evaluate` returns."""
from __future__ import annotations

import csv
import math

from ..io import atomic_write
from .runner import ROW_KEYS

__all__ = ["AVERAGE", "TABLE1", "averages", "paper_counts", "table1", "table1_markdown",
           "write_csv"]

#: Table I's columns: (header, row key, format).
TABLE1 = (("bad1.0", "bad1", "{:.2f}"), ("invalid", "invalid", "{:.2f}"),
          ("avgErr", "avgErr", "{:.2f}"), ("stdErr", "stdErr", "{:.2f}"),
          ("time(s)", "time", "{:.2f}"))
#: Scene name of the per-method mean over the cases.
AVERAGE = "average"
#: Metrics whose lowest value the paper's counts look for.
_COUNTED = ("invalid", "stdErr", "avgErr")


def _by(rows, mask):
    return {(r["scene"], r["method"]): r for r in rows if r["mask"] == mask}


def _order(rows, key):
    seen = []
    for r in rows:
        if r[key] not in seen:
            seen.append(r[key])
    return seen


def averages(rows, mask):
    """Per-method mean of every metric over the cases (NaN where a case has none)."""
    out = []
    for m in _order(rows, "method"):
        mine = [r for r in rows if r["mask"] == mask and r["method"] == m]
        avg = {"scene": AVERAGE, "method": m, "mask": mask}
        for k in ROW_KEYS[3:]:
            vals = [r[k] for r in mine if not math.isnan(r[k])]
            avg[k] = sum(vals) / len(vals) if vals else float("nan")
        out.append(avg)
    return out


def _lowest(by, scene, methods, key):
    vals = [by[(scene, m)][key] for m in methods if not math.isnan(by[(scene, m)][key])]
    return min(vals) if vals else float("nan")


def paper_counts(rows, mask, dense=(), target="sgbmp", exclude=()):
    """The paper's two counts for ``target`` against its rivals, per case.

    Rivals are the methods other than ``target``'s own variants (names starting with
    ``target``) and those in ``exclude`` (the ground-truth checks). ``invalid`` is compared
    among the methods that invalidate, as the paper brackets PSMNU's; ``stdErr`` and
    ``avgErr`` among all. A tie counts as lowest.

    Returns
    -------
    dict or None
        ``cases``; ``lowest_invalid_and_stdErr`` (the paper: 12 of 15) with the scene names in
        ``scenes``; ``also_lowest_avgErr`` (the paper: 10) in ``scenes_avgErr``. None when
        ``target`` or every rival is missing.
    """
    rows = [r for r in rows if r["mask"] == mask]
    methods = _order(rows, "method")
    rivals = [m for m in methods if not m.startswith(target) and m not in exclude]
    if target not in methods or not rivals:
        return None
    by = _by(rows, mask)
    scenes = [s for s in _order(rows, "scene") if s != AVERAGE]
    both, also = [], []
    for s in scenes:
        me = by[(s, target)]
        inval = [m for m in rivals if m not in dense]
        ok_inv = not inval or me["invalid"] <= _lowest(by, s, inval, "invalid")
        ok_std = me["stdErr"] <= _lowest(by, s, rivals, "stdErr")
        if ok_inv and ok_std:
            both.append(s)
            if me["avgErr"] <= _lowest(by, s, rivals, "avgErr"):
                also.append(s)
    return {"target": target, "rivals": rivals, "mask": mask, "cases": len(scenes),
            "lowest_invalid_and_stdErr": len(both), "scenes": both,
            "also_lowest_avgErr": len(also), "scenes_avgErr": also}


def table1(rows, mask, dense=()):
    """Table I as ``(header, body)``: a row per case and method, then the averages.

    Each cell is ``(text, best)``: ``best`` marks the lowest value of its case (bold in the
    paper); a dense method's ``invalid`` is bracketed and not compared, as the paper's PSMNU.
    """
    header = ["case", "method"] + [h for h, _, _ in TABLE1]
    by = _by(rows + averages(rows, mask), mask)
    methods = _order(rows, "method")
    body = []
    for s in _order(rows, "scene") + [AVERAGE]:
        for m in methods:
            r = by[(s, m)]
            cells = [(s, False), (m, False)]
            for _, key, fmt in TABLE1:
                pool = [x for x in methods if not (key == "invalid" and x in dense)]
                text = "-" if math.isnan(r[key]) else fmt.format(r[key])
                if key == "invalid" and m in dense:
                    cells.append((f"({text})", False))
                    continue
                best = key in _COUNTED + ("bad1",) and not math.isnan(r[key]) and \
                    r[key] <= _lowest(by, s, pool, key)
                cells.append((text, best))
            body.append(cells)
    return header, body


def table1_markdown(rows, mask, dense=()):
    """Table I for ``mask`` as Markdown, lowest values in bold."""
    header, body = table1(rows, mask, dense)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * 2 + "---:|" * (len(header) - 2)]
    for cells in body:
        lines.append("| " + " | ".join(f"**{t}**" if b else t for t, b in cells) + " |")
    return "\n".join(lines)


def counts_markdown(counts):
    """The paper's counts as one Markdown paragraph."""
    if counts is None:
        return "(The paper's counts need `sgbmp` and at least one other method.)"
    c = counts
    return (f"SGBMP (`{c['target']}`) against {', '.join(c['rivals'])}, mask `{c['mask']}`: "
            f"lowest `invalid` and lowest `stdErr` on **{c['lowest_invalid_and_stdErr']} of "
            f"{c['cases']}** cases (the paper: 12 of 15)"
            + (f" ({', '.join(c['scenes'])})" if c["scenes"] else "")
            + f"; of those, also the lowest `avgErr` on **{c['also_lowest_avgErr']}** "
            "(the paper: 10)" + (f" ({', '.join(c['scenes_avgErr'])})" if c["scenes_avgErr"]
                                 else "") + ".")


def write_csv(path, rows, keys):
    """Rows as CSV with the columns ``keys``; floats with 4 decimals (written atomically)."""
    with atomic_write(path, "w") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(keys)
        for r in rows:
            w.writerow([f"{r[k]:.4f}" if isinstance(r[k], float) else r[k] for k in keys])


def write_table1_csv(path, rows, mask):
    """Table I for ``mask`` as CSV (cases and the averages), every method."""
    keys = ["scene", "method"] + [k for _, k, _ in TABLE1]
    ordered = [r for r in rows if r["mask"] == mask] + averages(rows, mask)
    write_csv(path, ordered, keys)
