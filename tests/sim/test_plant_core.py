"""The emulator's C core (plant_py/core.py, controller_c/src/plant_core.c) sends the same frames as
the Python node, byte for byte, over whole scenarios in closed loop with the controller's own law.

Two PlantNodes, one per core, are fed the same bus traffic (NMT start, SYNC(k), the commands the C
law computes from the Python node's feedback) and every frame each sends is compared with ==:
through the raw-socket path (the C core writes on the node's socket; a SOCK_SEQPACKET socketpair
stands in for the CAN socket) and through python-can's send (the C core hands the frames back).
"""

from __future__ import annotations

import random
import socket
from pathlib import Path
from typing import Any

import pytest

from plant_py import core
from plant_py.node import PlantNode
from protocol import NMT_START, protocol
from protocol.frames import CAN_FRAME_SIZE, pack_frame, unpack_frame
from rig.inputs.case import load_case
from rig.sim.closedloop import make_law, wire_reference, wire_voltage

REPO = Path(__file__).resolve().parents[2]
P = protocol()


class _SockBus:
    """What RawSocketTransport needs of a SocketcanBus: .socket and set_filters."""

    def __init__(self) -> None:
        self.socket, self.peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.peer.setblocking(False)

    def set_filters(self, filters: Any) -> None:
        pass

    def close(self) -> None:
        self.socket.close()
        self.peer.close()


class _Side:
    """One node and the controller's end of its bus."""

    def __init__(self, case: Any, plant_core: str, mode: str, clock: Any) -> None:
        self.bus = _SockBus()
        self.node = PlantNode.from_config(self.bus, case.scenario.plant, case.node_ids, mode=mode,  # type: ignore[arg-type]
                                          dt_s=case.dt_s, raw=True, clock=clock, plant_core=plant_core)

    def send(self, arb_id: int, data: bytes) -> list[bytes]:
        self.bus.peer.send(pack_frame(arb_id, data))
        self.node.poll(0.0)
        out = []
        while True:
            try:
                out.append(self.bus.peer.recv(CAN_FRAME_SIZE))
            except BlockingIOError:
                return out


def _run(scenario: str, mode: str = "lockstep", cycles: int | None = None) -> tuple[list[PlantNode], int]:
    case = load_case(REPO / "scenarios" / scenario)
    t = [100.0]
    rng = random.Random(7)
    sides = [_Side(case, pc, mode, lambda: t[0]) for pc in ("python", "c")]
    laws = [make_law("c", ch, case.dt_s) for ch in case.controller.channels]
    n = case.cycles if cycles is None else cycles
    frames = 0
    try:
        for s in sides:
            s.node.start()
        boot = [s.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0)) for s in sides]
        assert boot[0] == boot[1]
        for k0 in range(n):
            k = k0 % 240 + 1
            t[0] += case.dt_s * (1.0 if mode == "lockstep" else rng.uniform(0.6, 1.4))
            out = [s.send(P.sync.frame_id, P.sync.pack(k)) for s in sides]
            assert out[0] == out[1], f"{scenario}: cycle {k0 + 1}: frames differ"
            frames += len(out[0])
            fb = {}
            for raw in out[0]:
                cid, dlc, data = unpack_frame(raw)
                kind = P.classify(cid)
                if kind is not None and kind[0] == "feedback":
                    fb[kind[1]] = P.kinds["feedback"].fmt.unpack(data[:dlc])[0]
            for i, nd in enumerate(case.node_ids):
                u = laws[i].step(fb.get(nd), wire_reference(float(case.w_ref_rad_s[k0, i])))
                cmd = P.kinds["command"].pack(wire_voltage(u), k, 0)
                got = [s.send(P.frame_id("command", nd), cmd) for s in sides]
                assert got[0] == got[1]
        stats = [s.node.get_stats() for s in sides]
        for st in stats:
            st.pop("plant_core")
            st.pop("io")
        assert stats[0] == stats[1]
        assert [s.node.plant.states for s in sides][0] == sides[1].node.plant.states
        return [s.node for s in sides], frames
    finally:
        for s in sides:
            s.bus.close()


