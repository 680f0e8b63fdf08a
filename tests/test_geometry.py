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
