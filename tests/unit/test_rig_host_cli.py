"""rig_host's command line: checked numbers (exit 2 with a message naming the option), and the
CAN socket opened through canio.c (exit 1 with the controller's messages)."""

from __future__ import annotations

import struct
import subprocess
from pathlib import Path

import pytest


def _run(c_build: Path, tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    refs = tmp_path / "refs.bin"
    refs.write_bytes(b"RIGREFS1" + struct.pack("<II", 0, 4))
    base = ["--interface", "nosuchcan7", "--canlog", str(tmp_path / "out.canlog"), "--refs", str(refs)]
    return subprocess.run([str(c_build / "rig_host"), *base, *args], capture_output=True, text=True,
                          timeout=20)


def test_help(c_build: Path) -> None:
    r = subprocess.run([str(c_build / "rig_host"), "--help"], capture_output=True, text=True, timeout=20)
    assert r.returncode == 0 and r.stdout.startswith("usage: rig_host")


@pytest.mark.parametrize("value", ["0", "-1", "10x", "", " 5", "+5", "99999999999999999999999"])
def test_bad_progress_every(c_build: Path, tmp_path: Path, value: str) -> None:
    r = _run(c_build, tmp_path, "--progress-every", value)
    assert r.returncode == 2
    assert r.stderr.strip() == f"rig_host: --progress-every: must be an integer 1..4294967295, got '{value}'"


@pytest.mark.parametrize("value", ["", "0", "128", "1,2,x", "1,,2", "1,2,3,4,5", " 1", "-1", "1,"])
def test_bad_nodes(c_build: Path, tmp_path: Path, value: str) -> None:
    r = _run(c_build, tmp_path, "--nodes", value)
    assert r.returncode == 2
    assert r.stderr.strip() == f"rig_host: --nodes: 1..4 node IDs in 1..127 expected, got '{value}'"


def test_good_options_reach_the_socket(c_build: Path, tmp_path: Path) -> None:
    r = _run(c_build, tmp_path, "--nodes", "1,2,3,127", "--progress-every", "10")
    assert r.returncode == 1
    assert r.stderr.strip() in ("nosuchcan7: no such device; see README",
                                "nosuchcan7: cannot open CAN socket: Address family not supported by "
                                "protocol; see README")
    assert "READY" not in r.stdout
