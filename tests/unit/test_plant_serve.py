"""plant_py --serve: the request protocol of the long-lived emulator (plant_py/serve.py), natively,
on python-can's virtual bus (no frames reach anyone: only the requests and replies are checked).
The same server over real vcan is in tests/hil/test_fast_suite.py."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.unit


def _server() -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "plant_py", "--serve", "--interface", "t", "--bustype", "virtual"]
    return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=REPO)


def _ask(p: subprocess.Popen[str], obj: dict[str, object]) -> dict[str, object]:
    assert p.stdin is not None and p.stdout is not None
    p.stdin.write(json.dumps(obj) + "\n")
    p.stdin.flush()
    reply = json.loads(p.stdout.readline())
    assert isinstance(reply, dict)
    return reply


def test_serves_runs_one_after_another_and_reports_bad_input(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nJ_kg_m2 = -1\n")
    p = _server()
    try:
        rep = _ask(p, {"run": {"scenario": str(bad), "log": str(tmp_path / "bad.log")}})
        assert rep["exit_code"] == 2 and "bad.toml" in str(rep["error"]), rep
        assert _ask(p, {"bogus": 1})["exit_code"] == 2
        for i, scn in enumerate(("nominal_wr1.toml", "load_change.toml")):
            log, stats = tmp_path / f"{i}.log", tmp_path / f"{i}.json"
            rep = _ask(p, {"run": {"scenario": str(REPO / "scenarios" / scn), "mode": "lockstep", "dt": 0.02,
                                   "nodes": [1, 2, 3, 4], "log": str(log), "stats_json": str(stats)}})
            assert rep == {"started": True}
            rep = _ask(p, {"end": True})
            st = rep["stats"]
            assert isinstance(st, dict) and st["nodes"] == [1, 2, 3, 4] and st["syncs"] == 0
            assert json.loads(stats.read_text()) == st
            lines = log.read_text().splitlines()
            assert lines[0].startswith("plant_py: nodes 1,2,3,4") and "served" in lines[0]
            assert json.loads(lines[-1]) == st  # the JSON line the harness reads, as a one-run emulator's
        assert p.stdin is not None
        p.stdin.close()  # end of input: the server exits by itself
        assert p.wait(20) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def test_serves_the_cia402_profile_and_refuses_an_unknown_one(tmp_path: Path) -> None:
    scn = str(REPO / "scenarios" / "cia402_cst_wr1.toml")
    p = _server()
    try:
        rep = _ask(p, {"run": {"scenario": scn, "profile": "canopen", "log": str(tmp_path / "bad.log")}})
        assert rep["exit_code"] == 2 and "profile" in str(rep["error"]), rep
        for profile in ("cia402", "rig", "cia402"):
            assert _ask(p, {"run": {"scenario": scn, "profile": profile}}) == {"started": True}
            st = _ask(p, {"end": True})["stats"]
            assert isinstance(st, dict) and st["nmt_state"] == [0x7F] * 4
            assert ("cia402" in st) == (profile == "cia402"), st  # the CiA 402 drives' counters
        assert p.stdin is not None
        p.stdin.close()
        assert p.wait(20) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
