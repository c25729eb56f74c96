"""The cia402 profile's C path (plant_py/core402.py) over whole scenarios in closed loop with the
controller's own law: two cia402 PlantNodes, one per plant core, each on a SOCK_SEQPACKET
socketpair standing in for its CAN socket, are fed the same traffic (the SDO configuration and
bring-up controller_c/src/canopen/cia402.c performs, NMT start, SYNC(k), the host's references, the RPDOs
with controlword 0x0F and the target the C law computes from the Python node's TPDO3 position),
and every frame each sends, cycle by cycle, is compared with ==, then the statistics, the
dictionaries and the plant states."""

from __future__ import annotations

import socket
import struct
from pathlib import Path
from typing import Any

import pytest

from plant_py import core, core402
from plant_py.node import PlantNode
from protocol import NMT_START, od, protocol
from protocol.frames import CAN_FRAME_SIZE, pack_frame, unpack_frame
from rig.inputs.case import load_case
from rig.sim.closedloop import make_law, wire_reference

REPO = Path(__file__).resolve().parents[2]
P = protocol()
pytestmark = [pytest.mark.sim]
if core.load_library()[0] is None:
    pytest.skip("libactuator_plant.so not built", allow_module_level=True)



class _Side:
    def __init__(self, case: Any, plant_core: str) -> None:
        self.socket, self.peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.peer.setblocking(False)
        self.node = PlantNode.from_config(self, case.scenario.plant, case.node_ids,  # type: ignore[arg-type]
                                          mode="lockstep", dt_s=case.dt_s, raw=True, clock=lambda: 100.0,
                                          plant_core=plant_core, profile="cia402")

    def set_filters(self, filters: Any) -> None:
        pass

    def close(self) -> None:
        self.socket.close()
        self.peer.close()

    def send(self, *frames: tuple[int, bytes]) -> list[bytes]:
        for cid, data in frames:
            self.peer.send(pack_frame(cid, data))
        self.node.poll(0.0)
        out = []
        while True:
            try:
                out.append(self.peer.recv(CAN_FRAME_SIZE))
            except BlockingIOError:
                return out


def _bring_up(s: _Side, nodes: list[int], cst: bool) -> list[bytes]:
    """controller_c/src/canopen/cia402.c cia402_plan, then enable by SDO; every frame answered."""
    target, bits, mode = (0x6071, 16, od.MODE_CST) if cst else (od.VOLTAGE_TARGET, 32, od.MODE_VOLTAGE)
    writes = [(0x1400, 1, "I", 0x80000200), (0x1600, 0, "B", 0),
              (0x1600, 1, "I", od.mapping(0x6040, 0, 16)), (0x1600, 2, "I", od.mapping(target, 0, bits)),
              (0x1600, 0, "B", 2), (0x1400, 1, "I", 0x200), (0x1802, 1, "I", 0x380),
              (0x6060, 0, "b", mode), (0x6040, 0, "H", 0x06), (0x6040, 0, "H", 0x07), (0x6040, 0, "H", 0x0F)]
    out: list[bytes] = []
    for nd in nodes:
        for index, sub, fmt, v in writes:
            v = v + nd if index in (0x1400, 0x1802) and sub == 1 else v
            raw = struct.pack("<" + fmt, v)
            out += s.send((0x600 + nd, struct.pack("<BHB", 0x23 | ((4 - len(raw)) << 2), index, sub)
                           + raw.ljust(4, b"\0")))
    return out + s.send((P.nmt.frame_id, P.nmt.pack(NMT_START, 0)))


def _target(u: float, cst: bool) -> int:
    """cia402_target (controller_c/src/canopen/cia402.c) with w = 0: mV, or per mille of 7 Nm."""
    if not cst:
        return int(min(max(round(u / 0.001), -200000), 200000))
    return int(min(max(round(1000.0 * 1000.0 * 0.15 * u / 7000), -1000), 1000))


# the platform's loads at every step (plant_c/platload.c in the C path, the same term in Python)
@pytest.mark.parametrize("scenario, cst", [("cia402_voltage_wr1.toml", False), ("cia402_cst_wr1.toml", True),
                                           ("platform/heave_pitch.toml", False),
                                           ("platform/heave_pitch.toml", True)])
def test_cia402_closed_loop_frames_equal_with_either_core(scenario: str, cst: bool) -> None:
    case = load_case(REPO / "scenarios" / scenario)
    sides = [_Side(case, pc) for pc in ("python", "c")]
    laws = [make_law("c", ch, case.dt_s) for ch in case.controller.channels]
    nodes = list(case.node_ids)
    peak = 0
    try:
        for s in sides:
            s.node.start()
        boot = [_bring_up(s, nodes, cst) for s in sides]
        assert boot[0] == boot[1]
        for k0 in range(case.cycles):
            k = k0 % 240 + 1
            out = [s.send((P.sync.frame_id, P.sync.pack(k))) for s in sides]
            assert out[0] == out[1], f"{scenario}: cycle {k0 + 1}: frames differ"
            assert len(out[0]) == 3 * len(nodes)
            pos = {}
            for raw in out[0]:
                cid, dlc, data = unpack_frame(raw)
                if 0x381 <= cid <= 0x3FF:
                    pos[cid - 0x380] = struct.unpack_from("<Hi", data)[1]
                    peak = max(peak, abs(pos[cid - 0x380]))
            batch = [(P.frame_id("reference", nd), bytes(P.kinds["reference"].length)) for nd in nodes]
            for i, nd in enumerate(nodes):
                u = laws[i].step(pos.get(nd), wire_reference(float(case.w_ref_rad_s[k0, i])))
                batch.append((0x200 + nd, struct.pack("<Hh" if cst else "<Hi", 0x0F, _target(u, cst))))
            got = [s.send(*batch) for s in sides]
            assert got[0] == got[1]
        stats = [s.node.get_stats() for s in sides]
        assert stats[0]["cia402"].pop("c_syncs") == 0 and stats[1]["cia402"].pop("c_syncs") >= case.cycles - 1
        for st in stats:
            st.pop("plant_core")
            st.pop("plant_path")
            st.pop("wall_s")
        assert stats[0] == stats[1]
        assert stats[0]["cia402"]["rpdos"] == len(nodes) * case.cycles
        dicts = [[dict(d.values) for d in s.node.co.dicts] for s in sides]
        assert dicts[0] == dicts[1]
        assert sides[0].node.plant.states == sides[1].node.plant.states
        c = sides[1].node.core
        assert isinstance(c, core402.Cia402Core) and c.c_syncs >= case.cycles - 1
        if case.scenario.plant.platform is not None:
            assert stats[1]["platform_load_errors"] == 0 and c.platload is not None
        assert peak > 300  # counts: the loop drove the motors (0.5 rev at 600 counts/rev)
    finally:
        for s in sides:
            s.close()
