"""Sim tier: the memo's Tables A1/A2 with the reconstructed profiles (docs/profiles.md,
docs/scoring.md). Our values are printed beside the memo's (pytest -s, or the -ra summary).

What is asserted, and why:
* docs/reference.md §4 bounds wherever the memo met them AND our reconstruction meets them (the shipped
  acceptance set); rows we do not reproduce are pinned as known deviations so a change shows.
* C law (libactuator_law.so, the controller's own law.c) == Python reference, bit for bit.
* the drive never saturates on the memo's profiles (47 V).
* the nonlinear term shortens the stuck interval at the 1.8 s null of 0.25 w_r1 (by a cycle or more).
* the velocity error at that null is "of order" the memo's 1.5 rad/s: within [0.75, 4] rad/s.
  The memo's profile is unpublished and the error at break-away scales with the slope of w_r at the
  null (ours: 10 rad/s^2 for 0.25 w_r1), so only the order is checkable.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

import numpy as np
import pytest

from rig.inputs import memo, scenario
from rig.score import metrics
from rig.sim import closedloop

REPO = Path(__file__).resolve().parents[2]
SCN = REPO / "scenarios"

# scenario -> gated (must pass the bounds of docs/reference.md §4) / deviation (memo met or not; ours miss)
ROWS = {
    "nominal_wr1": "gated", "nominal_wr2": "gated", "small_wr1": "deviation",
    "j2e-3_wr1": "gated", "j2e-3_wr2": "gated", "j2e-3_small_wr1": "memo_over",
    "j6e-3_wr1": "gated", "j6e-3_wr2": "gated", "j6e-3_small_wr1": "deviation",
    "ks0_wr1": "gated", "ks0_wr2": "gated",
    "nl_small_wr1": "gated", "nl_j2e-3_small_wr1": "memo_over",
}

# docs/scoring.md "Our values vs the memo", every row as printed: scenario -> (delay ms, R_w, R_wdot)
# of channel 1 (all four channels are identical), C law, exact integrator, wire quantisation.
# Any drift of the plant, the law, the profiles, the loop timing or the score fails here (the doc
# is checked against this table in test_scoring_doc_table_is_the_pinned_table).
PINNED = {
    "nominal_wr1": ("40", "0.060", "0.215"), "nominal_wr2": ("40", "0.072", "0.268"),
    "small_wr1": ("60", "0.102", "0.402"), "j2e-3_wr1": ("40", "0.050", "0.203"),
    "j2e-3_wr2": ("40", "0.059", "0.430"), "j2e-3_small_wr1": ("40", "0.090", "0.585"),
    "j6e-3_wr1": ("60", "0.095", "0.305"), "j6e-3_wr2": ("60", "0.111", "0.337"),
    "j6e-3_small_wr1": ("60", "0.128", "0.461"), "ks0_wr1": ("40", "0.060", "0.238"),
    "ks0_wr2": ("40", "0.075", "0.284"), "nl_small_wr1": ("60", "0.099", "0.381"),
    "nl_j2e-3_small_wr1": ("40", "0.087", "0.558"),
}


@pytest.fixture(scope="module")
def c_lib(c_build: Path) -> Path:
    return c_build


@functools.cache
def _sim(name: str, law: str = "c") -> tuple[scenario.Scenario, closedloop.SimResult]:
    """Cached per module: several tests read the same run (none of them modifies it)."""
    s = scenario.load(SCN / f"{name}.toml")
    return s, closedloop.simulate(s, law=law)


def _printed(sc: metrics.Score) -> tuple[str, str, str]:
    """A score as docs/scoring.md prints it: delay in ms, R_w and R_wdot to three decimals."""
    return f"{sc.delay_s * 1e3:.0f}", f"{sc.R_w:.3f}", f"{sc.R_wdot:.3f}"


@pytest.mark.parametrize("name", list(ROWS))
def test_memo_table_row(name: str, c_lib: Path) -> None:
    s, r = _sim(name)
    sc = r.scores[0]
    assert s.memo_case is not None
    m = memo.MEMO_RESULTS[s.memo_case]
    print(f"\n{name:20s} ours: delay {sc.delay_s * 1e3:3.0f} ms R_w {sc.R_w:.3f} R_wdot {sc.R_wdot:.3f} | "
          f"memo ({m.table}): {m.delay_ms:3.0f} ms {m.R_w:.2f} {m.R_wdot:.2f}")
    assert _printed(sc) == PINNED[name], "docs/scoring.md table drifted"
    # four identical channels give identical scores (the channels do not interact)
    assert all(x == sc for x in r.scores)
    assert not r.saturated.any(), "saturation engaged on a memo profile"
    assert np.max(np.abs(r.u_V)) < 30.0
    kind = ROWS[name]
    if kind == "gated":
        assert s.acceptance.bounds.passes(sc), s.acceptance.bounds.violations(sc)
        assert s.acceptance.channels == (1, 2, 3, 4)
    elif kind == "deviation":
        # memo met the bounds, our reconstruction does not: pinned, so an improvement or a
        # regression both show up here (docs/scenarios.md "Memo rows we do not reproduce")
        assert memo.memo_bounds_met(s.memo_case)
        assert not s.acceptance.bounds.passes(sc)
    else:
        assert not memo.memo_bounds_met(s.memo_case) and s.acceptance.channels == ()


def _doc_rows() -> dict[str, tuple[str, str, str]]:
    """scenario -> (delay ms, R_w, R_wdot) from the table in docs/scoring.md."""
    text = (REPO / "docs" / "scoring.md").read_text()
    rows = {}
    for m in re.finditer(r"^\| [^|]+ \| ([\w.-]+) \| (\d+) / (\d\.\d{3}) / (\d\.\d{3}) \|", text, re.M):
        assert m[1] not in rows, f"{m[1]} twice in docs/scoring.md"
        rows[m[1]] = (m[2], m[3], m[4])
    return rows


def test_scoring_doc_table_is_the_pinned_table() -> None:
    """Every row of the docs/scoring.md table is pinned above, and nothing else is."""
    assert _doc_rows() == PINNED
    assert set(PINNED) == set(ROWS)
    # the VM lock-step values quoted above the table are the table's own values
    text = (REPO / "docs" / "scoring.md").read_text()
    quoted = re.findall(r"([\w.-]+) (\d+) / (\d\.\d{3}) / (\d\.\d{3})[,)]", text.split("| case |")[0])
    assert len(quoted) == 7
    for name, *vals in quoted:
        assert tuple(vals) == PINNED[name], name


@pytest.mark.parametrize("name", ["nominal_wr1", "nl_small_wr1", "fault_injection", "load_change",
                                  "mixed_channels"])
def test_c_law_equals_python_law(name: str, c_lib: Path) -> None:
    _, rc = _sim(name, "c")
    _, rp = _sim(name, "py")
    assert np.array_equal(rc.u_V, rp.u_V)
    assert np.array_equal(rc.counts, rp.counts)
    assert np.array_equal(rc.w, rp.w)


def _null_stats(r: closedloop.SimResult) -> tuple[float, float]:
    """(stuck time s, max |e_w| while stuck) in the interval about the 1.8 s null, channel 1."""
    t = r.t_s
    win = (t > 1.5) & (t < 3.0)
    stuck = r.stuck[:, 0] & win
    e = np.abs(r.w_ref[:, 0] - r.w[:, 0])
    return float(stuck.sum() * r.dt_s), float(e[stuck].max()) if stuck.any() else 0.0


def test_nonlinear_term_shortens_stuck_time_at_null(c_lib: Path) -> None:
    _, lin = _sim("small_wr1")
    _, nl = _sim("nl_small_wr1")
    t_lin, e_lin = _null_stats(lin)
    t_nl, e_nl = _null_stats(nl)
    print(f"\nstuck at the 1.8 s null: linear {t_lin:.2f} s (|e_w| up to {e_lin:.2f} rad/s), "
          f"nonlinear {t_nl:.2f} s (|e_w| up to {e_nl:.2f} rad/s)")
    assert t_lin >= 0.1, "0.25 w_r1 should stick at its first null (memo Fig. A1(c))"
    # shorter by at least a cycle; the memo's "considerably reduced" is not reproduced (0.48 -> 0.46 s,
    # docs/scoring.md "The memo's tables")
    assert round(t_nl / lin.dt_s) <= round(t_lin / lin.dt_s) - 1
    assert (round(t_lin, 2), round(t_nl, 2)) == (0.48, 0.46)  # docs/scoring.md


def test_velocity_error_at_first_null_of_order_memo(c_lib: Path) -> None:
    _, r = _sim("small_wr1")
    t_stuck, e_max = _null_stats(r)
    print(f"\nvelocity error at the first null of 0.25 w_r1: {e_max:.2f} rad/s (memo: 1.5), "
          f"stuck {t_stuck:.2f} s")
    assert 0.75 <= e_max <= 4.0
    assert round(e_max, 1) == 2.3  # docs/scoring.md "Reading it"


def test_rk4_reference_integrator_agrees(c_lib: Path) -> None:
    """The fast exact integrator against the memo's RK4 at 0.2 ms: same scores to 1e-3."""
    s = scenario.load(SCN / "nominal_wr1.toml")
    a = closedloop.simulate(s, law="py", integrator="exact").scores[0]
    b = closedloop.simulate(s, law="py", integrator="rk4").scores[0]
    assert a.l == b.l
    assert abs(a.R_w - b.R_w) < 1e-3 and abs(a.R_wdot - b.R_wdot) < 1e-2


