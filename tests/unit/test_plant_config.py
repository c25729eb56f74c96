"""plant_py.config: the [plant] table of a scenario."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from plant_py import ChannelParams, PlantError
from plant_py.config import load_plant_file, load_plant_section

EV = "[[plant.events]]\nt_s = 1\nchannel = 1\n"
FA = "[[plant.faults]]\n"
GOOD = """
[plant]
J_kgm2 = 5e-3
integrator = "rk4"
[plant.ch2]
ks_Nm_rad = 0
[[plant.events]]
t_s = 3.0
channel = 1
set = { load_Nm = 0.5, Tr_Nm = 0.25 }
[[plant.events]]
t_s = 1
channel = "all"
set = { counts_per_rev = 1000 }
[[plant.faults]]
kind = "encoder_glitch"
channel = 2
t_s = 2.0
duration_s = 0.1
counts = 50
[[plant.faults]]
kind = "silence"
t_s = 4
duration_s = 1
"""


def test_good_section() -> None:
    cfg = load_plant_section(tomllib.loads(GOOD)["plant"], "s.toml")
    assert cfg.integrator == "rk4"
    assert cfg.channels[0] == ChannelParams(J_kgm2=5e-3)
    assert cfg.channels[1] == ChannelParams(J_kgm2=5e-3, ks_Nm_rad=0.0)
    assert isinstance(cfg.channels[1].ks_Nm_rad, float)
    assert [e.t_s for e in cfg.events] == [1.0, 3.0]  # sorted by time
    assert cfg.events[0].channels == (1, 2, 3, 4) and cfg.events[1].changes == {"load_Nm": 0.5, "Tr_Nm": 0.25}
    f = cfg.faults[0]
    assert (f.kind, f.channels, f.t_s, f.duration_s, f.counts) == ("encoder_glitch", (2,), 2.0, 0.1, 50)
    assert cfg.faults[1].channels == (1, 2, 3, 4)
    assert f.active(2.0) and f.active(2.08) and not f.active(2.1) and not f.active(1.98)


def test_empty_is_defaults() -> None:
    cfg = load_plant_section({}, "s.toml")
    assert cfg.channels == (ChannelParams(),) * 4 and cfg.integrator == "exact"
    assert not cfg.events and not cfg.faults


@pytest.mark.parametrize("toml, msg", [
    ("[plant.ch2]\nJ_kgm2 = -1", "s.toml: plant.ch2.J_kgm2: must be > 0"),
    ("[plant]\nJ_kgm2 = 0", "s.toml: plant.J_kgm2: must be > 0"),
    ("[plant]\nmass = 1", "s.toml: plant.mass: unknown key"),
    ("[plant.ch5]\nJ_kgm2 = 1", "plant.ch5: unknown key"),
    ("[plant.ch1]\nfoo = 1", "plant.ch1.foo: unknown key"),
    ("[plant]\nTs_Nm = '0.2'", "plant.Ts_Nm: must be a number"),
    ("[plant]\nTs_Nm = true", "plant.Ts_Nm: must be a number"),
    ("[plant]\ncounts_per_rev = 600.5", "plant.counts_per_rev: must be an integer"),
    ("[plant]\nTr_Nm = 0.3", "plant.Tr_Nm: must be <= Ts_Nm"),
    ("[plant]\nks_Nm_rad = nan", "plant.ks_Nm_rad: must be finite"),
    ("[plant]\nintegrator = 'euler'", "plant.integrator: must be one of exact, rk4"),
    ("[plant]\nch1 = 3", "plant.ch1: must be a table"),
    ("[[plant.events]]\nt_s = 1\nchannel = 5\nset = {J_kgm2 = 1}", "plant.events[0].channel: must be 1..4"),
    ("[[plant.events]]\nt_s = -1\nchannel = 1\nset = {J_kgm2 = 1}", "plant.events[0].t_s: must be >= 0"),
    ("[[plant.events]]\nt_s = 1\nchannel = 1", "plant.events[0].set: missing"),
    (EV + "set = {}", "plant.events[0].set: must be a non-empty"),
    (EV + "set = {x = 1}", "plant.events[0].set.x: unknown key"),
    (EV + "set = {J_kgm2 = -1}", "plant.events[0].set.J_kgm2: must be > 0"),
    (EV + "set = {Tr_Nm = 0.3}", "plant.events[0].set.Tr_Nm: must be <= Ts"),
    (EV + "when = 2\nset = {J_kgm2 = 1}", "plant.events[0].when: unknown key"),
    (FA + "kind = 'explode'\nt_s = 1\nduration_s = 1", "plant.faults[0].kind: must be one of"),
    (FA + "kind = 'silence'\nt_s = 1\nduration_s = 0", "plant.faults[0].duration_s: must be > 0"),
    (FA + "kind = 'silence'\nt_s = 1", "plant.faults[0].duration_s: missing"),
    (FA + "kind = 'encoder_glitch'\nt_s = 1\nduration_s = 1", "plant.faults[0].counts: missing"),
    (FA + "kind = 'silence'\nt_s = 1\nduration_s = 1\ncounts = 3", "plant.faults[0].counts: only"),
    (FA + "kind = 'silence'\nchannel = 0\nt_s = 1\nduration_s = 1", "plant.faults[0].channel"),
    ("[plant]\nevents = 3", "plant.events: must be an array"),
])
def test_errors_name_the_key(toml: str, msg: str) -> None:
    with pytest.raises(PlantError) as ei:
        load_plant_section(tomllib.loads(toml).get("plant", {}), "s.toml")
    assert str(ei.value).startswith("s.toml: ") and msg in str(ei.value), str(ei.value)


def test_file_loader(tmp_path: Path) -> None:
    p = tmp_path / "scn.toml"
    p.write_text("[controller]\nanything = 1\n" + GOOD)  # other tables belong to the rig
    assert load_plant_file(p).integrator == "rk4"
    p.write_text("[plant\n")
    with pytest.raises(PlantError, match="not valid TOML"):
        load_plant_file(p)
    with pytest.raises(PlantError, match="cannot read"):
        load_plant_file(tmp_path / "missing.toml")
