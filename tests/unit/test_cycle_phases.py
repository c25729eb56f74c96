"""rig.record.order.cycle_phases (bench/bench_lockstep.py --phases) and bench_guest_costs' frame mix."""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path

import pytest

from protocol import protocol
from rig.record.canlog import Frame
from rig.record.order import cycle_phases

REPO = Path(__file__).resolve().parents[2]
P = protocol()
SYNC = P.sync.frame_id


def _f(t_us: float, cid: int, data: bytes = b"\x00" * 8) -> Frame:
    return (int(t_us * 1000), cid, data, False)


def _cycle(t0_us: float, k: int) -> list[Frame]:
    """SYNC(k) at t0, Truth 1-2 at +50/+60, Feedback 1-2 at +70/+90, StepDone +95, Reference 1 at
    +40, Commands at +300/+320."""
    return [_f(t0_us, SYNC, bytes([k])), _f(t0_us + 40, P.frame_id("reference", 1)),
            _f(t0_us + 50, P.frame_id("truth", 1)), _f(t0_us + 60, P.frame_id("truth", 2)),
            _f(t0_us + 70, P.frame_id("feedback", 1)), _f(t0_us + 90, P.frame_id("feedback", 2)),
            _f(t0_us + 95, P.step_done.frame_id, bytes([k])),
            _f(t0_us + 300, P.frame_id("command", 1)), _f(t0_us + 320, P.frame_id("command", 2))]


def test_phases_are_offsets_from_their_own_sync() -> None:
    frames = _cycle(1000, 1) + _cycle(1500, 2) + _cycle(2200, 3)
    ph = cycle_phases(frames)
    assert ph["next_sync"] == [500, 700]  # the last SYNC closes no cycle
    assert ph["truth.first"] == [50, 50] and ph["truth.last"] == [60, 60]
    assert ph["feedback.first"] == [70, 70] and ph["feedback.last"] == [90, 90]
    assert ph["reference.first"] == ph["reference.last"] == [40, 40]
    assert ph["step_done.first"] == [95, 95]
    assert ph["command.first"] == [300, 300] and ph["command.last"] == [320, 320]
    assert "sync.first" not in ph and "heartbeat.first" not in ph


def test_phases_follow_kernel_time_not_recording_order() -> None:
    """A Feedback recorded before its SYNC (docs/hil.md "The recording's order") but stamped after
    it belongs to that SYNC's cycle; heartbeats and SYNCs without a counter are no phase."""
    frames = _cycle(1000, 1) + _cycle(1500, 2) + _cycle(2200, 3)
    fb = next(i for i, f in enumerate(frames) if f[1] == P.frame_id("feedback", 1) and f[0] > 1500_000)
    s2 = next(i for i, f in enumerate(frames) if f[1] == SYNC and f[2] == b"\x02")
    moved = frames[:s2] + [frames[fb]] + frames[s2:fb] + frames[fb + 1:]
    moved.insert(3, _f(1010, P.frame_id("heartbeat", 1), b"\x05"))
    moved.insert(5, _f(1020, SYNC, b""))  # a SYNC without counter: not a cycle boundary
    assert cycle_phases(moved) == cycle_phases(frames)


def test_a_missing_kind_is_absent_from_that_cycle_only() -> None:
    one = [f for f in _cycle(1000, 1) if f[1] != P.step_done.frame_id]
    ph = cycle_phases(one + _cycle(1500, 2) + _cycle(2200, 3))
    assert ph["step_done.first"] == [95] and len(ph["feedback.first"]) == 2
    assert cycle_phases([]) == {"next_sync": []}


@pytest.fixture(scope="module")
def frames_model() -> dict[str, tuple[int, int]]:
    sys.path.insert(0, str(REPO / "bench"))
    from bench_guest_costs import FRAMES

    return dict(FRAMES)


def test_the_cost_models_frame_mix_is_the_simulated_cycle(frames_model: dict[str, tuple[int, int]]) -> None:
    """The frames bench_guest_costs prices per cycle are those of nominal_wr1's wire traffic (the
    one-process simulation has no StepDone: the HIL test checks that one on the bus)."""
    from rig.inputs.case import load_case
    from rig.report.synth import sim_frames
    from rig.sim.closedloop import simulate

    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    frames = sim_frames(case.scenario, simulate(case.scenario, law="c", wire=True))
    kinds = Counter((P.classify(f[1]) or ("?",))[0] for f in frames)
    cycles = kinds["sync"]
    names = {"SYNC": "sync", "Command": "command", "Truth": "truth", "Feedback": "feedback",
             "Reference": "reference"}
    for name, kind in names.items():
        assert kinds[kind] == frames_model[name][0] * cycles, name
    assert set(frames_model) == set(names) | {"StepDone"}
    assert sum(n for n, _ in frames_model.values()) == 18
    assert sum(n * rx for n, rx in frames_model.values()) == 33


def test_the_cycle_estimate_is_the_sum_of_its_frames() -> None:
    sys.path.insert(0, str(REPO / "bench"))
    from bench_guest_costs import cycle_us, parse

    v = parse("can_send_rx1_us 10\ncan_send_rx2_us 20\ncan_send_rx3_us 30\ncan_recv_us 1\nnoise x\n")
    # 1 SYNC at 30 + 4 Truth at 10 + 13 others at 20, and 33 receptions at 1
    assert cycle_us(v) == pytest.approx(30 + 40 + 260 + 33)
    assert cycle_us({"syscall_us": 1.0}) is None
