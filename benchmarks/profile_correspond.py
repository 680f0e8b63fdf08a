"""Profile a whole ``correspond`` run (cProfile of the main process), per stage.

    python benchmarks/profile_correspond.py demo [--n 30] [--top 40]
    python benchmarks/profile_correspond.py DIR [--jobs 2] [--puncture] [--top 40]

``demo`` corresponds the demo's disks (``make_population("disks", n, seed=0)``,
default options, as ``tubecorr demo`` does); ``DIR`` the ``*.ply`` files of a
folder (e.g. ``tubecorr phantoms beams --n 200``). Prints the wall and CPU
seconds of the run, its ``timings`` (seconds per stage, as in
``correspondence.json``) and the profile's top lines by cumulative time. With
``--jobs`` the per-shape work runs in worker processes, which the profile sees
as waiting (``as_completed``). The figures of
``benchmarks/results/correspond_profile.md`` come from it; on a loaded machine
compare the shares of one run, not the absolute seconds.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import tempfile
import time
from pathlib import Path

from igl_tubecorr.correspondence.pipeline import correspond


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", help="'demo' or a folder of .ply files")
    ap.add_argument("--n", type=int, default=30, help="demo: number of disks")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--puncture", action="store_true")
    ap.add_argument("--top", type=int, default=40)
    a = ap.parse_args(argv)
    if a.what == "demo":
        from igl_tubecorr.phantoms import make_population

        pop = make_population("disks", a.n, seed=0)
        inputs, names = pop.meshes, list(pop.names)
    else:
        inputs, names = sorted(Path(a.what).glob("*.ply")), None
    with tempfile.TemporaryDirectory() as tmp:
        pr = cProfile.Profile()
        t, c = time.perf_counter(), time.process_time()
        pr.enable()
        res = correspond(inputs, names=names, out=Path(tmp) / "run", jobs=a.jobs,
                         puncture=a.puncture)
        pr.disable()
        wall, cpu = time.perf_counter() - t, time.process_time() - c
    print(f"{len(res)} shapes: wall {wall:.1f} s, CPU of the main process {cpu:.1f} s")
    print("timings:", json.dumps({k: round(v, 2) for k, v in res.info["timings"].items()}))
    pstats.Stats(pr).sort_stats("cumulative").print_stats(a.top)


if __name__ == "__main__":
    main()
