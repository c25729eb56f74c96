"""Start ``python -m plant_py --serve`` (the suite's long-lived emulator, rig.bus.plantserver).

Kept apart and light (standard library only) so that the VM's executor (rig.bus.guest) can start
the emulator in its very first lines: the emulator's Python start-up, seconds in the emulated
guest, then overlaps the executor's own imports instead of following them.

Without site: rig.vmrun starts the executor with ``python -S`` (no ``site`` processing: the .pth
files of site-packages, an editable install's finder among them, cost ~0.1 s natively and seconds
in the guest; docs/hil.md "Python without site"). Its Python children get ``-S`` too, and
site-packages stays on every ``sys.path`` (after the rest, without its .pth files), so a
third-party import still works.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import IO

from rig.paths import REPO


def python_argv() -> list[str]:
    """The interpreter of a Python child: with -S when this process runs without site."""
    return [sys.executable, "-S"] if sys.flags.no_site else [sys.executable]


def site_packages() -> list[str]:
    """This interpreter's site-packages folders (what ``site`` would have put on sys.path)."""
    import site

    return [p for p in site.getsitepackages() if os.path.isdir(p)]


def add_site_packages() -> None:
    """Without site (-S): site-packages at the end of sys.path, without its .pth files."""
    if sys.flags.no_site:
        sys.path.extend(p for p in site_packages() if p not in sys.path)


def child_env() -> dict[str, str]:
    """The environment of every child: RIG_PARENT_PID makes it arm PR_SET_PDEATHSIG itself at start
    (controller_c/src/lifeline.h, plant_py/lifeline.py), so it gets SIGTERM if the harness dies
    (even by SIGKILL): no strays. Not a preexec_fn, which would make subprocess fork instead of
    vfork (~0.1 s per start in the emulated VM, docs/hil.md)."""
    env = {**os.environ, "RIG_PARENT_PID": str(os.getpid())}
    if sys.flags.no_site:  # a -S child finds site-packages through PYTHONPATH (no .pth files run)
        extra = [p for p in site_packages() if p not in env.get("PYTHONPATH", "").split(os.pathsep)]
        env["PYTHONPATH"] = os.pathsep.join([x for x in (env.get("PYTHONPATH"), *extra) if x])
    return env


def spawn(interface: str, log: Path | None) -> tuple[subprocess.Popen[bytes], IO[bytes] | None]:
    """The emulator's process (pipes for requests and replies; stderr to ``log``) and the log file."""
    fh: IO[bytes] | None = None
    if log is not None:
        log.parent.mkdir(parents=True, exist_ok=True)
        fh = open(log, "ab")  # noqa: SIM115 (closed by PlantServer.close)
    proc = subprocess.Popen([*python_argv(), "-m", "plant_py", "--serve", "--interface", interface],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=fh if fh is not None else subprocess.DEVNULL, cwd=REPO,
                            env=child_env())
    return proc, fh
