"""The emulator's per-SYNC work in C (plant_c/plant_core.c), called from the node.

Path: ``c-core``. For the ``rig`` profile with the exact integrator, one ctypes call per SYNC
steps every channel's exact plant (plant_c/plant_exact.c, the same port the sweep uses,
bit-equal to :meth:`plant_py.model.Plant.step`), latches the encoders, packs Truth(k) then
Feedback(k) with the DBC-generated C codec and writes the frames on the node's own raw socket (or
hands them back for python-can's send). On the raw socket the node's commands are decoded in C
too (:meth:`CCore.poll`). NMT, heartbeats, SDO, the zero-order hold and the statistics stay in
Python (plant_py/node.py). A scenario's plant faults and events are Python's: a SYNC they touch
(the one rule, plant_loop_python_needed in plant_c/plant_loop.c, called here through
ctypes) is handed to the node's Python path, with the state C had, and the C core answers the
SYNCs between them. E2E and ``rk4`` keep the Python path (:func:`python_path_reason`; the choice
is plant_py/selector.py's). On the raw socket, :mod:`plant_py.cloop` goes further: the whole
receive / SYNC loop in one C call. docs/plant.md, "The per-SYNC paths".

It may touch: the node's public interface (``node.sync``, ``node.stats``, ``node.plant``,
``node.faults``, ``node.events``, ``node.handle``, ``node.zoh_switch``, ``node.send_frame``) and
the library through plant_py/cbind.py. The C side owns the channel states while it runs;
:meth:`CCore.store` copies them back into the Python plant (for SDO reads and the statistics). A
plant changed from Python after the first SYNC (``set_state``, ``set_params``) is not seen by the
C core until it loads the plant again (after a SYNC answered in Python): only scenario events do
that, and their SYNC is answered in Python.
"""

from __future__ import annotations

import ctypes
import os
import select as _select
import sys
from typing import TYPE_CHECKING, Any

from plant_py import cbind
from plant_py.cbind import FRAME, MAX_CH, MAX_FRAMES, PARAM_FIELDS, RX_BATCH, load_library
from plant_py.config import TIME_TOL_S
from plant_py.model import Plant
from plant_py.paths import sync_steps
from protocol import HB_OPERATIONAL
from protocol.frames import CAN_EFF_FLAG, CAN_EFF_MASK, error_frame_id, is_data_frame, unpack_frame

if TYPE_CHECKING:
    from plant_py.cloop import CLoop
    from plant_py.node import PlantNode

__all__ = ["FRAME", "MAX_CH", "MAX_FRAMES", "MAX_FAULT_WINDOWS", "RX_BATCH", "CCore", "load_library",
           "python_path_reason"]
MAX_FAULT_WINDOWS = cbind.MAX_WIN
_D = ctypes.c_double


def python_path_reason(node: PlantNode) -> str:
    """Why this node's scenario needs the Python path ("" when the C core can serve it)."""
    if node.profile != "rig":
        return f"profile {node.profile}"
    if node.plant.integrator != "exact":
        return f"integrator {node.plant.integrator}"
    if node.plant.n_channels > MAX_CH:
        return f"{node.plant.n_channels} channels"
    if len(node.faults.faults) > MAX_FAULT_WINDOWS:
        return f"more than {MAX_FAULT_WINDOWS} faults"
    if node.e2e:
        return "E2E protection"
    if any(p.encoder_sign != 1 for p in node.plant.params):
        return "a reversed encoder (encoder_sign -1)"
    return load_reason(node)


def load_reason(node: PlantNode) -> str:
    """Why the node's load term keeps the Python path ("" when there is none or C has it: the
    platform's, plant_c/platload.c)."""
    load = node.plant.load
    if load is None or isinstance(load, cbind.CPlatformLoad):
        return ""
    from plant_py.platload import PlatformLoad  # numpy: only with a load term

    if not isinstance(load, PlatformLoad):
        return f"a load term the C paths do not have ({type(load).__name__})"
    return ""


