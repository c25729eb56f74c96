"""Corrupted cycles are counted, named and bridged, never scored as astronomic numbers (docs/faults.md)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from rig.errors import ConfigError
from rig.inputs import scenario
from rig.score import corrupt
from rig.score.result import score_channel, score_channel_checked

REPO = Path(__file__).resolve().parents[2]
DT = 0.02


@dataclass
class Arrays:
    counts: np.ndarray
    w_true_rad_s: np.ndarray
    a_true_rad_s2: np.ndarray

    @property
    def cycles(self) -> int:
        return int(self.counts.shape[0])


def _run(n: int = 300) -> tuple[Arrays, np.ndarray, np.ndarray]:
    t = np.arange(n) * DT
    ref = 5.0 * np.sin(2 * np.pi * 0.5 * t)
    acc = 5.0 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t)
    w = np.zeros((n, 4))
    a = np.zeros((n, 4))
    w[2:, :] = ref[:-2, None]  # a 40 ms delayed copy
    a[2:, :] = acc[:-2, None]
    counts = np.cumsum(w * DT / (2 * np.pi / 600), axis=0).round().astype(np.int64)
    return Arrays(counts, w, a), ref, acc


def test_forged_truth_is_bridged_and_named() -> None:
    data, ref, acc = _run()
    clean, _ = score_channel(data, 3, ref, acc, DT, 600, velocity="instant")
    data.w_true_rad_s[100, 3] = 6.4e23  # the random-ID flood's forged truth
    data.a_true_rad_s2[101, 3] = np.inf
    data.w_true_rad_s[150, 3] = -np.inf
    s, source, bad = score_channel_checked(data, 3, ref, acc, DT, 600, velocity="instant")
    assert source == "truth" and bad == [101, 102, 151]
    assert s.R_w < 0.05 and s.R_wdot < 0.1 and abs(s.R_w - clean.R_w) < 0.01
    # the interval convention differences the bridged w itself: the same cycles, still finite and small
    s, source, bad = score_channel_checked(data, 3, ref, acc, DT, 600, velocity="interval")
    assert source == "truth" and bad == [101, 102, 151]
    assert s.R_w < 0.05 and s.R_wdot < 0.2
    assert corrupt.describe(bad) == "3 corrupted cycles (101, 102, 151)"


def test_clean_run_scores_exactly_as_before() -> None:
    from rig.score import metrics

    data, ref, acc = _run()
    s, source, bad = score_channel_checked(data, 0, ref, acc, DT, 600, velocity="instant")
    assert bad == [] and source == "truth"
    assert s == metrics.score(data.w_true_rad_s[:, 0], ref, data.a_true_rad_s2[:, 0], acc, DT)
    s, _, _ = score_channel_checked(data, 0, ref, acc, DT, 600)  # the default, interval
    wi, ai = metrics.scored_signals(data.w_true_rad_s[:, 0], data.a_true_rad_s2[:, 0], DT, "interval")
    assert s == metrics.score(wi, ref, ai, metrics.scored_reference_accel(ref, acc, DT, "interval"), DT)
    data.w_true_rad_s[:, 1] = np.nan  # a real drive: no truth at all -> the encoder, unchanged
    data.a_true_rad_s2[:, 1] = np.nan
    s, source, bad = score_channel_checked(data, 1, ref, acc, DT, 600)
    assert source == "encoder" and bad == []
    assert s == metrics.score_from_encoder(data.counts[:, 1], 600, ref, acc, DT)


def test_forged_counts_on_the_encoder_path() -> None:
    data, ref, acc = _run()
    data.w_true_rad_s[:] = np.nan
    data.a_true_rad_s2[:] = np.nan
    data.counts[200:, 0] += 2**30  # one forged feedback jump: 1.7e6 rad/s in one cycle
    s, source, bad = score_channel_checked(data, 0, ref, acc, DT, 600)
    assert source == "encoder" and bad == [201]
    assert s.R_w < 0.2


def test_bridge_edges() -> None:
    x = np.array([np.inf, 1.0, 2.0, np.nan, 4.0, 1e30])
    bad = corrupt.bad_values(x, 100.0)
    assert bad.tolist() == [True, False, False, False, False, True]
    assert corrupt.bridge(x, bad).tolist()[:3] == [1.0, 1.0, 2.0]
    assert corrupt.bridge(np.array([np.inf]), np.array([True])).tolist() == [0.0]


def test_scenario_key(tmp_path: Path) -> None:
    ctrl = REPO / "controller_c" / "config" / "memo.ini"
    f = tmp_path / "s.toml"
    f.write_text(f'controller = "{ctrl}"\n[profile]\nkind = "wr1"\n[acceptance]\ncorrupted = "exclude"\n')
    assert scenario.load(f).acceptance.corrupted == "exclude"
    f.write_text(f'controller = "{ctrl}"\n[profile]\nkind = "wr1"\n[acceptance]\ncorrupted = "ignore"\n')
    with pytest.raises(ConfigError, match="acceptance.corrupted: must be"):
        scenario.load(f)


def test_describe_names_count_and_first_cycles() -> None:
    from rig.score.corrupt import describe

    assert describe([5]) == "1 corrupted cycle (5)"
    assert describe([3, 9]) == "2 corrupted cycles (3, 9)"
    assert describe([1, 2, 3, 4, 5]) == "5 corrupted cycles (1, 2, 3, 4, 5)"  # all five: no "..."
    assert describe(list(range(1, 8))) == "7 corrupted cycles (1, 2, 3, 4, 5, ...)"
    assert describe([1, 2, 3], limit=2) == "3 corrupted cycles (1, 2, ...)"


def test_values_at_the_physical_limit_are_good_and_incomplete_truth_is_corrupted() -> None:
    """Corrupted means *beyond* +-limit (docs/faults.md); a truth frame with one of w, a missing is
    incomplete, so corrupted; a cycle without any truth frame (both NaN) is absent, not corrupted."""
    lim = corrupt.W_PHYS_MAX_RAD_S
    x = np.array([lim, -lim, np.nextafter(lim, np.inf), -np.inf, np.nan])
    assert list(corrupt.bad_values(x, lim)) == [False, False, True, True, False]
    w = np.array([1.0, np.nan, 1.0, np.nan, 2.0])
    a = np.array([0.5, 0.5, np.nan, np.nan, 0.0])
    assert list(corrupt.truth_mask(w, a)) == [False, True, True, False, False]


def test_bridge_interpolates_integer_samples_too() -> None:
    bad = np.array([False, True, False])
    out = corrupt.bridge(np.array([0, 99, 1]), bad)
    assert out.dtype == np.float64 and list(out) == [0.0, 0.5, 1.0]


def test_score_cycles_numbers_gates_and_names_each_channel() -> None:
    """rig.score.result.score_cycles over a memo case: channel c+1 scored from its own column, the
    memo's row beside every channel, only [acceptance] channels gated, a corrupted cycle fails a gated
    channel under corrupted = "fail" only, and a channel without truth scored from its encoder."""
    from dataclasses import replace

    from rig.inputs.case import load_case
    from rig.inputs.memo import MEMO_RESULTS
    from rig.score.result import score_cycles

    case = load_case(REPO / "scenarios" / "j2e-3_wr1.toml")
    n = case.cycles
    ref, acc = case.w_ref_rad_s, case.wdot_ref_rad_s2
    w, a = np.zeros((n, 4)), np.zeros((n, 4))
    for c, lag in enumerate((2, 0, 1, 0)):  # each channel its own lag; ch4 5 % large
        g = 1.05 if c == 3 else 1.0
        w[lag:, c], a[lag:, c] = g * ref[: n - lag, c], g * acc[: n - lag, c]
    counts = np.cumsum(w * DT / (2 * np.pi / 600), axis=0).round().astype(np.int64)
    data = Arrays(counts, w, a)
    res = score_cycles(case, data)
    ls = [r.score.l for r in res]
    assert [r.channel for r in res] == [1, 2, 3, 4] and ls[:3] == [ls[1] + 2, ls[1], ls[1] + 1]
    assert res[3].score.R_w > 0.04 > res[1].score.R_w
    assert all(r.gated is True and r.violations == [] and r.passed for r in res)
    assert all(r.memo is MEMO_RESULTS[case.scenario.memo_case] for r in res)
    assert [r.score for r in res] == [score_channel_checked(data, c, ref[:, c], acc[:, c], DT, 600,
                                                            "interval")[0] for c in range(4)]

    data.w_true_rad_s[50, 1] = data.w_true_rad_s[50, 2] = 6.4e23  # forged truth on ch2 and ch3
    data.w_true_rad_s[:, 3] = np.nan  # ch4: no truth at all, its encoder
    data.a_true_rad_s2[:, 3] = np.nan
    scn = case.scenario
    acc2 = replace(scn.acceptance, channels=(2,), velocity="instant")
    only2 = replace(case, scenario=replace(scn, memo_case=None, acceptance=acc2))
    res = score_cycles(only2, data)
    assert [r.gated for r in res] == [False, True, False, False] and all(r.memo is None for r in res)
    assert [r.corrupted_cycles for r in res] == [[], [51], [51], []]
    assert res[1].violations == ["1 corrupted cycle (51)"] and not res[1].passed
    assert res[2].violations == [] and res[2].passed  # reported, not gated
    assert res[3].source == "encoder"
    assert [r.score for r in res] == [score_channel_checked(data, c, ref[:, c], acc[:, c], DT, 600,
                                                            "instant")[0] for c in range(4)]
    excl = replace(only2, scenario=replace(only2.scenario, acceptance=replace(only2.scenario.acceptance,
                                                                              corrupted="exclude")))
    assert score_cycles(excl, data)[1].violations == []
    # a gated channel out of its bounds (ch3 after a 5-cycle delay: 100 ms > 60 ms) has violations
    w[5:, 2], w[:5, 2] = ref[: n - 5, 2], 0.0
    data.w_true_rad_s[50, 2] = w[50, 2]
    gated3 = replace(case, scenario=replace(scn, acceptance=replace(scn.acceptance, channels=(3,))))
    res = score_cycles(gated3, data)
    assert res[2].violations and not res[2].passed and res[0].violations == []
    gated1 = replace(case, scenario=replace(scn, acceptance=replace(scn.acceptance, channels=(1,))))
    assert score_cycles(gated1, data)[2].violations == []  # out of bounds but not gated: no violation
