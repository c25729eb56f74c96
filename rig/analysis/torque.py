"""The loop with a torque-mode (CST) drive (docs/analysis.md §6, docs/plant.md "Torque mode").

With a CST drive the plant's input is a torque and the back-EMF leaves the plant: its damping is
kD only (``plant_py.canopen.drive.torque_mode_f``). The controller still computes a voltage u
with the memo's law and converts it with the motor model,

    T = (kT/ra) (u - kE w_m)

where w_m is the velocity the controller knows. Three conversions are modelled:

* ``"ideal"``: w_m is the true shaft velocity, at once. Then (kT/ra) kE w + kD w = f w with
  kE = (f - kD)/(kT/ra) (= kT, as kT²/ra = f - kD), so the plant is the voltage-mode plant again,
  exactly (with an ideal current loop);
* ``"measured"``: w_m is the differenced encoder of the cycle, (θ(k) - θ(k-1))/Δt, and the
  conversion's output goes out with u, one cycle later (the computation delay), so the back-EMF
  compensation is a discrete feedback kE (z - 1)/(z² Δt) around the ZOH torque plant;
* ``"none"``: T = (kT/ra) u: the loop loses the damping f - kD.

The drive's current loop is ideal (T follows at once) or first order, dT/dt = ω_c (T_ref - T);
the plant is then third order and discretised exactly (ZOH) like the voltage-mode one. The
encoder's quantisation is not in a linear model (docs/analysis.md §5 bounds it for a run).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy import signal

from plant_py.canopen.drive import torque_mode_f
from rig.analysis.model import Loop, LoopController, PlantParams, Poly, _trim, build_loop
from rig.analysis.options import CONVERSIONS
from rig.errors import AnalysisError


def kd_of(plant: PlantParams) -> float:
    """The mechanical damping kD left under a current loop (2 % of kT²/ra, memo §2.2)."""
    return torque_mode_f(plant.f)


def ke_of(plant: PlantParams) -> float:
    """The back-EMF constant that makes the ideal conversion exact: (f - kD)/(kT/ra) (V s/rad)."""
    return (plant.f - kd_of(plant)) / plant.kt_ra


def cst_plant(plant: PlantParams, dt: float, conversion: str = "measured", current_bw_hz: float = 0.0,
              ke: float | None = None) -> tuple[Poly, Poly]:
    """θ per volt of u (the controller's voltage, before the conversion) with a CST drive: (num, den)."""
    if conversion not in CONVERSIONS:
        raise AnalysisError(f"conversion {conversion!r}: one of {', '.join(CONVERSIONS)}")
    if not (math.isfinite(current_bw_hz) and current_bw_hz >= 0.0):
        raise AnalysisError(f"current loop bandwidth {current_bw_hz!r} Hz: must be >= 0 (0 = ideal)")
    kE = ke_of(plant) if ke is None else float(ke)
    kd, J, ks, g = kd_of(plant), plant.J, plant.ks, plant.kt_ra
    cont_ke = kE if conversion == "ideal" else 0.0  # the back-EMF term inside the continuous plant
    if current_bw_hz == 0.0:
        a = np.array([[0.0, 1.0], [-ks / J, -(kd + g * cont_ke) / J]])
        b = np.array([[0.0], [g / J]])
    else:
        wc = 2.0 * math.pi * current_bw_hz
        a = np.array([[0.0, 1.0, 0.0], [-ks / J, -kd / J, 1.0 / J], [0.0, -wc * g * cont_ke, -wc]])
        b = np.array([[0.0], [0.0], [wc * g]])
    c = np.zeros((1, a.shape[0]))
    c[0, 0] = 1.0
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, np.zeros((1, 1))), dt, method="zoh")
    num, den = signal.ss2tf(ad, bd, cd, dd)
    n, d = _trim(num[0]), _trim(den)
    if conversion == "measured":
        # u_eff = u - kE z^-1 (1 - z^-1)/dt θ:  G' = G / (1 + kE (z - 1)/(z² dt) G)
        n, d = (_trim(np.polymul(n, [dt, 0.0, 0.0])),
                _trim(np.polyadd(np.polymul(d, [dt, 0.0, 0.0]), kE * np.polymul(n, [1.0, -1.0]))))
    if not (np.all(np.isfinite(n)) and np.all(np.isfinite(d))):
        raise AnalysisError("ZOH discretisation of the torque-mode plant is not finite (check J, f, ks, dt)")
    return n, d


def build_cst_loop(controller: LoopController, plant: PlantParams, conversion: str = "measured",
                   current_bw_hz: float = 0.0, ke: float | None = None) -> Loop:
    """F_o(z) = L D G_cst: the voltage-mode loop's controller with the CST drive's plant."""
    base = build_loop(controller, plant)
    g_num, g_den = cst_plant(plant, controller.dt, conversion, current_bw_hz, ke)
    return replace(base, g_num=g_num, g_den=g_den)
