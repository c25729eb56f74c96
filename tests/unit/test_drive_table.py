"""The [drive] table of a scenario (rig.inputs.drive): plumbed to the emulator's --profile, checked
against the controller config, every error located."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig.bus.plan import plan_case
from rig.errors import ConfigError
from rig.inputs import scenario
from rig.inputs.case import load_case

pytestmark = pytest.mark.unit
REPO = Path(__file__).resolve().parents[2]
CFG = REPO / "controller_c" / "config"


def _scn(tmp_path: Path, drive: str, controller: str = "cia402_voltage.ini") -> Path:
    p = tmp_path / "s.toml"
    top, tables = (drive, "") if not drive.startswith("[") else ("", drive)
    p.write_text(f'controller = "{CFG / controller}"\nduration_s = 1.0\n{top}'
                 f'[profile]\nkind = "wr1"\n{tables}')
    return p


def test_shipped_cia402_scenarios_plan_the_cia402_emulator(tmp_path: Path) -> None:
    for mode in ("voltage", "cst"):
        case = load_case(REPO / "scenarios" / f"cia402_{mode}_wr1.toml")
        assert case.scenario.drive.profile == "cia402" and case.scenario.drive.mode == mode
        plan = plan_case(case, "vcan0", tmp_path)
        cmd = plan.plant_cmd()
        assert cmd[cmd.index("--profile") + 1] == "cia402"
    rig = plan_case(load_case(REPO / "scenarios" / "nominal_wr1.toml"), "vcan0", tmp_path)
    assert "--profile" not in rig.plant_cmd()  # the rig profile's command line is unchanged


@pytest.mark.parametrize("drive, controller, expected", [
    ('[drive]\nprofile = "canopen"\n', "cia402_voltage.ini", "drive.profile: must be one of rig, cia402"),
    ('[drive]\nprofile = "cia402"\nmode = "csv"\n', "cia402_voltage.ini",
     "drive.mode: must be one of voltage, cst"),
    ('[drive]\nspeed = 1\n', "cia402_voltage.ini", "drive.speed: unknown key"),
    ('[drive]\nmode = "cst"\n', "memo.ini", 'drive.mode: only for profile = "cia402"'),
    ('[drive]\nprofile = "cia402"\nmode = "cst"\n', "cia402_voltage.ini",
     "drive: profile = 'cia402', mode = 'cst', but the controller config"),
    ("", "cia402_voltage.ini", "drive: profile = 'rig'"),
    ('drive = 3\n', "memo.ini", "drive: must be a table"),
])
def test_drive_table_errors(tmp_path: Path, drive: str, controller: str, expected: str) -> None:
    p = _scn(tmp_path, drive, controller)
    with pytest.raises(ConfigError) as e:
        scenario.load(p)
    assert str(e.value).startswith(f"{p}: ") and expected in str(e.value)
