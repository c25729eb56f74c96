"""The shipped platform scenarios (scenarios/platform/) in the one-process simulation: each cockpit
meets its [acceptance.platform] bounds, each cued DOF is found at a delay within the memo's 60 ms,
and every DOF the cue does not move stays within its gated bound (docs/platform.md "Shipped
scenarios"). The bus run gives the same counts as this simulation (the lock-step HIL tier)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from plant_py.platload import PlatformLoad
from rig.inputs import scenario
from rig.report.data import from_sim
from rig.sim import closedloop

REPO = Path(__file__).resolve().parents[2]
FILES = sorted((REPO / "scenarios" / "platform").glob("*.toml"))
# The cued DOFs' R_w where the platform's loads take the memo's design over its R_w criterion
# (docs/platform.md "Shipped scenarios"): reported, not gated; the docs quote these values.
UNGATED_R_W = {"heave": {"heave": 0.111}, "realtime_heave": {"heave": 0.111}, "pitch": {"pitch": 0.122},
               "heave_pitch": {"heave": 0.108, "pitch": 0.096}}


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_the_shipped_platform_scenario_passes_in_the_simulation(path: Path) -> None:
    scn = scenario.load(path)
    rd = from_sim(scn, closedloop.simulate(scn))
    cp = rd.cockpit
    assert cp is not None and cp.error is None
    assert cp.passed, cp.violations
    cued = [d for d in cp.dofs if d.cued]
    assert scn.platform is not None
    bounds = scn.platform.bounds
    assert bounds.delay_max_s == 0.06
    assert cued and all(d.delay_s <= 0.06 + 1e-9 for d in cued)
    if path.stem in UNGATED_R_W:  # reported: docs/platform.md "Shipped scenarios" says why
        assert bounds.R_w_max is None
        assert {d.dof: round(d.R_w, 3) for d in cued} == UNGATED_R_W[path.stem]
    else:
        assert bounds.R_w_max == 0.1 and all(d.R_w < 0.1 for d in cued)
    assert rd.passed  # the run's verdict: the jacks are reported, the cockpit gates


def test_the_loads_are_derived_at_a_share_of_the_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    """The loads are re-derived where a jack moved more than LOAD_MOVE_M since the last derivation
    (docs/platform.md "Re-deriving the loads"): on the shipped lock-step scenarios a share of the
    steps that the docs quote (18-32 %)."""
    made: list[PlatformLoad] = []

    class Counted(PlatformLoad):
        def __init__(self, *args: Any, **kw: Any) -> None:
            super().__init__(*args, **kw)
            made.append(self)

    monkeypatch.setattr(closedloop, "PlatformLoad", Counted)
    shares = {}
    for path in FILES:
        scn = scenario.load(path)
        n = closedloop.simulate(scn).counts.shape[0]
        shares[path.stem] = made[-1].derived / n
        assert made[-1].errors == 0
    assert all(0.18 <= round(x, 2) <= 0.32 for x in shares.values()), shares
