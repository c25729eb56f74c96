"""Pure physics of the four actuator channels (docs/reference.md §1); no I/O, no clock.

Per channel (motor shaft angle theta, velocity w):

    J dw/dt = (kT/ra) V - f w - ks theta - T_F - load        dtheta/dt = w

with stick-slip friction T_F (static T_S at rest, Coulomb T_R while sliding) and hard inelastic
end stops at the ends of the jack's stroke (at +-travel/2 about neutral, theta = 0, unless
neutral_offset_mm moves neutral off mid-stroke). The voltage is constant over a
step (zero-order hold, as on the bus).

Two integrators:

* ``"rk4"``: the memo's reference (§4): classic RK4 at ceil(dt / 0.2 ms) sub-steps. A velocity
  zero crossing or stop contact inside a sub-step is located by Newton iteration where every
  iterate re-integrates the sub-step from its start with one RK4 step of the trial length, then
  the remainder of the sub-step runs in the new friction mode. Slow, and the yardstick.
* ``"exact"``: between events the ODE is linear with constant input, so the step is the closed-form
  2x2 state transition (cached per dt). Events (w = 0, stop contact) are found in closed form
  (w = 0) or by safeguarded Newton on the closed form (stop contact), then the step continues in
  the new mode. A channel that comes to rest stuck stays stuck for the rest of the step, because
  theta and V do not change while it is stuck.

Path: python and cia402-python step this model; the C paths step plant_c/plant_exact.c, bit-equal
to its exact integrator. It touches nothing outside itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any, Protocol

from plant_py.errors import PlantError

TWO_PI = 2.0 * math.pi
RK4_SUBSTEP_S = 2e-4  # the memo's reference step, 0.01 * 20 ms
_INF = math.inf
_MAX_EVENTS = 64  # per channel per step; more means a degenerate parameter set, not physics
_CACHE_MAX = 16  # dt values cached per channel (real-time mode has a new dt every SYNC)
INTEGRATORS = ("exact", "rk4")


@dataclass(frozen=True)
class ChannelParams:
    """Physical parameters of one channel, referred to the motor shaft (nominal: docs/reference.md §1)."""

    J_kgm2: float = 4e-3  # inertia referred to the motor shaft
    ks_Nm_rad: float = 2.5e-2  # spring restoring rate (0 for pitch and yaw)
    kt_ra_Nm_V: float = 0.15  # torque per volt kT/ra (negative: reversed wiring)
    f_Nms_rad: float = 1.82e-2  # viscous + back-emf damping
    Ts_Nm: float = 0.25  # static friction (stiction), applies at w = 0
    Tr_Nm: float = 0.20  # running (Coulomb) friction, opposes w
    load_Nm: float = 0.0  # external load torque; positive opposes positive theta (subtracted)
    counts_per_rev: int = 600
    travel_mm: float = 590.0  # jack travel; end stops at -travel/2 - offset and travel/2 - offset
    lead_mm: float = 25.0  # screw lead: 1 mm of jack = 2 pi / lead rad of motor
    # +1, or -1 for an encoder wired reversed: counts = floor(encoder_sign theta cpr / 2 pi). Truth
    # reports w in the encoder's sense too. A mirrored actuator has kt_ra < 0 and encoder_sign -1.
    encoder_sign: int = 1
    # How far neutral (theta = 0) lies above mid-stroke, mm: 0 puts the stops at +-travel/2; a jack
    # whose neutral is B mm above fully retracted has offset B - travel/2 (docs/platform.md).
    neutral_offset_mm: float = 0.0

    def validate(self) -> None:
        """Raise PlantError naming the first bad field."""
        for fl in fields(self):
            v = getattr(self, fl.name)
            if fl.name == "encoder_sign":
                if isinstance(v, bool) or not isinstance(v, int) or v not in (1, -1):
                    raise PlantError(f"{fl.name}: must be 1 or -1 (got {v!r})", field=fl.name)
                continue
            if fl.name == "counts_per_rev":
                if isinstance(v, bool) or not isinstance(v, int):
                    raise PlantError(f"{fl.name}: must be an integer (got {v!r})", field=fl.name)
                if not 1 <= v <= 1 << 24:
                    raise PlantError(f"{fl.name}: must be in 1..16777216 (got {v!r})", field=fl.name)
                continue
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise PlantError(f"{fl.name}: must be a number (got {v!r})", field=fl.name)
            if not math.isfinite(v):
                raise PlantError(f"{fl.name}: must be finite (got {v!r})", field=fl.name)
        positive = ("J_kgm2", "travel_mm", "lead_mm")
        non_negative = ("ks_Nm_rad", "f_Nms_rad", "Ts_Nm", "Tr_Nm")
        for name in positive:
            if not getattr(self, name) > 0:
                raise PlantError(f"{name}: must be > 0 (got {getattr(self, name)!r})", field=name)
        for name in non_negative:
            if not getattr(self, name) >= 0:
                raise PlantError(f"{name}: must be >= 0 (got {getattr(self, name)!r})", field=name)
        if not abs(self.neutral_offset_mm) <= 0.5 * self.travel_mm:
            raise PlantError(f"neutral_offset_mm: must be within +-travel_mm/2 ({0.5 * self.travel_mm!r}) "
                             f"(got {self.neutral_offset_mm!r})", field="neutral_offset_mm")
        if self.Tr_Nm > self.Ts_Nm:
            raise PlantError(f"Tr_Nm: must be <= Ts_Nm ({self.Ts_Nm!r}) (got {self.Tr_Nm!r})",
                             field="Tr_Nm")

    @property
    def stop_rad(self) -> float:
        """The upper end stop's motor angle (rad, > 0 unless neutral is at the top of the stroke)."""
        return (0.5 * self.travel_mm - self.neutral_offset_mm) * TWO_PI / self.lead_mm

    @property
    def stop_lo_rad(self) -> float:
        """The lower end stop's motor angle (rad, < 0 unless neutral is fully retracted)."""
        return -(0.5 * self.travel_mm + self.neutral_offset_mm) * TWO_PI / self.lead_mm


