"""The ambiguous-ends record keeps its numbers in the order its warning gives them."""

import numpy as np

from igl_tubecorr.correspondence.ends import EndChoice


def test_global_gauge_keeps_the_residuals_with_the_population_choice_first():
    c = EndChoice("c2", np.array([[0.0, 0, 0], [0, 0, 1]]), 0, "ambiguous-default",
                  np.array([13.49, 12.56]), 0.007, np.eye(3), np.zeros(3))
    f = c.flipped()
    assert f.start == 1  # the other tip is the start ...
    d = f.to_dict()  # ... but the pairing with the population's ends is the same
    assert (d["residual_start"], d["residual_swapped"]) == (13.49, 12.56)
    assert d["ambiguous"] is True
