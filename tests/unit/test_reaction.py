"""A fault's expected reaction as acceptance bounds: the [acceptance.reaction] parser
(rig.inputs.reaction: located errors, exit 2) and its check (rig.score.reaction) on synthetic
per-cycle data, including reactions that must FAIL; the result in the text table, summary.json,
the JUnit and the HTML report; scenarios without the table unchanged."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from rig.errors import ConfigError
from rig.inputs import scenario
from rig.inputs.case import Case, load_case
from rig.inputs.reaction import fault_instant
from rig.score.reaction import check_reaction

REPO = Path(__file__).resolve().parents[2]
FAULTS = REPO / "scenarios" / "faults"
HEAD = (f'name = "t"\ncontroller = "{REPO}/controller_c/config/faults.ini"\nduration_s = 3.0\n'
        '[profile]\nkind = "wr1"\n')
BUS = '[[bus.faults]]\nkind = "drop"\ndir = "d2c"\nids = [0x182]\ncycle = 51\ncycles = 10\n'


def _case(tmp_path: Path, body: str, faults: str = BUS) -> Case:
    p = tmp_path / "s.toml"
    p.write_text(HEAD + faults + body)
    return load_case(p)


RT, ST = "[acceptance.reaction]\n", "[acceptance.reaction.stats]\n"


@pytest.mark.parametrize("body, key", [
    (RT + "smash = 1\n", "smash: unknown key"),
    (RT + "channels = [5]\n", "channels: must be a list of channel"),
    (RT + "channels = [0]\n", "channels:"),
    (RT + "channels = [2, 2]\n", "channels: a channel is listed twice"),
    (RT + "within_cycles = -1\n", "within_cycles: must be an integer >= 1"),
    (RT + "within_cycles = 2.5\n", "within_cycles:"),
    (RT + "fault_cycle = -3\n", "fault_cycle: must be an integer >= 1"),
    (RT + "channels = [2]\nhealthy = [2]\n", "healthy: channel 2"),
    (RT + "channel_faults = [0, 1]\n", "channel_faults: must be a list of 4"),
    (RT + "restarts = [0, -1, 0, 0]\n", "restarts:"),
    (RT + "u_max_V = 0\n", "u_max_V: must be a number > 0"),
    (RT + "injected = 1\n", "injected: must be true or false"),
    (ST + "bogus = { min = 1 }\n", "stats.bogus: unknown statistic"),
    (ST + "unknown_ids = { channel = 1, max = 0 }\n",
     "stats.unknown_ids.channel: unknown_ids is one count"),
    (ST + "late_feedback = { channel = 9, min = 1 }\n",
     "stats.late_feedback.channel: must be a channel number"),
    (ST + "late_feedback = { min = -1 }\n",
     "stats.late_feedback.min: must be an integer >= 0"),
    (ST + "late_feedback = { min = 3, max = 1 }\n", "stats.late_feedback: min 3 > max 1"),
    (ST + "late_feedback = { channel = 2 }\n", "stats.late_feedback: give min, max or both"),
    (ST + "late_feedback = { chanel = 2, min = 1 }\n", "stats.late_feedback.chanel: unknown key"),
    (ST + "late_feedback = 3\n", "stats.late_feedback: must be a table"),
    ("[acceptance]\nreaction = 3\n", ": must be a table"),
    (RT + "bus = 3\n", "bus: must be a table of bus nodes"),
    ("[acceptance.reaction.bus]\nplant = { busoffs = { min = 1 } }\n", "bus.plant: unknown bus node"),
    ("[acceptance.reaction.bus]\ndrive = { crashes = { min = 1 } }\n", "bus.drive.crashes: unknown counter"),
    ("[acceptance.reaction.bus]\ndrive = { busoffs = 1 }\n", "bus.drive.busoffs: must be a table of min"),
    ("[acceptance.reaction.bus]\ndrive = { busoffs = { min = 2, max = 1 } }\n",
     "bus.drive.busoffs: min 2 > max 1"),
    ("[acceptance.reaction.bus]\ndrive = { state = \"off\" }\n", "bus.drive.state: must be one of"),
    (ST + "\"can_errors.lost\" = { min = 1 }\n", "stats.can_errors.lost: unknown statistic"),
])
def test_bad_reaction_tables_are_located_errors(tmp_path: Path, body: str, key: str) -> None:
    with pytest.raises(ConfigError) as ei:
        _case(tmp_path, body)
    want = f"{tmp_path / 's.toml'}: acceptance.reaction" + ("" if key.startswith(":") else ".") + key
    assert want in str(ei.value), str(ei.value)


def test_reacting_channels_need_a_fault_instant(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"acceptance\.reaction\.fault_cycle: missing"):
        _case(tmp_path, "[acceptance.reaction]\nchannels = [2]\n", faults="")
    c = _case(tmp_path, "[acceptance.reaction]\nchannels = [2]\nfault_cycle = 20\n", faults="")
    assert fault_instant(c.scenario, c.dt_s) == 20
    assert _case(tmp_path, "[acceptance.reaction]\nhealthy = [1]\n", faults="").scenario.acceptance.reaction


def test_bad_reaction_is_exit_2_from_rig_run(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(HEAD + BUS + "[acceptance.reaction]\nwithin_cycles = -2\n")
    r = subprocess.run([sys.executable, "-m", "rig.cli", "run", str(p)], capture_output=True, text=True,
                       cwd=REPO, timeout=60)
    assert r.returncode == 2, r.stderr
    assert f"{p}: acceptance.reaction.within_cycles: must be an integer >= 1" in r.stderr
    assert "Traceback" not in r.stderr and "booting" not in r.stderr


def test_fault_instant_from_the_windows(tmp_path: Path) -> None:
    bus_t = '[[bus.faults]]\nkind = "drop"\nt_s = 1.5\nduration_s = 0.1\n'
    plant = '[[plant.faults]]\nkind = "drop_feedback"\nchannel = 2\nt_s = 1.0\nduration_s = 0.2\n'
    body = "[acceptance.reaction]\nchannels = [2]\n"
    assert fault_instant(_case(tmp_path, body).scenario, 0.02) == 51  # cycle = 51
    assert fault_instant(_case(tmp_path, body, bus_t).scenario, 0.02) == 76  # t 1.5 s: cycle 76
    assert fault_instant(_case(tmp_path, body, plant + bus_t).scenario, 0.02) == 51  # the earliest
    assert fault_instant(_case(tmp_path, body + "fault_cycle = 60\n").scenario, 0.02) == 60


def test_shipped_fault_scenarios_carry_the_reactions() -> None:
    exp = {"gw_drop_ch2": (2,), "gw_delay_ch2": (2,), "gw_corrupt_dlc_ch2": (2,), "fb_drop_ch2": (2,),
           "gw_link_down": (1, 2, 3, 4), "fb_silence_ch2": (2,)}
    for name, chans in exp.items():
        scn = scenario.load(FAULTS / f"{name}.toml")
        assert scn.acceptance.reaction is not None and scn.acceptance.reaction.channels == chans, name
        assert scn.acceptance.reaction.within_cycles == 3
        assert fault_instant(scn, 0.02) == 51
    assert scenario.load(REPO / "scenarios" / "nominal_wr1.toml").acceptance.reaction is None


def test_shipped_bus_error_scenarios_carry_their_reactions() -> None:
    """The three error-state entries of the matrix (docs/faults.md rows 22-24): their fault instant
    is the [[bus.errors]] window's start (cycle 101), and what each must and must not do."""
    bus = REPO / "scenarios" / "bus"
    react = {n: scenario.load(bus / f"bus_err_{n}.toml") for n in ("passive_drive", "busoff_drive",
                                                                    "busoff_controller")}
    for scn in react.values():
        assert fault_instant(scn, 0.02) == 101 and scn.acceptance.reaction is not None
    r = react["passive_drive"].acceptance.reaction
    assert r is not None and r.channels == ()
    assert {b.name for b in r.stats} == {"emcy_frames", "can_errors.busoff"}
    assert {(b.node, b.name) for b in r.bus} >= {("drive", "passives"), ("drive", "busoffs")}
    r = react["busoff_drive"].acceptance.reaction
    assert r is not None and r.channels == ()  # supervision not gated in real time (the file says why)
    assert react["busoff_drive"].bus is not None and react["busoff_drive"].bus.restart_ms == 200
    assert ("drive2", "busoffs") in {(b.node, b.name) for b in r.bus}
    r = react["busoff_controller"].acceptance.reaction
    assert r is not None and {b.name for b in r.stats} >= {"can_errors.busoff", "can_errors.restarted"}


