"""The platform's per-step load term (plant_py.platload): what it costs and how closely it follows the
coupled rigid body.

    python bench/bench_platform_load.py [--steps 500] [--cycles 2000] [--rounds 3] [--costs-only]

Prints, side by side in one run:
* µs per 4-channel 20 ms plant step without a load term and with the platform's (the forward
  kinematics and the loads of the pose where a jack moved, the held loads carried elsewhere), along
  a heave + pitch motion;
* the emulator's SYNC on each path of the rig profile (python, c-core, c-loop) with the platform's
  load term and without it: a PlantNode in lock-step on a socketpair (its raw transport), a Python
  peer sending SYNC(k), draining the answer and sending four commands (a heave + pitch motion);
  the mean and median µs of ``PlantNode.poll`` for the SYNC (SYNC -> the answer written), the
  paths and the two plants alternating round by round so all see the same machine load;
* the open-loop error of the per-channel plant with the term against the four motors integrated as
  one rigid body (scipy, rtol 1e-10), at 2 ms and 20 ms steps, with and without the coupling torque
  (tests/sim/test_platform_load.py pins these figures' bounds).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import socket
import statistics
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from plant_py import platform as pf  # noqa: E402
from plant_py.config import PlantConfig  # noqa: E402
from plant_py.model import ChannelParams, Plant  # noqa: E402
from plant_py.node import PlantNode  # noqa: E402
from plant_py.platload import PlatformLoad  # noqa: E402
from protocol import NMT_START, protocol  # noqa: E402
from protocol.frames import pack_frame  # noqa: E402

GEO = pf.geometry_from_table(tomllib.loads((REPO / "platform" / "memo.toml").read_text()))
VOLTS = np.array([8.0, 4.0, -6.0, -2.0])  # pitch, roll and heave at once: every coupling term
F_NMS = 0.01


class NoCoupling(PlatformLoad):
    """The term without M_theta's off-diagonal torque (to show that it matters)."""

    def terms(self, states: Any) -> Any:
        d_j, d_ks, d_load = super().terms(states)
        acc = np.array([st.accel_rad_s2 for st in states])
        return d_j, d_ks, (np.asarray(d_load) - (self.M @ acc - np.diag(self.M) * acc)).tolist()


def coupled_reference(t_end: float) -> np.ndarray:
    """theta(t_end): (rotor + M_theta(theta)) theta'' = kT/ra V - f theta' - tau_static(theta)."""

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        th, w = y[:4], y[4:]
        ld = pf.jack_loads(GEO, pf.forward(GEO, GEO.neutral_m + th / GEO.rad_per_m))
        acc = np.linalg.solve(np.diag(GEO.rotor_kgm2) + ld.M_kgm2, 0.15 * VOLTS - F_NMS * w - ld.torque_Nm)
        return np.concatenate([w, acc])

    return np.asarray(solve_ivp(rhs, (0.0, t_end), np.zeros(8), rtol=1e-10, atol=1e-12).y[:4, -1])


def coupled_error(load_cls: type[PlatformLoad], dt: float, t_end: float = 0.3) -> float:
    """max |theta - theta_ref| / max |theta_ref| after t_end, open loop under VOLTS."""
    base = [pf.channel_params(GEO, i, ChannelParams(Ts_Nm=0.0, Tr_Nm=0.0, f_Nms_rad=F_NMS)) for i in range(4)]
    plant = Plant(base, load=load_cls(GEO))
    for _ in range(round(t_end / dt)):
        plant.step(dt, VOLTS.tolist())
    th = np.array([st.theta_rad for st in plant.states])
    ref = coupled_reference(t_end)
    return float(np.max(np.abs(th - ref)) / np.max(np.abs(ref)))


def step_cost_us(with_load: bool, steps: int, repeat: int = 3) -> float:
    base = [pf.channel_params(GEO, i, ChannelParams()) for i in range(4)]
    best = math.inf
    for _ in range(repeat):
        plant = Plant(base, load=PlatformLoad(GEO) if with_load else None)
        volts = [[3.0 * math.sin(0.05 * k) + s for s in (1.0, 1.0, -0.5, -0.5)] for k in range(steps)]
        t0 = time.perf_counter()
        for v in volts:
            plant.step(0.02, v)
        best = min(best, (time.perf_counter() - t0) / steps)
    return best * 1e6


PATHS = ("python", "c-core", "c-loop")  # --plant-core python, c-core, auto (the C loop on a raw socket)
_CORE = {"python": "python", "c-core": "c-core", "c-loop": "auto"}


class _PairBus:
    """What the raw transport needs of a SocketcanBus: a socketpair stands in for the CAN socket."""

    def __init__(self) -> None:
        self.socket, self.peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.peer.setblocking(False)

    def set_filters(self, filters: Any) -> None:
        pass

    def drain(self) -> None:
        while True:
            try:
                self.peer.recv(16)
            except BlockingIOError:
                return

    def close(self) -> None:
        self.socket.close()
        self.peer.close()