PARAM_FIELDS: tuple[str, ...] = tuple(fl.name for fl in fields(ChannelParams))


@dataclass(slots=True)
class ChannelState:
    """State of one channel at the end of the last step."""

    theta_rad: float = 0.0  # motor shaft angle, 0 = jack at neutral
    w_rad_s: float = 0.0
    accel_rad_s2: float = 0.0  # dw/dt at the end of the step (left limit); 0 when stuck or at a stop
    stuck: bool = False  # at rest, held by stiction
    at_stop: int = 0  # -1 lower stop, +1 upper stop, 0 free


def _ecs(mu: float, q2: float, t: float) -> tuple[float, float]:
    """(e^{mu t} C(t), e^{mu t} S(t)) for the 2x2 transition, q2 = mu^2 - k.

    C = cosh(qt), S = sinh(qt)/q (cos/sin when q2 < 0); series near critical damping, where the
    three closed forms meet, so there is no case boundary in accuracy.
    """
    z = q2 * t * t
    if -1e-4 < z < 1e-4:
        e = math.exp(mu * t)
        return (e * (1.0 + z * (0.5 + z * (1.0 / 24.0 + z / 720.0))),
                e * t * (1.0 + z * (1.0 / 6.0 + z * (1.0 / 120.0 + z / 5040.0))))
    if q2 > 0.0:
        q = math.sqrt(q2)
        a = math.exp((mu + q) * t)  # mu + q <= 0: no overflow even for stiff parameters
        b = math.exp((mu - q) * t)
        return 0.5 * (a + b), 0.5 * (a - b) / q
    wd = math.sqrt(-q2)
    e = math.exp(mu * t)
    return e * math.cos(wd * t), e * math.sin(wd * t) / wd


