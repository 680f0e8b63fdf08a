"""Tests of what makes the evaluation fast without changing its results: the fits'
shared setup and warm start over m, and the surfaces drawn as flat triangles."""

import numpy as np

from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.evaluation._geometry import MeshTarget
from igl_tubecorr.evaluation.fitting import _fit, _FitSetup
from igl_tubecorr.evaluation.plots import _add_flat_triangles, pyplot
from igl_tubecorr.model import ShapeModel

H = 2 * np.pi


def _tube(U, a=0.0, c=0.0):
    """An elliptic, bent tube on the template ``U``, widened by ``a``, stretched by ``c``."""
    s = U[:, 1] / H
    return np.column_stack([(1.0 + a) * np.cos(U[:, 0]) + 0.8 * s**2,
                            (0.7 + a) * np.sin(U[:, 0]), (3.0 + c) * s])


def _population():
    U, F = cylinder_template(H, n_around=24, n_along=9)
    rng = np.random.default_rng(4)
    X = np.stack([_tube(U, a, c) for a, c in rng.normal(0, [0.1, 0.4], (7, 2))])
    return U, F, X


def test_fit_started_at_previous_state_equals_fit_started_fresh():
    """A fit over m + 1 modes warm-started from the fit over m with its final state
    (``start``) and a shared setup gives bitwise the result of the same fit that
    evaluates its starting surface itself and builds its own setup."""
    U, F, X = _population()
    model = ShapeModel().fit(X[1:])
    target = MeshTarget(_tube(U, 0.05, -0.3), F, n_points=600, rng=0)
    sd = np.sqrt(model.eigenvalues_)
    setup = _FitSetup(F, len(U), target)
    b1, pose1, _, err1, state = _fit(model.mean_, model.modes_[:1], sd[:1], F, target,
                                     setup=setup, with_state=True)
    assert err1 > 0
    fresh = _fit(model.mean_, model.modes_[:2], sd[:2], F, target, pose=pose1, b=b1)
    reused = _fit(model.mean_, model.modes_[:2], sd[:2], F, target, pose=pose1, b=b1,
                  setup=setup, start=state)
    np.testing.assert_array_equal(fresh[0], reused[0])
    np.testing.assert_array_equal(fresh[1], reused[1])
    assert fresh[3] == reused[3]
    # and the second mode helps: the error goes down
    assert fresh[3] < err1


def test_fit_setup_of_another_target_is_not_used():
    """A setup built for another target is rebuilt, not silently reused."""
    U, F, X = _population()
    model = ShapeModel().fit(X)
    t1 = MeshTarget(_tube(U, 0.05), F, n_points=400, rng=0)
    t2 = MeshTarget(_tube(U, -0.05, 0.5), F, n_points=400, rng=1)
    sd = np.sqrt(model.eigenvalues_[:2])
    own = _fit(model.mean_, model.modes_[:2], sd, F, t2)
    other = _fit(model.mean_, model.modes_[:2], sd, F, t2, setup=_FitSetup(F, len(U), t1))
    assert own[3] == other[3]


def test_flat_triangles_drawn_in_order_in_their_colours(tmp_path):
    """The later of two overlapping triangles is on top, each in its own flat colour, and
    the axis limits stay the caller's."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(2, 2))
    tri = np.array([[[0, 0], [1, 0], [0, 1]], [[0.2, 0.2], [1, 0.2], [0.2, 1]]], dtype=float)
    rgba = np.array([[1.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 1.0]])
    ax.set_xlim(-0.5, 1.5)
    ax.set_ylim(-0.5, 1.5)
    _add_flat_triangles(ax, tri, rgba)
    assert ax.get_xlim() == (-0.5, 1.5) and ax.get_ylim() == (-0.5, 1.5)
    ax.set_axis_off()
    fig.subplots_adjust(0, 0, 1, 1)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    plt.close(fig)

    def pixel(x, y):  # data coordinates -> the image's row and column
        h, w = img.shape[:2]
        return img[int(round((1.5 - y) / 2.0 * (h - 1))), int(round((x + 0.5) / 2.0 * (w - 1)))]

    np.testing.assert_array_equal(pixel(0.1, 0.1), [255, 0, 0])  # the first only
    np.testing.assert_array_equal(pixel(0.35, 0.35), [0, 0, 255])  # both: the second on top
    np.testing.assert_array_equal(pixel(1.3, 1.3), [255, 255, 255])  # neither
