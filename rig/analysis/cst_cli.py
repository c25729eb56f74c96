"""`rig analyze --drive cst`: the margins with a torque-mode drive next to the voltage-mode ones.

For each config: the voltage-mode loop (the memo's) and the CST loop with each torque conversion
(rig/analysis/torque.py), all with the same current loop (``--current-bw-hz``, 0 = ideal); the
selected conversion (``--conversion``) gets the full report. docs/analysis.md §6.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rig.analysis.margins import LoopReport, analyse
from rig.analysis.model import LoopController, PlantParams, build_loop
from rig.analysis.torque import CONVERSIONS, build_cst_loop, kd_of, ke_of
from rig.errors import AnalysisError


def _row(rep: LoopReport) -> list[str]:
    def f(v: float | None, spec: str) -> str:
        return "inf" if v is None else format(v, spec)
    return [rep.status, f"{rep.pole_radius:.4f}", f(rep.gain_margin_db, ".2f"),
            f(rep.phase_margin_deg, ".1f"), f(rep.bandwidth_hz, ".2f"), f(rep.phase_2hz_deg, ".1f")]


def side_by_side(ctl: LoopController, plant: PlantParams, bw_hz: float,
                 ke: float | None) -> dict[str, LoopReport]:
    """Reports of the voltage-mode loop and of the CST loop with every conversion."""
    reps = {"voltage": analyse(build_loop(ctl, plant))}
    for conv in CONVERSIONS:
        reps[f"cst {conv}"] = analyse(build_cst_loop(ctl, plant, conv, bw_hz, ke))
    return reps


def format_table(name: str, plant: PlantParams, bw_hz: float, ke: float | None,
                 reps: dict[str, LoopReport]) -> str:
    head = ["", "closed loop", "max |pole|", "GM (dB)", "PM (deg)", "BW 3 dB (Hz)", "phase 2 Hz"]
    rows = [[k, *_row(r)] for k, r in reps.items()]
    widths = [max(len(str(x[i])) for x in [head, *rows]) for i in range(len(head))]
    kE = ke_of(plant) if ke is None else ke
    cur = "ideal current loop" if bw_hz == 0 else f"first-order current loop {bw_hz:g} Hz"
    lines = [f"== {name}: voltage mode vs CST drive ({cur}; kD = {kd_of(plant):.4g} Nm s/rad, "
             f"kE = {kE:.4g} V s/rad)"]
    for r in [head, *rows]:
        lines.append("   " + "  ".join(str(x).rjust(w) if i else str(x).ljust(w)
                                       for i, (x, w) in enumerate(zip(r, widths, strict=True))))
    return "\n".join(lines)


def run_cst(args: argparse.Namespace, plant: PlantParams, controller: Any) -> int:
    """The --drive cst report (text or JSON); controller(path, channel) loads a LoopController."""
    if args.sweep or args.step is not None or args.out or args.compare or args.nl != "off":
        raise AnalysisError("--drive cst: --sweep, --step, --out, --compare and --nl are not modelled "
                            "for the torque-mode plant yet (docs/analysis.md §6)")
    ctl = controller(args.config, args.channel)
    reps = side_by_side(ctl, plant, args.current_bw_hz, args.ke)
    if args.json:
        out = {"plant": {k: getattr(plant, k) for k in ("J", "ks", "kt_ra", "f")}, "channel": args.channel,
               "kD": kd_of(plant), "kE": ke_of(plant) if args.ke is None else args.ke,
               "current_bw_hz": args.current_bw_hz, "conversion": args.conversion,
               "reports": {k: r.to_dict() for k, r in reps.items()}}
        from rig.analysis.cli import _json_safe

        print(json.dumps(_json_safe(out), indent=2))
        return 0
    from rig.analysis.cli import format_report

    loop = build_cst_loop(ctl, plant, args.conversion, args.current_bw_hz, args.ke)
    print(format_report(f"{Path(args.config).stem} (CST, {args.conversion} conversion)", loop,
                        reps[f"cst {args.conversion}"], None))
    print(format_table(Path(args.config).stem, plant, args.current_bw_hz, args.ke, reps))
    return 0