def _coeffs(k: float, c: float, t: float) -> tuple[float, float, float, float, float, float]:
    """Transition of theta'' + c theta' + k theta = g over t: (p11, p12, p21, p22, psi1, psi2).

    theta(t) = p11 theta0 + p12 w0 + psi1 g,   w(t) = p21 theta0 + p22 w0 + psi2 g.
    """
    mu = -0.5 * c
    ec, es = _ecs(mu, mu * mu - k, t)
    p11 = ec - mu * es
    p22 = ec + mu * es
    kt2 = k * t * t
    if kt2 >= 1e-8:
        psi1 = (1.0 - p22 - c * es) / k
    else:
        # k negligible (ks = 0 or tiny): the k = 0 closed form, relative error <= k t^2 <= 1e-8,
        # where the general form would lose digits to cancellation.
        ct = c * t
        if -1e-3 < ct < 1e-3:
            psi1 = t * t * (0.5 - ct * (1.0 / 6.0 - ct * (1.0 / 24.0 - ct / 120.0)))
        else:
            psi1 = (t + math.expm1(-ct) / c) / c
    return p11, es, -k * es, p22, psi1, es


def _w_zero_time(mu: float, q2: float, w0: float, qq: float) -> float:
    """Smallest t > 0 where w(t) = e^{mu t}(C w0 - S qq) = 0, or inf.

    qq = k theta0 - g - mu w0 (so the free response is w = e^{mu t}(C w0 - S qq)).
    """
    if q2 < 0.0:
        wd = math.sqrt(-q2)
        # Zeros of qq sin(phi) - w0 wd cos(phi): phi = atan2(w0 wd, qq) + n pi.
        r = math.atan2(w0 * wd, qq) % math.pi
        if r <= 0.0:
            r = math.pi
        return r / wd
    if qq == 0.0:
        return _INF
    if q2 > 0.0:
        q = math.sqrt(q2)
        x = w0 * q / qq  # tanh(q t) = x
        return math.atanh(x) / q if 0.0 < x < 1.0 else _INF
    t = w0 / qq  # critical damping: C = 1, S = t
    return t if t > 0.0 else _INF


def _solve_increasing(fun: Callable[[float], tuple[float, float]], hi: float, tol: float) -> float:
    """Root of an increasing fun(t) -> (F, dF/dt) on [0, hi] with F(0) < 0 <= F(hi).

    Newton, falling back to bisection whenever a step leaves the bracket.
    """
    lo = 0.0
    f_lo, _ = fun(0.0)
    f_hi, _ = fun(hi)
    t = hi * (-f_lo) / (f_hi - f_lo) if f_hi > f_lo else 0.5 * hi
    for _ in range(100):
        f, df = fun(t)
        if -tol <= f <= tol:
            return t
        if f < 0.0:
            lo = t
        else:
            hi = t
        if hi - lo <= 1e-16 * max(hi, 1e-300):
            return hi
        tn = t - f / df if df > 0.0 else -1.0
        t = tn if lo < tn < hi else 0.5 * (lo + hi)
    return hi


def _rk4(th: float, w: float, g: float, k: float, c: float, h: float) -> tuple[float, float]:
    """One classic RK4 step of theta' = w, w' = g - k theta - c w."""
    a1 = g - k * th - c * w
    hh = 0.5 * h
    w2 = w + hh * a1
    a2 = g - k * (th + hh * w) - c * w2
    w3 = w + hh * a2
    a3 = g - k * (th + hh * w2) - c * w3
    w4 = w + h * a3
    a4 = g - k * (th + h * w3) - c * w4
    h6 = h / 6.0
    return th + h6 * (w + 2.0 * (w2 + w3) + w4), w + h6 * (a1 + 2.0 * (a2 + a3) + a4)


