"""The pipeline on real anatomy: the descending colon of five bodies (slow)."""

import numpy as np
import pytest
from support.data import DESCENDING

from igl_tubecorr.correspondence import correspond


@pytest.mark.slow
def test_descending_colon_runs_through(shared_data, tmp_path):
    """About 2 minutes on the 2-core machine (rigid + one nonrigid level)."""
    paths = [shared_data / "gca-colon" / p for p in DESCENDING]
    res = correspond(paths, puncture=True, largest_component=True, levels=1, jobs=2,
                     out=tmp_path / "colon")
    # colliding file stems: every name gets its folder's (_io.output_names, rule 3)
    assert res.names[0] == "EdinGCA_3D_00020_large-intestine-DSJ-SF-"
    assert res.names[2] == "EdinGCA_3D_00090_large_intestine_DSJ-SF-"
    assert len(set(res.names)) == 5
    mdl = res.info["mdl"]
    assert mdl["level_1"] < mdl["rigid"] < mdl["initial"]
    # the point map between two real colons goes there and back
    P = res.shapes[0].V[::40]
    back = res.map_points(1, 0, res.map_points(0, 1, P))
    assert np.abs(back - P).max() < 1e-5  # mm
