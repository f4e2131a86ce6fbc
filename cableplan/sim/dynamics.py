"""Full dynamics of cable + quadrotors (paper eqs. 2a-2d) and a geometric fixed-step integrator.

State (one flat vector, layout in :class:`Layout`)
--------------------------------------------------
``P`` (n, 3) point positions, ``V`` (n, 3) point velocities, then per robot (in
``system.robots`` order) its attitude ``R`` in SO(3) (body to world, stored column-major, 9
numbers) and body angular velocity ``W`` (3,), rad/s; with a motor lag, per robot the *actual*
collective thrust (N) and body torque (N m) follow.

Equations
---------
* every point i (eq. 2d; eq. 2a for a robot's point, whose mass is ``m_i + m_R``)::

      m_bar_i a_i = F_i - F_{i-1} - c_i v_i - m_bar_i g e3 + f_j R_j e3 + w_i

  with the springs of eq. (1) (``F_i`` the force of segment i on point i, the anchor segment
  included for class (a); with ``slack=True``, the default, a segment shorter than its rest
  length carries no force: the true cable cannot push), viscous damping ``c_i`` on every
  point, the thrust ``f_j R_j e3`` of the robot holding the point and an external (wind)
  force ``w_i``;
* attitude (eqs. 2b, 2c)::  ``J W' = M - W x J W``,  ``R' = R hat(W)`` (W in the body frame);
* motor lag (optional, time constant tau)::  ``f' = (f_cmd - f) / tau``, same for the torque.

Integrator
----------
Runge-Kutta-Munthe-Kaas of order 4 (RKMK4, Iserles et al., *Lie-group methods*, Acta Numerica
2000): the classical RK4 tableau on the vector-space part (P, V, W, motor states) and, for each
rotation, RK4 on the local coordinate theta of ``R = R0 exp(hat(theta))`` whose equation is
``theta' = dexp^{-1}_{-theta}(W) = W + theta x W / 2 + theta x (theta x W) / 12`` (truncated as
RKMK4 needs).  The update ``R0 exp(hat(theta))`` uses Rodrigues' formula, so R stays on SO(3)
to rounding error whatever the step (no projection).  Inputs (thrust, torque, wind) are held
over a step (zero-order hold, as a digital controller does).

Measured accuracy (tests/test_sim_dynamics.py): the Table I cable and two Crazyflies, every
mode excited (random point velocities 5 cm/s, attitudes 0.15 rad, body rates 1 rad/s,
piecewise-constant thrust/torque/wind, motor lag), 0.5 s against scipy ``solve_ivp`` DOP853
at rtol 1e-12: at h = 1 ms the largest point-position error is 1.8e-8 m (velocity 2.7e-6 m/s,
attitude 2e-12); h = 2 ms gives 2.9e-7 m, h = 0.5 ms 1.2e-9 m (order 4).  60 000 steps of fast
tumbling keep |R^T R - I| below 3e-12 and conserve angular momentum to 2e-12.  The stiffest mode
of the Table I chain is 168 rad/s, so h = 1 ms is h*omega ~ 0.17, far inside RK4's stability
interval (2.8).

Everything is built once as CasADi SX expressions: :class:`Dynamics` gives numeric functions
for the right-hand side (for reference solvers) and one step, and the symbolic pieces the
closed loop (:mod:`cableplan.sim.simulate`) compiles together with the controller.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model import CableSystem

__all__ = ["Layout", "Dynamics", "hat", "vee", "expm_so3", "rot_to_state", "state_to_rot"]


def hat(w):
    """Skew matrix of a 3-vector (CasADi)."""
    return ca.vertcat(ca.horzcat(0, -w[2], w[1]),
                      ca.horzcat(w[2], 0, -w[0]),
                      ca.horzcat(-w[1], w[0], 0))


def vee(S):
    """Inverse of :func:`hat` for a skew matrix (CasADi)."""
    return ca.vertcat(S[2, 1], S[0, 2], S[1, 0])


def expm_so3(theta):
    """``exp(hat(theta))`` by Rodrigues' formula, safe at theta = 0 (CasADi)."""
    a2 = ca.dot(theta, theta)
    a = ca.sqrt(a2 + 1e-200)
    A = ca.sin(a) / a
    B = 2.0 * ca.sin(0.5 * a) ** 2 / (a * a)
    K = hat(theta)
    return ca.DM.eye(3) + A * K + B * (K @ K)


