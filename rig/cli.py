"""`rig`: run scenarios over SocketCAN, analyse controller configs, manage the VM.

    rig run [SCENARIO ...]      run scenarios (default: the acceptance set) and score them
    rig list                    list the shipped scenarios and the acceptance set
    rig analyze ...             frequency-domain / describing-function analysis of a config
    rig vm -- COMMAND ...       run a command inside the vcan VM (kernels without SocketCAN)
    rig recover RUN_DIR         rebuild recording.mcap from the raw .canlog of a killed run
    rig report | export | import | replay | compare    figures, HTML, log formats (docs/reports.md)
    rig sweep SWEEP.toml        grid / Monte Carlo sweep of sim-tier cases (docs/sweeps.md)
    rig memo-tables [--json]    the memo's Tables A1/A2 beside the rig's, every row (docs/scoring.md)
    rig identify SOURCE         a drive's plant parameters from its recording (docs/identify.md)
    rig tune ch2.kp=3.0 | --show | --save INI   the running controller's parameters over SDO (docs/live.md)
    rig load ch2 J=5e-3 load=0.1    change a drive's plant while the rig runs, over SDO (docs/live.md)

Exit status: 0 all pass, 1 a bound failed or a run failed, 2 bad input (scenario, config).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.errors import ConfigError, RigError
from rig.inputs.suite import acceptance_set
from rig.paths import ACCEPTANCE, REPO, SCENARIOS

if TYPE_CHECKING:
    from rig.suite.executors import Executor


def _cmd_run(ns: argparse.Namespace, argv: list[str]) -> int:
    from rig.inputs.suite import load_suite
    from rig.suite.run import run_suite

    out_root = Path(ns.out).resolve()
    # Bad input fails here, at once, before any VM boots or process starts: every case is loaded
    # (scenario, controller config, profiles, references within the bus range), then the executor's
    # own settings (--lanes, the interface, an --out the VM cannot share).
    cases = load_suite([Path(s) for s in ns.scenarios] or acceptance_set())
    if ns.bitrate is not None:  # every case through the bit-timed bus at this rate (docs/bus.md)
        from dataclasses import replace

        from rig.inputs.busfaults import with_bitrate

        cases = [replace(c, scenario=replace(c.scenario, bus=with_bitrate(c.scenario.bus, ns.bitrate)))
                 for c in cases]
    live = _live_options(ns)
    executor = _executor(ns)
    executor.prepare(out_root)
    results, done = run_suite(cases, executor, out_root, ns.mode, not ns.json, step_done=not ns.no_step_done,
                              live=live)
    return _finish_suite(ns, results, len(cases), out_root, done.interrupted)


def _live_options(ns: argparse.Namespace) -> Any:
    """--live [PORT], --live-host, --live-wait (docs/live.md); the live view follows one run at a
    time, so it runs the suite in one lane."""
    from rig.record.live import LiveOptions

    if ns.live is None:
        if ns.live_host is not None or ns.live_wait is not None:
            raise ConfigError("--live-host / --live-wait: only with --live")
        return None
    if not 0 <= ns.live <= 65535:
        raise ConfigError(f"--live: a TCP port from 0 to 65535 expected (got {ns.live})")
    if ns.lanes is not None and ns.lanes > 1:
        raise ConfigError(f"--live serves one run at a time: it cannot be combined with --lanes {ns.lanes}")
    if ns.live_wait is not None and not 0 <= ns.live_wait <= 3600:
        raise ConfigError(f"--live-wait: seconds from 0 to 3600 expected (got {ns.live_wait})")
    ns.lanes = 1
    return LiveOptions(ns.live, ns.live_host or "127.0.0.1", ns.live_wait or 0.0)


def _executor(ns: argparse.Namespace) -> Executor:
    """Who runs the suite's bus part: the VM on a kernel without SocketCAN (docs/reference.md §7),
    lanes with --lanes N > 1, else this process, one run after another (rig.suite.executors)."""
    from rig.bus import canif
    from rig.suite import executors
    from rig.suite.lanes import lane_count
    from rig.vm import in_vm

    if ns.lanes is not None:  # a bad --lanes: the same error as ever, before anything starts
        lane_count(ns.lanes)
    if not canif.kernel_has_can() and not in_vm():
        if not ns.interface.startswith("vcan"):
            raise ConfigError(f"{ns.interface}: this kernel has no SocketCAN, so a real CAN interface cannot "
                              "be used here (the VM only has vcan): run on a host with SocketCAN, or use "
                              "--interface vcan0")
        if ns.no_vm:
            raise RigError(f"{ns.interface}: this kernel has no SocketCAN and --no-vm was given")
        return executors.InVM(ns.interface, ns.quiet, ns.lanes)
    if ns.lanes is not None and ns.lanes > 1:
        return executors.Lanes(ns.interface, ns.quiet, ns.lanes)
    return executors.InProcess(ns.interface, ns.quiet)


def _finish_suite(ns: argparse.Namespace, results: list[Any], n_cases: int, out_root: Path,
                  interrupted: bool = False) -> int:
    """last_suite.json, report.html / JUnit, the closing line; the exit status."""
    n_pass = sum(r.passed for r in results)
    suite = {"passed": n_pass == len(results) == n_cases, "n_pass": n_pass, "n_fail": len(results) - n_pass,
             "cases": [r.summary() for r in results]}
    if len(results) < n_cases:
        suite["n_not_run"] = n_cases - len(results)
    out_root.mkdir(parents=True, exist_ok=True)
    (out_root / "last_suite.json").write_text(json.dumps(suite, indent=2) + "\n")
    from rig.report.hooks import after_suite

    after_suite(results, out_root, Path(ns.junit) if ns.junit else None)
    if ns.json:
        print(json.dumps(suite))
    else:
        print(f"\n{n_pass} passed, {len(results) - n_pass} failed  (summary: {out_root / 'last_suite.json'})")
    if interrupted:
        raise KeyboardInterrupt
    return 0 if suite["passed"] else 1


def _cmd_list(_ns: argparse.Namespace) -> int:
    from rig.inputs import scenario

    accepted = set(acceptance_set()) if ACCEPTANCE.exists() else set()
    # the top level, then every folder of scenarios (sweeps/ holds sweep files, not scenarios)
    shipped = sorted(SCENARIOS.glob("*.toml"))
    for sub in sorted(p for p in SCENARIOS.iterdir() if p.is_dir() and p.name != "sweeps"):
        shipped += sorted(sub.glob("*.toml"))
    for f in shipped:
        try:
            s = scenario.load(f)
            desc = s.description
        except RigError as exc:
            desc = f"(invalid: {exc})"
        mark = "*" if f.resolve() in accepted else " "
        print(f"{mark} {f.relative_to(REPO)}: {desc}")
    print("(* = in the default acceptance set, scenarios/acceptance.txt)")
    return 0


def _cmd_recover(ns: argparse.Namespace) -> int:
    from rig.record.canlog import read_canlog
    from rig.record.mcapfile import write_mcap

    d = Path(ns.run_dir)
    log = d / "recording.canlog"
    if not log.exists():
        raise RigError(f"{log}: no raw log to recover from")
    frames = read_canlog(log)
    write_mcap(d / "recording.mcap", frames, {"run": {"recovered_from": str(log)}})
    print(f"{d / 'recording.mcap'}: {len(frames)} frames")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rig", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run scenarios over SocketCAN and score them")
    r.add_argument("scenarios", nargs="*", help="scenario TOML files (default: scenarios/acceptance.txt)")
    r.add_argument("--interface", "-i", default="vcan0", help="CAN interface (default vcan0)")
    r.add_argument("--out", default=str(REPO / "runs"), help="folder for recordings and summaries")
    r.add_argument("--mode", choices=("lockstep", "realtime"), help="override the scenarios' mode")
    r.add_argument("--bitrate", type=int, metavar="R",
                   help="run through the bit-timed bus at R bit/s (the gateway; docs/bus.md)")
    r.add_argument("--json", action="store_true", help="print one JSON summary instead of tables")
    r.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    r.add_argument("--junit", help="also write JUnit XML here (one testcase per scenario)")
    r.add_argument("--no-step-done", action="store_true", help="lock-step: the emulator without its "
                   "end-of-answer marker, so a missing feedback costs the sync timeout (docs/controller.md)")
    r.add_argument("--lanes", type=int, metavar="N", help="run the lock-step scenarios N at a time, on "
                   "vcan0, vcan2, ... (1-8; default: 1 natively, 2 in the VM or RIG_VM_LANES); real-time "
                   "ones run alone after them (docs/hil.md \"Lanes\")")
    r.add_argument("--live", type=int, nargs="?", const=8765, metavar="PORT", help="serve the runs as they "
                   "happen over the Foxglove WebSocket protocol on PORT (default 8765; docs/live.md)")
    r.add_argument("--live-host", metavar="ADDR", help="the address --live listens on (default 127.0.0.1)")
    r.add_argument("--live-wait", type=float, metavar="S", help="--live: before the first run, wait up to "
                   "S seconds for a client to subscribe")
    r.add_argument("--no-vm", action="store_true", help="fail instead of using the VM when the kernel "
                   "has no SocketCAN")
    sub.add_parser("list", help="list scenarios")
    rc = sub.add_parser("recover", help="rebuild recording.mcap from recording.canlog")
    rc.add_argument("run_dir")
    v = sub.add_parser("vm", help="run a command inside the vcan VM")
    v.add_argument("command", nargs=argparse.REMAINDER)
    from rig.analysis import options as analysis_options  # only the options: no scipy

    analysis_options.add_parser(sub)
    from rig.report import cli as report_cli

    report_cli.add_parsers(sub)
    from rig.sweep import cli as sweep_cli

    sweep_cli.add_parser(sub)
    from rig.sim import memotables

    memotables.add_parser(sub)
    from rig.identify import options as identify_options  # only the options: no scipy

    identify_options.add_parser(sub)
    from rig.bus import tune

    tune.add_parser(sub)
    from rig.live import load as live_load

    live_load.add_parser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser()
    ns = ap.parse_args(args)
    try:
        if ns.cmd == "run":
            return _cmd_run(ns, args)
        if ns.cmd == "list":
            return _cmd_list(ns)
        if ns.cmd == "recover":
            return _cmd_recover(ns)
        if ns.cmd == "vm":
            from rig.vm import vm

            cmd = ns.command[1:] if ns.command[:1] == ["--"] else ns.command
            return vm.main(["--", *cmd])
        if ns.cmd == "memo-tables":
            from rig.sim import memotables

            return memotables.run(ns)
        if ns.cmd == "analyze":
            from rig.analysis import cli as analysis_cli

            return int(analysis_cli.run(ns))
        from rig.report import cli as report_cli

        if ns.cmd in report_cli.COMMANDS:
            return report_cli.run(ns)
        if ns.cmd == "sweep":
            from rig.sweep import cli as sweep_cli

            return sweep_cli.run(ns)
        if ns.cmd == "identify":
            from rig.identify import cli as identify_cli

            return identify_cli.run(ns)
        if ns.cmd == "tune":
            from rig.bus import tune

            return tune.run(ns)
        if ns.cmd == "load":
            from rig.live import load as live_load

            return live_load.run(ns)
    except KeyboardInterrupt as exc:
        print(f"rig: interrupted{': ' + str(exc) if str(exc) else ''}; processes stopped, recording kept",
              file=sys.stderr)
        return 130
    except RigError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return exc.exit_code
    ap.error(f"unknown command {ns.cmd}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
