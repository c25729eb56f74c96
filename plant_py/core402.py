"""The emulator's per-SYNC work in C for the ``cia402`` profile (plant_c/plant402.c).

Path: ``cia402-c``. While every drive is NMT operational and in operation enabled, in voltage
mode (-1) or CST (10), with mappings whose objects the C side knows, one ctypes call per SYNC
steps the exact plant
(CST's first-order current loop sub-stepped as plant_py/driveloop.py does), packs the TPDOs by
their mapping and sends them, runs the drive's per-SYNC protection (RPDO timeout 0x1400 sub 5 in
plant time, over-speed, end stop) and computes each motor's next input; the RPDOs are decoded in
C by their mapping, on the node's raw socket. The layouts come from the mapping objects: they are
compiled (plant_py/canopen/pdo.py) into descriptors at each start of C operation.

Everything else stays in Python (plant_py/canopen/drive.py, plant_py/node.py): SDO, NMT, the
state machine's transitions, EMCY, faults, the consumer heartbeat, remapping. Control goes back to
Python (:meth:`Cia402Core.store` copies the C state into the plant, the dictionaries, the
protection and the statistics) before any frame that could change what C relies on (NMT, SDO,
an RPDO whose controlword leaves operation enabled), when a drive left operation enabled between
SYNCs, and when a protection check trips (the fault is then applied in Python, in the same order
as drive.py's on_sync). At the next SYNC the eligibility is checked again and C is loaded again
from the Python state (the ``cia402-python`` path, plant_py/canopen/pypath.py, runs the SYNCs C
does not). docs/plant.md, "The per-SYNC paths".

It may touch: the node's public interface (``node.sync``, ``node.co402`` and the drives',
protection's and dictionaries' public attributes, ``node.handle``), and the library through
plant_py/cbind.py (every signature and plant402.h constant is declared there).
"""

from __future__ import annotations

import ctypes
import os
import select as _select
import struct
from typing import TYPE_CHECKING, Any

from plant_py import cbind
from plant_py import plant_defs as D
from plant_py.canopen.cia402 import ENABLED
from plant_py.canopen.pdo import Pdo
from plant_py.core import c_load_term, load_reason, raw_fd, set_load
from plant_py.paths import event_due, sync_steps
from plant_py.protection import EC_END_STOP, EC_OVERSPEED, EC_RPDO_TIMEOUT
from protocol import FB_FAULT, HB_OPERATIONAL, od
from protocol.frames import CAN_EFF_FLAG, CAN_EFF_MASK, error_frame_id, is_data_frame, unpack_frame

if TYPE_CHECKING:
    from plant_py.canopen.drive import Cia402Process
    from plant_py.node import PlantNode

FRAME = cbind.FRAME
RX_BATCH = cbind.RX_BATCH
MAX_CH = cbind.MAX_CH
MAX_FRAMES = cbind.P402_MAX_FRAMES
MAX_SLOT = cbind.P402_MAX_SLOT
N_D, N_I = cbind.P402_N_D, cbind.P402_N_I
_D_U, _D_TORQUE, _D_LAST = cbind.P402_D_U, cbind.P402_D_TORQUE, cbind.P402_D_LAST
_I_CW, _I_TQ = cbind.P402_I_CW, cbind.P402_I_TQ
_I_ARMED, _I_AT_STOP = cbind.P402_I_ARMED, cbind.P402_I_AT_STOP
_TRIPS = {cbind.P402_TRIP_RPDO_TIMEOUT: EC_RPDO_TIMEOUT, cbind.P402_TRIP_OVERSPEED: EC_OVERSPEED,
          cbind.P402_TRIP_END_STOP: EC_END_STOP}  # -> CiA error code
# What each sampled object carries (drive.py sample; plant402.h P402_S_*): tests/unit/test_core402.py
# checks this against the keys sample writes.
S_CONST = cbind.P402_S_CONST
SOURCES = {(0x2100, 1): cbind.P402_S_COUNTS, (0x6064, 0): cbind.P402_S_COUNTS,
           (0x2100, 2): cbind.P402_S_STATUS, (0x2100, 3): cbind.P402_S_K, (0x2200, 1): cbind.P402_S_W,
           (0x2200, 2): cbind.P402_S_ACCEL,
           (0x606C, 0): cbind.P402_S_VEL, (0x6077, 0): cbind.P402_S_TORQUE}