def test_timing_one_sample_delay_and_first_sync(c_lib: Path) -> None:
    """k = 0 is t = 0: the plant holds 0 V over [t0, t1) and u_k over [t_k+1, t_k+2)."""
    from plant_py.config import PlantConfig
    from plant_py.model import ChannelParams
    from rig.inputs import ctrlconfig

    ctrl = ctrlconfig.load(REPO / "controller_c" / "config" / "memo.ini")
    free = ChannelParams(Ts_Nm=0.0, Tr_Nm=0.0)
    ref = np.full((6, 4), 10.0)  # a step at t = 0
    r = closedloop.simulate((ctrl, PlantConfig(channels=(free,) * 4), ref), law="c")
    assert r.u_V[0, 0] > 0.0  # u_0 from counts_0 and w_r(0) = 10
    assert r.w[0, 0] == 0.0 and r.w[1, 0] == 0.0  # [t0, t1) held 0 V: still at rest at t1
    assert r.w[2, 0] > 0.0  # u_0 acted over [t1, t2)
    # and the loop is exactly: counts_k -> u_k -> plant.step(dt, u_{k-1}) (with wire quantisation)
    from plant_py.model import Plant

    plant = Plant([free] * 4)
    laws = [closedloop.make_law("py", ctrl.channels[c], ctrl.dt_s) for c in range(4)]
    u_prev = [0.0] * 4
    for k in range(6):
        cts = plant.counts()
        assert cts == r.counts[k].tolist()
        u = [laws[c].step(cts[c], closedloop.wire_reference(ref[k, c])) for c in range(4)]
        assert u == r.u_V[k].tolist()
        plant.step(ctrl.dt_s, [closedloop.wire_voltage(x) for x in u_prev])
        u_prev = u


