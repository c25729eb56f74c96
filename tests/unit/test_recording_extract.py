"""Recording round trip and per-cycle extraction on synthetic bus traffic (no bus needed)."""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np

from protocol import next_sync_counter, protocol
from rig.record.canlog import read_canlog
from rig.record.extract import extract_cycles
from rig.record.mcapfile import Recorder, read_metadata, read_topics

P = protocol()
NODES = (1, 2, 3, 4)
FRAME = struct.Struct("=IB3x8s")


def _cycle_frames(k: int, counter: int, drop_fb: set[int] = frozenset()) -> list[tuple[int, bytes]]:
    out = [(P.sync.frame_id, P.sync.pack(counter))]
    out += [(P.frame_id("reference", n), P.kinds["reference"].pack(0.5 * n, counter)) for n in NODES]
    out += [(P.frame_id("truth", n), P.kinds["truth"].pack(float(k + n), 0.25)) for n in NODES]
    out += [(P.frame_id("feedback", n), P.kinds["feedback"].pack(10 * k + n, 0, counter))
            for n in NODES if n not in drop_fb]
    out += [(P.frame_id("command", n), P.kinds["command"].pack(0.001 * k, counter, 0)) for n in NODES]
    return out


def _bus(cycles: int, drop: dict[int, set[int]] | None = None) -> list[tuple[int, int, bytes, bool]]:
    frames = []
    counter = 1
    t = 0
    for k in range(1, cycles + 1):
        for cid, data in _cycle_frames(k, counter, (drop or {}).get(k, set())):
            t += 1000
            frames.append((t, cid, data, False))
        counter = next_sync_counter(counter)
    return frames


def test_extraction_matches_cycles_across_counter_wrap() -> None:
    d = extract_cycles(_bus(500), NODES)
    assert d.cycles == 500
    k = np.arange(1, 501)
    for c, n in enumerate(NODES):
        assert np.array_equal(d.counts[:, c], 10 * k + n)
        assert np.array_equal(d.w_true_rad_s[:, c], (k + n).astype(float))
        assert np.allclose(d.u_V[:, c], 0.001 * k, atol=1e-12)
        assert np.allclose(d.w_ref_rad_s[:, c], 0.5 * n)
    assert not d.fb_missing.any()


def test_dropped_feedback_keeps_truth_and_holds_counts() -> None:
    d = extract_cycles(_bus(10, drop={4: {2}, 5: {2}}), NODES)
    assert d.fb_missing[3, 1] and d.fb_missing[4, 1] and not d.fb_missing[5, 1]
    assert d.counts[3, 1] == d.counts[4, 1] == d.counts[2, 1] == 32  # held
    assert d.w_true_rad_s[3, 1] == 6.0 and d.w_true_rad_s[4, 1] == 7.0  # truth stays in its cycle


def test_late_feedback_in_the_next_window_lands_in_its_own_cycle() -> None:
    frames = _bus(6)
    # move cycle 3's feedback of node 4 (and its truth) after SYNC(4)
    fb = next(f for f in frames if f[1] == P.frame_id("feedback", 4) and f[2][-1] == 3)
    tr_i = frames.index(fb) - 4  # its truth: 4 truths come right before the 4 feedbacks
    tr = frames[tr_i]
    assert tr[1] == P.frame_id("truth", 4)
    frames.remove(fb)
    frames.remove(tr)
    sync4 = next(i for i, f in enumerate(frames) if f[1] == P.sync.frame_id and f[2] == b"\x04")
    frames[sync4 + 1:sync4 + 1] = [tr, fb]
    d = extract_cycles(frames, NODES)
    assert d.counts[2, 3] == 34 and not d.fb_missing[2, 3]


def test_malformed_and_unknown_frames_are_ignored() -> None:
    frames = _bus(3)
    frames.insert(5, (0, P.frame_id("feedback", 1), b"\x01", False))  # wrong length
    frames.insert(6, (0, 0x123, b"\xde\xad", False))  # unknown id
    frames.insert(7, (0, P.sync.frame_id, b"", False))  # SYNC without counter
    d = extract_cycles(frames, NODES)
    assert d.cycles == 3 and not d.fb_missing.any()


