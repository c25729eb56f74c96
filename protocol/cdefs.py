"""The one source of every constant and struct layout that C and Python share.

Each :class:`Unit` below becomes a C header (controller_c/generated/ or plant_c/generated/) and a
Python module beside the Python code that uses it; ``python -m protocol.gen_cdefs`` writes both, and
tests/unit/test_cdefs.py fails when a checked-in file differs from what it writes. A unit with a
``table`` also gets a C source compiled into its library: a function that reports every value as
the library was built, which the Python module's ``check()`` compares at load (a library built
from other definitions is an error naming the value). docs/architecture.md, "Shared C/Python
definitions".

Why a Python declaration and not the C headers parsed: the flat-array orders (the law's
parameters, the plant's parameters) existed only in C comments, and a struct layout parsed out
of C would need a C parser; a list here is read by both generators as it is.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Const:
    """``#define NAME value`` / ``NAME = value``. A str value is an expression over earlier names."""

    name: str
    value: int | str
    doc: str = ""
    hex: bool = False


@dataclass(frozen=True)
class Enum:
    """Consecutive integers from ``start``; ``count`` (if any) is one past the last member.
    ``names_macro``: also the members' lower-case names after ``strip`` (C: an initialiser macro,
    Python: a tuple), for config keywords."""

    members: tuple[tuple[str, str], ...]
    doc: str = ""
    count: str = ""
    start: int = 0
    names_macro: str = ""
    strip: str = ""

    def c_members(self) -> tuple[tuple[str, str], ...]:
        return self.members

    def numbered(self) -> list[tuple[int, tuple[str, str]]]:
        return [(self.start + i, m) for i, m in enumerate(self.members)]

    def count_value(self) -> int:
        return self.start + len(self.members)

    def wire_names(self) -> list[str]:
        return [n.removeprefix(self.strip).lower() for n, _doc in self.members]


@dataclass(frozen=True)
class Order:
    """The order of a flat double array: C ``PREFIX_FIELD`` indices and ``count``, Python the
    tuple ``py_tuple`` of the field names (the Python attribute names, in the array's order)."""

    prefix: str
    members: tuple[tuple[str, str], ...]  # (field name, doc)
    count: str
    py_tuple: str
    doc: str = ""

    def c_members(self) -> tuple[tuple[str, str], ...]:
        return tuple((f"{self.prefix}_{n.upper()}", doc) for n, doc in self.members)

    def numbered(self) -> list[tuple[int, tuple[str, str]]]:
        return list(enumerate(self.c_members()))

    def count_value(self) -> int:
        return len(self.members)


@dataclass(frozen=True)
class Field:
    ctype: str
    name: str
    dim: str = ""  # array length: a number or a constant's name
    doc: str = ""


@dataclass(frozen=True)
class Struct:
    """A struct both languages lay out: C ``typedef struct {...} name``, Python a ctypes.Structure."""

    name: str
    py_class: str
    fields: tuple[Field, ...]
    doc: str = ""


@dataclass(frozen=True)
class Unit:
    name: str
    doc: str
    c_header: str  # relative to the repository
    py_module: str
    items: tuple[Const | Enum | Order | Struct, ...]
    table: str = ""  # the C function reporting every value (empty: none, nothing loads it)
    py_note: str = ""  # one more paragraph of the Python module's docstring
    c_includes: tuple[str, ...] = field(default=())


