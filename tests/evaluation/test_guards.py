"""The nonrigid-versus-rigid generalization guard (issue 15, item 4)."""
import re

import pytest

from igl_tubecorr.errors import GeneralizationWarning, TubecorrWarning
from igl_tubecorr.evaluation.guards import nonrigid_vs_rigid


def _model(G, se, variances=(0.7, 0.2, 0.06, 0.04)):
    return {"m": [1, 2, 3, 4], "variances": list(variances),
            "generalization": {"value": list(G), "se": list(se)}}


def test_worse_nonrigid_at_m95_warns_with_the_figures():
    # 95 % of the variance needs 3 modes (0.7 + 0.2 + 0.06 = 0.96)
    models = {"nonrigid": _model([3.0, 2.5, 2.2, 2.0], [0.05] * 4),
              "rigid": _model([3.1, 2.4, 1.9, 1.8], [0.05] * 4)}
    with pytest.warns(GeneralizationWarning, match=re.escape(
            "the nonrigid model generalizes worse than the rigid one at 3 modes (95% of its "
            "variance): G(3) = 2.2 mm against 1.9 mm")):
        out = nonrigid_vs_rigid(models, units="mm")
    assert out["m"] == 3 and out["worse"] and out["difference"] == pytest.approx(0.3)
    assert issubclass(GeneralizationWarning, TubecorrWarning)


def test_no_warning_within_the_standard_error_or_when_better(recwarn):
    close = {"nonrigid": _model([3, 2, 1.95, 1.9], [0.1] * 4),
             "rigid": _model([3, 2, 1.9, 1.9], [0.1] * 4)}
    assert nonrigid_vs_rigid(close)["worse"] is False
    better = {"nonrigid": _model([2, 1.5, 1.0, 0.9], [0.01] * 4),
              "rigid": _model([3, 2.5, 2.0, 1.9], [0.01] * 4)}
    assert nonrigid_vs_rigid(better)["worse"] is False
    assert not [w for w in recwarn if issubclass(w.category, GeneralizationWarning)]


def test_m95_is_capped_at_the_modes_evaluated_and_missing_models_give_none():
    models = {"nonrigid": _model([3, 2], [0.1, 0.1], variances=(0.5, 0.3, 0.2)),
              "rigid": _model([3, 2], [0.1, 0.1], variances=(0.5, 0.3, 0.2))}
    models["nonrigid"]["m"] = models["rigid"]["m"] = [1, 2]
    assert nonrigid_vs_rigid(models, warn=False)["m"] == 2
    assert nonrigid_vs_rigid({"nonrigid": models["nonrigid"]}) is None
