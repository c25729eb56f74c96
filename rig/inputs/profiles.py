"""Reference velocity profiles: the memo's w_r1 (heave) and w_r2 (rotational), reconstructed, and
user profiles from a plain CSV file.

The memo's Figure 2.4 is not in the text, so w_r1 and w_r2 are rebuilt from what docs/reference.md §5 and
memo §2.5 fix (derivation, numbers and plot in docs/profiles.md):

* an onset ("alerting") phase of 0.25 s producing the cue, then washout back to neutral;
* peak actuator travel 75 % of maximum extension;
* reference bandwidth <= 2 Hz, continuous velocity and acceleration (R_wdot is scored);
* for 0.25 w_r1 the first velocity null is near t = 1.8 s (scaling does not move nulls, so it is
  placed at 1.8 s for w_r1 itself);
* the profile ends at the neutral position (integral of w = 0) and at rest.

Construction: the acceleration is defined by knots ``(t_i, a_i)`` joined by half-cosine blends,
``a(t) = a_i + (a_{i+1} - a_i) (1 - cos(pi tau / T_i)) / 2``. That makes acceleration continuous
with zero jerk at every knot, and velocity and position have closed forms (no numerical
integration, so sample() and accel() are exact at any t).

Units: motor shaft, rad and rad/s (1 mm of jack = 2 pi / 25 rad of motor).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from protocol import protocol
from rig.errors import ConfigError

FloatArray = npt.NDArray[np.float64]

LEAD_MM = 25.0
RAD_PER_MM = 2.0 * math.pi / LEAD_MM  # 1 mm of jack = 2 pi / 25 rad of motor
# CSV sanity bound: what the Reference frame can carry (REF_Velocity range in the DBC, 400 rad/s),
# far beyond the 47 V drive (~ 47 * 0.15 / 1.82e-2 = 387 rad/s)
W_ABS_MAX_RAD_S = protocol().kinds["reference"].maxs[0]

# --- design inputs (docs/profiles.md, "Design inputs") ---------------------------------------
T_ONSET_S = 0.25  # memo §2.5: onset time
T_NULL_S = 1.8  # memo §4/§5: first velocity null of 0.25 w_r1
TRAVEL_FRACTION = 0.75  # memo §2.5
REAR_HALF_STROKE_MM = 590.0 / 2.0  # heave: rear jacks, neutral at mid-stroke
FRONT_HALF_STROKE_MM = 415.0 / 2.0  # pitch: the shorter front jack limits the +-25 deg excursion
PITCH_MAX_RAD = math.radians(25.0)
PITCH_ARM_MM = FRONT_HALF_STROKE_MM / PITCH_MAX_RAD  # 475.6 mm of jack per rad of pitch (linearised)

# washout (return leg) parameters: jack mm/s and the stop duration
HEAVE_RETURN_MM_S = 87.5  # heave velocity is not sensed; acceleration is the threshold that matters
HEAVE_STOP_S = 2.0
PITCH_RETURN_MM_S = math.radians(2.9) * PITCH_ARM_MM  # 2.9 deg/s, below ~3 deg/s rotational threshold
PITCH_STOP_S = 2.0


@dataclass(frozen=True)
class _Knots:
    """Cosine-blended acceleration knots with precomputed velocity/position at each knot."""

    t_s: FloatArray
    a: FloatArray
    v: FloatArray
    p: FloatArray

    @staticmethod
    def build(t_s: Sequence[float], a: Sequence[float]) -> _Knots:
        t = np.asarray(t_s, dtype=np.float64)
        acc = np.asarray(a, dtype=np.float64)
        if t.ndim != 1 or t.shape != acc.shape or t.size < 2 or np.any(np.diff(t) <= 0.0):
            raise ValueError("knots need >= 2 strictly increasing times and matching accelerations")
        v = np.zeros_like(t)
        p = np.zeros_like(t)
        for i in range(t.size - 1):
            dv, dp = _segment(t[i + 1] - t[i], acc[i], acc[i + 1], v[i], np.array([t[i + 1] - t[i]]))[1:]
            v[i + 1] = dv[0]
            p[i + 1] = p[i] + dp[0]
        return _Knots(t, acc, v, p)

    def eval(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(acceleration, velocity, position) at t; zero before the first knot, held after the last."""
        t = np.asarray(t_s, dtype=np.float64)
        out_a = np.zeros_like(t)
        out_v = np.zeros_like(t)
        out_p = np.zeros_like(t)
        inside = (t >= self.t_s[0]) & (t < self.t_s[-1])
        if np.any(inside):
            ti = t[inside]
            i = np.searchsorted(self.t_s, ti, side="right") - 1
            seg_t = self.t_s[i + 1] - self.t_s[i]
            a, v, dp = _segment(seg_t, self.a[i], self.a[i + 1], self.v[i], ti - self.t_s[i])
            out_a[inside], out_v[inside], out_p[inside] = a, v, self.p[i] + dp
        after = t >= self.t_s[-1]
        out_a[after] = self.a[-1]
        out_v[after] = self.v[-1] + self.a[-1] * (t[after] - self.t_s[-1])
        out_p[after] = self.p[-1] + self.v[-1] * (t[after] - self.t_s[-1])
        return out_a, out_v, out_p


