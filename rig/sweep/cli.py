"""`rig sweep`: grid / Monte Carlo sweeps of closed-loop cases in the one-process sim tier.

    rig sweep SWEEP.toml [--out DIR] [--serial | --workers N | --dask-local N | --scheduler tcp://H:P]
                         [--resume] [--chunk N] [--no-plots] [--quiet]
    rig sweep SWEEP.toml --emit-case N [--emit-to FILE.toml]

Writes DIR/cases.csv, cases.jsonl, summary.json, manifest.json and sweep_*.png (default DIR:
runs/sweeps/<name>). Exit 0 when every case ran (cases that miss a bound are results, not
errors), 2 on bad input (before any case runs), 130 on Ctrl-C (finished cases kept; --resume).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent.parent


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "sweep", help="grid / Monte Carlo sweep of sim-tier cases", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sweep", help="sweep TOML file (e.g. scenarios/sweeps/*.toml)")
    p.add_argument("--out", help="output folder (default runs/sweeps/<name>)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--serial", action="store_true", help="one process, no pool")
    g.add_argument("--dask-local", type=int, metavar="N", help="a Dask LocalCluster of N workers on loopback")
    g.add_argument("--scheduler", metavar="ADDR", help="a Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--workers", type=int, help="process-pool size (default: every core)")
    p.add_argument("--resume", action="store_true", help="run only the cases not yet in --out")
    p.add_argument("--chunk", type=int, help="cases per task (default: the file's chunk, 64)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress on stderr")
    p.add_argument("--emit-case", type=int, metavar="N", help="write case N as a scenario file and exit")
    p.add_argument("--emit-to", metavar="FILE", help="where --emit-case writes (default DIR/case_N.toml)")
    return p


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else str(v)
    return str(v)


def run(ns: argparse.Namespace) -> int:
    from rig.errors import ConfigError
    from rig.sweep import runner, spec

    sw = spec.load(ns.sweep)
    out = Path(ns.out) if ns.out else REPO / "runs" / "sweeps" / sw.name
    if ns.chunk is not None and ns.chunk < 1:
        raise ConfigError(f"--chunk: must be >= 1 (got {ns.chunk})")
    if ns.emit_case is not None:
        from rig.sweep.emit import emit_case

        dest = Path(ns.emit_to) if ns.emit_to else out / f"case_{ns.emit_case}.toml"
        paths = emit_case(sw, ns.emit_case, dest)
        for p in paths:
            print(p)
        print(f"run it with: rig run {paths[0]}")
        return 0
    kind = "serial" if ns.serial else "dask" if (ns.dask_local or ns.scheduler) else "pool"
    workers = ns.dask_local if ns.dask_local else ns.workers
    res = runner.run(sw, out, executor=kind, workers=workers, scheduler=ns.scheduler, resume=ns.resume,
                     progress=not ns.quiet, chunk=ns.chunk)
    if res.interrupted:
        print(runner.interrupted_message(ns.sweep, out, res), file=sys.stderr)
        return 130
    pngs = [] if ns.no_plots else __import__("rig.sweep.plots", fromlist=["plot"]).plot(sw, out)
    print(f"{sw.name}: {res.n_done}/{res.n_cases} cases, {res.n_pass} pass, {res.n_done - res.n_pass} fail "
          f"({res.n_failed} could not run); {res.rate:.0f} cases/s on {res.executor} x{res.workers}")
    print(f"  table: {out / 'cases.csv'} (+ cases.jsonl, summary.json)")
    for p in pngs:
        print(f"  plot : {p}")
    if res.worst:
        print("  worst cases (severity = max value/bound over gated channels; "
              "inf = nan, shift limit or failed):")
        for r in res.worst[:5]:
            vals = ", ".join(f"{k}={_fmt(r.get(k))}" for k in sw.keys)
            what = (f"R_w={_fmt(r['R_w'])} R_wdot={_fmt(r['R_wdot'])} delay={_fmt(r['delay_s'])}"
                    if r["status"] == "ok" else f"failed: {r['reason']}")
            print(f"   case {r['case']}: {vals}: severity {_fmt(r['severity'])}; {what}")
        print(f"  rerun one as a scenario: rig sweep {ns.sweep} --emit-case {res.worst[0]['case']} "
              f"--out {out}  (then rig run {out / ('case_' + str(res.worst[0]['case']) + '.toml')})")
    return 0
