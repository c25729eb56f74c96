"""Every ctypes binding of the emulator's C library (plant_c/, built as
build/controller_c/libactuator_plant.so).

Path: none. This module declares, in one place, what the C paths (plant_py/core.py, cloop.py,
core402.py) call and share with C: the library's location and function signatures, the C
structures mirrored field for field (:class:`LoopState` = plant_loop.h ``plant_loop_t``) and the
constants of plant_core.h, plant_loop.h and plant402.h that Python uses, taken from the generated
plant_py/plant_defs.py and plant_params.py (protocol/cdefs.py is their one source). It may touch
the library only; it knows nothing of nodes. A library built from other definitions than those
modules is a PlantError at load naming the value (not a warning and a slower path).
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Sequence
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from plant_py import plant_defs as D
from plant_py import plant_params
from plant_py import platload_defs as PL
from plant_py.errors import PlantError
from plant_py.model import ChannelState
from plant_py.plant_defs import (  # noqa: F401  (re-exported for the cia402 C path)
    P402_D_U,
    P402_I_ARMED,
    P402_I_AT_STOP,
    P402_I_CW,
    P402_K_REAL32,
    P402_K_SIGNED,
    P402_K_UNSIGNED,
    P402_MAX_FRAMES,
    P402_MAX_SLOT,
    P402_MODE_CST,
    P402_MODE_VOLTAGE,
    P402_N_D,
    P402_N_I,
    P402_S_ACCEL,
    P402_S_CONST,
    P402_S_COUNTS,
    P402_S_K,
    P402_S_STATUS,
    P402_S_TORQUE,
    P402_S_VEL,
    P402_S_W,
    P402_TRIP_END_STOP,
    P402_TRIP_OVERSPEED,
    P402_TRIP_RPDO_TIMEOUT,
)

if TYPE_CHECKING:  # plant_py.platform needs numpy, which a frame-only node process never loads
    from plant_py.platform import Geometry

_REPO = Path(__file__).resolve().parent.parent
_D, _I32, _I64, _U8 = ctypes.c_double, ctypes.c_int32, ctypes.c_int64, ctypes.c_uint8
_INT, _UINT, _P = ctypes.c_int, ctypes.c_uint, ctypes.c_void_p

# The constants and plant_loop_t come from plant_py/plant_defs.py and plant_params.py, generated
# with the C side's plant_defs.h / plant_params.h from protocol/cdefs.py; _load checks them against
# the library as built. The short names below are what the C paths use.
# -- plant_core.h ---------------------------------------------------------------------------------
MAX_CH = D.PLANT_CORE_MAX_CH
FRAME = D.PLANT_CORE_FRAME  # sizeof(struct can_frame)
MAX_FRAMES = D.PLANT_CORE_MAX_FRAMES  # Truth, Feedback, the marker
RX_BATCH = D.PLANT_CORE_RX_BATCH
_PC_NAMES = {D.PC_COMMANDS: "commands", D.PC_NOT_OPERATIONAL: "commands_not_operational",
             D.PC_STALE: "stale_commands", D.PC_MALFORMED: "malformed_frames"}
COUNTS = tuple(_PC_NAMES[i] for i in range(D.PC_N_COUNTS))  # PC_* order, named as node.stats
PARAM_FIELDS = plant_params.PLANT_PARAMS  # the flat parameter array's order (ChannelParams fields)
STATE_LEN = D.PLANT_CORE_N_STATE  # plant_core_set_state / get_state, PLANT_ST_* order

# -- plant_loop.h ---------------------------------------------------------------------------------
MAX_WIN = D.PLANT_LOOP_MAX_WIN  # fault windows C knows
N_IDS = D.PLANT_LOOP_IDS
PL_TIMEOUT, PL_FRAME, PL_EXTRA, PL_SIGNAL = D.PL_TIMEOUT, D.PL_FRAME, D.PL_EXTRA, D.PL_SIGNAL
PL_LOAD_REFUSED = D.PL_LOAD_REFUSED  # the load term refused a step: load_refused_error says which
PL_ID_PYTHON = D.PL_ID_PYTHON  # PL_ID_*: what C does with an ID none of the node's handlers takes
ID_ACTION = {"unknown_ids": D.PL_ID_UNKNOWN, "unknown_node_commands": D.PL_ID_OTHER_NODE_COMMAND,
             None: D.PL_ID_NOT_CONSUMED}
LOOP_STATS = ("syncs", "sync_gaps", "sync_duplicates", "frames_sent", "frames_received", "tx_errors",
              "unknown_ids", "unknown_node_commands")  # plant_loop_t's counters named as node.stats
LoopState = D.LoopState  # plant_loop_t, field for field

# -- plant402.h (the same names as there) --------------------------------------------------------
P402_D_TORQUE, P402_D_LAST, P402_I_TQ = D.P402_D_TORQUE_STATE, D.P402_D_LAST_RPDO_S, D.P402_I_TQ_ACT


def state_array() -> ctypes.Array[ctypes.c_double]:
    """A buffer for one channel's state (plant_core_set_state / get_state)."""
    return (_D * STATE_LEN)()


