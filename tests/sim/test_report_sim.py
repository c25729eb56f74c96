"""Sim tier: the run figures are also made from the in-process simulation of a scenario."""

from __future__ import annotations

from pathlib import Path

from rig.inputs import scenario
from rig.report.data import from_sim
from rig.report.figures import title_of, write_figures
from rig.sim import closedloop

SCN = Path(__file__).resolve().parents[2] / "scenarios"


def test_figures_from_the_simulation_of_a_fault_scenario(tmp_path: Path) -> None:
    scn = scenario.load(SCN / "fault_injection.toml")
    res = closedloop.simulate(scn)
    rd = from_sim(scn, res)
    assert rd.source == "simulation"
    files = write_figures(rd, tmp_path)
    assert len(files) == 4
    for f in files:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000
    # the scores in the titles are the simulation's own
    t = title_of(rd, 0)
    assert f"{res.scores[0].R_w:.3f}" in t
    # the faulted channels are marked where the scenario puts the faults
    assert rd.fault[:, 1].any() and rd.fault[:, 2].any() and not rd.fault[:, 0].any()