class _Channel:
    """Derived constants and the per-dt coefficient cache of one channel."""

    __slots__ = ("params", "kt_ra", "load", "ks", "Ts", "Tr", "inv_J", "k", "c", "mu", "q2",
                 "th_lo", "th_hi", "frictionless", "half_period_s", "cache", "cpr_2pi")

    def __init__(self, p: ChannelParams) -> None:
        self.params = p
        self.kt_ra = float(p.kt_ra_Nm_V)
        self.load = float(p.load_Nm)
        self.ks = float(p.ks_Nm_rad)
        self.Ts = float(p.Ts_Nm)
        self.Tr = float(p.Tr_Nm)
        self.inv_J = 1.0 / p.J_kgm2
        self.k = p.ks_Nm_rad / p.J_kgm2  # 1/s^2
        self.c = p.f_Nms_rad / p.J_kgm2  # 1/s
        self.mu = -0.5 * self.c
        self.q2 = self.mu * self.mu - self.k
        self.th_hi = p.stop_rad
        self.th_lo = p.stop_lo_rad
        # Ts = Tr = 0: the ODE is the same in both directions, so w = 0 is not an event.
        self.frictionless = p.Ts_Nm == 0.0 and p.Tr_Nm == 0.0
        # Zeros of w are pi/wd apart when underdamped, at most one otherwise: a step shorter than
        # this cannot hide a double sign change, so "same sign at the end" proves "no crossing".
        self.half_period_s = math.pi / math.sqrt(-self.q2) if self.q2 < 0.0 else _INF
        self.cache: dict[float, tuple[float, float, float, float, float, float]] = {}
        self.cpr_2pi = p.encoder_sign * p.counts_per_rev / TWO_PI  # signed: the encoder's sense

    def coeffs(self, dt: float) -> tuple[float, float, float, float, float, float]:
        co = self.cache.get(dt)
        if co is None:
            co = _coeffs(self.k, self.c, dt)
            if len(self.cache) < _CACHE_MAX:
                self.cache[dt] = co
        return co


def _store(st: ChannelState, th: float, w: float, at: int, stuck: bool, accel: float) -> None:
    """End-of-step state, written the same way by both integrators."""
    st.theta_rad = th
    st.w_rad_s = w
    st.at_stop = at
    st.stuck = stuck
    st.accel_rad_s2 = accel


class LoadTerm(Protocol):
    """A load that changes with the plant's state (plant_py.platload: the motion platform's).

    Plant.step calls ``terms`` once at the start of every step, at the step's start time; the
    channels then run the step with J + dJ, ks + dks and load + dload (the ChannelParams stay the
    constant part: Plant.params, set_params and the events see them only)."""

    def terms(self, states: Sequence[ChannelState]) -> tuple[Sequence[float], Sequence[float],
                                                            Sequence[float]]: ...