@dataclass
class _Data:
    u_V: np.ndarray

    @property
    def cycles(self) -> int:
        return int(self.u_V.shape[0])


def _u(zero_at: dict[int, int], n: int = 150) -> np.ndarray:
    """[n, 4] commands of 5 V; channel ch 0 V from row zero_at[ch] for 10 rows."""
    u = np.full((n, 4), 5.0)
    for ch, row in zero_at.items():
        u[row:row + 10, ch - 1] = 0.0
    return u


def _stats(faults: list[int], **kw: object) -> dict[str, object]:
    sup = {"channel_faults": faults, "restarts": list(faults), "faulted_cycles": [0] * 4,
           "fb_rejected": [0] * 4, "hb_timeouts": [0] * 4}
    base: dict[str, object] = {"supervision": sup, "late_feedback": [0, 0, 0, 0], "unknown_ids": 0,
                               "missing_feedback": [0, 0, 0, 0], "stale_frames": 0, "malformed_frames": 0}
    return {**base, **kw}


GW = {"hits": {"drop": 10}}
TABLE = RT + "channels = [2]\nwithin_cycles = 3\nhealthy = [1, 3, 4]\nchannel_faults = [0, 1, 0, 0]\n"


def test_reaction_within_the_bound_passes(tmp_path: Path) -> None:
    case = _case(tmp_path, TABLE)
    res = check_reaction(case, _Data(_u({2: 50 + 3})), _stats([0, 1, 0, 0]), GW)
    assert res is not None and res.passed, res.violations
    assert res.reactions == {2: 3} and res.fault_cycle == 51
    assert "ch2: 0 V 3 cycles (60 ms) after the fault at cycle 51" in res.lines
    assert res.summary()["reactions"] == {"ch2": {"cycles": 3, "ms": 60.0}}


