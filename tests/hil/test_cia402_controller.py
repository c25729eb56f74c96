"""The C controller in ``profile = cia402`` over real vcan (docs/controller.md "Profiles").

(a) against four python-canopen ``LocalNode`` drives loaded from protocol/actuator.eds
    (tests/cia402_drive.py: python-canopen's SDO server and NMT slave, a few lines answering SYNC
    with the mapped TPDO and following the controlword), rig_host playing the references: bring-up,
    a few hundred cycles, shutdown;
(b) voltage mode against ``python -m plant_py --profile cia402`` on the nominal memo case, equal to
    the rig-profile run count for count and command for command;
(c) bring-up errors: exit 1 with node/object/reason, before the first SYNC.
"""

from __future__ import annotations

import struct
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from protocol import gen_eds
from rig.bus.plan import DEFAULT_CONTROLLER, plan_references
from rig.bus.plantserver import PlantServer
from rig.inputs import ctrlconfig
from rig.runner import run_scenario
from rig.score.result import ScenarioResult

canopen = pytest.importorskip("canopen")
from tests.cia402_drive import Drive402  # noqa: E402
from tests.lockstep_diff import assert_same_runs  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
SCN = REPO / "scenarios"
CYCLES = 300


class Sniffer:
    """Every frame on the bus, for the assertions (python-can, its own socket)."""

    def __init__(self, iface: str) -> None:
        import can

        self.bus = can.Bus(interface="socketcan", channel=iface)
        self.frames: list[tuple[int, bytes]] = []
        self.stop_at: float | None = None  # wall time of close(): the frames up to it are kept
        self.t = threading.Thread(target=self._run, daemon=True)
        self.t.start()

    def _run(self) -> None:
        # Until every frame sent before close() is read (in the slow VM the reader lags behind the
        # bus): the drives' heartbeats never let the bus go quiet, so the first frame stamped after
        # close() ends it (socket timestamps are wall time, in bus order), or a quiet bus.
        while True:
            m = self.bus.recv(0.5)
            if m is None:
                if self.stop_at is not None:
                    return
            elif self.stop_at is not None and m.timestamp > self.stop_at:
                return
            else:
                self.frames.append((m.arbitration_id, bytes(m.data)))

    def close(self) -> None:
        self.stop_at = time.time()
        self.t.join(120)
        assert not self.t.is_alive(), "the sniffer did not catch up with the bus within 120 s"
        self.bus.shutdown()


@pytest.fixture
def drives_net(vcan: str, no_strays: None) -> Iterator[canopen.Network]:
    net = canopen.Network()
    net.connect(interface="socketcan", channel=vcan)
    try:
        yield net
    finally:
        net.disconnect()


