"""Scoring the cockpit (rig.score.platform): the pose from the encoders, per-DOF measures, bounds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from plant_py import platform as pf
from rig.inputs import cues, profiles
from rig.inputs.acceptance import PlatformBounds
from rig.inputs.case import load_case
from rig.report.suite import cases_from_results, failure_lines
from rig.score import platform as sp
from rig.score.report import format_table
from rig.score.result import ScenarioResult, score_platform

pytestmark = pytest.mark.unit
DT = 0.02
CPR = 600


@pytest.fixture(scope="module")
def memo(memo_platform: tuple[pf.Geometry, np.ndarray]) -> tuple[pf.Geometry, np.ndarray]:
    return memo_platform


def _reference(cue: cues.PoseCue, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = profiles.grid(n * DT, DT)
    q, q_dot = cue.sample(t)
    h = 1e-4
    q_ddot = (cue.sample(t + h)[1] - cue.sample(t - h)[1]) / (2 * h)
    return q, q_dot, q_ddot


def _counts_of(geo: pf.Geometry, q: np.ndarray) -> np.ndarray:
    return np.round(np.stack([pf.motor_angles(geo, x) for x in q]) * CPR / (2 * math.pi))


def test_a_delayed_cockpit_scores_its_delay_and_small_errors(memo: tuple[pf.Geometry, np.ndarray]) -> None:
    geo, exc = memo
    cue = cues.cues_from_table([{"dof": "heave"}, {"dof": "pitch", "fraction": 0.3}], exc)
    n = int(cue.duration_s / DT) + 20
    q_ref, qd_ref, qdd_ref = _reference(cue, n)
    lag = 2  # the cockpit follows 40 ms late
    moved = np.concatenate([np.zeros((lag, 4)), q_ref[:-lag]])
    q_meas = sp.measured_pose(geo, _counts_of(geo, moved), CPR)
    assert np.max(np.abs(q_meas - moved)[:, 0]) < geo.lead_m / CPR  # within one count of jack
    # R_wdot from encoder counts is quantisation noise at a small pitch (as for a jack: docs/scoring.md)
    scores = sp.score_dofs(q_meas, q_ref, qd_ref, qdd_ref, DT, PlatformBounds(R_wdot_max=None))
    by = {s.dof: s for s in scores}
    assert by["heave"].R_wdot < 0.5 and by["pitch"].R_wdot > by["heave"].R_wdot
    assert by["heave"].cued and by["pitch"].cued and not by["roll"].cued and not by["yaw"].cued
    # the simple difference lags half a cycle more: the delay search lands on 2 or 3 cycles
    assert by["heave"].l in (2, 3) and by["pitch"].l in (2, 3)
    assert by["heave"].R_w < 0.1 and by["heave"].err_max < 1.0  # a pure delay, removed by l
    assert math.isnan(by["roll"].R_w) and by["roll"].err_max < 0.05  # held at 0 within quantisation
    assert all(s.passed for s in scores), [s.violations for s in scores]
    assert "heave" in sp.format_table(scores) and "FAIL" not in sp.format_table(scores)


def test_bounds_fail_a_cockpit_that_lags_or_drifts(memo: tuple[pf.Geometry, np.ndarray]) -> None:
    geo, exc = memo
    cue = cues.cues_from_table([{"dof": "roll", "fraction": 0.5}], exc)
    n = int(cue.duration_s / DT) + 20
    q_ref, qd_ref, qdd_ref = _reference(cue, n)
    late = np.concatenate([np.zeros((5, 4)), q_ref[:-5]])  # 100 ms late
    late[:, 3] += math.radians(1.0)  # and 1 deg off in yaw
    strict = PlatformBounds(heave_err_max_mm=5.0, angle_err_max_deg=0.5)
    default = sp.score_dofs(late, q_ref, qd_ref, qdd_ref, DT)
    assert not any("pose error" in v for s in default for v in s.violations)  # not gated by default
    scores = {s.dof: s for s in sp.score_dofs(late, q_ref, qd_ref, qdd_ref, DT, strict)}
    assert any("roll delay_s" in v for v in scores["roll"].violations)
    assert any("yaw pose error" in v for v in scores["yaw"].violations)
    assert scores["yaw"].err_max == pytest.approx(1.0, abs=1e-9)
    relaxed = PlatformBounds(delay_max_s=None)
    assert all(s.passed for s in sp.score_dofs(late, q_ref, qd_ref, qdd_ref, DT, relaxed))


# -- score_dofs on synthetic poses: each rule of the module docstring at its edge ------------------

def _ramp_cue(n: int = 60, lag: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Heave and pitch cued (a smooth rise), roll and yaw held at 0: q_ref, rate, accel and the
    measured pose = the cue lag cycles late."""
    t = np.arange(n) * DT
    s = 0.5 - 0.5 * np.cos(np.pi * np.clip(t / 0.8, 0.0, 1.0))
    q_ref = np.zeros((n, 4))
    q_ref[:, 0], q_ref[:, 2] = 0.05 * s, 0.02 * s
    qd = np.diff(q_ref, axis=0, prepend=q_ref[:1]) / DT  # the simple difference the measured rate is
    qdd = np.gradient(qd, DT, axis=0)
    q = np.concatenate([np.repeat(q_ref[:1], lag, axis=0), q_ref[: n - lag]]) if lag else q_ref.copy()
    return q_ref, qd, qdd, q


