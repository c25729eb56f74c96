"""How the emulator's node reaches the bus: one interface, two implementations.

:class:`RawSocketTransport` reads and writes ``struct can_frame`` on the socket of a python-can
``SocketcanBus`` directly: python-can's per-frame ``Bus.recv``/``Bus.send`` path managed 380
cycles/s in the emulated VM against 2970 on the raw socket (docs/reference.md §7).
:class:`PythonCanTransport` uses ``bus.recv``/``bus.send`` and serves any other python-can bus
(the ``virtual`` bus of the tests). The node (plant_py.node) knows only this interface.
"""

from __future__ import annotations

import errno
import select
import socket
import struct
import sys
import time
from collections.abc import Callable
from typing import Any, Protocol

import can

from protocol.frames import (
    CAN_EFF_FLAG,
    CAN_EFF_MASK,
    CAN_FRAME_SIZE,
    is_data_frame,
    pack_frame,
    unpack_frame,
    whole_frame_struct,
)

try:  # python-can imports it everywhere, but keep the node usable if a build lacks it
    from can.interfaces.socketcan import SocketcanBus
except ImportError:  # pragma: no cover
    SocketcanBus = None  # type: ignore[assignment,misc]

# A received frame: (11-bit ID, or 29-bit with CAN_EFF_FLAG; payload), or None when malformed
# (a short read, a remote or error frame, dlc > 8).
Received = tuple[int, bytes] | None
Sender = Callable[..., bool]  # sender(arb_id, *raw signal values) -> sent?

_ENOBUFS_TRIES = 20  # the interface queue is full for a moment: retry, 0.1 ms apart
_ENOBUFS_WAIT_S = 1e-4


class Transport(Protocol):
    kernel_filters: bool  # set_filters() filters in the kernel (saves wake-ups)
    name: str

    def send(self, arb_id: int, data: bytes) -> bool: ...

    def sender(self, fmt: struct.Struct, length: int) -> Sender: ...

    def recv(self, timeout_s: float) -> list[Received]: ...

    def set_filters(self, filters: list[dict[str, Any]]) -> None: ...


class RawSocketTransport:
    """struct can_frame on the raw socket of a SocketcanBus (the 50 Hz hot path)."""

    kernel_filters = True
    name = "raw-socket"

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.sock: socket.socket = bus.socket  # type: ignore[attr-defined]
        # One struct.pack for header + DBC payload per frame; "=" is native order, so only on
        # little-endian hosts (the DBC is little-endian).
        self._whole = sys.byteorder == "little"

    def _send_frame(self, frame: bytes) -> bool:
        for attempt in range(_ENOBUFS_TRIES):
            try:
                self.sock.send(frame)
                return True
            except OSError as exc:
                if exc.errno != errno.ENOBUFS or attempt == _ENOBUFS_TRIES - 1:
                    return False  # anything but a full queue is final
                time.sleep(_ENOBUFS_WAIT_S)
        return False

    def send(self, arb_id: int, data: bytes) -> bool:
        return self._send_frame(pack_frame(arb_id, data))

    def sender(self, fmt: struct.Struct, length: int) -> Sender:
        if not self._whole:
            return lambda arb_id, *v: self.send(arb_id, fmt.pack(*v))
        pack = whole_frame_struct(fmt.format, length).pack
        send_frame = self._send_frame
        return lambda arb_id, *v: send_frame(pack(arb_id, length, *v))

    def recv(self, timeout_s: float) -> list[Received]:
        sock = self.sock
        if timeout_s > 0 and not select.select([sock], [], [], timeout_s)[0]:
            return []
        out: list[Received] = []
        while True:
            try:
                raw = sock.recv(CAN_FRAME_SIZE, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return out
            if len(raw) != CAN_FRAME_SIZE:
                out.append(None)
                continue
            can_id, dlc, data = unpack_frame(raw)
            out.append((can_id & (CAN_EFF_FLAG | CAN_EFF_MASK), data[:dlc]) if is_data_frame(can_id, dlc)
                       else None)

    def set_filters(self, filters: list[dict[str, Any]]) -> None:
        self.bus.set_filters(filters)  # type: ignore[arg-type]


class PythonCanTransport:
    """python-can's Bus.recv/Bus.send: any python-can bus (the virtual bus of the tests)."""

    kernel_filters = False
    name = "python-can"

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def send(self, arb_id: int, data: bytes) -> bool:
        try:
            self.bus.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False))
        except can.CanError:
            return False
        return True

    def sender(self, fmt: struct.Struct, length: int) -> Sender:
        return lambda arb_id, *v: self.send(arb_id, fmt.pack(*v))

    def recv(self, timeout_s: float) -> list[Received]:
        out: list[Received] = []
        msg = self.bus.recv(timeout_s)
        while msg is not None:
            if msg.is_remote_frame or msg.is_error_frame or msg.is_fd and len(msg.data) > 8:
                out.append(None)
            else:
                aid = msg.arbitration_id | (CAN_EFF_FLAG if msg.is_extended_id else 0)
                out.append((aid, bytes(msg.data)))
            msg = self.bus.recv(0.0)
        return out

    def set_filters(self, filters: list[dict[str, Any]]) -> None:
        pass  # the node's decoder ignores what it does not consume


def transport_for(bus: can.BusABC, raw: bool | None = None) -> Transport:
    """The raw-socket transport on a SocketcanBus (unless raw=False), python-can's otherwise."""
    if raw is None:
        raw = SocketcanBus is not None and isinstance(bus, SocketcanBus)
    return RawSocketTransport(bus) if raw else PythonCanTransport(bus)
