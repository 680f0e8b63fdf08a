"""The docstring examples of igl_tubecorr.bspline run as tests."""

import doctest

import pytest

from igl_tubecorr.bspline import basis, landmarks, reparam, surface


@pytest.mark.parametrize("module", [basis, landmarks, reparam, surface], ids=lambda m: m.__name__)
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0
    assert result.failed == 0