def test_shift_holds_the_first_value() -> None:
    x = np.array([1.0, 2.0, 3.0])
    assert list(sp._shift(x, 1)) == [1.0, 1.0, 2.0]
    assert list(sp._shift(x, 0)) == [1.0, 2.0, 3.0]


def test_pose_error_uses_the_dofs_own_delay_and_rms_is_a_root_mean_square() -> None:
    q_ref, qd, qdd, q = _ramp_cue(lag=1)
    by = {d.dof: d for d in sp.score_dofs(q, q_ref, qd, qdd, DT)}
    assert by["heave"].l == 1 and by["heave"].err_max == pytest.approx(0.0, abs=1e-9)
    # a constant offset of 3 mm in heave throughout (the rate unchanged), 1 mm more on the last 10 cycles
    q2 = q_ref.copy()
    q2[:, 0] += 0.003
    q2[50:, 0] += 0.001
    h = sp.score_dofs(q2, q_ref, qd, qdd, DT)[0]
    assert h.l == 0
    assert h.err_max == pytest.approx(4.0, rel=1e-9)
    assert h.err_rms == pytest.approx(math.sqrt((50 * 9 + 10 * 16) / 60), rel=1e-9)


def test_uncued_dofs_have_no_delay_and_cued_ones_flag_only_the_limit() -> None:
    q_ref, qd, qdd, q = _ramp_cue(lag=3)
    by = {d.dof: d for d in sp.score_dofs(q, q_ref, qd, qdd, DT)}
    assert math.isnan(by["roll"].delay_s) and math.isnan(by["roll"].R_w) and by["roll"].at_limit is False
    assert by["heave"].at_limit is False and by["heave"].l == 3
    lim = {d.dof: d for d in sp.score_dofs(q, q_ref, qd, qdd, DT, max_shift_s=0.04)}
    assert lim["heave"].l == 2 and lim["heave"].at_limit is True  # the caller's limit: 2 cycles
    assert lim["roll"].at_limit is False


def test_q0_is_the_pose_before_cycle_0() -> None:
    """v(0) = (q(0) - q0) / dt: a cockpit that starts 1 mm high jumps at cycle 0."""
    q_ref, qd, qdd, q = _ramp_cue()
    plain = sp.score_dofs(q, q_ref, qd, qdd, DT)
    jump = sp.score_dofs(q, q_ref, qd, qdd, DT, q0=[-0.001, 0.0, 0.0, 0.0])
    v0 = np.concatenate([[0.001 / DT], np.diff(q[:, 0]) / DT])
    from rig.score import metrics
    want = metrics.score(v0, qd[:, 0], metrics.differentiate(v0, DT), qdd[:, 0], DT)
    assert jump[0].R_w == pytest.approx(want.R_w, rel=1e-12) and jump[0].R_w > plain[0].R_w + 0.1
    assert jump[2].R_w == pytest.approx(plain[2].R_w, rel=1e-12)


