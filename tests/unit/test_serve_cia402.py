"""The served emulator's node factory (plant_py/serve.py ``_open_node``) for the ``cia402`` profile,
natively on python-can's virtual bus: each run gets a node exactly as a one-run
``python -m plant_py --profile cia402`` builds it, and nothing of an earlier run (its SDO writes,
PDO remapping, CiA 402 state, NMT state, physics, heartbeat period) reaches the next one, of
either profile. The same over vcan through ``rig run``'s server: tests/hil/test_fast_suite.py."""

from __future__ import annotations

import uuid
from pathlib import Path
from typing import Any

import can
import pytest

from plant_py import serve
from plant_py.canopen.cia402 import ENABLED, state_of
from plant_py.config import load_plant_file
from plant_py.errors import PlantError
from plant_py.node import PlantNode
from protocol import NMT_START, od
from tests.unit.test_canopen_drive import Master, P, _run

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.unit
SCN = REPO / "scenarios" / "cia402_voltage_wr1.toml"
_HB = range(0x701, 0x780)


def _request(profile: str, scenario: Path = SCN) -> dict[str, Any]:
    return {"scenario": str(scenario), "mode": "lockstep", "dt": 0.02, "nodes": [1, 2, 3, 4],
            "profile": profile}


def _snapshot(node: PlantNode) -> tuple[Any, ...]:
    """Everything a run could leave behind in a node: dictionary, drives, NMT, physics, timing."""
    return ([dict(d.values) for d in node.co.dicts], [dr.statusword for dr in node.co.drives],
            list(node.nmt_state), node.plant.t_s, [(s.theta_rad, s.w_rad_s) for s in node.plant.states],
            node.heartbeat_s, node.profile, node.get_stats()["syncs"])


def _served_run(channel: str, profile: str,
                dirty: bool = False) -> tuple[tuple[Any, ...], list[Any], PlantNode]:
    """One run on a fresh node from the factory: (snapshot at creation, frames per cycle, node)."""
    bus, node = serve._open_node(_request(profile), channel, "virtual", "python")
    master_bus = can.Bus(interface="virtual", channel=channel)
    try:
        first = _snapshot(node)
        m = Master(master_bus, node)
        node.start()
        while master_bus.recv(0.0) is not None:
            pass
        if profile == "cia402":
            for nd in (1, 2, 3, 4):
                m.voltage_rpdo(nd)
                if dirty:  # what a master may change that a later run must not see
                    m.sdo_write(nd, 0x1017, 0, "H", 37)
                    m.sdo_write(nd, 0x1800, 2, "B", 3)
                m.enable(nd, od.MODE_VOLTAGE)
        m.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
        cycles = _run(node, m, 73 if dirty else 60)
        frames = [{cid: data for cid, data in c.items() if cid not in _HB} for c in cycles]
        return first, frames, node
    finally:
        master_bus.shutdown()
        bus.shutdown()


def test_a_cia402_node_is_built_as_a_one_run_emulator_builds_it() -> None:
    bus, node = serve._open_node(_request("cia402"), f"s402-{uuid.uuid4().hex}", "virtual", "python")
    try:
        ref = PlantNode.from_config(bus, load_plant_file(SCN), (1, 2, 3, 4), mode="lockstep", dt_s=0.02,
                                    profile="cia402", plant_core="python")  # __main__'s --profile cia402
        assert _snapshot(node) == _snapshot(ref)
        assert node.heartbeat_s == 1.0 and node.co.heartbeat_ms(0) == 1000  # not the rig's 20 ms pre-op
    finally:
        bus.shutdown()
    with pytest.raises(PlantError, match="profile"):
        serve._open_node(_request("canopen"), "x", "virtual", "python")


def test_no_state_leaks_from_one_served_run_to_the_next() -> None:
    ch = f"s402-{uuid.uuid4().hex}"
    rig_alone = _served_run(ch, "rig")
    alone = _served_run(ch, "cia402")
    dirty_first, dirty, dirty_node = _served_run(ch, "cia402", dirty=True)
    assert dirty_node.co.heartbeat_ms(0) == 37 and state_of(dirty_node.co.drives[0].statusword) == ENABLED
    assert dirty_node.plant.t_s > 1.0  # the dirty run changed what a leak would carry over
    again = _served_run(ch, "cia402")
    rig_after = _served_run(ch, "rig")
    assert dirty_first == alone[0] == again[0]
    assert again[1] == alone[1]  # every TPDO byte of every cycle
    assert any(abs(P.kinds["truth"].fmt.unpack(c[0x281])[0]) > 1 for c in again[1])  # motors moved
    assert rig_after[0] == rig_alone[0] and rig_after[1] == rig_alone[1]
    assert len(rig_alone[1][5]) == 9  # Truth and Feedback of 4 nodes per cycle, the end-of-answer marker
