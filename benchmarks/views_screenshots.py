"""Screenshots of report.html sections in headless Chromium (issue: views a modeller trusts).

Usage::

    python benchmarks/views_screenshots.py LABEL=RUN [LABEL=RUN ...]

For each evaluated result folder RUN and each section of its report (the top
with the verdict and warnings, the correspondence view, the scores, the
per-shape table, the modes), a copy of ``report.html`` is made in a temporary
folder with a small script that keeps only that section, and Chromium takes a
1400-pixel-wide screenshot of it; the picture is trimmed, scaled to 1000
pixels and written as an 8-bit PNG to ``benchmarks/results/views/<LABEL>_<section>.png``.
The report itself is not changed. ``benchmarks/results/views.md`` lists the
pictures.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

OUT = Path(__file__).resolve().parent / "results" / "views"

#: (file suffix, id of the first element kept, id of the element where it stops, what
#: it shows)
SECTIONS = (
    ("top", None, "convergence", "verdict (compactness as the fraction explained, higher is "
     "better) and the run's warnings (ambiguous ends, caps left out, QC)"),
    ("correspondence", "correspondence", "shapes", "the shapes coloured by the common "
     "coordinates at one scale, the worst-fitting shapes, the score scatter and the "
     "distance to the mean"),
    ("shapes", "shapes", "modes", "the per-shape table (flags first, units, details "
     "toggle) and the optimized correspondence on each input mesh ('N of M shown')"),
    ("modes", "modes", None, "the explorer (colour bar, sd readout, animate, range) and "
     "the mode rows: one scale, signed normal displacement, within the training scores"),
)

_KEEP = """<script>
document.addEventListener('DOMContentLoaded', function () {
  var a = %s, b = %s, body = document.body, kids = Array.from(body.children), on = a === null;
  kids.forEach(function (el) {
    if (el.id === a) on = true;
    if (b !== null && el.id === b) on = false;
    if (!on && el.tagName !== 'SCRIPT') el.style.display = 'none';
  });
});
</script>"""


def chromium():
    return next((shutil.which(c) for c in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(c)), None)


def _js(x):
    return "null" if x is None else f"'{x}'"


def shoot(report, section, start, stop, dst, *, height=2600, width=1400):
    """Screenshot of one section of ``report`` into ``dst`` (trimmed, 1000 px wide)."""
    text = Path(report).read_text()
    with tempfile.TemporaryDirectory() as tmp:
        page = Path(tmp) / "page.html"
        page.write_text(text.replace("</head>", _KEEP % (_js(start), _js(stop)) + "</head>", 1))
        png = Path(tmp) / "shot.png"
        subprocess.run([chromium(), "--headless", "--no-sandbox", "--disable-gpu",
                        "--hide-scrollbars", f"--user-data-dir={Path(tmp) / 'profile'}",
                        f"--screenshot={png}", f"--window-size={width},{height}",
                        f"file://{page}"], capture_output=True, timeout=300, check=False)
        im = Image.open(png).convert("RGB")
    a = np.asarray(im)
    rows = np.flatnonzero(np.any(a < 245, axis=(1, 2)))
    if len(rows):
        im = im.crop((0, 0, width, min(a.shape[0], rows.max() + 20)))
    scale = 1000 / width
    im = im.resize((1000, max(1, int(im.height * scale))), Image.LANCZOS)
    im.quantize(colors=192).save(dst, optimize=True)
    return dst


def main(argv):
    if chromium() is None:
        print("needs chromium", file=sys.stderr)
        return 1
    OUT.mkdir(parents=True, exist_ok=True)
    lines = ["# Report views in headless Chromium", "",
             "Sections of `report.html` (1400 px window, scaled to 1000 px), written by "
             "`benchmarks/views_screenshots.py`.", "",
             "| run | section | what it shows | picture |", "|---|---|---|---|"]
    for arg in argv:
        label, _, run = arg.partition("=")
        for section, start, stop, what in SECTIONS:
            dst = OUT / f"{label}_{section}.png"
            shoot(Path(run) / "report.html", section, start, stop, dst)
            print(f"wrote {dst} ({dst.stat().st_size // 1024} kB)")
            lines.append(f"| {label} | {section} | {what} | `views/{dst.name}` |")
    (OUT.parent / "views.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
