"""Inside the vcan VM: execute run plans made on the host, and nothing else.

    python -m rig.bus.guest MANIFEST

``rig run`` on a kernel without SocketCAN plans every case on the host (rig.vmrun), writes the
plans to MANIFEST (a pickle: the interface and the list of rig.bus.plan.RunPlan) and boots the VM
with this module as its command. Python runs about 40x slower in the guest (docs/reference.md
§7), so the guest only runs the processes (rig.bus.execute.run_bus, one long-lived plant
emulator for all runs: rig.bus.plantserver) and leaves in each run folder the raw
``recording.canlog``, the process logs and statistics, and ``bus.json`` (what run_bus returned);
the host then writes the MCAP, extracts, scores and reports, natively.

Ctrl-C / SIGTERM stops the current run (its .canlog is kept and bus.json says "interrupted") and
exits 130.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import sys
import time
from pathlib import Path
from typing import Any


def _uptime_s() -> float:
    try:
        return float(Path("/proc/uptime").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return math.nan


_UPTIME_AT_START = _uptime_s()  # guest boot + the interpreter's own start-up, before the imports


def _early_server(argv: list[str]) -> Any:
    """``MANIFEST INTERFACE``: start the served emulator now, before this process's imports (both
    are seconds of Python start-up in the guest; on two vCPUs they overlap)."""
    if len(argv) != 2 or __name__ != "__main__":
        return None
    from rig.bus.plantspawn import spawn

    return spawn(argv[1], Path(argv[0]).parent / "plant_server.log")


_EARLY = _early_server(sys.argv[1:])

from rig.bus.execute import BusRun, run_bus  # noqa: E402
from rig.bus.plan import RunPlan  # noqa: E402
from rig.bus.plantserver import PlantServer  # noqa: E402
from rig.progress import Progress  # noqa: E402

BUS_JSON = "bus.json"


def bus_record(bus: BusRun | None, case_s: float, error: str | None = None,
               interrupted: bool = False) -> dict[str, Any]:
    """What the host needs of a run it did not watch (the rest is in the run folder's files)."""
    if bus is None:
        return {"cycles_done": 0, "wall_s": math.nan, "controller_rc": None, "plant_rc": None,
                "error": error, "interrupted": interrupted, "stages": {}, "case_s": case_s}
    return {"cycles_done": bus.cycles_done, "wall_s": bus.wall_s, "controller_rc": bus.controller_rc,
            "plant_rc": bus.plant_rc, "error": bus.error, "interrupted": bus.interrupted,
            "stages": bus.stages, "case_s": case_s}


def execute(interface: str, plans: list[RunPlan], log_dir: Path, quiet: bool = False,
            early: Any = None) -> int:
    """Run every plan in order; bus.json in each run folder. 0, or 130 when interrupted.

    ``early``: the served emulator already started (``_early_server``) on ``interface``."""
    prog = Progress(quiet=quiet)
    timing: dict[str, Any] = {"uptime_at_start_s": _UPTIME_AT_START,
                              "imports_s": _uptime_s() - _UPTIME_AT_START, "runs": []}
    rc = 0
    with PlantServer(interface, log=log_dir / "plant_server.log") as server:
        if early is not None:
            server.adopt(*early)
        server.start()
        for i, plan in enumerate(plans, 1):
            prog.case(i, len(plans), plan.name)
            t0 = time.monotonic()
            try:
                bus = run_bus(plan, prog, plant_server=server, record=False)
                rec = bus_record(bus, time.monotonic() - t0)
            except KeyboardInterrupt as exc:
                rec = bus_record(None, time.monotonic() - t0, f"interrupted: {exc}", interrupted=True)
                rc = 130
            # written last and renamed into place: the host takes the run up as soon as it appears
            tmp = plan.out_dir / (BUS_JSON + ".tmp")
            tmp.write_text(json.dumps(rec) + "\n")
            os.replace(tmp, plan.out_dir / BUS_JSON)
            timing["runs"].append({"name": plan.name, **rec["stages"], "case_s": rec["case_s"]})
            if rc:
                print("rig: interrupted; processes stopped, recording kept", file=sys.stderr)
                break
        timing["plant_server_starts"] = server.starts
    timing["uptime_at_end_s"] = _uptime_s()
    (log_dir / "guest_timing.json").write_text(json.dumps(timing, indent=1) + "\n")
    return rc


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) not in (1, 2):
        print("usage: python -m rig.bus.guest MANIFEST [INTERFACE]", file=sys.stderr)
        return 2
    manifest = Path(args[0])
    with open(manifest, "rb") as fh:
        job = pickle.load(fh)
    early = _EARLY if argv is None and args[1:] == [job["interface"]] else None
    try:
        return execute(job["interface"], job["plans"], manifest.parent, bool(job.get("quiet")), early)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
