"""Direct multiple shooting on the full translational dynamics: the planner baseline.

What one would write without flatness (CasADi's ``race_car`` style): the state is every point's
position and velocity (x = (P, V), 6n numbers), the controls are the robots' thrust vectors
``R_j f_j e3`` (3 per robot, piecewise constant over each of N intervals), and the dynamics are
eqs. (1), (2a), (2d) integrated by ``substeps`` classic RK4 steps per interval.  Constraints, at
the N + 1 nodes (controls: on each interval):

* thrust: thrust_min <= |u_j| <= thrust_max (squared);
* tilt: u_j,z >= |u_j| cos(tilt_max);
* tension: |p_{s+1} - p_s| >= l_s + tension_min / k_s (anchor segment too);
* obstacles (spheres): robots and points, and segment midpoints, outside radius + clearance;
* floor: every point's z >= floor; robot separation: |p_a - p_b| >= robot_separation_min;
* rest at both ends: the start/goal rest shapes of the problem, zero velocities.

Body rates are not constrained: the translational model has no attitude (the body-rate limit
is the one constraint family of cableplan that this baseline cannot state).  The objective is
the integral of the squared thrust-vector rate (smooth inputs), the analogue of cableplan's
snap objective.  The initial guess lies on the equilibrium manifold: rest shapes solved along
the straight robot path (smoothstep timing), with their static thrust vectors.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..equilibrium import equilibrium_from_robots
from ..problem import rest_positions

__all__ = ["MultipleShooting", "ShootingResult", "ShootingReference", "translational_rhs"]


def translational_rhs(system, x, u):
    """dx/dt of x = (P (3n), V (3n)) with thrust vectors u (3 nR, problem robot order).

    Works on CasADi symbols (x (6n, 1), u (3 nR, 1)); eq. (1) springs, damping on every
    point, gravity, thrust at the robot points, divided by m-bar.
    """
    n = system.n
    P = [x[3 * i:3 * i + 3] for i in range(n)]
    V = [x[3 * n + 3 * i:3 * n + 3 * i + 3] for i in range(n)]
    F = [ca.DM.zeros(3, 1) for _ in range(n)]
    for s in range(n - 1):
        d = P[s + 1] - P[s]
        f = system.stiffness[s] * (1.0 - system.rest_lengths[s] / ca.norm_2(d)) * d
        F[s] = F[s] + f
        F[s + 1] = F[s + 1] - f
    if system.anchor is not None:
        a = system.anchor
        d0 = P[0] - ca.DM(list(a.position))
        F[0] = F[0] - a.stiffness * (1.0 - a.rest_length / ca.norm_2(d0)) * d0
    for j, r in enumerate(system.robots):
        F[r.point - 1] = F[r.point - 1] + u[3 * j:3 * j + 3]
    acc = []
    for i in range(n):
        mb = system.point_mass_total(i + 1)
        acc.append((F[i] - system.damping[i] * V[i]) / mb - ca.DM([0.0, 0.0, system.gravity]))
    return ca.vertcat(*V, *acc)


@dataclass
class ShootingResult:
    """A multiple-shooting solution.

    t (N+1,) s nodes; P, V (N+1, n, 3) m, m/s; U (N, nR, 3) thrust vectors in N (interval k
    holds U[k]); success, status, iterations, solve_time_s (IPOPT's wall time), build_time_s,
    objective; ``fine``: the RK4 substep states (N substeps + 1, 6n) of the solution.
    """

    t: np.ndarray
    P: np.ndarray
    V: np.ndarray
    U: np.ndarray
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    build_time_s: float
    objective: float
    substeps: int
    info: dict = field(default_factory=dict)


class MultipleShooting:
    """Multiple-shooting NLP of a rest-to-rest problem (see the module docstring).

    Parameters
    ----------
    problem : :class:`~cableplan.problem.Problem` with a start and a goal (rest states) and a
        fixed duration.
    intervals : N shooting intervals.
    substeps : RK4 steps per interval.
    max_iter, tol : IPOPT's.
    """

    def __init__(self, problem, intervals: int = 60, substeps: int = 10,
                 max_iter: int = 3000, tol: float = 1e-8):
        if problem.goal is None or problem.duration is None:
            raise ValueError("multiple shooting needs a rest-to-rest problem with a duration")
        for ob in problem.obstacles:
            if ob.type != "sphere":
                raise ValueError(f"multiple shooting supports sphere obstacles, not {ob.type}")
        t0 = time.perf_counter()
        self.problem = problem
        self.system = s = problem.system
        self.N, self.M = int(intervals), int(substeps)
        self.T = float(problem.duration)
        self.h = self.T / self.N
        self.max_iter, self.tol = max_iter, tol
        self.nx, self.nu = 6 * s.n, 3 * len(s.robots)
        self.P_start = rest_positions(problem, problem.start)
        self.P_goal = rest_positions(problem, problem.goal)
        self._build()
        self.build_time_s = time.perf_counter() - t0

    def _build(self):
        s, N, M, h = self.system, self.N, self.M, self.h
        prob = self.problem
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        f = ca.Function("f", [x, u], [translational_rhs(s, x, u)])
        dt = h / M
        xk = x
        for _ in range(M):
            k1 = f(xk, u)
            k2 = f(xk + 0.5 * dt * k1, u)
            k3 = f(xk + 0.5 * dt * k2, u)
            k4 = f(xk + dt * k3, u)
            xk = xk + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.F = ca.Function("F", [x, u], [xk])
        self.f = f
        # MX variables over the mapped SX interval function: CasADi differentiates the map
        # once per interval structure instead of an inlined 600-step expression
        X = ca.MX.sym("X", self.nx, N + 1)
        U = ca.MX.sym("U", self.nu, N)
        g, lbg, ubg = [], [], []

        def add(expr, lo, hi):
            g.append(ca.vec(expr))
            m = g[-1].numel()
            lbg.append(np.full(m, lo, float))
            ubg.append(np.full(m, hi, float))

        Xn = self.F.map(N)(X[:, :N], U)
        add(X[:, 1:] - Xn, 0.0, 0.0)
        x0 = np.concatenate([self.P_start.ravel(), np.zeros(3 * s.n)])
        x1 = np.concatenate([self.P_goal.ravel(), np.zeros(3 * s.n)])
        add(X[:, 0] - x0, 0.0, 0.0)
        add(X[:, N] - x1, 0.0, 0.0)
        for j, r in enumerate(s.robots):
            uj = U[3 * j:3 * j + 3, :]
            sq = ca.sum1(uj ** 2)
            add(sq, r.thrust_min ** 2, r.thrust_max ** 2)
            add(uj[2, :] - np.cos(r.tilt_max) * ca.sqrt(sq + 1e-12), 0.0, np.inf)
        P = [X[3 * i:3 * i + 3, 1:N] for i in range(s.n)]
        segs = [(i, i + 1, s.rest_lengths[i], s.stiffness[i]) for i in range(s.n - 1)]
        for a, b, l, k in segs:
            add(ca.sum1((P[b] - P[a]) ** 2), (l + prob.tension_min / k) ** 2, np.inf)
        if s.anchor is not None:
            an = s.anchor
            d = P[0] - ca.repmat(ca.DM(list(an.position)), 1, N - 1)
            add(ca.sum1(d ** 2), (an.rest_length + prob.tension_min / an.stiffness) ** 2,
                np.inf)
        robot_idx = {r.point - 1 for r in s.robots}
        for ob in prob.obstacles:
            c = ca.repmat(ca.DM(list(ob.center)), 1, N - 1)
            for i in range(s.n):
                clr = prob.clearance_robot if i in robot_idx else prob.clearance_cable
                add(ca.sum1((P[i] - c) ** 2), (ob.radius + clr) ** 2, np.inf)
            for i in range(s.n - 1):
                mid = 0.5 * (P[i] + P[i + 1])
                add(ca.sum1((mid - c) ** 2), (ob.radius + prob.clearance_cable) ** 2, np.inf)
        if prob.floor is not None:
            for i in range(s.n):
                add(P[i][2, :], prob.floor, np.inf)
        if prob.robot_separation_min and len(s.robots) > 1:
            rp = [r.point - 1 for r in s.robots]
            for a in range(len(rp)):
                for b in range(a + 1, len(rp)):
                    add(ca.sum1((P[rp[a]] - P[rp[b]]) ** 2), prob.robot_separation_min ** 2,
                        np.inf)
        dU = U[:, 1:] - U[:, :-1]
        J = ca.sumsqr(dU) / h
        self._X, self._U = X, U
        w = ca.veccat(X, U)
        self.nlp = {"x": w, "f": J, "g": ca.vertcat(*g)}
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        opts = {"ipopt": {"print_level": 0, "max_iter": self.max_iter, "tol": self.tol,
                          "mu_strategy": "adaptive", "sb": "yes", "acceptable_tol": 1e-6},
                "print_time": False, "error_on_fail": False}
        self.solver = ca.nlpsol("multiple_shooting", "ipopt", self.nlp, opts)

    def initial_guess(self) -> np.ndarray:
        """Rest shapes along the straight robot path (smoothstep timing), static thrusts."""
        s, N = self.system, self.N
        tau = np.linspace(0.0, 1.0, N + 1)
        sm = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
        Xg = np.zeros((self.nx, N + 1))
        Ug = np.zeros((self.nu, N))
        rs = {r.name: (self.P_start[r.point - 1], self.P_goal[r.point - 1]) for r in s.robots}
        for k in range(N + 1):
            pos = {nm: a + sm[k] * (b - a) for nm, (a, b) in rs.items()}
            Pk = equilibrium_from_robots(s, pos, tension_min=None)
            Xg[:3 * s.n, k] = Pk.ravel()
            if k < N:
                net = s.point_forces(Pk, np.zeros_like(Pk))
                for j, r in enumerate(s.robots):
                    Ug[3 * j:3 * j + 3, k] = -net[r.point - 1]
        return np.concatenate([Xg.ravel(order="F"), Ug.ravel(order="F")])

    def solve(self, x0: np.ndarray | None = None) -> ShootingResult:
        """Solve from ``x0`` (default :meth:`initial_guess`); times IPOPT alone."""
        x0 = self.initial_guess() if x0 is None else x0
        t0 = time.perf_counter()
        sol = self.solver(x0=x0, lbg=self.lbg, ubg=self.ubg)
        wall = time.perf_counter() - t0
        st = self.solver.stats()
        w = np.asarray(sol["x"]).ravel()
        s, N = self.system, self.N
        nX = self.nx * (N + 1)
        X = w[:nX].reshape(N + 1, self.nx)
        U = w[nX:].reshape(N, self.nu)
        self._w = w
        return ShootingResult(
            t=np.linspace(0.0, self.T, N + 1), P=X[:, :3 * s.n].reshape(N + 1, s.n, 3),
            V=X[:, 3 * s.n:].reshape(N + 1, s.n, 3), U=U.reshape(N, len(s.robots), 3),
            success=bool(st.get("success", False)), status=str(st.get("return_status")),
            iterations=int(st.get("iter_count", -1)), solve_time_s=wall,
            build_time_s=self.build_time_s, objective=float(sol["f"]), substeps=self.M,
            info={"intervals": N, "substeps": self.M, "nx": int(w.size),
                  "ng": int(self.lbg.size)})

    def substep_states(self, res: ShootingResult) -> np.ndarray:
        """(N M + 1, 6n) states at every RK4 substep of the solution (for dense sampling)."""
        step = self._substep()
        out = [np.concatenate([res.P[0].ravel(), res.V[0].ravel()])]
        for k in range(self.N):
            x = np.concatenate([res.P[k].ravel(), res.V[k].ravel()])
            u = res.U[k].ravel()
            for _ in range(self.M):
                x = np.asarray(step(x, u)).ravel()
                out.append(x)
        return np.array(out)

    def _substep(self):
        if not hasattr(self, "_step"):
            x = ca.SX.sym("x", self.nx)
            u = ca.SX.sym("u", self.nu)
            dt = self.h / self.M
            k1 = self.f(x, u)
            k2 = self.f(x + 0.5 * dt * k1, u)
            k3 = self.f(x + 0.5 * dt * k2, u)
            k4 = self.f(x + dt * k3, u)
            self._step = ca.Function("rk4", [x, u], [x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        return self._step


class ShootingReference:
    """A multiple-shooting solution in the simulator's reference protocol.

    Positions and velocities between the RK4 substeps are cubic Hermite interpolants (from the
    substep states and the model's accelerations); each robot's thrust vector is its
    interval's control; its attitude is the thrust direction with yaw 0, and the body-rate and
    angular-acceleration feed-forwards are zero (the translational model has no attitude).
    ``flatmap`` is the problem's (it names the output points compared by the simulator).
    """

    def __init__(self, shooting: MultipleShooting, result: ShootingResult):
        self.problem = shooting.problem
        self.system = shooting.system
        self.flatmap = shooting.problem.flatmap
        self.duration = shooting.T
        self.info = {}
        self._X = shooting.substep_states(result)
        s = self.system
        self._dt = shooting.h / shooting.M
        U = np.repeat(result.U.reshape(result.U.shape[0], -1), shooting.M, axis=0)
        self._U = np.vstack([U, U[-1:]])
        f = shooting.f.map(self._X.shape[0])
        self._Xd = np.asarray(f(self._X.T, self._U.T)).T
        self._n = s.n

    def output_derivs(self, t):  # pragma: no cover - feedback is not used with this baseline
        raise NotImplementedError("a multiple-shooting plan has no flat-output derivatives")

    def sample(self, t) -> dict:
        t = np.atleast_1d(np.asarray(t, float))
        n, dt = self._n, self._dt
        x = np.clip(t, 0.0, self.duration) / dt
        i = np.clip(np.floor(x).astype(int), 0, self._X.shape[0] - 2)
        u = (x - i)[:, None]
        X0, X1, D0, D1 = self._X[i], self._X[i + 1], self._Xd[i] * dt, self._Xd[i + 1] * dt
        h00, h10 = 2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u
        h01, h11 = -2 * u ** 3 + 3 * u ** 2, u ** 3 - u ** 2
        Xt = h00 * X0 + h10 * D0 + h01 * X1 + h11 * D1
        Xdt = ((6 * u ** 2 - 6 * u) * X0 + (3 * u ** 2 - 4 * u + 1) * D0
               + (-6 * u ** 2 + 6 * u) * X1 + (3 * u ** 2 - 2 * u) * D1) / dt
        P = Xt[:, :3 * n].reshape(-1, n, 3)
        V = Xt[:, 3 * n:].reshape(-1, n, 3)
        A = Xdt[:, 3 * n:].reshape(-1, n, 3)
        Ui = self._U[np.clip(np.floor(x).astype(int), 0, self._U.shape[0] - 1)]
        out = {"t": t, "p": P, "v": V, "acc": A, "tension": self.system.tensions(P)}
        robots = {}
        N = t.size
        for j, r in enumerate(self.system.robots):
            T = Ui[:, 3 * j:3 * j + 3]
            zb = T / np.linalg.norm(T, axis=-1, keepdims=True)
            yb = np.cross(zb, np.array([1.0, 0.0, 0.0]))
            yb /= np.linalg.norm(yb, axis=-1, keepdims=True)
            xb = np.cross(yb, zb)
            robots[r.name] = {"thrust": np.linalg.norm(T, axis=-1), "thrust_vector": T,
                              "R": np.stack([xb, yb, zb], axis=-1), "omega": np.zeros((N, 3)),
                              "alpha": np.zeros((N, 3)), "torque": np.zeros((N, 3)),
                              "yaw": np.zeros(N), "yaw_rate": np.zeros(N),
                              "tilt": np.arccos(np.clip(zb[:, 2], -1, 1))}
        out["robots"] = robots
        return out
