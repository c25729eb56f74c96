"""The emulator's whole 50 Hz path in C (plant_c/plant_loop.c), on top of the C core.

Path: ``c-loop``. With the C core (plant_py/core.py) on the node's raw socket, one ctypes call
(the GIL released) waits on the socket and, in bus order, decodes the node's Command frames,
handles its SYNC frames (the counter / gap / duplicate logic of :meth:`plant_py.core.CCore.on_sync`,
the exact plant's steps, Truth(k) then Feedback(k) sent with one ``sendmmsg``, the zero-order-hold
switch of :meth:`plant_py.node.PlantNode.zoh_switch`) and comes back to Python only for:

* a frame it does not own: NMT, SDO, heartbeats, unknown IDs, malformed frames, a SYNC without a
  counter or with a bad one, a SYNC a fault or an event touches (plant_loop_python_needed, the
  rule the C core uses too), and the first SYNC of a run (:meth:`CCore.on_sync` loads the plant
  into C there); Python handles it with the node's own ``handle`` and calls C again;
* the extra descriptor (the served emulator's request line) being readable;
* the caller's deadline (the next heartbeat, ``idle_exit_s``, the serve loop's checks);
* a signal (ppoll's EINTR: Python runs its handlers).

It may touch: the node's public interface and its :class:`plant_py.paths.SyncState`
(``node.sync``: counter, SYNC time, ``applied_V``, ``pending_V``, ``cmd_missing``), the NMT states,
``plant.t_s``, ``last_rx``, copied into C before every call and back after it, and the counters
C kept are added to ``node.stats``: the Python path can take over at any frame. It uses the C core
through its public methods and the library through plant_py/cbind.py. In real time the SYNC's
time is its receive stamp on CLOCK_MONOTONIC's time line (the clock of :func:`time.monotonic`;
plant_loop_sync_instant, the C twin of plant_py/latch.py's rule: a bad stamp counts and the
handling time, CLOCK_MONOTONIC read in the loop, serves); a node with another clock (tests) waits
in Python and has C handle what is queued, with that clock's value read after the wait and passed
in (no latch). ``--plant-core c-core`` keeps the C core's per-frame path. docs/plant.md,
"The per-SYNC paths".
"""

from __future__ import annotations

import ctypes
import os
import select as _select
import time
from typing import TYPE_CHECKING, Any

from plant_py import cbind, latch
from plant_py.cbind import (
    ID_ACTION,
    MAX_CH,
    MAX_WIN,
    N_IDS,
    PL_EXTRA,
    PL_FRAME,
    PL_ID_PYTHON,
    PL_LOAD_REFUSED,
)
from protocol import HB_OPERATIONAL

if TYPE_CHECKING:
    from plant_py.core import CCore
    from plant_py.node import PlantNode

__all__ = ["MAX_CH", "MAX_WIN", "N_IDS", "CLoop", "attach", "id_actions", "unavailable"]

_other_actions: bytes | None = None  # PlantNode.other_frame_action per ID: the same for every node


def id_actions(node: PlantNode) -> bytes:
    """plant_loop_t.id_action for this node: 0 (Python's) for every ID one of PlantNode.handle's
    handlers takes (PlantNode.taken_ids), else what handle would count for it
    (PlantNode.other_frame_action, which depends on the ID only: worked out once a process, ~80 ms
    in the emulated guest)."""
    global _other_actions
    if _other_actions is None:
        _other_actions = bytes(ID_ACTION[node.other_frame_action(i)] for i in range(N_IDS))
    out = bytearray(_other_actions)
    for i in node.taken_ids():
        if i < N_IDS:
            out[i] = PL_ID_PYTHON
    return bytes(out)


