"""`rig analyze --drive cst`: the loop with a torque-mode drive (rig/analysis/torque.py, docs/analysis.md)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal

from plant_py import ChannelParams, Plant
from rig.analysis import LoopController, PlantParams, analyse, build_loop
from rig.analysis.cli import main as cli_main
from rig.analysis.torque import build_cst_loop, cst_plant, kd_of, ke_of
from rig.errors import AnalysisError

PLANTS = [PlantParams(), PlantParams(J=2e-3), PlantParams(J=6e-3), PlantParams(ks=0.0)]


@pytest.mark.parametrize("plant", PLANTS, ids=["nominal", "J2e-3", "J6e-3", "ks0"])
def test_ideal_conversion_and_current_loop_is_the_voltage_loop(plant: PlantParams) -> None:
    # kD + (kT/ra) kE = f exactly (up to one rounding), so the continuous plants are the same; what is
    # left is the rounding of cont2discrete/ss2tf on a 2x2 system: 1e-9 is far above it (~1e-13 seen)
    # and far below any difference the conversions make (0.1 dB and more, below).
    ctl = LoopController()
    v, c = analyse(build_loop(ctl, plant)), analyse(build_cst_loop(ctl, plant, "ideal", 0.0))
    assert v.stable == c.stable
    for name in ("gain_margin_db", "phase_margin_deg", "bandwidth_hz", "pole_radius", "phase_2hz_deg"):
        a, b = getattr(v, name), getattr(c, name)
        assert (a is None) == (b is None), name
        if a is not None:
            assert b == pytest.approx(a, abs=1e-9), name


def test_first_order_current_loop_tends_to_the_ideal_one() -> None:
    # The lag of wc/(s + wc) at the gain crossover f_x is atan(2 pi f_x / wc): the phase margin can
    # lose about that much, and the loss must vanish as wc -> inf.
    ctl, plant = LoopController(), PlantParams()
    ideal = analyse(build_cst_loop(ctl, plant, "ideal", 0.0))
    assert ideal.phase_margin_deg is not None and ideal.phase_margin_hz is not None
    dpm, dgm = [], []
    for bw in (20.0, 200.0, 2000.0, 2e4, 2e6):
        r = analyse(build_cst_loop(ctl, plant, "ideal", bw))
        assert r.phase_margin_deg is not None and r.gain_margin_db is not None
        lag_deg = math.degrees(math.atan(ideal.phase_margin_hz / bw))
        dpm.append(ideal.phase_margin_deg - r.phase_margin_deg)
        dgm.append(ideal.gain_margin_db - r.gain_margin_db)  # type: ignore[operator]
        assert 0 < dpm[-1] <= 1.5 * lag_deg
    assert dpm == sorted(dpm, reverse=True) and dgm == sorted(dgm, reverse=True)
    assert dpm[-1] < 1e-4 and abs(dgm[-1]) < 1e-4  # 2 MHz: the ideal loop


def test_measured_conversion_matches_a_time_simulation_of_the_drive() -> None:
    # Open loop: u(k) is a step; the controller converts T(k) = kT/ra (u(k) - kE (th(k) - th(k-1))/dt) and
    # the drive applies T(k) from sample k+1 (the computation delay, as u's own). The emulator's
    # torque-mode Plant (f = kD, no friction) must give the angles the discrete model predicts; the
    # model has no computation delay for u itself (that is L(z)'s 1/z), so u is fed one sample late too.
    plant, dt, n = PlantParams(), 0.02, 60
    kE, g = ke_of(plant), plant.kt_ra
    sim = Plant([ChannelParams(f_Nms_rad=kd_of(plant), Ts_Nm=0.0, Tr_Nm=0.0)])
    u = np.ones(n)
    th = [0.0, 0.0]  # th[-2], th[-1]: theta(j - 1), theta(j); at rest before j = 0
    pending = 0.0  # the torque computed at SYNC j - 1, applied over [j, j + 1]
    for j in range(n):
        applied, pending = pending, g * (u[j] - kE * (th[-1] - th[-2]) / dt)
        sim.step(dt, [applied / g])  # the torque as its volts-equivalent (ideal current loop)
        th.append(sim.states[0].theta_rad)
    num, den = cst_plant(plant, dt, "measured")
    _, y = signal.dlsim((num, den, dt), np.concatenate([[0.0], u[:-1]]))
    assert np.allclose(np.asarray(th[1:-1]), y.ravel(), rtol=1e-8, atol=1e-12)
    assert th[-1] > 1.0  # the motor turned


def test_conversions_move_the_margins_as_documented() -> None:
    ctl, plant = LoopController(), PlantParams()
    v = analyse(build_loop(ctl, plant))
    m = analyse(build_cst_loop(ctl, plant, "measured"))
    z = analyse(build_cst_loop(ctl, plant, "none"))
    assert m.stable and z.stable
    assert v.gain_margin_db - m.gain_margin_db > 1.0  # type: ignore[operator]  # the late kE w costs GM
    assert v.phase_margin_deg - z.phase_margin_deg > 10.0  # type: ignore[operator]  # no damping: PM
    with pytest.raises(AnalysisError, match="conversion"):
        cst_plant(plant, 0.02, "bogus")


def test_cli_drive_cst_side_by_side(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["--drive", "cst", "--current-bw-hz", "500"]) == 0
    out = capsys.readouterr().out
    assert "voltage mode vs CST drive (first-order current loop 500 Hz" in out
    for row in ("voltage", "cst ideal", "cst measured", "cst none"):
        assert f"   {row} " in out
    assert cli_main(["--drive", "cst", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d["reports"]) == {"voltage", "cst ideal", "cst measured", "cst none"}
    rep = d["reports"]
    assert rep["cst ideal"]["gain_margin_db"] == pytest.approx(rep["voltage"]["gain_margin_db"])
    assert cli_main(["--drive", "cst", "--sweep"]) == 2
    assert cli_main(["--drive", "cst", "--current-bw-hz", "-1"]) == 2
    err = capsys.readouterr().err
    assert "not modelled for the torque-mode plant" in err and "must be >= 0" in err
    assert "Traceback" not in err
