"""HIL: replay the emulator's side of a lock-step recording to the real C controller over vcan;
its commands must equal the recorded ones, cycle for cycle (not runnable without SocketCAN)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import can
import pytest

from rig.record.canlog import read_canlog
from rig.report.replay import compare_commands, replay
from rig.score.result import ScenarioResult

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.usefixtures("no_strays")


def test_run_writes_candump_log_and_figures(nominal_lockstep: ScenarioResult) -> None:
    """A real bus run's folder gets its candump log and figures. Inside the VM the runner leaves
    them to the host (rig.vmrun makes them there, natively): run_artifacts is what both call."""
    from rig.report.hooks import run_artifacts

    res = nominal_lockstep
    assert res.error is None
    run_artifacts(res.out_dir)
    assert (res.out_dir / "recording.log").is_file()
    assert can.LogReader(str(res.out_dir / "recording.log")) is not None
    assert sorted(p.name for p in res.out_dir.glob("fig_ch*.png")) == [f"fig_ch{n}.png" for n in range(1, 5)]


def test_replayed_drives_give_the_recorded_commands(vcan: str, c_build: Path,
                                                    nominal_lockstep: ScenarioResult) -> None:
    res = nominal_lockstep
    assert res.error is None
    frames = read_canlog(res.out_dir / "recording.canlog")
    cycles = res.cycles_expected
    ctrl = subprocess.Popen([str(c_build / "actuator_controller"), "--config",
                             str(REPO / "controller_c" / "config" / "memo.ini"), "--interface", vcan,
                             "--mode", "lockstep", "--cycles", str(cycles)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    sent: list[tuple[int, int, bytes, bool]] = []
    try:
        with can.Bus(interface="socketcan", channel=vcan) as bus:
            out = replay(bus, frames, frozenset({"drives", "host"}), "sync", timeout_s=20.0, sent_log=sent)
    finally:
        try:
            ctrl.wait(30)
        except subprocess.TimeoutExpired:
            ctrl.kill()
            ctrl.wait()
    assert out.cycles_played == cycles, out
    cmp = compare_commands(frames, out.bus_frames(sent))
    assert cmp.cycles == cycles and cmp.identical, "\n".join(cmp.lines())