def put_state(st: ctypes.Array[ctypes.c_double], s: ChannelState) -> None:
    """s into st in the PLANT_ST_* order (D.PLANT_STATE: ChannelState's field names)."""
    st[:] = [float(getattr(s, f)) for f in D.PLANT_STATE]


def get_state(st: ctypes.Array[ctypes.c_double]) -> ChannelState:
    v = dict(zip(D.PLANT_STATE, st, strict=True))
    return ChannelState(v["theta_rad"], v["w_rad_s"], v["accel_rad_s2"], v["stuck"] != 0.0, int(v["at_stop"]))


def truth_lims(w_lo: float, a_lo: float, w_hi: float, a_hi: float) -> ctypes.Array[ctypes.c_double]:
    """plant_core_init's lims in the PLANT_LIM_* order."""
    v = {"w_lo": w_lo, "a_lo": a_lo, "w_hi": w_hi, "a_hi": a_hi}
    return (_D * D.PLANT_CORE_N_LIMS)(*[v[k] for k in D.PLANT_LIMS])


def library_path() -> Path:
    """$ACTUATOR_PLANT_LIB, else libactuator_plant.so in $ACTUATOR_BUILD_DIR or build/controller_c."""
    env = os.environ.get("ACTUATOR_PLANT_LIB")
    if env:
        return Path(env)
    build = Path(os.environ.get("ACTUATOR_BUILD_DIR", _REPO / "build" / "controller_c"))
    return build / "libactuator_plant.so"


def _sig(lib: ctypes.CDLL, table: dict[str, tuple[object, list[object]]]) -> None:
    for name, (res, args) in table.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args


@cache
def _load(path: str) -> ctypes.CDLL:
    lib = ctypes.CDLL(path)
    check(lib, path)
    DP, U32P, IP = ctypes.POINTER(_D), ctypes.POINTER(ctypes.c_uint32), ctypes.POINTER(_INT)
    _sig(lib, {
        "plant_core_size": (_INT, []),
        "plant_core_init": (_INT, [_P, _INT, DP, _D, U32P, U32P, DP]),
        "plant_core_set_state": (None, [_P, _INT, DP]),
        "plant_core_get_state": (None, [_P, _INT, DP]),
        "plant_core_set_params": (None, [_P, _INT, DP, _D]),
        "plant_core_set_step_done": (None, [_P, _INT]),
        # the platform's load term at every step (plant_c/platload.c's structs, owned by Python)
        "plant_core_set_load": (_INT, [_P, _P, _P]),
        "plant_core_set_cmd_ids": (None, [_P, U32P]),
        "plant_core_recv": (_INT, [_INT, _P, IP, DP, _INT]),
        "plant_core_commands": (_INT, [_P, _P, IP, _INT, _INT, _INT, _UINT, _D, DP, ctypes.POINTER(_UINT),
                                       IP]),
        "plant_core_sync": (_INT, [_P, _INT, _D, DP, ctypes.c_char_p, ctypes.c_char_p, _INT, _INT, _P, IP]),
        "plant_core_load_refused": (_INT, [_P, DP]),
        # the one "this SYNC needs Python" rule, for the C core as for the C loop
        "plant_loop_python_needed": (_INT, [ctypes.POINTER(LoopState), _INT, _D]),
        # the SYNC latch's rule (plant_py/latch.py sync_instant's twin)
        "plant_loop_sync_instant": (_INT, [ctypes.POINTER(LoopState), _D, _D, DP]),
    })
    return lib


