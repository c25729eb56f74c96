"""Reconstructed reference profiles (docs/reference.md §5) and the CSV loader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rig.errors import ConfigError
from rig.inputs import profiles as P

FINE_S = 1e-4


def _fine(p: P.Profile) -> np.ndarray:
    return np.arange(0.0, p.duration_s + 0.5, FINE_S)


@pytest.mark.parametrize("make", [P.wr1, P.wr2])
def test_profile_returns_to_neutral_and_rest(make: object) -> None:
    p = make()  # type: ignore[operator]
    t_end = np.array([p.duration_s, p.duration_s + 1.0])
    assert np.all(np.abs(p.sample(t_end)) < 1e-9)
    assert np.all(np.abs(p.accel(t_end)) < 1e-9)
    assert np.all(np.abs(p.position(t_end)) < 1e-9)
    t = _fine(p)
    assert abs(np.trapezoid(p.sample(t), t)) < 1e-6  # integral of w = 0


@pytest.mark.parametrize("make", [P.wr1, P.wr2])
def test_velocity_and_acceleration_continuous_and_consistent(make: object) -> None:
    p = make()  # type: ignore[operator]
    t = _fine(p)
    w, a, x = p.sample(t), p.accel(t), p.position(t)
    # the analytic accel/position are the derivative/integral of the velocity
    assert np.max(np.abs(np.gradient(w, t)[2:-2] - a[2:-2])) < 1e-3 * np.max(np.abs(a))
    assert np.max(np.abs(np.gradient(x, t)[2:-2] - w[2:-2])) < 1e-4 * np.max(np.abs(w))
    # continuity: no jump larger than what the max jerk allows over one fine step
    assert np.max(np.abs(np.diff(a))) < 0.01 * np.max(np.abs(a))
    assert np.max(np.abs(np.diff(w))) < 0.001 * np.max(np.abs(w))
    assert w[0] == 0.0 and a[0] == 0.0


def test_wr1_design_numbers() -> None:
    p = P.wr1()
    t = _fine(p)
    x = p.position(t)
    travel = 0.75 * 295.0 * 2 * np.pi / 25.0
    assert np.max(x) == pytest.approx(travel, rel=1e-6)
    # first velocity null (after the onset) at 1.8 s, scale-invariant
    w = p.scaled(0.25).sample(t)
    after = (t > 0.3) & (w <= 0.0)
    assert t[np.argmax(after)] == pytest.approx(1.8, abs=2 * FINE_S)
    # onset: acceleration peaks at 0.25 s
    assert t[np.argmax(p.accel(t))] == pytest.approx(0.25, abs=2 * FINE_S)


@pytest.mark.parametrize("make", [P.wr1, P.wr2, P.wr1_v1, P.wr2_v1])
def test_bandwidth_below_2hz(make: object) -> None:
    p = make()  # type: ignore[operator]
    t = P.grid(p.duration_s + 1.0, 0.02)
    assert P.energy_fraction_below(p.sample(t), 0.02, 2.0) >= 0.99
    assert P.energy_fraction_below(p.accel(t), 0.02, 2.0) >= 0.98


@pytest.mark.parametrize("make", [P.wr1, P.wr2, P.wr1_v1, P.wr2_v1])
def test_feedforward_voltage_far_below_drive_limit(make: object) -> None:
    """Voltage to follow the profile exactly on the worst plant (J = 6e-3): well under 47 V."""
    p = make()  # type: ignore[operator]
    t = _fine(p)
    w, a, x = p.sample(t), p.accel(t), p.position(t)
    v = (6e-3 * a + 1.82e-2 * w + 3e-2 * np.abs(x) + 0.25) / 0.15
    assert np.max(np.abs(v)) < 0.5 * 47.0


def test_v1_variants_keep_the_first_reconstruction() -> None:
    """wr1_v1 / wr2_v1 are the knobs before the Table A1 fit (docs/profiles.md); the fitted defaults
    keep what the memo fixes: travel, the 1.8 s null, the 0.25 s onset."""
    assert (P.WR1_V1_DESIGN.t_fall_s, P.WR1_V1_DESIGN.null_ratio, P.WR1_V1_DESIGN.stop_s) == (0.75, 0.5, 2.0)
    assert P.by_kind("wr1_v1").duration_s == pytest.approx(5.663, abs=1e-3)
    assert P.by_kind("wr2_v1").duration_s == pytest.approx(9.396, abs=1e-3)
    assert P.wr1().duration_s == pytest.approx(5.351, abs=1e-3)
    assert P.wr2().duration_s == pytest.approx(21.851, abs=1e-3)
    # docs/profiles.md "Fitted to Table A1": peaks and the energy below 2 Hz
    p = P.wr1()
    t = P.grid(p.duration_s + 1.0, 0.02)
    assert round(float(p.sample(t).max()), 1) == 73.3 and round(P._solve_cue(P.WR1_DESIGN)[0], 1) == 246.1
    assert round(100 * P.energy_fraction_below(p.accel(t), 0.02, 2.0), 2) == 98.34
    q = P.wr2()
    tq = P.grid(q.duration_s + 1.0, 0.02)
    assert round(100 * P.energy_fraction_below(q.accel(tq), 0.02, 2.0), 2) == 98.04
    for new, old in ((P.WR1_DESIGN, P.WR1_V1_DESIGN), (P.WR2_DESIGN, P.WR2_V1_DESIGN)):
        assert (new.travel_rad, new.t_onset_s, new.t_null_s) == (old.travel_rad, old.t_onset_s, old.t_null_s)


def test_scale_and_delay() -> None:
    p = P.wr1()
    q = p.scaled(0.25).delayed(0.4)
    t = np.linspace(0.0, 8.0, 801)
    assert np.allclose(q.sample(t), 0.25 * p.sample(t - 0.4))
    assert np.all(q.sample(t[t < 0.4]) == 0.0)
    assert q.duration_s == pytest.approx(p.duration_s + 0.4)


def _write(tmp: Path, text: str) -> Path:
    f = tmp / "p.csv"
    f.write_text(text)
    return f


def test_csv_interpolation_header_and_span(tmp_path: Path) -> None:
    f = _write(tmp_path, "time_s,a,b\n0.5,0,1\n1.0,10,2\n1.5,0,3\n")
    p = P.from_csv(f, 1)
    assert p.sample(np.array([0.0, 0.5, 0.75, 1.0, 1.25, 1.6])).tolist() == [0.0, 0.0, 5.0, 10.0, 5.0, 0.0]
    assert P.from_csv(f, 2).sample(np.array([0.75]))[0] == pytest.approx(1.5)
    assert p.accel(np.array([0.75]))[0] == pytest.approx(20.0)
    assert p.duration_s == 1.5
    # no header works too
    assert P.from_csv(_write(tmp_path, "0,1\n1,2\n"), 1).sample(np.array([0.5]))[0] == 1.5


def test_shipped_example_csv() -> None:
    f = Path(__file__).resolve().parents[2] / "profiles" / "example.csv"
    for col in (1, 2, 3, 4):
        p = P.from_csv(f, col)
        t = np.arange(0.0, 5.0, 0.01)
        assert abs(np.trapezoid(p.sample(t), t)) < 1e-3


@pytest.mark.parametrize("text,line", [
    ("t,w\n0,0\n1,nan\n", 3),
    ("t,w\n0,0\n0,1\n", 3),
    ("t,w\n0,0\n1,401\n", 3),
    ("0,0\n1,1\n2,x\n", 3),
    ("0,0\n1\n", 2),
])
def test_csv_errors_name_file_and_line(tmp_path: Path, text: str, line: int) -> None:
    f = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=f"{f.name}:{line}:"):
        P.from_csv(f, 1)


def test_csv_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        P.from_csv(tmp_path / "nope.csv", 1)
