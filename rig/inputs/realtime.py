"""The scenario's ``[realtime]`` table: what the three processes ask Linux for in a real-time run
(docs/realtime.md). Lock-step runs ignore it (they do not depend on timing, and must stay equal to
the one-process simulation count for count).

<!-- snippet: partial -->
```toml
[realtime]
priority = 80      # SCHED_FIFO priority 1..99 of controller, plant and rig_host; 0: normal scheduling
mlock = true       # mlockall(MCL_CURRENT | MCL_FUTURE) in controller and rig_host (the plant: see below)
gc = "off"         # the plant's garbage collector during the run: on | freeze | off
demand = false     # true: what cannot be had stops the run (exit 2); false: said once, run goes on
[realtime.plant]   # per process (controller, plant, host): priority, cpu and mlock override
cpu = 0
mlock = false      # the plant is never locked unless this says true (~20 s in the emulated VM)
```

A real-time run of a scenario without the table uses :data:`DEFAULT` (everything requested, nothing
demanded). Each process gets one ``--rt SPEC`` argument (controller_c/src/rt.h, plant_py/rt.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rig.errors import ConfigError

PROCESSES = ("controller", "plant", "host")
GC_MODES = ("on", "freeze", "off")
PRIO_MAX = 99
CPU_MAX = 1023
_KEYS = ("priority", "mlock", "gc", "demand", *PROCESSES)
_PROC_KEYS = ("priority", "cpu", "mlock")
# The Python plant maps hundreds of MB (numpy, python-can): mlockall faulted it all in for ~20 s in
# the emulated VM before its first frame. It is not locked unless its table asks for it.
_MLOCK_DEFAULT = {"controller": True, "plant": False, "host": True}


@dataclass(frozen=True)
class RealtimeOptions:
    priority: dict[str, int] = field(default_factory=lambda: dict.fromkeys(PROCESSES, 80))
    cpu: dict[str, int] = field(default_factory=dict)  # process -> CPU; absent: not pinned
    mlock: dict[str, bool] = field(default_factory=lambda: dict(_MLOCK_DEFAULT))
    gc: str = "off"
    demand: bool = False

    def spec(self, process: str) -> str | None:
        """The ``--rt`` value for one process, or None when it asks for nothing."""
        items = []
        if self.priority.get(process, 0):
            items.append(f"fifo={self.priority[process]}")
        if self.mlock.get(process, False):
            items.append("mlock")
        if process in self.cpu:
            items.append(f"cpu={self.cpu[process]}")
        if process == "plant" and self.gc != "on":
            items.append(f"gc={self.gc}")
        if items and self.demand:
            items.append("demand")
        return ",".join(items) or None

    def args(self, process: str) -> list[str]:
        s = self.spec(process)
        return [] if s is None else ["--rt", s]


DEFAULT = RealtimeOptions()


def _int(v: Any, lo: int, hi: int, src: str, key: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ConfigError(f"{src}: realtime.{key}: must be an integer {lo}..{hi} (got {v!r})")
    return v


def _bool(v: Any, src: str, key: str) -> bool:
    if not isinstance(v, bool):
        raise ConfigError(f"{src}: realtime.{key}: must be true or false (got {v!r})")
    return v


def _unknown(d: dict[str, Any], allowed: tuple[str, ...], src: str, prefix: str) -> None:
    for k in d:
        if k not in allowed:
            raise ConfigError(f"{src}: {prefix}{k}: unknown key (allowed: {', '.join(allowed)})")


def load_realtime(doc: Any, src: str) -> RealtimeOptions | None:
    """The ``[realtime]`` table of a scenario (None when absent); ConfigError names file and key."""
    if doc is None:
        return None
    if not isinstance(doc, dict):
        raise ConfigError(f"{src}: realtime: must be a table")
    _unknown(doc, _KEYS, src, "realtime.")
    base = _int(doc.get("priority", 80), 0, PRIO_MAX, src, "priority")
    prio = dict.fromkeys(PROCESSES, base)
    cpu: dict[str, int] = {}
    all_mlock = _bool(doc["mlock"], src, "mlock") if "mlock" in doc else None
    mlock = {p: (all_mlock and p != "plant") if all_mlock is not None else d
             for p, d in _MLOCK_DEFAULT.items()}
    for proc in PROCESSES:
        sub = doc.get(proc, {})
        if not isinstance(sub, dict):
            raise ConfigError(f"{src}: realtime.{proc}: must be a table")
        _unknown(sub, _PROC_KEYS, src, f"realtime.{proc}.")
        if "priority" in sub:
            prio[proc] = _int(sub["priority"], 0, PRIO_MAX, src, f"{proc}.priority")
        if "cpu" in sub:
            cpu[proc] = _int(sub["cpu"], 0, CPU_MAX, src, f"{proc}.cpu")
        if "mlock" in sub:
            mlock[proc] = _bool(sub["mlock"], src, f"{proc}.mlock")
    gc = doc.get("gc", "off")
    if gc not in GC_MODES:
        raise ConfigError(f"{src}: realtime.gc: must be one of {', '.join(GC_MODES)} (got {gc!r})")
    return RealtimeOptions(priority=prio, cpu=cpu, mlock=mlock, gc=gc,
                           demand=_bool(doc.get("demand", False), src, "demand"))