LAW = Unit(
    name="law",
    doc="The C control law's flat ctypes API (controller_c/src/law.h) and the sweep's batch law "
        "(plant_c/law_batch.h): array orders, sizes and error codes.",
    c_header="controller_c/generated/law_defs.h",
    py_module="rig/law/law_defs.py",
    table="law_defs",
    items=(
        Order("LAW_P", (
            ("kp", "V/V"), ("ki", "1/s"), ("a1", "D(z) denominator a1 z^2 + a2 z + a3"), ("a2", ""),
            ("a3", ""), ("b1", "D(z) numerator b1 z^2 + b2 z + b3"), ("b2", ""), ("b3", ""),
            ("nl_enable", "0/1: nonlinear stiction term"), ("nl_c", "V s/rad"), ("nl_alpha", "s^2/rad^2"),
            ("nl_beta", "s^2/rad^2"), ("counts_per_rev", "1..2^31-1"),
            ("v_limit_volt", "symmetric saturation, V"), ("dt_s", "law_channel_init only: the period, s")),
            count="LAW_N_PARAMS", py_tuple="LAW_PARAMS",
            doc="law_channel_init's params, in this order (LAW_N_PARAMS doubles)"),
        Const("LAW_BATCH_N_PARAMS", "LAW_P_DT_S",
              "law_batch_init / sim_batch_run: the params above without dt_s"),
        Order("LAW_O", (("u_V", "command, V"), ("w_rad_s", "measured velocity"), ("e_w", "velocity error"),
                        ("flags", "LAW_FLAG_* bits")),
              count="LAW_N_OUT", py_tuple="LAW_OUT", doc="law_channel_step's out, in this order"),
        Order("LAW_S", (
            ("integral", "integral_rad: theta_r - theta"), ("e1", "D(z) history"), ("e2", ""), ("y1", ""),
            ("y2", ""), ("u_prev", "u_prev_V"), ("saturated_prev", "0/1"), ("cycles_since_fb", ""),
            ("w_ref_held", "w_ref_held_rad_s"), ("counts_prev", ""), ("primed", "0/1")),
            count="LAW_N_STATE", py_tuple="LAW_STATE", doc="law_channel_state's state, in this order"),
        Const("LAW_OK", 0),
        Const("LAW_ERR_NO_DENOMINATOR", -1, "a1 = a2 = a3 = 0"),
        Const("LAW_ERR_IMPROPER", -2, "numerator degree > denominator degree"),
        Const("LAW_ERR_RANGE", -3, "counts_per_rev < 1, v_limit_volt <= 0, dt_s <= 0, non-finite value"),
        Const("SIM_BATCH_N_CH", 4, "sim_batch_run: channels per case"),
    ),
)

PLANT_PARAMS = Unit(
    name="plant_params",
    doc="The exact plant's per-channel parameters as one flat array (plant_exact.h pch_init): the "
        "sweep's sim_batch_run and the emulator's C core (plant_py.model.ChannelParams fields).",
    c_header="plant_c/generated/plant_params.h",
    py_module="plant_py/plant_params.py",
    py_note="Path: none (definitions only: plant_py/cbind.py and rig/sweep/kernel.py use them).",
    table="plant_params_defs",
    items=(
        Order("PLANT_P", (
            ("J_kgm2", "inertia"), ("ks_Nm_rad", "shaft stiffness"), ("kt_ra_Nm_V", "kt / Ra"),
            ("f_Nms_rad", "viscous friction"), ("Ts_Nm", "stiction"), ("Tr_Nm", "running friction"),
            ("load_Nm", "external load"), ("counts_per_rev", "encoder"), ("travel_mm", "stroke"),
            ("lead_mm", "screw lead"), ("neutral_offset_mm", "neutral above mid-stroke")),
            count="SIM_BATCH_N_PLANT", py_tuple="PLANT_PARAMS",
            doc="per-channel plant parameters, in this order (SIM_BATCH_N_PLANT doubles)"),
    ),
)

GATEWAY = Unit(
    name="gw",
    doc="The bus fault injector's limits, directions and fault kinds (controller_c/tools/gw.h; "
        "rig/inputs/busfaults.py writes its config, scripts/soak_faults.py sizes a soak by it).",
    c_header="controller_c/generated/gw_defs.h",
    py_module="rig/inputs/gw_defs.py",
    items=(
        Enum((("GW_C2D", "controller -> drive"), ("GW_D2C", "drive -> controller"), ("GW_BOTH", "")),
             doc="direction; GW_DIR_NAMES: their config keywords (GW_DIR_NAMES[dir - GW_C2D])", start=1,
             names_macro="GW_DIR_NAMES", strip="GW_"),
        Enum(tuple((f"GW_{k}", "") for k in ("DROP", "DELAY", "DUPLICATE", "REORDER", "CORRUPT",
                                             "CORRUPT_DLC", "BABBLE", "LINK_DOWN")),
             doc="fault kinds; GW_KIND_NAMES: their config keywords", count="GW_N_KINDS",
             names_macro="GW_KIND_NAMES", strip="GW_"),
        Const("GW_MAX_FAULTS", 1024, "fault windows (scripts/soak_faults.py: one per 10 s slot, ~2.8 h)"),
        Const("GW_MAX_IDS", 16, "IDs one fault names"),
        Const("GW_MAX_EXEMPT", 32, "exempt IDs"),
        Const("GW_QUEUE", 4096, "frames waiting to be sent (delayed, held); more are dropped and counted"),
        Const("GW_SYNC_ID", 0x080, "SYNC", hex=True),
    ),
)

