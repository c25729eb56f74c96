"""The ``cia402`` profile of the emulator: PDOs by mapping, the CiA 402 drive driving the motor,
the drive's own protection (docs/real-drives.md, docs/plant.md "Torque mode").

Per SYNC(k), after the node has advanced the physics to the SYNC instant: the process values are
sampled into the dictionary and every valid synchronous TPDO (transmission type 0..240; type n
goes out on every n-th SYNC) of every operational node is sent; the protection is checked (a
fault removes torque at once); then each motor gets its input for the next cycle from the
dictionary's targets as the RPDOs of the cycle left them (synchronous RPDO: actuated at the next
SYNC, the rig's zero-order hold, docs/reference.md §6). The motor is driven only in operation
enabled: mode -1 applies 0x2010 (mV) as the armature voltage, exactly today's physics; mode 10
(CST) applies the torque 0x6071 (per mille of 0x6076, limited by 0x6072) through the drive's
current loop, which removes the back-EMF from the plant's damping (docs/plant.md): ideal by
default, first order of bandwidth 0x2021 (Hz) when that is not 0; mode 9 (CSV) closes the
drive's velocity loop (PI gains 0x2020) on the target velocity 0x60FF (counts/s) through the
same current loop (plant_py/driveloop.py).

Path: cia402-python (``Cia402Process.on_sync``); cia402-c loads and stores this state through its
public attributes (plant_py/core402.py). It touches the dictionaries, drives and protection it
owns.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence

from plant_py.canopen.cia402 import FAULT, Drive402
from plant_py.canopen.objdict import NodeDict
from plant_py.canopen.pdo import Pdo, compile_pdo, decode, encode
from plant_py.driveloop import ChannelLoop, DriveLoops
from plant_py.model import Plant
from plant_py.protection import COMM_FAULTS, RPM, Protection
from protocol import FB_FAULT, FB_LOWER_STOP, FB_STUCK, FB_UPPER_STOP, HB_OPERATIONAL, od

KD_FRACTION = 0.02  # mechanical damping kD / (kT^2/ra), memo §2.2 (docs/reference.md §1)
_EMCY = struct.Struct("<HBIx")
_ERR_GENERIC, _ERR_COMM, _ERR_PROFILE = 0x01, 0x10, 0x20


def torque_mode_f(f_Nms_rad: float) -> float:
    """The plant's damping under an ideal current loop: kD only (f = kT^2/ra + kD, kD = 2 % of kT^2/ra)."""
    return f_Nms_rad * KD_FRACTION / (1.0 + KD_FRACTION)