def c_load_term(lib: ctypes.CDLL, node: PlantNode) -> cbind.CPlatformLoad | None:
    """The node's platform load term as its C twin (plant_c/platload.c), the one both the C path
    and the node's Python path step from then on: the C path passes its structs to C, a SYNC
    Python answers steps the same state through Plant.step, so nothing is copied at a hand-over.
    The two terms are bit-equal (tests/unit/test_sweep_platform_c.py). Made when the path is chosen,
    before the plant's first step, so both start at the neutral pose. None without a load term."""
    load = node.plant.load
    if load is None or isinstance(load, cbind.CPlatformLoad):
        return load
    from plant_py.platload import PlatformLoad

    assert isinstance(load, PlatformLoad), "load_reason keeps other terms on the Python path"
    if node.plant.t_s != 0.0:
        raise ValueError("plant core: the platform's C load term takes over before the first step only")
    term = cbind.CPlatformLoad(load.geo, lib, load.move_m)  # re-derived as often as the Python term
    node.plant.load = term
    return term


def set_load(lib: ctypes.CDLL, buf: ctypes.Array[ctypes.c_char], term: cbind.CPlatformLoad | None) -> None:
    """term's structs into a plant_core_t (or the plant402_t that starts with one): its steps apply
    the load term from now on."""
    if term is not None and lib.plant_core_set_load(buf, ctypes.byref(term.params),
                                                    ctypes.byref(term.state)) != 0:
        raise ValueError("plant core: the platform's load term needs 4 channels")


def raw_fd(node: PlantNode) -> int:
    """The node's raw socket when frames can be written whole on it (struct can_frame is native
    order: little-endian hosts only, as the raw transport's own sender), else -1."""
    tr = node.transport
    sock = getattr(tr, "sock", None)
    return sock.fileno() if sock is not None and getattr(tr, "whole_frames", False) else -1


def rule_state(node: PlantNode) -> cbind.LoopState:
    """A plant_loop_t with what plant_loop_python_needed reads that never changes: the step, the
    mode, the scenario's fault windows (PlantFault.active: lo <= t < hi, the same doubles)."""
    st = cbind.LoopState()
    st.counter = -1
    st.dt = node.dt_s
    st.time_tol = TIME_TOL_S  # the event-due tolerance C uses: Python's, not a copy
    st.lockstep = 1 if node.mode == "lockstep" else 0
    faults = node.faults.faults
    assert len(faults) <= cbind.MAX_WIN, "python_path_reason keeps more on the Python path"
    for w, f in enumerate(faults):
        st.py_lo[w], st.py_hi[w] = f.window_s
    st.py_n = len(faults)
    return st


def rule_load(st: cbind.LoopState, node: PlantNode) -> None:
    """The node's state plant_loop_python_needed reads -> st."""
    s = node.sync
    st.counter = -1 if s.counter is None else s.counter
    if s.t_last_sync_s is not None:
        st.t_last_sync = s.t_last_sync_s
    st.t_plant = node.plant.t_s
    t_ev = node.events.next_t_s
    st.py_event = 0 if t_ev is None else 1
    st.py_event_t = 0.0 if t_ev is None else t_ev


