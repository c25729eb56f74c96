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


def test_a_bus_recording_becomes_a_candump_log_python_can_reads(nominal_lockstep: ScenarioResult,
                                                                tmp_path: Path) -> None:
    """A real bus run's recording, as `rig run` turns it into recording.log (candump -L), read back
    by python-can's own reader: the same frames in the same order. (The figures come from the same
    frames natively: tests/unit/test_report.py; in the VM `rig run` makes both on the host.)"""
    from rig.record.logformats import write_log
    from rig.report.data import read_frames

    frames, _meta, src, notes = read_frames(nominal_lockstep.out_dir)
    assert src in ("recording.canlog", "recording.mcap") and not notes, (src, notes)
    log = tmp_path / "recording.log"
    assert write_log(log, frames) == len(frames) > nominal_lockstep.cycles_expected * 8
    back = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(log))]
    assert back == [(f[1], bytes(f[2])) for f in frames]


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
