"""The motion platform's loads on the four motors, applied at the start of every plant step.

Pure, no I/O, no clock (a :class:`plant_py.model.LoadTerm`): ``Plant.step`` calls
:meth:`PlatformLoad.terms` with the channels' state at the step's start, i.e. at the SYNC that
starts the step, before the step runs (the emulator's node and the sim tier step the same Plant, so
this is the one hook both use). docs/platform.md, "The loads in the emulator", derives it.

From the state (the plant's true shaft angles, not the encoder counts):

1. the pose q: the forward kinematics of the true jack lengths to LOAD_TOL_M, started from the
   last derivation's pose moved by its own Jacobian, q* + dq/dtheta (theta - theta*) (one Newton
   step from q* that needs no new evaluation: mostly within the tolerance already);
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

   Steps 1 and 2 run at the angles theta* of a step where a jack has moved more than LOAD_MOVE_M
   since the last derivation; their results are held in between (the loads are functions of the
   pose alone; a model decision, for cost: docs/platform.md "Re-deriving the loads"). The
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

# The loads (the pose, M_theta, K_theta, tau and with them the channels' dJ, dks) are functions of
# the pose alone: they are re-derived at a step where a jack has moved more than LOAD_MOVE_M (m of
# jack length) since the last derivation, and held between; dload follows every step
# (docs/platform.md, "Re-deriving the loads"). plant_c/platload.c reads the same threshold, in motor
# rad, from its params (plant_py/cbind.py).
LOAD_MOVE_M = 3e-3
# The pose the loads are derived at is solved to this largest jack-length residual (m): 1/40 of an
# encoder count of the memo's 600-count, 25 mm jack (41.7 um). The loads change by ~1e-6 relative
# over such a residual; the scored pose (plant_py.platform.forward) keeps FORWARD_TOL_M.
LOAD_TOL_M = 1e-6


class PlatformLoad:
    """The per-step load term of one platform (four channels, in the platform's jack order)."""

    def __init__(self, geometry: pf.Geometry, move_m: float = LOAD_MOVE_M) -> None:
        """move_m: re-derive the loads at a step where a jack has moved more than this (m) since the
        last derivation (0: at every step where one moved at all; < 0: at every step)."""
        self.geo = geometry
        self._g = _Geo.of(geometry)
        self.q = [0.0] * 4  # the last pose solved
        _, jac, fr = _lengths_jacobian(self._g, self.q)
        # dq/dtheta at q: the next derivation starts from q + a (theta - theta*)
        self._m, self._k, self._tau, self._a = _loads(self._g, self.q, jac, fr)
        self.errors = 0  # steps whose pose the kinematics could not solve: they keep the last loads
        self.derived = 0  # steps that derived the loads (the rest held them)
        self.move_m = move_m
        self.move_rad = move_m * self._g.rad_per_m  # the same in motor rad (platload_params_t)
        self._theta_ref = [0.0] * 4  # the jack angles (rad) they were derived at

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
        move = self.move_rad
        # held unless a jack moved (docs/platform.md "Re-deriving the loads"); NaN-safe as
        # platload.c: an angle that is not a number re-derives (and fails, counted)
        if not all(abs(t - r) <= move for t, r in zip(theta, self._theta_ref, strict=True)):
            try:
                q, jac, fr = _forward(g, [n + t / g.rad_per_m for n, t in zip(g.neutral, theta, strict=True)],
                                      _start(self.q, self._a, theta, self._theta_ref), LOAD_TOL_M)
                self._m, self._k, self._tau, self._a = _loads(g, q, jac, fr)
                self.q = q
                self._theta_ref = theta
                self.derived += 1
            except pf.PlatformError:
                # four jack lengths no pose has (jacks driven apart, e.g. by a fault): counted, and
                # the last pose's loads held, so the run goes on rather than the emulator stopping;
                # the next step tries again, from the last pose's start again
                self.errors += 1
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
M4 = list[list[float]]
V3 = list[float]


def _mul(a: M3, b: M3) -> M3:
    return [[a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)] for i in range(3)]


def _mv(a: M3, v: Sequence[float]) -> V3:
    return [a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2] for i in range(3)]


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: Sequence[float], b: Sequence[float]) -> V3:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _frame(g: _Geo, q: Sequence[float]) -> Frame:
    """(p, R, R g, [omega / q_dot_k], [e_k]) of pose q, R = Rz(psi) Ry(theta) Rx(phi) written out
    entry by entry. dR/dq_k = [omega_k]x R, so a cockpit point's velocity per q_dot_k is
    omega_k x (R c - R g) + (0, 0, e_k): the knuckle keeps G on its vertical line, so the origin's
    dp/dq_k (k >= 1) is -(omega_k x R g) without its z part, which e_k = (omega_k x R g)_z puts back."""
    cf, sf = math.cos(q[1]), math.sin(q[1])
    ct, st = math.cos(q[2]), math.sin(q[2])
    cp, sp = math.cos(q[3]), math.sin(q[3])
    sts, stc = st * sf, st * cf
    r = [[cp * ct, cp * sts - sp * cf, cp * stc + sp * sf],
         [sp * ct, sp * sts + cp * cf, sp * stc - cp * sf],
         [-st, ct * sf, ct * cf]]
    rg = _mv(r, g.guide)
    p = [g.guide[0] - rg[0], g.guide[1] - rg[1], q[0]]  # the knuckle: G stays on its vertical line
    jw = [[0.0, 0.0, 0.0], [cp * ct, sp * ct, -st], [-sp, cp, 0.0], [0.0, 0.0, 1.0]]
    ez = [w[0] * rg[1] - w[1] * rg[0] for w in jw]
    return p, r, rg, jw, ez


