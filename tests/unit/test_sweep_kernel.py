"""The batch path of `rig sweep` (C law + C port of the exact plant, batched scoring) equals the
one-case path (rig.sim.closedloop.simulate_core with the C law, rig.score.metrics.score) count for count,
bit for bit, on random cases through stick-slip, reversals, saturation, end stops and ks = 0."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from plant_py.model import ChannelParams
from rig.inputs import ctrlconfig, profiles
from rig.score.metrics import score, scored_reference_accel, scored_signals
from rig.sim import closedloop
from rig.sweep import kernel
from rig.sweep.evaluate import score_channels

REPO = Path(__file__).resolve().parents[2]
CFG = REPO / "controller_c" / "config"
N_CASES = 320


def _random_case(rng: np.random.Generator) -> tuple[ctrlconfig.ControllerConfig, list[ChannelParams],
                                                    np.ndarray]:
    base = ctrlconfig.load(CFG / str(rng.choice(["memo.ini", "memo_nl.ini", "lead.ini", "pi.ini"])))
    chans = []
    for ch in base.channels:
        kp = ch.kp * float(rng.choice([1.0, rng.uniform(0.3, 3.0)]))
        vlim = float(rng.choice([ch.v_limit_volt, rng.uniform(2.0, 20.0)]))  # low limits saturate
        chans.append(replace(ch, kp=kp, v_limit_volt=vlim, nl_enable=bool(rng.integers(0, 2))))
    ctrl = replace(base, channels=tuple(chans))
    params = []
    for _ in range(4):
        ts = float(rng.uniform(0.0, 0.5))
        params.append(ChannelParams(
            J_kgm2=float(rng.uniform(1e-3, 1e-2)), ks_Nm_rad=float(rng.choice([0.0, rng.uniform(0.0, 5e-2)])),
            kt_ra_Nm_V=float(rng.choice([0.15, rng.uniform(-0.2, 0.3)])), f_Nms_rad=float(rng.uniform(0.0,
                                                                                                      4e-2)),
            Ts_Nm=ts, Tr_Nm=float(rng.uniform(0.0, ts)), load_Nm=float(rng.choice([0.0, rng.uniform(-0.5,
                                                                                                    0.5)])),
            travel_mm=float(rng.choice([590.0, rng.uniform(20.0, 120.0)])),  # short travel: end stops
            counts_per_rev=int(rng.choice([600, 4096]))))
    n = int(rng.integers(50, 340))
    t = profiles.grid(n * ctrl.dt_s, ctrl.dt_s)
    prof = [profiles.by_kind(str(rng.choice(["wr1", "wr2"]))).scaled(float(rng.uniform(0.05, 3.0)))
            .delayed(float(rng.uniform(0.0, 0.5))) for _ in range(4)]
    ref = np.stack([p.sample(t) for p in prof], axis=1)
    return ctrl, params, ref


@pytest.fixture(scope="module")
def cases(c_build: Path) -> list[tuple[ctrlconfig.ControllerConfig, list[ChannelParams], np.ndarray]]:
    rng = np.random.default_rng(20240601)
    return [_random_case(rng) for _ in range(N_CASES)]


def test_batch_equals_one_case_path(cases: list) -> None:  # type: ignore[type-arg]
    refs_in = [np.vectorize(closedloop.wire_reference)(c[2]) for c in cases]
    br = kernel.run_batch([c[0].channels for c in cases], [c[1] for c in cases], refs_in, 0.02)
    seen = {"stuck": 0, "sat": 0, "stop": 0, "reversal": 0}
    for i, (ctrl, params, ref) in enumerate(cases):
        r = closedloop.simulate_core(ctrl, params, ref, np.gradient(ref, ctrl.dt_s, axis=0))
        n = ref.shape[0]
        assert br.status[i] == 0
        for name, a, b in (("counts", r.counts, br.counts), ("u", r.u_V, br.u), ("w", r.w, br.w),
                           ("wdot", r.wdot, br.wdot), ("theta", r.theta_rad, br.theta),
                           ("sat", r.saturated, br.sat), ("stuck", r.stuck, br.stuck)):
            assert np.array_equal(a, b[i, :n]), f"case {i}: {name} differs"
        assert not br.w[i, n:].any()
        seen["stuck"] += int(r.stuck.any())
        seen["sat"] += int(r.saturated.any())
        stops = np.array([p.stop_rad for p in params])
        seen["stop"] += int((np.abs(r.theta_rad) == stops).any())
        seen["reversal"] += int((np.diff(np.sign(r.w), axis=0) != 0).any())
    # the random set really covers the hard paths
    assert min(seen.values()) >= 20, seen


@pytest.mark.parametrize("velocity", ["instant", "interval"])
def test_batched_scores_equal_metrics_score(cases: list, velocity: str) -> None:  # type: ignore[type-arg]
    rng = np.random.default_rng(3)
    chans = []
    for _, _, ref in cases[:60]:
        for c in range(4):
            w = ref[:, c] * rng.uniform(0.5, 1.5) + rng.normal(0, 0.1, ref.shape[0])
            chans.append((w, np.gradient(w, 0.02), ref[:, c], np.gradient(ref[:, c], 0.02)))
    chans.append(chans[0])  # a duplicate is scored once and reused
    chans.append((np.zeros(40), np.zeros(40), np.zeros(40), np.zeros(40)))  # zero reference: nan
    got = score_channels(chans, 0.02, batch=16, velocity=velocity)
    for (w, wd, r, rd), s in zip(chans, got, strict=True):
        wv, av = scored_signals(w, wd, 0.02, velocity)
        exp = score(wv, r, av, scored_reference_accel(r, rd, 0.02, velocity), 0.02)
        assert (s.l, s.N, s.at_limit, s.delay_s) == (exp.l, exp.N, exp.at_limit, exp.delay_s)
        np.testing.assert_array_equal([s.R_w, s.R_wdot], [exp.R_w, exp.R_wdot])


def test_rejected_law_config_is_a_status_not_a_crash(c_build: Path) -> None:
    ctrl = ctrlconfig.load(CFG / "memo.ini")
    bad = replace(ctrl.channels[0], a=(0.0, 0.0, 0.0))
    ref = np.zeros((10, 4))
    br = kernel.run_batch([(bad, *ctrl.channels[1:]), ctrl.channels], [[ChannelParams()] * 4] * 2,
                          [ref, ref], 0.02)
    assert list(br.status) == [-1, 0]

