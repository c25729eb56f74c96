"""The motion platform's loads on the four motors, applied at the start of every plant step.

Pure, no I/O, no clock (a :class:`plant_py.model.LoadTerm`): ``Plant.step`` calls
:meth:`PlatformLoad.terms` with the channels' state at the step's start, i.e. at the SYNC that
starts the step, before the step runs (the emulator's node and the sim tier step the same Plant, so
this is the one hook both use). docs/platform.md, "The loads in the emulator", derives it.

From the state (the plant's true shaft angles, not the encoder counts):

1. the pose q: the forward kinematics of the true jack lengths, started from the last two poses
   extrapolated;
2. the rigid-body loads at q (as plant_py.platform.jack_loads): the reflected mass matrix M_theta,
   the spring matrix K_theta and the static torque tau (gravity, balance, suspension at q).
   Both are computed by this module's scalar twins of plant_py.platform's numpy functions (equal
   to them within 1e-10 relative, tests/unit/test_platform_plant.py; a few times faster: the
   emulator runs them every step);
3. per channel i, on top of the channel's constant ChannelParams (the motor's rotor and screw,
   friction, kT/ra, the stroke):

   dJ_i    = M_theta[i, i]
   dks_i   = K_theta[i, i]
   dload_i = tau_i - K_theta[i, i] theta*_i + sum_{j != i} (K_theta[i, j] (theta_j - theta*_j)
                                                           + M_theta[i, j] a_j)

   Steps 1 and 2 run every LOAD_EVERY steps, at the angles theta*; their results are held in
   between (a model decision, for cost: docs/platform.md "Re-deriving the loads"). The
   ``- K_theta[i, i] theta*_i`` makes ks theta + load equal tau + K_theta (theta - theta*) at the
   step's start (tau holds the suspension's force at q already): the held tau carried along the
   springs, and the spring term carries the change over the step.
   a_j is channel j's acceleration at the step's start (ChannelState.accel_rad_s2, the left limit
   of the step before): the coupling of M_theta's off-diagonal terms, one step late, because each
   channel integrates alone. Neglected: the velocity terms (Coriolis, dM/dt) and the change of M
   (and of tau beyond the springs') between derivations and within one step; docs/platform.md
   says by how much. Four lengths that no pose has (the jacks driven apart) are counted in
   ``errors``, keep the last pose's loads and are tried again at the next step.

Path: rig.sim, and the emulator's python and cia402-python paths when no C path serves the node
(``--plant-core python``, no library). Its C twin, plant_c/platload.c, does the same arithmetic in
the same order for the sweep's batch kernel and the emulator's C paths, which then step it for the
node's Python path too (plant_py/core.py c_load_term; tests/unit/test_platload_c.py,
tests/unit/test_sweep_platform_c.py). It touches nothing outside itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from plant_py import platform as pf
from plant_py.errors import PlantError
from plant_py.model import ChannelState

# The loads (the pose, M_theta, K_theta, tau and with them the channels' dJ, dks) are re-derived
# every LOAD_EVERY steps and held between; dload follows every step (docs/platform.md, "Re-deriving
# the loads"). plant_c/platload.c reads the same number from its params (plant_py/cbind.py).
LOAD_EVERY = 4


class PlatformLoad:
    """The per-step load term of one platform (four channels, in the platform's jack order)."""

    def __init__(self, geometry: pf.Geometry, every: int = 0) -> None:
        """every: re-derive the loads every this many steps (0: LOAD_EVERY; 1: every step)."""
        self.geo = geometry
        self._g = _Geo.of(geometry)
        self.q = [0.0] * 4  # the last pose solved
        self._q_prev = [0.0] * 4  # and the one before (the next start: q + (q - q_prev))
        _, jac, fr = _lengths_jacobian(self._g, self.q)
        self._m, self._k, self._tau = _loads(self._g, self.q, jac, fr)
        self.errors = 0  # steps whose pose the kinematics could not solve: they keep the last loads
        self.every = every or LOAD_EVERY  # the loads are re-derived every this many steps
        self._theta_ref = [0.0] * 4  # the jack angles (rad) they were derived at
        self._hold = 0  # steps they are still held (0: derive them at the next step)

    @property
    def M(self) -> np.ndarray:  # noqa: N802 (M_theta, as the docs write it)
        """The last step's M_theta (kg m^2); K and tau likewise (statistics, tests)."""
        return np.array(self._m)

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        return np.array(self._k)

    @property
    def tau(self) -> np.ndarray:
        return np.array(self._tau)

    def terms(self, states: Sequence[ChannelState]) -> tuple[Sequence[float], Sequence[float],
                                                            Sequence[float]]:
        if len(states) != pf.N_JACKS:
            raise PlantError(f"platform load: {pf.N_JACKS} channels expected (got {len(states)})",
                             field="platform")
        g = self._g
        theta = [st.theta_rad for st in states]
        acc = [st.accel_rad_s2 for st in states]
        if self._hold > 0:
            self._hold -= 1  # the last derivation's loads, held (docs/platform.md "Re-deriving the loads")
        else:
            try:
                q, jac, fr = _forward(g, [n + t / g.rad_per_m for n, t in zip(g.neutral, theta, strict=True)],
                                      [x + (x - y) for x, y in zip(self.q, self._q_prev, strict=True)])
                self._m, self._k, self._tau = _loads(g, q, jac, fr)
                self.q, self._q_prev = q, self.q
                self._theta_ref = theta
                self._hold = self.every - 1 if self.every > 1 else 0
            except pf.PlatformError:
                # four jack lengths no pose has (jacks driven apart, e.g. by a fault): counted, and
                # the last pose's loads held, so the run goes on rather than the emulator stopping;
                # the next step tries again, from the last pose itself
                self.errors += 1
                self._q_prev = self.q
        m, k, ref = self._m, self._k, self._theta_ref
        d_j = [m[i][i] for i in range(4)]
        d_ks = [k[i][i] for i in range(4)]
        # the springs' change since the derivation (K_theta's off-diagonal terms: the diagonal's is
        # in d_ks) and M_theta's coupling
        d_load = [self._tau[i] - d_ks[i] * ref[i]
                  + sum(k[i][j] * (theta[j] - ref[j]) + m[i][j] * acc[j] for j in range(4) if j != i)
                  for i in range(4)]
        return d_j, d_ks, d_load


# --- the kinematics and loads of one pose in scalar Python (4 jacks, 4 DOF) ---------------------
# plant_py.platform's numpy functions spend ~1.4 ms per pose on small-array overhead; these do the
# same arithmetic on floats (tests/unit/test_platform_plant.py: equal to them within 1e-10 relative).

M3 = list[list[float]]
V3 = list[float]


def _mul(a: M3, b: M3) -> M3:
    return [[a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)] for i in range(3)]


