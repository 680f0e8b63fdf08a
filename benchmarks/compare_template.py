"""Before/after table of ``bench_template.py``'s figures for the default template.

    python benchmarks/compare_template.py benchmarks/results/template_before_cut.json \\
        benchmarks/results/template.json

writes ``benchmarks/results/template_before_after.md``: for every population
the figures of the default ("auto") template from two runs of
``bench_template.py`` (before: the code before the cuts in correspondence,
e8645a7; after: this one). Issue 11 asks that the colon and phantom results
be no worse.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def _f(x, fmt="{:.4f}"):
    return "–" if x is None else fmt.format(x)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    before, after = (json.loads(Path(p).read_text()) for p in argv[:2])
    lines = ["# bench_template before and after the cuts in correspondence (issue 11)", "",
             "Default template (`auto`); one `correspond` run per population and code version "
             "(3 levels). Phantoms: all-modes reconstruction error, nonrigid / ideal. Closed "
             "inputs: p95 input-to-corresponded distance over the median edge (median and "
             "max over shapes) and the all-modes reconstruction error (mm). Twins: distance "
             "between the corresponded vertices of a shape and its remeshed twin (mm).", "",
             "| population | figure | before | after |", "|---|---|---|---|"]
    for key in after:
        a, b = after[key].get("auto", {}), before.get(key, {}).get("auto", {})
        pop = after[key]["population"]
        if "ratio" in a:
            lines.append(f"| {pop} | nonrigid / ideal | {_f(b.get('ratio'), '{:.3f}')} | "
                         f"{_f(a.get('ratio'), '{:.3f}')} |")
        if "median_p95_over_edge" in a and a["median_p95_over_edge"] is not None:
            lines.append(f"| {pop} | p95 / edge, median / max | "
                         f"{_f(b.get('median_p95_over_edge'), '{:.2f}')} / "
                         f"{_f(b.get('max_p95_over_edge'), '{:.2f}')} | "
                         f"{_f(a.get('median_p95_over_edge'), '{:.2f}')} / "
                         f"{_f(a.get('max_p95_over_edge'), '{:.2f}')} |")
        if "reconstruction" in a:
            lines.append(f"| {pop} | R(all modes) | {_f(b.get('reconstruction'))} | "
                         f"{_f(a.get('reconstruction'))} |")
        if "twin_max" in a:
            lines.append(f"| {pop} | twin median / p95 / max | "
                         f"{_f(b.get('twin_median'), '{:.3f}')} / {_f(b.get('twin_p95'), '{:.3f}')}"
                         f" / {_f(b.get('twin_max'), '{:.3f}')} | "
                         f"{_f(a.get('twin_median'), '{:.3f}')} / {_f(a.get('twin_p95'), '{:.3f}')}"
                         f" / {_f(a.get('twin_max'), '{:.3f}')} |")
    out = RESULTS / "template_before_after.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
