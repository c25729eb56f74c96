"""`rig tune` (rig/bus/tune.py, python-canopen) against the real controller's SDO server, natively:
the controller's CAN socket goes through the fakecan shim to this test, which bridges it to a
python-can virtual bus carrying python-canopen, and answers each SYNC with four feedback and four
reference frames. Writes with their commit take effect, --save writes an INI both parsers load
to the values read back, a refused commit names the key and the abort code (exit 2)."""

from __future__ import annotations

import signal
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from protocol import ctrlparams
from rig.bus import tune
from rig.inputs import ctrlconfig
from tests.unit.test_controller_cli import FRAME, FakeBus, _boot, _cfg

pytestmark = pytest.mark.unit
can = pytest.importorskip("can")
pytest.importorskip("canopen")


class PlantBridge:
    """fakecan socket <-> virtual bus; each SYNC answered with feedback and references."""

    def __init__(self, bus: FakeBus, channel: str, period_s: float = 0.002) -> None:
        self.fb, self.vbus = bus, can.Bus(interface="virtual", channel=channel)
        self.period_s = period_s
        self.stop = False
        self.counts = 0
        self.threads = [threading.Thread(target=f, daemon=True) for f in (self._up, self._down)]
        for t in self.threads:
            t.start()

    def _up(self) -> None:
        assert self.fb.conn is not None
        self.fb.conn.settimeout(0.2)
        while not self.stop:
            try:
                raw = self.fb.conn.recv(64)
            except TimeoutError:
                continue
            except OSError:
                return
            if not raw:
                return
            can_id, dlc, data = FRAME.unpack(raw)
            self.vbus.send(can.Message(arbitration_id=can_id, data=data[:dlc], is_extended_id=False))
            if can_id == 0x080:  # answered after the period, from a timer: this thread keeps forwarding
                timer = threading.Timer(self.period_s, self._answer, (data[0],))
                timer.daemon = True
                timer.start()

    def _answer(self, counter: int) -> None:
        self.counts += 3
        try:
            for ch in range(4):
                self.fb.send(0x181 + ch, struct.pack("<iHB", self.counts, 0, counter))
                self.fb.send(0x681 + ch, struct.pack("<iB", 10000, counter))
        except OSError:  # the controller has stopped
            return

    def _down(self) -> None:
        while not self.stop:
            msg = self.vbus.recv(0.05)
            if msg is not None and msg.arbitration_id == 0x600 + ctrlparams.SDO_NODE_ID_DEFAULT:
                try:
                    self.fb.send(msg.arbitration_id, bytes(msg.data))
                except OSError:
                    return

    def close(self) -> None:
        self.stop = True
        for t in self.threads:
            t.join(2)
        self.vbus.shutdown()