class Cia402Process:
    def __init__(self, dicts: Sequence[NodeDict], drives: list[Drive402], plant: Plant,
                 nmt_state: Callable[[int], int], send: Callable[[int, bytes], None]) -> None:
        self.dicts, self.drives, self.plant = dicts, drives, plant
        self.nmt_state, self._send = nmt_state, send
        n = len(dicts)
        self.prot = Protection(n)
        self._f_volt = [p.f_Nms_rad for p in plant.params]  # each channel's f in voltage mode
        self._f_set = list(self._f_volt)  # the f this process last left in the plant
        self.loops = DriveLoops(n)  # the drive's inner loops: CSV, first-order current loop
        self.mode_in_plant = [od.MODE_VOLTAGE] * n
        self.tpdos: list[list[Pdo]] = [[] for _ in range(n)]
        self.rx: dict[int, tuple[int, Pdo | None]] = {}  # COB-ID -> (channel, RPDO or None = heartbeat)
        self.sync_n = 0
        self.faulted = [False] * n
        self._hb_watched = False
        self.stats: dict[str, int] = {"tpdos": 0, "rpdos": 0, "rpdos_rejected": 0,
                                      "rpdos_not_operational": 0, "emcy": 0,
                                      "c_syncs": 0}  # SYNCs the C path ran (plant_py/core402.py)
        self.faults: dict[str, int] = {}  # CiA error code (hex) -> times raised
        for i in range(n):
            self.reconfigure(i)

    def reconfigure(self, i: int) -> None:
        """Recompile channel i's PDOs, deadlines and consumer heartbeat from its dictionary."""
        d = self.dicts[i]
        self.rx = {c: v for c, v in self.rx.items() if v[0] != i}
        self.tpdos[i] = [p for c in range(0x1800, 0x1803) if (p := compile_pdo(d, c)) is not None]
        for c in (0x1400, 0x1401):
            p = compile_pdo(d, c)
            if p is not None:
                self.rx[p.cob_id] = (i, p)
        self.prot.rpdo_timeout_s[i] = int(d[(0x1400, 5)]) / 1000.0
        hb = int(d[(0x1016, 1)])
        self.prot.hb_node[i], self.prot.hb_timeout_s[i] = (hb >> 16) & 0x7F, (hb & 0xFFFF) / 1000.0
        if self.prot.hb_node[i]:
            self.rx[0x700 + self.prot.hb_node[i]] = (i, None)
        self.prot.overspeed_rad_s[i] = int(d[(0x6080, 0)]) * RPM
        # check_wall can fault only a drive that watches a heartbeat (node and time both set)
        prot = self.prot
        self._hb_watched = any(m and t for m, t in zip(prot.hb_node, prot.hb_timeout_s, strict=True))

    # -- frames ---------------------------------------------------------------------------------

    def on_frame(self, arb_id: int, data: bytes, t_s: float, t_wall: float) -> None:
        i, p = self.rx[arb_id]
        if p is None:
            self.prot.heartbeat_seen(arb_id - 0x700, t_wall)
            return
        if self.nmt_state(i) != HB_OPERATIONAL:
            self.stats["rpdos_not_operational"] += 1
            return
        if not decode(self.dicts[i], p, data):
            self.stats["rpdos_rejected"] += 1
            return
        self.stats["rpdos"] += 1
        self.prot.rpdo_seen(i, t_s)
        if (0x6060, 0) in p.keys:  # 0x6061 shows the mode in force, as after an SDO write (slave.py)
            self.dicts[i].set_local(0x6061, 0, self.dicts[i][(0x6060, 0)])
        if 0x6040 in (k[0] for k in p.keys):
            self.drives[i].controlword(int(self.dicts[i][(0x6040, 0)]))

    def poll(self, t_wall: float) -> None:
        if not self._hb_watched:
            return
        for i in range(len(self.dicts)):
            code = self.prot.check_wall(i, t_wall)
            if code is not None:
                self.fault(i, code)

    # -- the cycle ------------------------------------------------------------------------------

    def on_sync(self, k: int, applied_V: list[float]) -> None:
        self.sync_n += 1
        plant = self.plant
        counts = plant.counts()
        live = [i for i in range(len(self.dicts)) if self.nmt_state(i) == HB_OPERATIONAL]
        for i in live:
            in_fault = self.drives[i].state == FAULT
            if self.faulted[i] and not in_fault:
                self.fault_reset_seen(i)
            self.faulted[i] = in_fault
            self.sample(i, self.dicts[i], k, counts[i])
        # Higher-numbered TPDOs first, every node: whoever waits for every TPDO1 of cycle k has the
        # others too (the rig's Truth-before-Feedback rule, docs/architecture.md).
        for slot in range(2, -1, -1):
            for i in live:
                for p in self.tpdos[i]:
                    if p.slot == slot and p.trans_type <= 240 and \
                            (p.trans_type == 0 or self.sync_n % p.trans_type == 0):
                        self._send(p.cob_id, encode(self.dicts[i], p))
                        self.stats["tpdos"] += 1
        for i in range(len(self.dicts)):
            if i not in live:
                applied_V[i] = 0.0
                self._inner_loop(i, self.dicts[i], "hold")
                continue
            st = plant.states[i]
            code = self.prot.check_sync(i, plant.t_s, st.w_rad_s, st.at_stop)
            if code is not None:
                self.fault(i, code)
            self.drives[i].tick()
            applied_V[i] = self.motor_input(i, self.dicts[i])

    def sample(self, i: int, d: NodeDict, k: int, c: int) -> None:
        st, dr = self.plant.states[i], self.drives[i]
        c32 = ((c + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)
        status = (FB_UPPER_STOP if st.at_stop > 0 else FB_LOWER_STOP if st.at_stop < 0 else 0) | \
            (FB_STUCK if st.stuck else 0) | (FB_FAULT if dr.state == FAULT else 0)
        vals = {(0x2100, 1): c32, (0x2100, 2): status, (0x2100, 3): k, (0x6064, 0): c32,
                (0x6041, 0): dr.statusword, (0x603F, 0): dr.error_code,
                (0x2200, 1): st.w_rad_s, (0x2200, 2): st.accel_rad_s2}
        vel = st.w_rad_s * self.plant.params[i].counts_per_rev / (2 * math.pi)
        vals[(0x606C, 0)] = round(vel) if math.isfinite(vel) else 0
        for key, v in vals.items():
            d.set_local(key[0], key[1], v)

    def voltage_f(self, i: int) -> float:
        """Channel i's f as the voltage mode has it (what 0x2300 sub 3 means)."""
        return self._f_volt[i]

    def motor_input(self, i: int, d: NodeDict) -> float:
        mode = int(d[(0x6060, 0)])
        f_now = self.plant.params[i].f_Nms_rad
        if f_now != self._f_set[i]:  # an event (a scenario's, an SDO write of 0x2300:3) set a new f:
            self._f_volt[i] = f_now  # the voltage mode's; a torque mode keeps only its kD share
            if self.mode_in_plant[i] != od.MODE_VOLTAGE:
                self.plant.set_params(i, f_Nms_rad=torque_mode_f(f_now))
            self._f_set[i] = self.plant.params[i].f_Nms_rad
        if mode != self.mode_in_plant[i]:  # the drive's current loop in or out of the plant
            f = self._f_volt[i] if mode == od.MODE_VOLTAGE else torque_mode_f(self._f_volt[i])
            self.plant.set_params(i, f_Nms_rad=f)
            self._f_set[i] = f
            self.mode_in_plant[i] = mode
        if not self.drives[i].enabled:
            d.set_local(0x6077, 0, 0)
            self._inner_loop(i, d, "hold")
            return 0.0
        if mode == od.MODE_VOLTAGE:
            self._inner_loop(i, d, "hold")
            return int(d[(od.VOLTAGE_TARGET, 0)]) * 1e-3
        rated_Nm = int(d[(0x6076, 0)]) * 1e-3
        if mode == od.MODE_CSV:
            lp = self._inner_loop(i, d, "csv")
            d.set_local(0x6077, 0, max(-32768, min(32767, round(1000 * lp.torque_Nm / rated_Nm))))
            return int(d[(0x60FF, 0)]) * 2 * math.pi / self.plant.params[i].counts_per_rev
        permille = max(-int(d[(0x6072, 0)]), min(int(d[(0x6072, 0)]), int(d[(0x6071, 0)])))
        d.set_local(0x6077, 0, permille)
        torque_Nm = permille * 1e-3 * rated_Nm
        self._inner_loop(i, d, "cst" if int(d[(od.CURRENT_LOOP, 0)]) else "hold")
        return torque_Nm / self.plant.params[i].kt_ra_Nm_V

    def _inner_loop(self, i: int, d: NodeDict, kind: str) -> ChannelLoop:
        """Channel i's inner loop for the next cycle (plant_py/driveloop.py), set from the dictionary."""
        lp = self.loops.loops[i]
        if kind != lp.kind:
            lp.reset()
        lp.kind = kind
        lp.current_bw_hz = float(int(d[(od.CURRENT_LOOP, 0)]))
        lp.kp_Nms_rad = int(d[(od.VELOCITY_LOOP, 1)]) * 1e-3
        lp.ki_Nm_rad = int(d[(od.VELOCITY_LOOP, 2)]) * 1e-3
        lp.t_max_Nm = int(d[(0x6072, 0)]) * 1e-3 * int(d[(0x6076, 0)]) * 1e-3
        self.plant.inner = self.loops if self.loops.active else None
        return lp

    # -- faults ---------------------------------------------------------------------------------

    def fault(self, i: int, code: int) -> None:
        """Drive fault with a CiA error code: reaction per 0x6007 (communication) or 0x605E."""
        d, dr = self.dicts[i], self.drives[i]
        if code in COMM_FAULTS:
            if not dr.enabled:
                return  # a lost master matters to a drive that is driving (0x6007 applies in operation)
            option = int(d[(0x6007, 0)])
            if option == 0:
                return  # no action
            if option == 2:
                dr.controlword(0x00)  # disable voltage
            elif option == 3:
                dr.controlword(0x02)  # quick stop
            elif not dr.fault(code):
                return
        elif not dr.fault(code):
            return
        self.faults[hex(code)] = self.faults.get(hex(code), 0) + 1
        reg = _ERR_GENERIC | (_ERR_COMM if code in COMM_FAULTS else _ERR_PROFILE)
        d.set_local(0x1001, 0, reg)
        hist = [int(d[(0x1003, s)]) for s in range(1, 8)]
        for s, v in enumerate([code] + hist, start=1):
            d.set_local(0x1003, s, v)
        d.set_local(0x1003, 0, min(8, int(d[(0x1003, 0)]) + 1))
        self.emcy(i, code, reg)

    def emcy(self, i: int, code: int, reg: int) -> None:
        cob = int(self.dicts[i][(0x1014, 0)])
        if not cob & od.COB_INVALID:
            self._send(cob & 0x7FF, _EMCY.pack(code, reg, 0))
            self.stats["emcy"] += 1

    def fault_reset_seen(self, i: int) -> None:
        """The drive left fault: EMCY "error reset" (0x0000) and 0x1001 cleared (CiA 301)."""
        self.dicts[i].set_local(0x1001, 0, 0)
        self.emcy(i, 0x0000, 0)