class Plant:
    """Four (or any number of) independent channels stepped together under a ZOH voltage."""

    def __init__(self, params: Sequence[ChannelParams], integrator: str = "exact",
                 load: LoadTerm | None = None) -> None:
        if integrator not in INTEGRATORS:
            raise PlantError(f"integrator: must be one of {', '.join(INTEGRATORS)} (got {integrator!r})",
                             field="integrator")
        if len(params) < 1:
            raise PlantError("params: at least one channel needed", field="params")
        for p in params:
            if not isinstance(p, ChannelParams):
                raise PlantError(f"params: ChannelParams expected (got {type(p).__name__})", field="params")
            p.validate()
        self.integrator = integrator
        self._base = list(params)  # the constant part; self._ch holds base + the load term
        self._ch = [_Channel(p) for p in params]
        self._from: list[ChannelParams | None] = [None] * len(self._ch)  # the base self._ch[i] was made of
        self.load = load
        self.states: list[ChannelState] = [ChannelState() for _ in params]
        self.t_s = 0.0
        self._step_ch = self._step_exact if integrator == "exact" else self._step_rk4
        # A drive's inner loops (plant_py/driveloop.py) sub-step the channels they drive; None: the
        # plain step below, the only one the rig profile and the sim tier ever take.
        self.inner: Callable[[Plant, float, Sequence[float]], None] | None = None

    @property
    def params(self) -> list[ChannelParams]:
        """The channels' constant parameters (without a LoadTerm's share)."""
        return list(self._base)

    def effective_params(self, ch: int) -> ChannelParams:
        """Channel index ch's parameters the last step ran with (constant part + load term)."""
        return self._ch[ch].params

    def _apply_load(self) -> None:
        assert self.load is not None
        d_j, d_ks, d_load = self.load.terms(self.states)
        for i, p in enumerate(self._base):
            eff = replace(p, J_kgm2=p.J_kgm2 + d_j[i], ks_Nm_rad=p.ks_Nm_rad + d_ks[i],
                          load_Nm=p.load_Nm + d_load[i])
            if not (eff.J_kgm2 > 0.0 and eff.ks_Nm_rad >= 0.0 and math.isfinite(eff.load_Nm)):
                raise PlantError(f"load term: channel {i + 1} J {eff.J_kgm2!r}, ks {eff.ks_Nm_rad!r}, "
                                 f"load {eff.load_Nm!r} out of range", field="load")
            c = self._ch[i]
            if c.params.J_kgm2 == eff.J_kgm2 and c.params.ks_Nm_rad == eff.ks_Nm_rad and self._from[i] is p:
                # dJ, dks held (plant_py.platload re-derives them every few steps): only the load
                # changed, and _Channel(eff) would derive the same constants
                c.params, c.load = eff, float(eff.load_Nm)
            else:
                self._ch[i] = _Channel(eff)
                self._from[i] = p

    @property
    def n_channels(self) -> int:
        return len(self._ch)

    def set_params(self, ch: int, **changes: Any) -> None:
        """Change parameters of channel index ch (0-based) from now on; validated first.

        The state is kept; if the end stops move inside the current angle the channel is put on the
        stop at rest.
        """
        if not 0 <= ch < len(self._ch):
            raise PlantError(f"channel index {ch} outside 0..{len(self._ch) - 1}", field="channel")
        for name in changes:
            if name not in PARAM_FIELDS:
                raise PlantError(f"{name}: unknown parameter", field=name)
        p = replace(self._base[ch], **changes)
        p.validate()
        self._base[ch] = p
        c = _Channel(p)  # a load term adds its share again at the start of the next step
        self._ch[ch] = c
        st = self.states[ch]
        if st.theta_rad >= c.th_hi or st.theta_rad <= c.th_lo:
            side = 1 if st.theta_rad >= c.th_hi else -1
            st.theta_rad = c.th_hi if side > 0 else c.th_lo
            st.w_rad_s = 0.0
            st.accel_rad_s2 = 0.0
            st.at_stop = side

    def set_state(self, ch: int, theta_rad: float = 0.0, w_rad_s: float = 0.0) -> None:
        """Put channel index ch (0-based) at an initial angle and velocity (tests, scenarios)."""
        c = self._ch[ch]
        if not (math.isfinite(theta_rad) and math.isfinite(w_rad_s)):
            raise PlantError("state: theta and w must be finite", field="state")
        if not c.th_lo <= theta_rad <= c.th_hi:
            raise PlantError(f"theta_rad: must be within the end stops {c.th_lo:.6g}..{c.th_hi:.6g}",
                             field="theta_rad")
        at = 1 if theta_rad == c.th_hi else -1 if theta_rad == c.th_lo else 0
        self.states[ch] = ChannelState(float(theta_rad), float(w_rad_s), 0.0, False, at)

    def counts(self) -> list[int]:
        """Encoder counts floor(encoder_sign theta cpr / 2 pi), unwrapped (the wire wraps them to int32)."""
        return [math.floor(st.theta_rad * c.cpr_2pi) for st, c in zip(self.states, self._ch, strict=True)]

    def step(self, dt_s: float, voltages_V: Sequence[float]) -> None:
        """Advance by dt_s with voltages_V held constant over the step (ZOH)."""
        if len(voltages_V) != len(self._ch):
            raise PlantError(f"voltages: {len(self._ch)} expected (got {len(voltages_V)})", field="voltages")
        if not dt_s >= 0.0 or dt_s == _INF:
            raise PlantError(f"dt_s: must be finite and >= 0 (got {dt_s!r})", field="dt_s")
        if dt_s == 0.0:
            return
        if self.load is not None:
            self._apply_load()
        step_ch = self._step_ch
        if self.inner is not None:
            for v in voltages_V:
                if not -1e9 < v < 1e9:
                    raise PlantError(f"voltage: must be finite (got {v!r})", field="voltages")
            self.inner(self, dt_s, voltages_V)
            self.t_s += dt_s
            return
        for c, st, v in zip(self._ch, self.states, voltages_V, strict=True):
            if not -1e9 < v < 1e9:  # also NaN
                raise PlantError(f"voltage: must be finite (got {v!r})", field="voltages")
            step_ch(c, st, dt_s, v)
        self.t_s += dt_s

    def step_channel(self, ch: int, dt_s: float, volts: float) -> None:
        """Advance channel index ch alone by dt_s under volts (for Plant.inner; t_s is not advanced)."""
        self._step_ch(self._ch[ch], self.states[ch], dt_s, volts)

    # -- exact integrator ---------------------------------------------------------------------------

    def _step_exact(self, c: _Channel, st: ChannelState, h: float, v: float) -> None:
        u = c.kt_ra * v - c.load  # Nm, constant over the step
        th = st.theta_rad
        w = st.w_rad_s
        Ts = c.Ts
        if w == 0.0:  # hot path for a channel at rest that stays at rest
            d = u - c.ks * th
            at = st.at_stop
            if at and d * at >= 0.0:
                st.stuck = False
                st.accel_rad_s2 = 0.0
                return
            if -Ts <= d <= Ts:
                st.stuck = True
                st.accel_rad_s2 = 0.0
                return
        k = c.k
        cc = c.c
        mu = c.mu
        q2 = c.q2
        p11, p12, p21, p22, psi1, psi2 = c.coeffs(h)
        t_left = h
        at = st.at_stop
        g = 0.0
        sliding = False
        stuck = False
        for _ in range(_MAX_EVENTS):
            if w == 0.0:
                d = u - c.ks * th
                if at and d * at >= 0.0:  # pushed into the stop (or not at all): the stop holds it
                    break
                if -Ts <= d <= Ts:
                    stuck = True  # theta and V constant from here: stuck for the rest of the step
                    break
                s = 1.0 if d > 0.0 else -1.0
                at = 0  # breakaway (away from the stop, if on one)
            else:
                s = 1.0 if w > 0.0 else -1.0
            g = (u - s * c.Tr) * c.inv_J  # rad/s^2
            if t_left != h:
                p11, p12, p21, p22, psi1, psi2 = _coeffs(k, cc, t_left)
            th1 = p11 * th + p12 * w + psi1 * g
            w1 = p21 * th + p22 * w + psi2 * g
            tz = _INF
            th_end = th1
            if not c.frictionless and not (w1 * s > 0.0 and t_left < c.half_period_s):
                tz = _w_zero_time(mu, q2, w, k * th - g - mu * w)
                if tz < t_left:
                    z11, z12, _, _, zpsi1, _ = _coeffs(k, cc, tz)
                    th_end = z11 * th + z12 * w + zpsi1 * g
                else:
                    tz = _INF
            stop = c.th_hi if s > 0.0 else c.th_lo
            if (th_end - stop) * s >= 0.0:  # reaches the stop first (theta monotone until w = 0)
                t_hit = tz if tz < t_left else t_left
                tc = self._stop_time_exact(c, th, w, g, s, stop, t_hit)
                th, w, at = stop, 0.0, (1 if s > 0.0 else -1)
                t_left -= tc
                if t_left <= 0.0:
                    break
                continue
            if tz < t_left:
                th, w = th_end, 0.0
                t_left -= tz
                if t_left <= 0.0:
                    sliding = True  # ended exactly at the zero: report the left-limit acceleration
                    stuck = -Ts <= u - c.ks * th <= Ts
                    break
                continue
            th, w = th1, w1
            sliding = True
            if w1 * s <= 0.0 and not c.frictionless:
                # the zero falls on the step end (rounding may put it just past): at rest now
                w = 0.0
                stuck = -Ts <= u - c.ks * th <= Ts
            break
        _store(st, th, w, at, stuck, g - k * th - cc * w if sliding and not stuck else 0.0)

    @staticmethod
    def _stop_time_exact(c: _Channel, th0: float, w0: float, g: float, s: float, stop: float,
                         t_hi: float) -> float:
        k, cc = c.k, c.c

        def fun(t: float) -> tuple[float, float]:
            p11, p12, p21, p22, psi1, psi2 = _coeffs(k, cc, t)
            return ((p11 * th0 + p12 * w0 + psi1 * g - stop) * s,
                    (p21 * th0 + p22 * w0 + psi2 * g) * s)

        return _solve_increasing(fun, t_hi, 1e-12 * max(1.0, abs(stop)))

    # -- RK4 reference ------------------------------------------------------------------------------

    def _step_rk4(self, c: _Channel, st: ChannelState, h: float, v: float) -> None:
        u = c.kt_ra * v - c.load
        k, cc, Ts = c.k, c.c, c.Ts
        n = max(1, math.ceil(h / RK4_SUBSTEP_S - 1e-9))
        hs = h / n
        th, w, at = st.theta_rad, st.w_rad_s, st.at_stop
        g = 0.0
        sliding = False
        stuck = False
        resting = False
        for _ in range(n):
            t_left = hs
            for _ev in range(_MAX_EVENTS):
                if w == 0.0:
                    d = u - c.ks * th
                    if at and d * at >= 0.0:
                        resting = True
                        break
                    if -Ts <= d <= Ts:
                        resting = stuck = True
                        break
                    s = 1.0 if d > 0.0 else -1.0
                    at = 0
                else:
                    s = 1.0 if w > 0.0 else -1.0
                g = (u - s * c.Tr) * c.inv_J
                th1, w1 = _rk4(th, w, g, k, cc, t_left)
                tz = _INF
                th_end = th1
                if not c.frictionless and w1 * s <= 0.0 and w != 0.0:
                    tz = self._rk4_event(th, w, g, k, cc, s, t_left, None)
                    th_end, _ = _rk4(th, w, g, k, cc, tz)
                    tz = min(tz, t_left)
                stop = c.th_hi if s > 0.0 else c.th_lo
                if (th_end - stop) * s >= 0.0:
                    tc = self._rk4_event(th, w, g, k, cc, s, min(tz, t_left), stop)
                    th, w, at = stop, 0.0, (1 if s > 0.0 else -1)
                    t_left -= tc
                    if t_left <= 0.0:
                        break
                    continue
                if tz != _INF:
                    th, w = th_end, 0.0
                    t_left -= tz
                    if t_left <= 0.0:
                        break
                    continue
                th, w = th1, w1
                break
            if resting:
                break  # theta and V constant: the channel stays at rest for the whole step
        sliding = w != 0.0
        if not resting and w == 0.0:
            stuck = at == 0 and -Ts <= u - c.ks * th <= Ts
            sliding = not stuck and at == 0
        _store(st, th, w, at, stuck, g - k * th - cc * w if sliding and not stuck else 0.0)

    @staticmethod
    def _rk4_event(th0: float, w0: float, g: float, k: float, c: float, s: float, t_hi: float,
                   stop: float | None) -> float:
        """Time of w = 0 (stop None) or theta = stop inside one sub-step, re-integrating with RK4."""
        if stop is None:
            def fun(t: float) -> tuple[float, float]:
                th, w = _rk4(th0, w0, g, k, c, t)
                return -w * s, -(g - k * th - c * w) * s

            return _solve_increasing(fun, t_hi, 1e-13)
        stop_ = stop

        def fun_stop(t: float) -> tuple[float, float]:
            th, w = _rk4(th0, w0, g, k, c, t)
            return (th - stop_) * s, w * s

        return _solve_increasing(fun_stop, t_hi, 1e-12 * max(1.0, abs(stop_)))
