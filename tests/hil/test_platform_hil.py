"""HIL tier: a [platform] scenario over the bus (the emulator's C loop applying the platform's loads
at every step, plant_c/platload.c) gives the counts of the in-process simulation (the Python term,
plant_py.platload), cycle for cycle."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rig.runner import run_scenario
from tests.lockstep_diff import assert_matches

REPO = Path(__file__).resolve().parents[2]
BASE = REPO / "scenarios" / "sweeps" / "platform_heave_pitch_base.toml"
pytestmark = pytest.mark.usefixtures("no_strays")


def test_platform_lockstep_bus_run_equals_in_process_simulation(vcan: str, tmp_path: Path) -> None:
    from rig.inputs import scenario
    from rig.sim import closedloop

    res = run_scenario(BASE, vcan, tmp_path, mode="lockstep")
    assert res.error is None, res.error
    assert res.data is not None and res.data.cycles == res.cycles_expected
    ps = res.plant_stats or {}
    assert ps["plant_path"]["path"] == "c-loop", ps["plant_path"]  # plant_c/platload.c at every step
    assert ps["c_loop"]["syncs"] == ps["syncs"] - 1  # every SYNC but the first (the plant's load) in C
    assert ps["platform_load_errors"] == 0
    sim = closedloop.simulate(scenario.load(BASE), law="c", wire=True)
    n = res.data.cycles
    assert_matches(res, "counts", np.asarray(sim.counts)[:n], label="platform lock-step bus run")
