"""docs/reference.md §4 measures on synthetic signals with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.inputs import memo
from rig.inputs.acceptance import Bounds
from rig.score import metrics as M
from rig.sweep.scoring import score_many

DT = 0.02


def _ref(n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) * DT
    w = np.sin(2 * np.pi * 0.5 * t) * np.exp(-0.3 * t)
    return w, np.gradient(w, DT)


@pytest.mark.parametrize("shift", [0, 1, 2, 3, 7])
def test_shifted_copy_gives_exact_delay_and_zero_error(shift: int) -> None:
    r, rd = _ref()
    w = np.concatenate([np.zeros(shift), r])  # response = reference delayed, recorded longer
    wd = np.concatenate([np.zeros(shift), rd])
    s = M.score(w, r, wd, rd, DT)
    assert s.l == shift and s.delay_s == pytest.approx(shift * DT)
    assert s.R_w == pytest.approx(0.0, abs=1e-12) and s.R_wdot == pytest.approx(0.0, abs=1e-12)
    assert r.size + shift == s.N


def test_scaled_copy_gives_known_ratio() -> None:
    r, rd = _ref()
    s = M.score(1.1 * r, r, 0.7 * rd, rd, DT)
    assert s.l == 0
    assert s.R_w == pytest.approx(0.1, rel=1e-9) and s.R_wdot == pytest.approx(0.3, rel=1e-9)


def test_negative_shift_is_not_searched() -> None:
    """A response that leads the reference cannot be explained by j >= 0."""
    r, rd = _ref()
    s = M.score(r[3:], r, rd[3:], rd, DT)
    assert s.l == 0 and s.R_w > 0.05


def test_noise_gives_rms_ratio() -> None:
    r, rd = _ref(5000)
    rng = np.random.default_rng(1)
    sigma = 0.05 * math.sqrt(np.mean(r**2))
    w = np.concatenate([np.zeros(2), r + rng.normal(0, sigma, r.size)])
    s = M.score(w, r, np.concatenate([np.zeros(2), rd]), rd, DT)
    assert s.l == 2
    assert s.R_w == pytest.approx(0.05, rel=0.05)


def test_shift_limit_flagged() -> None:
    r, rd = _ref()
    s = M.score(np.concatenate([np.zeros(40), r]), r, np.concatenate([np.zeros(40), rd]), rd, DT,
                max_shift_s=0.2)
    assert s.l == 10 and s.at_limit
    assert Bounds(R_w_max=10, R_wdot_max=10, delay_max_s=1).violations(s)


def test_bounds() -> None:
    b = Bounds()
    ok = M.Score(R_w=0.1, R_wdot=0.5, delay_s=3 * DT, l=3, N=100)
    assert b.passes(ok)  # at the bounds passes (60 ms = 3 samples despite binary rounding)
    assert not b.passes(M.Score(R_w=0.1001, R_wdot=0.1, delay_s=0.0, l=0, N=1))
    assert not b.passes(M.Score(R_w=0.0, R_wdot=0.1, delay_s=4 * DT, l=4, N=1))
    assert not b.passes(M.Score(R_w=math.nan, R_wdot=0.1, delay_s=0.0, l=0, N=1))
    assert Bounds(R_w_max=None).passes(M.Score(R_w=5.0, R_wdot=0.1, delay_s=0.0, l=0, N=1))


def test_zero_reference_is_nan() -> None:
    z = np.zeros(10)
    s = M.score(z + 1, z, z, z, DT)
    assert math.isnan(s.R_w) and math.isnan(s.R_wdot)


def test_encoder_velocity_and_fallback() -> None:
    cpr = 600
    counts = np.array([0, 10, 30, 60, 60])
    w = M.encoder_velocity(counts, cpr, DT)
    q = 2 * np.pi / cpr / DT
    assert np.allclose(w, [0, 10 * q, 20 * q, 30 * q, 0])
    assert np.allclose(M.differentiate(np.array([0.0, 1.0, 2.0]), DT), [50.0, 50.0, 50.0])
    # a ramp velocity reconstructed from encoder counts scores close to the truth
    t = np.arange(200) * DT
    wt = np.where(t < 2, 10 * t, 20 - 10 * (t - 2)).clip(min=0)
    theta = np.cumsum(wt) * DT
    c = np.floor(theta * cpr / (2 * np.pi)).astype(int)
    s = M.score_from_encoder(c, cpr, wt, np.gradient(wt, DT), DT)
    assert s.R_w < 0.1 and s.l <= 1


def test_memo_table() -> None:
    assert len(memo.MEMO_RESULTS) == 13
    m = memo.MEMO_RESULTS[memo.memo_key("wr1", 4e-3, 2.5e-2)]
    assert (m.delay_ms, m.R_w, m.R_wdot) == (40, 0.07, 0.20)
    assert memo.memo_key("0.25wr1", 2e-3, 2.5e-2, nonlinear=True) == "0.25wr1_nl/J2e-3/ks2.5e-2"
    assert memo.MEMO_RESULTS["0.25wr1_nl/J4e-3/ks2.5e-2"].R_w == 0.09  # not the printed 0.9
    assert not memo.memo_bounds_met("wr1/J6e-3/ks2.5e-2") and memo.memo_bounds_met("wr1/J4e-3/ks2.5e-2")


def test_scored_signals_conventions() -> None:
    """instant: the truth as it is; interval: the average over [t_k-1, t_k] and its difference. For a
    constant acceleration a the trapezoid is exact: w_i(k) = a (t_k - dt/2) = (theta_k - theta_k-1)/dt."""
    dt, a = 0.02, 3.0
    t = np.arange(50) * dt
    w, wdot = a * t, np.full(50, a)
    wi, ai = M.scored_signals(w, wdot, dt, "instant")
    assert np.array_equal(wi, w) and np.array_equal(ai, wdot)
    wi, ai = M.scored_signals(w, wdot, dt, "interval")
    theta = a * t**2 / 2
    np.testing.assert_allclose(wi[1:], np.diff(theta) / dt, rtol=1e-12)
    assert wi[0] == 0.0 and ai[0] == 0.0  # sample -1 repeats sample 0
    np.testing.assert_allclose(ai[2:], a, rtol=1e-9)
    # batched along the last axis, the same values row by row
    wb, ab = M.scored_signals(np.stack([w, 2 * w]), np.stack([wdot, wdot]), dt, "interval")
    np.testing.assert_array_equal(wb[0], wi)
    np.testing.assert_array_equal(wb[1], M.scored_signals(2 * w, wdot, dt, "interval")[0])
    with pytest.raises(ValueError, match="velocity"):
        M.scored_signals(w, wdot, dt, "average")


def test_scored_reference_accel_conventions() -> None:
    """instant: the profile's own acceleration; interval: the simple difference of the sampled
    reference velocity (the second difference of its rectangular integral), sample -1 = sample 0.
    A sine reference shows the half-sample lag of the difference against the analytic value."""
    dt = 0.02
    t = np.arange(200) * dt
    wr, ar = np.sin(2.0 * t), 2.0 * np.cos(2.0 * t)
    assert np.array_equal(M.scored_reference_accel(wr, ar, dt, "instant"), ar)
    ai = M.scored_reference_accel(wr, ar, dt, "interval")
    assert ai[0] == 0.0
    np.testing.assert_allclose(ai[1:], np.diff(wr) / dt, rtol=1e-12)
    theta_r = np.cumsum(wr) * dt  # the controller's rectangular integral of the reference
    np.testing.assert_allclose(ai[2:], np.diff(theta_r, 2) / dt**2, rtol=1e-9, atol=1e-9)
    # the difference is centred at t_k - dt/2
    np.testing.assert_allclose(ai[1:], 2.0 * np.cos(2.0 * (t[1:] - dt / 2)), atol=2e-4)
    # batched along the last axis, the same values row by row
    ab = M.scored_reference_accel(np.stack([wr, 3 * wr]), np.stack([ar, ar]), dt, "interval")
    np.testing.assert_array_equal(ab[0], ai)
    np.testing.assert_allclose(ab[1], 3 * ai, rtol=1e-12)
    with pytest.raises(ValueError, match="velocity"):
        M.scored_reference_accel(wr, ar, dt, "average")


def test_velocity_conventions_agree_across_layers() -> None:
    """rig.inputs (which may not import rig.score) keeps its own copy of the names and the default."""
    from rig.inputs.acceptance import VELOCITY_CONVENTIONS, Acceptance

    assert VELOCITY_CONVENTIONS == M.VELOCITY_CONVENTIONS
    assert Acceptance().velocity == M.DEFAULT_VELOCITY == "interval"


@pytest.mark.parametrize("late", [24, 25])
def test_default_search_reaches_the_half_second_limit(late: int) -> None:
    """MAX_SHIFT_S = 0.5 s at 20 ms: j = 0..25 (26 shifts, round(0.5 / 0.02), not the 24 that
    0.5 // 0.02 gives in floating point). A response 25 samples late is found at l = 25 and
    flagged at_limit; 24 samples is inside the range. The sweep's batch scoring agrees."""
    assert 0.5 // DT == 24.0  # the floating-point trap the range must not fall into
    r, rd = _ref()
    w, wd = np.concatenate([np.zeros(late), r]), np.concatenate([np.zeros(late), rd])
    s = M.score(w, r, wd, rd, DT)
    assert s.l == late and s.delay_s == pytest.approx(late * DT)
    assert s.R_w == pytest.approx(0.0, abs=1e-12)
    assert s.at_limit == (late == 25)
    n = w.size
    many = score_many(w[None, :], np.concatenate([r, np.zeros(late)])[None, :], wd[None, :],
                      np.concatenate([rd, np.zeros(late)])[None, :], DT)[0]
    assert (many.l, many.at_limit, many.N) == (s.l, s.at_limit, n)
    assert many.R_w == pytest.approx(s.R_w, abs=1e-12) and many.R_wdot == pytest.approx(s.R_wdot, abs=1e-12)


def test_a_response_beyond_the_limit_is_flagged_not_found() -> None:
    r, rd = _ref()
    s = M.score(np.concatenate([np.zeros(26), r]), r, np.concatenate([np.zeros(26), rd]), rd, DT)
    assert s.l == 25 and s.at_limit and s.R_w > 0.0


def test_encoder_velocity_is_the_documented_difference() -> None:
    """docs/reference.md §2: w(k) = (counts(k) - counts(k-1)) 2 pi / cpr / dt, counts(-1) = counts0
    (default counts(0): w(0) = 0)."""
    from rig.score.metrics import differentiate, encoder_velocity

    k = 2 * math.pi / 600 / 0.02
    w = encoder_velocity([10, 12, 11, 11, 20], 600, 0.02)
    assert w.dtype == np.float64 and list(w) == pytest.approx([0.0, 2 * k, -k, 0.0, 9 * k], abs=1e-12)
    assert list(encoder_velocity([10, 12], 600, 0.02, counts0=7)) == pytest.approx([3 * k, 2 * k])
    assert encoder_velocity([], 600, 0.02).shape == (0,)
    big = encoder_velocity(np.array([2**40, 2**40 + 3]), 4096, 0.01)  # unwrapped 64-bit counts
    assert big[1] == pytest.approx(3 * 2 * math.pi / 4096 / 0.01)
    # centred in the middle, one-sided at the ends
    a = differentiate([0.0, 1.0, 4.0, 9.0], 0.5)
    assert list(a) == pytest.approx([2.0, 4.0, 8.0, 10.0])
    assert list(differentiate([3.0], 0.5)) == [0.0] and differentiate([], 0.5).shape == (0,)
    assert list(differentiate([1.0, 2.0], 0.5)) == pytest.approx([2.0, 2.0])


def test_encoder_counts_of_any_integer_type_give_signed_velocity() -> None:
    """Counts from a decoder may come unsigned: a decreasing count is still a negative velocity."""
    k = 2 * math.pi / 600 / 0.02
    w = M.encoder_velocity(np.array([100, 90, 95], dtype=np.uint16), 600, 0.02)
    assert list(w) == pytest.approx([0.0, -10 * k, 5 * k])
    one = M.differentiate(np.array([3]), 0.02)  # one sample: no slope, as floats like the rest
    assert one.dtype == np.float64 and list(one) == [0.0]


def test_encoder_fallback_passes_counts0_and_the_shift_limit() -> None:
    """score_from_encoder = score(encoder_velocity(counts, counts0), ...) with the caller's max_shift_s."""
    cpr, dt = 600, 0.02
    r, rd = _ref(200)
    counts = np.round(np.cumsum(np.concatenate([np.zeros(12), r])) * dt * cpr / (2 * math.pi)).astype(int)
    w = M.encoder_velocity(counts, cpr, dt, counts0=-50)
    want = M.score(w, r, M.differentiate(w, dt), rd, dt, max_shift_s=0.1)
    got = M.score_from_encoder(counts, cpr, r, rd, dt, max_shift_s=0.1, counts0=-50)
    assert got == want and got.l == 5 and got.at_limit
    assert M.score_from_encoder(counts, cpr, r, rd, dt, counts0=-50).l == 12


def test_bad_inputs_are_errors() -> None:
    """Mismatched lengths on either side, and a period that is not a positive finite number."""
    r, rd = _ref(20)
    with pytest.raises(ValueError, match="matching lengths"):
        M.score(r, r, rd[:-1], rd, DT)
    with pytest.raises(ValueError, match="matching lengths"):
        M.score(r, r, rd, rd[:-1], DT)
    for dt in (0.0, -0.02, math.inf, math.nan):
        with pytest.raises(ValueError, match="dt_s"):
            M.score(r, r, rd, rd, dt)


def test_scored_signals_are_floats_and_one_sample_has_no_slope() -> None:
    w, a = M.scored_signals([1, 2, 3], [0, 1, 0], DT, "instant")
    assert w.dtype == np.float64 and a.dtype == np.float64
    w, a = M.scored_signals([1, 2, 3], [0, 1, 0], DT, "interval")
    assert list(w) == [1.0, 1.5, 2.5] and list(a) == pytest.approx([0.0, 25.0, 50.0])
    w, a = M.scored_signals([4.0], [7.0], DT, "interval")  # sample -1 repeats sample 0
    assert list(w) == [4.0] and list(a) == [0.0]


def test_one_sample_scores() -> None:
    s = M.score([1.0], [2.0], [0.0], [1.0], DT)
    assert (s.l, s.N, s.at_limit) == (0, 1, False) and s.R_w == pytest.approx(0.5) and s.R_wdot == 1.0


def test_the_shift_range_is_0_to_min_of_the_limit_and_n_minus_1() -> None:
    """j = 0 .. min(round(max_shift/dt), N - 1): a response N - 1 samples late is found and flagged at
    the range's end, no shift past the record is tried, a limit of 0 s searches no shift (and flags
    none), and a limit of one sample flags l = 1."""
    ref = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    z = np.zeros(5)
    late4 = M.score(np.array([0.0, 0.0, 0.0, 0.0, 1.0]), ref, z, ref, DT)
    assert (late4.l, late4.at_limit, late4.R_w) == (4, True, 0.0)
    assert M.score(z, ref, z, ref, DT).l == 0  # shifting the reference out of the record is no fit
    r, rd = _ref(50)
    w, wd = np.concatenate([[0.0], r]), np.concatenate([[0.0], rd])
    s0 = M.score(w, r, wd, rd, DT, max_shift_s=0.0)
    assert (s0.l, s0.at_limit) == (0, False)
    w2, wd2 = np.concatenate([[0.0, 0.0], r]), np.concatenate([[0.0, 0.0], rd])
    s1 = M.score(w2, r, wd2, rd, DT, max_shift_s=DT)
    assert (s1.l, s1.at_limit) == (1, True)


def test_scored_reference_accel_is_float_and_starts_at_rest() -> None:
    """The reference acceleration by convention: "instant" the profile's own, "interval" the simple
    difference of the reference velocity with sample -1 = sample 0 (wdot(0) = 0), always as floats."""
    a = M.scored_reference_accel([0, 1, 3], [5, 6, 7], DT, "instant")
    assert a.dtype == np.float64 and list(a) == [5.0, 6.0, 7.0]
    a = M.scored_reference_accel([0, 1, 3], [5, 6, 7], DT, "interval")
    assert a.dtype == np.float64 and list(a) == pytest.approx([0.0, 50.0, 100.0])
    assert list(M.scored_reference_accel([2.0], [9.0], DT, "interval")) == [0.0]
    empty = M.scored_reference_accel(np.zeros(0, dtype=np.int64), np.zeros(0), DT, "interval")
    assert empty.shape == (0,) and empty.dtype == np.float64