def _segment(seg_t: FloatArray | float, a0: FloatArray | float, a1: FloatArray | float,
             v0: FloatArray | float, tau: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Closed forms on one half-cosine segment: a(tau), v(tau), p(tau) - p(0)."""
    d = np.asarray(a1) - np.asarray(a0)
    k = np.pi / np.asarray(seg_t)
    c = np.cos(k * tau)
    s = np.sin(k * tau)
    a = a0 + d * (1.0 - c) / 2.0
    v = v0 + a0 * tau + d / 2.0 * (tau - s / k)
    p = v0 * tau + a0 * tau**2 / 2.0 + d / 2.0 * (tau**2 / 2.0 + (c - 1.0) / k**2)
    return np.asarray(a, dtype=np.float64), np.asarray(v, dtype=np.float64), np.asarray(p, dtype=np.float64)


@dataclass(frozen=True)
class CueDesign:
    """The numbers a reconstructed profile is built from (motor-shaft units; docs/profiles.md).

    Acceleration knots: 0 at t = 0, peak cue a_on at t_onset, then down to -D at t_onset + t_fall,
    to -null_ratio D at the first null t_null (w = 0, x = travel), back to 0 as w reaches -return
    (washout coast), and a final Hann pulse of stop_s that brings w to 0 exactly at x = 0.
    """

    travel_rad: float  # position at the first null = 75 % of the jack's max extension
    return_rad_s: float  # washout coast velocity (magnitude)
    stop_s: float  # duration of the final deceleration to rest
    t_fall_s: float = 0.75
    null_ratio: float = 0.5  # deceleration at the null relative to the cue-decay deceleration
    t_onset_s: float = T_ONSET_S
    t_null_s: float = T_NULL_S


def _solve_cue(d: CueDesign) -> tuple[float, float]:
    """(a_on, D) such that w(t_null) = 0 and x(t_null) = travel (both are linear in a_on, D)."""
    t1 = d.t_onset_s
    t2 = t1 + d.t_fall_s
    if not 0.0 < t1 < t2 < d.t_null_s:
        raise ValueError("need 0 < t_onset < t_onset + t_fall < t_null")
    ts = [0.0, t1, t2, d.t_null_s]
    e_on = _Knots.build(ts, [0.0, 1.0, 0.0, 0.0])
    e_d = _Knots.build(ts, [0.0, 0.0, -1.0, -d.null_ratio])
    m = np.array([[e_on.v[-1], e_d.v[-1]], [e_on.p[-1], e_d.p[-1]]])
    a_on, decel = np.linalg.solve(m, np.array([0.0, d.travel_rad]))
    if not (a_on > 0.0 and decel > 0.0):
        raise ValueError("cue design has no solution with a positive onset and deceleration")
    return float(a_on), float(decel)


def _design_knots(d: CueDesign) -> _Knots:
    """Knots meeting: w(t_null) = 0, x(t_null) = travel, then w -> -return, w(end) = 0, x(end) = 0."""
    a_on, decel = _solve_cue(d)
    t1 = d.t_onset_s
    t2 = t1 + d.t_fall_s
    a_null = d.null_ratio * decel
    if d.null_ratio <= 0.0:
        raise ValueError("null_ratio must be > 0 (the velocity must cross zero)")
    t3 = d.t_null_s + 2.0 * d.return_rad_s / a_null  # half-cosine from -a_null to 0: area a_null t/2
    head_t = [0.0, t1, t2, d.t_null_s, t3]
    head_a = [0.0, a_on, -decel, -a_null, 0.0]
    a_stop = 2.0 * d.return_rad_s / d.stop_s  # Hann pulse of area return_rad_s

    def with_coast(coast_s: float) -> _Knots:
        t_c = head_t[-1] + coast_s
        return _Knots.build(head_t + [t_c, t_c + d.stop_s / 2, t_c + d.stop_s],
                            head_a + [0.0, a_stop, 0.0])

    # the final position is linear in the coast duration (slope -return_rad_s)
    x_end0 = with_coast(1e-9).p[-1]
    coast = 1e-9 + x_end0 / d.return_rad_s
    if coast <= 0.0:
        raise ValueError("return velocity too large: the profile passes neutral before coasting")
    return with_coast(coast)


# v1: the first reconstruction's knobs (washout from the subliminal thresholds above, t_fall and the
# null ratio from a small sweep); kept as the named variants "wr1_v1" / "wr2_v1"
WR1_V1_DESIGN = CueDesign(travel_rad=TRAVEL_FRACTION * REAR_HALF_STROKE_MM * RAD_PER_MM,
                          return_rad_s=HEAVE_RETURN_MM_S * RAD_PER_MM, stop_s=HEAVE_STOP_S)
WR2_V1_DESIGN = CueDesign(travel_rad=TRAVEL_FRACTION * FRONT_HALF_STROKE_MM * RAD_PER_MM,
                          return_rad_s=PITCH_RETURN_MM_S * RAD_PER_MM, stop_s=PITCH_STOP_S)
# the defaults: the four knobs (t_fall_s, null_ratio, return_rad_s, stop_s) of each profile fitted
# to the memo's Table A1 in the sim tier (docs/profiles.md "Fitted to Table A1"); travel, onset and
# the 1.8 s null stay as the memo fixes them
WR1_DESIGN = replace(WR1_V1_DESIGN, t_fall_s=0.4358, null_ratio=0.2111, return_rad_s=23.33, stop_s=0.9447)
WR2_DESIGN = replace(WR2_V1_DESIGN, t_fall_s=0.4211, null_ratio=0.2171, return_rad_s=2.141, stop_s=3.387)


@dataclass(frozen=True)
class Profile:
    """A velocity reference for one channel: ``w(t) = scale * base(t - delay_s)``, 0 before the delay.

    kind: "wr1" | "wr2" | "csv" | "zero". Analytic kinds give exact accelerations; "csv" is
    linear interpolation of the file, zero outside its time span, and its acceleration is the
    centred difference of the interpolant over +-ACCEL_HALF_STEP_S (the recorded data has no
    better derivative).
    """

    kind: str
    scale: float = 1.0
    delay_s: float = 0.0
    source: str = ""  # file:column for csv
    _knots: _Knots | None = field(default=None, repr=False, compare=False)
    _csv_t_s: FloatArray | None = field(default=None, repr=False, compare=False)
    _csv_w: FloatArray | None = field(default=None, repr=False, compare=False)
    # kind "platform" (rig.inputs.cues): t -> (acceleration, velocity, position), zero after fn_duration_s
    _fn: Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray]] | None = field(
        default=None, repr=False, compare=False)
    _fn_duration_s: float = field(default=0.0, repr=False, compare=False)

    ACCEL_HALF_STEP_S = 0.01  # half the 50 Hz sample period

    def scaled(self, k: float) -> Profile:
        return replace(self, scale=self.scale * k)

    def delayed(self, d_s: float) -> Profile:
        return replace(self, delay_s=self.delay_s + d_s)

    @property
    def duration_s(self) -> float:
        """Time (from t = 0) after which the profile is zero for good."""
        if self._knots is not None:
            return self.delay_s + float(self._knots.t_s[-1])
        if self._csv_t_s is not None:
            return self.delay_s + float(self._csv_t_s[-1])
        return self.delay_s + self._fn_duration_s if self._fn is not None else 0.0

    def _base(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        t = np.asarray(t_s, dtype=np.float64) - self.delay_s
        if self._knots is not None:
            return self._knots.eval(t)
        if self._csv_t_s is not None and self._csv_w is not None:
            w = self._interp(t)
            h = self.ACCEL_HALF_STEP_S
            a = (self._interp(t + h) - self._interp(t - h)) / (2.0 * h)
            p = np.interp(t, self._csv_t_s, self._csv_cumpos, left=0.0, right=float(self._csv_cumpos[-1]))
            # between samples the trapezoid rule of the linear interpolant is exact
            return a, w, p
        if self._fn is not None:
            return self._fn(t)
        z = np.zeros_like(t)
        return z, z, z

    def _interp(self, t: FloatArray) -> FloatArray:
        assert self._csv_t_s is not None and self._csv_w is not None
        return np.interp(t, self._csv_t_s, self._csv_w, left=0.0, right=0.0)

    @property
    def _csv_cumpos(self) -> FloatArray:
        assert self._csv_t_s is not None and self._csv_w is not None
        inc = np.diff(self._csv_t_s) * (self._csv_w[1:] + self._csv_w[:-1]) / 2.0
        return np.concatenate([[0.0], np.cumsum(inc)])

    def sample(self, t_s: FloatArray) -> FloatArray:
        """Velocity reference, rad/s."""
        return self.scale * self._base(t_s)[1]

    def accel(self, t_s: FloatArray) -> FloatArray:
        """Acceleration reference, rad/s^2 (analytic for wr1/wr2)."""
        return self.scale * self._base(t_s)[0]

    def position(self, t_s: FloatArray) -> FloatArray:
        """Integral of the velocity from t = 0, rad (motor); 0 at the end for wr1/wr2."""
        return self.scale * self._base(t_s)[2]


def wr1() -> Profile:
    """Reconstructed w_r1: heave, rear jack, 221 mm (55.6 rad) peak travel."""
    return Profile(kind="wr1", _knots=_design_knots(WR1_DESIGN))


def wr2() -> Profile:
    """Reconstructed w_r2: pitch, front jack, 156 mm (39.1 rad) peak travel."""
    return Profile(kind="wr2", _knots=_design_knots(WR2_DESIGN))


def wr1_v1() -> Profile:
    """w_r1 with the first reconstruction's knobs (the default before the Table A1 fit)."""
    return Profile(kind="wr1_v1", _knots=_design_knots(WR1_V1_DESIGN))


def wr2_v1() -> Profile:
    """w_r2 with the first reconstruction's knobs (the default before the Table A1 fit)."""
    return Profile(kind="wr2_v1", _knots=_design_knots(WR2_V1_DESIGN))


def zero() -> Profile:
    return Profile(kind="zero")


def from_function(kind: str, fn: Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray]],
                  duration_s: float, source: str = "") -> Profile:
    """A profile computed by fn(t) -> (acceleration, velocity, position) (the platform's jack
    references, rig.inputs.cues); duration_s: after it the profile is zero for good."""
    return Profile(kind=kind, source=source, _fn=fn, _fn_duration_s=float(duration_s))