def test_reaction_4_cycles_against_a_bound_of_3_fails(tmp_path: Path) -> None:
    case = _case(tmp_path, TABLE)
    res = check_reaction(case, _Data(_u({2: 50 + 4})), _stats([0, 1, 0, 0]), GW)
    assert res is not None and not res.passed
    assert res.violations == ("ch2: 0 V 4 cycles after the fault at cycle 51 > 3",)


@pytest.mark.parametrize("u, stats, gw, bad", [
    (_u({}), _stats([0, 1, 0, 0]), GW, "ch2: no 0 V command after the fault at cycle 51"),
    (_u({2: 50}), _stats([0, 1, 0, 0]), GW, "ch2: already 0 V at the fault cycle 51"),
    (_u({2: 52}), _stats([1, 1, 0, 0]), GW, "ch1: faulted 1 times (must not react)"),
    (_u({2: 52}), _stats([0, 2, 0, 0]), GW, "channel_faults [0, 2, 0, 0] != [0, 1, 0, 0]"),
    (_u({2: 52}), None, GW, "the controller's supervision statistics are missing"),
    (_u({2: 52}), _stats([0, 1, 0, 0]), {"hits": {"drop": 0}}, "the gateway hit no frame with the fault"),
    (_u({2: 52}), _stats([0, 1, 0, 0]), None, "the gateway's statistics are missing"),
    (_u({2: 52})[:40], _stats([0, 1, 0, 0]), GW, "ch2: the run ended before the fault at cycle 51"),
])
def test_reaction_failures(tmp_path: Path, u: np.ndarray, stats: dict | None, gw: dict | None,
                           bad: str) -> None:
    res = check_reaction(_case(tmp_path, TABLE), _Data(u), stats, gw)
    assert res is not None and not res.passed
    assert any(v.startswith(bad) for v in res.violations), res.violations


