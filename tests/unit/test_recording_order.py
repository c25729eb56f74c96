"""A recording whose order is not the send order (docs/hil.md "The recording's order").

rig_host's recording socket can get a drive's Truth(k)/Feedback(k) and the host's Reference(k)
before the controller's SYNC(k) they answer (Linux delivers each sender's frames from that sender's
CPU; under load in the VM the CPU delivering SYNC(k) can be held between the drive's socket and the
recorder's). The frames keep their kernel times (stamped at send, after the SYNC's). Before the fix
the extraction dropped those frames: that cycle's counts were held from the cycle before (one
cycle's motion, on every channel) and its truth was missing, so the channel was scored from the
encoder and failed R_ẇ: the three HIL comparisons that failed only under load. These tests build
that recording deterministically, from the one-process simulation's traffic (rig.report.synth).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from protocol import protocol
from rig.inputs.case import load_case
from rig.record.canlog import Frame
from rig.record.extract import extract_cycles
from rig.record.order import early_frames, format_frames, inversions, sender, window
from rig.report.synth import sim_frames
from rig.score.result import score_cycles

REPO = Path(__file__).resolve().parents[2]
SCN = REPO / "scenarios" / "nominal_wr1.toml"
NODES = (1, 2, 3, 4)
P = protocol()


@cache
def _nominal() -> tuple[Frame, ...]:
    from rig.sim.closedloop import simulate

    case = load_case(SCN)
    return tuple(sim_frames(case.scenario, simulate(case.scenario, law="c", wire=True)))


def _sync_at(frames: list[Frame], cycle: int) -> int:
    """Position of SYNC(cycle), 1-based; the end of the recording after the last one."""
    syncs = [i for i, f in enumerate(frames) if f[1] == P.sync.frame_id]
    return syncs[cycle - 1] if cycle <= len(syncs) else len(frames)


def _answers_first(frames: list[Frame], cycle: int, kinds: tuple[str, ...]) -> list[Frame]:
    """The recording with cycle's frames of these kinds moved before its SYNC (their times kept)."""
    out = list(frames)
    s = _sync_at(out, cycle)
    e = _sync_at(out, cycle + 1)
    ids = {P.frame_id(k, n) for k in kinds for n in NODES}
    moved = [f for f in out[s + 1:e] if f[1] in ids]
    rest = [f for f in out[s + 1:e] if f[1] not in ids]
    out[s:e] = moved + [out[s]] + rest
    return out


def _same(a: object, b: object) -> None:
    for f in ("counts", "w_true_rad_s", "a_true_rad_s2", "u_V", "w_ref_rad_s", "fb_missing", "sync_t_ns"):
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=f != "fb_missing" and f != "counts"), f
    assert a.fb_bytes == b.fb_bytes  # type: ignore[attr-defined]


@pytest.mark.parametrize("kinds", [("truth", "feedback"), ("reference",), ("reference", "truth", "feedback")])
def test_frames_recorded_before_their_sync_go_to_its_cycle(kinds: tuple[str, ...]) -> None:
    """The gateway run's failure: cycle 144, every channel. Same arrays and scores as in order."""
    good = list(_nominal())
    bad = _answers_first(good, 144, kinds)
    counted = 4 * len(set(kinds) - {"truth"})  # truth has no counter: it goes with its feedback
    assert bad != good and len(early_frames(bad)) == counted and not early_frames(good)
    a, b = extract_cycles(good, NODES), extract_cycles(bad, NODES)
    _same(a, b)
    assert a.early_frames == 0 and b.early_frames == counted
    case = load_case(SCN)
    assert [c.score for c in score_cycles(case, a)] == [c.score for c in score_cycles(case, b)]
    assert all(c.source == "truth" for c in score_cycles(case, b))


def test_the_first_cycle_and_many_cycles_at_once() -> None:
    good = list(_nominal())
    bad = good
    for k in (1, 2, 3, 100, 240, 241, 318):  # the first SYNC, the counter's wrap, the last cycle
        bad = _answers_first(bad, k, ("reference", "truth", "feedback"))
    _same(extract_cycles(good, NODES), extract_cycles(bad, NODES))


