"""The emulator's own per-cycle cost, natively, for each plant core (plant_py/core.py).

    python bench/bench_node_cycle.py [--cycles 20000] [--rounds 3]

No CAN needed: a PlantNode on the raw-socket transport over an AF_UNIX SOCK_SEQPACKET socketpair
(16-byte datagrams, as a CAN_RAW socket carries them), a Python peer playing the controller: per
cycle it sends SYNC(k), drains the eight Truth/Feedback frames, sends four commands. Times
``PlantNode.poll`` for the SYNC (SYNC -> the last TPDO written) and for the four commands, per core,
the cores alternating round by round so both see the same machine load; prints the medians and
their ratio. The VM figure (bench_lockstep.py) is what the issue's targets are about; this one
says where the emulator's time went.
"""

from __future__ import annotations

import argparse
import socket
import statistics
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:  # this checkout's plant_py, whatever is installed
    sys.path.insert(0, str(REPO))

from plant_py.config import PlantConfig  # noqa: E402
from plant_py.node import PlantNode  # noqa: E402
from protocol import NMT_START, protocol  # noqa: E402
from protocol.frames import pack_frame  # noqa: E402

P = protocol()


class _PairBus:
    """What RawSocketTransport needs of a SocketcanBus: .socket and set_filters."""

    def __init__(self) -> None:
        self.socket, self.peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.peer.setblocking(False)

    def set_filters(self, filters: Any) -> None:
        pass


def one_round(core: str, cycles: int) -> tuple[float, float, str]:
    """(µs per SYNC, µs per four commands, the core the node used)."""
    bus = _PairBus()
    node = PlantNode.from_config(bus, PlantConfig(), (1, 2, 3, 4), raw=True, plant_core=core)  # type: ignore[arg-type]
    node.start()
    bus.peer.send(pack_frame(P.nmt.frame_id, P.nmt.pack(NMT_START, 0)))
    node.poll(0.0)
    syncs = [pack_frame(P.sync.frame_id, P.sync.pack(k)) for k in range(1, 241)]
    cmds = [[pack_frame(P.frame_id("command", nd), P.kinds["command"].pack(2.0 * (-1) ** (k // 25), k, 0))
             for nd in (1, 2, 3, 4)] for k in range(1, 241)]
    t_sync = t_cmd = 0.0
    clock = time.perf_counter
    try:
        for i in range(cycles):
            k = i % 240
            while True:
                try:
                    bus.peer.recv(16)
                except BlockingIOError:
                    break
            bus.peer.send(syncs[k])
            t0 = clock()
            node.poll(0.0)
            t1 = clock()
            for c in cmds[k]:
                bus.peer.send(c)
            t2 = clock()
            node.poll(0.0)
            t_cmd += clock() - t2
            t_sync += t1 - t0
        used = node.get_stats()["plant_core"]
    finally:
        bus.socket.close()
        bus.peer.close()
    return t_sync / cycles * 1e6, t_cmd / cycles * 1e6, used


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=3)
    ns = ap.parse_args()
    res: dict[str, list[tuple[float, float]]] = {"c": [], "python": []}
    for r in range(ns.rounds):
        for core in ("c", "python"):
            s, c, used = one_round(core, ns.cycles)
            res[core].append((s, c))
            print(f"round {r + 1} [{core} core, node used {used}]: SYNC -> 8 TPDOs {s:.1f} us, "
                  f"4 commands {c:.1f} us, cycle {s + c:.1f} us", flush=True)
    med = {k: (statistics.median(x[0] for x in v), statistics.median(x[1] for x in v))
           for k, v in res.items()}
    for k, (s, c) in med.items():
        print(f"median, {k} core: SYNC {s:.1f} us + commands {c:.1f} us = {s + c:.1f} us per cycle")
    tot = {k: s + c for k, (s, c) in med.items()}
    print(f"ratio python / c per cycle: {tot['python'] / tot['c']:.2f}")


if __name__ == "__main__":
    main()