def _mv(a: M3, v: Sequence[float]) -> V3:
    return [a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2] for i in range(3)]


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _frame(g: _Geo, q: Sequence[float]) -> tuple[V3, M3, list[V3], list[M3]]:
    """(p, R, [dp/dq_k], [dR/dq_k]) as plant_py.platform.cockpit_frame, R = Rz(psi) Ry(theta) Rx(phi),
    written out entry by entry."""
    cf, sf = math.cos(q[1]), math.sin(q[1])
    ct, st = math.cos(q[2]), math.sin(q[2])
    cp, sp = math.cos(q[3]), math.sin(q[3])
    sts, stc = st * sf, st * cf
    r = [[cp * ct, cp * sts - sp * cf, cp * stc + sp * sf],
         [sp * ct, sp * sts + cp * cf, sp * stc - cp * sf],
         [-st, ct * sf, ct * cf]]
    dr = [[[0.0] * 3 for _ in range(3)],
          [[0.0, r[0][2], -cp * sts + sp * cf], [0.0, r[1][2], -sp * sts - cp * cf],
           [0.0, ct * cf, -ct * sf]],
          [[-cp * st, cp * ct * sf, cp * ct * cf], [-sp * st, sp * ct * sf, sp * ct * cf], [-ct, -sts, -stc]],
          [[-r[1][0], -r[1][1], -r[1][2]], [r[0][0], r[0][1], r[0][2]], [0.0, 0.0, 0.0]]]
    rg = _mv(r, g.guide)
    p = [g.guide[0] - rg[0], g.guide[1] - rg[1], q[0]]  # the knuckle: G stays on its vertical line
    dp = [[0.0, 0.0, 1.0]]
    for k in (1, 2, 3):
        d = _mv(dr[k], g.guide)
        dp.append([-d[0], -d[1], 0.0])
    return p, r, dp, dr


Frame = tuple[V3, M3, list[V3], list[M3]]


def _lengths_jacobian(g: _Geo, q: Sequence[float]) -> tuple[list[float], list[list[float]], Frame]:
    """(lengths, Jacobian, frame) at pose q; the frame is what _loads reads again."""
    fr = _frame(g, q)
    p, r, dp, dr = fr
    lengths, jac = [], []
    for c, b in zip(g.cockpit, g.base, strict=True):
        rc = _mv(r, c)
        d = [p[0] + rc[0] - b[0], p[1] + rc[1] - b[1], p[2] + rc[2] - b[2]]
        n = math.sqrt(_dot(d, d))
        u = [d[0] / n, d[1] / n, d[2] / n]
        row = [u[2]]
        for k in (1, 2, 3):
            drc = _mv(dr[k], c)
            row.append(u[0] * (dp[k][0] + drc[0]) + u[1] * (dp[k][1] + drc[1]) + u[2] * drc[2])
        lengths.append(n)
        jac.append(row)
    return lengths, jac, fr