def from_design(design: CueDesign, kind: str = "cue") -> Profile:
    """A profile built like w_r1 and w_r2 from any CueDesign, in the design's own units (a platform
    cue's heave in m, its angles in rad: rig.inputs.cues)."""
    return Profile(kind=kind, _knots=_design_knots(design))


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def from_csv(path: str | Path, column: int = 1) -> Profile:
    """Load velocity column ``column`` (1 = the first column after time_s) of a plain CSV.

    Format: comma separated, first column time_s (strictly increasing, finite), then one velocity
    column per channel in rad/s (finite, |w| <= 400). A first row that is not numeric is a header;
    blank lines and lines starting with '#' are skipped. Errors name FILE:LINE.
    """
    p = Path(path)
    name = str(p)
    if column < 1:
        raise ConfigError(f"{name}: column {column}: must be >= 1 (1 = first velocity column)")
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{name}: cannot read profile file: {exc.strerror or exc}") from exc
    times: list[float] = []
    values: list[float] = []
    first_data = True
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in row]
        if not cells or all(c == "" for c in cells) or cells[0].startswith("#"):
            continue
        if first_data and not all(_is_number(c) for c in cells if c != ""):
            first_data = False  # header row
            continue
        first_data = False
        if len(cells) <= column:
            raise ConfigError(f"{name}:{lineno}: column {column}: row has only {len(cells) - 1} "
                              "velocity column(s)")
        try:
            t = float(cells[0])
            w = float(cells[column])
        except ValueError as exc:
            raise ConfigError(f"{name}:{lineno}: not a number: {exc}") from exc
        if not (math.isfinite(t) and math.isfinite(w)):
            raise ConfigError(f"{name}:{lineno}: value not finite")
        if abs(w) > W_ABS_MAX_RAD_S:
            raise ConfigError(f"{name}:{lineno}: column {column}: |w| = {abs(w):g} rad/s exceeds "
                              f"{W_ABS_MAX_RAD_S:g} rad/s")
        if times and t <= times[-1]:
            raise ConfigError(f"{name}:{lineno}: time_s {t:g} not strictly increasing "
                              f"(previous {times[-1]:g})")
        if t < 0.0:
            raise ConfigError(f"{name}:{lineno}: time_s {t:g} is negative")
        times.append(t)
        values.append(w)
    if len(times) < 2:
        raise ConfigError(f"{name}: need at least 2 data rows, got {len(times)}")
    return Profile(kind="csv", source=f"{name}:{column}",
                   _csv_t_s=np.asarray(times, dtype=np.float64), _csv_w=np.asarray(values, dtype=np.float64))


def by_kind(kind: str) -> Profile:
    """The analytic profiles by name (csv needs from_csv)."""
    makers = {"wr1": wr1, "wr2": wr2, "wr1_v1": wr1_v1, "wr2_v1": wr2_v1, "zero": zero}
    if kind not in makers:
        raise ValueError(f"unknown profile kind {kind!r}")
    return makers[kind]()


def grid(duration_s: float, dt_s: float) -> FloatArray:
    """Sample instants t_k = k dt for k = 0 .. round(duration/dt) - 1 (k = 0 is t = 0 = SYNC 1)."""
    n = int(round(duration_s / dt_s))
    return np.arange(n, dtype=np.float64) * dt_s


def energy_fraction_below(x: FloatArray, dt_s: float, f_hz: float, pad: int = 8) -> float:
    """Fraction of the energy of a sampled signal below f_hz (zero-padded FFT)."""
    n = int(2 ** math.ceil(math.log2(max(2, x.size * pad))))
    spec = np.abs(np.fft.rfft(x, n)) ** 2
    f = np.fft.rfftfreq(n, dt_s)
    total = float(spec.sum())
    return float(spec[f <= f_hz].sum()) / total if total > 0.0 else 1.0
