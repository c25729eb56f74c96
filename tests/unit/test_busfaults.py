"""The [bus] table (rig.inputs.busfaults): located errors (file, line, key; exit 2), its
translation into the gateway's config, and the gateway binary's own config errors (exit 2,
FILE:LINE: key) and its translation round trip (the config it is given parses)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from rig.bus.gateway import drive_side
from rig.errors import ConfigError
from rig.inputs import scenario
from rig.inputs.case import load_case

REPO = Path(__file__).resolve().parents[2]
HEAD = f'name = "t"\ncontroller = "{REPO}/controller_c/config/faults.ini"\n[profile]\nkind = "wr1"\n'


def _write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(HEAD + body)
    return p


@pytest.mark.parametrize("body, where", [
    ('[[bus.faults]]\nkind = "smash"\n', ":6: bus.faults[0].kind: must be one of"),
    ('[[bus.faults]]\nkind = "drop"\n\n[[bus.faults]]\nkind = "drop"\nids = [0x800]\n',
     ":10: bus.faults[1].ids:"),
    ('[[bus.faults]]\nkind = "delay"\n', ":5: bus.faults[0]: delay_cycles: missing"),
    ('[[bus.faults]]\nkind = "drop"\nbits = 3\n', ":7: bus.faults[0].bits: only for"),
    ('[[bus.faults]]\nkind = "babble"\nbabble_id = 1\n', ":5: bus.faults[0].dir: must be c2d or d2c"),
    ('[[bus.faults]]\nkind = "drop"\nprob = 1.5\n', ":7: bus.faults[0].prob: must be a number in [0, 1]"),
    ('[[bus.faults]]\nkind = "drop"\nt_s = 1\ncycle = 3\n', ":8: bus.faults[0].cycle: give t_s or cycle"),
    ('[[bus.faults]]\nkind = "drop"\nwhen = 3\n', ":7: bus.faults[0].when: unknown key"),
    ('[[bus.faults]]\nkind = "corrupt_dlc"\n', ": bus.faults[0]: dlc: missing"),
    ('[bus]\ngateway = "yes"\n', ": bus.gateway: must be true or false"),
    ('[bus]\nlanes = 2\n', ": bus.lanes: unknown key"),
])
def test_located_errors(tmp_path: Path, body: str, where: str) -> None:
    with pytest.raises(ConfigError) as exc:
        scenario.load(_write(tmp_path, body))
    assert str(exc.value).startswith(str(tmp_path / "s.toml")) and where in str(exc.value), str(exc.value)


def test_no_bus_table_no_gateway(tmp_path: Path) -> None:
    assert scenario.load(_write(tmp_path, "")).bus is None
    assert scenario.load(_write(tmp_path, "[bus]\ngateway = false\n")).bus is None


def test_translation(tmp_path: Path) -> None:
    body = ('[[bus.faults]]\nkind = "drop"\ndir = "d2c"\nids = [0x182]\ncycle = 51\ncycles = 10\ncount = 3\n'
            '[[bus.faults]]\nkind = "delay"\nt_s = 1.5\nduration_s = 0.5\ndelay_cycles = 2\n')
    case = load_case(_write(tmp_path, body))
    from rig.bus.plan import gateway_config_of

    text = gateway_config_of(case)
    assert text is not None
    lines = [ln for ln in text.splitlines() if not ln.startswith("#")]
    assert lines == ["clock dt_us=20000", "exempt 0x281,0x282,0x283,0x284", "marker 0x170",
                     "fault kind=drop dir=d2c start_us=1000000 end_us=1200000 ids=0x182 count=3",
                     "fault kind=delay dir=both start_us=1500000 end_us=2000000 delay_syncs=2"]


def test_drive_side() -> None:
    assert drive_side("vcan0") == "vcan1" and drive_side("vcan9") == "vcan10"
    with pytest.raises(ConfigError):
        drive_side("can0")


def _gateway(c_build: Path, cfg: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(c_build / "gateway"), "--ctrl", "nosuchcan7", "--drive", "nosuchcan8",
                           "--config", str(cfg)], capture_output=True, text=True, timeout=20)


def test_gateway_config_error_is_located(c_build: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "gw.cfg"
    cfg.write_text("clock dt_us=20000\nfault kind=drop prob=7\n")
    r = _gateway(c_build, cfg)
    assert r.returncode == 2 and r.stderr.startswith(f"gateway: {cfg}:2: prob: must be in [0, 1]"), r.stderr
    r = subprocess.run([str(c_build / "gateway"), "--ctrl", "x"], capture_output=True, text=True, timeout=20)
    assert r.returncode == 2 and "required" in r.stderr


def test_every_shipped_translation_parses_in_the_gateway(c_build: Path, tmp_path: Path) -> None:
    """The harness's translation of every gw_* scenario is accepted by the C parser: it then fails
    only at the (missing) interface, exit 1, not at the config."""
    from rig.bus.plan import gateway_config_of

    for path in sorted((REPO / "scenarios" / "faults").glob("gw_*.toml")):
        text = gateway_config_of(load_case(path))
        assert text is not None, path
        cfg = tmp_path / f"{path.stem}.cfg"
        cfg.write_text(text)
        r = _gateway(c_build, cfg)
        assert r.returncode == 1 and "nosuchcan7" in r.stderr, (path, r.stderr)