def test_command_beyond_the_limit_fails(tmp_path: Path) -> None:
    u = _u({2: 52})
    u[70, 3] = 47.5
    res = check_reaction(_case(tmp_path, TABLE), _Data(u), _stats([0, 1, 0, 0]), GW)
    assert res is not None and res.violations == ("ch4: |u| 47.500 V beyond the limit 47 V",)
    res = check_reaction(_case(tmp_path, TABLE + "u_max_V = 50\n"), _Data(u), _stats([0, 1, 0, 0]), GW)
    assert res is not None and res.passed


def test_statistic_bounds(tmp_path: Path) -> None:
    body = ("[acceptance.reaction]\nhealthy = [1, 2, 3, 4]\n[acceptance.reaction.stats]\n"
            "late_feedback = { channel = 2, min = 3 }\nunknown_ids = { max = 0 }\n"
            "missing_feedback = { max = 1 }\nfb_rejected = { channel = 2, min = 1, max = 2 }\n")
    case = _case(tmp_path, body)
    ok = _stats([0] * 4, late_feedback=[0, 10, 0, 0], missing_feedback=[1, 0, 1, 0])
    ok["supervision"]["fb_rejected"] = [0, 2, 0, 0]  # type: ignore[index]
    res = check_reaction(case, _Data(_u({})), ok, GW)
    assert res is not None and res.passed, res.violations
    assert "late_feedback[ch2] = 10 (bound [3, ])" in res.lines
    assert "unknown_ids = 0 (bound [, 0])" in res.lines
    bad = {**ok, "late_feedback": [0, 2, 0, 0], "unknown_ids": 7, "missing_feedback": [0, 0, 2, 0]}
    res = check_reaction(case, _Data(_u({})), bad, GW)
    assert res is not None and set(res.violations) == {
        "late_feedback[ch2] = 2 outside [3, ]", "unknown_ids = 7 outside [, 0]",
        "missing_feedback = [0, 0, 2, 0] outside [, 1]"}
    res = check_reaction(case, _Data(_u({})), {k: v for k, v in ok.items() if k != "unknown_ids"}, GW)
    assert res is not None
    assert res.violations == ("unknown_ids: not in the controller's statistics (got None)",)


