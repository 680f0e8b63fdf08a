"""Wall time of the whole correspondence pipeline on the phantom populations.

For each population (disks, beams, cylinders; 30 shapes by default, like the
paper) this runs :func:`igl_tubecorr.correspondence.correspond` with its
defaults and reports the wall time after parametrization (rigid + nonrigid
stages) and in total, beside the paper's Table 1 times, with the MDL per
stage. The table is printed and written to ``benchmarks/results/pipeline.md``.

    python benchmarks/bench_pipeline.py                  # 30 shapes, 3 levels, 1 repeat
    python benchmarks/bench_pipeline.py --n 10 --levels 2 --kinds disks

Each configuration is run ``--repeats`` times and the median reported (a
full run takes minutes, so the default is one repeat). With ``--work DIR`` a
run checkpoints there and can be continued in several shorter chunks.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

#: the paper's Table 1 computation times in minutes (30 shapes each)
PAPER_MINUTES = {"disks": 66, "beams": 19, "cylinders": 82}

RESULTS = Path(__file__).resolve().parent / "results" / "pipeline.md"


def run_one(kind, n, levels, seed, jobs, work=None):
    """One run; with ``work`` it checkpoints there and resumes an earlier chunk, and
    the times are the sums of the stages' recorded times (each stage is timed
    in the process that ran it)."""
    from igl_tubecorr.correspondence import correspond
    from igl_tubecorr.phantoms import make_population

    pop = make_population(kind, n, seed=seed)
    t = time.perf_counter()
    out = None if work is None else Path(work) / f"{kind}_{n}_{levels}_{seed}"
    res = correspond(pop.meshes, levels=levels, jobs=jobs, out=out, resume=out is not None)
    total = time.perf_counter() - t
    tm = res.info["timings"]
    if res.info.get("resumed"):
        total = sum(v for k, v in tm.items() if k != "total")
    return {"total": total, "after": total - tm["preprocess"], "preprocess": tm["preprocess"],
            "mdl": res.info["mdl"], "timings": tm}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", default=list(PAPER_MINUTES))
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--work", type=Path, default=None,
                    help="checkpoint folder: an interrupted run continues there when run "
                         "again (times are then the sums of the stage times)")
    args = ap.parse_args(argv)

    rows = []
    for kind in args.kinds:
        runs = [run_one(kind, args.n, args.levels, args.seed, args.jobs, args.work)
                for _ in range(args.repeats)]
        med = {k: statistics.median(r[k] for r in runs) for k in ("total", "after", "preprocess")}
        r = runs[-1]
        stages = " / ".join(f"{k} {v:.2f}" for k, v in r["mdl"].items())
        st_t = ", ".join(f"{k} {v:.0f}s" for k, v in r["timings"].items()
                         if k not in ("total",))
        rows.append((kind, med, stages, st_t))
        print(f"{kind}: total {med['total']:.1f} s, after parametrization {med['after']:.1f} s "
              f"(paper {PAPER_MINUTES.get(kind, '?')} min); MDL {stages}", flush=True)

    lines = [
        "# Pipeline wall time on the phantom populations",
        "",
        f"`python benchmarks/bench_pipeline.py --n {args.n} --levels {args.levels} "
        f"--jobs {args.jobs} --repeats {args.repeats} --kinds KIND` (one population per run) on "
        f"{platform.node() or 'this machine'} "
        f"({platform.processor() or platform.machine()}), {time.strftime('%Y-%m-%d %H:%M')}; "
        f"median of {args.repeats} run(s), defaults of `correspond` otherwise.",
        "",
        "| population | shapes | levels | load + parametrize + fit (s) | after parametrization (s)"
        " | total (s) | total (min) | paper Table 1 (min) | MDL per stage | stage times |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    new = {}
    for kind, med, stages, st_t in rows:
        new[kind] = (
            f"| {kind} | {args.n} | {args.levels} | {med['preprocess']:.1f} | {med['after']:.1f} "
            f"| {med['total']:.1f} | {med['total'] / 60:.1f} | {PAPER_MINUTES.get(kind, '')} "
            f"| {stages} | {st_t} |")
    # keep the rows of populations not re-run this time (one population per run
    # keeps each run short on a shared machine)
    old = {}
    if args.out.is_file():
        for line in args.out.read_text(encoding="utf-8").splitlines():
            cells = [c.strip() for c in line.strip("|").split("|")]
            if line.startswith("| ") and cells and cells[0] in PAPER_MINUTES:
                old[cells[0]] = line
    for kind in PAPER_MINUTES:
        if kind in new or kind in old:
            lines.append(new.get(kind, old.get(kind)))
    lines += [new[k] for k in new if k not in PAPER_MINUTES]
    lines += ["", "The paper's times are for its own implementation and machine (2010)."]
    text = "\n".join(lines) + "\n"
    print(text)
    from igl_tubecorr._io import write_text

    write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