def _solve(a: list[list[float]], rhs: list[list[float]]) -> list[list[float]] | None:
    """X with a X = rhs (4 x 4 a, 4 x m rhs) by Gauss-Jordan with partial pivoting; None: singular."""
    n = len(a)
    m = [a[i][:] + rhs[i][:] for i in range(n)]
    scale = max(abs(x) for row in a for x in row)
    for col in range(n):
        piv = max(range(col, n), key=lambda i: abs(m[i][col]))
        if not abs(m[piv][col]) > 1e-12 * scale:
            return None
        m[col], m[piv] = m[piv], m[col]
        inv = 1.0 / m[col][col]
        m[col] = [x * inv for x in m[col]]
        for i in range(n):
            if i != col and m[i][col] != 0.0:
                f = m[i][col]
                m[i] = [x - f * y for x, y in zip(m[i], m[col], strict=True)]
    return [row[n:] for row in m]


def _forward(g: _Geo, target: Sequence[float],
             q0: Sequence[float]) -> tuple[list[float], list[list[float]], Frame]:
    """(pose, Jacobian and frame at it) with jack lengths ``target``, Newton from q0; PlatformError if
    none."""
    q = list(q0)
    for _ in range(pf.FORWARD_MAX_ITER):
        lengths, jac, fr = _lengths_jacobian(g, q)
        res = [x - t for x, t in zip(lengths, target, strict=True)]
        if max(abs(x) for x in res) <= pf.FORWARD_TOL_M:
            return q, jac, fr
        step = _solve(jac, [[x] for x in res])
        if step is None:
            raise pf.PlatformError("forward kinematics met a singular pose")
        q = [x - s[0] for x, s in zip(q, step, strict=True)]
    raise pf.PlatformError("forward kinematics did not converge")


def _loads(g: _Geo, q: Sequence[float], jac: list[list[float]], fr: Frame) -> tuple[M3, M3, list[float]]:
    """(M_theta, K_theta, tau) at pose q as plant_py.platform.jack_loads (jac, fr: the Jacobian and
    frame at q)."""
    ident = [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)]
    inv = _solve(jac, ident)
    if inv is None:
        raise pf.PlatformError("singular pose: no load can be reflected")
    a = [[x / g.rad_per_m for x in row] for row in inv]  # dq/dtheta
    _, r, dp, dr = fr
    jv = [[dp[k][i] + _dot(dr[k][i], g.com) for i in range(3)] for k in range(4)]  # d(CoM)/dq_k
    cp, sp, ct, st = math.cos(q[3]), math.sin(q[3]), math.cos(q[2]), math.sin(q[2])
    jw = [[0.0, 0.0, 0.0], [cp * ct, sp * ct, -st], [-sp, cp, 0.0], [0.0, 0.0, 1.0]]  # omega / q_dot_k
    i_base = _mul(_mul(r, g.inertia), [[r[j][i] for j in range(3)] for i in range(3)])
    iw = [_mv(i_base, w) for w in jw]
    m_q = [[g.mass * _dot(jv[k], jv[n]) + _dot(jw[k], iw[n]) for n in range(4)] for k in range(4)]
    force = [-g.mass * pf.G_M_S2 * jv[k][2] + g.balance * dp[k][2] - g.k[k] * q[k] for k in range(4)]
    ma = [[sum(m_q[k][n] * a[n][j] for n in range(4)) for j in range(4)] for k in range(4)]
    m_th = [[sum(a[k][i] * ma[k][j] for k in range(4)) for j in range(4)] for i in range(4)]
    k_th = [[sum(a[k][i] * g.k[k] * a[k][j] for k in range(4)) for j in range(4)] for i in range(4)]
    tau = [-sum(a[k][i] * force[k] for k in range(4)) for i in range(4)]
    return m_th, k_th, tau


@dataclass(frozen=True)
class _Geo:
    """A Geometry's numbers as Python floats (what the scalar functions read)."""

    base: tuple[tuple[float, ...], ...]
    cockpit: tuple[tuple[float, ...], ...]
    guide: tuple[float, ...]
    com: tuple[float, ...]
    inertia: list[list[float]]
    mass: float
    balance: float
    k: tuple[float, ...]
    rad_per_m: float
    neutral: tuple[float, ...]

    @classmethod
    def of(cls, g: pf.Geometry) -> _Geo:
        rows = lambda a: tuple(tuple(float(x) for x in r) for r in a)  # noqa: E731
        return cls(rows(g.base_m), rows(g.cockpit_m), tuple(float(x) for x in g.guide_m),
                   tuple(float(x) for x in g.com_m), [list(map(float, r)) for r in g.inertia_kgm2],
                   float(g.mass_kg), float(g.balance_N),
                   (float(g.k_heave_N_m), float(g.k_roll_Nm_rad), float(g.k_pitch_Nm_rad),
                    float(g.k_yaw_Nm_rad)),
                   float(g.rad_per_m), tuple(float(x) for x in g.neutral_m))
