"""What machine a benchmark ran on, for the results files (shared by the benchmark scripts)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def machine():
    """``{"nproc", "cpu", "python", "load"}`` of this machine (the CPU's model name from
    ``/proc/cpuinfo`` where it exists)."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"nproc": os.cpu_count(), "cpu": cpu, "python": platform.python_version(),
            "load": list(os.getloadavg())}
