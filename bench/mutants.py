"""Mutation check: small plausible bugs put into a scratch copy of the repository, one at a time,
each against the tests that should catch it. A mutant the tests let through (``survived``) marks
a behaviour that no test pins down. Not part of the test suite.

The scratch copy is a git worktree of HEAD at ``/tmp/hrstereo-mutants/main`` (removed at the end;
``/tmp/hrstereo-mutants/shared`` links to ``../shared`` beside this checkout, so the tests that use
the real data find it there as they do here). The kernels built here (``runtime/hrstereo/*.so``)
are copied into it, then it builds its own once, so the .so match its sources; a mutant of a
kernel source (a ``.pyx`` or a header, which ``setup.py`` lists as a dependency) is rebuilt,
and rebuilt again after it is undone. Tests run with the worktree's
``runtime``, ``export`` and ``tests`` first on PYTHONPATH, in the worktree, at nice 19; the script
checks once that they import the worktree's code, not this checkout's (the editable install).

Each mutant: ``killed`` (its tests failed), ``survived`` (they passed), ``error`` (the build failed
or the tests timed out or collected nothing). Before the first mutant every selected mutant's tests
run once unmutated: they must pass, or the check stops.

    python bench/mutants.py                       # every mutant: about 20 minutes on 2 cores
    python bench/mutants.py --full-on-survive     # and the whole suite per survivor (longer)
    python bench/mutants.py --only lr-and-or-swapped,metrics-clip-before-pred
    python bench/mutants.py --list                # ids, targets and tests; checks the snippets

Writes ``bench/results/mutants.json`` (with ``--only``, the entries of those ids are replaced in
the existing file and the rest kept; each entry names its commit).
"""
from __future__ import annotations

import argparse
import difflib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from _record import commit, machine, write_json

ROOT = Path(__file__).resolve().parent.parent
PYTHON = ROOT / ".venv" / "bin" / "python"
BASE = Path("/tmp/hrstereo-mutants")
WORKTREE = BASE / "main"
LOGS = Path("/tmp/hrstereo-mutants-logs")
RESULT = ROOT / "bench" / "results" / "mutants.json"
TEST_TIMEOUT = 900
BUILD_TIMEOUT = 900
FULL_SUITE_TIMEOUT = 1800

SGBMP_PY = "runtime/hrstereo/sgbmp.py"
SGBMP_PYX = "cython_ext/_sgbmp.pyx"
SGBMP_LOOPS = "cython_ext/_sgbmp_loops.h"
FILTERS_PYX = "cython_ext/_filters.pyx"
CONFIDENCE_PYX = "cython_ext/_confidence.pyx"
PIPELINE_PY = "runtime/hrstereo/pipeline/pipeline.py"
RAW_STORE_PY = "runtime/hrstereo/service/raw_store.py"
METRICS_PY = "runtime/hrstereo/eval/metrics.py"
MATCHER_TESTS = ["tests/test_sgbmp.py", "tests/test_sgbmp_kernels.py"]


def M(id, area, what, file, edits, tests, k=None):
    """One mutant: ``edits`` is (old, new) or a list of them, applied in order; each ``old`` must
    occur exactly once in the file as it is at that point."""
    if isinstance(edits, tuple):
        edits = [edits]
    return {"id": id, "area": area, "what": what, "file": file, "edits": edits,
            "tests": tests, "k": k}


#: RawStore.save's two steps, as the source has them (the write-order mutant swaps them)
_RAW_WRITE = """        try:
            nbytes, calib = self._write_files(folder, bufs)
        except OSError:
            # not acknowledged: leave no partial pair behind (a full disk gets its space back)
            shutil.rmtree(folder, ignore_errors=True)
            raise
"""
_RAW_META = """        meta = {"name": name, "trigger": _event_meta(event), "left": _frame_meta(left),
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
"""

