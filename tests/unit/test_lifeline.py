"""RIG_PARENT_PID (controller_c/src/lifeline.h, plant_py/lifeline.py): every child of the harness
arms PR_SET_PDEATHSIG itself, so the harness starts them without a preexec_fn and a harness killed
with SIGKILL still leaves no process behind. Natively: the C programs' sockets go through the
fakecan shim, the emulator is on python-can's virtual bus."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.unit
PLANT = [sys.executable, "-m", "plant_py", "--interface", "t", "--bustype", "virtual"]


def _programs(c_build: Path) -> dict[str, list[str]]:
    return {"actuator_controller": [str(c_build / "actuator_controller"), "--help"],
            "rig_host": [str(c_build / "rig_host"), "--help"],
            "gateway": [str(c_build / "gateway"), "--help"],
            "plant_py": [*PLANT, "--help"]}


def _run(cmd: list[str], value: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, env={**os.environ, "RIG_PARENT_PID": value}, capture_output=True, text=True,
                          cwd=REPO, timeout=60)


def test_a_child_whose_parent_is_gone_exits_at_once_and_a_bad_value_is_exit_2(c_build: Path) -> None:
    for name, cmd in _programs(c_build).items():
        ok = _run(cmd, str(os.getpid()))  # this test is the parent: the program goes on (--help: 0)
        assert ok.returncode == 0, (name, ok.stderr)
        gone = _run(cmd, "1")  # not our parent: as if the harness died before the prctl
        assert gone.returncode == 1, (name, gone)
        assert "parent process 1 (RIG_PARENT_PID) is gone" in gone.stderr, (name, gone)
        bad = _run(cmd, "12x")
        assert bad.returncode == 2 and "RIG_PARENT_PID=12x: a process ID expected" in bad.stderr, (name, bad)


_HARNESS = f"PLANT = {PLANT!r}\n" + r"""
import json, os, socket, sys, time
from pathlib import Path
from rig.bus.execute import Processes, _start, _start_host
from rig.bus.plan import plan_case
from rig.inputs.case import load_case

out = Path(sys.argv[1])
srv = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
srv.bind(str(out / "bus.sock"))
srv.listen(8)  # never accepted: the programs connect and wait for frames that never come
os.environ.update(LD_PRELOAD=sys.argv[2], FAKECAN_SOCKET=str(out / "bus.sock"), FAKECAN_IFACE="fakecan0")
plan = plan_case(load_case(Path("scenarios/nominal_wr1.toml")), "fakecan0", out / "run", "lockstep")
plan.out_dir.mkdir(parents=True)
procs = Processes()
_start_host(plan, procs)  # returns once rig_host printed READY
procs.plant = _start(PLANT + ["--stats-json", str(out / "plant.json")], out / "plant.log", procs)
procs.controller = _start(plan.controller_cmd(), out / "controller.log", procs)
print(json.dumps([p.pid for p in (procs.host, procs.plant, procs.controller)]), flush=True)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended
    except FileNotFoundError:
        return False


def test_a_harness_killed_with_sigkill_leaves_no_process_behind(c_build: Path, tmp_path: Path) -> None:
    cmd = [sys.executable, "-c", _HARNESS, str(tmp_path), str(c_build / "libfakecan.so")]
    harness = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=REPO,
                               env={**os.environ, "PYTHONPATH": str(REPO)})
    pids: list[int] = []
    try:
        assert harness.stdout is not None
        pids = json.loads(harness.stdout.readline())
        assert len(pids) == 3 and all(_alive(p) for p in pids)
        deadline = time.monotonic() + 60  # the emulator has armed its lifeline once it has started up
        while "plant_py: nodes" not in (tmp_path / "plant.log").read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        assert all(_alive(p) for p in pids), "a child died before the harness"
        harness.send_signal(signal.SIGKILL)
        harness.wait(10)
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.05)
        left = [p for p in pids if _alive(p)]
        assert not left, f"stray processes after the harness was SIGKILLed: {left}"
    finally:
        if harness.poll() is None:
            harness.kill()
            harness.wait()
        for p in pids:
            if _alive(p):
                os.kill(p, signal.SIGKILL)
