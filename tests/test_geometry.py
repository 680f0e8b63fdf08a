import numpy as np

from igl_tubecorr._geometry import barycentric


def test_barycentric_reproduces_points_and_clips():
    rng = np.random.default_rng(0)
    A, B, C = rng.standard_normal((3, 50, 3))
    w = rng.dirichlet([1, 1, 1], size=50)
    P = w[:, :1] * A + w[:, 1:2] * B + w[:, 2:] * C
    np.testing.assert_allclose(barycentric(P, A, B, C), w, atol=1e-9)
    # a point outside the triangle gets clipped, normalized weights
    out = barycentric(A + 2.0 * (B - A), A, B, C)
    assert np.all(out >= 0) and np.allclose(out.sum(axis=1), 1.0)
    # a degenerate triangle does not give NaNs
    assert np.all(np.isfinite(barycentric(A, A, A, A)))


# ---------------------------------------------------------------- the shared homes
import pytest  # noqa: E402

from igl_tubecorr._geometry import (  # noqa: E402
    TWO_PI,
    angle_diff,
    as_mesh,
    face_areas,
    kabsch,
    vertex_areas,
    wrap_angle,
)
from igl_tubecorr.errors import InvalidGeometryError, ParametrizationError  # noqa: E402


def test_wrap_angle_range_and_round_off():
    a = np.array([-1e-17, TWO_PI, -TWO_PI, 7.0, -0.5, 3 * TWO_PI - 1e-15])
    w = wrap_angle(a)
    assert np.all((w >= 0) & (w < TWO_PI))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert float(wrap_angle(TWO_PI)) == 0.0 and np.ndim(wrap_angle(1.0)) == 0


def test_angle_diff_is_the_short_way_round():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-20, 20, (2, 1000))
    d = angle_diff(a, b)
    assert np.all((d > -np.pi) & (d <= np.pi))
    np.testing.assert_allclose(np.exp(1j * d), np.exp(1j * (a - b)), atol=1e-12)
    # small differences are returned exactly; the tie goes to +pi
    assert angle_diff(0.25, 0.5) == 0.25 - 0.5
    assert angle_diff(-np.pi) == np.pi and angle_diff(np.pi) == np.pi


def test_as_mesh_coerces_and_names_the_problem():
    V, F = as_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    assert V.dtype == np.float64 and F.dtype == np.int64 and V.flags.c_contiguous
    with pytest.raises(InvalidGeometryError, match="my mesh: face indices"):
        as_mesh(V, [[0, 1, 3]], what="my mesh")
    with pytest.raises(InvalidGeometryError, match=r"V must be a non-empty \(n, 3\)"):
        as_mesh(np.zeros((3, 2)), F)
    with pytest.raises(InvalidGeometryError, match="F must be a non-empty"):
        as_mesh(V, np.zeros((0, 3)))
    Vn = V.copy()
    Vn[1, 0] = np.nan
    with pytest.raises(InvalidGeometryError, match="NaN"):
        as_mesh(Vn, F)
    assert np.isnan(as_mesh(Vn, F, finite=False)[0]).any()
    with pytest.raises(ParametrizationError):
        as_mesh(V, [[0, 1, 5]], error=ParametrizationError)


def test_vertex_areas_sum_to_the_area_and_match_a_loop():
    rng = np.random.default_rng(1)
    V = rng.standard_normal((30, 3))
    F = rng.integers(0, 30, (60, 3))
    a = vertex_areas(V, F)
    ref = np.zeros(30)
    for f, af in zip(F, face_areas(V, F), strict=True):
        ref[f] += af / 3.0
    np.testing.assert_allclose(a, ref, rtol=1e-12)
    np.testing.assert_allclose(a.sum(), face_areas(V, F).sum(), rtol=1e-12)


def test_kabsch_weighted_batch():
    rng = np.random.default_rng(2)
    S = rng.standard_normal((4, 20, 3))
    q = rng.standard_normal((4, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w_, x, y, z = q.T
    R = np.stack([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w_), 2 * (x * z + y * w_)],
        [2 * (x * y + z * w_), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w_)],
        [2 * (x * z - y * w_), 2 * (y * z + x * w_), 1 - 2 * (x * x + y * y)],
    ]).transpose(2, 0, 1)
    t = rng.standard_normal((4, 3))
    T = np.einsum("bij,bnj->bni", R, S) + t[:, None]
    T[:, 0] += 5.0  # an outlier, with zero weight
    w = np.ones((4, 20))
    w[:, 0] = 0.0
    Rf, tf = kabsch(S, T, w)
    np.testing.assert_allclose(Rf, R, atol=1e-10)
    np.testing.assert_allclose(tf, t, atol=1e-10)
    assert np.allclose(np.linalg.det(kabsch(S[0], -S[0])[0]), 1.0)  # never a reflection


def test_blas_threads_limits_and_restores():
    import threadpoolctl

    from igl_tubecorr._threads import blas_threads, single_threaded_blas

    def counts():
        return [p["num_threads"] for p in threadpoolctl.threadpool_info()
                if p["user_api"] == "blas"]

    before = counts()
    with blas_threads(1):
        assert all(n == 1 for n in counts())
    assert counts() == before
    with blas_threads(None):
        assert counts() == before
    assert single_threaded_blas(counts)() == [1] * len(before)


def test_modes_for_fraction():
    from igl_tubecorr.model import ShapeModel, modes_for_fraction

    lam = np.array([6.0, 3.0, 0.5, 0.5])
    assert [modes_for_fraction(lam, f) for f in (0.5, 0.6, 0.9, 0.95, 1.0, 1.5)] == \
        [1, 1, 2, 3, 4, 4]
    assert modes_for_fraction(np.zeros(3)) == 0
    rng = np.random.default_rng(3)
    m = ShapeModel().fit(rng.standard_normal((8, 10, 3)))
    c = np.cumsum(m.variances_) / m.variances_.sum()
    k = m.n_modes_for(0.9)
    assert c[k - 1] >= 0.9 and (k == 1 or c[k - 2] < 0.9)


def test_convention_tie_breaks_read_tol():
    """The end choice and the u0 = 0 vertex use the named tolerances of ``_tol``."""
    from igl_tubecorr._tol import tol
    from igl_tubecorr.mesh._testing import tube
    from igl_tubecorr.parametrization.harmonic import origin_vertex, tube_loops

    n = 16
    V, F = tube(n, 6)
    ring = np.arange(len(V)) // n
    V = V.copy()
    axis = np.argmax(np.ptp(V, axis=0))
    other = [k for k in range(3) if k != axis]
    V[:, other] *= (1.0 + 0.02 * ring / ring.max())[:, None]  # the last ring is 2% wider
    wide = tube_loops(V, F)[0]
    assert np.all(ring[wide] == ring.max())  # the wider opening is the start
    old = tol.end_tie, tol.origin_tie
    try:
        tol.end_tie = 0.1  # now the 2% is a tie: the loop holding the smaller vertex index
        start = tube_loops(V, F)[0]
        assert np.all(ring[start] == 0)
        k = int(start[5])
        V[k, other] *= 1.0 + 1e-13  # farthest from the centroid, but only by 1e-13
        tol.origin_tie = 0.0
        assert origin_vertex(V, F, start) == k
        tol.origin_tie = 1e-12  # within the tie: the smallest index wins
        assert origin_vertex(V, F, start) == start.min() != k
    finally:
        tol.end_tie, tol.origin_tie = old