Frame = tuple[V3, M3, V3, list[V3], list[float]]


def _lengths_jacobian(g: _Geo, q: Sequence[float]) -> tuple[list[float], list[list[float]], Frame]:
    """(lengths, Jacobian, frame) at pose q; the frame is what _loads reads again. A jack's row is
    u . d(cockpit point)/dq_k, u its unit vector: u_z for heave, omega_k . ((R c - R g) x u) +
    u_z e_k for the angles (the moment arm about G)."""
    fr = _frame(g, q)
    p, r, rg, jw, ez = fr
    lengths, jac = [], []
    for c, b in zip(g.cockpit, g.base, strict=True):
        rc = _mv(r, c)
        d = [p[0] + rc[0] - b[0], p[1] + rc[1] - b[1], p[2] + rc[2] - b[2]]
        n = math.sqrt(_dot(d, d))
        u = [d[0] / n, d[1] / n, d[2] / n]
        w = _cross([rc[0] - rg[0], rc[1] - rg[1], rc[2] - rg[2]], u)
        lengths.append(n)
        jac.append([u[2], _dot(jw[1], w) + u[2] * ez[1], _dot(jw[2], w) + u[2] * ez[2],
                    _dot(jw[3], w) + u[2] * ez[3]])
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


def _start(q: Sequence[float], a: M4, theta: Sequence[float], ref: Sequence[float]) -> list[float]:
    """The Newton start q + a (theta - ref): the pose q (solved at the angles ref) moved by its
    dq/dtheta a, summed left to right as platload.c does."""
    d = [t - r for t, r in zip(theta, ref, strict=True)]
    out = []
    for i in range(4):
        acc = 0.0
        for j in range(4):
            acc += a[i][j] * d[j]
        out.append(q[i] + acc)
    return out


def _forward(g: _Geo, target: Sequence[float], q0: Sequence[float],
             tol_m: float = pf.FORWARD_TOL_M) -> tuple[list[float], list[list[float]], Frame]:
    """(pose, Jacobian and frame at it) with jack lengths ``target`` (largest residual <= tol_m),
    Newton from q0; PlatformError if none."""
    q = list(q0)
    for _ in range(pf.FORWARD_MAX_ITER):
        lengths, jac, fr = _lengths_jacobian(g, q)
        res = [x - t for x, t in zip(lengths, target, strict=True)]
        if max(abs(x) for x in res) <= tol_m:
            return q, jac, fr
        step = _solve(jac, [[x] for x in res])
        if step is None:
            raise pf.PlatformError("forward kinematics met a singular pose")
        q = [x - s[0] for x, s in zip(q, step, strict=True)]
    raise pf.PlatformError("forward kinematics did not converge")


def _loads(g: _Geo, q: Sequence[float], jac: list[list[float]],
           fr: Frame) -> tuple[M4, M4, list[float], M4]:
    """(M_theta, K_theta, tau, dq/dtheta) at pose q as plant_py.platform.jack_loads (jac, fr: the
    Jacobian and frame at q)."""
    ident = [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)]
    inv = _solve(jac, ident)
    if inv is None:
        raise pf.PlatformError("singular pose: no load can be reflected")
    a = [[x / g.rad_per_m for x in row] for row in inv]  # dq/dtheta
    _, r, rg, jw, ez = fr
    rcom = _mv(r, g.com)
    vc = [rcom[0] - rg[0], rcom[1] - rg[1], rcom[2] - rg[2]]
    jv = [[0.0, 0.0, 1.0]]  # d(CoM)/dq_k: heave, then omega_k x (R com - R g) + (0, 0, e_k)
    for k in (1, 2, 3):
        x = _cross(jw[k], vc)
        jv.append([x[0], x[1], x[2] + ez[k]])
    i_base = _mul(_mul(r, g.inertia), [[r[j][i] for j in range(3)] for i in range(3)])
    iw = [_mv(i_base, w) for w in jw]
    # the matrices are symmetric: the upper triangle, mirrored (as platload.c)
    m_q = [[0.0] * 4 for _ in range(4)]
    for k in range(4):
        for n in range(k, 4):
            m_q[k][n] = m_q[n][k] = g.mass * _dot(jv[k], jv[n]) + _dot(jw[k], iw[n])
    force = [-g.mass * pf.G_M_S2 * jv[k][2] - g.k[k] * q[k] for k in range(4)]
    force[0] = force[0] + g.balance  # the balance lifts along heave only
    ma = [[sum(m_q[k][n] * a[n][j] for n in range(4)) for j in range(4)] for k in range(4)]
    ka = [[a[k][i] * g.k[k] for i in range(4)] for k in range(4)]
    m_th = [[0.0] * 4 for _ in range(4)]
    k_th = [[0.0] * 4 for _ in range(4)]
    for i in range(4):
        for j in range(i, 4):
            m_th[i][j] = m_th[j][i] = sum(a[k][i] * ma[k][j] for k in range(4))
            k_th[i][j] = k_th[j][i] = sum(ka[k][i] * a[k][j] for k in range(4))
    tau = [-sum(a[k][i] * force[k] for k in range(4)) for i in range(4)]
    return m_th, k_th, tau, a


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