def test_wire_quantisation() -> None:
    assert closedloop.c_round(2.5) == 3 and closedloop.c_round(-2.5) == -3  # Python's round(2.5) is 2
    assert closedloop.c_round(0.49999999999999994) == 0 and closedloop.c_round(-1.5) == -2
    assert closedloop.wire_voltage(1.23449) == pytest.approx(1.234, abs=1e-12)
    assert closedloop.wire_voltage(-0.0005) == pytest.approx(-0.001, abs=1e-15)  # half away from zero
    assert closedloop.wire_reference(0.00015) == 0.0001  # 0.00015 / 1e-4 = 1.4999999999999998
    assert closedloop.wire_reference(-12.34567) == pytest.approx(-12.3457, abs=1e-12)


def test_fault_scenario_isolated_to_faulted_channels(c_lib: Path) -> None:
    s, r = _sim("fault_injection")
    _, ref = _sim("nominal_wr1")
    assert np.array_equal(r.u_V[:, 0], ref.u_V[:, 0]) and np.array_equal(r.u_V[:, 3], ref.u_V[:, 3])
    assert not np.array_equal(r.u_V[:, 1], ref.u_V[:, 1])
    assert not np.array_equal(r.u_V[:, 2], ref.u_V[:, 2])
    assert all(s.acceptance.bounds.passes(r.scores[c - 1]) for c in s.acceptance.channels)