def _run_controller(vcan: str, tmp_path: Path, net: canopen.Network, cfg: ctrlconfig.ControllerConfig,
                    cycles: int, **drive_kw: object) -> tuple[int, str, list[Drive402], Sniffer]:
    drives = [Drive402(net, n, str(gen_eds.EDS_PATH), **(drive_kw if n == 2 else {}))  # type: ignore[arg-type]
              for n in range(1, 5)]
    ini = tmp_path / "ctl.ini"
    ini.write_text(ctrlconfig.dumps(cfg))
    plan = plan_references("localnode", vcan, "lockstep", cfg.dt_s, ini,
                           np.full((cycles, 4), 0.5), tmp_path)
    plan.refs_file.write_bytes(plan.refs_bytes())
    sniff = Sniffer(vcan)
    host = subprocess.Popen(plan.host_cmd(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert host.stdout is not None and host.stdout.readline().strip() == b"READY"
        for d in drives:
            d.boot()
        ctl = subprocess.run([str(DEFAULT_CONTROLLER), "--config", str(ini), "--interface", vcan,
                              "--cycles", str(cycles)], capture_output=True, text=True, timeout=900)
    finally:
        host.terminate()
        host.communicate(timeout=30)
        sniff.close()
    return ctl.returncode, ctl.stderr, drives, sniff


def _cfg(**kw: object) -> ctrlconfig.ControllerConfig:
    base = ctrlconfig.load(REPO / "controller_c" / "config" / "cia402_voltage.ini")
    # python-canopen's SDO server in the ~40x slower VM: generous SDO and start-up times
    return replace(base, sdo_timeout_ms=5000, node_wait_s=60.0, sync_timeout_s=3.0,  # type: ignore[arg-type]
                   peer_timeout_s=30.0, **kw)


def test_localnode_drives_bringup_cycles_shutdown(vcan: str, tmp_path: Path,
                                                   drives_net: canopen.Network) -> None:
    rc, err, drives, sniff = _run_controller(vcan, tmp_path, drives_net, _cfg(), CYCLES)
    assert rc == 0, err
    syncs = [i for i, (cid, _) in enumerate(sniff.frames) if cid == 0x080]
    assert len(syncs) == CYCLES
    for d in drives:
        assert d.log.controlwords == [0x06, 0x07, 0x0F, 0x06], (d.id, d.log.controlwords)
        writes = {(i, s): v for i, s, v in d.log.writes}
        assert writes[(0x6060, 0)] == b"\xff"
        assert writes[(0x1600, 1)] == struct.pack("<I", 0x60400010)
        assert writes[(0x1600, 2)] == struct.pack("<I", 0x20100020)
        assert writes[(0x1A02, 1)] == struct.pack("<I", 0x60410010)
        assert writes[(0x1A02, 2)] == struct.pack("<I", 0x60640020)
        # one command in every cycle, enable operation, after that cycle's SYNC
        assert [k for k, _ in d.log.rpdos] == list(range(1, CYCLES + 1)), d.id
        assert all(data[:2] == b"\x0f\x00" for _, data in d.log.rpdos)
        assert d.log.nmt[0] == (0x82, d.id) and d.log.nmt[-1] == (0x80, 0)
    # the disable (SDO 0x6040 = 6 on 0x600 + n) comes after the last SYNC, NMT pre-op after it
    last_sync = syncs[-1]
    tail = sniff.frames[last_sync:]
    nmt_preop = [i for i, (cid, data) in enumerate(tail) if cid == 0x000 and data == b"\x80\x00"]
    disables = [i for i, (cid, data) in enumerate(tail)
                if 0x601 <= cid <= 0x604 and data[1:3] == b"\x40\x60" and data[4] == 0x06]
    assert len(disables) == 4 and nmt_preop and max(disables) < nmt_preop[0]


@pytest.mark.parametrize("fault, expected", [
    ({"stuck": True}, "node 2 (channel 2): CiA 402 state machine stuck in SWITCH ON DISABLED"),
    ({"bad_mapping": True}, "node 2 (channel 2): 0x1A02:2 reads 0x606C0020, expected 0x60640020"),
    ({"abort_index": 0x6060}, "node 2 (channel 2): SDO write of 0x6060:0 aborted by the drive: "
                              "0x06010002 (attempt to write a read-only object)"),
])
def test_bringup_error_exits_1_before_the_first_sync(vcan: str, tmp_path: Path, drives_net: canopen.Network,
                                                     fault: dict[str, object], expected: str) -> None:
    rc, err, _drives, sniff = _run_controller(vcan, tmp_path, drives_net, _cfg(enable_timeout_s=3.0), 10,
                                              **fault)
    assert rc == 1, err
    assert expected in err
    assert not any(cid == 0x080 for cid, _ in sniff.frames), "a SYNC went out"


def test_cia402_voltage_lockstep_equals_rig_profile(vcan: str, tmp_path: Path, no_strays: None,
                                                    nominal_lockstep: ScenarioResult,
                                                    plant_server: PlantServer) -> None:
    """Same plant, same law: positions and commands of every cycle equal the rig-profile run's."""
    rig = nominal_lockstep
    co = run_scenario(SCN / "cia402_voltage_wr1.toml", vcan, tmp_path / "cia402", mode="lockstep",
                      plant_server=plant_server)
    assert rig.error is None and co.error is None, co.error
    for r in (rig, co):  # a timed-out lock-step cycle would make the runs differ for another reason
        assert (r.controller_stats or {})["missing_feedback"] == [0, 0, 0, 0], r.controller_stats
    assert rig.data is not None and co.data is not None
    assert co.data.cycles == rig.data.cycles == rig.cycles_expected
    n = rig.data.cycles
    assert_same_runs(rig, co, fields=("counts", "u_V"), n=n, labels=("rig profile", "cia402"))
    assert co.passed and [c.score.R_w for c in co.channels] == [c.score.R_w for c in rig.channels]
    ps = co.plant_stats or {}
    if ps.get("plant_core") == "c":  # the cia402 C path (plant_py/core402.py) ran the cycles once enabled
        assert ps["cia402"]["c_syncs"] >= n - 10, ps["cia402"]
