"""The correspondence stages' option objects: validated once, routed to their stage."""

import dataclasses
import json

import numpy as np
import pytest
from support.pipeline import FAST, varied_population

from igl_tubecorr.correspondence import correspond
from igl_tubecorr.correspondence.options import (
    CorrespondOptions,
    LoadOptions,
    NonrigidOptions,
    PreprocessOptions,
    RigidOptions,
    split_options,
)
from igl_tubecorr.errors import OptionError


def test_options_are_frozen_and_normalized():
    o = NonrigidOptions(maxiter=7, rho_grid0=[4.0, 5])
    assert o.maxiter == (7,) and o.cap(1) == 7 and o.cap(3) == 7
    assert o.rho_grid0 == (4, 5)
    assert NonrigidOptions(maxiter=[9, 8]).cap(5) == 8
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.n_p0 = 3
    assert PreprocessOptions(parametrize_options={"b": 1, "a": 2}).parametrize_options == (
        ("a", 2), ("b", 1))
    assert CorrespondOptions(template=[16.0, None], units=" mm ").template == (16, None)
    assert CorrespondOptions(units=" mm ").units == "mm"


@pytest.mark.parametrize("build, message", [
    (lambda: RigidOptions(gtol=0), "gtol must be a number > 0"),
    (lambda: RigidOptions(maxiter=2.5), "maxiter must be a whole number >= 0"),
    (lambda: RigidOptions(n_init=1), "n_init must be a whole number >= 2"),
    (lambda: NonrigidOptions(maxiter=(10, -1)), "one cap per nonrigid level"),
    (lambda: NonrigidOptions(maxiter=()), "one cap per nonrigid level"),
    (lambda: NonrigidOptions(alpha_rho=-1), "alpha_rho must be a number >= 0"),
    (lambda: NonrigidOptions(rho_grid0=(2, 5)), "rho_grid0 must be a pair (m0, m1)"),
    (lambda: LoadOptions(cap_fraction=0.6), "cap_fraction must be a number in (0, 0.5)"),
    (lambda: PreprocessOptions(method="conformal"), "method must be one of"),
    (lambda: PreprocessOptions(height=-1.0), "height must be a number > 0"),
    (lambda: CorrespondOptions(levels=-1), "levels must be a whole number >= 0"),
    (lambda: CorrespondOptions(lambda_c=0.0), "lambda_c must be a positive number"),
    (lambda: CorrespondOptions(n_landmarks=5), "n_landmarks must be a whole number >= 10"),
    (lambda: CorrespondOptions(template=(2, None)), "template needs n_around >= 3"),
    (lambda: CorrespondOptions(units=""), "units must be a non-empty string"),
])
def test_bad_values_name_the_option(build, message):
    with pytest.raises(OptionError, match=message.replace("(", r"\(").replace(")", r"\)")):
        build()


def test_keywords_go_to_their_stage():
    pre, rig, non = split_options({"maxiter": (5, 4), "rigid_maxiter": 3, "alpha_tau": 1e5,
                                   "n_init": 200, "n_p0": 50, "grid": (8, 9), "n_samples": 99})
    assert rig == {"maxiter": 3, "alpha_tau": 1e5, "n_init": 200}
    assert non == {"maxiter": (5, 4), "alpha_tau": 1e5, "n_p0": 50}
    assert pre == {"grid": (8, 9), "n_samples": 99}
    with pytest.raises(OptionError, match="unknown correspondence option 'start_level'"):
        split_options({"start_level": 2})
    o = CorrespondOptions.from_keywords(maxiter=(1600, 800, 400))
    assert o.nonrigid.maxiter == (1600, 800, 400)
    assert o.rigid.maxiter == RigidOptions().maxiter


def test_per_level_maxiter_reaches_the_nonrigid_stage_and_units_are_recorded(tmp_path):
    """``maxiter=(a, b)`` caps the nonrigid levels (it used to reach the rigid stage
    and crash there); ``rigid_maxiter`` caps the rigid stage's L-BFGS runs."""
    meshes = varied_population(3, seed=4)
    kw = {**FAST, "maxiter": (6, 4), "rigid_maxiter": 3}
    res = correspond(meshes, levels=2, template=(16, None), out=tmp_path / "run",
                     units="mm", **kw)
    it = res.info["iterations"]
    assert it["level_1"] <= 6 and it["level_2"] <= 4
    assert max(it["rigid"].values()) <= 3
    info = json.loads((tmp_path / "run" / "correspondence.json").read_text())
    assert info["options"]["units"] == "mm"
    assert info["options"]["optimizer_options"]["maxiter"] == [6, 4]
    assert np.isfinite(info["mdl"]["level_2"])
