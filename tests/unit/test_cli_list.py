"""`rig list`: every shipped scenario, each folder, the acceptance set marked."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig import cli

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parents[2]


def test_list_shows_every_scenario_and_marks_the_acceptance_set(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    lines = {ln[2:].split(":", 1)[0]: ln[0] for ln in out.splitlines() if ln[:2] in ("* ", "  ")}
    scen = REPO / "scenarios"
    expected = {str(f.relative_to(REPO)) for f in scen.rglob("*.toml")
                if "sweeps" not in f.relative_to(scen).parts}
    assert set(lines) == expected
    assert lines["scenarios/bus/bus_1M_wr1.toml"] == "*"
    assert lines["scenarios/bus/bus_125k_wr1.toml"] == " "
    assert "invalid" not in out
    accepted = [ln.split("#")[0].strip() for ln in (scen / "acceptance.txt").read_text().splitlines()]
    marked = {k for k, v in lines.items() if v == "*"}
    assert marked == {f"scenarios/{a}" for a in accepted if a}