_CH = "PLANT_CORE_MAX_CH"
PLANT = Unit(
    name="plant",
    doc="The emulator's C paths (plant_c/plant_core.h, plant_loop.h, plant402.h) and their ctypes "
        "bindings in plant_py: sizes, enums, the flat-array orders and plant_loop_t, the node's state "
        "while the C loop runs it.",
    c_header="plant_c/generated/plant_defs.h",
    py_module="plant_py/plant_defs.py",
    py_note="Path: none (definitions only: plant_py/cbind.py binds the library with them).",
    table="plant_defs",
    items=(
        # plant_core.h
        Const("PLANT_CORE_MAX_CH", 4, "channels of one node"),
        Const("PLANT_CORE_FRAME", 16, "sizeof(struct can_frame)"),
        Const("PLANT_CORE_MAX_FRAMES", "2 * PLANT_CORE_MAX_CH + 1",
              "one SYNC's answer: Truth, Feedback, the marker"),
        Const("PLANT_CORE_RX_BATCH", 32, "frames per plant_core_recv"),
        Enum((("PC_COMMANDS", "commands"), ("PC_NOT_OPERATIONAL", "commands_not_operational"),
              ("PC_STALE", "stale_commands"), ("PC_MALFORMED", "malformed_frames")),
             doc="plant_core_commands' counts, in this order (the node.stats keys)", count="PC_N_COUNTS"),
        Order("PLANT_ST", (("theta_rad", ""), ("w_rad_s", ""), ("accel_rad_s2", ""), ("stuck", "0/1"),
                           ("at_stop", "-1, 0, 1")),
              count="PLANT_CORE_N_STATE", py_tuple="PLANT_STATE",
              doc="plant_core_set_state / get_state, in this order (plant_py.model.ChannelState fields)"),
        Order("PLANT_LIM", (("w_lo", "Truth's velocity range from the DBC"),
                            ("a_lo", "its acceleration range"), ("w_hi", ""), ("a_hi", "")),
              count="PLANT_CORE_N_LIMS", py_tuple="PLANT_LIMS", doc="plant_core_init's lims, in this order"),
        # plant_loop.h
        Const("PLANT_LOOP_MAX_WIN", 16, "fault windows C can leave to Python (more: the Python path)"),
        Const("PLANT_LOOP_IDS", 2048, "11-bit CAN IDs"),
        Enum((("PL_ID_PYTHON", "hand the frame to Python"), ("PL_ID_UNKNOWN", "count it in unknown_ids"),
              ("PL_ID_OTHER_NODE_COMMAND", "count it in unknown_node_commands"),
              ("PL_ID_NOT_CONSUMED", "let it pass")),
             doc="plant_loop_t.id_action: what C does with an ID none of the node's handlers takes"),
        Enum((("PL_TIMEOUT", "the deadline passed (or, with idle_return, the queue ran empty)"),
              ("PL_FRAME", "frame `hand` of the receive buffer is not C's: Python handles it"),
              ("PL_EXTRA", "the extra descriptor is readable"),
              ("PL_SIGNAL", "ppoll was interrupted (Python runs its signal handlers)"),
              ("PL_LOAD_REFUSED", "the load term refused a step (plant_core_load_refused: which, why)")),
             doc="why plant_loop_run returned"),
        Enum((("PL_LATCH_STAMPED", "stamped"), ("PL_LATCH_ABSENT", "absent"),
              ("PL_LATCH_NON_MONOTONIC", "non_monotonic"), ("PL_LATCH_OUT_OF_RANGE", "out_of_range")),
             doc="plant_loop_sync_instant's verdicts on a SYNC's stamp (plant_py/latch.py VERDICTS)",
             count="PL_LATCH_N"),
        Struct("plant_loop_t", "LoopState", doc="the node's state while C runs it; plant_py/cloop.py copies "
               "the node's fields in before and back after every call", fields=(
            Field("double", "applied_v", _CH, "node.applied_V"),
            Field("double", "pending_v", _CH, "node._pending_V where has_pending"),
            Field("double", "t_last_sync", doc="node._t_last_sync (valid when counter >= 0)"),
            Field("double", "t_plant", doc="node.plant.t_s"),
            Field("double", "last_rx", doc="node.last_rx: the time of the last frame read"),
            Field("double", "now_fixed", doc="use_fixed_now: the time every SYNC and read sees"),
            Field("double", "dt"),
            Field("double", "volt_scale"),
            Field("int32_t", "counter", doc="node._counter, -1: no SYNC yet"),
            Field("int32_t", "lockstep",
                  doc="1: one step of dt per SYNC counted by the gap; 0: h = now - t_last"),
            Field("int32_t", "use_fixed_now",
                  doc="1: now_fixed instead of CLOCK_MONOTONIC (tests, injected clocks)"),
            Field("int32_t", "loaded",
                  doc="0: every SYNC goes back to Python (CCore.on_sync loads the plant)"),
            Field("int32_t", "idle_return",
                  doc="1: return once the queue is empty after a frame (PlantNode.poll)"),
            Field("uint32_t", "sync_id"),
            Field("uint8_t", "has_pending", _CH),
            Field("uint8_t", "cmd_missing", _CH, "node._cmd_missing"),
            Field("uint8_t", "op", _CH, "node.nmt_state[i] == HB_OPERATIONAL"),
            Field("uint8_t", "pad", _CH),
            Field("int32_t", "rx_pos", doc="the receive buffer's unread frames [rx_pos, rx_n)"),
            Field("int32_t", "rx_n"),
            Field("int32_t", "hand", doc="PL_FRAME: the index of the frame handed back"),
            Field("int32_t", "pad2"),
            Field("int32_t", "latch",
                  doc="1: a SYNC's instant is its receive stamp (plant_py/latch.py); 0: the handling time"),
            Field("int32_t", "pad3"),
            Field("int64_t", "syncs",
                  doc="counters since the last return (Python adds them to node.stats, zeroes them)"),
            Field("int64_t", "sync_gaps"),
            Field("int64_t", "sync_duplicates"),
            Field("int64_t", "frames_sent"),
            Field("int64_t", "frames_received"),
            Field("int64_t", "tx_errors"),
            Field("int64_t", "counts", "PC_N_COUNTS", "PC_* order"),
            Field("int64_t", "missing", _CH),
            Field("double", "py_lo", "PLANT_LOOP_MAX_WIN",
                  "fault windows left to Python: py_lo[w] <= t < py_hi[w]"),
            Field("double", "py_hi", "PLANT_LOOP_MAX_WIN"),
            Field("double", "py_event_t", doc="the next pending event's t_s (when py_event)"),
            Field("double", "time_tol", doc="plant_py/config.py TIME_TOL_S, set by plant_py/cloop.py"),
            Field("double", "latch_max_age", doc="plant_py/latch.py MAX_AGE_S, set by plant_py/cloop.py"),
            Field("int32_t", "py_n", doc="fault windows in use"),
            Field("int32_t", "py_event", doc="1: an event is pending"),
            Field("uint8_t", "op_synced", _CH, "operational at a SYNC C answered (a freeze's end)"),
            Field("int64_t", "unknown_ids", doc="frames C counted and ignored by id_action"),
            Field("int64_t", "unknown_node_commands"),
            Field("int64_t", "latch_counts", "PL_LATCH_N", "the SYNC stamps' verdicts, PL_LATCH_* order"),
            Field("uint8_t", "id_action", "PLANT_LOOP_IDS", "per 11-bit ID: PL_ID_*"),
        )),
        # plant402.h
        Const("P402_MAX_CH", "PLANT_CORE_MAX_CH"),
        Const("P402_MAX_TPDO", 3, "0x1800..0x1802 per node"),
        Const("P402_MAX_RPDO", 2, "0x1400..0x1401 per node"),
        Const("P402_MAX_ENT", 8, "mapping entries per PDO"),
        Const("P402_MAX_SLOT", 16, "RPDO-mapped objects per channel (and both targets)"),
        Const("P402_MAX_FRAMES", "P402_MAX_CH * P402_MAX_TPDO", "one SYNC's TPDOs"),
        Enum((("P402_S_CONST", "pre-encoded at load (statusword, error code, any other object)"),
              ("P402_S_COUNTS", "0x2100:1, 0x6064: encoder counts, wrapped to int32"),
              ("P402_S_STATUS", "0x2100:2: end stop and stuck bits"),
              ("P402_S_K", "0x2100:3: the SYNC counter"),
              ("P402_S_W", "0x2200:1"), ("P402_S_ACCEL", "0x2200:2"),
              ("P402_S_VEL", "0x606C: counts/s, rounded half to even"),
              ("P402_S_TORQUE", "0x6077: torque actual (per mille)")),
             doc="where a TPDO entry's value comes from (plant_py/canopen/drive.py _sample)"),
        Enum((("P402_MODE_VOLTAGE", "-1"), ("P402_MODE_CST", "10")), doc="modes of operation"),
        Enum((("P402_LOOP_HOLD", ""), ("P402_LOOP_CST", "")), doc="the drive's inner loop"),
        Enum((("P402_TRIP_NONE", ""), ("P402_TRIP_RPDO_TIMEOUT", ""), ("P402_TRIP_OVERSPEED", ""),
              ("P402_TRIP_END_STOP", "")), doc="plant402_sync's codes: the protection check that tripped"),
        Enum((("P402_C_TPDOS", ""), ("P402_C_RPDOS", ""), ("P402_C_REJECTED", "")),
             doc="plant402_get_counts after sync_n, in this order", count="P402_N_COUNTS"),
        Enum((("P402_D_BW_HZ", ""), ("P402_D_RATED_NM", ""), ("P402_D_CPR", ""), ("P402_D_U", ""),
              ("P402_D_TORQUE_STATE", ""), ("P402_D_RPDO_TIMEOUT_S", ""), ("P402_D_LAST_RPDO_S", ""),
              ("P402_D_OVERSPEED", "")),
             doc="per-channel doubles of plant402_set_channel / get_channel, in this order",
             count="P402_N_D"),
        Enum((("P402_I_MODE", ""), ("P402_I_LOOP", ""), ("P402_I_MAX_PM", ""), ("P402_I_CW", ""),
              ("P402_I_TQ_ACT", ""), ("P402_I_ARMED", ""), ("P402_I_AT_STOP", ""), ("P402_I_VOLT_SLOT", ""),
              ("P402_I_TORQUE_SLOT", "")),
             doc="per-channel integers of plant402_set_channel / get_channel, in this order",
             count="P402_N_I"),
        Enum((("P402_K_UNSIGNED", "and BOOLEAN"), ("P402_K_SIGNED", ""), ("P402_K_REAL32", "")),
             doc="how an entry is on the wire (its CiA 301 data type, told by the Python side)"),
        Order("P402_TD", (("cob", "COB-ID"), ("trans", "transmission type"), ("slot", "TPDO number 0..2"),
                          ("n", "entries"), ("size", "bytes")),
              count="P402_TD_LEN", py_tuple="P402_TPDO_DESC",
              doc="plant402_add_tpdo's descriptor: this head, then n entries of P402_TE_LEN"),
        Order("P402_TE", (("src", "P402_S_*"), ("kind", "P402_K_*"), ("off", "byte offset"),
                          ("size", "bytes"), ("lo", "the type's range"), ("hi", ""),
                          ("cbytes", "P402_S_CONST: the little-endian bytes")),
              count="P402_TE_LEN", py_tuple="P402_TPDO_ENTRY", doc="one TPDO entry of the descriptor"),
        Order("P402_RD", (("cob", "COB-ID"), ("ch", "channel"), ("n", "entries"), ("size", "bytes"),
                          ("cw_entry", "the entry holding 0x6040, -1 when none")),
              count="P402_RD_LEN", py_tuple="P402_RPDO_DESC",
              doc="plant402_add_rpdo's descriptor: this head, then n entries of P402_RE_LEN"),
        Order("P402_RE", (("slot", "the channel's slot"), ("kind", "P402_K_* (integers only)"),
                          ("off", "byte offset"), ("size", "bytes"),
                          ("lo", "the object's limits (the type's range when it has none)"), ("hi", "")),
              count="P402_RE_LEN", py_tuple="P402_RPDO_ENTRY", doc="one RPDO entry of the descriptor"),
    ),
)