def load_refused_error(lib: ctypes.CDLL, core: Any) -> PlantError:
    """PLANT_CORE_ERR_LOAD (plant_core_sync, plant402_sync) or PL_LOAD_REFUSED (plant_loop_run) on
    the core ``core`` (a plant_core_t or plant402_t buffer): the step the platform's load term
    refused, worded as model.py Plant._apply_load's PlantError (the Python path's), channel and
    values included."""
    jkl = (_D * 3)()
    ch = lib.plant_core_load_refused(core, jkl) + 1  # (C records the refusal before it returns the code)
    return PlantError(f"load term: channel {ch} J {jkl[0]!r}, ks {jkl[1]!r}, load {jkl[2]!r} out of range",
                      field="load")


def check(lib: ctypes.CDLL, path: str) -> None:
    """The library's definitions as built against plant_defs / plant_params: PlantError naming the
    first value that differs (or the missing table of a library built before them)."""
    try:
        D.check(lib, path)
        plant_params.check(lib, path)
    except ValueError as exc:
        raise PlantError(f"plant core: {exc}") from None


def load_library() -> tuple[ctypes.CDLL | None, str]:
    """(the library, "") or (None, why not: not built, or not loadable). A library built from other
    definitions raises PlantError (check)."""
    path = library_path()
    if not path.is_file():
        return None, (f"{path} not built (cmake -S controller_c -B build/controller_c -G Ninja && "
                      "cmake --build build/controller_c)")
    try:
        return _load(str(path)), ""
    except (OSError, AttributeError) as exc:
        return None, f"{path}: {exc}"


def missing_loop_functions(lib: ctypes.CDLL) -> list[str]:
    """The C loop's functions a library lacks (one built before they existed)."""
    return [f for f in ("plant_loop_run",) if not hasattr(lib, f)]


def bind_loop(lib: ctypes.CDLL) -> None:
    """plant_loop_run's signature (missing_loop_functions(lib) must be empty)."""
    _sig(lib, {"plant_loop_run": (_INT, [_P, ctypes.POINTER(LoopState), _INT, _INT, _D, _P,
                                         ctypes.POINTER(_INT), ctypes.POINTER(_D)])})


@cache
def bind402(lib: ctypes.CDLL) -> ctypes.CDLL:
    """The cia402 C path's functions (plant402.h)."""
    I64P, DP, IP, UP = (ctypes.POINTER(_I64), ctypes.POINTER(_D), ctypes.POINTER(_INT), ctypes.POINTER(_UINT))
    _sig(lib, {
        "plant402_size": (_INT, []),
        "plant402_init": (_INT, [_P, _INT, DP, _D, _I64]),
        "plant402_set_channel": (None, [_P, _INT, DP, I64P, I64P, _INT]),
        "plant402_get_channel": (None, [_P, _INT, DP, I64P, I64P, UP]),
        "plant402_add_tpdo": (_INT, [_P, _INT, I64P]),
        "plant402_add_rpdo": (_INT, [_P, I64P]),
        "plant402_get_counts": (None, [_P, I64P]),
        "plant402_set_ignore": (None, [_P, ctypes.c_char_p]),
        "plant402_sync": (_INT, [_P, _INT, _D, _D, _INT, _INT, _P, IP, IP, UP]),
        "plant402_rpdos": (_INT, [_P, _P, IP, _INT, _INT, _D, IP, UP]),
    })
    return lib


# -- platload.h: the platform load term (plant_py/platload.py's twin) -----------------------------
PlatloadParams = PL.PlatloadParams  # platload_params_t, field for field
PlatloadState = PL.PlatloadState  # platload_state_t


