"""The platform load term in C (plant_c/platload.c through plant_py/cbind.py CPlatformLoad) against
plant_py/platload.py's PlatformLoad: the same states in, the same terms out within 1e-9 relative,
along cue trajectories and inside a plant run; a length no pose has is counted the same way."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from plant_py import cbind
from plant_py import platform as pf
from plant_py.model import ChannelParams, ChannelState, Plant
from plant_py.platload import LOAD_MOVE_M, LOAD_TOL_M, PlatformLoad

LIB, WHY = cbind.load_library()
if LIB is None:
    pytest.skip(f"libactuator_plant.so: {WHY}", allow_module_level=True)

REPO = Path(__file__).resolve().parents[2]
GEO = pf.geometry_from_table(tomllib.loads((REPO / "platform" / "memo.toml").read_text()))
EX = np.array([0.3, math.radians(17), math.radians(25), math.radians(12)])  # the memo's excursions
REL = 1e-9


def _close(c: object, py: object) -> bool:
    a, b = np.asarray(c, float), np.asarray(py, float)
    return bool(np.max(np.abs(a - b)) <= REL * max(float(np.max(np.abs(b))), 1e-12))


def _cue(t_s: float, amp: np.ndarray) -> np.ndarray:
    """A pose in every DOF at once, each at its own frequency (rad/s 1.3, 2.1, 0.7, 1.7)."""
    return amp * np.sin(np.array([1.3, 2.1, 0.7, 1.7]) * t_s)


# every DOF together at 10 % and 30 % of the excursions, each alone at 75 % (the memo's cue)
CUES = [(0.1, (1, 1, 1, 1)), (0.3, (1, 1, 1, 1))] + [(0.75, tuple(int(i == d) for i in range(4)))
                                                     for d in range(4)]


@pytest.mark.parametrize(("fraction", "dofs"), CUES)
def test_the_terms_equal_pythons_along_a_cue(fraction: float, dofs: tuple[int, ...]) -> None:
    py, c = PlatformLoad(GEO), cbind.CPlatformLoad(GEO, LIB)
    dt = 0.02
    amp = fraction * EX * np.array(dofs)
    prev = pf.motor_angles(GEO, _cue(0.0, amp))
    w_prev = np.zeros(4)
    for k in range(1, 300):
        th = pf.motor_angles(GEO, _cue(k * dt, amp))
        w = (th - prev) / dt
        acc = (w - w_prev) / dt
        states = [ChannelState(theta_rad=float(t), w_rad_s=float(v), accel_rad_s2=float(a))
                  for t, v, a in zip(th, w, acc, strict=True)]
        for mine, ref in zip(c.terms(states), py.terms(states), strict=True):
            assert _close(mine, ref), (k, mine, ref)
        assert _close(c.state.q, py.q)
        prev, w_prev = th, w
    assert c.errors == py.errors == 0


def test_a_plant_run_with_the_c_term_follows_the_python_one() -> None:
    base = [pf.channel_params(GEO, i, ChannelParams()) for i in range(4)]
    runs = []
    for load in (PlatformLoad(GEO), cbind.CPlatformLoad(GEO, LIB)):
        plant = Plant(base, load=load)
        rows = []
        for k in range(250):  # 5 s of voltages that move every DOF
            v = [6.0 * math.sin(0.9 * k * 0.02 + i) for i in range(4)]
            plant.step(0.02, v)
            rows.append([(s.theta_rad, s.w_rad_s, s.accel_rad_s2) for s in plant.states])
        runs.append(np.array(rows))
    py_rows, c_rows = runs
    assert np.max(np.abs(py_rows[..., 0])) > 10.0  # the jacks did move (rad)
    scale = np.max(np.abs(py_rows), axis=(0, 1))
    assert np.all(np.max(np.abs(c_rows - py_rows), axis=(0, 1)) <= 1e-8 * scale)


GOOD_TH = pf.motor_angles(GEO, [0.05, 0.0, 0.0, 0.0])
GOOD = [ChannelState(theta_rad=float(t)) for t in GOOD_TH]
BAD = [ChannelState(theta_rad=t, accel_rad_s2=1.0) for t in (-45.0, -45.0, 74.0, 74.0)]  # no pose


def _moved(by_rad: float) -> list[ChannelState]:
    """GOOD with jack 3 moved by by_rad (the others as they are)."""
    return [ChannelState(theta_rad=float(t) + (by_rad if i == 2 else 0.0)) for i, t in enumerate(GOOD_TH)]


def test_lengths_no_pose_has_are_counted_and_keep_the_last_loads() -> None:
    py, c = PlatformLoad(GEO, move_m=0.0), cbind.CPlatformLoad(GEO, LIB, move_m=0.0)
    for states in (GOOD, BAD, GOOD):
        for mine, ref in zip(c.terms(states), py.terms(states), strict=True):
            assert _close(mine, ref)
    assert c.errors == py.errors == 1


def test_the_loads_are_derived_when_a_jack_moved_more_than_the_threshold() -> None:
    py, c = PlatformLoad(GEO), cbind.CPlatformLoad(GEO, LIB)
    move_rad = LOAD_MOVE_M * GEO.rad_per_m
    assert py.move_rad == c.params.move_rad == move_rad
    # the threshold made one that a step meets exactly: x - theta_3 == d with no rounding (x and
    # theta_3 within 2x of each other), so that <= and < differ
    x = float(GOOD_TH[2]) + move_rad
    d = x - float(GOOD_TH[2])
    assert _moved(d)[2].theta_rad - float(GOOD_TH[2]) == d
    py.move_rad = c.params.move_rad = d
    # derived at GOOD; a move of exactly the threshold holds (no pose is sought: the same q), a
    # move beyond it derives; a failed derivation (BAD) is tried again at every step while the
    # jacks stay beyond it, and a step back within it of the last derivation holds without one
    steps = [(GOOD, 0, True), (_moved(d), 0, False), (_moved(move_rad * 1.001), 0, True),
             (BAD, 1, False), (BAD, 2, False), (_moved(move_rad * 1.001), 2, False), (BAD, 3, False)]
    for states, errors, derives in steps:
        q_before = list(py.q)
        for mine, ref in zip(c.terms(states), py.terms(states), strict=True):
            assert _close(mine, ref)
        assert c.errors == py.errors == errors
        assert (py.q != q_before) == derives and _close(c.state.q, py.q)
    assert c.derived == py.derived == 2  # GOOD and the move beyond the threshold (not the neutral init)
    # a held step carries the loads along the springs: ks theta + load as at the derivation plus
    # K_theta's row . (theta - theta*)
    d_j, d_ks, d_load = py.terms(_moved(move_rad * 1.001))
    ref = np.asarray([s.theta_rad for s in _moved(move_rad * 1.001)])  # the last derivation's angles
    d_j2, d_ks2, d_load2 = py.terms(_moved(move_rad * 1.001 - 0.5 * move_rad))
    assert d_j2 == d_j and d_ks2 == d_ks
    th1 = np.asarray([s.theta_rad for s in _moved(move_rad * 1.001)])
    th2 = np.asarray([s.theta_rad for s in _moved(move_rad * 1.001 - 0.5 * move_rad)])
    k = py.K
    assert np.allclose(np.asarray(d_load2) + np.asarray(d_ks2) * (th2 - ref) - np.asarray(d_load)
                       - np.asarray(d_ks) * (th1 - ref), k @ (th2 - th1), rtol=1e-12, atol=1e-15)


def test_the_params_are_the_geometry() -> None:
    p = cbind.platload_params(GEO)
    assert list(p.neutral_m) == [float(x) for x in GEO.neutral_m]
    assert p.rad_per_m == GEO.rad_per_m and p.max_iter == pf.FORWARD_MAX_ITER
    assert p.move_rad == LOAD_MOVE_M * GEO.rad_per_m and p.tol_m == LOAD_TOL_M
    assert bytes(cbind.platload_params_array([GEO, GEO])[1].tobytes()) == bytes(p)
    with pytest.raises(pf.PlantError, match="4 channels"):
        cbind.CPlatformLoad(GEO, LIB).terms([ChannelState()] * 3)
