"""Lock-step end-to-end throughput over the bus: C controller + Python plant + harness.

    python bench/bench_lockstep.py [--runs 3] [--scenario scenarios/nominal_wr1.toml]

Needs a CAN-capable kernel; on this project's machines run it inside the VM:
    python -m rig.bus.vm -- python bench/bench_lockstep.py
Prints cycles/s and the factor over real time (50 Hz) for each run, and the median.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
from pathlib import Path

from rig.bus.canif import bring_up_vcan
from rig.runner import run_scenario

REPO = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--scenario", type=Path, default=REPO / "scenarios" / "nominal_wr1.toml")
    ap.add_argument("--interface", default="vcan0")
    ns = ap.parse_args()
    bring_up_vcan(ns.interface)
    rates = []
    where = "VM (QEMU TCG)" if os.environ.get("RIG_IN_VM") == "1" else "native"
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(ns.runs):
            res = run_scenario(ns.scenario, ns.interface, Path(tmp), mode="lockstep")
            if res.error:
                raise SystemExit(f"run {i + 1} failed: {res.error}")
            st = res.controller_stats or {}
            sp = st.get("sync_period_us", {})
            rate = res.bus_rate_cycles_s
            rates.append(rate)
            print(f"run {i + 1}: {res.cycles_done} cycles at {rate:.0f} cycles/s (first to last SYNC) = "
                  f"{res.speed_x_realtime:.1f}x real time; loop (controller run) {res.wall_s:.2f} s, "
                  f"whole case {res.case_s:.2f} s; "
                  f"SYNC period us median {sp.get('median')} p99 {sp.get('p99')}", flush=True)
    med = statistics.median(rates)
    print(f"lock-step median ({where}): {med:.0f} cycles/s = {med * 0.02:.1f}x real time")


if __name__ == "__main__":
    main()