DRIVE_SAMPLED = {(0x6041, 0), (0x603F, 0)}  # statusword, error code: constant in operation enabled
# Read by drive.py motor_input / _inner_loop: an RPDO mapping them keeps the Python path.
DRIVE_INPUTS = {(0x6060, 0), (0x6072, 0), (0x6076, 0), (od.CURRENT_LOOP, 0), (od.VELOCITY_LOOP, 1),
                (od.VELOCITY_LOOP, 2)}
TARGETS = ((od.VOLTAGE_TARGET, 0), (0x6071, 0))  # slots 0 and 1 of every channel
_MODES = {od.MODE_VOLTAGE: cbind.P402_MODE_VOLTAGE, od.MODE_CST: cbind.P402_MODE_CST}
_C_COUNTS = (("tpdos", D.P402_C_TPDOS), ("rpdos", D.P402_C_RPDOS), ("rpdos_rejected", D.P402_C_REJECTED))
_I64 = ctypes.c_int64
_D = ctypes.c_double


def _kind(dtype: int) -> int:
    """P402_K_*: unsigned (and BOOLEAN), signed, REAL32."""
    if dtype == od.REAL32:
        return cbind.P402_K_REAL32
    signed = dtype in (od.INTEGER8, od.INTEGER16, od.INTEGER32)
    return cbind.P402_K_SIGNED if signed else cbind.P402_K_UNSIGNED


def _size(dtype: int) -> int:
    return od.TYPES[dtype][1] // 8


def static_reason(node: PlantNode) -> str:
    """Why this node can never use the cia402 C path ("" when it may)."""
    if node.plant.integrator != "exact":
        return f"integrator {node.plant.integrator}"
    if node.plant.n_channels > MAX_CH:
        return f"{node.plant.n_channels} channels"
    if node.faults:
        return "the scenario has faults"
    if node.e2e:
        return "E2E protection"
    if any(p.encoder_sign != 1 for p in node.plant.params):
        return "a reversed encoder (encoder_sign -1)"
    if reason := load_reason(node):
        return reason
    if node.events.pending:
        return "the scenario has plant events"
    if raw_fd(node) < 0:
        return f"the {node.transport.name} transport (the cia402 C path reads and writes the raw socket)"
    return ""


def dynamic_reason(node: PlantNode) -> str:
    """Why this SYNC needs the Python path ("" when C can run it from the Python state)."""
    co = node.co402
    assert co is not None
    rpdo_keys: list[set[tuple[int, int]]] = [set() for _ in co.dicts]
    for i, p in co.rx.values():
        if p is not None:
            for key, e in zip(p.keys, p.entries, strict=True):
                if key in SOURCES or key in DRIVE_SAMPLED or key in DRIVE_INPUTS or \
                        e.dtype in (od.REAL32, od.BOOLEAN):
                    return f"RPDO of node {node.nodes[i]} maps 0x{key[0]:04X}:{key[1]}"
                rpdo_keys[i].add(key)
    for i, d in enumerate(co.dicts):
        mode = int(d[(0x6060, 0)])
        if node.nmt_state[i] != HB_OPERATIONAL or co.drives[i].state != ENABLED or co.faulted[i]:
            return f"node {node.nodes[i]} not in operation enabled"
        if mode not in _MODES or mode != co.mode_in_plant[i]:
            return f"node {node.nodes[i]} mode {mode}"
        lp = co.loops.loops[i]
        bw = int(d[(od.CURRENT_LOOP, 0)])
        if lp.kind != ("cst" if mode == od.MODE_CST and bw else "hold") or lp.current_bw_hz != float(bw):
            return f"node {node.nodes[i]}: the drive's loop changes at this SYNC"
        for p in co.tpdos[i]:
            if any(key in rpdo_keys[i] or _size(e.dtype) not in (1, 2, 4)
                   for key, e in zip(p.keys, p.entries, strict=True)):
                return f"TPDO{p.slot + 1} of node {node.nodes[i]}: an object the C path does not sample"
    return ""


