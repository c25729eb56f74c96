"""Reports: figures from recordings, JUnit against the Jenkins XSD, log formats, import/export, bad input,
replay's pure parts and its loop on python-can's virtual bus, compare, the Foxglove layout."""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import pytest

from protocol import protocol
from rig.cli import main as rig_main
from rig.record.canlog import read_canlog
from rig.record.logformats import FORMATS, LogFormatError, read_log, write_log
from rig.record.mcapfile import read_topics
from rig.report.data import RunFolderError, load_run, read_frames, read_mcap, read_mcap_metadata
from rig.report.figures import write_figures
from rig.report.suite import cases_from_suite_json
from rig.score.result import ScenarioResult

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "tests" / "data"
P = protocol()


def test_figures_from_recording_match_the_summary(synthetic_runs: dict[str, Path], tmp_path: Path) -> None:
    d = synthetic_runs["nominal_wr1"]
    rd = load_run(d)
    summ = json.loads((d / "summary.json").read_text())
    for c, s in zip(rd.channels, summ["channels"], strict=True):
        assert c.score.R_w == pytest.approx(s["R_w"], abs=1e-6)
        assert c.source == "truth"
    assert not rd.partial and rd.passed
    files = write_figures(rd, tmp_path)
    assert [f.name for f in files] == ["fig_ch1.png", "fig_ch2.png", "fig_ch3.png", "fig_ch4.png"]
    assert all(f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in files)


def test_faults_stuck_and_events_reach_the_figure_data(synthetic_runs: dict[str, Path]) -> None:
    rd = load_run(synthetic_runs["fault_injection"])
    assert rd.fault[50:55, 1].all() and not rd.fault[:, 0].any()  # ch2 drop_feedback at 1.0 s for 0.1 s
    assert rd.stuck.any()  # stick-slip at the reversals
    assert {m.label for m in rd.markers} == {"drop_feedback", "encoder_glitch"}
    lc = load_run(synthetic_runs["load_change"])
    assert any(m.t1_s is None and m.t0_s == 2.5 for m in lc.markers)


def test_partial_and_crash_recovered_runs_give_labelled_figures(synthetic_runs: dict[str, Path],
                                                                tmp_path: Path) -> None:
    rd = load_run(synthetic_runs["partial"])
    assert rd.partial and rd.cycles == 100 and rd.cycles_expected == 318 and not rd.passed
    assert any("partial" in n for n in rd.notes)
    assert len(write_figures(rd, tmp_path)) == 4
    rc = load_run(synthetic_runs["canlog_only"])  # no MCAP, no metadata: references from the bus
    assert rc.source == "recording.canlog" and rc.cycles == 318
    ref = load_run(synthetic_runs["nominal_wr1"]).channels[0].score.R_w
    assert rc.channels[0].score.R_w == pytest.approx(ref, abs=2e-3)
    assert rig_main(["report", str(synthetic_runs["canlog_only"]), "--scenario",
                     str(REPO / "scenarios" / "nominal_wr1.toml"), "--out", str(tmp_path / "r")]) == 0


