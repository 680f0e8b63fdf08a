"""Profile the end stage (``choose_ends``) on the whole meshes of a folder.

    python benchmarks/profile_ends.py DIR [--n N] [--top 25]

Reads ``DIR/*.ply`` (the first ``N``) as the pipeline does for the end stage
(:func:`igl_tubecorr.mesh.closed.load_whole`, not punctured), runs
:func:`igl_tubecorr.correspondence.ends.choose_ends` under cProfile and
prints its wall time, the closest-point queries per phase (a load-free
measure of its work) and the profile's top lines by cumulative time. The
figures of ``benchmarks/results/ends_profile.md`` come from it.
"""

from __future__ import annotations

import argparse
import collections
import cProfile
import glob
import pstats
import sys
import time

import igl_tubecorr._geometry as geometry
from igl_tubecorr.correspondence.ends import choose_ends
from igl_tubecorr.mesh.closed import load_whole

PHASES = ("_synchronize", "_settle_about_axis", "_mean_surface", "symmetric_rms", "_mean_base")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder")
    ap.add_argument("--n", type=int, default=None)
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args()
    files = sorted(glob.glob(f"{args.folder}/*.ply"))[: args.n]
    whole = [load_whole(f)[:2] for f in files]
    queries = collections.Counter()
    real = geometry.SampledSurface.closest

    def counted(self, Q):
        f, names = sys._getframe(1), []
        while f is not None and len(names) < 6:
            names.append(f.f_code.co_name)
            f = f.f_back
        phase = next((n for n in names if n in PHASES), None)
        if phase is None:
            phase = "polish" if "icp" in names and "_align" not in names else "rounds"
        queries[phase] += len(Q)
        return real(self, Q)

    geometry.SampledSurface.closest = counted
    pr = cProfile.Profile()
    t = time.perf_counter()
    pr.enable()
    choose_ends(whole)
    pr.disable()
    print(f"choose_ends on {len(files)} shapes of {len(whole[0][0])} vertices: "
          f"{time.perf_counter() - t:.1f} s; closest-point queries "
          f"{sum(queries.values()):,}: {dict(queries.most_common())}")
    pstats.Stats(pr).sort_stats("cumulative").print_stats(args.top)


if __name__ == "__main__":
    main()