MUTANTS = [
    # --- the ten asked for -----------------------------------------------------------------
    M("p1-p2-swapped", "matcher", "P1 and P2 swapped where SGBMP calls the aggregation kernel",
      SGBMP_PY,
      ("_sgbmp.aggregate(C, S, lo, hi, off, int(self.P1), int(self.P2), int(self.paths),",
       "_sgbmp.aggregate(C, S, lo, hi, off, int(self.P2), int(self.P1), int(self.paths),"),
      MATCHER_TESTS),
    M("lr-tolerance-off-by-one", "matcher: left-right check",
      "disp12_max_diff compared with >= instead of > (tolerance one less)", SGBMP_PYX,
      [("(d2[x0] - d0 > disp12_max_diff or d0 - d2[x0] > disp12_max_diff)",
        "(d2[x0] - d0 >= disp12_max_diff or d0 - d2[x0] >= disp12_max_diff)"),
       ("(d2[x1] - d1 > disp12_max_diff or d1 - d2[x1] > disp12_max_diff)",
        "(d2[x1] - d1 >= disp12_max_diff or d1 - d2[x1] >= disp12_max_diff)")],
      MATCHER_TESTS),
    M("prefilter-borders-dropped", "matcher: pre-filter",
      "the pre-filter's first and last columns no longer set to ftzero (_sgbmp.prefilter)",
      SGBMP_PYX,
      ("                feat[y, k, 0] = <uint8_t>ftzero\n"
       "                feat[y, k, W - 1] = <uint8_t>ftzero\n",
       "                pass\n"),
      MATCHER_TESTS),
    M("lr-and-or-swapped", "matcher: left-right check",
      "the two right-pixel conditions joined by OR: a pixel is dropped when either neighbour "
      "disagrees (was: only when both do)", SGBMP_PYX,
      ("disp12_max_diff)\n                        and 0 <= x1 < W",
       "disp12_max_diff)\n                        or 0 <= x1 < W"),
      MATCHER_TESTS),
    M("uint16-own-max", "matcher: 16-bit input",
      "each 16-bit view scaled by its own maximum instead of the pair's common one (as_8bit)",
      SGBMP_PY,
      ("        left, right = scale_to_8bit(left, top), scale_to_8bit(right, top)\n",
       "        left, right = scale_to_8bit(left, left.max()), scale_to_8bit(right, right.max())\n"),
      MATCHER_TESTS + ["tests/pipeline/test_confidence.py", "tests/guidance/test_coarse.py"]),
    M("pipeline-unfiltered-y", "pipeline: wiring",
      "Pipeline.process drops the guided filter's y: the ranges (and SGBMP) get the unfiltered y",
      PIPELINE_PY,
      ('y, occ = guided_filter(y, occ, self.params["guided_filter"]); lap("guided_filter")',
       '_, occ = guided_filter(y, occ, self.params["guided_filter"]); lap("guided_filter")'),
      ["tests/pipeline/test_pipeline.py"]),
    M("pipeline-occlusion-not-to-ppsr", "pipeline: wiring",
      "PPSR gets an all-False mask instead of the filtered occlusion proposal", PIPELINE_PY,
      ('sigma = ppsr_sigma(sigma, occ, self.params["ppsr"])',
       'sigma = ppsr_sigma(sigma, np.zeros_like(occ), self.params["ppsr"])'),
      ["tests/pipeline/test_pipeline.py"]),
    M("rawstore-meta-first", "raw store: write order",
      "meta.json written before the images and the calibration", RAW_STORE_PY,
      (_RAW_WRITE + _RAW_META, _RAW_META + _RAW_WRITE),  # the two blocks swapped
      ["tests/service/test_raw_store.py"]),
    M("metrics-clip-before-pred", "metrics",
      "predictions clipped to [0, max_disparity] before testing which are finite (inf counts "
      "as a prediction of max_disparity)", METRICS_PY,
      ("    pred = np.isfinite(d)\n    if max_disparity is not None:\n"
       "        d = np.clip(d, 0.0, float(max_disparity))\n",
       "    if max_disparity is not None:\n        d = np.clip(d, 0.0, float(max_disparity))\n"
       "    pred = np.isfinite(d)\n"),
      ["tests/eval/test_metrics.py"]),
    M("aggregate-holds-gil", "matcher: threads",
      "the aggregation kernel (half of a call) runs serially holding the GIL: both "
      "'with nogil, parallel' blocks become 'if True:' and their prange a range", SGBMP_PYX,
      [("    with nogil, parallel(num_threads=_num_threads):\n"
        "        tmp = <path_t*>malloc((max_w + 2 * HS_CHUNK) * sizeof(path_t))\n"
        "        # neighbour bands",
        "    if True:\n"
        "        tmp = <path_t*>malloc((max_w + 2 * HS_CHUNK) * sizeof(path_t))\n"
        "        # neighbour bands"),
       ("        for y in prange(H, schedule='dynamic'):\n            rb = off[y * W]\n",
        "        for y in range(H):\n            rb = off[y * W]\n"),
       ("        with nogil, parallel(num_threads=_num_threads):\n"
        "            tmp = <path_t*>malloc((max_w + 2 * HS_CHUNK) * sizeof(path_t))\n"
        "            for task in prange(2, schedule='dynamic', chunksize=1):\n",
        "        if True:\n"
        "            tmp = <path_t*>malloc((max_w + 2 * HS_CHUNK) * sizeof(path_t))\n"
        "            for task in range(2):\n")],
      MATCHER_TESTS),
    # --- the matcher -----------------------------------------------------------------------
    M("aggregate-4path-diagonal", "matcher: aggregation paths",
      "with paths=4 the vertical sweeps take the diagonals too (three directions whatever "
      "paths is)", SGBMP_PYX,
      ("cdef int ndir = 3 if paths == 8 else 1", "cdef int ndir = 3"),
      MATCHER_TESTS),
    M("subpixel-sign", "matcher: sub-pixel fit",
      "the parabola's offset has the wrong sign ((p - m) instead of (m - p))", SGBMP_LOOPS,
      ("(int)(((m - p) * 16 + den) / (den * 2))", "(int)(((p - m) * 16 + den) / (den * 2))"),
      MATCHER_TESTS),
    M("subpixel-none-kept", "matcher: sub-pixel fit",
      "the row's sub-pixel pass ignores 'no winner': pixels without a band, or failing the "
      "uniqueness test, get a disparity instead of the invalid value", SGBMP_LOOPS,
      ("disp[x] = (int16_t)(won[x] == none ? invalid : d);", "disp[x] = (int16_t)d;"),
      MATCHER_TESTS),
    M("subpixel-none-as-negative", "matcher: sub-pixel fit",
      "the row's sub-pixel pass takes any negative winner for 'no winner' (disparities taken "
      "to be >= 0): with min_disparity < 0 the pixels that win below zero become invalid",
      SGBMP_LOOPS,
      ("disp[x] = (int16_t)(won[x] == none ? invalid : d);",
       "disp[x] = (int16_t)(won[x] < 0 ? invalid : d);"),
      MATCHER_TESTS),
    M("lr-check-rounds-towards-zero", "matcher: left-right check",
      "the left-right check rounds a sub-pixel disparity to whole ones by C division, towards "
      "zero, not down and up: below zero it reads the wrong right pixels",
      SGBMP_PYX,
      ("d0 = d >> DISP_SHIFT_\n                d1 = (d + DISP_SCALE - 1) >> DISP_SHIFT_",
       "d0 = d / DISP_SCALE\n                d1 = (d + DISP_SCALE - 1) / DISP_SCALE"),
      MATCHER_TESTS),
    M("horizontal-store-past-row", "matcher: aggregation",
      "the horizontal pass stores each band's sums in whole chunks even at its row's end, past "
      "the row (into the next row's entries, which another thread may be storing, or past S)",
      "cython_ext/_sgbmp_path.h",
      ("    if (HS_ROUND(n) <= room) {", "    if (1) {"),
      # the aggregation's own tests first: their S has room after it, which they check; a
      # matcher's S has none, and the stores past it corrupt the heap (an abort, not a failure)
      ["tests/test_sgbmp_kernels.py"], k="aggregate"),
    M("path-step-unmasked-one-past", "matcher: aggregation",
      "the path step takes a chunk for one inside q's band, and skips its lane masks, when its "
      "last lane's right neighbour is q's first entry past the band",
      "cython_ext/_sgbmp_path.h",
      ("shift + c + HS_CHUNK + 1 <= n_q", "shift + c + HS_CHUNK <= n_q"),
      MATCHER_TESTS),
    M("path-step-unmasked-left-edge", "matcher: aggregation",
      "the path step skips its lane masks for a chunk whose first lane's left neighbour lies "
      "one entry before q's band",
      "cython_ext/_sgbmp_path.h",
      ("if (shift + c >= 1 && ", "if (shift + c >= 0 && "),
      MATCHER_TESTS),
    M("path-step-unmasked-past-p", "matcher: aggregation",
      "the path step skips its lane masks for a chunk whose last lane lies one past p's band "
      "(its minimum then counts an entry outside the band)",
      "cython_ext/_sgbmp_path.h",
      ("&& c + HS_CHUNK <= n_p) {", "&& c + HS_CHUNK <= n_p + 1) {"),
      MATCHER_TESTS),
    M("uniqueness-not-strict", "matcher: selection",
      "the uniqueness test drops a pixel whose runner-up lies exactly at the ratio (<= for <)",
      SGBMP_PYX,
      ("if i < 65536 and i * (100 - uniqueness_ratio) < minS * 100:",
       "if i < 65536 and i * (100 - uniqueness_ratio) <= minS * 100:"),
      MATCHER_TESTS),
    M("uniqueness-none-counts", "matcher: selection",
      "the uniqueness test reads the 'no cost far from the winner' stand-in (65536) as a cost",
      SGBMP_PYX,
      ("if i < 65536 and i * (100 - uniqueness_ratio) < minS * 100:",
       "if i * (100 - uniqueness_ratio) < minS * 100:"),
      MATCHER_TESTS),
    M("argmin-chunk-skips-its-first", "matcher: selection",
      "the winner's search, having found the chunk that holds the least, starts one entry "
      "into it",
      SGBMP_LOOPS,
      ("    for (int i = c; i < n; i++) if (a[i] == m) return i;",
       "    for (int i = c + 1; i < n; i++) if (a[i] == m) return i;"),
      MATCHER_TESTS),
    M("apart-counts-right-neighbour", "matcher: selection",
      "the least cost 'more than one disparity from the winner' counts the winner's right "
      "neighbour (uniqueness test and the evidence's runner-up)",
      SGBMP_LOOPS,
      ("    for (int i = best + 2; i < n; i++) m = a[i] < m ? a[i] : m;",
       "    for (int i = best + 1; i < n; i++) m = a[i] < m ? a[i] : m;"),
      MATCHER_TESTS),
    M("block-store-row-short", "matcher: block cost",
      "the row-wide scaled store of the block costs stops one entry short of the row's end",
      SGBMP_PYX,
      ("<int>(off[(y + 1) * W] - rb)))", "<int>(off[(y + 1) * W] - rb - 1)))"),
      MATCHER_TESTS),
    M("prior-ratio-sign", "matcher: prior weight",
      "the prior's geometric step grows away from y (exp(+lambda_d/sigma)): it pulls to the band "
      "edges", SGBMP_LOOPS,
      ("ratio[x] = hs_exp_neg(-lambda_d / sp);", "ratio[x] = 1.0 / hs_exp_neg(-lambda_d / sp);"),
      MATCHER_TESTS),
    M("prior-weight-squared", "matcher: prior weight",
      "the prior's discount is lambda_s * exp(...)^2, not lambda_s * exp(...): its pull halves "
      "its reach, which only the numpy reference of the weighted winners pins", SGBMP_LOOPS,
      [("(1.0 - lambda_s * e)); \\", "(1.0 - lambda_s * e * e)); \\"),
       ("(1.0 - lambda_s * e2)); \\", "(1.0 - lambda_s * e2 * e2)); \\")],
      MATCHER_TESTS),
    M("uniqueness-neighbours", "matcher: uniqueness",
      "the least cost 'more than one disparity from the winner' counts the winner's left "
      "neighbour (uniqueness test and the evidence's runner-up)",
      SGBMP_LOOPS,
      ("    for (int i = 0; i < best - 1; i++) m = a[i] < m ? a[i] : m;",
       "    for (int i = 0; i < best; i++) m = a[i] < m ? a[i] : m;"),
      MATCHER_TESTS),
    M("band-hi-off-by-one", "PPSR: lambda_b band",
      "the band's exclusive end is ceil(y + lambda_b*sigma), not +1: y + 3 sigma is not searched",
      SGBMP_LOOPS,
      ("b = (int)ceil(yv + sv) + 1;", "b = (int)ceil(yv + sv);"),
      MATCHER_TESTS + ["tests/pipeline/test_pipeline.py"]),
    # --- the pipeline stages ---------------------------------------------------------------
    M("upsample-sigma-unscaled", "pipeline: up-sampling",
      "resize_scaled multiplies only y by the scale; sigma stays in coarse px",
      "runtime/hrstereo/guidance/base.py",
      ("        a *= np.float32(scale)\n        out.append(a)\n",
       "        if not out:  # y is a position; sigma a spread\n"
       "            a *= np.float32(scale)\n        out.append(a)\n"),
      ["tests/pipeline/test_guidance.py", "tests/pipeline/test_pipeline.py",
       "tests/guidance/test_fused.py", "tests/guidance/test_coarse.py"]),
    M("ppsr-occlusion-floor-as-cap", "pipeline: PPSR",
      "inside the occlusion proposal sigma is capped at occlusion_sigma (np.minimum) instead of "
      "raised to it", "runtime/hrstereo/pipeline/ppsr.py",
      ("np.maximum(out, np.float32(params.occlusion_sigma), out=out, where=occlusion)",
       "np.minimum(out, np.float32(params.occlusion_sigma), out=out, where=occlusion)"),
      ["tests/pipeline/test_pipeline.py"]),
    M("guided-filter-no-vertical", "pipeline: guided filter",
      "only the horizontal pass of Algorithm 1 runs (the filter has no radius/eps to mutate)",
      "runtime/hrstereo/pipeline/guided_filter.py",
      ("        _filters.guided_filter_rows(y, m)\n"
       "        _filters.guided_filter_cols(y, m, _COLUMN_BLOCK)\n",
       "        _filters.guided_filter_rows(y, m)\n"),
      ["tests/pipeline/test_guided_filter.py", "tests/pipeline/test_pipeline.py"]),
    M("occlusion-projection-direction", "pipeline: occlusion proposal",
      "pixels projected to x + y(x) (the right view's convention) instead of x - y(x)",
      FILTERS_PYX,
      ("t = k - y[j, k]", "t = k + y[j, k]"),
      ["tests/pipeline/test_occlusion.py", "tests/pipeline/test_pipeline.py"]),
    M("confidence-threshold-strict", "pipeline: confidence threshold",
      "a pixel whose confidence equals min_confidence is dropped (> instead of >=)",
      "runtime/hrstereo/pipeline/confidence.py",
      ("out[~(conf >= min_confidence)] = np.nan", "out[~(conf > min_confidence)] = np.nan"),
      ["tests/pipeline/test_confidence.py"]),
    # --- the guides ------------------------------------------------------------------------
    M("coarse-fill-foreground", "guide: coarse",
      "invalid coarse pixels filled from the higher (foreground) neighbour instead of the lower",
      "runtime/hrstereo/guidance/coarse.py",
      ("fill = np.fmin(dl, dr)", "fill = np.fmax(dl, dr)"),
      ["tests/guidance/test_coarse.py"]),
    M("coarse-lr-none-trusted", "guide: coarse",
      "a pixel whose right view has no winner gets lr feature 0 (as a perfect agreement) "
      "instead of 8", "runtime/hrstereo/guidance/coarse.py",
      ("lr[lr < 0] = 8.0", "lr[lr < 0] = 0.0"),
      ["tests/guidance/test_coarse.py"]),
    M("fused-prefers-less-confident", "guide: fused",
      "on disagreement the source with the higher sigma is taken (a1 >= a2)",
      "runtime/hrstereo/guidance/fused.py",
      ("pick1 = ok1 & (~ok2 | (~agree & (a1 <= a2)))",
       "pick1 = ok1 & (~ok2 | (~agree & (a1 >= a2)))"),
      ["tests/guidance/test_fused.py"]),
    M("fused-resample-scale-inverted", "guide: fused",
      "a resampled guide's scale multiplied by new/old width instead of old/new",
      "runtime/hrstereo/guidance/fused.py",
      ("low.scale * low.y.shape[1] / w", "low.scale * w / low.y.shape[1]"),
      ["tests/guidance/test_fused.py"]),
    # --- metrics, depth, files -------------------------------------------------------------
    M("metrics-bad-inclusive", "metrics",
      "badT counts |err| >= T instead of > T (bad2 includes errors of exactly 2 px)", METRICS_PY,
      ("int(np.count_nonzero(err > t))", "int(np.count_nonzero(err >= t))"),
      ["tests/eval/test_metrics.py"]),
    M("metrics-avgerr-all-evaluated", "metrics",
      "avgErr divided by every evaluated pixel (the pre-2014 SDK) instead of the predicted ones",
      METRICS_PY,
      ("avgErr=float(err.mean())", "avgErr=float(err.sum() / n)"),
      ["tests/eval/test_metrics.py"]),
    M("depth-doffs-sign", "depth", "Z = f*B / (d - doffs) instead of (d + doffs)",
      "runtime/hrstereo/io/calib.py",
      ("d = np.asarray(disparity, dtype=np.float64) + self.doffs",
       "d = np.asarray(disparity, dtype=np.float64) - self.doffs"),
      ["tests/io/test_calib.py", "tests/pipeline/test_calibration.py",
       "tests/pipeline/test_outputs.py"]),
    M("depth-png-no-overflow-guard", "depth: 16-bit mm PNG",
      "depths above 65.535 m no longer stored as 0 (they wrap in the uint16 cast)",
      "runtime/hrstereo/io/images.py",
      ("bad = ~np.isfinite(mm) | (mm <= 0) | too_deep",
       "bad = ~np.isfinite(mm) | (mm <= 0)"),
      ["tests/io/test_images.py", "tests/pipeline/test_outputs.py"]),
    M("pfm-write-top-row-first", "files: PFM",
      "write_pfm stores the top row first (PFM is bottom-to-top)", "runtime/hrstereo/io/pfm.py",
      ("f.write(np.ascontiguousarray(a[::-1]).tobytes())",
       "f.write(np.ascontiguousarray(a).tobytes())"),
      ["tests/io/test_pfm.py", "tests/pipeline/test_outputs.py"]),
    # --- the raw store ---------------------------------------------------------------------
    M("rawstore-folder-fsync-skipped", "raw store: durability",
      "the raw folder is not fsynced after a pair's folder is created", RAW_STORE_PY,
      ("        folder.mkdir(exist_ok=True)\n        _fsync_dir(self.root)\n",
       "        folder.mkdir(exist_ok=True)\n"),
      ["tests/service/test_raw_store.py"]),
    M("rawstore-journal-fsync-skipped", "raw store: durability",
      "the acks.log line is appended without fsync", RAW_STORE_PY,
      ("            os.write(fd, (json.dumps(record) + \"\\n\").encode())\n"
       "            os.fsync(fd)\n",
       "            os.write(fd, (json.dumps(record) + \"\\n\").encode())\n"),
      ["tests/service/test_raw_store.py"]),
    M("rawstore-recover-keeps-folders-with-images", "raw store: recovery",
      "recover leaves a folder without meta.json in place when its left image exists",
      RAW_STORE_PY,
      ("            if not (folder / META).exists():\n",
       "            if not (folder / META).exists() and not (folder / (\"im0\" + self.ext))"
       ".exists():\n"),
      ["tests/service/test_raw_store.py"]),
    # --- the pairer ------------------------------------------------------------------------
    M("pairer-tolerance-no-abs", "camera: pairer",
      "timestamp pairing tests dt <= tolerance without abs(): any older left frame pairs",
      "runtime/hrstereo/camera/pairing.py",
      ("return 0 if abs(dt) <= self.tolerance else dt",
       "return 0 if dt <= self.tolerance else dt"),
      ["tests/camera/test_pairing.py"]),
    M("pairer-give-up-wrong-side", "camera: pairer",
      "an unmatchable head frame is given up on the other side (left/right swapped)",
      "runtime/hrstereo/camera/pairing.py",
      ('self._give_up("left" if d < 0 else "right", "no partner frame")',
       'self._give_up("right" if d < 0 else "left", "no partner frame")'),
      ["tests/camera/test_pairing.py"]),
    # --- the eighth session's pipeline glue --------------------------------------------------
    M("width-counts-first-thread-only", "PPSR: band budget",
      "the band widths' counts keep only the first thread's rows, not every thread's",
      SGBMP_PYX,
      ("""    for t in range(nt):
        total += acc[t * stride + nc]""", """    for t in range(1):
        total += acc[t * stride + nc]"""),
      ["tests/test_sgbmp_kernels.py", "tests/pipeline/test_pipeline.py"]),
    M("floor-percentile-rank-rounded", "confidence: disparity floor",
      "the percentile's lower rank is (n - 1) q / 100 rounded, not floored",
      CONFIDENCE_PYX,
      ("first = <int64_t>floor(virtual)", "first = <int64_t>(virtual + 0.5)"),
      ["tests/pipeline/test_confidence.py"]),
    M("floor-product-fused", "confidence: disparity floor",
      "y - lambda_b sigma in one expression, which the compiler may fuse into one multiply-add "
      "and round once, unlike numpy's float32 arrays",
      CONFIDENCE_PYX,
      ("        v = y[x] - prod[x]\n", "        v = y[x] - lb * sigma[x]\n"),
      ["tests/pipeline/test_confidence.py"]),
    M("evidence-given-back-when-kept", "pipeline: kept buffers",
      "the pipeline hands its evidence back to the matcher even when it returns it to the caller",
      PIPELINE_PY,
      ("""        if not keep_evidence:
            give_back(ev)  # the next pair's evidence goes into these arrays
            ev = None""", """        give_back(ev)  # the next pair's evidence goes into these arrays
        if not keep_evidence:
            ev = None"""),
      ["tests/pipeline/test_confidence.py"]),
    M("speckle-labels-over-median", "matcher: kept buffers",
      "the speckle filter's labels are laid out over the median's output they filter",
      SGBMP_PY,
      ("b[4 * n:8 * n].view(np.int32))", "b[2 * n:6 * n].view(np.int32))"),
      MATCHER_TESTS),
]