def _tpdo_desc(co: Cia402Process, i: int, p: Pdo) -> list[int]:
    """The TPDO's descriptor from the mapping: the head in the P402_TD_* order, then one entry in
    the P402_TE_* order per mapped object (plant_defs.P402_TPDO_DESC, P402_TPDO_ENTRY)."""
    head = {"cob": p.cob_id, "trans": p.trans_type, "slot": p.slot, "n": len(p.keys), "size": p.fmt.size}
    desc, off = [head[k] for k in D.P402_TPDO_DESC], 0
    dr, d = co.drives[i], co.dicts[i]
    for key, e in zip(p.keys, p.entries, strict=True):
        size, src, cbytes = _size(e.dtype), SOURCES.get(key, S_CONST), 0
        lo, hi = od.type_range(e.dtype) or (0, 0)
        if src == S_CONST:  # as pdo.encode packs it now (constant while C runs)
            v = dr.statusword if key == (0x6041, 0) else dr.error_code if key == (0x603F, 0) else d[key]
            v = float(v) if e.dtype == od.REAL32 else min(max(int(v), int(lo)), int(hi))
            cbytes = int.from_bytes(struct.pack(od.TYPES[e.dtype][2], v), "little")
        ent = {"src": src, "kind": _kind(e.dtype), "off": off, "size": size, "lo": int(lo), "hi": int(hi),
               "cbytes": cbytes}
        desc += [ent[k] for k in D.P402_TPDO_ENTRY]
        off += size
    assert off == p.fmt.size
    return desc


def _rpdo_desc(i: int, p: Pdo, slots: list[tuple[int, int]]) -> list[int]:
    """The RPDO's descriptor: the head in the P402_RD_* order, then one entry in the P402_RE_*
    order per mapped object; new keys get a slot."""
    cw = max((j for j, key in enumerate(p.keys) if key[0] == 0x6040), default=-1)
    head = {"cob": p.cob_id, "ch": i, "n": len(p.keys), "size": p.fmt.size, "cw_entry": cw}
    desc, off = [head[k] for k in D.P402_RPDO_DESC], 0
    for key, e in zip(p.keys, p.entries, strict=True):
        if key not in slots:
            slots.append(key)
        lo, hi = od.type_range(e.dtype) or (0, 0)
        ent = {"slot": slots.index(key), "kind": _kind(e.dtype), "off": off, "size": _size(e.dtype),
               "lo": int(lo if e.low is None else e.low), "hi": int(hi if e.high is None else e.high)}
        desc += [ent[k] for k in D.P402_RPDO_ENTRY]
        off += _size(e.dtype)
    return desc


