"""The chain of one case: load → plan → run over the bus → extract → score → summary → report.

Each stage is a module of its own (rig.inputs, rig.bus.plan, rig.bus.execute, rig.record.extract,
rig.score); this module only connects them, in that order, so the way from a scenario file to a
scored result runs one direction (docs/architecture.md).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from rig.bus.execute import BusRun, OnCycle, PlantServer, run_bus
from rig.bus.plan import RunPlan, plan_case, run_dir
from rig.inputs.case import Case, load_case
from rig.progress import Progress
from rig.record.extract import extract_cycles
from rig.record.params import summary_timeline
from rig.record.provenance import versions
from rig.score.latency import chain_latency
from rig.score.reaction import check_reaction
from rig.score.result import ScenarioResult, score_cycles, score_platform


def run_case(case: Case, interface: str, out_root: Path, progress: Progress | None = None,
             mode: str | None = None, on_cycle: OnCycle | None = None,
             plant_server: PlantServer | None = None, step_done: bool = True) -> ScenarioResult:
    """Run a loaded case over the bus, score it and write summary.json in its run folder
    (``step_done=False``: the emulator without its lock-step end-of-answer marker)."""
    t0 = time.monotonic()
    plan = plan_case(case, interface, run_dir(out_root, case.name), mode, versions=versions(),
                     step_done=step_done)
    bus = run_bus(plan, progress, on_cycle, plant_server=plant_server)
    return score_run(case, plan, bus, t0)


def score_run(case: Case, plan: RunPlan, bus: BusRun, t0: float,
              case_s_before: float = 0.0, report: bool = True) -> ScenarioResult:
    """Extract, score, summary.json and the run's report of a finished bus run (natively, on the host).

    ``t0``: when this process began the case; ``case_s_before``: time the case spent elsewhere
    before (inside the VM or a lanes child, rig.suite). Stage times go to timing.json in the run folder.
    ``report=False``: no candump log and figures here (rig.suite.collect makes them for the suite at once).
    """
    t1 = time.monotonic()
    data = extract_cycles(bus.frames, plan.node_ids, drive_profile=plan.plant_profile, e2e=plan.e2e)
    channels = score_cycles(case, data) if data.cycles else []
    error = bus.error
    if error is None and data.cycles < case.cycles:
        error = f"only {data.cycles} of {case.cycles} cycles completed"
    res = ScenarioResult(name=case.name, path=case.path, out_dir=plan.out_dir, mode=plan.mode,
                         cycles_expected=case.cycles, cycles_done=data.cycles, wall_s=bus.wall_s,
                         channels=channels, error=error, controller_stats=bus.controller_stats,
                         plant_stats=bus.plant_stats, data=data, dt_s=case.dt_s,
                         bounds=case.scenario.acceptance.bounds,
                         case_s=case_s_before + time.monotonic() - t0,
                         latency=chain_latency(bus.frames, plan.node_ids, case.dt_s, plan.mode,
                                               bus.controller_stats, bus.plant_stats, e2e=plan.e2e),
                         reaction=check_reaction(case, data, bus.controller_stats,
                                                 _gateway_stats(plan.out_dir)),
                         bus=_bus_stats(_gateway_stats(plan.out_dir)),
                         platform=score_platform(case, data) if data.cycles else None,
                         # the controller's changes and the drives' plant changes over SDO (rig
                         # tune, rig load, scheduled events; rig.record.params), by cycle
                         param_timeline=summary_timeline(bus.frames, case.controller,
                                                         case.scenario.plant.channels))
    (plan.out_dir / "summary.json").write_text(json.dumps(res.summary(), indent=2) + "\n")
    t2 = time.monotonic()
    from rig.report.hooks import after_run  # recording.log (candump) and figures

    if report:
        after_run(res)
    stages = {**bus.stages, "extract_score": t2 - t1, "report": time.monotonic() - t2}
    (plan.out_dir / "timing.json").write_text(json.dumps(stages, indent=1) + "\n")
    return res


def _gateway_stats(out_dir: Path) -> dict[str, Any] | None:
    """The gateway's statistics of a run through the bus fault injector (None: no gateway, unreadable)."""
    try:
        obj = json.loads((out_dir / "gateway_stats.json").read_text())
    except (OSError, ValueError):
        return None
    return obj if isinstance(obj, dict) else None


def _bus_stats(gw: dict[str, Any] | None) -> dict[str, Any] | None:
    """The bit-timed bus's section of the gateway's statistics (None: no gateway or an untimed one)."""
    bus = (gw or {}).get("bus")
    return bus if isinstance(bus, dict) else None


def run_scenario(path: Path, interface: str, out_root: Path, progress: Progress | None = None,
                 mode: str | None = None, on_cycle: OnCycle | None = None,
                 plant_server: PlantServer | None = None, step_done: bool = True) -> ScenarioResult:
    """load_case + run_case: one scenario file."""
    return run_case(load_case(path), interface, out_root, progress, mode, on_cycle, plant_server, step_done)