# --- running ---------------------------------------------------------------------------------
def log(msg):
    print(msg, flush=True)


def apply_edits(text, mutant):
    """The mutated text; raises ValueError naming the edit whose ``old`` is not there once."""
    for n, (old, new) in enumerate(mutant["edits"], 1):
        count = text.count(old)
        if count != 1:
            raise ValueError(f"mutant {mutant['id']}: edit {n}'s old snippet occurs {count} times "
                             f"in {mutant['file']} (must be exactly once):\n{old}")
        text = text.replace(old, new)
    return text


def check_snippets(mutants, read):
    """Every mutant applies to the file ``read(path)`` gives; exits listing those that do not."""
    bad = []
    for m in mutants:
        try:
            apply_edits(read(m["file"]), m)
        except (ValueError, OSError, subprocess.CalledProcessError) as e:
            bad.append(str(e))
    if bad:
        sys.exit("mutants.py: the snippets do not match the code (fix MUTANTS):\n\n"
                 + "\n\n".join(bad))


def git(*args, cwd=ROOT, check=True):
    return subprocess.run(["git", *args], cwd=cwd, check=check, capture_output=True, text=True)


def test_env():
    env = dict(os.environ)
    paths = [str(WORKTREE / p) for p in ("runtime", "export", "tests")]
    env["PYTHONPATH"] = os.pathsep.join(paths + ([env["PYTHONPATH"]] if env.get("PYTHONPATH")
                                                 else []))
    # no .pyc: a mutant and its undoing can share a source size and mtime second
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


