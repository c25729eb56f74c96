"""python-canopen (third-party code) as the CANopen master of the emulator, over real vcan.

The emulator runs as its own process (``python -m plant_py --profile cia402``); the test is a
user with python-canopen 2.4.1 and our EDS: SDO reads of the mandatory objects, PDO ``read()``,
a remap through ``save()`` in pre-operational that the emulator then honours, NMT start, the
periodic SYNC producer (no counter byte), ``BaseNode402`` to OPERATION ENABLED in CST, the
motor moving, a command-timeout fault (EMCY 0x8250) and ``reset_from_fault()``
(docs/real-drives.md).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from protocol import gen_eds, od

canopen = pytest.importorskip("canopen")
REPO = Path(__file__).resolve().parents[2]
EDS = str(gen_eds.EDS_PATH)
SLOW = 3.0  # python-canopen's state-machine timeouts (0.4-0.8 s) are for real drives, not a ~40x slower VM


@pytest.fixture
def emulator(vcan: str, tmp_path: Path, no_strays: None) -> Iterator[tuple[str, Path]]:
    stats = tmp_path / "plant_stats.json"
    proc = subprocess.Popen([sys.executable, "-m", "plant_py", "--interface", vcan, "--profile", "cia402",
                             "--mode", "lockstep", "--nodes", "1", "--stats-json", str(stats), "--quiet"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_boot(vcan, proc)
        yield vcan, stats
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            out, _ = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        assert proc.returncode == 0, out


def _wait_boot(iface: str, proc: subprocess.Popen[str]) -> None:
    """Until the node's boot-up frame: Python start-up in the emulated VM takes up to a minute."""
    import can

    bus = can.Bus(interface="socketcan", channel=iface,
                  can_filters=[{"can_id": 0x701, "can_mask": 0x7FF, "extended": False}])
    try:
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline:
            assert proc.poll() is None, f"emulator exited: {proc.communicate()[0]}"
            if bus.recv(1.0) is not None:
                return
        pytest.fail("emulator sent no boot-up or heartbeat within 150 s")
    finally:
        bus.shutdown()


def _node402(network: object) -> object:
    node = canopen.BaseNode402(1, EDS)
    network.add_node(node)  # type: ignore[attr-defined]
    node.sdo.RESPONSE_TIMEOUT = SLOW
    for name in ("TIMEOUT_RESET_FAULT", "TIMEOUT_SWITCH_OP_MODE", "TIMEOUT_SWITCH_STATE_FINAL",
                 "TIMEOUT_SWITCH_STATE_SINGLE", "TIMEOUT_CHECK_TPDO"):
        setattr(node, name, SLOW)
    return node


def _remap(node: object) -> None:
    """RPDO1 = controlword + target torque, TPDO3 = statusword + position actual, in pre-operational."""
    n = node
    n.tpdo.read()  # type: ignore[attr-defined]
    n.rpdo.read()  # type: ignore[attr-defined]
    assert [v.index for v in n.tpdo[1]] == [od.RIG_FEEDBACK] * 3  # type: ignore[attr-defined]
    assert [v.length for v in n.rpdo[1]] == [32, 8, 8]  # type: ignore[attr-defined]
    r, t = n.rpdo[1], n.tpdo[3]  # type: ignore[attr-defined]
    r.clear()
    r.add_variable(0x6040)
    r.add_variable(0x6071)
    r.trans_type, r.enabled = 1, True
    r.save()
    t.clear()
    t.add_variable(0x6041)
    t.add_variable(0x6064)
    t.trans_type, t.enabled = 1, True
    t.save()
    n.sdo[0x1400][5].raw = 300  # type: ignore[attr-defined]  # command deadline: 300 ms
    n.tpdo[3].read()  # type: ignore[attr-defined]
    assert [v.index for v in n.tpdo[3]] == [0x6041, 0x6064] and n.tpdo[3].enabled  # type: ignore


