"""Process start cost: subprocess.Popen with a preexec_fn (fork + exec) against without (vfork + exec).

    python bench/bench_spawn.py [--starts 50] [--ballast-mb 0,100]

The harness starts three children per scenario (rig_host, the controller, and the emulator or
gateway when not served). It used to pass ``preexec_fn`` (prctl(PR_SET_PDEATHSIG) in the child),
which makes CPython's subprocess fork() the harness instead of vfork(): fork copies the page
tables of the whole harness, so its cost grows with the harness's memory, and under QEMU's
software MMU (the VM, docs/reference.md §7) every copied page costs much more. Now the children
arm the death signal themselves (RIG_PARENT_PID, controller_c/src/lifeline.h, plant_py/lifeline.py).

Each start is timed from the call of Popen to its return (the child has exec'd: what the harness
waits for), the child being the controller's ``--help`` (one of our binaries, it exits at once),
with the harness's arguments: cwd, environment, stdout and stderr to a file. ``--ballast-mb``
grows this process's resident memory first (touched pages) to show how the fork's cost grows
with the parent's size. Prints median and p90 per start, both ways, and their difference.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from rig.paths import BUILD_DIR  # noqa: E402


def _die_with_parent() -> None:  # the harness's old preexec_fn
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)


def _times(cmd: list[str], n: int, preexec: bool, log: Path) -> list[float]:
    out = []
    env = {**os.environ, "RIG_PARENT_PID": str(os.getpid())}
    for _ in range(n):
        with open(log, "wb") as fh:
            t0 = time.perf_counter()
            p = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO, env=env,
                                 preexec_fn=_die_with_parent if preexec else None)
            t_spawn = time.perf_counter() - t0
            p.wait()
        out.append(t_spawn)
    return out


def _ms(xs: list[float]) -> str:
    q = statistics.quantiles(xs, n=10)[-1] if len(xs) >= 2 else xs[0]
    return f"median {1e3 * statistics.median(xs):7.3f} ms  p90 {1e3 * q:7.3f} ms"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else "")
    ap.add_argument("--starts", type=int, default=50, help="starts per variant (default 50)")
    ap.add_argument("--ballast-mb", default="0,100", help="parent memory to add first, MB, comma list")
    args = ap.parse_args()
    exe = BUILD_DIR / "actuator_controller"
    if not exe.exists():
        print(f"{exe} not found: build controller_c first", file=sys.stderr)
        return 2
    cmd = [str(exe), "--help"]
    print(f"Popen -> return (the child's fork/vfork + exec), {args.starts} starts each, {exe.name} --help")
    ballast: list[bytearray] = []
    with tempfile.TemporaryDirectory() as tmp:
        for mb in (int(x) for x in args.ballast_mb.split(",")):
            have = sum(len(b) for b in ballast) >> 20
            if mb > have:
                b = bytearray(mb - have << 20)
                for i in range(0, len(b), 4096):
                    b[i] = 1  # touch every page: resident, its page-table entry exists
                ballast.append(b)
            log = Path(tmp) / "child.log"
            _times(cmd, 3, True, log)  # warm up both paths
            _times(cmd, 3, False, log)
            with_fn = _times(cmd, args.starts, True, log)
            without = _times(cmd, args.starts, False, log)
            gain = statistics.median(with_fn) - statistics.median(without)
            print(f"  parent +{mb:4d} MB  preexec_fn (fork):  {_ms(with_fn)}")
            print(f"  parent +{mb:4d} MB  no preexec (vfork): {_ms(without)}   "
                  f"saved per start {1e3 * gain:.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