def test_values_at_their_bounds_pass_and_heave_has_its_own_bound() -> None:
    q_ref, qd, qdd, q = _ramp_cue(lag=2)
    q = q.copy()
    q[40:, 0] += 0.001  # 1 mm heave error, roll held exactly
    off = PlatformBounds(R_w_max=None, R_wdot_max=None, delay_max_s=None)
    free = sp.score_dofs(q, q_ref, qd, qdd, DT, off)
    h = free[0]
    at = PlatformBounds(R_w_max=h.R_w, R_wdot_max=h.R_wdot, delay_max_s=h.delay_s, heave_err_max_mm=h.err_max,
                        angle_err_max_deg=0.0)
    assert sp.score_dofs(q, q_ref, qd, qdd, DT, at)[0].passed
    # an angle bound below the heave error fails the angles only if they err: heave keeps its own
    sep = PlatformBounds(R_w_max=None, R_wdot_max=None, delay_max_s=None, heave_err_max_mm=5.0,
                         angle_err_max_deg=0.5)
    assert all(d.passed for d in sp.score_dofs(q, q_ref, qd, qdd, DT, sep))
    tight = PlatformBounds(R_w_max=None, R_wdot_max=None, delay_max_s=None, heave_err_max_mm=0.5,
                           angle_err_max_deg=5.0)
    assert [d.passed for d in sp.score_dofs(q, q_ref, qd, qdd, DT, tight)] == [False, True, True, True]


def test_format_table_rows() -> None:
    q_ref, qd, qdd, q = _ramp_cue(lag=2)
    q = q.copy()
    q[:, 1] += 0.01  # roll off by 0.573 deg against an err bound of 0.5: FAIL
    scores = sp.score_dofs(q, q_ref, qd, qdd, DT, PlatformBounds(angle_err_max_deg=0.5))
    h, r = scores[0], scores[1]
    rows = sp.format_table(scores).splitlines()
    assert rows[1].split() == ["heave", "40", f"{h.R_w:.3f}", f"{h.R_wdot:.3f}", f"{h.err_max:.2f}", "mm",
                               f"{h.err_rms:.2f}", "mm", "pass"]
    assert rows[2].split() == ["roll", "-", "-", "-", f"{r.err_max:.2f}", "deg", f"{r.err_rms:.2f}", "deg",
                               "FAIL"]


def test_measured_pose_is_warm_started_from_the_previous_cycle(memo: tuple[pf.Geometry, np.ndarray]) -> None:
    geo, _exc = memo
    counts = np.array([[0, 0, 0, 0], [40, 35, 30, 25], [80, 70, 62, 50]], dtype=np.int64)
    q = sp.measured_pose(geo, counts, CPR)
    prev = np.zeros(4)
    for k in range(3):
        prev = pf.pose_from_counts(geo, counts[k], CPR, prev)
        assert np.array_equal(q[k], prev)


# -- the cockpit in a run (docs/platform.md "The cockpit in a run"): scored from a case's encoder
# counts without a bus; tests/unit/test_platform_outputs.py reuses these helpers for the outputs

REPO = Path(__file__).resolve().parents[2]
HEAVE_PITCH = REPO / "scenarios" / "platform" / "heave_pitch.toml"


class _Cycles:
    """What scoring reads of a run: counts [n, 4] (rig.score.result.CycleArrays)."""

    def __init__(self, counts: np.ndarray) -> None:
        self.counts = counts
        self.w_true_rad_s = np.zeros(counts.shape)
        self.a_true_rad_s2 = np.zeros(counts.shape)

    @property
    def cycles(self) -> int:
        return int(self.counts.shape[0])


def _counts_following(case_path: Path, lag: int = 2, pitch_off_deg: float = 0.0) -> tuple[object, _Cycles]:
    """A case and the encoder counts of a cockpit that follows its cue ``lag`` cycles late (plus a
    constant pitch offset), quantised to the counts."""
    c = load_case(case_path)
    plat = c.scenario.platform
    assert plat is not None
    t = np.arange(c.cycles) * c.dt_s
    q = plat.cue.sample(np.maximum(t - lag * c.dt_s, 0.0))[0]
    q[:, 2] += math.radians(pitch_off_deg) * (t > 1.0)
    cpr = c.controller.channels[0].counts_per_rev
    theta = np.stack([pf.motor_angles(plat.geometry, qk) for qk in q])
    return c, _Cycles(np.round(theta * cpr / (2 * math.pi)).astype(np.int64))


def _result(c: object, data: _Cycles) -> ScenarioResult:
    from rig.score.result import score_cycles

    return ScenarioResult(name="platform_heave_pitch", path=HEAVE_PITCH, out_dir=Path("/tmp/x"),
                          mode="lockstep", cycles_expected=data.cycles, cycles_done=data.cycles, wall_s=1.0,
                          channels=score_cycles(c, data), error=None, controller_stats=None,  # type: ignore[arg-type]
                          plant_stats=None, platform=score_platform(c, data))  # type: ignore[arg-type]