def test_end_of_answer_marker_is_named_and_changes_no_cycle(tmp_path: Path) -> None:
    """StepDone (0x170) after each cycle's feedback: the same arrays as without it, not an unknown
    ID, and its own topic in the MCAP with the counter and the answered nodes."""
    from rig.record.logformats import unknown_ids
    from rig.record.mcapfile import decode, write_mcap

    plain = _bus(6)
    marked = list(plain)
    for i in reversed([i for i, f in enumerate(plain) if f[1] == P.frame_id("feedback", 4)]):
        marked.insert(i + 1, (plain[i][0] + 1, P.step_done.frame_id, bytes((plain[i][2][-1], 0x0F)), False))
    a, b = extract_cycles(plain, NODES), extract_cycles(marked, NODES)
    assert b.cycles == a.cycles == 6 and b.fb_bytes == a.fb_bytes and (b.counts == a.counts).all()
    assert unknown_ids(marked) == {}
    assert decode(P.step_done.frame_id, bytes((7, 0x0D))) == ("step_done", 0, {"counter": 7, "answered": 13})
    assert decode(P.step_done.frame_id, b"\x07") is None  # wrong length: malformed
    write_mcap(tmp_path / "recording.mcap", marked, {"run": {"scenario": "x"}})
    topics = read_topics(tmp_path / "recording.mcap")
    assert len(topics["/step_done"]) == 6