def test_load_change_applied_at_event_time(c_lib: Path) -> None:
    _, r = _sim("load_change")
    _, ref = _sim("nominal_wr1")
    k_ev = int(round(2.5 / r.dt_s))
    # channel 1: identical until the event's effect can show (one step after it), different after
    assert np.array_equal(r.counts[: k_ev + 1, 0], ref.counts[: k_ev + 1, 0])
    assert not np.array_equal(r.counts[k_ev + 1:, 0], ref.counts[k_ev + 1:, 0])


def test_fault_scenario_all_channels_match_independent_expectation(c_lib: Path) -> None:
    """Every channel of fault_injection, cycle for cycle, against tests/fault_expectation.py (the
    faults applied by hand there, not by rig.sim.closedloop): same counts, same commands."""
    from tests import fault_expectation as fx

    _, r = _sim("fault_injection")
    exp = fx.fault_injection_expected()
    assert r.counts.shape == exp.counts.shape
    for c in range(4):
        assert np.array_equal(r.counts[:, c], exp.counts[:, c]), f"channel {c + 1}: counts"
        assert np.array_equal(r.u_V[:, c], exp.u_V[:, c]), f"channel {c + 1}: commands"
        assert np.array_equal(r.w[:, c], exp.w[:, c]), f"channel {c + 1}: truth"


def test_fault_properties_independent_of_any_loop(c_lib: Path) -> None:
    """What the faults must look like, from their definition alone (docs/scenarios.md)."""
    from rig.law.pylaw import FLAG_FB_MISSING
    from tests import fault_expectation as fx

    _, r = _sim("fault_injection")
    d = fx.DROP_CH - 1
    k0, k1 = fx.DROP_K[0], fx.DROP_K[-1]
    # dropped feedback: the law holds its output for the whole window, and only there
    assert np.all(r.u_V[k0:k1 + 1, d] == r.u_V[k0 - 1, d])
    assert r.u_V[k1 + 1, d] != r.u_V[k1, d]
    g = fx.GLITCH_CH - 1
    exp = fx.fault_injection_expected()
    q = 2 * np.pi / fx.COUNTS_PER_REV / fx.DT
    for k in range(1, len(exp.counts)):
        seen_now, seen_before = exp.fb_counts[k][d], exp.fb_counts[k - 1][d]
        if k in fx.DROP_K:
            assert seen_now is None and exp.flags[k, d] & FLAG_FB_MISSING
        elif k == k1 + 1:
            # the first feedback after the drop: the difference to the last counts before the drop,
            # over the 6 periods since then (the law saw the counts of cycle k0 - 1 last)
            assert exp.w_est[k, d] == pytest.approx(
                (exp.counts[k, d] - exp.counts[k0 - 1, d]) * q / (len(fx.DROP_K) + 1), rel=1e-12)
        else:
            assert seen_before is not None and seen_now == exp.counts[k, d]
        # the glitch: +50 counts seen as a +50 2 pi/600/0.02 rad/s spike entering, -50 leaving
        true_w = (exp.counts[k, g] - exp.counts[k - 1, g]) * q
        spike = {fx.GLITCH_K[0]: fx.GLITCH_W_RAD_S, fx.GLITCH_K[-1] + 1: -fx.GLITCH_W_RAD_S}.get(k, 0.0)
        assert exp.w_est[k, g] == pytest.approx(true_w + spike, abs=1e-9), k
    assert abs(fx.GLITCH_W_RAD_S - 26.17993878) < 1e-8