class Cia402Core:
    """One cia402 node's C path: loaded from Python at a SYNC, stored back when Python takes over."""

    name = "cia402-c"
    long_wait = False

    def __init__(self, lib: ctypes.CDLL, node: PlantNode) -> None:
        self.lib, self.node = lib, node
        self.n = node.plant.n_channels
        self.buf = ctypes.create_string_buffer(lib.plant402_size())
        self.sock = node.transport.sock  # type: ignore[attr-defined]
        self.fd = raw_fd(node)
        self.io = "c-write"
        self.loaded = False
        self.synced = False  # a SYNC ran in C since the load: the dictionary's samples are C's
        self.last_k = 0
        self.slots: list[list[tuple[int, int]]] = []
        self.sampled: list[tuple[int, int]] = []  # (statusword, error code) at the load
        self.unload_ids: set[int] = set()
        self.watch_wall = True
        # IDs node._handle passes over without a count (other nodes' PDOs, the host's references):
        # those are dropped in C too, less the IDs this node consumes at the load.
        self.ignorable = frozenset(cid for cid in range(0x800)
                                   if (kind := node.p.classify(cid)) is not None
                                   and kind[0] not in ("command", "sync", "nmt"))
        self.out = ctypes.create_string_buffer(MAX_FRAMES * FRAME)
        self.err = ctypes.c_int(0)
        self.codes = (ctypes.c_int * MAX_CH)()
        self.trips = ctypes.c_uint(0)
        self.rx = ctypes.create_string_buffer(RX_BATCH * FRAME)
        self.rx_view = memoryview(self.rx)
        self.rx_lens = (ctypes.c_int * RX_BATCH)()
        self.rx_stamps = (ctypes.c_double * RX_BATCH)()  # receive stamps (plant_py/latch.py)
        self.cw_out = (ctypes.c_int * MAX_CH)()
        self.cw_got = ctypes.c_uint(0)
        self._refs = (ctypes.byref(self.err), ctypes.byref(self.trips), ctypes.byref(self.cw_got))
        self.reasons: dict[str, int] = {}  # why SYNCs took the Python path (statistics)
        self.platload = c_load_term(lib, node)  # shared with the Python path; C points at its structs
        self.c_syncs = 0  # SYNCs run in C

    # -- Python -> C ----------------------------------------------------------------------------

    def load(self, node: PlantNode) -> str:
        """Python state -> C; "" when loaded, else why not (the descriptors did not fit)."""
        co = node.co402
        assert co is not None
        lib, plant, n = self.lib, node.plant, self.n
        params = (_D * (n * len(cbind.PARAM_FIELDS)))(*[float(getattr(p, f)) for p in plant.params
                                                        for f in cbind.PARAM_FIELDS])
        if lib.plant402_init(self.buf, n, params, node.dt_s, co.sync_n) != 0:
            return f"{n} channels"
        set_load(lib, self.buf, self.platload)  # (plant402_init cleared it)
        st = cbind.state_array()
        for i, s in enumerate(plant.states):
            cbind.put_state(st, s)
            lib.plant_core_set_state(self.buf, i, st)
        self.slots = [list(TARGETS) for _ in range(n)]
        rpdos = [_rpdo_desc(i, p, self.slots[i]) for cob, (i, p) in co.rx.items()
                 if p is not None and cob not in node.co.rx_index
                 and cob not in (node.sync_id, node.nmt_id)]
        self.sampled = [(dr.statusword, dr.error_code) for dr in co.drives]
        for i in range(n):
            why = self._load_channel(node, co, i)
            if why:
                return why
        for desc in rpdos:
            if lib.plant402_add_rpdo(self.buf, (_I64 * len(desc))(*desc)) != 0:
                return f"RPDO 0x{desc[0]:X}: a layout the C path does not take"
        self.unload_ids = {node.nmt_id, *node.co.rx_index,
                           *(cob for cob, (_, p) in co.rx.items() if p is not None)}
        bits = bytearray(0x800 // 8)
        for cid in self.ignorable - {node.sync_id, node.nmt_id, *node.co.rx_index, *co.rx,
                                     *node.cmd_index}:
            bits[cid >> 3] |= 1 << (cid & 7)
        lib.plant402_set_ignore(self.buf, bytes(bits))
        prot = co.prot
        # only the consumer heartbeat (check_wall) can fault a drive between SYNCs while C runs
        self.watch_wall = any(m and t for m, t in zip(prot.hb_node, prot.hb_timeout_s, strict=True))
        self.loaded, self.synced = True, False
        return ""

    def _load_channel(self, node: PlantNode, co: Cia402Process, i: int) -> str:
        d, prot, lp = co.dicts[i], co.prot, co.loops.loops[i]
        mode = int(d[(0x6060, 0)])
        keys = self.slots[i]
        if len(keys) > MAX_SLOT:
            return f"node {node.nodes[i]}: {len(keys) - len(TARGETS)} RPDO-mapped objects"
        dv = {D.P402_D_BW_HZ: lp.current_bw_hz, D.P402_D_RATED_NM: int(d[(0x6076, 0)]) * 1e-3,
              D.P402_D_CPR: float(node.plant.params[i].counts_per_rev), D.P402_D_U: node.sync.applied_V[i],
              D.P402_D_TORQUE_STATE: lp.torque_Nm, D.P402_D_RPDO_TIMEOUT_S: prot.rpdo_timeout_s[i],
              D.P402_D_LAST_RPDO_S: prot.last_rpdo_s[i], D.P402_D_OVERSPEED: prot.overspeed_rad_s[i]}
        loop = D.P402_LOOP_CST if lp.kind == "cst" else D.P402_LOOP_HOLD
        iv = {D.P402_I_MODE: _MODES[mode], D.P402_I_LOOP: loop, D.P402_I_MAX_PM: int(d[(0x6072, 0)]),
              D.P402_I_CW: co.drives[i].cw, D.P402_I_TQ_ACT: int(d[(0x6077, 0)]),
              D.P402_I_ARMED: int(prot.armed[i]), D.P402_I_AT_STOP: prot.at_stop[i],
              D.P402_I_VOLT_SLOT: 0, D.P402_I_TORQUE_SLOT: 1}  # TARGETS' slots
        vals = [int(d[key]) for key in keys]
        self.lib.plant402_set_channel(self.buf, i, (_D * N_D)(*[dv[j] for j in range(N_D)]),
                                      (_I64 * N_I)(*[iv[j] for j in range(N_I)]),
                                      (_I64 * len(vals))(*vals), len(vals))
        for p in co.tpdos[i]:
            desc = _tpdo_desc(co, i, p)
            if self.lib.plant402_add_tpdo(self.buf, i, (_I64 * len(desc))(*desc)) != 0:
                return f"TPDO 0x{p.cob_id:X}: a layout the C path does not take"
        return ""

    # -- C -> Python ----------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        return {}

    def serve(self, node: PlantNode, timeout_s: float, extra_fd: int = -1) -> bool:
        self.poll(node, timeout_s)
        return False

    def store(self, node: PlantNode | None = None) -> None:
        """Python takes over: the C state into the plant, dictionaries, protection and statistics."""
        if not self.loaded:
            return
        node, lib = self.node, self.lib  # (one node per core: the argument is that node)
        co = node.co402
        assert co is not None
        self.loaded = False
        st = cbind.state_array()
        for i in range(self.n):
            lib.plant_core_get_state(self.buf, i, st)
            node.plant.states[i] = cbind.get_state(st)
        counts = node.plant.counts()
        dv, iv, sv, written = (_D * N_D)(), (_I64 * N_I)(), (_I64 * MAX_SLOT)(), ctypes.c_uint(0)
        for i in range(self.n):
            lib.plant402_get_channel(self.buf, i, dv, iv, sv, ctypes.byref(written))
            d, prot = co.dicts[i], co.prot
            node.sync.applied_V[i] = dv[_D_U]
            co.loops.loops[i].torque_Nm = dv[_D_TORQUE]
            prot.last_rpdo_s[i], prot.armed[i] = dv[_D_LAST], bool(iv[_I_ARMED])
            prot.at_stop[i] = int(iv[_I_AT_STOP])
            for s, key in enumerate(self.slots[i]):
                if written.value >> s & 1:
                    d.set_local(key[0], key[1], int(sv[s]))
            if self.synced:  # what drive.py sample and _motor_input left at the last SYNC
                co.sample(i, d, self.last_k, counts[i])
                d.set_local(0x2100, 2, int(d[(0x2100, 2)]) & ~FB_FAULT)  # sampled in operation enabled
                d.set_local(0x6041, 0, self.sampled[i][0])
                d.set_local(0x603F, 0, self.sampled[i][1])
                d.set_local(0x6077, 0, int(iv[_I_TQ]))
        c = (_I64 * (1 + D.P402_N_COUNTS))()  # sync_n, then the P402_C_* counts
        lib.plant402_get_counts(self.buf, c)
        co.sync_n = int(c[0])
        co.stats["c_syncs"] = self.c_syncs
        for name, j in _C_COUNTS:
            co.stats[name] += int(c[1 + j])

    # -- the cycle ------------------------------------------------------------------------------

    def on_sync(self, node: PlantNode, k: int, now: float) -> bool:
        """plant_py.node.PlantNode._on_sync for the cia402 profile in C; False: Python runs it."""
        if event_due(node, k, now):  # an SDO write of 0x2300 (plant_py/node.py stage_change)
            self.store()
            self.reasons["a plant event at this SYNC"] = self.reasons.get("a plant event at this SYNC", 0) + 1
            return False
        if not self.loaded:
            why = dynamic_reason(node) or self.load(node)
            if why:
                self.reasons[why] = self.reasons.get(why, 0) + 1
                return False
        stats = node.stats
        gap, n_steps, h = sync_steps(node, k, now)
        if gap < 0:
            stats["sync_duplicates"] += 1
            return True
        if gap:
            stats["sync_gaps"] += gap - 1
        node.sync.counter = k
        node.sync.t_last_sync_s = now
        stats["syncs"] += 1
        plant = node.plant
        for _ in range(n_steps):
            plant.t_s += h  # as Plant.step adds it, step by step
        nf = self.lib.plant402_sync(self.buf, n_steps, h, plant.t_s, k, self.fd, self.out, self._refs[0],
                                    self.codes, self._refs[1])
        if nf < 0:
            raise cbind.load_refused_error(self.lib, self.buf)
        self.last_k, self.synced = k, True
        self.c_syncs += 1
        stats["frames_sent"] += nf - self.err.value
        stats["tx_errors"] += self.err.value
        self.err.value = 0
        if self.trips.value:
            self._trip(node, self.trips.value)
        return True

    def _trip(self, node: PlantNode, mask: int) -> None:
        """A protection check tripped in C: Python applies the fault (drive.py on_sync's order)."""
        self.store()
        co = node.co402
        assert co is not None
        for i in range(self.n):
            if mask >> i & 1:
                co.fault(i, _TRIPS[self.codes[i]])
                co.drives[i].tick()
                node.sync.applied_V[i] = co.motor_input(i, co.dicts[i])

    def poll(self, node: PlantNode, timeout_s: float) -> int:
        """plant_py.node.PlantNode.poll on the raw socket, this node's RPDOs decoded in C."""
        if not node.sync.started:
            node.start()
        node.heartbeat_if_due()
        co = node.co402
        assert co is not None
        if self.loaded and self.watch_wall and any(dr.state != ENABLED for dr in co.drives):
            self.store()  # a wall-clock fault (consumer heartbeat) between SYNCs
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
                j = lib.plant402_rpdos(self.buf, rx, lens, i, n, node.plant.t_s, self.cw_out,
                                       self._refs[2]) if self.loaded else i
                if self.cw_got.value:
                    for ch in range(self.n):
                        if self.cw_got.value >> ch & 1:
                            co.drives[ch].cw = self.cw_out[ch]
                    self.cw_got.value = 0
                if j < n:
                    self._handle_other(node, j)
                i = j + 1
            if n < RX_BATCH:
                break
        if total:
            node.stats["frames_received"] += total
            node.last_rx = node.clock()
        return total

    def _handle_other(self, node: PlantNode, j: int) -> None:
        """Frame j through the node (as RawSocketTransport.recv parses it), C stored back first
        when the frame may change what C relies on."""
        if self.rx_lens[j] != FRAME:
            node.stats["malformed_frames"] += 1
            return
        can_id, dlc, data = unpack_frame(bytes(self.rx_view[j * FRAME:(j + 1) * FRAME]))
        if (err := error_frame_id(can_id, dlc)) is not None:
            node.handle(err, data)  # the CAN error state (plant_py.canopen.errstate)
            return
        if not is_data_frame(can_id, dlc):
            node.stats["malformed_frames"] += 1
            return
        arb = can_id & (CAN_EFF_FLAG | CAN_EFF_MASK)
        if self.loaded and arb in self.unload_ids:
            self.store()
        node.handle(arb, data[:dlc], self.rx_stamps[j])