def test_a_frame_sent_before_the_sync_is_not_taken_for_it() -> None:
    """A stale frame that happens to carry the next counter (a corrupted byte) stays unmatched, as
    before: only frames sent at or after the SYNC answer it."""
    good = list(_nominal())
    s = _sync_at(good, 50)
    ctr = good[s][2][0]
    fb = P.kinds["feedback"]
    stray = (good[s][0] - 1, P.frame_id("feedback", 2), fb.pack(123456, 0, ctr), False)
    bad = good[:s] + [stray] + good[s:]
    a, b = extract_cycles(good, NODES), extract_cycles(bad, NODES)
    _same(a, b)
    assert b.early_frames == 0 and not early_frames(bad)


def test_a_cia402_command_recorded_after_the_next_sync_keeps_its_cycle() -> None:
    """cia402 RPDOs have no counter: the SYNC sent before them by kernel time, not the last recorded."""
    t0 = 1_000_000
    frames: list[Frame] = []
    for k in range(1, 5):
        t = t0 + k * 20_000
        frames.append((t, P.sync.frame_id, bytes([k]), False))
        frames += [(t + 100 + n, P.frame_id("feedback", n), P.kinds["feedback"].pack(k * 10 + n, 0, k), False)
                   for n in NODES]
        frames += [(t + 200 + n, P.frame_id("command", n), (0x0F).to_bytes(2, "little")
                    + (1000 * k + n).to_bytes(4, "little", signed=True), False) for n in NODES]
    a = extract_cycles(frames, NODES, drive_profile="cia402")
    s3 = _sync_at(frames, 3)
    late = [f for f in frames[s3 - 4:s3]]  # cycle 2's commands, recorded after SYNC(3)
    reordered = frames[:s3 - 4] + [frames[s3]] + late + frames[s3 + 1:]
    b = extract_cycles(reordered, NODES, drive_profile="cia402")
    assert np.array_equal(a.u_V, b.u_V, equal_nan=True)
    assert b.u_V[1, 0] == pytest.approx(2.001) and b.u_V[2, 0] == pytest.approx(3.001)


def test_the_diagnostics_name_the_place() -> None:
    bad = _answers_first(list(_nominal()), 144, ("truth", "feedback"))
    early = early_frames(bad)
    assert {e.cycle for e in early} == {144} and all(e.t_ns >= e.sync_t_ns for e in early)
    assert _sync_at(bad, 144) in inversions(bad)  # the SYNC recorded after frames stamped after it
    lo, hi = window(bad, 144)
    text = format_frames(bad, lo, hi, frozenset(e.index for e in early))
    assert text.count("<") == 4 and "controller" in text and "drive 3" in text and "rig_host" in text
    assert sender(0x080) == "controller" and sender(0x183) == "drive 3" and sender(0x681) == "rig_host"
    assert sender(0x383) == "drive 3" and sender(0x202) == "controller" and sender(0x701) == "node 1"


def _result(tmp_path: Path, name: str, frames: list[Frame], data: object) -> object:
    from rig.report.synth import write_canlog
    from rig.score.result import ScenarioResult

    write_canlog(tmp_path / name / "recording.canlog", frames)
    return ScenarioResult(name=name, path=SCN, out_dir=tmp_path / name, mode="lockstep", cycles_expected=318,
                          cycles_done=318, wall_s=0.0, channels=[], error=None, controller_stats=None,
                          plant_stats=None, data=data)


def test_a_failed_lockstep_comparison_names_the_cycle_and_shows_both_recordings(tmp_path: Path) -> None:
    """tests/lockstep_diff.py, as the HIL equality tests use it: on the recording of the failure (the
    old extraction's arrays for the reordered run), the message names cycle 144 and marks the frames."""
    from tests.lockstep_diff import assert_same_runs, first_difference

    good = list(_nominal())
    bad = _answers_first(good, 144, ("truth", "feedback"))
    a = _result(tmp_path, "a", good, extract_cycles(good, NODES))
    d_bad = extract_cycles(bad, NODES)
    d_bad.counts[143] = d_bad.counts[142]  # what the extraction made of it before the fix
    b = _result(tmp_path, "b", bad, d_bad)
    assert first_difference(a.data, b.data) == (143, "counts")  # type: ignore[attr-defined]
    with pytest.raises(AssertionError) as e:
        assert_same_runs(a, b, labels=("direct", "gateway"))  # type: ignore[arg-type]
    msg = str(e.value)
    print(msg)
    assert "differ first at cycle 144 (row 143) in counts" in msg
    assert "gateway" in msg and "recorded before the SYNC they answer: 4" in msg and "cycles [144]" in msg
    assert msg.count("<") == 4 and "drive 4" in msg and "controller" in msg
    assert_same_runs(a, a)  # equal runs: no error
