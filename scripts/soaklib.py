"""What the two soaks share (scripts/soak_rt.py, scripts/soak_faults.py): the RSS probe, and a long
run split at the bus as `rig run` splits it in the VM (rig/vmrun.py).

Inside the emulated VM the guest only runs the processes and leaves the raw recording.canlog: ten
minutes are ~400 000 frames, an hour ~2.3 million, and writing the MCAP and scoring them in the
guest (Python there is ~40x slower) would take longer than the soak. ``finish_run`` then records,
extracts and scores the run folder natively: ``python scripts/soak_X.py --finish RUN_DIR``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rig.bus.canif import bring_up_vcan
from rig.bus.execute import Processes, run_bus
from rig.bus.guest import BUS_JSON, bus_record
from rig.bus.plan import plan_case, run_dir
from rig.inputs.case import Case, load_case
from rig.record.provenance import versions
from rig.runner import score_run
from rig.score.result import ScenarioResult
from rig.vmrun import bus_from_folder

SOURCE = "soak_source"  # the generated scenario (and its files), kept in the run folder for --finish
GUEST_JSON = "soak_guest.json"  # what the processes' side measured (RSS) and needs again


def rss_kb(pid: int) -> int | None:
    try:
        for ln in Path(f"/proc/{pid}/status").read_text().splitlines():
            if ln.startswith("VmRSS:"):
                return int(ln.split()[1])
    except OSError:
        return None
    return None


class RssProbe:
    """on_cycle hook: RSS of the named processes at cycle 10 and at the latest cycle all were alive
    (every cycle until the first figures, then once per `every` cycles)."""

    def __init__(self, names: Sequence[str], every: int = 50) -> None:
        self.names = tuple(names)
        self.every = every
        self.first: dict[str, int | None] = {}
        self.last: dict[str, int | None] = {}
        self.cycle = 0

    def __call__(self, k: int, procs: Processes) -> None:
        if k <= self.cycle or (self.first and k % self.every):
            return
        self.cycle = k
        now: dict[str, int | None] = {}
        for name in self.names:
            p = getattr(procs, name)
            now[name] = rss_kb(p.pid) if p is not None and p.poll() is None else None
        if not self.first and k >= 10:
            self.first = now
        if all(v is not None for v in now.values()):
            self.last = now


def source_dir(out_root: Path, name: str) -> Path:
    """A new run folder with its SOURCE folder, where the soak writes its generated scenario."""
    d = run_dir(out_root, name)
    (d / SOURCE).mkdir(parents=True)
    return d


def run_processes(scenario: Path, interface: str, d: Path, probe: RssProbe, meta: dict[str, Any]) -> None:
    """The processes' part in run folder d: recording.canlog, logs, bus.json and GUEST_JSON (meta
    plus the RSS figures)."""
    bring_up_vcan(interface)
    case = load_case(scenario)
    plan = plan_case(case, interface, d, versions=versions())
    t0 = time.monotonic()
    bus = run_bus(plan, on_cycle=probe, record=False)
    (d / BUS_JSON).write_text(json.dumps(bus_record(bus, time.monotonic() - t0)) + "\n")
    meta = {**meta, "interface": interface, "scenario": str(scenario.relative_to(d)),
            "rss": {"first": probe.first, "last": probe.last}}
    (d / GUEST_JSON).write_text(json.dumps(meta) + "\n")


def finish_run(d: Path) -> tuple[Case, ScenarioResult, dict[str, Any]]:
    """The host's part: recording.mcap from the .canlog, extraction and scoring (summary.json)."""
    meta = json.loads((d / GUEST_JSON).read_text())
    case = load_case(d / meta.get("scenario", f"{SOURCE}/soak_faults.toml"))
    plan = plan_case(case, meta["interface"], d, versions=versions())
    t0 = time.monotonic()
    bus, guest_s = bus_from_folder(plan)
    return case, score_run(case, plan, bus, t0, case_s_before=guest_s, report=False), meta


def is_soak_folder(d: Path) -> bool:
    return (d / GUEST_JSON).is_file()


def add_finish_option(ap: argparse.ArgumentParser, what: str) -> None:
    ap.add_argument("--finish", type=Path, metavar="RUN_DIR",
                    help=f"record, score and {what} a run folder the VM left (on the host)")


def finish_folder(ap: argparse.ArgumentParser, d: Path, script: str) -> dict[str, Any]:
    """The soak's GUEST_JSON of run folder d, or exit 2 (argparse) when d is no such run folder."""
    if not is_soak_folder(d):
        ap.error(f"{d}: no {GUEST_JSON} (not a {script} run folder, or the run never ended)")
    meta: dict[str, Any] = json.loads((d / GUEST_JSON).read_text())
    return meta


def in_vm() -> bool:
    return os.environ.get("RIG_IN_VM") == "1"


def finish_hint(script: str, d: Path) -> str:
    return f"{script}: processes done; finish on the host:\n  python scripts/{script}.py --finish {d}"
