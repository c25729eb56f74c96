"""python-canopen drives the emulator in CSV (mode 9) over vcan: the drive's own velocity loop.

BaseNode402 switches to "CYCLIC SYNCHRONOUS VELOCITY" only if 0x6502 claims it (bit 8); the
target velocity 0x60FF goes by SDO, the SYNC is python-canopen's producer, and the velocity
actual value 0x606C, read back by SDO, must settle on the target (docs/plant.md, "Velocity mode").
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.hil import test_canopen
from tests.hil.test_canopen import emulator  # noqa: F401  (the fixture)

canopen = pytest.importorskip("canopen")


def test_python_canopen_runs_the_drive_in_csv(emulator: tuple[str, Path]) -> None:  # noqa: F811
    iface, _ = emulator
    network = canopen.Network()
    network.connect(interface="socketcan", channel=iface)
    try:
        node = test_canopen._node402(network)
        node.nmt.wait_for_heartbeat(timeout=10)  # type: ignore[attr-defined]
        assert node.sdo[0x6502].raw & 0x100  # type: ignore[attr-defined]
        node.sdo[0x60FF].raw = 0  # type: ignore[attr-defined]
        node.setup_402_state_machine(read_pdos=False)  # type: ignore[attr-defined]
        node.op_mode = "CYCLIC SYNCHRONOUS VELOCITY"  # type: ignore[attr-defined]
        assert node.sdo[0x6061].raw == 9  # type: ignore[attr-defined]
        network.nmt.state = "OPERATIONAL"
        network.sync.start(0.02)
        node.state = "OPERATION ENABLED"  # type: ignore[attr-defined]
        node.sdo[0x60FF].raw = 955  # type: ignore[attr-defined]  # counts/s: 10 rad/s at 600 counts/rev
        time.sleep(2.0)  # plant time advances per SYNC: about 100 cycles
        v = [node.sdo[0x606C].raw for _ in range(3)]  # type: ignore[attr-defined]
        assert all(abs(x - 955) <= 10 for x in v), v  # within 1 %
        assert 0 < node.sdo[0x6077].raw < 1000  # type: ignore[attr-defined]  # torque to hold the speed
        node.state = "SWITCH ON DISABLED"  # type: ignore[attr-defined]
        network.sync.stop()
        network.nmt.state = "PRE-OPERATIONAL"
    finally:
        network.disconnect()
    time.sleep(0.2)
