"""The confidence part of an eval report: sparsification curves per case and for the mean, the
reliability diagram, the guides' sigma coverage, and their entries in results.json.

Only methods whose run returns a :class:`~hrstereo.eval.methods.Prediction` with a confidence
take part in the curves, and those that give their guide (``y``, ``sigma``) in the coverage. OpenCV SGBM and SGBMUR, where they were run, are drawn as operating points.
"""
from __future__ import annotations

import numpy as np

from .figures import write_rgb_png
from .sparsification import (COVERAGE_K, auc, coverage_counts, curve_of, gaussian_coverage,
                             matched_errors, mean_curve, plot_coverage, plot_curves,
                             plot_reliability, reliability)

#: Figures of the report, relative to its folder.
FIGURES = {"sparsification": "figures/sparsification.png",
           "reliability": "figures/reliability.png",
           "sigma_coverage": "figures/sigma_coverage.png"}
#: OpenCV methods drawn as operating points, where they were run.
MARKERS = ("sgbm", "sgbmur")


class ConfidenceSummary:
    """Collects one case at a time (:meth:`add`), then writes the figures (:meth:`write`)."""

    def __init__(self):
        self.curves = {}    # case -> {method: curve}
        self.markers = {}   # case -> {method: (density, avgErr, bad2 of kept)}
        self.pixels = {}    # method -> ([confidence], [ok])
        self.at_sgbm = {}   # case -> {method: avgErr of the most confident at SGBM's density}
        self.coverage = {}  # method -> [pixels within k sigma per k, pixels with ground truth]

    def add(self, case, predictions, rows):
        markers = {
            r["method"]: (100.0 - r["invalid"], r["avgErr"],
                          100.0 * r["bad2"] / max(100.0 - r["invalid"], 1e-9))
            for r in rows if r["mask"] == "all" and r["method"] in MARKERS}
        sgbm = markers.get("sgbm")
        mine, at = {}, {}
        for name, p in predictions.items():
            if p.y is not None and p.sigma is not None:
                counts, n = coverage_counts(p.y, p.sigma, case.gt, case.mask)
                acc = self.coverage.setdefault(name, [np.zeros(len(COVERAGE_K), np.int64), 0])
                acc[0] += counts
                acc[1] += n
            if p.confidence is None:
                continue
            matched = matched_errors(p.dense if p.dense is not None else p.disparity,
                                     p.confidence, case.gt, case.mask, case.num_disparities)
            mine[name] = curve_of(*matched)
            conf, ok = self.pixels.setdefault(name, ([], []))
            conf.append(matched[1].astype(np.float32))
            ok.append(matched[0] <= 1)
            if sgbm is not None:
                c = curve_of(*matched, densities=[sgbm[0]])
                at[name] = c["avgErr"][0] if c["avgErr"] else None
        if not mine:
            return
        self.curves[case.name] = mine
        self.markers[case.name] = markers
        if sgbm is not None:
            self.at_sgbm[case.name] = {"sgbm_density": sgbm[0], "sgbm_avgErr": sgbm[1], **at}

    def write(self, out_dir):
        """Write the figures into ``out_dir``; returns results.json's entries (empty without a
        method with a confidence or a guide)."""
        out = {}
        if self.coverage:
            pct = {m: (100.0 * c / max(n, 1)).tolist() for m, (c, n) in self.coverage.items()}
            drawn = {}  # methods that share a guide (sgbmp-fused, sgbmp-dense) drawn once
            for m, v in pct.items():
                same = next((k for k, u in drawn.items() if u == v), None)
                if same is None:
                    drawn[m] = v
                else:
                    drawn[f"{same}, {m}"] = drawn.pop(same)
            write_rgb_png(out_dir / FIGURES["sigma_coverage"], plot_coverage(drawn))
            out["sigma_coverage"] = {"k": list(COVERAGE_K), "gaussian_percent":
                                     [100 * g for g in gaussian_coverage()], "percent": pct}
            out["sigma_coverage_figure"] = FIGURES["sigma_coverage"]
        if not self.curves:
            return out
        methods = list(next(iter(self.curves.values())))
        mean = {m: mean_curve([c[m] for c in self.curves.values()]) for m in methods}
        marks = {}
        for name in MARKERS:
            pts = [mk[name] for mk in self.markers.values() if name in mk]
            if pts:
                marks[name] = tuple(float(np.mean([p[i] for p in pts])) for i in range(3))
        rows = [("mean", mean, marks)] + [(case, c, self.markers[case])
                                           for case, c in self.curves.items()]
        write_rgb_png(out_dir / FIGURES["sparsification"], plot_curves(rows))
        bins = {m: reliability(np.concatenate(c), np.concatenate(o))
                for m, (c, o) in self.pixels.items()}
        panels = [plot_reliability(b, m) for m, b in bins.items()]
        write_rgb_png(out_dir / FIGURES["reliability"], np.concatenate(panels, axis=1))

        def areas(c):
            return {"auc_avgErr": auc(c["avgErr"]), "auc_bad2": auc(c["bad2"]),
                    "oracle_auc_avgErr": auc(c["oracle_avgErr"]),
                    "oracle_auc_bad2": auc(c["oracle_bad2"]),
                    "dense_density": c["dense_density"]}

        sparsification = {m: {"mean": {**areas(mean[m]), "curve": mean[m]},
                              "cases": {case: {**areas(c[m]), "curve": c[m]}
                                        for case, c in self.curves.items()}}
                          for m in methods}
        at = {}
        if self.at_sgbm:
            for m in methods:
                vals = [(c[m], c["sgbm_avgErr"]) for c in self.at_sgbm.values()
                        if c.get(m) is not None]
                at[m] = {"cases": {k: c[m] for k, c in self.at_sgbm.items()},
                         "lower_than_sgbm": sum(a < b for a, b in vals), "of": len(vals),
                         "mean": float(np.mean([a for a, _ in vals])),
                         "sgbm_mean": float(np.mean([b for _, b in vals]))}
        return {**out, "sparsification": sparsification, "reliability": bins,
                "at_sgbm_density": at, "confidence_figures":
                {k: v for k, v in FIGURES.items() if k != "sigma_coverage"}}