_CHILD = []  # the running child, killed (its process group) if this script is stopped


def run(cmd, timeout, log_path):
    """Run ``cmd`` at nice 19 in the worktree; returns (rc or None on timeout, seconds, output)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(["nice", "-n", "19", *cmd], cwd=WORKTREE, env=test_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    _CHILD.append(proc)
    try:
        out, _ = proc.communicate(timeout=timeout)
        rc = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        rc = None
    finally:
        if proc.poll() is None:  # stopped by a signal or an exception here
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        _CHILD.remove(proc)
    secs = time.perf_counter() - t0
    Path(log_path).write_text(f"$ {' '.join(cmd)}\n(rc {rc}, {secs:.1f} s)\n\n{out}")
    return rc, secs, out


def build(pyx=None, tag="build"):
    """Rebuild the kernels in the worktree; with ``pyx``, its generated C is removed first so
    Cython regenerates it whatever the timestamps say. Returns (ok, seconds)."""
    if pyx is not None:
        (WORKTREE / pyx).with_suffix(".c").unlink(missing_ok=True)
    rc, secs, out = run([str(PYTHON), "setup.py", "-q", "build_ext", "--inplace"], BUILD_TIMEOUT,
                        LOGS / f"{tag}.log")
    if rc != 0:
        log(f"  build failed (rc {rc}); see {LOGS / (tag + '.log')}")
    return rc == 0, secs


def pytest_cmd(tests, k=None, exitfirst=True):
    cmd = [str(PYTHON), "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rfE", "--tb=short",
           *tests]
    if exitfirst:
        cmd.insert(4, "-x")
    if k:
        cmd += ["-k", k]
    return cmd


_FAILED = re.compile(r"^(FAILED|ERROR) (\S+)", re.M)


def first_failure(out):
    m = _FAILED.search(out)
    return m.group(2) if m else None


def classify(rc, out):
    """killed / survived / error from pytest's exit status (None: timed out)."""
    if rc is None:
        return "error", "timeout"
    if rc == 0:
        return "survived", None
    if rc in (1, 2):  # tests failed, or collection broke (the mutant broke an import)
        return "killed", first_failure(out) or f"pytest rc {rc}"
    return "error", f"pytest rc {rc}"


