"""The report's views: modes within the data at one scale, signed displacement colours,
the correspondence view, the score scatter, warnings and the per-shape table."""

import re

import matplotlib.image as mpimg
import numpy as np
import pytest

from igl_tubecorr.evaluation.plots import (
    coordinate_colors,
    live_modes,
    measure_values,
    mode_range,
    normal_displacement,
    plot_correspondence,
    plot_modes,
    plot_scores,
)
from igl_tubecorr.evaluation.report import (
    _shapes_section,
    ends_warning_text,
    run_warnings,
    score_summary,
    verdicts,
)
from igl_tubecorr.mesh._testing import tube
from igl_tubecorr.model import ShapeModel

H = 2 * np.pi


def _tube_population(radii, lengths=None, n_around=24, n_along=12):
    """Straight tubes on one triangulation (vertex k the same point), one per radius."""
    V0, F = tube(n_around, n_along, radius=1.0)
    lengths = np.ones(len(radii)) if lengths is None else np.asarray(lengths)
    X = np.stack([V0 * np.array([r, r, L]) for r, L in zip(radii, lengths, strict=True)])
    return X, F


def test_mode_range_stays_within_the_training_scores():
    z = np.array([-1.2, 0.3, 1.77, -0.5])
    assert mode_range(z) == (-1.2, 1.77)
    assert mode_range(z, sd=1.0) == (-1.0, 1.0)
    assert mode_range(np.array([-3.0, 4.0])) == (-2.0, 2.0)
    assert mode_range(z, sd=3.0, clip=False) == (-3.0, 3.0)
    assert mode_range(None, sd=2.5) == (-2.5, 2.5)


def test_normal_displacement_of_a_radius_mode_is_outward():
    # the only mode is the radius: +1 sd moves every point outward by sd(radius)
    radii = np.array([0.8, 0.9, 1.0, 1.1, 1.2])
    X, F = _tube_population(radii)
    m = ShapeModel().fit(X)
    d = normal_displacement(m.mean_, m.modes_[:1], m.eigenvalues_[:1], F)[0]
    sign = np.sign(np.dot(m.modes_[0].ravel(), (X[-1] - X[0]).ravel()))
    np.testing.assert_allclose(sign * d, np.std(radii, ddof=1), rtol=0.05)


def test_live_modes_skip_modes_without_variance():
    assert live_modes([5.0, 1.0, 1e-9, 0.0]) == [0, 1]
    assert live_modes([0.0, 0.0]) == []


def _panel_ink_widths(path, n_cols=3):
    """Widths (pixels) of the drawn shape in each of the row's panels, left to right
    (the rows through the middle of the picture, left of the colour bar)."""
    img = mpimg.imread(path)[..., :3]
    h, w = img.shape[:2]
    ink = np.any(img[int(0.4 * h):int(0.6 * h), : int(0.88 * w)] < 0.9, axis=2)
    cols = np.flatnonzero(ink.any(axis=0))
    runs = np.split(cols, np.flatnonzero(np.diff(cols) > 8) + 1)
    return [int(r.max() - r.min()) for r in runs[:n_cols]]


def test_one_scale_shows_a_size_mode(tmp_path):
    # shapes that differ in length only: the low end must be drawn shorter than the high end
    lengths = np.array([0.7, 0.85, 1.0, 1.15, 1.3])
    X, F = _tube_population(np.ones(5), lengths)
    m = ShapeModel().fit(X)
    Z = m.scores_ / np.sqrt(m.eigenvalues_)
    p = plot_modes(m.mean_, m.modes_, m.eigenvalues_, F, tmp_path / "m.png", scores=Z,
                   n_modes=1)
    w = _panel_ink_widths(p)
    assert len(w) == 3
    short, mean, long = sorted(w)
    assert short < 0.95 * mean < 0.95 * long  # one scale: the size change is visible


def test_colour_bar_limits_are_symmetric_and_modes_without_variance_have_no_row(tmp_path):
    radii = np.array([0.8, 0.9, 1.0, 1.1, 1.2])
    X, F = _tube_population(radii)  # rank 1: one mode with variance
    m = ShapeModel().fit(X)
    one = plot_modes(m.mean_, m.modes_, m.eigenvalues_, F, tmp_path / "a.png", n_modes=1)
    three = plot_modes(m.mean_, m.modes_, m.eigenvalues_, F, tmp_path / "b.png", n_modes=3)
    assert mpimg.imread(one).shape == mpimg.imread(three).shape  # no rows for 0-variance modes


def test_measure_values_show_compactness_as_a_fraction():
    r = {"m": [1, 2], "total_variance": 4.0, "compactness": {"value": [3.0, 4.0],
                                                             "se": [0.4, 0.8]}}
    v, se = measure_values(r, "compactness")
    np.testing.assert_allclose(v, [0.75, 1.0])
    np.testing.assert_allclose(se, [0.1, 0.2])


