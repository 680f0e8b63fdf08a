"""Helpers shared by the tests: generated inputs, small populations, folder builders.

Plain functions and data (no tests, no fixtures); ``tests`` is on the test
path (``pythonpath`` in pyproject.toml), so a test imports them as
``from support.pipeline import varied_population``. Fixtures built on them
live in the ``conftest.py`` files.
"""
