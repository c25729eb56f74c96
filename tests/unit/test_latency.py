"""The latency chain (rig.score.latency) on synthetic recordings with known timing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from protocol import next_sync_counter, protocol
from rig.report.html import write_html
from rig.report.latency_html import latency_table
from rig.score.latency import chain_latency, figures_us, latency_lines, sync_grid_skips, sync_lateness_ns

P = protocol()
NODES = (1, 2, 3, 4)
DT_NS = 20_000_000


def _bus(cycles: int, fb_us: float = 1500.0, cmd_us: float = 3000.0, late_fb: tuple[int, int] | None = None,
         drop_fb: tuple[int, int] | None = None, late_cmd: tuple[int, int] | None = None,
         late_sync: int | None = None) -> list[tuple[int, int, bytes, bool]]:
    """A real-time-like bus: SYNC every 20 ms (SYNC late_sync 12 ms late), feedback of channel c at
    fb_us + 100 c, commands at cmd_us; late_fb = (k, ch): that feedback after the command;
    late_cmd: that command after the next SYNC."""
    frames: list[tuple[int, int, bytes, bool]] = []
    counter = 1
    deferred: list[tuple[int, int, bytes, bool]] = []
    for k in range(1, cycles + 1):
        t0 = (k - 1) * DT_NS + (12_000_000 if k == late_sync else 0)
        frames += deferred
        deferred = []
        frames.append((t0, P.sync.frame_id, P.sync.pack(counter), False))
        late = []
        for c, n in enumerate(NODES):
            fb = (t0 + int(1e3 * (fb_us + 100 * c)), P.frame_id("feedback", n),
                  P.kinds["feedback"].pack(k, 0, counter), False)
            if (k, c) == drop_fb:
                continue
            (late if (k, c) == late_fb else frames).append(fb)
        for c, n in enumerate(NODES):
            cmd = (t0 + int(1e3 * cmd_us), P.frame_id("command", n), P.kinds["command"].pack(0.0, counter, 0),
                   False)
            if (k, c) == late_cmd:
                deferred.append((t0 + DT_NS + 1000, *cmd[1:]))
            else:
                frames.append(cmd)
        frames += [(t0 + int(1e3 * cmd_us) + 500, *f[1:]) for f in late]
        counter = next_sync_counter(counter)
    return sorted(frames, key=lambda f: f[0])


def test_clean_run_has_the_known_latencies() -> None:
    lat = chain_latency(_bus(300), NODES, 0.02, "realtime")
    assert lat["cycles"] == 300
    assert lat["sync_period_us"]["p50"] == 20000.0 and lat["sync_period_us"]["max"] == 20000.0
    assert lat["sync_to_last_feedback_us"]["max"] == 1800.0
    for c, ch in enumerate(lat["channels"]):
        assert ch["sync_to_feedback_us"] == {"n": 300, "p50": 1500.0 + 100 * c, "p99": 1500.0 + 100 * c,
                                             "max": 1500.0 + 100 * c}
        assert ch["sync_to_command_us"]["p99"] == 3000.0
        assert ch["sync_to_applied_us"] == {"n": 299, "p50": 20000.0, "p99": 20000.0, "max": 20000.0}
        assert (ch["feedback_late"], ch["feedback_missing"], ch["command_late"], ch["command_missing"]) == \
            (0, 0, 0, 0)
    assert lat["late_syncs"] == 0 and lat["sync_lateness_us"]["max"] == 0.0


def test_late_and_missing_frames_are_counted_on_their_channel() -> None:
    lat = chain_latency(_bus(50, late_fb=(10, 1), drop_fb=(20, 2), late_cmd=(30, 3), late_sync=40), NODES,
                        0.02, "realtime")
    ch = lat["channels"]
    assert [c["feedback_late"] for c in ch] == [0, 1, 0, 0]
    assert [c["feedback_missing"] for c in ch] == [0, 0, 1, 0]
    assert [c["command_late"] for c in ch] == [0, 0, 0, 1]
    assert ch[3]["sync_to_applied_us"]["n"] == 48  # the late one and the last cycle have none
    assert lat["late_syncs"] == 1 and lat["sync_lateness_us"]["max"] == 12000.0
    assert lat["sync_period_us"]["max"] == 32000.0
    assert ch[1]["sync_to_feedback_us"]["max"] == 3000.5  # the late feedback: after the command
    text = "\n".join(latency_lines(lat))
    assert "late SYNCs 1" in text and "SYNC->feedback" in text


def test_lockstep_reports_no_sync_lateness() -> None:
    lat = chain_latency(_bus(20), NODES, 0.02, "lockstep")
    assert "sync_lateness_us" not in lat and "late_syncs" not in lat


def test_figures_nearest_rank_and_empty() -> None:
    assert figures_us([]) == {"n": 0, "p50": None, "p99": None, "max": None}
    v = np.arange(1, 101) * 1000.0
    assert figures_us(v) == {"n": 100, "p50": 50.0, "p99": 99.0, "max": 100.0}
    assert figures_us([np.nan, 2000.0]) == {"n": 1, "p50": 2.0, "p99": 2.0, "max": 2.0}


def test_sync_lateness_is_offset_free_and_skips_are_counted() -> None:
    t = np.array([5, 20_000_105, 40_000_005, 60_003_005], dtype=np.int64)
    assert list(sync_lateness_ns(t, 0.02)) == [0.0, 100.0, 0.0, 3000.0]
    assert sync_grid_skips(t, 0.02) == 0
    # a wake-up 47 ms late: grid points 3 and 4 skipped, SYNC on point 5, 7 ms late; then on time
    t = np.array([1000, 20_001_000, 100_001_000 + 7_000_000 - 20_000_000, 100_001_000], dtype=np.int64)
    assert list(sync_lateness_ns(t, 0.02)) == [0.0, 0.0, 7_000_000.0, 0.0]
    assert sync_grid_skips(t, 0.02) == 2


def test_html_report_shows_the_latency_table(tmp_path: Path) -> None:
    lat = chain_latency(_bus(50, drop_fb=(20, 2)), NODES, 0.02, "realtime",
                        controller_stats={"overruns": 3, "late_feedback": [0, 0, 0, 0],
                                          "rt": {"fifo": 80, "mlock": True, "cpu": -1, "missing": ""}},
                        plant_stats={"missing_commands": [0, 0, 1, 0],
                                     "rt": {"fifo": 0, "mlock": False, "cpu": -1,
                                            "missing": "SCHED_FIFO 80 (x)"}})
    case = {"scenario": "rt", "passed": True, "channels": [], "latency": lat}
    page = write_html([case], tmp_path / "report.html").read_text()
    assert "<table class='latency'>" in page and "SYNC &rarr; feedback ms" in page
    assert "<td>1.70</td>" in page  # channel 3's feedback at 1.7 ms
    assert "late SYNCs 0" in page and "controller timer overruns 3" in page
    assert "controller: SCHED_FIFO 80, mlockall" in page
    assert "plant: normal scheduling (could not get: SCHED_FIFO" in page
    assert latency_table(None) == ""


def test_only_well_formed_frames_of_the_nodes_count() -> None:
    """A SYNC of another length is no SYNC, and the frames after it still count; a feedback or a
    command of another length (malformed) or of an ID not among the nodes' is not theirs; with E2E
    the frames are one byte longer (the CRC after the DBC layout)."""
    frames = _bus(5)
    odd_sync = [(frames[0][0] - 10, P.sync.frame_id, b"", False)]
    t_fb = next(f for f in frames if f[1] == P.frame_id("feedback", 1))
    foreign = [(t_fb[0] - 5, 0x7F0, t_fb[2], False),  # the feedback's bytes under another ID
               (t_fb[0] - 4, t_fb[1], t_fb[2] + b"\0", False)]  # and one byte too long
    lat = chain_latency(sorted(odd_sync + foreign + frames, key=lambda f: f[0]), NODES, 0.02, "lockstep")
    assert lat["cycles"] == 5
    assert lat["channels"][0]["sync_to_feedback_us"] == {"n": 5, "p50": 1500.0, "p99": 1500.0, "max": 1500.0}
    e2e = [(t, cid, data + b"\xAA", tx) if cid != P.sync.frame_id else (t, cid, data, tx)
           for t, cid, data, tx in frames]
    on = chain_latency(e2e, NODES, 0.02, "lockstep", e2e=True)
    plain = chain_latency(frames, NODES, 0.02, "lockstep")
    assert on["channels"] == plain["channels"]
    off = chain_latency(frames, NODES, 0.02, "lockstep", e2e=True)  # no CRC byte: none is theirs
    assert [c["feedback_missing"] for c in off["channels"]] == [5] * 4
    assert [c["sync_to_command_us"]["n"] for c in off["channels"]] == [0] * 4


def test_a_late_frame_finds_its_cycle_among_the_last_three() -> None:
    frames = _bus(6)
    fb1 = next(f for f in frames if f[1] == P.frame_id("feedback", 1))  # Feedback(1) of node 1
    rest = [f for f in frames if f is not fb1]
    syncs = [f[0] for f in frames if f[1] == P.sync.frame_id]
    at3 = sorted(rest + [(syncs[2] + 10_000, *fb1[1:])], key=lambda f: f[0])  # after SYNC(3): placed
    lat = chain_latency(at3, NODES, 0.02, "lockstep")
    assert lat["channels"][0]["feedback_missing"] == 0
    assert lat["channels"][0]["sync_to_feedback_us"]["max"] == (syncs[2] + 10_000 - syncs[0]) / 1e3
    at4 = sorted(rest + [(syncs[3] + 10_000, *fb1[1:])], key=lambda f: f[0])  # after SYNC(4): too old
    assert chain_latency(at4, NODES, 0.02, "lockstep")["channels"][0]["feedback_missing"] == 1


def test_figures_are_rounded_to_a_tenth_of_a_microsecond() -> None:
    assert figures_us([1_234_567.0]) == {"n": 1, "p50": 1234.6, "p99": 1234.6, "max": 1234.6}
    assert figures_us(np.array([1000, 3000, 2000], dtype=np.int64)) == \
        {"n": 3, "p50": 2.0, "p99": 3.0, "max": 3.0}


def test_no_syncs_no_lateness_no_skips() -> None:
    assert len(sync_lateness_ns(np.zeros(0, dtype=np.int64), 0.02)) == 0
    assert sync_grid_skips(np.zeros(0, dtype=np.int64), 0.02) == 0
    # 55 ms after the last SYNC: one grid point skipped, the SYNC 15 ms late on the next one
    t = np.array([0, 20_000_000, 75_000_000], dtype=np.int64)
    assert sync_grid_skips(t, 0.02) == 1 and list(sync_lateness_ns(t, 0.02)) == [0.0, 0.0, 15_000_000.0]


def test_latency_lines_and_summary_fields() -> None:
    """The report's latency lines on a known bus (ch2's feedback of cycle 2 after the command, ch3's
    command of cycle 3 after the next SYNC) and what summary.json carries besides the figures."""
    cs = {"overruns": 0, "late_feedback": [0, 1, 0, 0], "missing_feedback": [0] * 4, "rt": {"x": 1}}
    lat = chain_latency(_bus(5, late_fb=(2, 1), late_cmd=(3, 2)), NODES, 0.02, "realtime",
                        controller_stats=cs, plant_stats={"missing_commands": 1})
    assert latency_lines(lat) == [
        "  latency ms p50/p99/max | SYNC period 20.00/20.00/20.00, SYNC -> last feedback 1.80/3.00/3.00, "
        "SYNC lateness 0.00/0.00/0.00, late SYNCs 0, skipped 0",
        "  ch    SYNC->feedback     SYNC->command     SYNC->applied  fb late/missing  cmd late/missing",
        "   1    1.50/1.50/1.50    3.00/3.00/3.00 20.00/20.00/20.00        0/0              0/0",
        "   2    1.60/3.00/3.00    3.00/3.00/3.00 20.00/20.00/20.00        1/0              0/0",
        "   3    1.70/1.70/1.70  3.00/20.00/20.00 20.00/20.00/20.00        0/0              1/0",
        "   4    1.80/1.80/1.80    3.00/3.00/3.00 20.00/20.00/20.00        0/0              0/0",
        "  controller: timer overruns 0, late feedback [0, 1, 0, 0], missing feedback [0, 0, 0, 0]; "
        "plant: missing commands 1"]
    assert (lat["cycles"], lat["dt_us"], lat["mode"]) == (5, 20000.0, "realtime")
    assert lat["controller"] == {"late_feedback": [0, 1, 0, 0], "missing_feedback": [0, 0, 0, 0],
                                 "late_reference": None, "missing_reference": None, "overruns": 0,
                                 "tx_dropped": None}
    assert lat["plant"] == {"missing_commands": 1, "stale_commands": None, "sync_gaps": None}
    assert lat["rt"] == {"controller": {"x": 1}, "plant": None}
    lock = chain_latency(_bus(5), NODES, 0.02, "lockstep")
    assert latency_lines(lock)[0] == ("  latency ms p50/p99/max | SYNC period 20.00/20.00/20.00, "
                                      "SYNC -> last feedback 1.80/1.80/1.80")
    assert len(latency_lines(lock)) == 6  # no controller line without its statistics
    assert latency_lines(None) == [] and latency_lines({}) == []
    empty = chain_latency([], NODES, 0.02, "lockstep")
    assert empty["cycles"] == 0 and "n/a" in latency_lines(empty)[0]


# -- edges of the chain's rules (docs/realtime.md), each pinned by a mutant that once survived --------

def _frames(rows: list[tuple[int, str, int, int]]) -> list[tuple[int, int, bytes, bool]]:
    """(t_ns, kind, node, counter) rows -> frames of the DBC layout (no E2E byte)."""
    out: list[tuple[int, int, bytes, bool]] = []
    for t, kind, node, ctr in rows:
        if kind == "sync":
            out.append((t, P.sync.frame_id, P.sync.pack(ctr), False))
        elif kind == "feedback":
            out.append((t, P.frame_id("feedback", node), P.kinds["feedback"].pack(0, 0, ctr), False))
        else:
            out.append((t, P.frame_id("command", node), P.kinds["command"].pack(0.0, ctr, 0), False))
    return out


def test_frames_without_e2e_byte_are_the_default() -> None:
    from rig.score.latency import chain_arrays
    a = chain_arrays(_frames([(0, "sync", 0, 1), (1500, "feedback", 1, 1), (3000, "command", 1, 1)]), NODES)
    assert a.feedback[0, 0] == 1500.0 and a.command[0, 0] == 3000.0
    assert a.sync_t_ns.dtype == np.int64


def test_frames_before_the_first_sync_are_ignored() -> None:
    from rig.score.latency import chain_arrays
    a = chain_arrays(_frames([(0, "feedback", 1, 1), (10, "command", 2, 1), (100, "sync", 0, 1)]), NODES)
    assert a.cycles == 1 and np.isnan(a.feedback).all() and np.isnan(a.command).all()
    empty = chain_arrays([], NODES)
    assert empty.cycles == 0 and empty.sync_t_ns.dtype == np.int64


def test_command_exactly_at_the_next_sync_is_late_and_feedback_at_the_command_is_not() -> None:
    """ZOH: a command applies at the next SYNC only if it came *before* it; feedback is late only if
    it came *after* the command."""
    rows = [(0, "sync", 0, 1), (3000, "feedback", 1, 1), (3000, "command", 1, 1),
            (DT_NS, "sync", 0, 2), (DT_NS + 1000, "feedback", 1, 2), (2 * DT_NS, "command", 1, 2),
            (2 * DT_NS, "sync", 0, 3), (2 * DT_NS + 10, "feedback", 1, 3), (2 * DT_NS + 20, "command", 1, 3)]
    lat = chain_latency(_frames(rows), NODES, 0.02, "lockstep")
    ch1 = lat["channels"][0]
    assert ch1["command_late"] == 1
    assert ch1["sync_to_applied_us"]["n"] == 1  # only cycle 1's command (cycle 3 has no next SYNC)
    assert ch1["feedback_late"] == 0


def test_missing_commands_count_every_cycle_but_the_last() -> None:
    rows: list[tuple[int, str, int, int]] = []
    for k in range(1, 7):  # commands of ch1 missing in cycles 2 and 5 (the second last) and 6 (the last)
        rows.append(((k - 1) * DT_NS, "sync", 0, k))
        if k not in (2, 5, 6):
            rows.append(((k - 1) * DT_NS + 3000, "command", 1, k))
    lat = chain_latency(_frames(rows), NODES, 0.02, "lockstep")
    assert lat["channels"][0]["command_missing"] == 2
    assert lat["channels"][1]["command_missing"] == 5


def test_two_syncs_give_one_period_and_a_missing_feedback_drops_only_its_cycle() -> None:
    rows = [(0, "sync", 0, 1), (DT_NS + 7000, "sync", 0, 2)]
    rows += [(1000 + 100 * c, "feedback", n, 1) for c, n in enumerate(NODES)]
    rows += [(DT_NS + 9000 + 100 * c, "feedback", n, 2) for c, n in enumerate(NODES) if n != 3]
    s = chain_latency(_frames(rows), NODES, 0.02, "lockstep")
    assert s["sync_period_us"] == {"n": 1, "p50": 20007.0, "p99": 20007.0, "max": 20007.0}
    assert s["sync_to_last_feedback_us"] == {"n": 1, "p50": 1.3, "p99": 1.3, "max": 1.3}
    assert chain_latency([], NODES, 0.02, "lockstep")["sync_to_last_feedback_us"]["n"] == 0


def test_dt_us_is_the_period_in_microseconds_to_a_tenth() -> None:
    for dt_s, dt_us in ((0.02, 20000.0), (0.1, 100000.0), (0.5, 500000.0), (0.0200005, 20000.5),
                        (0.01234567, 12345.7)):
        got = chain_latency([], NODES, dt_s, "lockstep")["dt_us"]
        assert got == pytest.approx(dt_us, abs=1e-9), (dt_s, got)


def test_half_period_late_is_not_late() -> None:
    """Late SYNCs are those later than half a period (docs/realtime.md), not at it."""
    t = [0, DT_NS, 2 * DT_NS + DT_NS // 2, 3 * DT_NS + DT_NS // 2 + 1]
    s = chain_latency(_frames([(x, "sync", 0, k + 1) for k, x in enumerate(t)]), NODES, 0.02, "realtime")
    assert s["late_syncs"] == 1


def test_skips_on_an_exact_grid_and_a_single_sync() -> None:
    t = np.array([0, 3 * DT_NS, 4 * DT_NS], dtype=np.int64)  # two grid points without a SYNC, no jitter
    assert sync_grid_skips(t, 0.02) == 2
    assert list(sync_lateness_ns(np.array([123], dtype=np.int64), 0.02)) == [0.0]
    assert sync_grid_skips(np.array([123], dtype=np.int64), 0.02) == 0


def test_wall_clock_timestamps_keep_nanoseconds() -> None:
    """SO_TIMESTAMPNS stamps are CLOCK_REALTIME (~1.8e18 ns): the lateness keeps 1 ns resolution."""
    t0 = 1_766_500_000_123_456_789
    t = np.array([t0, t0 + DT_NS + 1234, t0 + 2 * DT_NS + 7, t0 + 3 * DT_NS + 333], dtype=np.int64)
    assert list(sync_lateness_ns(t, 0.02)) == [0.0, 1234.0, 7.0, 333.0]