def verify_imports():
    code = ("import hrstereo, psmnu, hrstereo._sgbmp, hrstereo._filters, hrstereo._confidence\n"
            "for m in (hrstereo, psmnu, hrstereo._sgbmp, hrstereo._filters, hrstereo._confidence):"
            "\n    print(m.__file__)\n")
    rc, _, out = run([str(PYTHON), "-c", code], 120, LOGS / "imports.log")
    files = out.split()
    log("imports from the worktree run:\n  " + "\n  ".join(files))
    if rc != 0 or len(files) != 5 or not all(f.startswith(str(WORKTREE) + "/") for f in files):
        sys.exit(f"mutants.py: the tests would not import the worktree's code (rc {rc}):\n{out}")


def make_worktree():
    remove_worktree(quiet=True)
    BASE.mkdir(parents=True, exist_ok=True)
    git("worktree", "add", "--detach", str(WORKTREE), "HEAD")
    shared = ROOT.parent / "shared"
    if shared.is_dir():
        (BASE / "shared").symlink_to(shared)
    for so in (ROOT / "runtime" / "hrstereo").glob("*.so"):
        shutil.copy2(so, WORKTREE / "runtime" / "hrstereo" / so.name)
    return git("rev-parse", "HEAD", cwd=WORKTREE).stdout.strip()


