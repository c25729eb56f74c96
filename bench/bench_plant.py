"""Plant integrators side by side: µs per 4-channel 20 ms step (exact vs RK4) and their agreement.

    python bench/bench_plant.py [--seconds 10]

Open loop (the same voltage sequence into both integrators), so the figure is the integrators'
own difference and not closed-loop amplification of encoder-count flips.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from plant_py import ChannelParams, Plant  # noqa: E402

DT = 0.02
PARAMS = [ChannelParams(), ChannelParams(ks_Nm_rad=0.0), ChannelParams(J_kgm2=2e-3),
          ChannelParams(J_kgm2=6e-3, travel_mm=150.0)]


def voltages(n: int) -> list[list[float]]:
    """Sines plus steps: stick-slip, reversals, and channel 4 driven into its upper stop."""
    out = []
    for k in range(n):
        t = k * DT
        base = 4.0 * math.sin(2 * math.pi * 0.4 * t) + 2.5 * math.sin(2 * math.pi * 1.3 * t + 0.5)
        step = 3.0 if (k // 50) % 3 == 0 else -1.5 if (k // 50) % 3 == 1 else 0.0
        out.append([base + step, 0.4 * base + step, 1.5 * base - step, 6.0 + 2.0 * base])
    return out


def time_per_step(integrator: str, volts: list[list[float]], repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        plant = Plant(PARAMS, integrator)
        t0 = time.perf_counter()
        for v in volts:
            plant.step(DT, v)
        best = min(best, (time.perf_counter() - t0) / len(volts))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--seconds", type=float, default=10.0, help="profile length, s (default 10)")
    args = ap.parse_args()
    n = int(round(args.seconds / DT))
    volts = voltages(n)

    ex, rk = Plant(PARAMS, "exact"), Plant(PARAMS, "rk4")
    dw = dth = 0.0
    events = {"stuck": 0, "at_stop": 0}
    for v in volts:
        ex.step(DT, v)
        rk.step(DT, v)
        for a, b in zip(ex.states, rk.states, strict=True):
            dw = max(dw, abs(a.w_rad_s - b.w_rad_s))
            dth = max(dth, abs(a.theta_rad - b.theta_rad))
            events["stuck"] += a.stuck
            events["at_stop"] += a.at_stop != 0

    t_ex = time_per_step("exact", volts, 5)
    t_rk = time_per_step("rk4", volts[: min(n, 200)], 3)
    print(f"profile: {args.seconds:g} s open loop, 4 channels, dt = {DT * 1e3:g} ms, "
          f"{n} steps ({events['stuck']} stuck and {events['at_stop']} at-stop channel-samples)")
    print(f"{'integrator':<10} {'us/step':>10}")
    print(f"{'rk4':<10} {t_rk * 1e6:10.1f}   ({math.ceil(DT / 2e-4)} sub-steps of 0.2 ms)")
    print(f"{'exact':<10} {t_ex * 1e6:10.2f}")
    print(f"ratio rk4/exact: {t_rk / t_ex:.0f}x")
    print(f"max |w_exact - w_rk4| over all 20 ms samples: {dw:.2e} rad/s  (|theta|: {dth:.2e} rad)")


if __name__ == "__main__":
    main()