_J = "PLATLOAD_N_JACKS"
PLATLOAD = Unit(
    name="platload",
    doc="The platform load term in C (plant_c/platload.h), the twin of plant_py/platload.py: the "
        "geometry as the term reads it and the term's state between steps (docs/platform.md).",
    c_header="plant_c/generated/platload_defs.h",
    py_module="plant_py/platload_defs.py",
    py_note="Path: none (definitions only: plant_py/cbind.py binds the library with them).",
    table="platload_defs",
    items=(
        Const("PLATLOAD_N_JACKS", 4, "jacks = DOF (heave, roll, pitch, yaw)"),
        Const("PLATLOAD_N_XYZ", "3 * PLATLOAD_N_JACKS", "jack-major (x, y, z) attachment points"),
        Const("PLATLOAD_N_MAT", "PLATLOAD_N_JACKS * PLATLOAD_N_JACKS", "a row-major 4 x 4 matrix"),
        Const("SIM_BATCH_ERR_LOAD", -16,
              "sim_batch_run's status: a channel's J + dJ <= 0, ks + dks < 0 or load not finite"),
        Struct("platload_params_t", "PlatloadParams", doc="one platform (plant_py.platform.Geometry)",
               fields=(
            Field("double", "base_m", "PLATLOAD_N_XYZ", "jack i's attachment on the base, m"),
            Field("double", "cockpit_m", "PLATLOAD_N_XYZ", "and on the cockpit (cockpit frame), m"),
            Field("double", "guide_m", "3", "the knuckle's guide point G, m"),
            Field("double", "com_m", "3", "centre of mass (cockpit frame), m"),
            Field("double", "inertia_kgm2", "9", "about the CoM, cockpit axes, row-major"),
            Field("double", "mass_kg"),
            Field("double", "balance_N", doc="the pneumatic balance's upward force"),
            Field("double", "k", _J, "suspension: heave N/m, roll/pitch/yaw Nm/rad"),
            Field("double", "rad_per_m", doc="motor rad per m of jack (2 pi / lead)"),
            Field("double", "neutral_m", _J, "jack lengths in the neutral pose, m"),
            Field("double", "tol_m", doc="the pose's largest jack-length residual accepted, m"),
            Field("double", "move_rad",
                  doc="the loads are re-derived when a jack moved more than this (motor rad)"),
            Field("int32_t", "max_iter", doc="forward kinematics: Newton iterations"),
        )),
        Struct("platload_state_t", "PlatloadState", doc="the term between steps", fields=(
            Field("double", "q", _J, "the last pose solved: heave m, roll, pitch, yaw rad"),
            Field("double", "m_th", "PLATLOAD_N_MAT", "its M_theta, kg m^2 (row-major)"),
            Field("double", "k_th", "PLATLOAD_N_MAT", "its K_theta, Nm/rad"),
            Field("double", "tau", _J, "its static torque, Nm"),
            Field("int64_t", "errors", doc="steps whose pose could not be solved (last loads kept)"),
            Field("int64_t", "derived", doc="steps that derived the loads (the rest held them)"),
            Field("double", "theta_ref", _J, "the jack angles (rad) the loads were derived at"),
            Field("double", "a", "PLATLOAD_N_MAT",
                  "dq/dtheta at q (row-major; the next start: q + a (theta - theta_ref))"),
        )),
    ),
)

UNITS: tuple[Unit, ...] = (LAW, PLANT_PARAMS, GATEWAY, PLANT, PLATLOAD)
