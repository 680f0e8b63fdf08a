"""How errors name options: the Python keyword, or the CLI flag inside a command."""

from __future__ import annotations

import contextlib
import contextvars

__all__ = [
    "cli_option_names",
    "option_name",
]


_CLI_NAMES = contextvars.ContextVar("tubecorr_cli_option_names", default=False)


@contextlib.contextmanager
def cli_option_names():
    """Within the block, errors name options as the command line spells them
    (``--overwrite``), not as Python keywords (``overwrite=True``)."""
    token = _CLI_NAMES.set(True)
    try:
        yield
    finally:
        _CLI_NAMES.reset(token)


def option_name(name):
    """``"overwrite"`` -> ``"--overwrite"`` (CLI) or ``"overwrite=True"`` (Python);
    ``"out"`` -> ``"--out"`` or ``"out"``."""
    if _CLI_NAMES.get():
        return f"--{name.replace('_', '-')}"
    return name if name == "out" else f"{name}=True"
