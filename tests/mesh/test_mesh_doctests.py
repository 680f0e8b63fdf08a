"""The docstring examples of the mesh stage run as tests."""

import doctest

import pytest

import igl_tubecorr.mesh
import igl_tubecorr.mesh.check
import igl_tubecorr.mesh.load
import igl_tubecorr.mesh.puncturing


@pytest.mark.parametrize(
    "module",
    [
        igl_tubecorr.mesh,
        igl_tubecorr.mesh.check,
        igl_tubecorr.mesh.load,
        igl_tubecorr.mesh.puncturing,
    ],
    ids=lambda m: m.__name__,
)
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0
    assert result.failed == 0
