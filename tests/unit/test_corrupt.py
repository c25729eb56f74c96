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