def test_bus_node_and_can_error_bounds(tmp_path: Path) -> None:
    """[acceptance.reaction.bus] against the gateway's bus.nodes, and the controller's can_errors by
    their dotted names: within the bounds passes, outside (or missing) fails, each named."""
    body = ("[acceptance.reaction]\nhealthy = [1, 2, 3, 4]\n[acceptance.reaction.stats]\n"
            "\"can_errors.busoff\" = { min = 1 }\n\"can_errors.restarted\" = { min = 1, max = 1 }\n"
            "[acceptance.reaction.bus]\ncontroller = { busoffs = { min = 1, max = 1 }, state = \"active\" }\n"
            "drive = { tx_errors = { max = 0 } }\n")
    case = _case(tmp_path, body)
    ctl = {**_stats([0] * 4), "can_errors": {"busoff": 1, "restarted": 1}}
    nodes = [{"node": 0, "state": "active", "busoffs": 1, "tx_errors": 32},
             {"node": 1, "state": "active", "busoffs": 0, "tx_errors": 0}]
    gw = {**GW, "bus": {"nodes": nodes}}
    res = check_reaction(case, _Data(_u({})), ctl, gw)
    assert res is not None and res.passed, res.violations
    assert "bus controller busoffs = 1 (bound [1, 1])" in res.lines
    assert "can_errors.busoff = 1 (bound [1, ])" in res.lines
    nodes[0] = {**nodes[0], "state": "bus-off", "busoffs": 2}
    nodes[1] = {**nodes[1], "tx_errors": 3}
    res = check_reaction(case, _Data(_u({})), {**ctl, "can_errors": {"busoff": 0, "restarted": 1}}, gw)
    assert res is not None and set(res.violations) == {
        "bus controller busoffs = 2 outside [1, 1]", "bus controller state bus-off != active",
        "bus drive tx_errors = 3 outside [, 0]", "can_errors.busoff = 0 outside [1, ]"}
    res = check_reaction(case, _Data(_u({})), ctl, GW)  # no bus statistics at all
    assert res is not None and "the gateway's bus statistics are missing" in res.violations[0]


def test_a_failed_reaction_fails_the_scenario_in_every_report(tmp_path: Path) -> None:
    from rig.report.html import write_html
    from rig.report.junit import junit_tree
    from rig.report.suite import cases_from_results, failure_lines
    from rig.score.metrics import Score
    from rig.score.report import format_table
    from rig.score.result import ChannelResult, ScenarioResult

    case = _case(tmp_path, TABLE)
    s = Score(R_w=0.05, R_wdot=0.2, delay_s=0.02, l=1, N=150)
    chans = [ChannelResult(c, s, "truth", c != 2, [], None) for c in range(1, 5)]
    res = ScenarioResult(name="t", path=case.path, out_dir=tmp_path, mode="lockstep", cycles_expected=150,
                         cycles_done=150, wall_s=1.0, channels=chans, error=None, controller_stats=None,
                         plant_stats=None)
    assert res.passed and "reaction" not in res.summary()  # no table: as before
    res = replace(res, reaction=check_reaction(case, _Data(_u({2: 54})), _stats([0, 1, 0, 0]), GW))
    assert not res.passed
    text = format_table(res)
    assert ": FAIL" in text.splitlines()[0]
    assert "ch2: 0 V 4 cycles (80 ms) after the fault at cycle 51" in text
    assert "FAIL: ch2: 0 V 4 cycles after the fault at cycle 51 > 3" in text
    summ = json.loads(json.dumps(res.summary()))
    assert summ["passed"] is False and summ["reaction"]["reactions"]["ch2"] == {"cycles": 4, "ms": 80.0}
    cases = cases_from_results([res])
    assert "reaction: ch2: 0 V 4 cycles after the fault at cycle 51 > 3" in failure_lines(cases[0])
    tree = junit_tree(cases)
    assert tree.get("failures") == "1"
    props = {p.get("name"): p.get("value") for p in tree.iter("property")}
    assert props["reaction.ch2.cycles"] == "4" and props["reaction.passed"] == "False"
    page = write_html(cases, tmp_path / "report.html").read_text()
    assert 'class="reaction" data-passed="False"' in page and "after the fault at cycle 51" in page



