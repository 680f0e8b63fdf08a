"""The branch-tip sweep over critical vertices only equals the plain sweep over all."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra

from igl_tubecorr.correspondence import qc
from igl_tubecorr.mesh import load_mesh
from igl_tubecorr.mesh._testing import bent, tube
from igl_tubecorr.parametrization import parametrize


def _plain_tips(V, F, start, end):
    """Reference: the superlevel sweep with a union-find step at every vertex."""
    G = qc._edge_graph(V, F)
    d = dijkstra(G, directed=False, indices=np.asarray(start), min_only=True)
    n = len(V)
    order = np.argsort(-d, kind="stable")
    parent, birth, top = np.arange(n), np.full(n, -np.inf), np.full(n, -1)
    done = np.zeros(n, dtype=bool)
    immortal = np.zeros(n, dtype=bool)
    immortal[end] = True

    def find(x):
        while parent[x] != x:
            x = parent[x]
        return x

    tips = []
    for v in order:
        roots = {find(w) for w in G.indices[G.indptr[v]:G.indptr[v + 1]] if done[w]}
        done[v] = True
        if not roots:
            birth[v], top[v] = (math.inf if immortal[v] else d[v]), v
            continue
        roots = sorted(roots, key=lambda r: -birth[r])
        for r in roots[1:]:
            if np.isfinite(birth[r]):
                tips.append((float(birth[r] - d[v]), int(top[r])))
            parent[r] = roots[0]
        parent[v] = roots[0]
        if immortal[v]:
            birth[roots[0]] = math.inf
    return sorted((t for t in tips if t[0] > 0), reverse=True)[:5]


def _noisy(V, F, amplitude, seed):
    """Radial noise on a tube about the z axis: many small maxima and saddles."""
    rng = np.random.default_rng(seed)
    r = np.linalg.norm(V[:, :2], axis=1, keepdims=True)
    return V + V * np.r_[1.0, 1.0, 0.0] / np.maximum(r, 1e-12) * amplitude * rng.standard_normal(
        (len(V), 1)), F


@pytest.mark.parametrize("make", [
    lambda: _noisy(*tube(n_around=24, n_along=40), 0.05, 0),
    lambda: _noisy(*tube(n_around=32, n_along=50), 0.15, 1),
    lambda: tube(n_around=24, n_along=40, curve=bent(8.0, 3.0)),
])
def test_sweep_over_critical_vertices_equals_the_plain_sweep(make):
    V, F = load_mesh(make())
    p = parametrize(V, F)
    start, end = qc._loops(p.u, p.height)
    fast = qc.branch_tips(V, F, start, end)
    ref = _plain_tips(V, F, start, end)
    assert len(ref) > 0 or len(fast) == 0
    assert [(t["prominence"], t["vertex"]) for t in fast] == ref


def test_noise_makes_critical_vertices_but_few():
    V, F = load_mesh(_noisy(*tube(n_around=32, n_along=50), 0.15, 1))
    p = parametrize(V, F)
    start, end = qc._loops(p.u, p.height)
    G = qc._edge_graph(V, F)
    d = dijkstra(G, directed=False, indices=start, min_only=True)
    rank = np.empty(len(V), dtype=np.int64)
    rank[np.argsort(-d, kind="stable")] = np.arange(len(V))
    special = np.zeros(len(V), dtype=bool)
    special[end] = True
    anchor, crit = qc._sweep_anchors(F, rank, G.indptr, G.indices, special)
    assert np.all(rank[anchor] <= rank)  # an anchor is never later than its vertex
    assert np.all(np.isin(anchor, crit))
    assert len(end) < len(crit) < 0.5 * len(V)