def test_python_canopen_master_drives_the_emulator(emulator: tuple[str, Path]) -> None:
    iface, stats_path = emulator
    network = canopen.Network()
    network.connect(interface="socketcan", channel=iface)
    try:
        node = _node402(network)
        node.nmt.wait_for_heartbeat(timeout=10)  # type: ignore[attr-defined]
        assert node.sdo[0x1000].raw == 0x192  # type: ignore[attr-defined]
        assert [node.sdo[0x1018][s].raw for s in (1, 2, 3, 4)] == [  # type: ignore[attr-defined]
            od.VENDOR_ID, od.PRODUCT_CODE, od.REVISION, 1]
        assert node.sdo[0x1008].raw.startswith("actuator-hil")  # type: ignore[attr-defined]
        _remap(node)
        node.setup_402_state_machine(read_pdos=True)  # type: ignore[attr-defined]
        node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"  # type: ignore[attr-defined]
        network.nmt.state = "OPERATIONAL"
        network.sync.start(0.02)  # python-canopen's producer: SYNC without counter
        rpdo, tpdo = node.rpdo[1], node.tpdo[3]  # type: ignore[attr-defined]
        rpdo[0x6071].raw = 0
        rpdo.start(0.02)
        node.state = "OPERATION ENABLED"  # type: ignore[attr-defined]
        p0 = tpdo[0x6064].raw
        rpdo[0x6071].raw = 100  # 10 % of the rated 7 Nm: well above stiction (0.25 Nm)
        time.sleep(1.5)
        tpdo.wait_for_reception(SLOW)
        moved = tpdo[0x6064].raw - p0
        assert moved > 100, f"the motor moved {moved} counts in 1.5 s"
        # the master stops commanding: the drive's deadline faults it (0x6007 = 1: fault)
        rpdo.stop()
        err = node.emcy.wait(0x8250, timeout=10)  # type: ignore[attr-defined]
        assert err is not None and err.register & 0x11 == 0x11
        deadline = time.monotonic() + 5
        while not node.is_faulted() and time.monotonic() < deadline:  # type: ignore[attr-defined]
            node.check_statusword()  # type: ignore[attr-defined]
        assert node.is_faulted() and node.sdo[0x1001].raw == 0x11  # type: ignore[attr-defined]
        assert node.sdo[0x1003][1].raw == 0x8250  # type: ignore[attr-defined]
        rpdo[0x6071].raw = 0
        rpdo.start(0.02)
        node.reset_from_fault()  # type: ignore[attr-defined]
        assert node.state == "OPERATION ENABLED"  # type: ignore[attr-defined]
        node.state = "SWITCH ON DISABLED"  # type: ignore[attr-defined]
        rpdo.stop()
        network.sync.stop()
        network.nmt.state = "PRE-OPERATIONAL"
    finally:
        network.disconnect()
    time.sleep(0.2)


def test_python_canopen_sdo_aborts_over_vcan(emulator: tuple[str, Path]) -> None:
    iface, _ = emulator
    network = canopen.Network()
    network.connect(interface="socketcan", channel=iface)
    try:
        node = network.add_node(1, EDS)
        node.sdo.RESPONSE_TIMEOUT = SLOW
        node.nmt.wait_for_heartbeat(timeout=10)
        for fn, code in ((lambda: node.sdo.upload(0x1234, 0), 0x06020000),
                         (lambda: node.sdo.upload(0x1018, 7), 0x06090011),
                         (lambda: node.sdo.download(0x1000, 0, b"\0\0\0\0"), 0x06010002),
                         (lambda: node.sdo.download(0x1017, 0, b"\x01"), 0x06070013),
                         (lambda: node.sdo.download(0x6060, 0, b"\x08"), 0x06090030)):  # CSP: not emulated
            with pytest.raises(canopen.SdoAbortedError) as ei:
                fn()
            assert ei.value.code == code
        network.nmt.state = "OPERATIONAL"
        time.sleep(0.5)
        with pytest.raises(canopen.SdoAbortedError) as ei:
            node.sdo[0x1A00][0].raw = 0
        assert ei.value.code == 0x08000022  # PDO mapping: pre-operational only
    finally:
        network.disconnect()
