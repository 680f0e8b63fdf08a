"""Closed inputs read whole and cut into a tube and two caps (igl_tubecorr.mesh.closed),
and the one check of cap_fraction."""

import re

import numpy as np
import pytest

from igl_tubecorr._cap_fraction import DEFAULT_CAP_FRACTION, check_cap_fraction
from igl_tubecorr.correspondence.options import LoadOptions
from igl_tubecorr.errors import OptionError
from igl_tubecorr.mesh import check_mesh, load_mesh, puncture
from igl_tubecorr.mesh._testing import closed_tube
from igl_tubecorr.mesh.closed import cut_closed, is_closed_genus0, load_whole


def test_load_whole_tells_closed_from_open():
    V0, F0, closed = load_whole(closed_tube())
    assert closed
    V, F = load_mesh(closed_tube(), puncture=True)
    assert not is_closed_genus0(V, F)
    assert load_whole((V, F))[2] is False


def test_cut_closed_is_the_puncture_with_its_caps():
    V0, F0, _ = load_whole(closed_tube())
    V, F, p = cut_closed(V0, F0)
    assert check_mesh(V, F).n_boundary_loops == 2
    assert len(p.caps) == 2
    # the same tube as the plain puncture at the default cap size
    V2, F2 = puncture(V0, F0)
    assert len(V) == len(V2) and len(F) == len(F2)
    # tube and caps partition the input's faces
    assert len(p.F) + sum(len(c.F) for c in p.caps) == len(F0)
    # a larger cap removes more
    _, Fb, _ = cut_closed(V0, F0, cap_fraction=2 * DEFAULT_CAP_FRACTION)
    assert len(Fb) < len(F)


@pytest.mark.parametrize("bad", [0.0, 0.5, -1, "x", float("nan")])
def test_one_check_of_cap_fraction(bad):
    msg = "cap_fraction must be a number in (0, 0.5): the cap radius as a fraction of the "
    with pytest.raises(OptionError, match=re.escape(msg)):
        check_cap_fraction(bad)
    with pytest.raises(OptionError, match=re.escape(msg)):
        LoadOptions(puncture=True, cap_fraction=bad)
    with pytest.raises(OptionError, match=re.escape("--cap-fraction must be a number")):
        check_cap_fraction(bad, name="--cap-fraction")


def test_one_default_of_cap_fraction():
    import inspect

    from igl_tubecorr.correspondence.options import CorrespondOptions
    from igl_tubecorr.correspondence.pipeline import correspond
    from igl_tubecorr.mesh.puncturing import puncture as punct

    assert LoadOptions().cap_fraction == DEFAULT_CAP_FRACTION
    for fn in (correspond, CorrespondOptions.from_keywords, punct, cut_closed):
        assert inspect.signature(fn).parameters["cap_fraction"].default is DEFAULT_CAP_FRACTION
    assert np.isclose(check_cap_fraction("0.1"), 0.1)