def remove_worktree(quiet=False):
    if WORKTREE.exists() or str(WORKTREE) in git("worktree", "list").stdout:
        r = git("worktree", "remove", "--force", str(WORKTREE), check=False)
        if r.returncode != 0 and not quiet:
            log(f"git worktree remove failed: {r.stderr.strip()}")
        shutil.rmtree(WORKTREE, ignore_errors=True)
        git("worktree", "prune", check=False)
    link = BASE / "shared"
    if link.is_symlink():
        link.unlink()
    if BASE.is_dir() and not any(BASE.iterdir()):
        BASE.rmdir()


def diff_of(mutant, original, mutated):
    return "".join(difflib.unified_diff(original.splitlines(True), mutated.splitlines(True),
                                        f"a/{mutant['file']}", f"b/{mutant['file']}", n=1))


def failures(out):
    return [m.group(2) for m in _FAILED.finditer(out)]


def suite_check(m, baseline_failures):
    """The whole suite (no -x) against a survivor. A test counts against the mutant when it
    fails here, did not fail in the unmutated baseline run, and fails again when rerun alone
    (timing tests can fail once under load)."""
    rc, secs, out = run(pytest_cmd(["tests"], exitfirst=False), FULL_SUITE_TIMEOUT,
                        LOGS / f"{m['id']}.suite.log")
    if rc is None:
        return {"suite_result": "error", "suite_first_failure": "timeout", "suite_s": secs}
    new = [t for t in failures(out) if t not in baseline_failures]
    if rc not in (0, 1, 2) or (rc != 0 and not failures(out)):
        return {"suite_result": "error", "suite_first_failure": f"pytest rc {rc}",
                "suite_s": secs}
    again = []
    if new:
        rc2, secs2, out2 = run(pytest_cmd(new, exitfirst=False), TEST_TIMEOUT,
                               LOGS / f"{m['id']}.suite-rerun.log")
        secs += secs2
        again = [t for t in new if t in failures(out2)]
    return {"suite_result": "killed" if again else "survived",
            "suite_first_failure": again[0] if again else None,
            "suite_new_failures": again, "suite_flaky": [t for t in new if t not in again],
            "suite_s": round(secs, 1)}


