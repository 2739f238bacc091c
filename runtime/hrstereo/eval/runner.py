"""Run every method on every case and score it: one row per (case, method, mask)."""
from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from .methods import Prediction
from .metrics import MASKS, METRIC_KEYS, disparity_metrics

_log = logging.getLogger(__name__)

#: Keys of a result row, in the order results.json and metrics.csv give them.
ROW_KEYS = ("scene", "method", "mask", "bad0.5", "bad1", "bad2", "bad4", "invalid", "avgErr",
            "rms", "stdErr", "A50", "A90", "A99", "time")


def _run(method, run, case):
    if method.needs_gt:
        return run(case.left, case.right, case.num_disparities, gt=case.gt)
    return run(case.left, case.right, case.num_disparities)


def run_method(method, run, case):
    """``(Prediction, seconds)`` of one method on one case; checks what the method returned.

    Raises
    ------
    ValueError
        If the method returns anything but an (H, W) float disparity of the case's size (alone
        or in a Prediction).
    """
    t0 = time.perf_counter()
    out = _run(method, run, case)
    seconds = time.perf_counter() - t0
    pred = out if isinstance(out, Prediction) else Prediction(out)
    for name in ("disparity", "confidence", "dense", "y", "sigma"):
        a = getattr(pred, name)
        if a is None and name != "disparity":
            continue
        if not isinstance(a, np.ndarray) or a.shape != case.gt.shape or a.dtype.kind != "f":
            raise ValueError(f"method {method.name} returned a {name} of {type(a).__name__} "
                             f"{getattr(a, 'shape', '')} {getattr(a, 'dtype', '')} for "
                             f"{case.name}; expected an {case.gt.shape} float array")
    return dataclasses.replace(pred, disparity=pred.disparity.astype(np.float32, copy=False)), \
        seconds


def score(case, method_name, disparity, seconds):
    """The rows (one per mask) of one disparity map; predictions clipped to the case's range as
    the Middlebury SDK clips to ``ndisp``."""
    rows = []
    for which in MASKS:
        m = disparity_metrics(disparity, case.gt, case.mask, which,
                              max_disparity=case.num_disparities)
        row = {"scene": case.name, "method": method_name, "mask": which}
        row.update({k: m[k] for k in METRIC_KEYS})
        row["time"] = seconds
        row["n"] = m["n"]
        rows.append(row)
    return rows


def evaluate(source, methods, *, progress=None, warmup=True, on_case=None, on_error=None):
    """Score ``methods`` on every case of ``source``.

    Parameters
    ----------
    source : CaseSource, or an iterable of Case with ``len``
    methods : dict of name to (Method, run)
        As :func:`hrstereo.eval.methods.build` returns.
    progress : callable, optional
        Wraps the iteration over cases (e.g. ``tqdm``).
    warmup : bool
        Run each method once on the first case before timing it, so one-time costs (model
        session start, first allocations) stay out of the time column.
    on_case : callable, optional
        ``on_case(case, {name: Prediction}, rows)`` after each case, with that case's rows
        (figures are drawn from it, so the disparities of earlier cases need not be kept).
    on_error : callable, optional
        ``on_error(name, message)`` for a case that cannot be loaded or scored (the message names
        the case); the case is left out and the others go on. Without it the error is raised.

    Returns
    -------
    list of dict
        Keys :data:`ROW_KEYS` plus ``n`` (evaluated pixels).
    """
    rows = []
    if hasattr(source, "names") and hasattr(source, "load"):
        items = [(n, lambda n=n: source.load(n)) for n in source.names]
    else:
        items = [(getattr(c, "name", str(i)), lambda c=c: c) for i, c in enumerate(source)]
    warm = warmup
    for name, load in (progress(items) if progress is not None else items):
        try:
            case = load()
            out, mine = {}, []
            for mname, (method, run) in methods.items():
                if warm:
                    run_method(method, run, case)
                pred, seconds = run_method(method, run, case)
                out[mname] = pred
                mine.extend(score(case, mname, pred.disparity, seconds))
                _log.debug("%s %s: %.2f s", case.name, mname, seconds)
        except Exception as e:  # one bad case is reported; the others are still scored
            if on_error is None:
                raise
            text = str(e) if name in str(e) else f"case {name}: {e}"
            on_error(name, f"{text} ({type(e).__name__})")
            continue
        warm = False
        rows.extend(mine)
        if on_case is not None:
            on_case(case, out, mine)
    return rows