def test_link_down_allows_a_second_fault_only_with_its_heartbeat_timeout() -> None:
    """gw_link_down's file and the HIL test's cause check against the counters of the fresh-clone
    CI run of 2026-12-23 that failed on the old exact [1, 1, 1, 1] (docs/faults.md): ch4 faulted and
    restarted twice, the second time on its heartbeat consumer."""
    from tests.hil.test_faults import extra_faults_have_their_heartbeat_cause

    case = load_case(FAULTS / "gw_link_down.toml")
    u = _u({c: 50 + 3 for c in (1, 2, 3, 4)})
    gw = {"hits": {"link_down": 102}}

    def verdict(faults: list[int], restarts: list[int], hb: list[int]) -> tuple[str, ...]:
        st = _stats(faults)
        st["supervision"] = {**st["supervision"], "restarts": restarts, "hb_timeouts": hb}  # type: ignore[dict-item]
        res = check_reaction(case, _Data(u), st, gw)
        assert res is not None
        return res.violations

    ci = ([1, 1, 1, 2], [1, 1, 1, 2], [0, 0, 0, 1])
    assert verdict(*ci) == ()
    extra_faults_have_their_heartbeat_cause(dict(zip(("channel_faults", "restarts", "hb_timeouts"), ci,
                                                     strict=True)), [1, 1, 1, 1])
    assert verdict([1, 1, 1, 1], [1, 1, 1, 0], [0] * 4) == ("restarts = [1, 1, 1, 0] outside [1, 2]",)
    assert verdict([1, 1, 1, 3], [1, 1, 1, 3], [0, 0, 0, 2])  # a third fault is out
    with pytest.raises(AssertionError, match="ch4: a fault more than expected"):  # no heartbeat cause
        extra_faults_have_their_heartbeat_cause(
            {"channel_faults": [1, 1, 1, 2], "restarts": [1, 1, 1, 2], "hb_timeouts": [0] * 4}, [1, 1, 1, 1])
    with pytest.raises(AssertionError):  # a fault without its restart
        extra_faults_have_their_heartbeat_cause(
            {"channel_faults": [1, 1, 1, 2], "restarts": [1, 1, 1, 1], "hb_timeouts": [0, 0, 0, 1]},
            [1, 1, 1, 1])


@pytest.mark.parametrize("stats", [None, {}, {"supervision": {}}, {"supervision": {"channel_faults": None}}])
def test_healthy_only_table_without_supervision_stats_is_a_violation(tmp_path: Path,
                                                                     stats: dict | None) -> None:
    """A table that only names channels that must not react still needs the controller's
    supervision statistics to check them: without them it is the "missing" violation (the
    scenario fails with the reason), never an exception."""
    res = check_reaction(_case(tmp_path, RT + "healthy = [1, 2]\n", faults=""), _Data(_u({})), stats, None)
    assert res is not None and not res.passed
    assert res.violations == ("the controller's supervision statistics are missing (its exit line)",)
    ok = check_reaction(_case(tmp_path, RT + "healthy = [1, 2]\n", faults=""), _Data(_u({})), _stats([0] * 4))
    assert ok is not None and ok.passed, ok.violations


def test_reaction_lines_and_edges(tmp_path: Path) -> None:
    """What a passing check reports, line for line; the edges of each bound: a reaction of exactly
    one cycle is one, a command at exactly the limit is within it, one gateway hit is a hit; a run
    that ends on the fault cycle has that cycle; a channel never commanded peaks at 0 V."""
    case = _case(tmp_path, TABLE)
    res = check_reaction(case, _Data(_u({2: 50 + 1})), _stats([0, 1, 0, 0]), {"hits": {"drop": 1}})
    assert res is not None and res.passed, res.violations
    assert res.lines == ("ch2: 0 V 1 cycles (20 ms) after the fault at cycle 51",
                         "not reacting: ch1 channel_faults 0, ch3 channel_faults 0, ch4 channel_faults 0",
                         "channel_faults [0, 1, 0, 0]",
                         "|u| max V: 5.000, 5.000, 5.000, 5.000",
                         "gateway hits: drop 1")
    assert res.within_cycles == 3 and res.dt_s == case.dt_s
    u = _u({2: 52})
    u[70, 3] = 47.0  # the channel's v_limit_volt
    u[:, 0] = np.nan
    res = check_reaction(case, _Data(u), _stats([0, 1, 0, 0]), GW)
    assert res is not None and res.passed, res.violations
    assert "|u| max V: 0.000, 5.000, 5.000, 47.000" in res.lines
    res = check_reaction(case, _Data(_u({})[:51]), _stats([0, 1, 0, 0]), GW)
    assert res is not None
    assert res.violations[0] == "ch2: no 0 V command after the fault at cycle 51 (bound: 3 cycles)"
    assert "ch2: never commanded 0 V after the fault at cycle 51" in res.lines
    res = check_reaction(case, _Data(_u({})[:50]), _stats([0, 1, 0, 0]), GW)
    assert res is not None and res.reactions == {2: None}
    assert res.violations[0] == "ch2: the run ended before the fault at cycle 51 (50 cycles)"
    res = check_reaction(case, _Data(_u({2: 52})), _stats([0, 1, 0, 0], supervision={
        "channel_faults": [0, 1, 0, 0], "restarts": [0, 1, 0, 0]}), GW)
    assert res is not None and res.passed  # restarts not in the table: not checked


