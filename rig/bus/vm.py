"""Run a command inside a virtme-ng guest that has vcan (docs/reference.md §7).

This machine's kernel has no SocketCAN. Debian's ``linux-image-amd64`` ships
``vcan.ko``; virtme-ng boots that kernel over the host's own filesystem under
QEMU software emulation (KVM hangs here), so the guest sees the same Python,
packages and repository. The host filesystem is read-only in the guest except
for the folders passed as ``--rwdir``; the guest's exit status is the
command's.

    python -m rig.bus.vm [--rwdir DIR] -- COMMAND [ARGS...]
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import os
import re
import select
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from rig.errors import RigError
from rig.paths import REPO

IN_VM_ENV = "RIG_IN_VM"
# Variables worth carrying into the guest (the guest starts with a bare environment).
_PASS_ENV = ("CI", "ACTUATOR_BUILD_DIR", "ACTUATOR_LAW_LIB", "RIG_REQUIRE_HIL", "PYTEST_ADDOPTS",
             "OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "TERM")


def in_vm() -> bool:
    return os.environ.get(IN_VM_ENV) == "1"


def _kver(path: str) -> tuple[int, ...]:
    return tuple(int(x) for x in re.findall(r"\d+", Path(path).name))


def find_guest_kernel() -> Path:
    """Newest /boot/vmlinuz-* whose modules include vcan."""
    for kernel in sorted(glob.glob("/boot/vmlinuz-*"), key=_kver, reverse=True):
        ver = Path(kernel).name.removeprefix("vmlinuz-")
        if glob.glob(f"/lib/modules/{ver}/kernel/drivers/net/can/vcan.ko*"):
            return Path(kernel)
    raise RigError("no guest kernel with vcan found in /boot (install Debian's linux-image-amd64: "
                   "scripts/setup.sh does it)")


def guest_script(argv: list[str], interfaces: list[str], cwd: Path) -> str:
    """The shell script the guest runs: bring up vcan, then exec the command with the host's PATH."""
    py_bin = str(Path(sys.executable).parent)
    env = [f"export {k}={shlex.quote(os.environ[k])}" for k in _PASS_ENV if k in os.environ]
    lines = [
        "set -e",
        "modprobe vcan",
        *[f"ip link add dev {shlex.quote(i)} type vcan && ip link set up {shlex.quote(i)}"
          for i in interfaces],
        f"export PATH={shlex.quote(py_bin)}:$PATH",
        f"export {IN_VM_ENV}=1 PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 HOME=/tmp",
        *env,
        f"cd {shlex.quote(str(cwd))}",
        "set +e",
        " ".join(shlex.quote(a) for a in argv),
        "rc=$?",
        "echo \"[rig.bus.vm] guest command exited with status $rc\" >&2",
        "exit $rc",
    ]
    return "\n".join(lines)


def run_in_vm(argv: list[str], rwdirs: list[Path] | None = None, interfaces: list[str] | None = None,
              cpus: int = 2, memory: str = "2G", timeout_s: float | None = None) -> int:
    """Boot the guest, run argv inside it with vcan up, return its exit status."""
    vng = shutil.which("vng")
    if vng is None:
        cand = Path(sys.executable).parent / "vng"
        if not cand.exists():
            raise RigError("virtme-ng (vng) is not installed: run scripts/setup.sh")
        vng = str(cand)
    if shutil.which("qemu-system-x86_64") is None:
        raise RigError("qemu-system-x86_64 is not installed: run scripts/setup.sh")
    kernel = find_guest_kernel()
    dirs = [Path(d).resolve() for d in (rwdirs or [REPO])]
    for d in dirs:
        d.mkdir(parents=True, exist_ok=True)
    # --force-9p: vng otherwise tries virtiofsd twice (3 s of back-off each) and falls back to 9p,
    # which is what it gets here anyway.
    cmd = [vng, "--run", str(kernel), "--disable-kvm", "--force-9p", "--user", "root", "--cpus", str(cpus),
           "--memory", memory]
    for d in dirs:
        cmd += ["--rwdir", str(d)]
    cmd += ["--exec", guest_script(argv, interfaces or ["vcan0"], Path.cwd())]
    print(f"[rig.bus.vm] no SocketCAN on this kernel: booting {kernel.name} under QEMU (software emulation, "
          f"~20-30 s) with vcan, to run: {' '.join(argv)}", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    # vng needs a standard input (it fails without one, as under CI): give it /dev/null. Its output
    # is copied through a pipe: QEMU reopens its standard output, which would write over a log file
    # from its start instead of appending to it.
    deadline = None if timeout_s is None else t0 + timeout_s
    out = sys.stdout.buffer
    with open(os.devnull, "rb") as devnull:
        # Own process group: a timeout or Ctrl-C ends vng *and* its QEMU child.
        proc = subprocess.Popen(cmd, stdin=devnull, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                start_new_session=True)
        assert proc.stdout is not None
        try:
            while True:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise RigError(f"VM run timed out after {timeout_s} s")
                ready, _, _ = select.select([proc.stdout], [], [], 1.0 if left is None else min(left, 1.0))
                if not ready:
                    continue
                chunk = os.read(proc.stdout.fileno(), 65536)
                if not chunk:
                    break
                out.write(chunk)
                out.flush()
            proc.wait()
        finally:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)  # QEMU, if vng left it behind
            proc.stdout.close()
    print(f"[rig.bus.vm] guest finished in {time.monotonic() - t0:.1f} s with status {proc.returncode}",
          file=sys.stderr, flush=True)
    return proc.returncode


def main(args: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rig.bus.vm", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rwdir", action="append", type=Path, help="host folder writable in the guest "
                    "(repeatable; default: the repository)")
    ap.add_argument("--interface", action="append", help="vcan interface to create (default vcan0)")
    ap.add_argument("--cpus", type=int, default=2)
    ap.add_argument("--memory", default="2G")
    ap.add_argument("--timeout-s", type=float, default=None)
    ap.add_argument("command", nargs=argparse.REMAINDER)
    ns = ap.parse_args(args)
    argv = ns.command[1:] if ns.command[:1] == ["--"] else ns.command
    if not argv:
        ap.error("no command given (use: python -m rig.bus.vm -- COMMAND ...)")
    signal.signal(signal.SIGTERM, _terminated)  # run_in_vm's cleanup must run: no QEMU left behind
    try:
        return run_in_vm(argv, ns.rwdir, ns.interface, ns.cpus, ns.memory, ns.timeout_s)
    except RigError as exc:
        print(f"rig.bus.vm: {exc}", file=sys.stderr)
        return 1
    except _Terminated:
        print("rig.bus.vm: terminated (SIGTERM); the guest was stopped", file=sys.stderr)
        return 143


class _Terminated(Exception):
    """SIGTERM arrived: unwinds through run_in_vm's finally, which kills the guest's process group."""


def _terminated(_signum: int, _frame: object) -> None:
    raise _Terminated()


if __name__ == "__main__":
    sys.exit(main())
