"""The analysis tied to the rig: F_CL(z) step prediction vs the real law against the real plant.

Friction off, fine encoder: the in-process lock-step simulation (rig.sim.closedloop, the same cycle
semantics as the bus) must match predict_step_response to within the worst-case quantisation
bound of rig.analysis.step (see docs/analysis.md for the derivation). The HIL version of this
check lives with the HIL tests and calls compare_step_response on a recorded run.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rig.analysis import LoopController, PlantParams, build_loop, closed_loop_signals, compare_step_response
from rig.analysis import predict_step_response as predict
from rig.errors import AnalysisError

REPO = Path(__file__).resolve().parents[2]
CFG = REPO / "controller_c" / "config"
FINE = 2 ** 20
N = 150
AMP = 1.0


def _cfg(name: str, cpr: int) -> Any:
    from rig.inputs.ctrlconfig import load

    cfg = load(CFG / f"{name}.ini")
    return dataclasses.replace(cfg, channels=tuple(dataclasses.replace(c, counts_per_rev=cpr)
                                                   for c in cfg.channels))


def _run(name: str, cpr: int, law: str, wire: bool, J: float = 4e-3,
         ks: float = 2.5e-2) -> tuple[Any, Any, Any, np.ndarray]:
    from plant_py.model import ChannelParams
    from rig.sim.closedloop import simulate_core

    cfg = _cfg(name, cpr)
    p = ChannelParams(J_kgm2=J, ks_Nm_rad=ks, Ts_Nm=0.0, Tr_Nm=0.0, counts_per_rev=cpr)
    ref = np.full((N, 4), AMP)
    res = simulate_core(cfg, [p] * 4, ref, np.zeros_like(ref), law=law, wire=wire)
    w_enc = np.diff(res.counts[:, 0], prepend=0) * (2 * math.pi / cpr) / cfg.dt_s
    return cfg, p, res, w_enc


def test_prediction_alignment_and_final_value() -> None:
    w = predict(LoopController(), PlantParams(), AMP, 400)
    assert w[0] == 0.0 and w[1] == 0.0 and w[2] > 0.1  # u(0) reaches the plant from sample 1
    loop = build_loop(LoopController(), PlantParams())
    assert w[-1] == pytest.approx(AMP * abs(complex(loop.closed_loop(1.0))), rel=1e-4)
    w0 = predict(LoopController(), PlantParams(ks=0.0), AMP, 400)
    assert w0[-1] == pytest.approx(AMP, rel=1e-4)  # no spring: exact velocity tracking at DC


def test_encoder_velocity_is_differenced_angle() -> None:
    loop = build_loop(LoopController(), PlantParams())
    sig = closed_loop_signals(loop, np.full(60, AMP))
    np.testing.assert_allclose(sig.w_encoder, np.diff(sig.theta, prepend=0.0) / loop.dt, atol=1e-12)


@pytest.mark.parametrize("law", ["py", "c"])
@pytest.mark.parametrize("kind", ["encoder", "truth"])
@pytest.mark.parametrize("J,ks", [(4e-3, 2.5e-2), (2e-3, 0.0), (6e-3, 3e-2)])
def test_lockstep_matches_prediction_fine_encoder(request: pytest.FixtureRequest, law: str, kind: str,
                                                  J: float, ks: float) -> None:
    if law == "c":
        request.getfixturevalue("c_build")  # builds libactuator_law.so; never skips the C law
    cfg, p, res, w_enc = _run("memo", FINE, law, wire=False, J=J, ks=ks)
    rec = w_enc if kind == "encoder" else res.w[:, 0]
    cmp = compare_step_response(rec, cfg, p, AMP, kind=kind)
    assert cmp.ok, cmp.summary()
    # the tolerance is what 2^20 counts explains: small against the step
    assert cmp.tolerance.total < 2e-3 * AMP
    # the test can fail: a one-sample misalignment is far outside it
    shifted = np.concatenate([[0.0], rec[:-1]])
    assert not compare_step_response(shifted, cfg, p, AMP, kind=kind).ok


def test_bus_quantisation_included() -> None:
    """wire=True: 1 mV commands and 1e-4 rad/s references, as over the bus (HIL)."""
    cfg, p, res, w_enc = _run("memo", FINE, "py", wire=True)
    cmp_plain = compare_step_response(w_enc, cfg, p, AMP)
    cmp_bus = compare_step_response(w_enc, cfg, p, AMP, voltage_lsb_v=1e-3, reference_lsb_rad_s=1e-4)
    assert cmp_bus.ok, cmp_bus.summary()
    assert cmp_bus.tolerance.voltage > 0 and cmp_plain.tolerance.voltage == 0.0
    assert cmp_bus.max_abs_error > cmp_plain.tolerance.encoder * 0.1  # the voltage LSB does show


def test_coarse_encoder_within_its_larger_bound() -> None:
    """600 counts/rev: the same bound scales with one count and still holds."""
    cfg, p, res, w_enc = _run("memo", 600, "py", wire=False)
    cmp = compare_step_response(w_enc, cfg, p, AMP)
    assert cmp.ok, cmp.summary()
    fine = compare_step_response(w_enc, _cfg("memo", FINE), p, AMP, counts_per_rev=FINE).tolerance
    assert cmp.tolerance.encoder == pytest.approx(fine.encoder * FINE / 600, rel=1e-9)


def test_prediction_refuses_unstable_or_saturated() -> None:
    pi = LoopController(a=(0.0, 0.0, 1.0), b=(0.0, 0.0, 1.0))
    with pytest.raises(AnalysisError, match="unstable"):
        predict(pi, PlantParams(), AMP, 10)
    with pytest.raises(AnalysisError, match="saturated"):
        predict(LoopController(), PlantParams(), 200.0, 50)
    with pytest.raises(AnalysisError):
        compare_step_response([math.nan], LoopController(), PlantParams(), AMP)
