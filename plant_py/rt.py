"""Real time for the plant process (docs/realtime.md): the same ``--rt SPEC`` as the C programs
(controller_c/src/rt.h) plus garbage-collector control.

SPEC is a comma-separated list: ``fifo=N`` (SCHED_FIFO at priority 1..99, ``os.sched_setscheduler``),
``mlock`` (``mlockall(MCL_CURRENT | MCL_FUTURE)`` through ctypes), ``cpu=N`` (``os.sched_setaffinity``),
``gc=on|freeze|off`` (``freeze``: collect, then ``gc.freeze()`` so the collector never scans what
start-up made; ``off``: the same, and ``gc.disable()`` for the run), and ``demand``. A trailing
``!`` makes one item demanded (``fifo=80!``); ``demand`` makes every item demanded. What is
requested and cannot be had is said once, on one line, and the plant goes on; what is demanded
and cannot be had is exit 2.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import resource
import sys
from dataclasses import dataclass, field
from typing import Any

from plant_py.errors import PlantError

PRIO_MIN, PRIO_MAX = 1, 99
CPU_MAX = 1023
GC_MODES = ("on", "freeze", "off")
_MCL_CURRENT, _MCL_FUTURE = 1, 2


@dataclass(frozen=True)
class RtOptions:
    fifo: int = 0  # 0: not asked
    mlock: bool = False
    cpu: int | None = None
    gc: str = "on"
    demanded: frozenset[str] = frozenset()  # of "fifo", "mlock", "cpu", "gc"


@dataclass
class RtState:
    asked: RtOptions
    fifo: int = 0
    mlock: bool = False
    cpu: int | None = None
    gc: str = "on"
    missing: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        a = self.asked
        asked = {"fifo": a.fifo, "mlock": a.mlock, "cpu": -1 if a.cpu is None else a.cpu, "gc": a.gc}
        return {"asked": asked,
                "fifo": self.fifo, "mlock": self.mlock, "cpu": -1 if self.cpu is None else self.cpu,
                "gc": self.gc, "missing": "; ".join(self.missing)}


def _int(text: str, lo: int, hi: int, what: str) -> int:
    if not text.isdigit() or not lo <= int(text) <= hi:
        raise PlantError(f"--rt: {what} must be an integer {lo}..{hi}, got {text!r}", field="rt")
    return int(text)


def parse(spec: str) -> RtOptions:
    """RtOptions from SPEC (``off`` or empty: nothing asked). PlantError names the bad item."""
    fifo, mlock, cpu, gcm = 0, False, None, "on"
    demanded: set[str] = set()
    if spec in ("", "off"):
        return RtOptions()
    for raw in spec.split(","):
        item = raw[:-1] if raw.endswith("!") else raw
        name, _, value = item.partition("=")
        if raw.endswith("!"):
            demanded.add(name)
        if item == "demand":
            demanded |= {"fifo", "mlock", "cpu", "gc"}
        elif item == "mlock":
            mlock = True
        elif name == "fifo" and value:
            fifo = _int(value, PRIO_MIN, PRIO_MAX, "fifo: SCHED_FIFO priority")
        elif name == "cpu" and value:
            cpu = _int(value, 0, CPU_MAX, "cpu: a CPU number")
        elif name == "gc" and value in GC_MODES:
            gcm = value
        else:
            raise PlantError(f"--rt: unknown item {raw!r} (expected fifo=N, mlock, cpu=N, "
                             f"gc={'|'.join(GC_MODES)}, each with an optional '!', or demand)", field="rt")
    return RtOptions(fifo, mlock, cpu, gcm, frozenset(demanded & {"fifo", "mlock", "cpu", "gc"}))


def _cpus() -> str:
    try:
        return ",".join(str(c) for c in sorted(os.sched_getaffinity(0)))
    except OSError:
        return "unknown"


def _apply_cpu(cpu: int, st: RtState) -> str | None:
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError as exc:
        return f"CPU affinity {cpu} (CPU {cpu} does not exist or is not available; available: {_cpus()}: " \
               f"{exc.strerror})"
    st.cpu = cpu
    return None


def _apply_mlock(st: RtState) -> str | None:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        e = ctypes.get_errno()
        lim = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
        kb = -1 if lim == resource.RLIM_INFINITY else lim // 1024
        return f"mlockall ({os.strerror(e)}: needs root, CAP_IPC_LOCK or a larger RLIMIT_MEMLOCK ({kb} kB))"
    st.mlock = True
    return None


def _apply_fifo(prio: int, st: RtState) -> str | None:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except OSError as exc:
        lim = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        return (f"SCHED_FIFO {prio} ({exc.strerror}: needs root, CAP_SYS_NICE or RLIMIT_RTPRIO >= {prio} "
                f"(it is {-1 if lim == resource.RLIM_INFINITY else lim}))")
    st.fifo = prio
    return None


def apply_gc(mode: str) -> None:
    """Collect once, then freeze (and for ``off`` disable) the collector: no pause in the loop."""
    if mode == "on":
        return
    gc.collect()
    gc.freeze()
    if mode == "off":
        gc.disable()


def apply(opts: RtOptions, prog: str = "plant_py") -> tuple[RtState, str | None]:
    """Apply opts to this process: (state, None), or (state, message) when something demanded failed.

    Requested items that fail are printed once on stderr; the caller prints the message and exits 2.
    """
    st = RtState(asked=opts)
    failed: list[str] = []
    steps = [("cpu", opts.cpu is not None, lambda: _apply_cpu(opts.cpu or 0, st)),
             ("mlock", opts.mlock, lambda: _apply_mlock(st)),
             ("fifo", opts.fifo > 0, lambda: _apply_fifo(opts.fifo, st))]
    for name, asked, step in steps:
        if asked:
            why = step()
            if why is not None:
                st.missing.append(why)
                if name in opts.demanded:
                    failed.append(why)
    apply_gc(opts.gc)
    st.gc = opts.gc
    if failed:
        return st, f"{prog}: real time: demanded but could not get: {'; '.join(st.missing)}"
    if st.missing:
        print(f"{prog}: real time: could not get {'; '.join(st.missing)}; going on without", file=sys.stderr,
              flush=True)
    return st, None