def run_mutant(m, full_on_survive):
    path = WORKTREE / m["file"]
    original = path.read_text()
    mutated = apply_edits(original, m)
    pyx = m["file"] if m["file"].endswith(".pyx") else None
    kernel = m["file"].startswith("cython_ext/")  # a .pyx or a header: the kernels rebuild
    entry = {k: m[k] for k in ("id", "area", "what", "file", "tests", "k")}
    entry["diff"] = diff_of(m, original, mutated)
    t0 = time.perf_counter()
    try:
        path.write_text(mutated)
        ok = True
        if kernel:
            ok, entry["build_s"] = build(pyx, f"{m['id']}.build")
        if not ok:
            entry["result"], entry["first_failure"] = "error", "build failed"
        else:
            rc, entry["test_s"], out = run(pytest_cmd(m["tests"], m["k"]), TEST_TIMEOUT,
                                           LOGS / f"{m['id']}.log")
            entry["result"], entry["first_failure"] = classify(rc, out)
            if entry["result"] == "survived" and full_on_survive is not None:
                entry.update(suite_check(m, full_on_survive))
    finally:
        path.write_text(original)
        if git("status", "--porcelain", "--", m["file"], cwd=WORKTREE).stdout.strip():
            sys.exit(f"mutants.py: {m['file']} is not restored in the worktree")
        if kernel and not build(pyx, f"{m['id']}.restore")[0]:
            sys.exit(f"mutants.py: the unmutated {m['file']} no longer builds in the worktree")
    entry["seconds"] = round(time.perf_counter() - t0, 1)
    return entry


