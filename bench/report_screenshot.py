"""The eval report in a real browser: a small report, its page rendered by headless Chromium
(Debian's ``chromium``), a screenshot to look at, and checks on what the browser parsed.

Checks: the page parses (Chromium's DOM has every section); the summary comes before the
per-case tables, which are folded (``<details>`` not open); every image the page shows loads
(each ``<img>`` has a non-zero natural width once rendered); the screenshot is not blank.

    python bench/report_screenshot.py            # writes bench/results/report.png
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from _record import write_json

#: Reads each image's natural width after load and writes them into the title, for --dump-dom.
_PROBE = """<script>window.addEventListener('load', () => { document.title = 'widths:' +
Array.from(document.images).map(i => i.naturalWidth).join(','); });</script>"""


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return name
    raise SystemExit("no Chromium here: apt-get install chromium")


def main():
    browser = _chromium()
    with tempfile.TemporaryDirectory(prefix="hrstereo-report-") as tmp:
        out = Path(tmp) / "report"
        subprocess.run([sys.executable, "-m", "hrstereo.cli", "-q", "eval", "synthetic:2:256x192",
                        "--methods", "gt-noisy,sgbm", "--out", str(out), "--tile-width", "128"],
                       check=True)
        page = out / "index.html"
        probed = out / "probed.html"
        probed.write_text(page.read_text().replace("</body>", _PROBE + "</body>"))
        flags = [browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars"]
        dom = subprocess.run(flags + ["--virtual-time-budget=5000", "--dump-dom",
                                      probed.as_uri()], capture_output=True, text=True,
                             timeout=120).stdout
        shot = Path("bench/results/report.png").resolve()
        shot.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(flags + ["--window-size=1300,1800", f"--screenshot={shot}", page.as_uri()],
                       capture_output=True, timeout=120, check=True)
    widths = [int(w) for w in re.search(r"widths:([\d,]*)", dom).group(1).split(",") if w]
    img = cv2.imread(str(shot))
    checks = {
        "page parsed": "Summary: the mean over the cases" in dom and "Table I, mask" in dom,
        "summary before the per-case tables": dom.find("Summary") < dom.find("<details"),
        "per-case tables folded": "<details open" not in dom and dom.count("<details") == 2,
        "every image loads": bool(widths) and all(w > 0 for w in widths),
        "screenshot not blank": img is not None and float(np.std(img)) > 10,
    }
    for name, ok in checks.items():
        print(f"{'ok  ' if ok else 'FAIL'} {name}")
    print(f"images on the page (natural widths): {widths}; screenshot: {shot}")
    write_json("bench/results/report_screenshot.json", {"checks": checks, "widths": widths})
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