def platload_params_array(geos: Sequence[Geometry]) -> Any:
    """geos as a numpy array of platload_params_t (a structured dtype of the ctypes struct's layout:
    the sweep's batch passes its buffer). Field by field the numbers plant_py/platload.py's _Geo
    holds, each filled for all geometries at once (a per-struct ctypes fill costs ~7 us a case)."""
    import numpy as np

    from plant_py import platform as pf
    from plant_py.platload import LOAD_MOVE_M, LOAD_TOL_M

    n = len(geos)
    out = np.zeros(n, dtype=np.dtype(PlatloadParams))
    if not n:
        return out
    base = np.array([g.base_m for g in geos], dtype=np.float64)
    cockpit = np.array([g.cockpit_m for g in geos], dtype=np.float64)
    out["base_m"] = base.reshape(n, -1)
    out["cockpit_m"] = cockpit.reshape(n, -1)
    out["guide_m"] = [g.guide_m for g in geos]
    out["com_m"] = [g.com_m for g in geos]
    out["inertia_kgm2"] = np.array([g.inertia_kgm2 for g in geos], dtype=np.float64).reshape(n, -1)
    out["mass_kg"] = [g.mass_kg for g in geos]
    out["balance_N"] = [g.balance_N for g in geos]
    out["k"] = [(g.k_heave_N_m, g.k_roll_Nm_rad, g.k_pitch_Nm_rad, g.k_yaw_Nm_rad) for g in geos]
    out["rad_per_m"] = [g.rad_per_m for g in geos]
    out["neutral_m"] = np.linalg.norm(cockpit - base, axis=2)  # Geometry.neutral_m, all at once
    out["tol_m"], out["max_iter"] = LOAD_TOL_M, pf.FORWARD_MAX_ITER
    out["move_rad"] = LOAD_MOVE_M * out["rad_per_m"]  # PlatformLoad.move_rad
    return out


def platload_params(geo: Geometry) -> PlatloadParams:
    """geo as platload_params_t (platload_params_array's one element)."""
    return PlatloadParams.from_buffer_copy(platload_params_array([geo]).tobytes())


@cache
def bind_platload(lib: ctypes.CDLL) -> ctypes.CDLL:
    """platload_init / platload_step's signatures (a library built before them: AttributeError)."""
    PP, SP, DP = ctypes.POINTER(PlatloadParams), ctypes.POINTER(PlatloadState), ctypes.POINTER(_D)
    try:
        PL.check(lib, "libactuator_plant.so")
    except ValueError as exc:
        raise PlantError(f"platform load: {exc}") from None
    _sig(lib, {"platload_init": (_INT, [PP, SP]),
               "platload_step": (_INT, [PP, SP, DP, DP, DP, DP, DP])})
    return lib


class CPlatformLoad:
    """plant_py.platload.PlatformLoad's ``terms`` computed by platload.c (a LoadTerm)."""

    def __init__(self, geometry: Geometry, lib: ctypes.CDLL, move_m: float | None = None) -> None:
        from plant_py import platform as pf

        self.geo = geometry
        self._lib = bind_platload(lib)
        self.params = platload_params(geometry)
        if move_m is not None:  # as PlatformLoad's: re-derive when a jack moved more than this (m)
            self.params.move_rad = move_m * self.params.rad_per_m
        self.state = PlatloadState()
        if self._lib.platload_init(ctypes.byref(self.params), ctypes.byref(self.state)) != 0:
            raise pf.PlatformError("platform load: the neutral pose is singular")
        self._th, self._acc = (_D * 4)(), (_D * 4)()  # the step's inputs and outputs (reused)
        self._dj, self._dks, self._dl = (_D * 4)(), (_D * 4)(), (_D * 4)()

    @property
    def errors(self) -> int:
        return int(self.state.errors)

    @property
    def derived(self) -> int:
        return int(self.state.derived)

    def terms(self, states: Sequence[ChannelState]) -> tuple[Sequence[float], Sequence[float],
                                                            Sequence[float]]:
        if len(states) != PL.PLATLOAD_N_JACKS:
            raise PlantError(f"platform load: {PL.PLATLOAD_N_JACKS} channels expected (got {len(states)})",
                             field="platform")
        for i, st in enumerate(states):
            self._th[i], self._acc[i] = st.theta_rad, st.accel_rad_s2
        self._lib.platload_step(ctypes.byref(self.params), ctypes.byref(self.state), self._th, self._acc,
                                self._dj, self._dks, self._dl)
        return list(self._dj), list(self._dks), list(self._dl)