def test_the_cockpit_is_scored_and_gates_the_run() -> None:
    c, data = _counts_following(HEAVE_PITCH)
    res = _result(c, data)
    assert res.platform is not None and res.platform.passed and res.passed
    by = {d.dof: d for d in res.platform.dofs}
    assert by["heave"].delay_s == pytest.approx(0.04) and by["pitch"].delay_s == pytest.approx(0.04)
    assert not by["roll"].cued and by["roll"].err_max < 0.01
    s = res.summary()["platform"]
    assert s["passed"] and s["bounds"]["heave_err_mm"] == 62.1 and s["bounds"]["angle_err_deg"] == 4.6
    assert [d["dof"] for d in s["dofs"]] == list(pf.DOF)
    # a cockpit 5 deg off in pitch fails the pose bound, and with it the run
    c2, off = _counts_following(HEAVE_PITCH, pitch_off_deg=5.0)
    bad = _result(c2, off)
    assert bad.platform is not None and not bad.platform.passed and not bad.passed
    assert all(ch.passed for ch in bad.channels)  # the jacks are not gated: the cockpit fails it
    assert any("pitch pose error" in v for v in bad.platform.violations)


def test_rig_run_prints_the_dof_table_after_the_channel_table() -> None:
    c, data = _counts_following(HEAVE_PITCH, pitch_off_deg=5.0)
    text = format_table(_result(c, data))
    lines = text.splitlines()
    ch_last = max(i for i, ln in enumerate(lines) if ln.strip().startswith("4 "))
    cockpit = next(i for i, ln in enumerate(lines) if ln.startswith("  cockpit"))
    assert cockpit > ch_last
    assert "FAIL" in lines[cockpit] and "heave error 62.1 mm" in lines[cockpit]
    rows = {ln.split()[0]: ln for ln in lines[cockpit + 2: cockpit + 6]}
    assert set(rows) == set(pf.DOF)
    assert rows["pitch"].rstrip().endswith("FAIL") and rows["heave"].rstrip().endswith("pass")
    assert any("FAIL: pitch pose error" in ln for ln in lines)


def test_unsolvable_counts_fail_the_cockpit_with_a_reason() -> None:
    c, data = _counts_following(HEAVE_PITCH)
    data.counts[100, 0] += 10**7  # a corrupted count: the jack far beyond its stroke
    res = _result(c, data)
    assert res.platform is not None and res.platform.error and not res.passed
    assert "cockpit pose:" in res.platform.violations[0]
    assert any("pose not measured" in ln for ln in failure_lines(cases_from_results([res])[0]))


def test_memo_pose_bound_is_the_cauchy_schwarz_bound() -> None:
    dt = 0.02
    q_dot = np.zeros((100, 4))
    q_dot[10:30, 0] = 0.1  # 20 cycles at 0.1 m/s: RMS = 0.1 sqrt(0.2), TV = 0.2
    b = sp.memo_pose_bounds(q_dot, dt, 0.1)
    assert b[0] == pytest.approx((0.1 * 100 * dt * 0.1 * math.sqrt(0.2) + dt * 0.2) * 1e3)
    assert list(b[1:]) == [0.0, 0.0, 0.0]
    # a velocity error of exactly R_w = 0.1, all of one sign: the pose error reaches n dt RMS(err)
    err = np.full(100, 0.1 * math.sqrt(np.mean(q_dot[:, 0] ** 2)))
    assert float(np.sum(err) * dt * 1e3) <= b[0] + 1e-9


def test_the_shipped_scenarios_carry_the_derived_bounds() -> None:
    """Each scenarios/platform file's pose bounds are the memo's R_w criterion carried to its cue
    (scripts/platform_bounds.py), and its other cockpit bounds are the memo's."""
    files = sorted((REPO / "scenarios" / "platform").glob("*.toml"))
    assert {f.stem for f in files} >= {"heave", "pitch", "roll", "yaw", "heave_pitch", "roll_yaw",
                                       "realtime_heave"}
    for f in files:
        c = load_case(f)
        plat = c.scenario.platform
        assert plat is not None, f
        b = plat.bounds
        rt = c.scenario.mode == "realtime"  # R_w, R_wdot from counts measure the SYNC timing there
        # R_w off where the platform's loads take the memo's design over it (docs/platform.md
        # "Shipped scenarios"; tests/sim/test_platform_scenarios.py pins the values)
        r_w = None if rt or f.stem in ("heave", "pitch", "heave_pitch") else 0.1
        assert (b.R_w_max, b.R_wdot_max, b.delay_max_s) == (r_w, None if rt else 0.5, 0.06), f
        derived = sp.scenario_pose_bounds(plat.cue, c.cycles, c.dt_s)
        assert (b.heave_err_max_mm, b.angle_err_max_deg) == derived, f
        assert c.scenario.acceptance.channels == (), f  # the jacks reported beside, not gated


