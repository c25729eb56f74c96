"""What scenarios/fault_injection.toml must do, computed independently of the code under test.

A few lines here step a ``plant_py.model.Plant`` and four ``rig.law.pylaw.ChannelLaw`` (the Python
reference law, itself checked bit for bit against law.c in tests/unit/test_control_law.py) through
the cycle of docs/architecture.md, with the two faults of the scenario applied by hand:

* channel 2, ``drop_feedback`` from t = 1.0 s for 0.1 s: no feedback in cycles k = 50 .. 54
  (t_k = 1.00, 1.02, 1.04, 1.06, 1.08 s; 1.10 s is outside the half-open window);
* channel 3, ``encoder_glitch`` +50 counts from t = 3.0 s for 0.04 s: cycles k = 150, 151.

Neither ``rig.sim.closedloop._apply_fault`` nor ``plant_py.node``'s fault handling nor
``PlantFault.active`` is used, so a wrong sign, a wrong window or a wrong value handed to the law
there shows up as a difference against this. Used by the sim tier (tests/sim) and the HIL tier
(tests/hil/test_hil.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path

import numpy as np
import numpy.typing as npt

from plant_py.model import ChannelParams, Plant
from rig.inputs import ctrlconfig, scenario
from rig.law.pylaw import ChannelLaw

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "scenarios" / "fault_injection.toml"
DT = 0.02
COUNTS_PER_REV = 600
DROP_CH = 2  # 1-based, as in the scenario file
DROP_K = range(50, 55)
GLITCH_CH = 3
GLITCH_K = range(150, 152)
GLITCH_COUNTS = 50
# one glitch count as the law's simple-difference velocity estimate sees it: 50 * 2 pi / 600 / 0.02
GLITCH_W_RAD_S = GLITCH_COUNTS * 2.0 * math.pi / COUNTS_PER_REV / DT


def _wire_voltage(u: float) -> float:
    """CMD_Voltage as the plant decodes it: C round(u / 0.001), half away from zero, times 1 mV."""
    return float(Decimal(u / 0.001).quantize(Decimal(1), rounding=ROUND_HALF_UP)) * 0.001


def _wire_reference(w: float) -> float:
    """REF_Velocity as the controller decodes it: the host packs round(w / 1e-4), 1e-4 rad/s LSB."""
    return float(round(w / 1e-4)) * 1e-4


@dataclass
class Expected:
    """Row k = cycle k (t_k = k dt), columns = channels 1..4."""

    counts: npt.NDArray[np.int64]  # true encoder counts latched at t_k
    fb_counts: list[list[int | None]]  # what the Feedback frame carries (None: dropped)
    u_V: npt.NDArray[np.float64]  # u_k as the law computes it
    w_est: npt.NDArray[np.float64]  # the law's velocity estimate after step k
    flags: npt.NDArray[np.int64]
    w: npt.NDArray[np.float64]  # plant truth at t_k


def fault_injection_expected() -> Expected:
    scn = scenario.load(SCENARIO)
    ctrl = ctrlconfig.load(scn.controller)
    assert ctrl.dt_s == DT and all(c.counts_per_rev == COUNTS_PER_REV for c in ctrl.channels)
    # the scenario file says what this module assumes (and nothing more)
    faults = sorted((f.kind, f.channels, f.t_s, f.duration_s, f.counts) for f in scn.plant.faults)
    assert faults == [("drop_feedback", (DROP_CH,), 1.0, 0.1, 0),
                      ("encoder_glitch", (GLITCH_CH,), 3.0, 0.04, GLITCH_COUNTS)], faults
    assert scn.plant.channels == (ChannelParams(),) * 4 and not scn.plant.events
    ref = scenario.reference_matrix(scn, DT)
    n = ref.shape[0]

    plant = Plant([ChannelParams()] * 4)
    laws = [ChannelLaw(ch, DT, counts0=None) for ch in ctrl.channels]
    counts = np.zeros((n, 4), dtype=np.int64)
    u = np.zeros((n, 4))
    w_est = np.zeros((n, 4))
    flags = np.zeros((n, 4), dtype=np.int64)
    w = np.zeros((n, 4))
    fb_counts: list[list[int | None]] = []
    hold = [0.0] * 4  # u_{k-1} as the plant decodes it; 0 V over [t_0, t_1)
    for k in range(n):
        true = plant.counts()
        seen: list[int | None] = list(true)
        if k in DROP_K:
            seen[DROP_CH - 1] = None
        if k in GLITCH_K:
            seen[GLITCH_CH - 1] = true[GLITCH_CH - 1] + GLITCH_COUNTS
        fb_counts.append(seen)
        nxt = [0.0] * 4
        for c in range(4):
            counts[k, c] = true[c]
            w[k, c] = plant.states[c].w_rad_s
            u[k, c] = laws[c].step(seen[c], _wire_reference(float(ref[k, c])))
            w_est[k, c] = laws[c].w_rad_s
            flags[k, c] = laws[c].flags
            nxt[c] = _wire_voltage(u[k, c])
        plant.step(DT, hold)
        hold = nxt
    return Expected(counts=counts, fb_counts=fb_counts, u_V=u, w_est=w_est, flags=flags, w=w)