def rot_to_state(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation -> (..., 9) column-major, as stored in the state."""
    R = np.asarray(R, float)
    return np.swapaxes(R, -1, -2).reshape(R.shape[:-2] + (9,))


def state_to_rot(r: np.ndarray) -> np.ndarray:
    """(..., 9) column-major -> (..., 3, 3)."""
    r = np.asarray(r, float)
    return np.swapaxes(r.reshape(r.shape[:-1] + (3, 3)), -1, -2)


@dataclass(frozen=True)
class Layout:
    """Index layout of the flat state vector (see the module docstring)."""

    n: int
    n_robots: int
    motor_lag: bool

    @property
    def P(self):
        return slice(0, 3 * self.n)

    @property
    def V(self):
        return slice(3 * self.n, 6 * self.n)

    def R(self, j):
        o = 6 * self.n + 12 * j
        return slice(o, o + 9)

    def W(self, j):
        o = 6 * self.n + 12 * j + 9
        return slice(o, o + 3)

    def motor(self, j):
        """Actual thrust (1) and torque (3) of robot j (motor lag only)."""
        o = 6 * self.n + 12 * self.n_robots + 4 * j
        return slice(o, o + 4)

    @property
    def size(self) -> int:
        return 6 * self.n + 12 * self.n_robots + (4 * self.n_robots if self.motor_lag else 0)

    def pack(self, P, V, R, W, motor=None) -> np.ndarray:
        """Flat state from P (n,3), V (n,3), R (nR,3,3), W (nR,3), motor (nR,4) or None."""
        x = np.zeros(self.size)
        x[self.P] = np.asarray(P, float).ravel()
        x[self.V] = np.asarray(V, float).ravel()
        for j in range(self.n_robots):
            x[self.R(j)] = rot_to_state(R[j])
            x[self.W(j)] = W[j]
            if self.motor_lag:
                x[self.motor(j)] = motor[j]
        return x

    def unpack(self, X: np.ndarray) -> dict:
        """Split states (..., size) into P, V (..., n, 3), R (..., nR, 3, 3), W (..., nR, 3)
        and, with a motor lag, motor (..., nR, 4)."""
        X = np.asarray(X)
        lead = X.shape[:-1]
        out = {"P": X[..., self.P].reshape(lead + (self.n, 3)),
               "V": X[..., self.V].reshape(lead + (self.n, 3)),
               "R": np.stack([state_to_rot(X[..., self.R(j)]) for j in range(self.n_robots)],
                             axis=-3) if self.n_robots else np.zeros(lead + (0, 3, 3)),
               "W": np.stack([X[..., self.W(j)] for j in range(self.n_robots)], axis=-2)
               if self.n_robots else np.zeros(lead + (0, 3))}
        if self.motor_lag:
            out["motor"] = np.stack([X[..., self.motor(j)] for j in range(self.n_robots)],
                                    axis=-2)
        return out


class Dynamics:
    """Equations of motion of a :class:`~cableplan.model.CableSystem` with its robots.

    Parameters
    ----------
    system : the (true) cable and robots.
    motor_tau : first-order motor lag time constant in s, or None (inputs act instantly).

    Numeric members (numpy in, numpy out)
    -------------------------------------
    ``rhs(x, u, w)``: time derivative of the state in *embedded* form (``R' = R hat(W)`` on the
    9 entries), for reference integrators.  ``step(x, u, w, h)``: one RKMK4 step.
    ``u`` (4 nR,): per robot ``[f, Mx, My, Mz]`` (commanded, N and N m); ``w`` (3n,): external
    force on every point in N (point-major).
    """

    def __init__(self, system: CableSystem, motor_tau: float | None = None,
                 slack: bool = True):
        self.system = system
        self.motor_tau = None if motor_tau is None else float(motor_tau)
        if self.motor_tau is not None and not self.motor_tau > 0:
            raise ValueError("motor_tau must be > 0 s (or None)")
        self.slack = bool(slack)
        self.layout = Layout(system.n, len(system.robots), self.motor_tau is not None)
        self.mbar = np.array([system.point_mass_total(i + 1) for i in range(system.n)])
        self.n_theta = self.cable_values().size
        self._rhs = self._step = None  # numeric functions, built on first use

    # -- the cable's numbers as a parameter vector ----------------------------------------
    def cable_values(self, system: CableSystem | None = None) -> np.ndarray:
        """(n_theta,) the cable's numbers of ``system`` (default: this one's) in the order of
        the ``theta`` argument of :meth:`step_sym`: masses (n, kg), damping (n, N s/m),
        stiffness (n-1, N/m), rest lengths (n-1, m), then for an anchored cable the anchor
        segment's stiffness (N/m) and rest length (m).  ``system`` must have this one's
        points, anchor position and robots (only the cable's numbers may differ)."""
        s = self.system if system is None else system
        parts = [s.masses, s.damping, s.stiffness, s.rest_lengths]
        if self.system.anchor is not None:
            parts.append([s.anchor.stiffness, s.anchor.rest_length])
        out = np.concatenate([np.asarray(v, float).ravel() for v in parts])
        if system is not None and out.size != self.n_theta:
            raise ValueError(f"cable_values: expected a cable of {self.system.n} points "
                             f"{'with' if self.system.anchor else 'without'} an anchor")
        return out

    def _cable(self, theta):
        """(masses, damping, stiffness, rest, anchor (k, l) or None, mbar) as lists of
        numbers (``theta`` None: this system's) or of CasADi scalars of ``theta``."""
        s, n = self.system, self.system.n
        v = self.cable_values() if theta is None else theta
        m = [v[i] for i in range(n)]
        c = [v[n + i] for i in range(n)]
        k = [v[2 * n + i] for i in range(n - 1)]
        rest = [v[3 * n - 1 + i] for i in range(n - 1)]
        anc = (v[4 * n - 2], v[4 * n - 1]) if s.anchor is not None else None
        mbar = list(m)
        for r in s.robots:
            mbar[r.point - 1] = mbar[r.point - 1] + r.mass
        return m, c, k, rest, anc, mbar

    def _build(self):
        nx, nu = self.layout.size, 4 * len(self.system.robots)
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", nu)
        w = ca.SX.sym("w", 3 * self.system.n)
        h = ca.SX.sym("h")
        self._rhs = ca.Function("rhs", [x, u, w], [self.rhs_sym(x, u, w)], ["x", "u", "w"],
                                ["xdot"])
        self._step = ca.Function("step", [x, u, w, h], [self.step_sym(x, u, w, h)],
                                 ["x", "u", "w", "h"], ["x_next"])

    # -- numeric ------------------------------------------------------------------------------
    def rhs(self, x, u, w=None) -> np.ndarray:
        if self._rhs is None:
            self._build()
        w = np.zeros(3 * self.system.n) if w is None else w
        return np.asarray(self._rhs(x, u, w)).ravel()

    def step(self, x, u, w=None, h=1e-3) -> np.ndarray:
        if self._step is None:
            self._build()
        w = np.zeros(3 * self.system.n) if w is None else w
        return np.asarray(self._step(x, u, w, h)).ravel()

    def integrate(self, x0, U, Wind=None, h=1e-3) -> np.ndarray:
        """Open-loop RKMK4 integration with piecewise-constant inputs.

        ``U`` (steps, 4 nR) inputs held over each step, ``Wind`` (steps, 3n) or None.
        Returns the states (steps + 1, size), x0 first.
        """
        U = np.atleast_2d(np.asarray(U, float))
        steps = U.shape[0]
        Wind = np.zeros((steps, 3 * self.system.n)) if Wind is None else np.asarray(Wind)
        x = ca.SX.sym("x", self.layout.size)
        u = ca.SX.sym("u", U.shape[1])
        w = ca.SX.sym("w", 3 * self.system.n)
        f = ca.Function("step_h", [x, u, w], [self.step_sym(x, u, w, float(h))])
        chunk = min(steps, 500)  # mapaccum unrolls: keep its graph small
        run = f.mapaccum("run", chunk)
        X = np.empty((steps + 1, self.layout.size))
        X[0] = x0
        for k in range(0, steps, chunk):
            m = min(chunk, steps - k)
            Uk, Wk = U[k:k + chunk], Wind[k:k + chunk]
            if m < chunk:
                Uk = np.vstack([Uk, np.zeros((chunk - m, U.shape[1]))])
                Wk = np.vstack([Wk, np.zeros((chunk - m, Wind.shape[1]))])
            X[k + 1:k + 1 + m] = np.asarray(run(X[k], Uk.T, Wk.T)).T[:m]
        return X

    # -- symbolic pieces ----------------------------------------------------------------------
    def _points(self, x):
        n = self.system.n
        P = [x[3 * i:3 * i + 3] for i in range(n)]
        V = [x[3 * n + 3 * i:3 * n + 3 * i + 3] for i in range(n)]
        return P, V

    def applied(self, x, u):
        """Per robot (thrust, torque) acting now: the motor states or the commands."""
        out = []
        for j in range(len(self.system.robots)):
            if self.layout.motor_lag:
                m = x[self.layout.motor(j)]
            else:
                m = u[4 * j:4 * j + 4]
            out.append((m[0], m[1:4]))
        return out

    def _spring(self, d, k, rest):
        """Force of a segment d = p_{i+1} - p_i on point i (eq. 1); slack (no force) when
        shorter than its rest length if ``self.slack``: a real cable cannot push."""
        L = ca.sqrt(ca.dot(d, d))
        stretch = 1.0 - rest / L
        if self.slack:
            stretch = ca.fmax(stretch, 0.0)
        return k * stretch * d

    def accelerations_sym(self, P, V, Rs, thrusts, w, theta=None):
        """Point accelerations (list of 3-vectors) for positions/velocities/attitudes;
        ``theta``: the cable's numbers (:meth:`cable_values` layout) or None (this one's)."""
        s = self.system
        n = s.n
        g = s.gravity
        _, c, k, rest, anc, mbar = self._cable(theta)
        F = [ca.SX.zeros(3, 1) for _ in range(n)]
        for i in range(n - 1):
            f = self._spring(P[i + 1] - P[i], k[i], rest[i])  # on point i (eq. 1)
            F[i] = F[i] + f
            F[i + 1] = F[i + 1] - f
        if s.anchor is not None:
            d0 = P[0] - ca.DM(list(s.anchor.position))
            F[0] = F[0] - self._spring(d0, anc[0], anc[1])
        for j, r in enumerate(s.robots):
            F[r.point - 1] = F[r.point - 1] + thrusts[j] * Rs[j][:, 2]
        acc = []
        for i in range(n):
            fi = F[i] - c[i] * V[i] + w[3 * i:3 * i + 3]
            acc.append(fi / mbar[i] - ca.DM([0.0, 0.0, g]))
        return acc

    def _vector_field(self, x, u, w, Rs, theta=None):
        """Derivatives of the vector-space part (P, V, W, motor) given the attitudes."""
        s = self.system
        P, V = self._points(x)
        act = self.applied(x, u)
        acc = self.accelerations_sym(P, V, Rs, [a[0] for a in act], w, theta)
        dW, dM = [], []
        for j, r in enumerate(s.robots):
            J = np.asarray(r.inertia, float)
            Wj = x[self.layout.W(j)]
            JW = ca.DM(J) * Wj
            dW.append((act[j][1] - ca.cross(Wj, JW)) / ca.DM(J))
            if self.layout.motor_lag:
                m = x[self.layout.motor(j)]
                dM.append((u[4 * j:4 * j + 4] - m) / self.motor_tau)
        return ca.vertcat(*V), ca.vertcat(*acc), dW, dM

    def _rots(self, x):
        return [ca.reshape(x[self.layout.R(j)], 3, 3) for j in range(len(self.system.robots))]

    def rhs_sym(self, x, u, w, theta=None):
        """Embedded-form derivative of the state (CasADi); ``theta`` as in :meth:`step_sym`."""
        Rs = self._rots(x)
        dP, dV, dW, dM = self._vector_field(x, u, w, Rs, theta)
        parts = [dP, dV]
        for j in range(len(self.system.robots)):
            Rd = Rs[j] @ hat(x[self.layout.W(j)])
            parts += [ca.reshape(Rd, 9, 1), dW[j]]
        parts += dM
        return ca.vertcat(*parts)

    def step_sym(self, x, u, w, h, theta=None):
        """One RKMK4 step of length h with inputs held (CasADi).

        ``theta``: the cable's numbers as a CasADi vector (:meth:`cable_values` layout), so
        one compiled step serves every cable of this topology; None: this system's numbers.
        """
        L = self.layout
        nR = len(self.system.robots)
        R0 = self._rots(x)
        lin = [L.P, L.V] + [L.W(j) for j in range(nR)]
        if L.motor_lag:
            lin += [L.motor(j) for j in range(nR)]

        def lin_part(z):
            return ca.vertcat(*[z[s] for s in lin])

        def with_lin(v):
            """Full state with the linear part v (rotation slots left zero)."""
            z = ca.SX.zeros(L.size, 1)
            o = 0
            for s in lin:
                k = s.stop - s.start
                z[s] = v[o:o + k]
                o += k
            return z

        y0 = lin_part(x)

        def stage(y, thetas):
            z = with_lin(y)
            Rs = [R0[j] @ expm_so3(thetas[j]) for j in range(nR)]
            dP, dV, dW, dM = self._vector_field(z, u, w, Rs, theta)
            dy = ca.vertcat(dP, dV, *dW, *dM)
            K = []
            for j in range(nR):
                Wj = z[L.W(j)]
                th = thetas[j]
                c1 = ca.cross(th, Wj)
                K.append(Wj + 0.5 * c1 + ca.cross(th, c1) / 12.0)
            return dy, K

        zero = [ca.SX.zeros(3, 1) for _ in range(nR)]
        k1, K1 = stage(y0, zero)
        k2, K2 = stage(y0 + 0.5 * h * k1, [0.5 * h * K1[j] for j in range(nR)])
        k3, K3 = stage(y0 + 0.5 * h * k2, [0.5 * h * K2[j] for j in range(nR)])
        k4, K4 = stage(y0 + h * k3, [h * K3[j] for j in range(nR)])
        y1 = y0 + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        z1 = with_lin(y1)
        for j in range(nR):
            th = h / 6.0 * (K1[j] + 2 * K2[j] + 2 * K3[j] + K4[j])
            z1[L.R(j)] = ca.reshape(R0[j] @ expm_so3(th), 9, 1)
        return z1
