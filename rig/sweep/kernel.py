"""ctypes binding of sim_batch_run (plant_c/law_batch.h; build/controller_c/libactuator_sweep.so): many
sim-tier cases per call.

The C side runs the controller's own law.c (through law.h) and a port of plant_py/model.py's exact
integrator, so a case costs ~0.1 ms instead of ~7 ms through rig.sim.closedloop.simulate_core, with the
same numbers bit for bit (tests/unit/test_sweep_kernel.py). Only cases without plant events or
faults and with the exact integrator take this path (rig.sweep.evaluate sends the rest through
simulate_core). A [platform] case passes its Geometry: the C side adds the platform's load term
(plant_c/platload.c, the twin of plant_py/platload.py) at every step, as rig.sim does with
plant_py.platload (tests/unit/test_sweep_platform_c.py).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np
import numpy.typing as npt

from plant_py import plant_params as plant_defs
from plant_py import platload_defs
from plant_py.cbind import PlatloadParams, platload_params_array
from plant_py.model import ChannelParams
from plant_py.plant_params import PLANT_PARAMS, SIM_BATCH_N_PLANT
from plant_py.platform import Geometry
from rig.errors import RigError
from rig.inputs.ctrlconfig import ChannelConfig
from rig.law import law_defs
from rig.law.claw import LAW_ERRORS, find_library, law_params
from rig.law.law_defs import LAW_BATCH_N_PARAMS, SIM_BATCH_N_CH

FloatArray = npt.NDArray[np.float64]
N_CH = SIM_BATCH_N_CH
__all__ = ["LAW_ERRORS", "BatchResult", "law_params", "plant_params", "run_batch"]

_D = ctypes.POINTER(ctypes.c_double)


@cache
def _lib(path: str) -> ctypes.CDLL:
    lib = ctypes.CDLL(path)
    try:
        fn = lib.sim_batch_run
    except AttributeError:
        raise RigError(f"{path} has no sim_batch_run: rebuild it "
                       "(cmake --build build/controller_c)") from None
    try:  # the law's and the plant's flat orders as the library was built (generated, protocol/cdefs.py)
        law_defs.check(lib, path)
        plant_defs.check(lib, path)
        platload_defs.check(lib, path)
    except ValueError as exc:
        raise RigError(str(exc)) from None
    fn.restype = ctypes.c_int
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_double, _D, _D, ctypes.POINTER(ctypes.c_int32), _D,
                   ctypes.c_int, ctypes.POINTER(PlatloadParams), ctypes.POINTER(ctypes.c_int64),
                   _D, _D, _D, ctypes.POINTER(ctypes.c_int64), _D,
                   ctypes.POINTER(ctypes.c_uint8), ctypes.POINTER(ctypes.c_uint8),
                   ctypes.POINTER(ctypes.c_int32)]
    return lib


def plant_params(p: ChannelParams) -> list[float]:
    """p as sim_batch_run's flat plant array (SIM_BATCH_N_PLANT doubles, PLANT_PARAMS order)."""
    if p.encoder_sign != 1:  # the C kernel has no encoder sign: refuse rather than score the wrong loop
        raise RigError("plant encoder_sign -1: the sweep kernel models the encoder as wired +1 only")
    return [float(getattr(p, f)) for f in PLANT_PARAMS]


@dataclass
class BatchResult:
    """Arrays [B, n_max, 4]; rows at and past n_cycles[i] are zero. status[i] != 0: not run."""

    n_cycles: npt.NDArray[np.int32]
    w: FloatArray
    wdot: FloatArray
    theta: FloatArray
    counts: npt.NDArray[np.int64]
    u: FloatArray
    sat: npt.NDArray[np.bool_]
    stuck: npt.NDArray[np.bool_]
    status: npt.NDArray[np.int32]  # 0, a LAW_ERR_* or SIM_BATCH_ERR_LOAD
    load_errors: npt.NDArray[np.int64]  # [B] platform cases: steps whose pose was not solved


ERR_LOAD = platload_defs.SIM_BATCH_ERR_LOAD


def _ptr(a: np.ndarray, t: type) -> object:
    return a.ctypes.data_as(ctypes.POINTER(t))


def library() -> ctypes.CDLL:
    """libactuator_sweep.so, loaded and checked once (bench/bench_sweep_platform.py times its
    sim_batch_run inside run_batch)."""
    return _lib(str(find_library("libactuator_sweep.so", "ACTUATOR_SWEEP_LIB")))


def run_batch(laws: Sequence[Sequence[ChannelConfig]], plants: Sequence[Sequence[ChannelParams]],
              refs_in: Sequence[FloatArray], dt_s: float, wire: bool = True,
              platforms: Sequence[Geometry] | None = None) -> BatchResult:
    """Run len(laws) cases: laws[i] / plants[i] are the 4 channels of case i, refs_in[i] its
    [N_i, 4] reference as the law receives it (closedloop.wire_reference applied when wire).
    platforms: None (constant loads), or case i's platform (its loads at every step)."""
    b = len(laws)
    if not (len(plants) == b == len(refs_in)) or (platforms is not None and len(platforms) != b):
        raise ValueError("laws, plants, refs_in (and platforms) must have the same length")
    plat_arr = None if platforms is None else platload_params_array(platforms)
    plat = None if plat_arr is None else plat_arr.ctypes.data_as(ctypes.POINTER(PlatloadParams))
    load_errors = np.zeros(b, dtype=np.int64)
    n_cyc = np.array([r.shape[0] for r in refs_in], dtype=np.int32)
    n_max = int(n_cyc.max()) if b else 0
    lp = np.array([[law_params(c) for c in case] for case in laws],
                  dtype=np.float64).reshape(b, N_CH, LAW_BATCH_N_PARAMS)
    pp = np.array([[plant_params(p) for p in case] for case in plants],
                  dtype=np.float64).reshape(b, N_CH, SIM_BATCH_N_PLANT)
    ref = np.zeros((b, n_max, N_CH))
    for i, r in enumerate(refs_in):
        ref[i, : r.shape[0]] = r
    shape = (b, n_max, N_CH)
    w, wdot, theta, u = (np.zeros(shape) for _ in range(4))
    counts = np.zeros(shape, dtype=np.int64)
    sat = np.zeros(shape, dtype=np.uint8)
    stuck = np.zeros(shape, dtype=np.uint8)
    status = np.zeros(b, dtype=np.int32)
    if b:
        lib = library()
        lib.sim_batch_run(b, n_max, float(dt_s), _ptr(lp, ctypes.c_double), _ptr(pp, ctypes.c_double),
                          _ptr(n_cyc, ctypes.c_int32), _ptr(ref, ctypes.c_double), 1 if wire else 0,
                          plat, _ptr(load_errors, ctypes.c_int64),
                          _ptr(w, ctypes.c_double), _ptr(wdot, ctypes.c_double), _ptr(theta, ctypes.c_double),
                          _ptr(counts, ctypes.c_int64), _ptr(u, ctypes.c_double),
                          _ptr(sat, ctypes.c_uint8), _ptr(stuck, ctypes.c_uint8),
                          _ptr(status, ctypes.c_int32))
    return BatchResult(n_cyc, w, wdot, theta, counts, u, sat.astype(bool), stuck.astype(bool), status,
                       load_errors)