@pytest.fixture
def running(c_build: Path, tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[str]:
    """A running controller (memo_nl.ini) reachable on the virtual channel it yields; an indirect
    parameter sets the plant's cycle (s)."""
    period = getattr(request, "param", 0.002)
    bus = FakeBus(c_build, tmp_path, _cfg(sync_timeout_s=2.0, peer_timeout_s=10.0))
    _boot(bus)
    assert bus.recv() == (0x000, bytes([1, 0]))
    channel = f"tune-{tmp_path.name}"
    bridge = PlantBridge(bus, channel, period)
    try:
        yield channel
    finally:
        bus.proc.send_signal(signal.SIGTERM)
        try:
            bus.proc.wait(10)
        finally:
            bridge.close()
            bus.close()
            if bus.proc.poll() is None:
                bus.proc.kill()
                bus.proc.wait()


def _wait_for(node: object, want: dict[str, float], timeout_s: float = 20.0) -> dict[str, float | int]:
    """The values read back once every key of want has its value (or at the timeout): a channel's
    keys and the controller-wide ones are committed at cycle boundaries of their own."""
    end = time.monotonic() + timeout_s
    while True:
        vals = tune.read_all(node)
        if all(vals[k] == v for k, v in want.items()) or time.monotonic() > end:
            return vals
        time.sleep(0.05)


def _c_loads(c_build: Path, path: Path) -> str:
    """The C parser's verdict on a file: "" or its error line."""
    import ctypes

    lib = ctypes.CDLL(str(c_build / "libactuator_law.so"))
    lib.config_size.restype = ctypes.c_size_t
    lib.config_load.argtypes = [ctypes.c_char_p, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t]
    cfg = ctypes.create_string_buffer(lib.config_size())
    err = ctypes.create_string_buffer(512)
    return "" if lib.config_load(str(path).encode(), cfg, err, len(err)) == 0 else err.value.decode()


def test_write_show_and_save(running: str, tmp_path: Path, c_build: Path) -> None:
    with tune.connect(running, ctrlparams.SDO_NODE_ID_DEFAULT, 10.0, bustype="virtual") as node:
        base = tune.read_all(node)
        assert base["ch2.kp"] == 2.5 and base["ch1.nl_enable"] == 1 and base["sdo_node_id"] == 0x70
        todo = tune.parse_assignments(["ch2.kp=3.0", "ch2.ki=12", "fb_speed_limit_rad_s=300"])
        assert tune.write(node, todo) == ["ch2.kp", "ch2.ki", "fb_speed_limit_rad_s"]
        vals = _wait_for(node, {"ch2.kp": 3.0, "ch2.ki": 12.0, "fb_speed_limit_rad_s": 300.0})
    assert (vals["ch2.kp"], vals["ch2.ki"], vals["fb_speed_limit_rad_s"]) == (3.0, 12.0, 300.0)
    assert vals["ch1.kp"] == 2.5 and vals["ch3.ki"] == base["ch3.ki"]
    cfg = tune.to_config(vals)
    text = ctrlconfig.dumps(cfg)
    out = tmp_path / "saved.ini"
    out.write_text(text)
    again = ctrlconfig.load(out)
    assert _c_loads(c_build, out) == ""
    assert again == cfg and again.channels[1].kp == 3.0 and again.fb_speed_limit_rad_s == 300.0
    base_cfg = _cfg(sync_timeout_s=2.0, peer_timeout_s=5.0)
    assert again.channels[0] == base_cfg.channels[0]  # untouched keys read back exactly


def test_a_refused_commit_names_the_key_and_the_abort_code(running: str) -> None:
    with tune.connect(running, ctrlparams.SDO_NODE_ID_DEFAULT, 10.0, bustype="virtual") as node:
        todo = tune.parse_assignments(["ch3.a1=0", "ch3.a2=0", "ch3.a3=0"])
        with pytest.raises(tune.TuneError) as e:
            tune.write(node, todo)
        assert "key 'ch3.commit'" in str(e.value) and "abort 0x06040043" in str(e.value)
        assert e.value.exit_code == 2
        time.sleep(0.1)
        assert tune.read_all(node)["ch3.a1"] == 12.0  # nothing changed


@pytest.mark.parametrize("running", [1.0], indirect=True)  # a boundary each second: longer than a read
def test_the_command_writes_then_saves_the_values_in_force(running: str, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """rig tune KEY=VALUE --save in one call: the read-back waits for the cycle boundary."""
    import argparse

    out = tmp_path / "tuned.ini"
    ns = argparse.Namespace(assignments=["ch4.kp=3.5", "ch4.b3=0.7"], interface=running,
                            node=ctrlparams.SDO_NODE_ID_DEFAULT, show=True, save=str(out), timeout=10.0)
    assert tune.run(ns, bustype="virtual") == 0
    saved = ctrlconfig.load(out)
    assert saved.channels[3].kp == 3.5 and saved.channels[3].b[2] == 0.7
    text = capsys.readouterr().out
    assert "ch4.kp written" in text and "committed" in text and "[channel.4]" in text
