"""Where a whole run's time goes, per stage, on several code trees (issue 23's table).

For every population and every ``--tree NAME=PATH`` (a checkout of the
project, run with ``PYTHONPATH=PATH``), one fresh subprocess per command
(``correspond``, ``evaluate``; the demo is one ``tubecorr demo`` process) runs
on the same input files. The trees are interleaved (population by population,
repeat by repeat), so that both see the same load on a shared machine; the
figures are medians over ``--repeat`` runs.

Columns, per population and tree:

- ``whole``: wall seconds of all the population's processes (phantoms of the
  demo, correspond and evaluate included);
- ``peak MB``: the largest peak resident memory of those processes and their
  workers (``os.wait4``'s ``ru_maxrss``); ``evaluate MB`` that of ``evaluate``;
- ``preprocess``, ``ends``, ``rigid+levels``, ``qc``: seconds from
  ``correspondence.json["timings"]``; ``correspond``: its ``total`` plus ``qc``;
- ``evaluate``: wall seconds of ``tubecorr evaluate`` (the demo: the
  ``elapsed`` of its ``metrics.json``);
- correctness where it is cheap: ``flipped`` (bones: shapes whose
  corresponded head vertex is nearer the foot, as ``bench_ends.py`` counts),
  ``G(k)`` and ``S(k)`` of the nonrigid model at the report's reference
  ``k`` with their standard errors.

A population that fails prints the error's last line in its cells; the others
go on. Populations (``--quick`` in brackets):

- ``demo``: ``tubecorr demo --n 30`` [10], from start to report;
- ``bones``: ``tubecorr phantoms bones --n 10`` [6] (3000 vertices),
  ``correspond --puncture`` and ``evaluate``;
- ``bones70k``: the same at femur resolution, ``--vertices 70000``, 10 [4] shapes;
- ``colons``: the 5 [3] descending colons of ``../shared/data/gca-colon``,
  ``--puncture --largest-component``, ``--units mm``;
- ``beams200``: 200 [40] beams, ``correspond --jobs 2`` (no evaluation).

Inputs are generated once per run with the first tree (so every tree reads
the same files) into ``--work DIR`` (default a temporary folder, removed
unless ``--keep``).

    python benchmarks/stages.py --tree before=/work/wt/base --tree after=.
    python benchmarks/stages.py --tree after=. --quick --only bones
    python benchmarks/stages.py --tree before=../base --tree after=. --repeat 3

Writes ``benchmarks/results/stages.md`` (the table with every tree and the
ratios to the first tree) and ``stages.json``, after every population (a run
stopped half-way keeps the populations done). Run time, measured on the shared
2-core machine at a load average of about 25 (8 helpers): ``--quick --only
bones`` 8 min for two trees, ``bones70k`` quick (4 shapes) 23 min for the base
tree alone. On an idle machine the full set on two trees should take about one
to one and a half hours (the issue's figures: demo 2-3 min, femurs 9 min,
beams 4 min per tree and run); ``--quick`` a third of that.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _machine
import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
DATA = HERE.parents[1] / "shared" / "data"
if not DATA.is_dir():
    DATA = Path("/work/shared/data")
COLONS = [
    "gca-colon/EdinGCA_3D_00020/large-intestine-DSJ-SF-.vtk",
    "gca-colon/EdinGCA_3D_00060/large-intestine-DSJ-SF-.vtk",
    "gca-colon/EdinGCA_3D_00090/large_intestine_DSJ-SF-.vtk",
    "gca-colon/HuBMAPVHF_3D_00080/large-intestine-Descending.vtk",
    "gca-colon/HuBMAPVHM_3D_00070/large-intestine-Descending.vtk",
]
POPULATIONS = ("demo", "bones", "bones70k", "colons", "beams200")
TIME_COLS = ("whole", "preprocess", "ends", "rigid+levels", "qc", "correspond", "evaluate")
COLS = TIME_COLS + ("peak MB", "evaluate MB", "flipped", "k", "G(k)", "S(k)")


class CommandError(RuntimeError):
    """A command of a population failed; its message is the cell's text."""


