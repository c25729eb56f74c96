"""The in-process emulator node on a socket pair, the one setup of the tests that drive a PlantNode
frame by frame without a bus: the node's CAN socket is one end of an AF_UNIX SOCK_SEQPACKET
socketpair (one datagram per struct can_frame, as on CAN_RAW; the kernel stamps them with
SO_TIMESTAMPNS when asked), the other end, non-blocking, is the controller's.

    with PairNode(case.scenario.plant, case.node_ids, mode="lockstep", dt_s=case.dt_s) as pn:
        pn.node.start()
        answer = pn.send(P.sync.frame_id, P.sync.pack(1))  # one poll: every frame the node sent
"""

from __future__ import annotations

import socket
from collections.abc import Sequence
from typing import Any

from plant_py.config import PlantConfig
from plant_py.node import PlantNode
from protocol.frames import CAN_FRAME_SIZE, pack_frame


def recv_all(sock: socket.socket) -> list[bytes]:
    """Every datagram waiting on a non-blocking socket."""
    out = []
    while True:
        try:
            out.append(sock.recv(CAN_FRAME_SIZE))
        except BlockingIOError:
            return out


class PairBus:
    """What RawSocketTransport needs of a SocketcanBus (.socket, set_filters); .peer: the other end."""

    def __init__(self) -> None:
        self.socket, self.peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.peer.setblocking(False)

    def set_filters(self, filters: Any) -> None:
        pass

    def close(self) -> None:
        self.socket.close()
        self.peer.close()


class PairNode:
    """A PlantNode on the raw-socket transport over a fresh PairBus (``kw``: PlantNode.from_config's,
    raw=True implied). close() (or leaving the ``with``) closes both ends; so does a failed
    construction."""

    def __init__(self, plant: PlantConfig, node_ids: Sequence[int], **kw: Any) -> None:
        self.bus = PairBus()
        try:
            self.node = PlantNode.from_config(self.bus, plant, node_ids, raw=True, **kw)  # type: ignore[arg-type]
        except BaseException:
            self.bus.close()
            raise

    def send(self, arb_id: int, data: bytes) -> list[bytes]:
        return self.send_raw([pack_frame(arb_id, data)])

    def send_raw(self, frames: list[bytes]) -> list[bytes]:
        """Queue these datagrams, then one poll: what the node sent."""
        for f in frames:
            self.bus.peer.send(f)
        self.node.poll(0.0)
        return recv_all(self.bus.peer)

    def close(self) -> None:
        self.bus.close()

    def __enter__(self) -> PairNode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