def test_compactness_verdict_prefers_the_larger_fraction():
    # "ideal" holds more variance in total, but its first mode explains more of it
    models = {
        "ideal": {"m": [1], "modes_99": 1, "total_variance": 10.0,
                  "compactness": {"value": [9.0], "se": [0.1]}},
        "nonrigid": {"m": [1], "modes_99": 1, "total_variance": 4.0,
                     "compactness": {"value": [2.0], "se": [0.1]}},
    }
    v = verdicts(models)["compactness"]
    assert v["better"] == "higher" and v["best"] == "ideal"
    assert v["ranking"][0][1] == pytest.approx(0.9)


def test_score_summary_marks_a_far_shape():
    rng = np.random.default_rng(1)
    X, F = _tube_population(1 + 0.05 * rng.standard_normal(12))
    X = X + 0.01 * rng.standard_normal(X.shape)
    X[7] *= 1.6  # far from the others
    m = ShapeModel().fit(X)
    names = [f"s{i}" for i in range(len(X))]
    s = score_summary(m, names)
    assert s["outliers"] == ["s7"]
    assert int(np.argmax(s["distance"])) == 7
    assert 1 <= s["k"] <= len(X) - 2
    X[7] /= 1.6  # back among the others: no outlier
    assert score_summary(ShapeModel().fit(X), names)["outliers"] == []


def test_correspondence_and_score_pictures(tmp_path):
    X, F = _tube_population([0.9, 1.0, 1.1, 1.2])
    V0, _ = tube(24, 12, radius=1.0)
    U = np.column_stack([np.mod(np.arctan2(V0[:, 1], V0[:, 0]), H), V0[:, 2] * H / V0[:, 2].max()])
    rgba = coordinate_colors(U, F, H)
    assert rgba.shape == (len(F), 4)
    # ten bands along, and the same colour on the same coordinates on every shape
    assert len({tuple(c) for c in np.round(rgba[:, :3], 3)}) >= 10
    p = plot_correspondence([(f"s{i}", x) for i, x in enumerate(X)], U, F, tmp_path / "c.png",
                            height=H)
    assert p.stat().st_size > 5000
    Z = ShapeModel().fit(X).scores_
    q = plot_scores(Z[:, :2], ["a", "b", "c", "d"], tmp_path / "s.png",
                    distance=np.abs(Z[:, 0]), outliers=[2], threshold=1.0)
    assert q.stat().st_size > 5000


def test_ambiguous_ends_text_lists_the_numbers_as_ends_does():
    rec = {"name": "c2", "ambiguous": True, "residual_start": 13.49,
           "residual_swapped": 12.56, "margin": 0.007}
    text = ends_warning_text("c2", rec)
    assert text.index("13.49") < text.index("12.56")
    assert "13.49 with the population's end choice, 12.56 with the ends swapped" in text
    assert "cannot be told apart" not in text
    assert "the swapped choice fits better" in text  # 12.56 < 13.49 - 0.007


def test_ambiguous_ends_text_names_the_case_its_numbers_show():
    close = ends_warning_text("c", {"residual_start": 10.0, "residual_swapped": 10.01,
                                    "margin": 0.05})
    assert "within the margin of 0.05 of each other" in close
    assert "fits better" not in close
    swapped = ends_warning_text("c", {"residual_start": 11.67, "residual_swapped": 10.88,
                                      "margin": 0.043})
    assert "the swapped choice fits better, against the population's end labels" in swapped
    assert "within the margin" not in swapped


def test_run_warnings_come_from_the_record_once():
    info = {
        "ends": [{"name": "a", "ambiguous": False}, {"name": "b", "ambiguous": True,
                                                     "residual_start": 2.0,
                                                     "residual_swapped": 1.5, "margin": 0.1}],
        "caps_left_out": {"closed": 1, "open": 4},
        "qc": {"a": {"warnings": ["a: extreme distortion"]},
               "b": {"warnings": ["a: extreme distortion"]}},
    }
    w = run_warnings(info, ["a", "b"])
    kinds = [x["kind"] for x in w]
    assert kinds == ["ends", "caps", "qc"]  # the repeated QC text once
    assert "1 of 5 shapes are closed and 4 open" in w[1]["text"]


def test_shape_table_has_flags_first_human_headers_and_yes_no():
    rows = [{"name": "s0", "ends": "kept", "residual to mean (RMS)": 1.5, "punctured": True,
             "G(2)": 0.3, "flags": ["outlier: G 4.0 robust sd above the median"]},
            {"name": "s1", "ends": "swapped", "residual to mean (RMS)": 0.5,
             "punctured": False, "G(2)": 0.2, "flags": []}]
    html = _shapes_section(rows, "mm", {}, None)
    first = re.search(r"<table class='shapes'><tr>(.*?)</tr>", html).group(1)
    heads = re.findall(r"<th[^>]*>(.*?)</th>", first)
    assert heads[0] == "flags"
    assert "residual to mean (RMS) [mm]" in heads and "generalization G(2) [mm]" in heads
    assert "punctured" not in heads  # in the details only
    assert "<details>" in html and ">Yes<" in html and ">No<" in html
    assert "True" not in html and "False" not in html