def test_truncated_mcap_gives_frames_up_to_its_end(tmp_path: Path) -> None:
    from rig.report.synth import make_run

    # nominal_wr2 (1143 cycles) fills several MCAP chunks: a cut in the middle keeps the first ones
    src = make_run(REPO / "scenarios" / "nominal_wr2.toml", tmp_path / "whole") / "recording.mcap"
    d = tmp_path / "run"
    d.mkdir()
    raw = src.read_bytes()
    (d / "recording.mcap").write_bytes(raw[: len(raw) // 2])
    frames, _meta, source, notes = read_frames(d)
    assert source == "recording.mcap" and len(frames) > 0 and any("truncated" in n for n in notes)
    rd = load_run(d, REPO / "scenarios" / "nominal_wr2.toml")
    assert rd.partial


def test_metadata_from_the_index_equals_the_whole_read(synthetic_runs: dict[str, Path],
                                                        tmp_path: Path) -> None:
    """Beside a .canlog the report reads only the MCAP's metadata (its summary index): the same
    metadata as decoding the whole file; a truncated file falls back to the whole read."""
    src = synthetic_runs["nominal_wr1"] / "recording.mcap"
    _frames, meta, complete = read_mcap(src)
    assert complete and meta["run"]["scenario"] == "nominal_wr1"
    assert read_mcap_metadata(src) == (meta, True)
    cut = tmp_path / "cut.mcap"
    raw = src.read_bytes()
    cut.write_bytes(raw[: len(raw) // 2])
    assert read_mcap_metadata(cut) == (read_mcap(cut)[1], False)
    frames, meta2, source, notes = read_frames(synthetic_runs["nominal_wr1"])
    assert source == "recording.canlog" and meta2 == meta and not notes and frames


@pytest.mark.parametrize("content", [None, b"", b"not an mcap at all"])
def test_bad_run_folders_are_clear_errors(tmp_path: Path, content: bytes | None,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "run"
    d.mkdir()
    if content is not None:
        (d / "recording.mcap").write_bytes(content)
    with pytest.raises(RunFolderError) as ei:
        load_run(d)
    assert str(d) in str(ei.value)
    assert rig_main(["report", str(d)]) == 2
    err = capsys.readouterr().err
    assert "rig: error:" in err and "Traceback" not in err


def test_junit_validates_against_the_junit_schema(synthetic_runs: dict[str, Path], tmp_path: Path) -> None:
    import xml.etree.ElementTree as ET

    import xmlschema

    from rig.report.junit import write_junit
    from rig.report.suite import cases_from_results

    cases = [json.loads((synthetic_runs[n] / "summary.json").read_text()) for n in ("nominal_wr1", "partial")]
    cases[0]["bounds"] = {"R_w": 0.1, "R_wdot": 0.5, "delay_s": 0.06}
    cases[1]["scenario"] = "partial"
    bad = json.loads(json.dumps(cases[0]))
    bad["scenario"], bad["passed"] = "too_strict", False
    bad["channels"][1]["violations"] = ["R_w = 0.05364 > 0.01"]
    bad["channels"][1]["passed"] = False
    path = write_junit([*cases, bad], tmp_path / "junit.xml")
    schema = xmlschema.XMLSchema(str(DATA / "junit.xsd"))
    schema.validate(str(path))
    # the schema does reject what CI readers reject: a testcase without a name, a suite without tests
    assert not schema.is_valid(
        '<testsuites><testsuite name="s" tests="1"><testcase/></testsuite></testsuites>')
    assert not schema.is_valid('<testsuites><testsuite name="s"/></testsuites>')
    root = ET.parse(path).getroot()
    assert root.get("tests") == "3" and root.get("failures") == "1" and root.get("errors") == "1"
    suites = {s.get("name"): s for s in root.iter("testsuite")}
    props = {p.get("name"): p.get("value") for p in suites["rig.nominal_wr1"].iter("property")}
    assert props["ch1.R_w"] == str(cases[0]["channels"][0]["R_w"]) and props["ch1.memo.R_w"] == "0.07"
    fail = suites["rig.too_strict"].find("testcase/failure")
    assert fail is not None and fail.get("message") == "ch2: R_w = 0.05364 > 0.01"
    assert suites["rig.nominal_wr1"].find("testcase/failure") is None
    assert callable(cases_from_results)


@pytest.mark.parametrize("fmt", FORMATS)
def test_log_formats_round_trip_through_python_can(synthetic_runs: dict[str, Path], tmp_path: Path,
                                                   fmt: str) -> None:
    frames = read_canlog(synthetic_runs["nominal_wr1"] / "recording.canlog")[:2000]
    path = tmp_path / f"x.{fmt}"
    assert write_log(path, frames) == len(frames)
    back = read_log(path)
    assert [(c, d) for _t, c, d, _x in back] == [(c, d) for _t, c, d, _x in frames]


def test_candump_log_is_what_candump_writes(synthetic_runs: dict[str, Path], tmp_path: Path) -> None:
    from rig.report.hooks import run_artifacts

    d = tmp_path / "run"
    d.mkdir()
    (d / "recording.canlog").write_bytes((synthetic_runs["nominal_wr1"] / "recording.canlog").read_bytes())
    run_artifacts(d)
    first = [ln for ln in (d / "recording.log").read_text().splitlines() if "#" in ln][0]
    assert first.startswith("(") and ") vcan0 " in first and "#" in first  # (1700000000.000000) vcan0 080#01
    assert (d / "fig_ch1.png").is_file()


def test_export_and_import_give_the_same_scores(synthetic_runs: dict[str, Path], tmp_path: Path) -> None:
    src = synthetic_runs["nominal_wr1"]
    for fmt in ("asc", "log"):
        out = tmp_path / f"bus.{fmt}"
        assert rig_main(["export", str(src), "--format", fmt, "--out", str(out)]) == 0
        run = tmp_path / f"imported_{fmt}"
        assert rig_main(["import", str(out), "--scenario", str(REPO / "scenarios" / "nominal_wr1.toml"),
                         "--out", str(run)]) == 0
        a, b = load_run(src), load_run(run)
        assert b.cycles == a.cycles
        for ca, cb in zip(a.channels, b.channels, strict=True):
            assert cb.score.R_w == pytest.approx(ca.score.R_w, abs=1e-9)
        assert json.loads((run / "summary.json").read_text())["passed"] is True


def test_import_without_truth_or_scenario_scores_from_encoder(synthetic_runs: dict[str, Path],
                                                              tmp_path: Path) -> None:
    truth = {P.frame_id("truth", n) for n in range(1, 5)}
    frames = [f for f in read_canlog(synthetic_runs["nominal_wr1"] / "recording.canlog") if f[1] not in truth]
    log = tmp_path / "real_bus.log"
    write_log(log, frames)
    assert rig_main(["import", str(log), "--out", str(tmp_path / "run")]) == 0
    rd = load_run(tmp_path / "run")
    assert [c.source for c in rd.channels] == ["encoder"] * 4
    assert rd.channels[0].score.R_w < 0.2 and rd.scn is None


def test_import_rejects_unknown_ids_and_formats(synthetic_runs: dict[str, Path], tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    frames = read_canlog(synthetic_runs["nominal_wr1"] / "recording.canlog")[:500]
    log = tmp_path / "mixed.log"
    write_log(log, [*frames, (frames[-1][0] + 1, 0x7FF, b"\x01", False)])
    with pytest.raises(LogFormatError, match=r"mixed\.log.*0x7FF"):
        from rig.report.logio import import_log

        import_log(log, tmp_path / "out")
    assert rig_main(["import", str(log), "--ignore-unknown", "--out", str(tmp_path / "ok")]) == 0
    old_ids = tmp_path / "old_ids.log"  # references on 0x300+n, as recorded before they moved
    write_log(old_ids, [(t, c - 0x380 if 0x681 <= c <= 0x684 else c, d, tx) for t, c, d, tx in frames])
    with pytest.raises(LogFormatError, match=r"0x302.*moved to 0x680\+n"):
        import_log(old_ids, tmp_path / "out_old")
    weird = tmp_path / "bus.trc2"
    weird.write_text("hello")
    assert rig_main(["import", str(weird)]) == 2
    junk = tmp_path / "junk.log"
    junk.write_text("this is not candump\n")
    assert rig_main(["import", str(junk)]) == 2
    err = capsys.readouterr().err
    assert "bus.trc2" in err and "junk.log" in err and "Traceback" not in err


def test_suite_report_from_last_suite_json(synthetic_runs: dict[str, Path], tmp_path: Path) -> None:
    cases = [json.loads((synthetic_runs[n] / "summary.json").read_text()) for n in ("nominal_wr1", "partial")]
    (tmp_path / "last_suite.json").write_text(json.dumps({"cases": cases}))
    assert rig_main(["report", str(tmp_path), "--junit", str(tmp_path / "j.xml")]) == 1  # partial fails
    html = (tmp_path / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 8 and "http://" not in html and "https://" not in html
    assert len(cases_from_suite_json(tmp_path / "last_suite.json")) == 2


def test_compare_two_runs(synthetic_runs: dict[str, Path], tmp_path: Path,
                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cmp.png"
    assert rig_main(["compare", str(synthetic_runs["nominal_wr1"]), str(synthetic_runs["load_change"]),
                     "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "R_w A" in text and out.read_bytes()[:4] == b"\x89PNG"


# --- replay --------------------------------------------------------------------------------------


def test_replay_selects_sides_and_keeps_the_recorded_timing(synthetic_runs: dict[str, Path]) -> None:
    from rig.report.replay import by_cycle, parse_sides, schedule, select_frames, side_of

    assert side_of(0x181) == "drives" and side_of(0x284) == "drives" and side_of(0x701) == "drives"
    assert side_of(0x080) == "controller" and side_of(0x201) == "controller" and side_of(0x681) == "host"
    assert side_of(0x7FF) is None or side_of(0x7FF) == "drives"  # 0x700 + 127 is a heartbeat ID
    frames = read_canlog(synthetic_runs["nominal_wr1"] / "recording.canlog")
    drives = select_frames(frames, frozenset({"drives"}))
    assert {f[1] >> 7 for f in drives} == {0x180 >> 7, 0x280 >> 7, 0x700 >> 7}
    sch = schedule(drives, speed=2.0)
    assert sch[0][0] == 0.0 and all(b[0] >= a[0] for a, b in zip(sch, sch[1:], strict=False))
    assert sch[-1][0] == pytest.approx((drives[-1][0] - drives[0][0]) / 2e9)
    pre, cyc = by_cycle(frames, frozenset({"drives"}))
    assert len(cyc) == 318 and all(f[1] >> 8 == 7 for f in pre)
    ids = sorted(f[1] for f in cyc[0] if f[1] < 0x700)
    assert ids == [0x181, 0x182, 0x183, 0x184, 0x281, 0x282, 0x283, 0x284]
    with pytest.raises(Exception, match="not a side"):
        parse_sides("drives,plant")


def test_replay_loop_on_a_virtual_bus_answers_each_sync(synthetic_runs: dict[str, Path]) -> None:
    import can

    from rig.report.replay import compare_commands, replay

    frames = read_canlog(synthetic_runs["nominal_wr1"] / "recording.canlog")
    syncs = [f for f in frames if f[1] == 0x080]
    cmds = [f for f in frames if 0x201 <= f[1] <= 0x204]
    n = 40
    ch = "h4-replay-test"
    rx = can.Bus(interface="virtual", channel=ch)
    ctrl = can.Bus(interface="virtual", channel=ch)

    def fake_controller() -> None:  # SYNC, wait for 4 feedbacks, send the recorded commands of that cycle
        for k in range(n):
            ctrl.send(can.Message(arbitration_id=0x080, data=syncs[k][2], is_extended_id=False))
            got = 0
            while got < 4:
                m = ctrl.recv(2.0)
                assert m is not None
                got += 0x181 <= m.arbitration_id <= 0x184
            for f in cmds[4 * k: 4 * k + 4]:
                ctrl.send(can.Message(arbitration_id=f[1], data=f[2], is_extended_id=False))

    th = threading.Thread(target=fake_controller)
    th.start()
    sent: list[tuple[int, int, bytes, bool]] = []
    try:
        res = replay(rx, [f for f in frames if f[0] < syncs[n][0]], frozenset({"drives"}), "sync",
                     timeout_s=3.0, sent_log=sent)
    finally:
        th.join(5)
        rx.shutdown()
        ctrl.shutdown()
    assert res.cycles_played == n and not res.timed_out
    cmp = compare_commands([f for f in frames if f[0] < syncs[n][0]], res.bus_frames(sent))
    assert cmp.cycles == n and cmp.identical, cmp.lines()


# --- Foxglove --------------------------------------------------------------------------------------


def _layout_paths(obj: object) -> list[str]:
    out: list[str] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k in ("value", "messagePath", "topicPath") and isinstance(v, str) and v.startswith("/"):
                out.append(v)
            else:
                out += _layout_paths(v)
    elif isinstance(obj, list):
        for v in obj:
            out += _layout_paths(v)
    return out


def test_foxglove_layout_names_only_topics_and_fields_of_a_recording(synthetic_runs: dict[str, Path]) -> None:
    layout = json.loads((REPO / "docs" / "foxglove-layout.json").read_text())
    topics = read_topics(synthetic_runs["fault_injection"] / "recording.mcap")
    paths = _layout_paths(layout)
    assert len(paths) >= 12
    for p in paths:
        topic, _, fld = p.partition(".")
        fld = fld.split("{")[0].split("[")[0]
        assert topic in topics, p
        if fld:
            assert fld in topics[topic][0], p
    # events and faults of the scenario are foxglove.Log messages on /log
    logs = topics["/log"]
    assert {m["name"] for m in logs} >= {"fault"} and all(m["level"] in (2, 3, 4) for m in logs)
    assert any("drop_feedback" in m["message"] and "channel(s) [2]" in m["message"] for m in logs), logs


# -- the text table `rig run` prints (rig.score.report): every figure where it belongs -----------------

def _result(**kw: object) -> ScenarioResult:
    from rig.inputs.acceptance import Bounds
    from rig.inputs.memo import MemoResult
    from rig.score.metrics import Score
    from rig.score.result import ChannelResult

    memo = MemoResult(40, 0.05, 0.31, "A1")
    chans = [ChannelResult(1, Score(0.0412, 0.3, 0.04, 2, 300), "truth", True, [], memo),
             ChannelResult(2, Score(0.2, 0.6, 0.08, 4, 300), "encoder", True, ["R_w 0.200 > 0.1"], None),
             ChannelResult(3, Score(0.01, 0.02, 0.0, 0, 300), "truth", False, [], None, [17, 18, 40]),
             ChannelResult(4, Score(0.01, 0.02, 0.0, 0, 300), "truth", False, ["x"], None)]
    base: dict[str, object] = dict(name="nominal", path=Path("s.toml"), out_dir=Path("runs/x"),
                                   mode="lockstep", cycles_expected=304, cycles_done=300, wall_s=1.25,
                                   channels=chans, error=None, controller_stats=None, plant_stats=None,
                                   case_s=3.5, bounds=Bounds(0.1, None, 0.06))
    base.update(kw)
    return ScenarioResult(**base)  # type: ignore[arg-type]


def test_format_table_rows() -> None:
    from rig.score.report import format_table

    res = _result()
    lines = format_table(res).splitlines()
    assert lines[0].startswith("nominal (lockstep, 300/304 cycles, loop 1.2 s, whole case 3.5 s, bus at ")
    assert lines[0].endswith("x real time): FAIL")
    assert lines[1] == "  ch delay ms     R_w  R_wdot     src  result | memo: delay   R_w R_wdot"
    assert lines[2] == "   1       40   0.041   0.300   truth  pass   |          40  0.05   0.31"
    assert lines[3] == "   2       80   0.200   0.600 encoder  FAIL    (R_w 0.200 > 0.1)"
    assert lines[4] == ("   3        0   0.010   0.020   truth  (info)  "
                        "(3 corrupted cycles (17, 18, 40): bridged, not gated)")
    assert lines[5] == "   4        0   0.010   0.020   truth  (info)  (x)"
    assert lines[6] == "  not gated in this scenario (scored only): R_wdot"
    assert lines[7] == f"  recording: {Path('runs/x') / 'recording.mcap'}"
    assert len(lines) == 8


def test_format_table_optional_parts() -> None:
    from rig.inputs.acceptance import Bounds
    from rig.score.reaction import ReactionResult
    from rig.score.report import format_table

    res = _result(error="boom\nsecond line", bounds=Bounds(), channels=_result().channels[1:2],
                  controller_stats={"sync_period_us": {"min": 19990, "median": 20000, "p99": 20010,
                                                       "max": 20100}},
                  reaction=ReactionResult(12, 3, {1: 2}, ("ch1 0 V after 2 cycles",), ("ch2 never 0 V",)))
    lines = format_table(res).splitlines()
    assert lines[1] == "  error: boom"
    assert lines[2] == "  ch delay ms     R_w  R_wdot     src  result"  # no memo column without a memo
    assert "  reaction (fault at cycle 12, within 3 cycles): FAIL" in lines
    assert "    ch1 0 V after 2 cycles" in lines and "    FAIL: ch2 never 0 V" in lines
    assert "  SYNC period us: min 19990 median 20000 p99 20010 max 20100" in lines
    assert not any(ln.startswith("  not gated") for ln in lines)  # every bound set
    ok = ReactionResult(None, 3, {}, (), ())
    assert format_table(_result(reaction=ok)).splitlines()[-3] == \
        "  reaction (no fault instant, within 3 cycles): pass"


def test_bus_lines() -> None:
    from rig.score.report import bus_lines

    assert bus_lines(None) == [] and bus_lines({}) == []
    bus = {"bitrate": 500000, "clock": "lockstep", "load_pct_mean": 12.34, "load_pct_max": 45.67,
           "frames": 1000, "dropped_full": 2,
           "ids": {"0x181": {"late": 1, "from_sync_max_us": 900, "p99_us": 850},
                   "0x182": {"late": 2, "from_sync_max_us": 2500, "p99_us": 2400},
                   "0x183": {"from_sync_max_us": 100, "p99_us": 90},
                   "0x184": {"late": 0, "from_sync_max_us": 1200.5, "p99_us": 1100.4}}}
    assert bus_lines(bus) == [
        "  bus 500 kbit/s (lockstep clock): load mean 12.3 %, busiest cycle 45.7 %; 1000 frames, 3 past "
        "their cycle's SYNC + dt, 2 dropped on a full queue",
        "  bus slowest after SYNC: 0x182 2.50 ms (response p99 2400 us), "
        "0x184 1.20 ms (response p99 1100 us), 0x181 0.90 ms (response p99 850 us)"]
    assert bus_lines({"bitrate": 125000}) == [
        "  bus 125 kbit/s (None clock): load mean 0.0 %, busiest cycle 0.0 %; 0 frames, 0 past their cycle's "
        "SYNC + dt, 0 dropped on a full queue"]


def test_summary_json_fields() -> None:
    """summary.json's head: file, times to the ms, the recording, each channel's memo values, and
    numbers not finite as null (JSON has no NaN)."""
    res = _result(wall_s=1.23456, case_s=math.nan)
    s = res.summary()
    assert s["scenario"] == "nominal" and s["file"] == "s.toml" and s["mode"] == "lockstep"
    assert s["wall_s"] == 1.235 and s["case_s"] is None
    assert s["recording"] == str(Path("runs/x") / "recording.mcap")
    ch = {c["channel"]: c for c in s["channels"]}
    assert ch[1]["memo"] is not None and ch[1]["memo"]["delay_ms"] == 40 and ch[1]["memo"]["R_w"] == 0.05
    assert ch[2]["memo"] is None
    assert json.loads(json.dumps(s)) == s
    assert _result(case_s=2.1234567).summary()["case_s"] == 2.123457


def test_bus_lines_with_missing_figures() -> None:
    """The gateway's statistics may lack a figure: it prints as 0, and sorts as 0 (never raises)."""
    from rig.score.report import bus_lines

    bus = {"clock": "wall", "ids": {"0x181": {"p99_us": 7}, "0x182": {"from_sync_max_us": 0.5},
                                    "0x183": {"from_sync_max_us": 9999, "p99_us": 9000}}}
    assert bus_lines(bus) == [
        "  bus 0 kbit/s (wall clock): load mean 0.0 %, busiest cycle 0.0 %; 0 frames, 0 past their cycle's "
        "SYNC + dt, 0 dropped on a full queue",
        "  bus slowest after SYNC: 0x183 10.00 ms (response p99 9000 us), "
        "0x182 0.00 ms (response p99 0 us), 0x181 0.00 ms (response p99 7 us)"]


def test_format_table_passes_and_carries_every_part() -> None:
    """A passing run says PASS; the delay is in ms at any size; the cockpit, latency and bus parts
    follow the channel table."""
    from rig.inputs.acceptance import PlatformBounds
    from rig.score.metrics import Score
    from rig.score.platform import CockpitResult
    from rig.score.report import format_table
    from rig.score.result import ChannelResult

    chans = [ChannelResult(c, Score(0.01, 0.02, 2.0, 20, 300), "truth", False, [], None)
             for c in (1, 2, 3, 4)]
    lat = {"sync_period_us": {"p50": 20000.0, "p99": 20010.0, "max": 20100.0},
           "sync_to_last_feedback_us": {"p50": None}, "channels": []}
    cp = CockpitResult([], PlatformBounds(R_w_max=None, angle_err_max_deg=1.5))
    res = _result(channels=chans, platform=cp, latency=lat,
                  bus={"bitrate": 500000})
    lines = format_table(res).splitlines()
    assert lines[0].endswith("x real time): PASS")
    assert lines[2] == "   1     2000   0.010   0.020   truth  (info)"
    assert ("  cockpit (pose from the encoders): pass; bounds R_w off, R_wdot 0.5, delay 60 ms, "
            "heave error off, angle error 1.5 deg") in lines
    assert any(ln.startswith("  latency ms p50/p99/max | SYNC period 20.00/20.01/20.10") for ln in lines)
    assert any(ln.startswith("  bus 500 kbit/s") for ln in lines)
    from rig.score.report import cockpit_lines

    off = CockpitResult([], PlatformBounds(R_w_max=0.1, R_wdot_max=None, delay_max_s=None), error="jack 2")
    assert cockpit_lines(off)[:2] == [
        "  cockpit (pose from the encoders): FAIL; bounds R_w 0.1, R_wdot off, delay off, heave error off, "
        "angle error off", "  cockpit error: jack 2"]
