#!/usr/bin/env python3
"""Is the unit tier deterministic? Run it the four ways of docs/testing.md and count.

    python3 scripts/determinism.py alone|file|tier|load|all [--repeat 5] [-m unit] [--json OUT]

* ``alone``: every test in a process of its own (the plugin ``scripts/forkeach.py``: each test runs
  in a fork of a parent that has only collected, so no other test's fixtures, files or state
  reach it);
* ``file``: each test file in its own pytest process;
* ``tier``: the whole tier in one process;
* ``load``: the whole tier pinned to CPU 0 beside two busy loops on the same CPU.

Each run's verdicts are read from pytest's JUnit XML, so a crash of the run itself (no XML) is an
error, not a pass. Prints one line per run (passed, failed, errors, skipped, seconds) and every
failing test id; exits 1 if any run had a failure or error. Not part of test.sh (an hour for
``all --repeat 5`` on two cores); never beside a timing measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WAYS = ("alone", "file", "tier", "load")
BUSY_LOOP = "while :; do :; done"


@dataclass
class Count:
    passed: int = 0
    failed: int = 0
    errors: int = 0
    skipped: int = 0
    seconds: float = 0.0
    failures: list[str] = field(default_factory=list)

    def add(self, other: Count) -> None:
        self.passed += other.passed
        self.failed += other.failed
        self.errors += other.errors
        self.skipped += other.skipped
        self.failures += other.failures


def read_junit(path: Path) -> Count:
    """Count the verdicts of one pytest JUnit file; a missing or empty file is one error."""
    c = Count()
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        c.errors = 1
        c.failures.append(f"<no JUnit report: {e}>")
        return c
    for case in root.iter("testcase"):
        name = f"{case.get('classname', '')}::{case.get('name', '')}"
        tags = {child.tag: child for child in case}
        # the verdict's message (first line, short) beside the name: a failure seen once under load
        # must say why without a rerun
        bad = tags.get("failure", tags.get("error"))
        why = "" if bad is None else (bad.get("message") or "").strip().splitlines()[:1]
        label = f"{name}: {why[0][:300]}" if why else name
        if "failure" in tags:
            c.failed += 1
            c.failures.append(label)
        elif "error" in tags:
            c.errors += 1
            c.failures.append(label)
        elif "skipped" in tags:
            c.skipped += 1
        else:
            c.passed += 1
    return c


def pytest(args: list[str], marker: str, prefix: list[str] | None = None) -> Count:
    """One pytest process; its JUnit XML is the verdict."""
    with tempfile.TemporaryDirectory() as tmp:
        xml = Path(tmp) / "junit.xml"
        cmd = [*(prefix or []), sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
               "-m", marker, f"--junitxml={xml}", *args]
        env = dict(os.environ)
        paths = (str(ROOT / "scripts"), env.get("PYTHONPATH", ""))
        env["PYTHONPATH"] = os.pathsep.join(p for p in paths if p)
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True, env=env)
        try:
            proc.wait()
        finally:
            if proc.poll() is None:  # interrupted: end the run and its children
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        return read_junit(xml)


def test_files(marker: str) -> list[str]:
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
                          "-m", marker], cwd=ROOT, capture_output=True, text=True, check=False).stdout
    return sorted({line.split("::", 1)[0] for line in out.splitlines() if "::" in line})


def run_way(way: str, marker: str) -> Count:
    t0 = time.monotonic()
    if way == "alone":
        c = pytest(["-p", "forkeach"], marker)
    elif way == "file":
        c = Count()
        for f in test_files(marker):
            c.add(pytest([f], marker))
    elif way == "tier":
        c = pytest([], marker)
    else:  # load: two busy loops share CPU 0 with the tier
        loops = [subprocess.Popen(["nice", "-n", "19", "taskset", "-c", "0", "sh", "-c", BUSY_LOOP])
                 for _ in range(2)]
        try:
            c = pytest([], marker, prefix=["taskset", "-c", "0"])
        finally:
            for p in loops:
                p.kill()
                p.wait()
    c.seconds = time.monotonic() - t0
    return c


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("way", choices=(*WAYS, "all"))
    ap.add_argument("--repeat", type=int, default=5, help="runs per way (default 5)")
    ap.add_argument("-m", dest="marker", default="unit", help='pytest marker expression (default "unit")')
    ap.add_argument("--json", type=Path, help="write every run's counts here")
    a = ap.parse_args(argv)
    if a.repeat < 1:
        ap.error("--repeat must be at least 1")
    ways = WAYS if a.way == "all" else (a.way,)
    results: dict[str, list[dict]] = {w: [] for w in ways}
    bad = False
    for w in ways:
        for i in range(a.repeat):
            c = run_way(w, a.marker)
            results[w].append(asdict(c))
            bad |= bool(c.failed or c.errors)
            print(f"{w:5} run {i + 1}/{a.repeat}: {c.passed} passed, {c.failed} failed, {c.errors} errors, "
                  f"{c.skipped} skipped in {c.seconds:.0f} s", flush=True)
            for name in c.failures:
                print(f"      {name}", flush=True)
            if a.json:
                a.json.write_text(json.dumps(results, indent=1) + "\n")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