def test_cockpit_summary_rounds_and_nulls() -> None:
    """summary.json's numbers: rounded to 6 decimals, null where not finite (an uncued DOF's R_w)."""
    q_ref, qd, qdd, q = _ramp_cue(lag=2)
    scores = sp.score_dofs(q, q_ref, qd, qdd, DT)
    s = sp.CockpitResult(scores, PlatformBounds()).summary()
    heave, roll = s["dofs"][0], s["dofs"][1]
    assert roll["R_w"] is None and roll["delay_s"] is None and roll["err_max"] == 0.0
    assert heave["R_w"] == round(scores[0].R_w, 6) and heave["delay_s"] == 0.04
    assert sp._num(0.12345678) == 0.123457 and sp._num(math.inf) is None and sp._num(2.0) == 2.0


def test_format_table_delay_in_ms_at_any_size() -> None:
    d = sp.DofScore("heave", "mm", 0.01, 0.02, 2.0, 100, False, 0.1, 0.05, True, ())
    assert sp.format_table([d]).splitlines()[1].split()[1] == "2000"


def test_memo_pose_bounds_default_and_scenario_criterion() -> None:
    """The default criterion is the memo's R_w <= 0.1; a scenario's bound follows its R_w_max."""
    q_dot = np.zeros((100, 4))
    q_dot[10:30, 0] = 0.1
    assert list(sp.memo_pose_bounds(q_dot, DT)) == list(sp.memo_pose_bounds(q_dot, DT, 0.1))


def test_score_cockpit_keeps_the_pose_and_the_cue(memo: tuple[pf.Geometry, np.ndarray]) -> None:
    """score_cockpit's result carries the measured pose and the cue on the cycle grid, scores with the
    caller's shift limit and, when the counts cannot be solved, still the cue and the reason."""
    c, data = _counts_following(HEAVE_PITCH, lag=3)
    plat = c.scenario.platform
    geo = plat.geometry
    counts = data.counts[:200]
    res = sp.score_cockpit(geo, plat.cue, counts, CPR, c.dt_s, plat.bounds)
    q_ref, _qd, _qdd = sp.reference_pose(plat.cue, np.arange(200) * c.dt_s)
    assert res.q is not None and np.array_equal(res.q, sp.measured_pose(geo, counts, CPR))
    assert res.q_ref is not None and np.array_equal(res.q_ref, q_ref)
    assert res.dofs[0].l >= 3
    lim = sp.score_cockpit(geo, plat.cue, counts, CPR, c.dt_s, plat.bounds, max_shift_s=0.04)
    assert lim.dofs[0].l == 2 and lim.dofs[0].at_limit
    bad = counts.copy()
    bad[100, 0] += 10**7
    err = sp.score_cockpit(geo, plat.cue, bad, CPR, c.dt_s, plat.bounds)
    assert err.error and "jack" in err.error and err.q is None
    assert err.q_ref is not None and np.array_equal(err.q_ref, q_ref)
    # the scenario's bound follows the criterion it is given
    b1 = sp.scenario_pose_bounds(plat.cue, c.cycles, c.dt_s)
    b2 = sp.scenario_pose_bounds(plat.cue, c.cycles, c.dt_s, R_w_max=0.2)
    assert b2[0] is not None and b1[0] is not None and b2[0] > b1[0]


def test_jacks_with_different_encoders_give_a_reasoned_error() -> None:
    from dataclasses import replace

    c, data = _counts_following(HEAVE_PITCH)
    chans = list(c.controller.channels)
    chans[1] = replace(chans[1], counts_per_rev=1200)
    c2 = replace(c, controller=replace(c.controller, channels=tuple(chans)))
    cp = score_platform(c2, data)
    assert cp is not None and cp.dofs == [] and cp.bounds == c.scenario.platform.bounds
    assert cp.error == "the jacks' encoders differ ([600, 1200] counts/rev): the pose needs one resolution"
    from rig.score.report import cockpit_lines

    lines = cockpit_lines(cp)
    assert lines[1] == f"  cockpit error: {cp.error}" and "FAIL" in lines[0]