# ------------------------------------------------------------------ processes
def run(cmd, tree, log_dir, tag):
    """Run ``python -m igl_tubecorr *cmd`` with ``PYTHONPATH=tree``; ``(wall, peak MB)``."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = open(log_dir / f"{tag}.out", "w")  # noqa: SIM115 - closed below
    err_path = log_dir / f"{tag}.err"
    err = open(err_path, "w")  # noqa: SIM115
    t = time.perf_counter()
    try:
        p = subprocess.Popen([sys.executable, "-m", "igl_tubecorr", *map(str, cmd)],
                             env=env, stdout=out, stderr=err, cwd=log_dir)
        _, status, usage = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
    finally:
        out.close()
        err.close()
    wall = time.perf_counter() - t
    if p.returncode != 0:
        lines = [s for s in err_path.read_text(errors="replace").splitlines() if s.strip()]
        raise CommandError(f"{cmd[0]} exit {p.returncode}: {lines[-1][:120] if lines else '?'}")
    return wall, usage.ru_maxrss / 1024.0  # KiB on Linux


# ------------------------------------------------------------------ populations
def sizes(quick):
    return {"demo": 10 if quick else 30, "bones": 6 if quick else 10,
            "bones70k": 4 if quick else 10, "colons": 3 if quick else 5,
            "beams200": 40 if quick else 200}


def prepare_inputs(pop, n, work, tree):
    """Input files of ``pop`` (generated once, with ``tree``); ``(files, options)``."""
    d = work / "inputs" / pop
    if pop == "demo":
        return [], []
    if pop == "colons":
        files = [DATA / c for c in COLONS[:n]]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise CommandError(f"missing {missing[0]}")
        return files, ["--puncture", "--largest-component", "--units", "mm"]
    if not d.is_dir() or not any(d.glob("*.ply")):
        d.mkdir(parents=True, exist_ok=True)
        kind = "beams" if pop == "beams200" else "bones"
        cmd = ["phantoms", kind, "--out", d, "--n", n, "--seed", 0, "--overwrite", "-q"]
        if pop == "bones70k":
            cmd += ["--vertices", 70000]
        run(cmd, tree, d.parent, f"inputs_{pop}")
    files = sorted(d.glob("*.ply"))
    if pop == "beams200":
        return files, ["--jobs", 2]
    return files, ["--puncture"]


def timings_of(folder):
    info = json.loads((folder / "correspondence.json").read_text())
    t = info.get("timings", {})
    levels = sum(float(v) for k, v in t.items() if k.startswith("level"))
    return {"preprocess": t.get("preprocess"), "ends": t.get("ends"),
            "rigid+levels": float(t.get("rigid", 0.0)) + levels, "qc": t.get("qc"),
            "correspond": float(t.get("total", 0.0)) + float(t.get("qc", 0.0))}


def model_figures(folder):
    """``k``, ``G(k)`` and ``S(k)`` (value, se) of the nonrigid model in metrics.json."""
    m = json.loads((folder / "metrics.json").read_text())
    r = m["models"]["nonrigid"]
    v = m.get("verdicts", {}).get("generalization") or m.get("verdicts", {}).get("specificity")
    k = int(v["m"]) if v else int(r["m"][min(2, len(r["m"]) - 1)])
    a = [int(x) for x in r["m"]].index(k)
    out = {"k": k, "evaluate_elapsed": m.get("elapsed")}
    for key, meas in (("G(k)", "generalization"), ("S(k)", "specificity")):
        if meas in r:
            out[key] = (r[meas]["value"][a], r[meas]["se"][a])
    return out


def flipped_ends(folder, truth_dir):
    """Bones whose corresponded head vertex is nearer the foot (``bench_ends.flipped``)."""
    truth = json.loads((truth_dir / "bones.json").read_text())
    by_name = {s["name"]: s for s in truth["shapes"]}
    with np.load(folder / "model.npz") as d:
        aligned, poses = d["aligned"], d["poses"]
        names = [str(x) for x in d["names"]]
    pts = np.einsum("bij,bnj->bni", poses[:, :3, :3], aligned) + poses[:, None, :3, 3]
    heads = np.array([by_name[n]["head"] for n in names])
    feet = np.array([by_name[n]["foot"] for n in names])
    k = int(np.argmin(np.linalg.norm(pts[0] - heads[0], axis=1)))
    return int(sum(np.linalg.norm(pts[i, k] - heads[i]) > np.linalg.norm(pts[i, k] - feet[i])
                   for i in range(len(names))))


def run_population(pop, n, tree, work, tag):
    """One population on one tree: the row's figures (a dict)."""
    logs = work / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    out = work / "runs" / tag
    if out.exists():
        shutil.rmtree(out)
    row = {}
    if pop == "demo":
        wall, peak = run(["demo", "--n", n, "--out", out, "--quiet"], tree, logs, tag)
        row.update(timings_of(out))
        figs = model_figures(out)
        row["evaluate"] = figs.pop("evaluate_elapsed")
        row.update(figs)
        row["whole"], row["peak MB"] = wall, peak
        return row
    files, opts = prepare_inputs(pop, n, work, tree)
    wall, peak = run(["correspond", *files, "--out", out, "-q", *opts], tree, logs, tag)
    row.update(timings_of(out))
    row["whole"], row["peak MB"] = wall, peak
    if pop.startswith("bones"):
        row["flipped"] = flipped_ends(out, work / "inputs" / pop)
    if pop != "beams200":
        wall, peak = run(["evaluate", out, "--quiet", "--no-export"], tree, logs, tag + "_eval")
        row["evaluate"] = wall
        row["whole"] += wall
        row["evaluate MB"] = peak
        row["peak MB"] = max(row["peak MB"], peak)
        row.update(model_figures(out))
    return row


