"""A CiA 402 drive made of python-canopen's ``LocalNode`` (third-party code) loaded from our EDS,
plus a few lines of test code: the SDO server, the object dictionary and the NMT slave are
python-canopen's; these lines only answer each SYNC with the TPDO the controller mapped
(statusword + position actual), follow the controlword like a 402 drive (shutdown -> READY TO
SWITCH ON, switch on -> SWITCHED ON, enable operation -> OPERATION ENABLED) and record what the
controller sent. Used by tests/hil/test_cia402_controller.py (over vcan) and, over the fakecan
shim, by tests/unit/test_cia402_fakecan.py. Nothing of protocol/ or plant_py/ is used except the
EDS file, so the C controller is checked against an independent CANopen stack.
"""

from __future__ import annotations

import struct
import threading
from dataclasses import dataclass, field
from typing import Any

import can
import canopen

SW_BY_CW = {0x06: 0x0231, 0x07: 0x0233, 0x0F: 0x0237}  # statusword after each controlword
SW_SWITCH_ON_DISABLED = 0x0250
SW_FAULT = 0x0218


@dataclass
class DriveLog:
    controlwords: list[int] = field(default_factory=list)  # SDO writes of 0x6040, in order
    writes: list[tuple[int, int, bytes]] = field(default_factory=list)  # every SDO write
    rpdos: list[tuple[int, bytes]] = field(default_factory=list)  # (SYNCs seen before it, data)
    syncs: int = 0
    nmt: list[tuple[int, int]] = field(default_factory=list)


class Drive402:
    """One drive on ``network``; ``stuck`` keeps it in SWITCH ON DISABLED; ``bad_mapping`` answers
    the TPDO mapping read with another object; ``abort_index`` aborts every write to it."""

    def __init__(self, network: canopen.Network, node_id: int, eds: str, *, stuck: bool = False,
                 bad_mapping: bool = False, abort_index: int | None = None, fault_at_sync: int = 0) -> None:
        self.net, self.id = network, node_id
        self.node = canopen.LocalNode(node_id, eds)
        network.add_node(self.node)
        self.log = DriveLog()
        self.stuck, self.bad_mapping, self.abort_index = stuck, bad_mapping, abort_index
        self.fault_at_sync = fault_at_sync
        self.statusword = SW_SWITCH_ON_DISABLED
        self.position = 0
        self.lock = threading.Lock()
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        network.subscribe(0x080, self._on_sync)
        network.subscribe(0x000, self._on_nmt)
        network.subscribe(0x200 + node_id, self._on_rpdo)

    def boot(self) -> None:
        self.node.nmt.send_command(0x82)  # state INITIALISING: the boot-up frame
        self.node.nmt.send_command(0x80)  # pre-operational: python-canopen starts the heartbeat

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        cmd, target = data[0], data[1]
        if target not in (0, self.id):
            return
        self.log.nmt.append((cmd, target))
        if cmd in (0x81, 0x82):  # a reset: boot-up again (python-canopen's slave only sets the state);
            self.boot()  # in the notifier thread, so the SDO writes that follow see it done

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == self.abort_index:
            raise canopen.sdo.SdoAbortedError(0x06010002)
        self.log.writes.append((index, subindex, bytes(data)))
        if index == 0x6040:
            cw = struct.unpack("<H", data)[0]
            self.log.controlwords.append(cw)
            with self.lock:
                if self.statusword != SW_FAULT and not self.stuck:
                    self.statusword = SW_BY_CW.get(cw & 0x8F, SW_SWITCH_ON_DISABLED)

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        if index == 0x6041:
            return self.statusword
        if index == 0x6061:  # mode display follows the mode written
            return int(self.node.sdo[0x6060].raw)
        if self.bad_mapping and index == 0x1A02 and subindex == 2:
            return 0x606C0020  # velocity actual where position actual is expected
        return None

    def _tpdo_id(self) -> int:
        raw = self.node.data_store.get(0x1802, {}).get(1)
        return (struct.unpack("<I", raw)[0] if raw else 0x380 + self.id) & 0x7FF

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.log.syncs += 1
        if self.fault_at_sync and self.log.syncs == self.fault_at_sync:
            self.statusword = SW_FAULT
            self.net.send_message(0x80 + self.id, struct.pack("<HBIB", 0x5530, 0x01, 0, 0))
        if self.node.nmt.state != "OPERATIONAL":
            return
        self.net.send_message(self._tpdo_id(), struct.pack("<Hi", self.statusword, self.position))

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.log.rpdos.append((self.log.syncs, bytes(data)))
        if len(data) == 6:  # controlword + armature voltage (mV): the shaft follows, 1 count per V
            self.position += struct.unpack_from("<i", data, 2)[0] // 1000


def virtual_network(channel: str) -> canopen.Network:
    net = canopen.Network(can.Bus(interface="virtual", channel=channel))
    net.connect()
    return net
