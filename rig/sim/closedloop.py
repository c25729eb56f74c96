"""The sim tier: controller law and plant closed in one process, no bus, with the bus's timing.

Timing (docs/reference.md §6, docs/architecture.md "The cycle"), per cycle k = 0, 1, ... (k = 0 is t = 0, the
first SYNC, counter 1; t_k = k dt):

1. scenario events due at t_k (``t_s <= t_k``, i.e. the first sample instant at or after the
   event time) are applied to the plant; their effect starts with the physics of [t_k, t_k+1);
   faults active at t_k change what the law receives (plant_py.faults, as the node applies
   them); t_k is the plant's own float sum of dt, exactly as in plant_py.node;
2. the plant is at t_k: latch counts_k, and the truth w_k, wdot_k (wdot is the left limit, the
   acceleration the plant had just before t_k, as the Truth frame reports it);
3. the law computes u_k = law.step(counts_k, w_r(t_k));
4. the plant advances [t_k, t_k+1) holding u_{k-1} (u_{-1} = 0 V): the memo's one-sample
   computation delay, the synchronous-PDO zero-order hold.

``wire=True`` (default) also applies the two quantisations the bus applies, so the HIL lock-step run
can reproduce this one bit for bit: the reference reaches the law as round(w / 1e-4) * 1e-4 rad/s
(Reference frame, REF_Velocity i32 x 1e-4) and the voltage reaches the plant as
round(u / 1e-3) * 1e-3 V (Command frame, CMD_Voltage i32 x 1 mV); C's round(), half away from zero.
The Truth frame carries float32; SimResult keeps float64 (compare counts and u for bit-exactness).

The law is unprimed at start (counts0 = None), as in the C controller: the first feedback sets the
counts baseline, so w(0) = 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from plant_py.config import PlantConfig, PlantEvent, PlantFault
from plant_py.faults import EventSchedule, FaultInjector
from plant_py.model import ChannelParams, Plant
from plant_py.platform import Geometry
from plant_py.platload import PlatformLoad
from protocol import N_CHANNELS, protocol
from rig.inputs import ctrlconfig, ctrlevents, scenario
from rig.inputs.acceptance import Bounds
from rig.inputs.ctrlconfig import ChannelConfig, ControllerConfig
from rig.inputs.ctrlevents import Applied
from rig.score.metrics import DEFAULT_VELOCITY, Score, score, scored_reference_accel, scored_signals

FloatArray = npt.NDArray[np.float64]
REF_LSB_RAD_S = protocol().lsb("reference")  # REF_Velocity scale in actuator.dbc (1e-4 rad/s)
CMD_LSB_V = protocol().lsb("command")  # CMD_Voltage scale in actuator.dbc (1 mV)


class Law(Protocol):
    saturated: bool

    def step(self, counts: int | None, w_ref_rad_s: float | None) -> float: ...

    def retune(self, ch: ChannelConfig) -> None: ...


def c_round(x: float) -> int:
    """C99 round(): half away from zero (Python's round() is half to even)."""
    t = math.trunc(x)
    if abs(x - t) >= 0.5:  # x - t is exact in binary floating point
        t += 1 if x > 0.0 else -1
    return int(t)


def wire_reference(w_rad_s: float) -> float:
    """The reference as the controller decodes it: the harness packs int(round(w / 1e-4)) (Python
    round), C decodes raw * 0.0001."""
    return float(int(round(w_rad_s / REF_LSB_RAD_S))) * REF_LSB_RAD_S


def wire_voltage(u_V: float) -> float:
    """The voltage as the plant decodes it: C encodes (int32_t)round(u / 0.001), Python raw * 0.001."""
    return float(c_round(u_V / CMD_LSB_V)) * CMD_LSB_V


def with_values(ch: ChannelConfig, values: dict[str, float | int]) -> ChannelConfig:
    """ch with some channel keys changed ("kp": 3.0, "a1": 11.0, ...)."""
    a, b = list(ch.a), list(ch.b)
    kw: dict[str, Any] = {}
    for key, v in values.items():
        if key in ("a1", "a2", "a3"):
            a[int(key[1]) - 1] = float(v)
        elif key in ("b1", "b2", "b3"):
            b[int(key[1]) - 1] = float(v)
        elif key == "nl_enable":
            kw[key] = bool(v)
        else:
            kw[key] = v
    return replace(ch, a=(a[0], a[1], a[2]), b=(b[0], b[1], b[2]), **kw)


def make_law(kind: str, ch: ChannelConfig, dt_s: float) -> Law:
    """"c": the controller's own law.c through ctypes (rig.law.claw); "py": rig.law.pylaw."""
    if kind == "c":
        from rig.law.claw import CChannelLaw

        law: Law = CChannelLaw(ch, dt_s, counts0=None)
        return law
    if kind == "py":
        from rig.law.pylaw import ChannelLaw

        return ChannelLaw(ch, dt_s, counts0=None)
    raise ValueError(f"law must be 'c' or 'py' (got {kind!r})")


@dataclass
class SimResult:
    """Per-cycle arrays, shape [N, 4] (row k is t_k = k dt), and one Score per channel."""

    dt_s: float
    t_s: FloatArray  # [N]
    w_ref: FloatArray  # as generated (before wire quantisation)
    wdot_ref: FloatArray
    w: FloatArray  # plant truth at t_k
    wdot: FloatArray  # plant truth, left limit at t_k
    theta_rad: FloatArray
    counts: npt.NDArray[np.int64]
    u_V: FloatArray  # u_k as computed by the law (applied over [t_k+1, t_k+2))
    saturated: npt.NDArray[np.bool_]
    stuck: npt.NDArray[np.bool_]
    scores: list[Score]
    law: str = "c"
    integrator: str = "exact"
    meta: dict[str, Any] = field(default_factory=dict)

    def passes(self, bounds: Bounds, channels: Sequence[int] = (1, 2, 3, 4)) -> bool:
        return all(bounds.passes(self.scores[c - 1]) for c in channels)


def simulate_core(ctrl: ControllerConfig, params: Sequence[ChannelParams], w_ref: FloatArray,
                  wdot_ref: FloatArray, law: str = "c", integrator: str = "exact",
                  events: Sequence[PlantEvent] = (), faults: Sequence[PlantFault] = (),
                  wire: bool = True, velocity: str = DEFAULT_VELOCITY,
                  platform: Geometry | None = None, ctrl_changes: Sequence[Applied] = ()) -> SimResult:
    """Run len(w_ref) cycles. w_ref, wdot_ref: [N, 4] sampled at t_k = k ctrl.dt_s. ``velocity``:
    the scores' convention (rig.score.metrics.scored_signals); w and wdot stay the plant's truth.
    ``platform``: its loads at every step, the emulator's hook (plant_py.platload).
    ``ctrl_changes``: the scenario's [[controller.events]] at the cycles the bus applies them
    (rig.inputs.ctrlevents.schedule), bumplessly as the controller does (law_step_retune)."""
    dt = ctrl.dt_s
    ref = np.asarray(w_ref, dtype=np.float64)
    refd = np.asarray(wdot_ref, dtype=np.float64)
    if ref.ndim != 2 or ref.shape[1] != N_CHANNELS or refd.shape != ref.shape:
        raise ValueError(f"w_ref and wdot_ref must be [N, {N_CHANNELS}]")
    if len(params) != N_CHANNELS:
        raise ValueError(f"{N_CHANNELS} plant channels expected")
    n = ref.shape[0]
    plant = Plant(list(params), integrator=integrator,
                  load=PlatformLoad(platform) if platform is not None else None)
    laws = [make_law(law, ctrl.channels[c], dt) for c in range(N_CHANNELS)]
    chan_cfg = list(ctrl.channels)
    changes: dict[int, list[Applied]] = {}
    for a in ctrl_changes:
        changes.setdefault(a.cycle, []).append(a)
    ref_in = np.vectorize(wire_reference)(ref) if wire else ref
    schedule = EventSchedule(events)
    injector = FaultInjector(faults, N_CHANNELS)

    w = np.zeros((n, N_CHANNELS))
    wdot = np.zeros((n, N_CHANNELS))
    theta = np.zeros((n, N_CHANNELS))
    counts = np.zeros((n, N_CHANNELS), dtype=np.int64)
    u = np.zeros((n, N_CHANNELS))
    sat = np.zeros((n, N_CHANNELS), dtype=bool)
    stuck = np.zeros((n, N_CHANNELS), dtype=bool)
    u_hold = [0.0] * N_CHANNELS  # u_{k-1} as the plant decodes it
    sgn = [p.encoder_sign for p in params]
    for k in range(n):
        # plant.t_s is the float sum of dt, as in the plant node: same event/fault instants
        if schedule.pending:
            schedule.apply_due(plant)
        true_counts = plant.counts()
        cts: list[int | None] = list(true_counts)
        if injector:  # what the law receives: the feedback the node would send (plant_py.faults)
            active = injector.active(plant.t_s)
            cts = [injector.report(c, true_counts[c], active[c]).counts for c in range(N_CHANNELS)]
        for a in changes.get(k + 1, ()):  # cycle k + 1 is row k
            chan_cfg[a.channel - 1] = with_values(chan_cfg[a.channel - 1], a.values)
            laws[a.channel - 1].retune(chan_cfg[a.channel - 1])
        u_next = [0.0] * N_CHANNELS
        for c in range(N_CHANNELS):
            st = plant.states[c]
            w[k, c] = sgn[c] * st.w_rad_s  # truth in the encoder's sense, as the Truth frame
            wdot[k, c] = sgn[c] * st.accel_rad_s2
            theta[k, c] = st.theta_rad
            stuck[k, c] = st.stuck
            counts[k, c] = true_counts[c]
            uk = laws[c].step(cts[c], float(ref_in[k, c]))
            u[k, c] = uk
            sat[k, c] = laws[c].saturated
            u_next[c] = wire_voltage(uk) if wire else uk
        plant.step(dt, u_hold)
        u_hold = u_next

    w_s, wdot_s = scored_signals(w.T, wdot.T, dt, velocity)
    refd_s = scored_reference_accel(ref.T, refd.T, dt, velocity)
    scores = [score(w_s[c], ref[:, c], wdot_s[c], refd_s[c], dt) for c in range(N_CHANNELS)]
    t_s = np.arange(n, dtype=np.float64) * dt
    return SimResult(dt_s=dt, t_s=t_s, w_ref=ref, wdot_ref=refd, w=w, wdot=wdot,
                     theta_rad=theta, counts=counts, u_V=u, saturated=sat, stuck=stuck, scores=scores,
                     law=law, integrator=integrator)


def simulate(case: scenario.Scenario | tuple[ControllerConfig, PlantConfig, FloatArray],
             law: str = "c", integrator: str | None = None, wire: bool = True,
             wdot_ref: FloatArray | None = None) -> SimResult:
    """Closed loop of a scenario, or of (controller config, plant config, reference matrix [N, 4]).

    integrator: None = the plant config's (scenario [plant] integrator, default "exact").
    For the tuple form wdot_ref defaults to the centred difference of the reference.
    """
    if isinstance(case, scenario.Scenario):
        ctrl = ctrlconfig.load(case.controller)
        plant_cfg = case.plant
        ref = scenario.reference_matrix(case, ctrl.dt_s)
        refd = scenario.reference_accel_matrix(case, ctrl.dt_s)
        meta: dict[str, Any] = {"scenario": case.name, "memo_case": case.memo_case}
        velocity = case.acceptance.velocity
    else:
        ctrl, plant_cfg, ref = case
        ref = np.asarray(ref, dtype=np.float64)
        refd = (np.asarray(wdot_ref, dtype=np.float64) if wdot_ref is not None
                else np.gradient(ref, ctrl.dt_s, axis=0))
        meta = {}
        velocity = DEFAULT_VELOCITY
    changes = ctrlevents.schedule(case.controller_events, ctrl.dt_s) \
        if isinstance(case, scenario.Scenario) else []
    res = simulate_core(ctrl, plant_cfg.channels, ref, refd, law=law,
                        integrator=integrator or plant_cfg.integrator, events=plant_cfg.events,
                        faults=plant_cfg.faults, wire=wire, velocity=velocity, platform=plant_cfg.platform,
                        ctrl_changes=changes)
    res.meta.update(meta)
    return res