# ------------------------------------------------------------------ tables
def median_row(rows):
    """Per column the median of the repeats' numbers (a failure's text if all failed)."""
    good = [r for r in rows if "error" not in r]
    if not good:
        return {"error": rows[-1]["error"]}
    out = {}
    for c in COLS:
        vals = [r[c] for r in good if r.get(c) is not None]
        if not vals:
            continue
        if isinstance(vals[0], tuple):
            out[c] = tuple(statistics.median(v[i] for v in vals) for i in range(2))
        else:
            out[c] = statistics.median(vals)
    return out


def cell(row, c):
    if "error" in row:
        return row["error"] if c == "whole" else ""
    v = row.get(c)
    if v is None:
        return "–"
    if isinstance(v, tuple):
        return f"{v[0]:.4g} ± {v[1]:.2g}"
    if c in ("flipped", "k"):
        return str(int(v))
    return f"{v:.0f}" if c.endswith("MB") else f"{v:.1f}"


def ratio(a, b, c):
    va, vb = a.get(c), b.get(c)
    if "error" in a or "error" in b or not isinstance(va, (int, float)) or not va:
        return ""
    if not isinstance(vb, (int, float)):
        return ""
    return f"{vb / va:.2f}x"


def table(results, trees, pops):
    head = "| population | tree | " + " | ".join(COLS) + " |"
    lines = [head, "|" + "---|" * (len(COLS) + 2)]
    first = trees[0][0]
    for pop in pops:
        for name, _ in trees:
            row = results.get((pop, name), {"error": "not run"})
            lines.append(f"| {pop} | {name} | " + " | ".join(cell(row, c) for c in COLS) + " |")
        for name, _ in trees[1:]:
            a, b = results.get((pop, first), {}), results.get((pop, name), {})
            cells = [ratio(a, b, c) if c in TIME_COLS + ("peak MB", "evaluate MB") else ""
                     for c in COLS]
            lines.append(f"| {pop} | {name} / {first} | " + " | ".join(cells) + " |")
    return lines


