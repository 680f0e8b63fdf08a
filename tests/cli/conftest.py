"""Fixtures of the CLI tests."""

import pytest


@pytest.fixture(scope="module")
def mesh_files(tube_files):
    """Four varied tubes as PLY files, the inputs of the correspond and convergence runs."""
    return tube_files(4, seed=11)