def table(entries):
    rows = ["| id | target area | what it does | result | first failing test |",
            "|---|---|---|---|---|"]
    for e in entries:
        res = e["result"]
        if "suite_result" in e:
            res += f" (whole suite: {e['suite_result']})"
        fail = e.get("first_failure") or e.get("suite_first_failure") or ""
        cells = [e["id"], e["area"], e["what"], res, fail]
        rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", help="comma-separated mutant ids")
    ap.add_argument("--list", action="store_true", help="list the mutants (snippets checked "
                    "against HEAD) and exit")
    ap.add_argument("--full-on-survive", action="store_true",
                    help="run the whole suite (tests/) against each survivor (and once "
                    "unmutated first: its failures there are not counted)")
    ap.add_argument("--keep", action="store_true", help="keep the worktree (debugging)")
    args = ap.parse_args()

    ids = [m["id"] for m in MUTANTS]
    if len(set(ids)) != len(ids):
        sys.exit("mutants.py: duplicate mutant ids")
    selected = MUTANTS
    if args.only:
        want = [s.strip() for s in args.only.split(",") if s.strip()]
        unknown = [w for w in want if w not in ids]
        if unknown:
            sys.exit(f"mutants.py: unknown mutant ids {unknown}; --list shows them")
        selected = [m for m in MUTANTS if m["id"] in want]

    check_snippets(selected, lambda f: git("show", f"HEAD:{f}").stdout)
    if args.list:
        for m in selected:
            sel = " ".join(m["tests"]) + (f" -k {m['k']!r}" if m["k"] else "")
            print(f"{m['id']:45s} {m['file']:45s} {sel}\n    {m['area']}: {m['what']}")
        print(f"{len(selected)} mutants; snippets match HEAD")
        return

    previous = signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))  # so finally cleans up
    t_start = time.time()
    t0 = time.perf_counter()
    load = os.getloadavg()
    entries = []
    try:
        shutil.rmtree(LOGS, ignore_errors=True)
        LOGS.mkdir(parents=True)
        head = make_worktree()
        log(f"worktree {WORKTREE} at {head[:12]}; logs in {LOGS}")
        check_snippets(selected, lambda f: (WORKTREE / f).read_text())
        ok, secs = build(tag="initial-build")
        if not ok:
            sys.exit("mutants.py: the unmutated worktree does not build")
        log(f"initial build: {secs:.0f} s")
        verify_imports()
        union = sorted({t for m in selected for t in m["tests"]})
        rc, secs, out = run(pytest_cmd(union), TEST_TIMEOUT, LOGS / "baseline.log")
        if rc != 0:
            sys.exit(f"mutants.py: the unmutated tests fail (rc {rc}; first "
                     f"{first_failure(out)}); see {LOGS / 'baseline.log'}")
        log(f"baseline: {len(union)} test files pass unmutated ({secs:.0f} s)")
        suite_baseline = None
        if args.full_on_survive:
            rc, secs, out = run(pytest_cmd(["tests"], exitfirst=False), FULL_SUITE_TIMEOUT,
                                LOGS / "baseline.suite.log")
            if rc not in (0, 1) or (rc == 1 and not failures(out)):
                sys.exit(f"mutants.py: the unmutated whole suite did not run (rc {rc}); see "
                         f"{LOGS / 'baseline.suite.log'}")
            suite_baseline = failures(out)
            log(f"baseline: the whole suite unmutated in {secs:.0f} s; failing there (not "
                f"counted against a survivor): {suite_baseline or 'none'}")
        for i, m in enumerate(selected, 1):
            e = run_mutant(m, suite_baseline)
            e["commit"] = head
            entries.append(e)
            extra = f", whole suite {e['suite_result']}" if "suite_result" in e else ""
            log(f"[{i}/{len(selected)}] {m['id']}: {e['result']}{extra}"
                f"{' (' + e['first_failure'] + ')' if e.get('first_failure') else ''}"
                f" {e['seconds']:.0f} s")
    finally:
        signal.signal(signal.SIGTERM, previous)
        if not args.keep:
            remove_worktree()
    run_s = time.perf_counter() - t0

    killed = sum(e["result"] == "killed" for e in entries)
    share = killed / len(entries) if entries else 0.0
    print()
    print(table(entries))
    print(f"\nkilled {killed} of {len(entries)} ({100 * share:.0f}%); "
          f"survived {sum(e['result'] == 'survived' for e in entries)}, "
          f"error {sum(e['result'] == 'error' for e in entries)}; {run_s:.0f} s")
    for e in entries:
        if e["result"] == "survived":
            print(f"\n--- survived: {e['id']}\n{e['diff']}")

    result = {"commit": commit(), "worktree_commit": head, "started": t_start,
              "run_s": round(run_s, 1), "machine": machine(load),
              "command": " ".join([os.path.relpath(sys.executable, ROOT), "bench/mutants.py",
                                   *sys.argv[1:]]),
              "only": [m["id"] for m in selected] if args.only else None,
              "full_on_survive": args.full_on_survive,
              "suite_baseline_failures": suite_baseline, "mutants": entries}
    if args.only and RESULT.exists():  # replace these ids' entries, keep the others
        old = json.loads(RESULT.read_text())
        done = {e["id"] for e in entries}
        order = {m["id"]: i for i, m in enumerate(MUTANTS)}
        merged = [e for e in old.get("mutants", []) if e["id"] not in done] + entries
        merged.sort(key=lambda e: order.get(e["id"], len(order)))
        old["mutants"] = merged
        old.setdefault("partial_runs", []).append({k: result[k] for k in (
            "commit", "started", "run_s", "command", "only")})
        result = old
    all_e = result["mutants"]
    result["killed"] = sum(e["result"] == "killed" for e in all_e)
    result["share_killed"] = round(result["killed"] / len(all_e), 4) if all_e else None
    write_json(RESULT, result)


if __name__ == "__main__":
    main()