def test_mcap_round_trip_and_canlog_recovery(tmp_path: Path) -> None:
    frames = _bus(20)
    rec = Recorder(tmp_path / "recording.mcap", metadata={"run": {"scenario": "x"}},
                   tx_ids=frozenset(P.frame_id("reference", n) for n in NODES))
    log = tmp_path / "recording.canlog"
    with open(log, "wb") as fh:
        for t, cid, data, _tx in frames:
            fh.write(struct.pack("<q", t) + FRAME.pack(cid, len(data), data.ljust(8, b"\0")))
        fh.write(b"\x00" * 7)  # a partial record, as a kill leaves it
    rec.load_canlog(log)
    assert [(f[1], f[2]) for f in rec.frames] == [(f[1], f[2]) for f in frames]
    rec.finish()
    topics = read_topics(tmp_path / "recording.mcap")
    assert len(topics["/can"]) == len(frames)
    assert len(topics["/sync"]) == 20 and topics["/sync"][-1]["k"] == 20
    assert topics["/ch3/feedback"][0] == {"counts": 13, "status": 0, "sync_counter": 1, "k": 1}
    assert all(m["dir"] == "tx" for m in topics["/can"] if m["id"] == P.frame_id("reference", 2))
    assert read_metadata(tmp_path / "recording.mcap")["run"]["scenario"] == "x"
    assert len(read_canlog(log)) == len(frames)
    # rig recover rebuilds an MCAP from the raw log alone
    (tmp_path / "recording.mcap").unlink()
    r = subprocess.run([sys.executable, "-m", "rig.cli", "recover", str(tmp_path)], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    assert len(read_topics(tmp_path / "recording.mcap")["/sync"]) == 20


def test_reference_outside_the_bus_range_is_a_config_error(tmp_path: Path, c_build: Path) -> None:
    import pytest

    from rig.bus.plan import plan_references
    from rig.errors import ConfigError

    refs = np.zeros((10, 4))
    refs[7, 2] = 450.0  # the DBC carries +-400 rad/s
    # the plan is pure: the bad reference is caught before any process could start
    with pytest.raises(ConfigError, match=r"cycle 8, channel 3"):
        plan_references("x", "vcan0", "lockstep", 0.02, Path("controller_c/config/memo.ini"), refs, tmp_path,
                        node_ids=NODES, controller_bin=c_build / "actuator_controller")


def test_recording_with_the_old_reference_ids_still_reads() -> None:
    """A .canlog from before the references moved (0x300 + node, RPDO2 of the drives) is read."""
    new = _bus(20)
    old = [(t, cid - P.frame_id("reference", 1) + 0x301 if P.classify(cid) == ("reference", cid & 0x7F)
            else cid, data, tx) for t, cid, data, tx in new]
    assert any(0x301 <= f[1] <= 0x304 for f in old) and not any(0x681 <= f[1] <= 0x684 for f in old)
    d_old, d_new = extract_cycles(old, NODES), extract_cycles(new, NODES)
    assert np.array_equal(d_old.w_ref_rad_s, d_new.w_ref_rad_s)
    assert np.allclose(d_new.w_ref_rad_s[:, 1], 1.0)
    # both present: only the new IDs count (a drive's 5-byte RPDO2 is not a reference)
    mixed = new + [(10**9, 0x302, P.kinds["reference"].pack(99.0, 1), False)]
    assert np.array_equal(extract_cycles(mixed, NODES).w_ref_rad_s, d_new.w_ref_rad_s)
    # without the rewrite the old frames are unknown IDs: no references at all
    assert 0x301 not in {P.frame_id("reference", n) for n in NODES} and P.classify(0x301) is None


def test_mcap_messages_are_json_dumps_text_for_every_kind(tmp_path: Path) -> None:
    """write_mcap formats the /can and /malformed JSON itself (speed): it must stay exactly
    json.dumps's text, and the EMCY frames it decodes once must still become /log entries."""
    import json

    from mcap.reader import make_reader

    from rig.record.mcapfile import write_mcap

    frames = [(1_000, 0x080, bytes([1]), False), (2_000, 0x181, struct.pack("<iHB", -5, 7, 1), False),
              (3_000, 0x181, b"\x01\x02", False), (4_000, 0x123, b"\xde\xad", True),
              (5_000, 0x081, struct.pack("<HB5x", 0x8250, 0x11), False), (6_000, 0x080, bytes([2]), False)]
    path = tmp_path / "r.mcap"
    write_mcap(path, frames, {})
    by_topic: dict[str, list[bytes]] = {}
    with open(path, "rb") as fh:
        for _s, chan, msg in make_reader(fh).iter_messages():
            by_topic.setdefault(chan.topic, []).append(msg.data)
    want = [json.dumps({"id": c, "dlc": len(d), "data": d.hex(), "dir": "tx" if tx else "rx"}).encode()
            for _t, c, d, tx in frames]
    assert by_topic["/can"] == want
    assert by_topic["/malformed"] == [want[2], want[3]]
    assert [json.loads(m)["k"] for m in by_topic["/sync"]] == [1, 2]
    logs = [json.loads(m) for m in by_topic["/log"]]
    assert [x["message"] for x in logs] == ["EMCY error code 0x8250, error register 0x11"]
    assert logs[0]["name"] == "node 1"


# -- what each frame of a cycle becomes (rig.record.extract's rules, one at a time) -----------------

def _sync(t: int, counter: int) -> tuple[int, int, bytes, bool]:
    return (t, P.sync.frame_id, P.sync.pack(counter), False)


def _fb(t: int, n: int, counts: int, counter: int) -> tuple[int, int, bytes, bool]:
    return (t, P.frame_id("feedback", n), P.kinds["feedback"].pack(counts, 0, counter), False)


def _cmd(t: int, n: int, volts: float, counter: int) -> tuple[int, int, bytes, bool]:
    return (t, P.frame_id("command", n), P.kinds["command"].pack(volts, counter, 0), False)


def test_fb_bytes_are_each_payload_tagged_with_its_function_code_and_channel() -> None:
    """A cycle's fb_bytes: per frame, the CAN ID's function code (0x180 >> 4 = 0x18 feedback, 0x28
    truth, 0x20 command), the channel index, the payload; truth after the feedback it goes with."""
    fb = P.kinds["feedback"].pack(7, 0, 1)
    tr = P.kinds["truth"].pack(1.5, 0.25)
    cmd = P.kinds["command"].pack(0.5, 1, 0)
    frames = [_sync(1000, 1), (1100, P.frame_id("truth", 2), tr, False),
              (1200, P.frame_id("feedback", 2), fb, False), (1300, P.frame_id("command", 2), cmd, False)]
    d = extract_cycles(frames, NODES)
    assert d.fb_bytes == [bytes([0x18, 1]) + fb + bytes([0x28, 1]) + tr + bytes([0x20, 1]) + cmd]
    c4 = struct.pack("<Hi", 0x0F, 1500)  # cia402 RPDO: controlword + 0x2010 in mV
    d = extract_cycles([_sync(1000, 1), (1100, P.frame_id("command", 3), c4, False)], NODES,
                       drive_profile="cia402")
    assert d.fb_bytes == [bytes([0x20, 2]) + c4] and d.u_V[0, 2] == 1.5


def test_fb_bytes_leave_out_what_docs_architecture_says() -> None:
    """docs/architecture.md "The per-cycle arrays": a repeated Feedback has two entries; no entry for
    a Reference, a channel's second Command, a Truth whose Feedback never came (its values still
    counted), a cia402 RPDO of another length; with E2E the payload without its CRC byte."""
    from protocol import e2e

    fb = P.kinds["feedback"].pack(7, 0, 1)
    cmd, cmd2 = P.kinds["command"].pack(0.5, 1, 0), P.kinds["command"].pack(0.75, 1, 0)
    tr = P.kinds["truth"].pack(1.5, 0.25)
    frames = [_sync(1000, 1), (1100, P.frame_id("reference", 1), P.kinds["reference"].pack(0.5, 1), False),
              (1200, P.frame_id("feedback", 1), fb, False), (1300, P.frame_id("feedback", 1), fb, False),
              (1400, P.frame_id("command", 1), cmd, False), (1500, P.frame_id("command", 1), cmd2, False),
              (1600, P.frame_id("truth", 3), tr, False), _sync(2000, 2),
              (2100, P.frame_id("truth", 3), tr, False)]  # ch 2's second Truth settles the first
    d = extract_cycles(frames, NODES)
    entry = bytes([0x18, 0]) + fb
    assert d.fb_bytes == [entry + entry + bytes([0x20, 0]) + cmd, b""]
    assert [len(entry), len(bytes([0x20, 0]) + cmd)] == [9, 8]
    assert d.w_true_rad_s[0, 2] == 1.5 and d.u_V[0, 0] == 0.5
    cst = struct.pack("<Hh", 0x0F, 300)
    d = extract_cycles([_sync(1000, 1), (1100, P.frame_id("command", 1), cst, False)], NODES,
                       drive_profile="cia402")
    assert d.fb_bytes == [b""]
    fid = P.frame_id("feedback", 2)
    d = extract_cycles([_sync(1000, 1), (1100, fid, e2e.protect(fid, fb), False)], NODES, e2e=True)
    assert d.fb_bytes == [bytes([0x18, 1]) + fb]


def test_the_arrays_types_and_missing_values() -> None:
    d = extract_cycles([_sync(1000, 1), _fb(1100, 1, 5, 1)], NODES)
    assert d.counts.dtype == np.int64 and d.counts.tolist() == [[5, 0, 0, 0]]
    for a in (d.w_true_rad_s, d.a_true_rad_s2, d.u_V, d.w_ref_rad_s):
        assert a.dtype == np.float64 and np.isnan(a).all()
    assert d.fb_missing.tolist() == [[False, True, True, True]] and d.early_frames == 0


def test_a_node_outside_the_list_is_ignored() -> None:
    """Frames of nodes the run does not drive (another rig's, a foreign writer) change no cycle."""
    frames = [_sync(1000, 1), _fb(1100, 9, 5, 1), _cmd(1200, 9, 1.0, 1),
              (1300, P.frame_id("truth", 9), P.kinds["truth"].pack(1.0, 0.0), False), _fb(1400, 1, 3, 1)]
    d = extract_cycles(frames, NODES)
    assert d.cycles == 1 and d.counts.tolist() == [[3, 0, 0, 0]]
    assert d.fb_bytes == [bytes([0x18, 0]) + frames[4][2]]


def test_an_early_command_is_taken_by_its_sync_and_the_first_command_counts() -> None:
    """A command recorded before the SYNC it answers (its counter, sent at or after the SYNC's time)
    goes to that SYNC; one whose SYNC never comes is dropped; a second command of a channel in one
    cycle does not replace the first."""
    frames = [_sync(1000, 1), _cmd(2000, 1, 0.25, 2), _sync(2000, 2), _cmd(2100, 1, 0.75, 2),
              _cmd(2200, 2, 0.5, 9)]
    d = extract_cycles(frames, NODES)
    assert d.cycles == 2 and d.early_frames == 1
    assert np.isnan(d.u_V[0, 0]) and d.u_V[1, 0] == 0.25  # the early one (same time as its SYNC) came first
    assert np.isnan(d.u_V[:, 1]).all()  # counter 9: no such cycle
    early_fb = [_sync(1000, 1), _fb(2000, 2, 44, 2), _sync(2000, 2)]
    d = extract_cycles(early_fb, NODES)
    assert d.early_frames == 1 and d.counts[1, 1] == 44 and not d.fb_missing[1, 1]
    late = [_sync(1000, 1), _fb(1999, 2, 44, 2), _sync(2000, 2)]  # stamped before the SYNC: not its answer
    d = extract_cycles(late, NODES)
    assert d.early_frames == 0 and d.fb_missing[1, 1]


def test_cia402_commands_go_to_the_sync_sent_before_them() -> None:
    """By kernel time: at the SYNC's own time it is that SYNC's; stamped before every SYNC within the
    lookback, the last one recorded; a 4-byte (CST torque) RPDO carries no voltage; the first
    command of a cycle counts."""
    def rpdo(t: int, n: int, mv: int, size: int = 6) -> tuple[int, int, bytes, bool]:
        data = struct.pack("<Hi", 0x0F, mv) if size == 6 else struct.pack("<Hh", 0x0F, mv)
        return (t, P.frame_id("command", n), data, False)

    frames = [_sync(1000, 1), _sync(2000, 2), rpdo(2000, 1, 100), rpdo(2100, 1, 900), rpdo(500, 2, 200),
              rpdo(2200, 3, 300, size=4)]
    d = extract_cycles(frames, NODES, drive_profile="cia402")
    assert np.isnan(d.u_V[0]).all()
    assert d.u_V[1, 0] == 0.1 and d.u_V[1, 1] == 0.2 and np.isnan(d.u_V[1, 2])


def test_an_empty_recording_gives_empty_integer_times() -> None:
    d = extract_cycles([], NODES)
    assert d.cycles == 0 and d.sync_t_ns.dtype == np.int64 and d.counts.shape == (0, 4)


def test_the_last_cycles_truth_stays_when_its_feedback_is_dropped() -> None:
    d = extract_cycles(_bus(5, drop={5: {3}}), NODES)
    assert d.fb_missing[4, 2] and d.w_true_rad_s[4, 2] == 8.0  # truth k + n = 5 + 3, in cycle 5


def test_the_default_lookback_is_three_syncs() -> None:
    """A feedback recorded after SYNC k+2 still finds cycle k; after SYNC k+3 it does not."""
    frames = [_sync(1000, 1), _sync(2000, 2), _sync(3000, 3), _fb(3100, 1, 7, 1), _sync(4000, 4),
              _fb(4100, 2, 9, 1)]
    d = extract_cycles(frames, NODES)
    assert d.counts[0, 0] == 7 and not d.fb_missing[0, 0]
    assert d.fb_missing[0, 1] and (d.counts[:, 1] == 0).all()
