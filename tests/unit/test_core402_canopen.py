"""python-canopen (third-party code) as the master of a cia402 node running its C path
(plant_py/core402.py), natively: the node serves its end of an AF_UNIX SOCK_SEQPACKET socketpair
(what a CAN_RAW socket carries) in a thread, a bridge thread pumps frames between the other end
and a python-can ``virtual`` bus carrying python-canopen's network. The same steps as
tests/hil/test_canopen.py over vcan: remap in pre-operational, SYNC without counter, CST in
operation enabled (the motor moves: C runs the cycle), the RPDO deadline's fault (EMCY 0x8250,
raised by the C path's check and applied in Python), reset_from_fault, back to C."""

from __future__ import annotations

import select
import socket
import threading
import time
import uuid
from typing import Any

import pytest

from plant_py import core, core402
from plant_py.config import PlantConfig
from plant_py.node import PlantNode
from protocol.frames import pack_frame, unpack_frame

pytestmark = [pytest.mark.unit]
canopen = pytest.importorskip("canopen")
can = pytest.importorskip("can")
if core.load_library()[0] is None:
    pytest.skip("libactuator_plant.so not built", allow_module_level=True)
from tests.hil.test_canopen import SLOW, _node402, _remap  # noqa: E402


class _PairBus:
    def __init__(self) -> None:
        self.socket, self.peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)

    def set_filters(self, filters: Any) -> None:
        pass


class Bridge:
    """socketpair peer <-> virtual bus, both ways, until stopped."""

    def __init__(self, peer: socket.socket, channel: str) -> None:
        self.peer, self.vbus, self.stop = peer, can.Bus(interface="virtual", channel=channel), False
        self.threads = [threading.Thread(target=f, daemon=True) for f in (self._up, self._down)]
        for t in self.threads:
            t.start()

    def _up(self) -> None:  # the node's frames onto the virtual bus
        while not self.stop:
            if select.select([self.peer], [], [], 0.05)[0]:
                try:
                    raw = self.peer.recv(16)
                except OSError:
                    return
                cid, dlc, data = unpack_frame(raw)
                self.vbus.send(can.Message(arbitration_id=cid, data=data[:dlc], is_extended_id=False))

    def _down(self) -> None:  # the master's frames to the node
        while not self.stop:
            m = self.vbus.recv(0.05)
            if m is not None:
                try:
                    self.peer.send(pack_frame(m.arbitration_id, bytes(m.data)))
                except OSError:
                    return

    def close(self) -> None:
        self.stop = True
        for t in self.threads:
            t.join(2.0)
        self.vbus.shutdown()


def test_python_canopen_master_with_the_c_path() -> None:
    channel = f"c402-{uuid.uuid4().hex}"
    bus = _PairBus()
    node = PlantNode.from_config(bus, PlantConfig(), (1,), raw=True, plant_core="c",  # type: ignore[arg-type]
                                 profile="cia402", mode="lockstep",
                                 heartbeat_s=0.1)  # the master's wait for the first heartbeat: short
    assert isinstance(node.core, core402.Cia402Core)
    stop = threading.Event()
    server = threading.Thread(target=node.run, args=(stop,), daemon=True)
    bridge = Bridge(bus.peer, channel)
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    server.start()
    try:
        n = _node402(network)
        # python-canopen's reset_from_fault always waits this long before it leaves fault (its own
        # FIXME: the rising edge of bit 7 comes only with the transitions after the wait); the
        # VM's SLOW is for a slow guest, natively 0.2 s is plenty
        n.TIMEOUT_RESET_FAULT = 0.2
        n.nmt.wait_for_heartbeat(timeout=10)
        _remap(n)
        n.setup_402_state_machine(read_pdos=True)
        n.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        network.nmt.state = "OPERATIONAL"
        network.sync.start(0.02)
        rpdo, tpdo = n.rpdo[1], n.tpdo[3]
        rpdo[0x6071].raw = 0
        rpdo.start(0.02)
        n.state = "OPERATION ENABLED"
        p0 = tpdo[0x6064].raw
        rpdo[0x6071].raw = 100
        # until the motor has moved and C has run 20 cycles (not a fixed sleep: as soon as it is so)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (tpdo[0x6064].raw - p0 > 100 and node.core.c_syncs > 20):
            tpdo.wait_for_reception(SLOW)
        assert tpdo[0x6064].raw - p0 > 100
        c_before = node.core.c_syncs
        assert c_before > 20  # C ran the cycle in operation enabled
        rpdo.stop()
        err = n.emcy.wait(0x8250, timeout=10)
        assert err is not None and err.register & 0x11 == 0x11
        deadline = time.monotonic() + 5
        while not n.is_faulted() and time.monotonic() < deadline:
            n.check_statusword()
        assert n.is_faulted() and n.sdo[0x1003][1].raw == 0x8250
        rpdo[0x6071].raw = 0
        rpdo.start(0.02)
        n.reset_from_fault()
        assert n.state == "OPERATION ENABLED"
        c_reset = node.core.c_syncs
        deadline = time.monotonic() + 10
        while node.core.c_syncs <= c_reset + 5 and time.monotonic() < deadline:
            tpdo.wait_for_reception(SLOW)
        assert node.core.c_syncs > c_reset + 5  # back in C after the fault reset
        n.state = "SWITCH ON DISABLED"
        rpdo.stop()
        network.sync.stop()
    finally:
        network.disconnect()
        stop.set()
        server.join(5.0)
        bridge.close()
        bus.socket.close()
        bus.peer.close()
    st = node.get_stats()
    assert st["cia402"]["faults"] == {hex(0x8250): 1} and st["plant_core"] == "c"
