"""The SYNC latch (plant_py/latch.py, docs/realtime.md "The SYNC latch"): in real time every path of
the emulator takes a SYNC's instant from its receive stamp, on time.monotonic's time line; a bad
stamp is counted and the handling time serves. Natively, over an AF_UNIX SOCK_SEQPACKET socketpair:
the kernel stamps its datagrams with SO_TIMESTAMPNS (CLOCK_REALTIME, at the send) as a CAN_RAW
socket does."""

from __future__ import annotations

import ctypes
import math
import socket
import time

import pytest

from plant_py import cbind, core, latch
from plant_py.config import PlantConfig
from plant_py.node import PlantNode
from plant_py.transport import RawSocketTransport
from protocol import NMT_START, protocol
from protocol.frames import pack_frame
from tests.pairnode import PairBus, PairNode, recv_all

pytestmark = [pytest.mark.unit]
P = protocol()
NODES = (1, 2, 3, 4)
LIB = core.load_library()[0]
needs_lib = pytest.mark.skipif(LIB is None, reason="libactuator_plant.so not built")
V = {name: i for i, name in enumerate(latch.VERDICTS)}

# (stamp, now, previous instant or None) -> (instant, verdict)
CASES: list[tuple[float, float, float | None, float, str]] = [
    (10.0, 10.004, 9.98, 10.0, "stamped"),
    (10.0, 10.004, None, 10.0, "stamped"),  # the first SYNC
    (10.004, 10.004, 9.98, 10.004, "stamped"),  # handled at once
    (0.0, 10.004, 9.98, 10.004, "absent"),  # no SO_TIMESTAMPNS
    (-1.0, 10.004, 9.98, 10.004, "absent"),
    (math.nan, 10.004, 9.98, 10.004, "absent"),
    (math.inf, 10.004, 9.98, 10.004, "absent"),
    (9.97, 10.004, 9.98, 10.004, "non_monotonic"),  # before the previous SYNC
    (9.98, 10.004, 9.98, 10.004, "non_monotonic"),  # no step at all
    (10.5, 10.004, 9.98, 10.004, "out_of_range"),  # in the future: a huge gap the handling does not show
    (1e9, 10.004, 9.98, 10.004, "out_of_range"),
    (8.9, 10.004, None, 10.004, "out_of_range"),  # older than MAX_AGE_S (1 s)
    (9.004, 10.004, 8.0, 9.004, "stamped"),  # exactly MAX_AGE_S old: still taken
]


@pytest.mark.parametrize("stamp, now, last, instant, verdict", CASES)
def test_sync_instant(stamp: float, now: float, last: float | None, instant: float, verdict: str) -> None:
    assert latch.sync_instant(stamp, now, last) == (instant, V[verdict])


@needs_lib
def test_c_twin_gives_the_same_verdicts() -> None:
    """plant_loop_sync_instant (the C loop's rule) against sync_instant, case for case."""
    assert LIB is not None
    st = cbind.LoopState()
    st.latch_max_age = latch.MAX_AGE_S
    out = ctypes.c_double()
    for stamp, now, last, _, _ in CASES:
        st.counter = -1 if last is None else 7
        st.t_last_sync = 0.0 if last is None else last
        v = LIB.plant_loop_sync_instant(ctypes.byref(st), stamp, now, ctypes.byref(out))
        assert (out.value, v) == latch.sync_instant(stamp, now, last), (stamp, now, last)


def test_to_monotonic() -> None:
    off = 1_700_000_000_000_000_000 - 5_000_000_000  # CLOCK_REALTIME - CLOCK_MONOTONIC
    assert latch.to_monotonic_s(1_700_000_000_123_456_789, off) == 5.123456789
    assert latch.to_monotonic_s(0, off) == 0.0  # absent stays absent


def test_raw_transport_stamps_on_the_monotonic_time_line() -> None:
    """The kernel's CLOCK_REALTIME stamp, converted once: within the send's monotonic bracket."""
    bus = PairBus()
    try:
        tr = RawSocketTransport(bus)  # type: ignore[arg-type]
        tr.stamp_id = P.sync.frame_id
        t0 = time.monotonic()
        bus.peer.send(pack_frame(P.sync.frame_id, P.sync.pack(1)))
        t1 = time.monotonic()
        bus.peer.send(pack_frame(0x181, b"\x01"))
        time.sleep(0.01)
        got = tr.recv(0.0)
        assert got[1] == (0x181, b"\x01", 0.0)  # only the stamp ID's frames are stamped
        fr = got[0]
        assert fr is not None and fr[:2] == (P.sync.frame_id, bytes([1]))
        assert t0 - 1e-3 <= fr[2] <= t1 + 1e-3  # (1 ms: the offset's two clock reads)
    finally:
        bus.close()


@needs_lib
def test_c_receive_stamps_on_the_monotonic_time_line() -> None:
    assert LIB is not None
    bus = PairBus()
    try:
        RawSocketTransport(bus)  # type: ignore[arg-type]  # turns SO_TIMESTAMPNS on
        rx = ctypes.create_string_buffer(cbind.RX_BATCH * cbind.FRAME)
        lens = (ctypes.c_int * cbind.RX_BATCH)()
        stamps = (ctypes.c_double * cbind.RX_BATCH)()
        t0 = time.monotonic()
        bus.peer.send(pack_frame(P.sync.frame_id, P.sync.pack(1)))
        t1 = time.monotonic()
        time.sleep(0.01)
        assert LIB.plant_core_recv(bus.socket.fileno(), rx, lens, stamps, cbind.RX_BATCH) == 1
        assert t0 - 1e-3 <= stamps[0] <= t1 + 1e-3
    finally:
        bus.close()