def test_the_reaction_is_timed_at_the_cases_own_period(tmp_path: Path) -> None:
    """A fault given in seconds is found at the case's dt, and the reaction's ms are n dt: at 10 ms,
    t = 1.5 s is cycle 151 and 3 cycles are 30 ms (summary to 1 us)."""
    bus_t = '[[bus.faults]]\nkind = "drop"\nt_s = 1.5\nduration_s = 0.1\n'
    base = _case(tmp_path, TABLE, bus_t)
    case = replace(base, controller=replace(base.controller, dt_s=0.01))
    res = check_reaction(case, _Data(_u({2: 150 + 3}, n=300)), _stats([0, 1, 0, 0]), GW)
    assert res is not None and res.passed, res.violations
    assert res.fault_cycle == 151 and res.dt_s == 0.01
    assert "ch2: 0 V 3 cycles (30 ms) after the fault at cycle 151" in res.lines
    assert res.summary()["reactions"] == {"ch2": {"cycles": 3, "ms": 30.0}}
    odd = replace(base, controller=replace(base.controller, dt_s=0.0123456))  # ms to 3 decimals (1 us)
    res = check_reaction(odd, _Data(_u({2: 122 + 2}, n=300)), _stats([0, 1, 0, 0]), GW)
    assert res is not None and res.fault_cycle == 123
    assert res.summary()["reactions"] == {"ch2": {"cycles": 2, "ms": 24.691}}


def test_every_reacting_channel_is_reported(tmp_path: Path) -> None:
    """Two reacting channels: the first one's failure does not hide the second's."""
    table = RT + "channels = [2, 3]\nwithin_cycles = 3\n"
    res = check_reaction(_case(tmp_path, table), _Data(_u({3: 52})), _stats([0, 1, 1, 0]), GW)
    assert res is not None and res.reactions == {2: None, 3: 2}
    assert "ch3: 0 V 2 cycles (40 ms) after the fault at cycle 51" in res.lines
    assert res.summary()["reactions"] == {"ch2": None, "ch3": {"cycles": 2, "ms": 40.0}}
    res = check_reaction(_case(tmp_path, table), _Data(_u({3: 52})[:40]), _stats([0, 1, 1, 0]), GW)
    assert res is not None and res.reactions == {2: None, 3: None} and len(res.violations) == 2


def test_no_command_data_is_a_violation_not_a_crash(tmp_path: Path) -> None:
    res = check_reaction(_case(tmp_path, TABLE), None, _stats([0, 1, 0, 0]), GW)
    assert res is not None and not res.passed
    assert res.violations[0] == "ch2: the run ended before the fault at cycle 51 (0 cycles)"
    assert not any(ln.startswith("|u| max V") for ln in res.lines)  # no commands: no peak to report


