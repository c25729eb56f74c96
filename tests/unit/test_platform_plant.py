"""A [platform] scenario's plant side (plant_py.config.load_plant_doc, plant_py.platform.channel_params,
plant_py.platload.PlatformLoad): the channels' constant part and stroke from the platform, the
located errors, and what the load term adds at a step's start."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from plant_py import platform as pf
from plant_py.config import load_plant_doc, load_plant_file
from plant_py.errors import PlantError
from plant_py.model import ChannelParams, ChannelState, Plant
from plant_py.platload import LOAD_TOL_M, PlatformLoad

REPO = Path(__file__).resolve().parents[2]
MEMO = tomllib.loads((REPO / "platform" / "memo.toml").read_text())
CUE = '[platform]\n[[platform.cue]]\ndof = "heave"\nfraction = 0.5\n'


def _doc(extra: str = "") -> dict:  # type: ignore[type-arg]
    return tomllib.loads(CUE + extra)


def test_the_channels_take_the_jacks_stroke_and_rotor() -> None:
    cfg = load_plant_doc(_doc(), "s.toml", REPO / "scenarios")
    geo = cfg.platform
    assert geo is not None
    lo, hi = geo.length_limits_m()
    for i, p in enumerate(cfg.channels):
        assert (p.J_kgm2, p.ks_Nm_rad, p.lead_mm) == (5e-4, 0.0, 25.0)
        # the emulator's end stops are the jack's stroke ends the kinematics check against
        assert p.stop_lo_rad == pytest.approx((lo[i] - geo.neutral_m[i]) * geo.rad_per_m, abs=1e-9)
        assert p.stop_rad == pytest.approx((hi[i] - geo.neutral_m[i]) * geo.rad_per_m, abs=1e-9)
    front, rear = cfg.channels[0], cfg.channels[2]
    assert (front.travel_mm, front.neutral_offset_mm) == (415.0, -27.5)  # 180 mm above fully retracted
    assert (rear.travel_mm, rear.neutral_offset_mm) == (590.0, 0.0)
    assert front.stop_lo_rad * 25.0 / (2 * math.pi) == pytest.approx(-180.0)


def test_the_plant_file_reader_sees_the_platform_as_the_rig_does(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('[plant]\nTs_Nm = 0.3\n' + CUE.replace("[platform]\n", '[platform]\nmass_kg = 500.0\n'))
    cfg = load_plant_file(f)
    assert cfg.platform is not None and cfg.platform.mass_kg == 500.0
    assert cfg.channels[1].Ts_Nm == 0.3 and cfg.channels[1].travel_mm == 415.0


@pytest.mark.parametrize("extra, match", [
    ("[plant]\nJ_kgm2 = 4e-3\n", r"s.toml: plant.J_kgm2: not with \[platform\]"),
    ("[plant.ch3]\ntravel_mm = 100.0\n", r"s.toml: plant.ch3.travel_mm: not with \[platform\]"),
    ("[platform.jack2]\nrotor_kgm2 = 0.0\n", r"s.toml: platform.jack2.rotor_kgm2: must be > 0"),
    ("[platform.jack9]\nx = 1\n", r"s.toml: platform.jack9: expected"),
])
def test_located_errors(extra: str, match: str) -> None:
    with pytest.raises(PlantError, match=match):
        load_plant_doc(_doc(extra), "s.toml", REPO)


def test_the_term_adds_the_pose_loads_and_the_coupling() -> None:
    geo = pf.geometry_from_table(MEMO)
    q = np.array([0.12, 0.05, -0.1, 0.04])
    theta = pf.motor_angles(geo, q)
    acc = np.array([3.0, -1.0, 2.0, 0.5])
    states = [ChannelState(theta_rad=float(t), accel_rad_s2=float(a))
              for t, a in zip(theta, acc, strict=True)]
    term = PlatformLoad(geo)
    d_j, d_ks, d_load = term.terms(states)
    # the pose the loads are derived at is solved to LOAD_TOL_M of jack length, not exactly q
    res = pf.jack_lengths(geo, np.asarray(term.q)) - pf.jack_lengths(geo, q)
    assert np.max(np.abs(res)) <= LOAD_TOL_M
    ld = pf.jack_loads(geo, np.asarray(term.q))
    assert np.allclose(d_j, np.diag(ld.M_kgm2), rtol=1e-9)
    assert np.allclose(d_ks, np.diag(ld.K_Nm_rad), rtol=1e-9)
    # ks theta + load at the step's start: the static torque of the pose, plus M's off-diagonal row . a
    off = ld.M_kgm2 - np.diag(np.diag(ld.M_kgm2))
    assert np.allclose(np.asarray(d_ks) * theta + d_load, ld.torque_Nm + off @ acc, rtol=1e-9, atol=1e-12)


def test_lengths_no_pose_has_are_counted_and_keep_the_last_loads() -> None:
    geo = pf.geometry_from_table(MEMO)
    load = PlatformLoad(geo, move_m=0.0)
    good = [ChannelState(theta_rad=float(t)) for t in pf.motor_angles(geo, [0.05, 0.0, 0.0, 0.0])]
    first = load.terms(good)
    # front jacks near fully retracted, rear ones near fully extended: inside the strokes, no pose
    bad = [ChannelState(theta_rad=t) for t in (-45.0, -45.0, 74.0, 74.0)]
    again = load.terms(bad)
    assert load.errors == 1
    assert list(again[0]) == list(first[0])
    base = [pf.channel_params(geo, i, ChannelParams()) for i in range(4)]
    plant = Plant(base, load=PlatformLoad(geo))
    plant.step(0.02, [0.0] * 4)  # neutral: nothing to fail
    assert plant.load is not None and plant.load.errors == 0  # type: ignore[attr-defined]


def test_the_scalar_kinematics_equal_the_platform_modules() -> None:
    from plant_py.platload import _forward, _Geo, _lengths_jacobian, _loads

    geo = pf.geometry_from_table(MEMO)
    g = _Geo.of(geo)
    rng = np.random.default_rng(3)
    ex = np.array([0.3, math.radians(17), math.radians(25), math.radians(12)])
    for _ in range(100):
        q = rng.uniform(-0.4, 0.4, 4) * ex
        lengths, jac, fr = _lengths_jacobian(g, q)
        assert np.allclose(lengths, pf.jack_lengths(geo, q), rtol=1e-14, atol=0)
        assert np.allclose(jac, pf.jacobian(geo, q), rtol=1e-12, atol=1e-14)
        q_back, _, _ = _forward(g, lengths, [0.0] * 4)
        assert np.max(np.abs(np.asarray(q_back) - q)) < 1e-9
        m, k, tau, _ = _loads(g, q, jac, fr)
        ld = pf.jack_loads(geo, q)
        for mine, ref in ((m, ld.M_kgm2), (k, ld.K_Nm_rad), (tau, ld.torque_Nm)):
            assert np.max(np.abs(np.asarray(mine) - ref)) <= 1e-10 * np.max(np.abs(ref))