def _configure_cia402(pn: PairNode) -> None:
    """Voltage mode, RPDO1 = controlword + target, enabled (as tests/unit/test_core402.py)."""
    from tests.unit.test_core402 import Rig

    rig = Rig.__new__(Rig)
    rig.bus, rig.node, rig.frames = pn.bus, pn.node, []  # type: ignore[assignment]
    rig.configure("voltage")


PATHS = [("python", "rig", "python"), ("c-core", "rig", "c-core"), ("c-loop", "rig", "c-loop"),
         ("python", "cia402", "cia402-python"), ("c", "cia402", "cia402-c")]


def _node(plant_core: str, profile: str) -> tuple[PlantNode, PairBus]:
    pn = PairNode(PlantConfig(), NODES, mode="realtime", plant_core=plant_core, profile=profile)
    if profile == "cia402":
        _configure_cia402(pn)
    else:
        pn.node.start()
        pn.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
    recv_all(pn.bus.peer)
    return pn.node, pn.bus


def _sync(node: PlantNode, bus: PairBus, k: int, handle_after_s: float) -> tuple[float, float]:
    """SYNC(k) sent, handled handle_after_s later: the send's monotonic bracket."""
    t0 = time.monotonic()
    bus.peer.send(pack_frame(P.sync.frame_id, P.sync.pack(k)))
    t1 = time.monotonic()
    time.sleep(handle_after_s)
    node.poll(0.0)
    recv_all(bus.peer)
    return t0, t1


@pytest.mark.parametrize("plant_core, profile, path", PATHS)
def test_every_path_integrates_the_stamps_not_the_wake_ups(plant_core: str, profile: str, path: str) -> None:
    """SYNC(2) is sent 20 ms after SYNC(1) and handled 40 ms late: the step is the 20 ms between
    the stamps (inside the sends' brackets), not the 60 ms between the handlings."""
    if LIB is None and path != "python" and path != "cia402-python":
        pytest.skip("libactuator_plant.so not built")
    node, bus = _node(plant_core, profile)
    try:
        assert node.path.name == path and node.latch
        a0, a1 = _sync(node, bus, 1, 0.0)
        time.sleep(0.02)
        b0, b1 = _sync(node, bus, 2, 0.04)
        st = node.get_stats()  # (the C paths' plant back into Python)
        assert b0 - a1 <= node.plant.t_s <= b1 - a0
        assert st["sync_latch"] == {"stamped": 2, "absent": 0, "non_monotonic": 0, "out_of_range": 0}
        if path == "c-loop":
            assert st["c_loop"]["syncs"] == 1  # SYNC(2) latched in C (SYNC(1) loads the plant in Python)
    finally:
        bus.close()


@pytest.mark.parametrize("plant_core, profile, path", PATHS)
def test_without_stamps_the_handling_time_serves_and_is_counted(plant_core: str, profile: str,
                                                                 path: str) -> None:
    """A socket without SO_TIMESTAMPNS: every SYNC counted absent, the step the handling times'."""
    if LIB is None and path != "python" and path != "cia402-python":
        pytest.skip("libactuator_plant.so not built")
    node, bus = _node(plant_core, profile)
    try:
        bus.socket.setsockopt(socket.SOL_SOCKET, 35, 0)  # SO_TIMESTAMPNS off
        a = time.monotonic()  # before SYNC(1)'s handling: a bracket that holds however slow the machine
        _sync(node, bus, 1, 0.0)
        time.sleep(0.02)
        _sync(node, bus, 2, 0.03)
        b = time.monotonic()
        st = node.get_stats()
        assert 0.05 <= node.plant.t_s <= b - a  # the handling times: the 30 ms delay included
        assert st["sync_latch"]["absent"] == 2 and st["sync_latch"]["stamped"] == 0
    finally:
        bus.close()


@pytest.mark.parametrize("plant_core", ["python", "c-core", "c-loop"])
def test_bad_stamps_are_counted_and_ignored(plant_core: str) -> None:
    """Stamps handed in through handle: zero, earlier than the previous SYNC, in the future, a
    second old. Each counted; the step is the handling time's; nothing raises."""
    if LIB is None and plant_core != "python":
        pytest.skip("libactuator_plant.so not built")
    node, bus = _node(plant_core, "rig")
    try:
        sid = P.sync.frame_id
        now = time.monotonic()
        node.handle(sid, bytes([1]), now - 0.001)  # stamped
        t_prev = node.sync.t_last_sync_s
        assert t_prev == now - 0.001
        for k, stamp in ((2, 0.0), (3, now - 0.5), (4, time.monotonic() + 5.0), (5, time.monotonic() - 2.0)):
            before = time.monotonic()
            node.handle(sid, bytes([k]), stamp)
            after = time.monotonic()
            assert before <= node.sync.t_last_sync_s <= after  # the handling time, not the stamp
        node.handle(sid, bytes([6]), time.monotonic())
        st = node.get_stats()
        assert st["sync_latch"] == {"stamped": 2, "absent": 1, "non_monotonic": 1, "out_of_range": 2}
        assert st["syncs"] == 6 and node.plant.t_s > 0 and math.isfinite(node.plant.t_s)
    finally:
        bus.close()


def test_lockstep_and_an_injected_clock_do_not_latch() -> None:
    for mode, clock in (("lockstep", time.monotonic), ("realtime", lambda: 5.0)):
        with PairNode(PlantConfig(), NODES, mode=mode, clock=clock) as pn:
            node = pn.node
            assert not node.latch and node.transport.stamp_id == -1
            node.handle(P.sync.frame_id, bytes([1]), 1.0)
            assert node.get_stats()["sync_latch"] == dict.fromkeys(latch.VERDICTS, 0)
