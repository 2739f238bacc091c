"""``index.html``: the tables, the counts and the figures on one self-contained page."""
from __future__ import annotations

import html

from .tables import AVERAGE, counts_markdown, table1

_STYLE = """body{font-family:sans-serif;margin:1.5em;max-width:110em}
table{border-collapse:collapse;margin:.5em 0 1.5em}
th,td{padding:.15em .6em;border-bottom:1px solid #ddd}
td.n{text-align:right;font-variant-numeric:tabular-nums}tr.first td{border-top:2px solid #888}
b{color:#000}img{max-width:100%;border:1px solid #ccc}code{background:#f3f3f3}"""


def _table(rows, mask, dense, only=None):
    header, body = table1(rows, mask, dense)
    if only is not None:  # the summary: the mean over the cases alone
        body = [cells for cells in body if cells[0][0] == only]
    out = ["<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + "</tr>"]
    prev = None
    for cells in body:
        scene = cells[0][0]
        first = ' class="first"' if scene != prev else ""
        prev = scene
        tds = []
        for i, (text, best) in enumerate(cells):
            t = html.escape(text)
            tds.append(f'<td{" class=n" if i > 1 else ""}>{"<b>" + t + "</b>" if best else t}</td>')
        out.append(f"<tr{first}>" + "".join(tds) + "</tr>")
    return "\n".join(out + ["</table>"])


def index_html(rows, *, methods, dense, counts, meta, grid, realworld=()):
    """The page as a string.

    Parameters
    ----------
    rows : list of dict
        As :func:`hrstereo.eval.runner.evaluate` returns.
    methods : dict of name to description
    dense : iterable of str
        Methods that predict every pixel.
    counts : dict of mask to the paper's counts (or None)
    meta : dict
        ``data``, ``software``, ``model`` for the heading.
    grid : str or None
        The figure grid's file name, relative to the page.
    realworld : list of dict
        :func:`hrstereo.eval.realworld.run_realworld` summaries.
    """
    esc = html.escape
    parts = [f"<!doctype html><html><head><meta charset=utf-8><title>hrstereo eval: "
             f"{esc(str(meta.get('data')))}</title><style>{_STYLE}</style></head><body>",
             f"<h1>hrstereo eval</h1><p>Data <code>{esc(str(meta.get('data')))}</code>; "
             f"hrstereo {esc(str(meta['software'].get('hrstereo')))}; model "
             f"<code>{esc(str(meta['model'].get('sha256')))}</code>. Every number is in "
             "<a href=results.json>results.json</a>; CSV: <a href=metrics.csv>metrics.csv</a>, "
             "<a href=table1_all.csv>table1_all.csv</a>, "
             "<a href=table1_nonocc.csv>table1_nonocc.csv</a>.</p><ul>"]
    parts += [f"<li><code>{esc(n)}</code>: {esc(d)}</li>" for n, d in methods.items()]
    parts.append("</ul><p>Metrics as the Middlebury v3 SDK: bad1.0 and invalid are % of the "
                 "evaluated pixels; avgErr and stdErr (standard deviation of |err|) are px over "
                 "the predicted ones; time is the wall time of one call, s. Bold: the lowest of "
                 "its case; a bracketed invalid is a dense method's, not compared.</p>")
    if rows:  # what a reader looks for first: the mean over the cases, then the curves
        parts.append("<h2>Summary: the mean over the cases</h2>")
        for mask in ("all", "nonocc"):
            parts.append(f"<p>Mask <code>{mask}</code></p>" + _table(rows, mask, dense, AVERAGE))
        if grid:  # drawn with the grid, from the same rows
            parts.append('<p><img src="figures/bad_vs_threshold.png" alt="bad against the '
                         'threshold"> <img src="figures/error_histogram.png" alt="error '
                         'histogram"></p>')
    figs = meta.get("confidence_figures")
    if figs:
        parts.append(_confidence_section(esc, figs))
    if meta.get("sigma_coverage_figure"):
        parts.append("<h2>Sigma coverage</h2><p>Each guide's share of the pixels with ground "
                     "truth whose true disparity lies within y &plusmn; k sigma: for the pipeline's "
                     "methods the y and sigma the matcher searched around (after the occlusion "
                     "proposal and the guided filter), for <code>psmnu</code> the network's own, "
                     "up-sampled; methods that share one guide are drawn once; grey dashed: what a Gaussian error of that sigma would give; "
                     "PPSR searches k = 3. Below the Gaussian: sigma is too small. Figures in "
                     "results.json (<code>sigma_coverage</code>).</p>"
                     f'<img src="{esc(meta["sigma_coverage_figure"])}" alt="sigma coverage">')
    for mask in ("all", "nonocc") if rows else ():
        parts.append(f"<h2>Table I, mask <code>{mask}</code></h2>")
        parts.append(f"<p>{esc(counts_markdown(counts.get(mask))).replace('**', '').replace('`', '')}</p>")
        parts.append(f"<details><summary>Per case ({mask})</summary>"
                     + _table(rows, mask, dense) + "</details>")
    if grid:
        parts.append("<h2>Disparities and errors</h2><p>One row per case: the left image, the "
                     "ground truth, then each method's disparity (the row's ground-truth range, "
                     "TURBO; black = no prediction) and error (0 to 4 px, VIRIDIS; white = no "
                     "prediction, black = no ground truth); the key is under the grid.</p>"
                     f'<a href="{esc(grid)}"><img src="{esc(grid)}" alt="figure grid"></a>'
                     "<p>Each case's row on its own, readable at its own size: " + ", ".join(
                         f'<a href="figures/{esc(c)}.png">{esc(c)}</a>'
                         for c in meta.get("cases", [])) + ".</p>")
    if realworld:
        parts.append("<h2>Real-world pairs (no ground truth)</h2>")
        for r in realworld:
            v, t = r["valid_pct"], r["time"]
            parts.append(f"<h3>{esc(r['name'])}</h3><p>{r['size'][0]}x{r['size'][1]}, "
                         f"{r['num_disparities']} disparities. SGBM: {v['sgbm']:.1f}% valid, "
                         f"{t['sgbm']:.2f} s; SGBMP (the whole pipeline, as <code>hrstereo run"
                         f"</code>): {v['sgbmp']:.1f}% valid, {t['sgbmp']:.2f} s.</p>"
                         f'<img src="realworld/{esc(r["figure"])}" alt="{esc(r["name"])}">')
    parts.append("</body></html>")
    return "\n".join(parts)


def _confidence_section(esc, figs):
    return ("<h2>Confidence</h2><p>Sparsification: each method's most confident pixels kept at "
            "a growing density (% of the pixels with ground truth), with the kept pixels' avgErr "
            "and bad2 (% of the kept); grey dashed: the oracle (pixels sorted by their true "
            "error); crosses: OpenCV's operating points. First row: the mean over the cases. "
            "Reliability: predicted P(|err| &lt;= 1 px) against the observed frequency per bin "
            "(% = the bin's share of the pixels), one panel per method. Areas under the curves "
            "are in results.json (<code>sparsification</code>).</p>"
            f'<img src="{esc(figs["sparsification"])}" alt="sparsification curves">'
            f'<p><img src="{esc(figs["reliability"])}" alt="reliability diagram"></p>')