def test_nominal_scenario_frames_equal_byte_for_byte() -> None:
    nodes, frames = _run("nominal_wr1.toml")
    assert nodes[1]._core is not None and nodes[1]._core.io == "c-write"
    assert nodes[1].get_stats()["plant_core"] == "c"
    assert frames >= 8 * 300


@pytest.mark.parametrize("scenario", ["j2e-3_wr2.toml", "ks0_wr1.toml", "mixed_channels.toml"])
def test_other_scenarios_frames_equal(scenario: str) -> None:
    nodes, _ = _run(scenario)
    assert nodes[1]._core is not None


def test_realtime_jittered_steps_equal() -> None:
    """Real time: the step is the wall-clock time between SYNCs (new coefficients each SYNC)."""
    nodes, _ = _run("nominal_wr1.toml", mode="realtime", cycles=200)
    assert nodes[1]._core is not None


def test_fault_scenario_keeps_python_path_and_same_frames(capfd: pytest.CaptureFixture[str]) -> None:
    nodes, _ = _run("fault_injection.toml")
    assert nodes[1]._core is None
    assert "plant core: python (the scenario has faults" in capfd.readouterr().err


def test_python_can_send_path_equal() -> None:
    """A bus without a raw socket: the C core hands the frames back to python-can's send."""
    import can

    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    chan = f"pc-{random.random()}"
    buses = [can.Bus(interface="virtual", channel=chan, receive_own_messages=False) for _ in range(3)]
    try:
        nodes = [PlantNode.from_config(b, case.scenario.plant, case.node_ids, dt_s=case.dt_s, plant_core=pc)
                 for b, pc in zip(buses[:2], ("python", "c"), strict=True)]
        assert nodes[1]._core is not None and nodes[1]._core.io == "python-send"
        ctl = buses[2]

        def send(arb_id: int, data: bytes) -> list[list[tuple[int, bytes]]]:
            ctl.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False))
            res: list[list[tuple[int, bytes]]] = [[], []]
            for nd in nodes:
                nd.poll(0.0)
            while (m := ctl.recv(0.0)) is not None:
                res[0].append((m.arbitration_id, bytes(m.data)))
            return res

        for nd in nodes:
            nd.start()
        send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
        for k in range(1, 60):
            got = send(P.sync.frame_id, P.sync.pack(k))[0]
            # both nodes answer on the same channel: each Truth/Feedback frame twice, same bytes
            assert len(got) == 16 and all(got.count(f) == 2 for f in got)
            for i, nd_id in enumerate(case.node_ids):
                volt = 1.5 * (i + 1) * (-1) ** (k // 20)
                send(P.frame_id("command", nd_id), P.kinds["command"].pack(volt, k, 0))
    finally:
        for b in buses:
            b.shutdown()


def test_missing_library_is_loud(monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str],
                                 tmp_path: Path) -> None:
    monkeypatch.setenv("ACTUATOR_PLANT_LIB", str(tmp_path / "nope.so"))
    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    side = _Side(case, "c", "lockstep", lambda: 0.0)
    try:
        assert side.node._core is None
        assert "WARNING: C plant core unavailable, falling back to the Python path" in capfd.readouterr().err
    finally:
        side.bus.close()
    with pytest.raises(ValueError, match="plant core"):
        core.select(side.node, "fortran")


def test_cli_rejects_a_bad_plant_core() -> None:
    import os
    import subprocess
    import sys

    base = [sys.executable, "-m", "plant_py", "--interface", "vcan-none", "--bustype", "virtual"]
    r = subprocess.run(base + ["--plant-core", "fortran"], capture_output=True, text=True, cwd=REPO,
                       timeout=60)
    assert r.returncode == 2 and "--plant-core" in r.stderr
    env = dict(os.environ, PLANT_PY_CORE="fortran")
    r = subprocess.run(base, capture_output=True, text=True, cwd=REPO, env=env, timeout=60)
    assert r.returncode == 2 and "PLANT_PY_CORE" in r.stderr and "fortran" in r.stderr