@pytest.mark.parametrize("table", ["channel_faults = [0, 1, 0, 0]\n", "restarts = [0, 1, 0, 0]\n"])
def test_one_supervision_vector_alone_needs_the_statistics(tmp_path: Path, table: str) -> None:
    res = check_reaction(_case(tmp_path, RT + table, faults=""), _Data(_u({})), None)
    assert res is not None
    assert res.violations == ("the controller's supervision statistics are missing (its exit line)",)
    ok = check_reaction(_case(tmp_path, RT + table, faults=""), _Data(_u({})), _stats([0, 1, 0, 0]))
    assert ok is not None and ok.passed, ok.violations
    name = table.split(" ")[0]
    assert ok.lines[0] == f"{name} [0, 1, 0, 0]"
    bad = check_reaction(_case(tmp_path, RT + table, faults=""), _Data(_u({})), _stats([0, 2, 0, 0]))
    assert bad is not None and bad.violations == (f"{name} [0, 2, 0, 0] != [0, 1, 0, 0]",)


def test_a_peak_one_lsb_beyond_the_limit_is_within_it(tmp_path: Path) -> None:
    """The limit allows one LSB of the Command's voltage (1 mV): 47.001 V passes a 47 V limit."""
    u = _u({2: 52})
    u[70, 3] = 47.0 + 1e-3
    res = check_reaction(_case(tmp_path, TABLE), _Data(u), _stats([0, 1, 0, 0]), GW)
    assert res is not None and res.passed, res.violations


def test_bus_bounds_with_a_missing_node_or_counter(tmp_path: Path) -> None:
    """A node or counter that the gateway's statistics lack fails the bound by name, never raises;
    a state bound prints its line; a min-only bound prints an open upper end."""
    body = ("[acceptance.reaction]\nhealthy = [1, 2, 3, 4]\n[acceptance.reaction.bus]\n"
            "controller = { busoffs = { min = 1 }, state = \"active\" }\n"
            "drive = { tx_errors = { max = 0 } }\n")
    case = _case(tmp_path, body)
    nodes = [{"node": 0, "state": "active"}]  # busoffs missing, the drive's node missing
    res = check_reaction(case, _Data(_u({})), _stats([0] * 4), {**GW, "bus": {"nodes": nodes}})
    assert res is not None
    assert set(res.violations) == {"bus controller busoffs = None outside [1, ]",
                                   "bus drive tx_errors = None outside [, 0]"}
    assert "bus controller state active (must be active)" in res.lines
    assert "bus controller busoffs = None (bound [1, ])" in res.lines


def test_a_dotted_statistic_of_a_missing_object_is_missing(tmp_path: Path) -> None:
    body = ("[acceptance.reaction]\nhealthy = [1]\n[acceptance.reaction.stats]\n"
            "\"can_errors.busoff\" = { min = 1 }\n")
    res = check_reaction(_case(tmp_path, body), _Data(_u({})), {**_stats([0] * 4), "can_errors": 3}, GW)
    assert res is not None
    assert res.violations == ("can_errors.busoff: not in the controller's statistics (got None)",)


def test_a_long_reaction_is_timed_in_ms(tmp_path: Path) -> None:
    table = RT + "channels = [2]\nwithin_cycles = 40\n"
    res = check_reaction(_case(tmp_path, table), _Data(_u({2: 50 + 30})), _stats([0, 1, 0, 0]), GW)
    assert res is not None and "ch2: 0 V 30 cycles (600 ms) after the fault at cycle 51" in res.lines


def test_bus_bounds_without_a_bus_section_are_violations(tmp_path: Path) -> None:
    """Bus bounds in a scenario without [bus]: no node maps to a sender, so each bound fails by name."""
    body = ("[acceptance.reaction]\nhealthy = [1]\n[acceptance.reaction.bus]\n"
            "drive = { busoffs = { max = 0 } }\n")
    case = _case(tmp_path, body, faults="")
    assert case.scenario.bus is None
    gw = {"bus": {"nodes": [{"node": 1, "busoffs": 0}]}}
    res = check_reaction(case, _Data(_u({})), _stats([0] * 4), gw)
    assert res is not None and res.violations == ("bus drive busoffs = None outside [, 0]",)
