"""Closed-loop step response predicted from F_CL(z), and the tolerance a real run must meet.

Alignment (the rig's lock-step semantics, docs/reference.md §2, §6): sample k = 0 is t = 0, the plant is at
rest with theta = 0 (encoder count 0), the reference is w_r(k) = A for k >= 0, the controller's
u(k) is computed from the samples of cycle k and applied by the plant from sample k + 1 (so
w(0) = w(1) = 0 and w(2) is the first nonzero value).

Two velocities can be predicted:

* ``"encoder"``: w(k) = (theta(k) - theta(k-1))/dt, what the controller computes from the
  counts, predicted as F_CL(z) w_r (the differencing and the rectangular integration of w_r
  cancel: w/w_r = theta/theta_r = F_CL);
* ``"truth"``: the plant's shaft velocity at the sample instants (the emulator's Truth frames),
  G_w(z) C(z) S(z) theta_r with G_w the ZOH velocity-per-volt and S = 1/(1 + F_o).

The tolerance is a worst-case bound, not a statistical one: every quantisation error e(k) in
the loop is bounded (|e| <= lsb), so its effect on the velocity at every sample is at most
lsb * sum_i |h(i)|, h the impulse response from that error to the velocity (l1 norm over the
run). Sources: the encoder (|theta_meas - theta| < one count, whatever the rounding rule), the
command voltage (1 mV on the bus, rounding: half a step), the reference (1e-4 rad/s on the bus,
rounding), plus a small slack for the plant integrator and float rounding.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import signal

from rig.analysis.model import Loop, LoopController, PlantParams, build_loop, zoh_plant_ss
from rig.errors import AnalysisError

Array = npt.NDArray[np.float64]
KINDS = ("encoder", "truth")


def _as_controller(config: Any, channel: int) -> LoopController:
    if isinstance(config, LoopController):
        return config
    if hasattr(config, "channels") and hasattr(config, "dt_s"):
        return LoopController.from_config(config, channel)
    raise AnalysisError(f"not a controller config: {type(config).__name__}")


def _as_plant(plant: Any) -> PlantParams:
    if isinstance(plant, PlantParams):
        return plant
    if hasattr(plant, "J_kgm2"):
        return PlantParams.from_channel_params(plant)
    raise AnalysisError(f"not plant parameters: {type(plant).__name__}")


def _filt(num: npt.ArrayLike, den: npt.ArrayLike, x: Array) -> Array:
    """y = (num/den)(z) x for polynomials in descending powers of z, deg num <= deg den."""
    n = np.atleast_1d(np.asarray(num, dtype=float))
    d = np.atleast_1d(np.asarray(den, dtype=float))
    if n.size > d.size:
        raise AnalysisError("improper transfer function (more zeros than poles)")
    n = np.concatenate([np.zeros(d.size - n.size), n])
    return np.asarray(signal.lfilter(n, d, x), dtype=float)


@dataclass(frozen=True)
class StepSignals:
    """Every signal of the linear loop for a reference w_r (float64 arrays, one per sample)."""

    w_ref: Array
    theta_ref: Array
    theta: Array
    w_encoder: Array  # differenced angle (what the controller computes)
    w_truth: Array  # shaft velocity at the sample instants
    u: Array  # controller output computed at sample k (applied from k + 1)


def closed_loop_signals(loop: Loop, w_ref: npt.ArrayLike) -> StepSignals:
    """Linear closed-loop response to the reference sequence w_ref (zero initial state)."""
    wr = np.asarray(w_ref, dtype=float)
    if wr.ndim != 1 or not np.all(np.isfinite(wr)):
        raise AnalysisError("reference must be a finite 1-D sequence")
    dt = loop.dt
    theta_r = dt * np.cumsum(wr)  # theta_r(k) = theta_r(k-1) + dt w_r(k)
    cl_num, cl_den = loop.closed_loop_tf()
    theta = _filt(cl_num, cl_den, theta_r)
    w_enc = _filt(cl_num, cl_den, wr)  # = differenced theta (exact cancellation), no extra rounding
    # theta_r - theta = S theta_r; u = z C(z) S theta_r; C = c_num/c_den has a z^2 factor in c_den.
    s_num = np.polymul(loop.c_den, loop.g_den)
    err = _filt(s_num, loop.char_poly, theta_r)
    if loop.c_den[-1] != 0.0:
        raise AnalysisError("internal: controller denominator lacks the computation delay")
    u = _filt(loop.c_num, loop.c_den[:-1], err)
    _, gw_num, _ = zoh_plant_ss(loop.plant, dt)
    w_truth = _filt(np.polymul(gw_num, loop.c_num), loop.char_poly, theta_r)
    return StepSignals(wr, theta_r, theta, w_enc, w_truth, u)


def predict_step_response(config: Any, plant_params: Any, amplitude_rad_s: float, n_samples: int,
                          channel: int = 1, kind: str = "encoder") -> Array:
    """Velocity at samples k = 0..n_samples-1 for w_r(k) = amplitude (k >= 0), linear law.

    config: a rig.inputs.ctrlconfig.ControllerConfig (channel is 1-based) or a LoopController;
    plant_params: a plant_py ChannelParams or a PlantParams (friction is ignored: linear).
    Raises AnalysisError if the loop is unstable or the step saturates the drive voltage.
    """
    if kind not in KINDS:
        raise AnalysisError(f"kind must be one of {KINDS}, got {kind!r}")
    if not math.isfinite(amplitude_rad_s):
        raise AnalysisError(f"step amplitude {amplitude_rad_s} is not finite")
    if n_samples < 1:
        raise AnalysisError(f"n_samples = {n_samples}: must be >= 1")
    ctl = _as_controller(config, channel)
    loop = build_loop(ctl, _as_plant(plant_params))
    if loop.pole_radius() >= 1.0:
        raise AnalysisError(f"closed loop is unstable (pole radius {loop.pole_radius():.3f}): "
                            "a step response prediction is meaningless")
    sig = closed_loop_signals(loop, np.full(n_samples, float(amplitude_rad_s)))
    peak = float(np.max(np.abs(sig.u))) if n_samples else 0.0
    if peak > ctl.v_limit:
        raise AnalysisError(f"a {amplitude_rad_s:g} rad/s step drives u to {peak:.1f} V > v_limit "
                            f"{ctl.v_limit:g} V: saturated, the linear prediction does not apply")
    return sig.w_encoder if kind == "encoder" else sig.w_truth


def _l1(num: npt.ArrayLike, den: npt.ArrayLike, n: int) -> float:
    imp = np.zeros(n)
    imp[0] = 1.0
    return float(np.sum(np.abs(_filt(num, den, imp))))


@dataclass(frozen=True)
class Tolerance:
    total: float
    encoder: float  # from the encoder quantisation
    voltage: float  # from the command voltage quantisation
    reference: float  # from the reference quantisation
    slack: float
    count_rad: float  # one encoder count, rad

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def quantisation_tolerance(loop: Loop, counts_per_rev: int, n_samples: int, kind: str = "encoder",
                           voltage_lsb_v: float = 0.0, reference_lsb_rad_s: float = 0.0,
                           slack_rad_s: float = 1e-6) -> Tolerance:
    """Worst-case |recorded - predicted| velocity over n_samples explained by quantisation.

    kind "encoder": the recorded velocity is differenced encoder counts; the measurement error
    q (|q| < one count) reaches it through (1 - z^-1)/dt S(z) (directly, and through the loop).
    kind "truth": the recorded velocity is the plant's; q reaches it through -G_w C S.
    """
    if kind not in KINDS:
        raise AnalysisError(f"kind must be one of {KINDS}, got {kind!r}")
    if counts_per_rev <= 0:
        raise AnalysisError(f"counts_per_rev = {counts_per_rev}: must be > 0")
    dt = loop.dt
    n = max(int(n_samples), 1)
    count = 2 * math.pi / counts_per_rev
    char = loop.char_poly
    s_num = np.polymul(loop.c_den, loop.g_den)  # S = 1/(1+F_o) = c_den g_den / char
    diff = np.array([1.0, -1.0]) / dt  # (z - 1)/(z dt), with the z folded into the degree
    _, gw_num, _ = zoh_plant_ss(loop.plant, dt)
    if kind == "encoder":
        # (1 - z^-1)/dt * S: numerator (z - 1) s_num / dt over z * char
        h_q = (np.polymul(diff, s_num), np.polymul(char, [1.0, 0.0]))
        # voltage noise at the plant input: (1 - z^-1)/dt * G S = (z-1) g_num c_den / (dt z char)
        h_v = (np.polymul(diff, np.polymul(loop.g_num, loop.c_den)), np.polymul(char, [1.0, 0.0]))
    else:
        h_q = (np.polymul(gw_num, loop.c_num), char)
        h_v = (np.polymul(gw_num, loop.c_den), char)
    cl_num, cl_den = loop.closed_loop_tf()
    enc = _l1(*h_q, n) * count
    volt = _l1(*h_v, n) * voltage_lsb_v / 2.0
    ref = _l1(cl_num, cl_den, n) * reference_lsb_rad_s / 2.0
    return Tolerance(enc + volt + ref + slack_rad_s, enc, volt, ref, slack_rad_s, count)


@dataclass(frozen=True)
class StepComparison:
    ok: bool
    max_abs_error: float
    at_sample: int
    tolerance: Tolerance
    predicted: Array
    recorded: Array

    def summary(self) -> str:
        verdict = "OK" if self.ok else "MISMATCH"
        return (f"{verdict}: max |recorded - predicted| = {self.max_abs_error:.3e} rad/s at sample "
                f"{self.at_sample}, tolerance {self.tolerance.total:.3e} rad/s "
                f"(encoder {self.tolerance.encoder:.2e}, voltage {self.tolerance.voltage:.2e}, "
                f"reference {self.tolerance.reference:.2e}, slack {self.tolerance.slack:.1e})")


def compare_step_response(recorded: npt.ArrayLike, config: Any, plant_params: Any, amplitude_rad_s: float,
                          channel: int = 1, kind: str = "encoder", counts_per_rev: int | None = None,
                          voltage_lsb_v: float = 0.0, reference_lsb_rad_s: float = 0.0,
                          slack_rad_s: float = 1e-6) -> StepComparison:
    """Compare a recorded step response (aligned as in this module's docstring) with F_CL(z).

    For a run over the bus (HIL) pass voltage_lsb_v=1e-3 and reference_lsb_rad_s=1e-4 (the DBC
    scalings of Command and Reference); an in-process run has neither. counts_per_rev defaults
    to the config's.
    """
    rec = np.asarray(recorded, dtype=float)
    if rec.ndim != 1 or rec.size == 0 or not np.all(np.isfinite(rec)):
        raise AnalysisError("recorded velocity must be a non-empty finite 1-D array")
    ctl = _as_controller(config, channel)
    pred = predict_step_response(ctl, plant_params, amplitude_rad_s, rec.size, kind=kind)
    loop = build_loop(ctl, _as_plant(plant_params))
    cpr = ctl.counts_per_rev if counts_per_rev is None else counts_per_rev
    tol = quantisation_tolerance(loop, cpr, rec.size, kind, voltage_lsb_v, reference_lsb_rad_s, slack_rad_s)
    err = np.abs(rec - pred)
    i = int(np.argmax(err))
    return StepComparison(bool(err[i] <= tol.total), float(err[i]), i, tol, pred, rec)