def platform_plant() -> PlantConfig:
    """The plant section of the shipped heave + pitch scenario (memo.toml, the loads at every step)."""
    from rig.inputs import scenario

    return scenario.load(REPO / "scenarios" / "platform" / "heave_pitch.toml").plant


def sync_cost_us(cfg: PlantConfig, path: str, cycles: int) -> tuple[float, float]:
    """(median, mean) µs of the node's SYNC on one path, open loop under a heave + pitch command
    motion. The mean carries the steps that re-derive the loads (where a jack moved LOAD_MOVE_M
    since the last), the median the ones that hold them."""
    P = protocol()
    bus = _PairBus()
    t = [100.0]
    try:
        node = PlantNode.from_config(bus, cfg, (1, 2, 3, 4), mode="lockstep", dt_s=0.02,  # type: ignore[arg-type]
                                     raw=True, clock=lambda: t[0], plant_core=_CORE[path])
        assert node.path.name == path, (path, node.path_reason)
        node.start()
        bus.peer.send(pack_frame(P.nmt.frame_id, P.nmt.pack(NMT_START, 0)))
        node.poll(0.0)
        bus.drain()
        lsb = P.kinds["command"]
        took = []
        for k0 in range(cycles):
            k = k0 % 240 + 1
            t[0] += 0.02
            bus.peer.send(pack_frame(P.sync.frame_id, P.sync.pack(k)))
            t0 = time.perf_counter()
            node.poll(0.0)
            took.append(time.perf_counter() - t0)
            bus.drain()
            heave, pitch = 2.0 * math.sin(0.03 * k0), 1.0 * math.sin(0.05 * k0)
            for nd, v in zip((1, 2, 3, 4), (heave + pitch, heave + pitch, heave - pitch, heave - pitch),
                             strict=True):
                bus.peer.send(pack_frame(P.frame_id("command", nd), lsb.pack(round(v, 3), k, 0)))
            node.poll(0.0)
            bus.drain()
        return statistics.median(took) * 1e6, statistics.fmean(took) * 1e6
    finally:
        bus.close()


def sync_costs(cycles: int, rounds: int) -> dict[tuple[str, bool, str], float]:
    """(path, with the term, "median" | "mean") -> the least of the rounds' figures, in µs."""
    with_term = platform_plant()
    without = dataclasses.replace(with_term, platform=None)
    best: dict[tuple[str, bool, str], float] = {}
    for _ in range(rounds):
        for path in PATHS:
            for term, cfg in ((True, with_term), (False, without)):
                for stat, us in zip(("median", "mean"), sync_cost_us(cfg, path, cycles), strict=True):
                    best[path, term, stat] = min(best.get((path, term, stat), math.inf), us)
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--cycles", type=int, default=2000, help="SYNCs per path and plant and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--costs-only", action="store_true",
                    help="skip the rigid-body comparison (scipy; slow in the VM guest)")
    a = ap.parse_args(argv)
    plain, loaded = step_cost_us(False, a.steps), step_cost_us(True, a.steps)
    print(f"plant step, 4 channels, 20 ms: constant parameters {plain:.1f} us, with the platform's load "
          f"term {loaded:.1f} us ({loaded / plain:.0f}x)")
    if not a.costs_only:
        print("open loop 0.3 s, error against the coupled rigid body (max |dtheta| / max |theta|):")
        for dt in (0.002, 0.02):
            print(f"  step {dt * 1e3:g} ms: with the coupling torque {coupled_error(PlatformLoad, dt):.4f}, "
                  f"without it {coupled_error(NoCoupling, dt):.4f}")
    cost = sync_costs(a.cycles, a.rounds)
    print(f"the emulator's SYNC (PlantNode.poll, 4 channels, lock-step; {a.cycles} SYNCs, the least of "
          f"{a.rounds} rounds' median and mean), us:")
    print(f"  {'path':<8} {'no term':>9} {'platform':>9} {'the term':>9}   (median: {'no term':>7} "
          f"{'platform':>8} {'the term':>8})")
    for path in PATHS:
        off, on = cost[path, False, "mean"], cost[path, True, "mean"]
        m_off, m_on = cost[path, False, "median"], cost[path, True, "median"]
        print(f"  {path:<8} {off:9.1f} {on:9.1f} {on - off:9.1f}   (median: {m_off:7.1f} {m_on:8.1f} "
              f"{m_on - m_off:8.1f})")
    py = cost["python", True, "mean"] - cost["python", False, "mean"]
    c = cost["c-loop", True, "mean"] - cost["c-loop", False, "mean"]
    print(f"  the term costs {py:.1f} us per SYNC on the Python path, {c:.1f} us on the C loop (means)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