def unavailable(core: CCore) -> str:
    """Why this C core cannot have the C loop ("" when it can): not on the raw socket, or a
    library without it (a WARNING: rebuild). A library built from other definitions never gets
    here: cbind's load check stops with a PlantError naming the value."""
    if core.fd < 0:
        return "not on a raw socket: the C core hands its frames to python-can"
    lib = core.lib
    missing = cbind.missing_loop_functions(lib)
    if missing:  # a library built before these existed
        return (f"WARNING: C loop unavailable (no {', '.join(missing)} in the library: rebuild "
                "build/controller_c); the C core's per-frame path serves")
    return ""


def attach(core: CCore, node: PlantNode) -> CLoop | None:
    """The C loop for this C core, or None (unavailable(core) says why)."""
    if unavailable(core):
        return None
    cbind.bind_loop(core.lib)
    return CLoop(core, node)


class CLoop:
    """One node's C loop (see the module docstring): a SyncPath (plant_py/paths.py)."""

    name = "c-loop"
    long_wait = True

    def __init__(self, core: CCore, node: PlantNode) -> None:
        from plant_py.core import rule_state

        self.core = core
        core.loop = self
        # the step, the mode and the scenario's fault windows: a SYNC that ends in one, or reaches
        # the next event, goes back to Python (plant_loop_python_needed, as for the C core)
        st = self.st = rule_state(node)
        st.volt_scale = float(node.volt_lsb_V)
        st.sync_id = node.sync_id
        ctypes.memmove(st.id_action, id_actions(node), N_IDS)  # unknown IDs counted in C (a flood)
        self._faults = node.faults if node.faults.faults else None
        self.fixed_clock = node.clock is not time.monotonic
        st.use_fixed_now = 1 if self.fixed_clock else 0
        st.latch = 1 if node.latch else 0  # a SYNC's instant: its receive stamp (plant_py/latch.py)
        st.latch_max_age = latch.MAX_AGE_S
        self._st_ref = ctypes.byref(st)
        self._run = core.lib.plant_loop_run
        self.syncs = 0  # SYNCs handled in C (plant_stats "c_loop")
        self.returns = 0  # calls of plant_loop_run: each one a return to Python

    def on_sync(self, node: PlantNode, k: int, now: float) -> bool:
        """A SYNC Python received (the first one, one without a counter): the C core's."""
        return self.core.on_sync(node, k, now)

    def store(self, node: PlantNode) -> None:
        self.core.store(node)

    def poll(self, node: PlantNode, timeout_s: float) -> int:
        """PlantNode.poll: wait up to timeout_s for a frame, handle every frame queued; the count."""
        if not node.sync.started:
            node.start()
        node.heartbeat_if_due()
        if self.fixed_clock and timeout_s > 0:  # wait here: the clock's value is read after the wait
            if not _select.select([self.core.fd], [], [], timeout_s)[0]:
                return 0
            timeout_s = 0.0
        return self._serve(node, timeout_s, -1, idle=True)[1]

    def serve(self, node: PlantNode, timeout_s: float, extra_fd: int = -1) -> bool:
        """Serve the bus for timeout_s, no later than the next heartbeat; True when extra_fd is
        readable (returned at once)."""
        if not node.sync.started:
            node.start()
        node.heartbeat_if_due()
        timeout_s = min(timeout_s, max(0.0, node.sync.next_hb_s - node.clock()))
        if self.fixed_clock:  # another clock than time.monotonic: one wake-up at a time, as poll
            fds = [self.core.fd] + ([extra_fd] if extra_fd >= 0 else [])
            ready = _select.select(fds, [], [], timeout_s)[0]
            if extra_fd in ready:
                return True
            if ready:
                self._serve(node, 0.0, -1, idle=True)
            return False
        return self._serve(node, timeout_s, extra_fd, idle=False)[0] == PL_EXTRA

    def _serve(self, node: PlantNode, timeout_s: float, extra_fd: int, idle: bool) -> tuple[int, int]:
        """C until it returns for something other than a frame for Python: (reason, frames read)."""
        core, st, fd = self.core, self.st, self.core.fd
        st.idle_return = 1 if idle else 0
        t_end = time.monotonic() + timeout_s
        frames = 0
        while True:
            self._load(node)
            r = self._run(core.buf, self._st_ref, fd, extra_fd, timeout_s, core.rx, core.rx_lens,
                          core.rx_stamps)
            self.returns += 1
            frames += self._store(node)
            if r != PL_FRAME:
                break
            core.handle_other(node, st.hand)  # NMT, SDO, heartbeat, EFF/RTR, malformed, first SYNC
            # poll: every frame queued, no more waiting; serve: the rest of the time, no later than
            # the next heartbeat (an SDO write of 0x1017 or an NMT reset may have moved it)
            timeout_s = 0.0 if idle else max(0.0, min(t_end - time.monotonic(),
                                                      node.sync.next_hb_s - node.clock()))
        if r == PL_LOAD_REFUSED:
            raise cbind.load_refused_error(core.lib, core.buf)
        if r < 0:
            raise OSError(-r, os.strerror(-r))
        return r, frames

    def stats(self) -> dict[str, Any]:
        """plant_stats "c_loop": the SYNCs C handled and how often it returned to Python."""
        return {"c_loop": {"syncs": self.syncs, "returns": self.returns}}

    def _load(self, node: PlantNode) -> None:
        """The node's state -> C."""
        st, sy = self.st, node.sync
        st.counter = -1 if sy.counter is None else sy.counter
        if sy.t_last_sync_s is not None:
            st.t_last_sync = sy.t_last_sync_s
        st.t_plant = node.plant.t_s
        st.loaded = 1 if self.core.loaded else 0
        t_ev = node.events.next_t_s
        st.py_event = 0 if t_ev is None else 1
        st.py_event_t = 0.0 if t_ev is None else t_ev
        if self.fixed_clock:
            st.now_fixed = node.clock()
        applied, missing, nmt = sy.applied_V, sy.cmd_missing, node.nmt_state
        for i, v in enumerate(sy.pending_V):
            st.applied_v[i] = applied[i]
            st.has_pending[i] = v is not None
            st.pending_v[i] = 0.0 if v is None else v
            st.cmd_missing[i] = missing[i]
            st.op[i] = nmt[i] == HB_OPERATIONAL

    def _store(self, node: PlantNode) -> int:
        """C -> the node's state; the counters into node.stats. Returns the frames read."""
        st, sy = self.st, node.sync
        sy.counter = None if st.counter < 0 else st.counter
        if st.counter >= 0:
            sy.t_last_sync_s = st.t_last_sync
        node.plant.t_s = st.t_plant
        applied, pending, cmd_missing = sy.applied_V, sy.pending_V, sy.cmd_missing
        for i in range(len(pending)):
            applied[i] = st.applied_v[i]
            pending[i] = st.pending_v[i] if st.has_pending[i] else None
            cmd_missing[i] = bool(st.cmd_missing[i])
        stats = node.stats
        frames = st.frames_received
        if frames:
            node.last_rx = st.last_rx
        self.syncs += st.syncs
        for key in cbind.LOOP_STATS:
            v = getattr(st, key)
            if v:
                stats[key] += v
                setattr(st, key, 0)
        for c, key in enumerate(cbind.COUNTS):
            if st.counts[c]:
                stats[key] += st.counts[c]
                st.counts[c] = 0
        latched = stats["sync_latch"]
        for c, key in enumerate(latch.VERDICTS):
            if st.latch_counts[c]:
                latched[key] += st.latch_counts[c]
                st.latch_counts[c] = 0
        missing = stats["missing_commands"]
        for i in range(len(missing)):
            if st.missing[i]:
                missing[i] += st.missing[i]
                st.missing[i] = 0
            if st.op_synced[i]:  # a SYNC C answered ended this node's freeze (FaultInjector.report)
                if self._faults is not None:
                    self._faults.end_freeze(i)
                st.op_synced[i] = 0
        return frames