class CCore:
    """One node's C core: the plant state in C, one call per SYNC (a SyncPath, plant_py/paths.py)."""

    name = "c-core"
    long_wait = False

    def __init__(self, lib: ctypes.CDLL, node: PlantNode) -> None:
        self.lib = lib
        plant = node.plant
        n = plant.n_channels
        self.n = n
        self.buf = ctypes.create_string_buffer(lib.plant_core_size())
        params = (_D * (n * len(PARAM_FIELDS)))(*[float(getattr(p, f)) for p in plant.params
                                                   for f in PARAM_FIELDS])
        ids = ctypes.c_uint32 * n
        (wlo, alo), (whi, ahi) = node.truth_lims
        lims = cbind.truth_lims(wlo, alo, whi, ahi)
        if lib.plant_core_init(self.buf, n, params, node.dt_s, ids(*node.truth_ids), ids(*node.fb_ids),
                               lims) != 0:
            raise ValueError(f"plant core: {n} channels")
        lib.plant_core_set_step_done(self.buf, int(node.step_done))  # lock-step's end-of-answer marker
        self.platload = c_load_term(lib, node)  # kept alive: C holds pointers to its structs
        set_load(lib, self.buf, self.platload)
        self.loaded = False  # the Python plant's state goes to C at the first SYNC
        self.volts = (_D * n)()
        self.out = ctypes.create_string_buffer(MAX_FRAMES * FRAME)
        self.err = ctypes.c_int(0)
        self._err_ref = ctypes.byref(self.err)
        # Frames go straight onto the raw socket the node owns, else back to Python's send.
        self.fd = raw_fd(node)
        self.io = "c-write" if self.fd >= 0 else "python-send"
        self.sock = getattr(node.transport, "sock", None)
        # the receive side in C (poll): the node's commands decoded there, the rest in Python
        cmd_ids = sorted(node.cmd_index, key=node.cmd_index.__getitem__)
        lib.plant_core_set_cmd_ids(self.buf, ids(*cmd_ids))
        self.rx = ctypes.create_string_buffer(RX_BATCH * FRAME)
        self.rx_view = memoryview(self.rx)
        self.rx_lens = (ctypes.c_int * RX_BATCH)()
        self.rx_stamps = (_D * RX_BATCH)()  # receive stamps, time.monotonic's time line (plant_py/latch.py)
        self.pending = (_D * n)()
        self.got = ctypes.c_uint(0)
        self.counts = (ctypes.c_int * len(cbind.COUNTS))()
        self._got_ref = ctypes.byref(self.got)
        self._volt_scale = float(node.volt_lsb_V)
        self._dt_s = node.dt_s
        # faults or events: C answers the SYNCs between them, Python the ones they touch
        self._hybrid = bool(node.faults) or node.events.pending
        self._rule = rule_state(node)
        self._rule_ref = ctypes.byref(self._rule)
        self.loop: CLoop | None = None  # the whole receive / SYNC path in C once attached (cloop.py)

    def load(self, plant: Plant) -> None:
        """Python plant parameters (a scenario event may have changed them) and state -> C."""
        st = cbind.state_array()
        dt = self._dt_s
        for i, p in enumerate(plant.params):
            self.lib.plant_core_set_params(self.buf, i, (_D * len(PARAM_FIELDS))(
                *[float(getattr(p, f)) for f in PARAM_FIELDS]), dt)
        for i, s in enumerate(plant.states):
            cbind.put_state(st, s)
            self.lib.plant_core_set_state(self.buf, i, st)

    def store(self, node: PlantNode) -> None:
        """C state -> the node's Python plant (SDO reads, statistics)."""
        self.store_plant(node.plant)

    def store_plant(self, plant: Plant) -> None:
        if not self.loaded:
            return
        st = cbind.state_array()
        for i in range(self.n):
            self.lib.plant_core_get_state(self.buf, i, st)
            plant.states[i] = cbind.get_state(st)

    def stats(self) -> dict[str, Any]:
        return {}

    def on_sync(self, node: PlantNode, k: int, now: float) -> bool:
        """The Python path's SYNC (plant_py/paths.py PythonPath), the physics and TPDOs in C; False
        (nothing done) when this SYNC meets a fault or an event (plant_loop_python_needed): the
        node's Python path answers it, with the plant state C had, and the next SYNC C answers
        loads the plant again."""
        sync, stats = node.sync, node.stats
        prev = sync.counter
        gap, n_steps, h = sync_steps(node, k, now)
        if gap < 0:
            stats["sync_duplicates"] += 1
            return True
        if self._hybrid or node.events.pending:  # (an SDO write of 0x2300 adds an event mid-run)
            rule_load(self._rule, node)
            if self.lib.plant_loop_python_needed(self._rule_ref, k, now):
                self.store_plant(node.plant)
                self.loaded = False
                return False
        if not self.loaded:
            self.load(node.plant)
            self.loaded = True
        if gap:
            stats["sync_gaps"] += gap - 1
        if self._hybrid:
            node.faults.end_freezes(node.nmt_state)
        sync.counter = k
        sync.t_last_sync_s = now
        stats["syncs"] += 1
        self.volts[:] = sync.applied_V  # type: ignore[assignment]
        ops = bytes([st == HB_OPERATIONAL for st in node.nmt_state])
        nf = self.lib.plant_core_sync(self.buf, n_steps, h, self.volts, ops, bytes(sync.cmd_missing), k,
                                      self.fd, self.out, self._err_ref)
        if nf < 0:
            raise cbind.load_refused_error(self.lib, self.buf)
        plant = node.plant
        for _ in range(n_steps):
            plant.t_s += h  # as Plant.step adds it, step by step
        if self.fd >= 0:
            stats["frames_sent"] += nf - self.err.value
            stats["tx_errors"] += self.err.value
            self.err.value = 0
        else:
            raw = self.out.raw
            for j in range(nf):
                f = raw[j * FRAME:(j + 1) * FRAME]
                node.send_frame(int.from_bytes(f[:4], sys.byteorder), f[8:8 + f[4]])
        node.zoh_switch(k, prev)
        return True

    def poll(self, node: PlantNode, timeout_s: float) -> int:
        """plant_py.node.PlantNode.poll on the raw socket, the node's commands decoded in C.

        Frames are handled in bus order: a run of commands in C, then the next other frame (SYNC,
        NMT, SDO, unknown, malformed) through the node's own handle, then C again. Without the raw
        socket: the node's Python receive.
        """
        if self.fd < 0:
            return node.python_poll(timeout_s)
        if not node.sync.started:
            node.start()
        node.heartbeat_if_due()
        if timeout_s > 0 and not _select.select([self.fd], [], [], timeout_s)[0]:
            return 0
        lib, rx, lens, total = self.lib, self.rx, self.rx_lens, 0
        while True:
            n = lib.plant_core_recv(self.fd, rx, lens, self.rx_stamps, RX_BATCH)
            if n < 0:
                raise OSError(-n, os.strerror(-n))
            total += n
            i = 0
            while i < n:
                counter = node.sync.counter if node.sync.counter is not None else -1
                op = 0
                for ch, st in enumerate(node.nmt_state):
                    if st == HB_OPERATIONAL:
                        op |= 1 << ch
                j = lib.plant_core_commands(self.buf, rx, lens, i, n, counter, op, self._volt_scale,
                                            self.pending, self._got_ref, self.counts)
                if self.got.value:
                    got = self.got.value
                    for ch in range(self.n):
                        if got >> ch & 1:
                            node.sync.pending_V[ch] = self.pending[ch]
                    self.got.value = 0
                if j < n:
                    self.handle_other(node, j)
                i = j + 1
            if n < RX_BATCH:
                break
        if total:
            stats = node.stats
            for c, key in enumerate(cbind.COUNTS):
                if self.counts[c]:
                    stats[key] += self.counts[c]
                    self.counts[c] = 0
            stats["frames_received"] += total
            node.last_rx = node.clock()
        return total

    def serve(self, node: PlantNode, timeout_s: float, extra_fd: int = -1) -> bool:
        self.poll(node, timeout_s)
        return False

    def handle_other(self, node: PlantNode, j: int) -> None:
        """Frame j of the receive buffer through the node, as RawSocketTransport.recv parses it."""
        if self.rx_lens[j] != FRAME:
            node.stats["malformed_frames"] += 1
            return
        can_id, dlc, data = unpack_frame(bytes(self.rx_view[j * FRAME:(j + 1) * FRAME]))
        if is_data_frame(can_id, dlc):
            node.handle(can_id & (CAN_EFF_FLAG | CAN_EFF_MASK), data[:dlc], self.rx_stamps[j])
        elif (err := error_frame_id(can_id, dlc)) is not None:
            node.handle(err, data)
        else:
            node.stats["malformed_frames"] += 1
