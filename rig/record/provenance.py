"""What produced a recording: git commit, package versions, kernel and host (MCAP metadata)."""

from __future__ import annotations

import platform
import subprocess
import sys
from functools import cache

import numpy as np

from rig.paths import REPO


@cache
def _versions() -> dict[str, str]:
    def git(*args: str) -> str:
        try:
            # --no-optional-locks: a status that is killed by the timeout must not leave .git/index.lock
            return subprocess.run(["git", "--no-optional-locks", *args], cwd=REPO, capture_output=True,
                                  text=True, timeout=5).stdout.strip()
        except (OSError, subprocess.TimeoutExpired):
            return "unknown"

    import can
    import cantools
    import mcap

    return {"git_commit": git("rev-parse", "HEAD") or "unknown",
            "git_dirty": str(bool(git("status", "--porcelain"))), "python": sys.version.split()[0],
            "python_can": can.__version__, "cantools": cantools.__version__,
            "mcap": getattr(mcap, "__version__", "unknown"), "numpy": np.__version__,
            "kernel": platform.release(), "host": platform.node()}


def versions() -> dict[str, str]:
    """What produced this run (computed once per process: git is slow inside the VM)."""
    return dict(_versions())
