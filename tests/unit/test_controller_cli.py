"""actuator_controller's command line and its start-up error paths on this machine.

This kernel has no SocketCAN, so socket(PF_CAN) fails with EAFNOSUPPORT before the interface is
looked up; on a CAN-capable kernel (a user's box, the test VM) the socket opens and a missing
interface fails in if_nametoindex instead. The tests accept exactly those two documented
messages, each only on the kernel where it is the right one (decided by trying an AF_CAN socket).
"""

from __future__ import annotations

import json
import socket
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
MEMO = REPO / "controller_c" / "config" / "memo.ini"
NO_CAN = "cannot open CAN socket: Address family not supported by protocol; see README"


def _kernel_has_can() -> bool:
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError:
        return False
    s.close()
    return True


def _run(c_build: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(c_build / "actuator_controller"), *args], capture_output=True, text=True,
                          timeout=20)


def _no_crash(r: subprocess.CompletedProcess[str]) -> None:
    assert r.returncode >= 0, f"killed by signal {-r.returncode}"
    assert "Traceback" not in r.stderr and "Segmentation" not in r.stderr


def test_help(c_build: Path) -> None:
    r = _run(c_build, "--help")
    assert r.returncode == 0
    assert r.stdout.startswith("usage: actuator_controller --config FILE --interface IFACE")
    for opt in ("--mode", "--cycles", "--stats-json", "--verbose", "exit codes"):
        assert opt in r.stdout


@pytest.mark.parametrize("args", [
    [],
    ["--config", str(MEMO)],
    ["--interface", "vcan0"],
    ["--bogus"],
    ["--config", str(MEMO), "--interface", "vcan0", "extra"],
    ["--config", str(MEMO), "--interface", "vcan0", "--mode", "fast"],
    ["--config", str(MEMO), "--interface", "vcan0", "--cycles", "0"],
    ["--config", str(MEMO), "--interface", "vcan0", "--cycles", "-3"],
    ["--config", str(MEMO), "--interface", "vcan0", "--cycles", "10x"],
    ["--config"],
])
def test_bad_usage_exits_2(c_build: Path, args: list[str]) -> None:
    r = _run(c_build, *args)
    _no_crash(r)
    assert r.returncode == 2, r.stderr
    assert "usage" in r.stderr or "--mode" in r.stderr or "--cycles" in r.stderr
    assert r.stdout == ""


def test_no_socketcan_is_a_clean_exit_1(c_build: Path) -> None:
    r = _run(c_build, "--config", str(MEMO), "--interface", "vcan0")
    _no_crash(r)
    if _kernel_has_can():
        # vcan0 may exist there and the controller would wait for nodes: covered by tests/hil.
        assert r.returncode == 1
        return
    assert r.returncode == 1
    assert r.stderr.strip() == f"vcan0: {NO_CAN}"
    assert r.stdout == ""


def test_missing_interface(c_build: Path) -> None:
    r = _run(c_build, "--config", str(MEMO), "--interface", "nosuchcan7")
    _no_crash(r)
    assert r.returncode == 1
    expected = "nosuchcan7: no such device; see README" if _kernel_has_can() else f"nosuchcan7: {NO_CAN}"
    assert r.stderr.strip() == expected


def test_stats_file_unwritable(c_build: Path, tmp_path: Path) -> None:
    r = _run(c_build, "--config", str(MEMO), "--interface", "vcan0", "--stats-json",
             str(tmp_path / "no" / "such" / "dir.json"))
    _no_crash(r)
    assert r.returncode == 1
    assert "cannot open for writing" in r.stderr


def test_stats_json_is_not_written_on_startup_failure(c_build: Path, tmp_path: Path) -> None:
    out = tmp_path / "stats.json"
    r = _run(c_build, "--config", str(MEMO), "--interface", "vcan0", "--stats-json", str(out))
    assert r.returncode == 1
    assert not out.exists() or out.read_text() == ""
    with pytest.raises(json.JSONDecodeError):
        json.loads(r.stdout)
