"""HIL tier: real processes over real SocketCAN (vcan).

Never falls back to a mock bus. Without a usable vcan0 these tests skip with a loud reason,
and fail instead when RIG_REQUIRE_HIL=1 (test.sh sets it: there the tier must really run,
natively on a kernel with vcan, or inside the VM of docs/reference.md §7).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from rig.bus.canif import bring_up_vcan
from rig.errors import InterfaceError

IFACE = os.environ.get("RIG_HIL_INTERFACE", "vcan0")


@pytest.fixture(scope="session")
def vcan(c_build: Path) -> str:
    try:
        bring_up_vcan(IFACE)
    except InterfaceError as exc:
        msg = f"HIL tier needs a real vcan interface: {exc}"
        if os.environ.get("RIG_REQUIRE_HIL") == "1":
            pytest.fail(msg, pytrace=False)
        pytest.skip("NOT RUN (HIL): " + msg)
    return IFACE


def _our_processes() -> list[str]:
    """Command lines of plant/controller/gateway processes still alive (strays)."""
    out = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if "actuator_controller" in cmd or "-m plant_py" in cmd or cmd.split(" ")[0].endswith("/gateway"):
            out.append(f"{pid}: {cmd}")
    return out


@pytest.fixture
def no_strays() -> Iterator[None]:
    """Fails the test if it leaves a plant or controller process behind."""
    before = set(_our_processes())
    yield
    left = [p for p in _our_processes() if p not in before]
    assert not left, f"stray processes left behind: {left}"