def machine():
    """One line: cores, CPU and Python of this machine."""
    m = _machine.machine()
    return f"{m['nproc']} cores, {m['cpu']}, Python {m['python']}"


def parse_tree(spec):
    name, sep, path = spec.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"--tree wants NAME=PATH; got {spec!r}")
    p = Path(path).resolve()
    if not (p / "igl_tubecorr" / "__init__.py").is_file():
        raise argparse.ArgumentTypeError(f"--tree {spec}: {p} holds no igl_tubecorr package")
    return name, p


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tree", action="append", type=parse_tree, metavar="NAME=PATH",
                    help="a checkout to run (several; default this one as 'this')")
    ap.add_argument("--quick", action="store_true", help="fewer shapes per population")
    ap.add_argument("--only", action="append", choices=POPULATIONS, metavar="POP",
                    help=f"only these populations (several; {', '.join(POPULATIONS)})")
    ap.add_argument("--repeat", type=int, default=1, help="runs per tree (medians; default 1)")
    ap.add_argument("--work", type=Path, default=None, help="working folder (default temporary)")
    ap.add_argument("--keep", action="store_true", help="keep the working folder")
    ap.add_argument("--out", type=Path, default=RESULTS / "stages.md")
    args = ap.parse_args(argv)
    trees = args.tree or [("this", HERE.parent)]
    if len({n for n, _ in trees}) != len(trees):
        ap.error("--tree names must differ")
    pops = [p for p in POPULATIONS if not args.only or p in args.only]
    n_of = sizes(args.quick)
    work = args.work or Path(tempfile.mkdtemp(prefix="tubecorr_stages_"))
    work = work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    load0 = os.getloadavg()
    runs = {}
    try:
        for pop in pops:
            for rep in range(max(1, args.repeat)):
                for name, path in trees:
                    tag = f"{pop}_{name}_{rep}"
                    t = time.perf_counter()
                    try:
                        row = run_population(pop, n_of[pop], path, work, tag)
                    except (CommandError, OSError, KeyError, ValueError, IndexError) as e:
                        row = {"error": f"{type(e).__name__}: {e}"}
                    runs.setdefault((pop, name), []).append(row)
                    print(f"{pop} {name} #{rep}: {time.perf_counter() - t:.0f} s "
                          f"{row.get('error', '')}", file=sys.stderr, flush=True)
            # the table so far, after every population (a long run stopped keeps it)
            write_results(args, argv, trees, pops, n_of, runs, t_start, load0)
    finally:
        if args.work is None and not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    print("\n".join(write_results(args, argv, trees, pops, n_of, runs, t_start, load0)))
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def write_results(args, argv, trees, pops, n_of, runs, t_start, load0):
    """Write ``args.out`` (Markdown) and its ``.json`` from the runs so far; the table."""
    results = {key: median_row(rows) for key, rows in runs.items()}
    done = [p for p in pops if any(k[0] == p for k in runs)]
    lines = table(results, trees, done)
    elapsed = time.perf_counter() - t_start
    md = ["# Per-stage times of whole runs (benchmarks/stages.py)", "",
          f"Command: `python benchmarks/stages.py {' '.join(argv or sys.argv[1:])}`", "",
          "Trees: " + ", ".join(f"`{n}` = {p}" for n, p in trees) + ".", "",
          f"Sizes: {', '.join(f'{p} {n_of[p]}' for p in done)}; medians over "
          f"{max(1, args.repeat)} run(s), trees interleaved. Times in wall seconds, peak "
          "resident memory in MB (largest process or worker). Ratios are tree / first tree "
          "(below 1 is faster).", "", *lines, "",
          f"Machine: {machine()}; load average {load0[0]:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after. The benchmark took {elapsed / 60:.1f} min.", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(md))
    js = {f"{p}|{n}": r for (p, n), r in results.items()}
    args.out.with_suffix(".json").write_text(json.dumps(js, indent=1, default=str))
    return lines


if __name__ == "__main__":
    sys.exit(main())
