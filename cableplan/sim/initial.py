"""The start of a run: the nominal reference sampled on the control grid, the controllers'
references from it, and the initial state (the plan's, or the true cable at rest under the
planned robot positions when the true cable differs), with the requested initial error.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import ProblemError
from ..model import CableSystem
from .control import REF_SIZE

__all__ = ["sample_grid", "reference_grid", "robot_refs", "initial_state", "same_cable",
           "check_true_system"]


def same_cable(a: CableSystem, b: CableSystem) -> bool:
    """True when ``a`` and ``b`` are the same cable, robots and gravity, number for number."""
    return (a.n == b.n and np.array_equal(a.masses, b.masses)
            and np.array_equal(a.rest_lengths, b.rest_lengths)
            and np.array_equal(a.stiffness, b.stiffness)
            and np.array_equal(a.damping, b.damping) and a.anchor == b.anchor
            and a.gravity == b.gravity and a.robots == b.robots)


def check_true_system(planning: CableSystem, true: CableSystem):
    """Raise ProblemError unless ``true`` has the planned points, anchor kind and robots."""
    if true.n != planning.n:
        raise ProblemError("cable.points", f"{planning.n} points, as the planned cable (the "
                           "flat outputs and robots are numbered on it)", true.n)
    if (true.anchor is None) != (planning.anchor is None):
        raise ProblemError("cable.anchor", "an anchor exactly when the planned cable has one "
                           f"(planned: {'anchored' if planning.anchor else 'not anchored'})")
    if [(r.name, r.point) for r in true.robots] != [(r.name, r.point) for r in planning.robots]:
        raise ProblemError("robots", "the planned robots on the planned points")


def _rot_from_thrust(fvec, yaw):
    b3 = fvec / np.linalg.norm(fvec)
    b1d = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    b2 = np.cross(b3, b1d)
    b2 /= np.linalg.norm(b2)
    return np.column_stack([np.cross(b2, b3), b2, b3])


def _expm(v):
    v = np.asarray(v, float)
    a = np.linalg.norm(v)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    if a < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(a) / a * K + (1 - math.cos(a)) / a ** 2 * (K @ K)


_GRID: dict = {}


def sample_grid(reference, t: np.ndarray, duration: float) -> dict:
    """``reference.sample(t)`` (t increasing), evaluated once for the instants before 0 and
    after the plan's end (where the protocol says the reference is at rest) and broadcast."""
    S, src = _compact(reference, t, duration)
    out = _expand(S, src)
    out["t"] = t
    return out


def reference_grid(reference, t: np.ndarray, duration: float, planning: CableSystem):
    """(ref_nom (K+1, nR, REF_SIZE) controller references, y_ref (K+1, n_out, 3) planned
    outputs, robot_ref (K+1, nR, 3) planned robot positions, S0: the sampled reference at
    t[0] as a one-instant sample) on the grid ``t``.

    The reference is sampled once per distinct instant (once before 0 and after the end,
    where it is at rest) and the controllers' references built on those samples before
    being spread on the grid.  The last grid of the last reference is kept (a Monte-Carlo
    worker flies one plan many times); the caller must not modify the arrays returned."""
    key = (t.size, float(t[0]), float(t[-1]), float(duration), id(planning))
    if _GRID.get("reference") is reference and _GRID.get("key") == key:
        return _GRID["value"]
    S, src = _compact(reference, t, duration)
    outs = [q - 1 for q in reference.flatmap.outputs]
    rob = [r.point - 1 for r in planning.robots]
    value = (robot_refs(S, planning)[src], S["p"][:, outs][src], S["p"][:, rob][src],
             _expand(S, src[:1]))
    _GRID.clear()
    _GRID.update(reference=reference, key=key, value=value, planning=planning)
    return value


def _expand(S, src):
    def expand(v):
        if isinstance(v, dict):
            return {k: expand(x) for k, x in v.items()}
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == S["p"].shape[0]:
            return v[src]
        return v
    return expand(S)


def _compact(reference, t: np.ndarray, duration: float):
    """(sample at the distinct instants, index of each grid instant in it)."""
    before, after = t < 0, t > duration
    if not before.any() and not after.any():
        return reference.sample(t), np.arange(t.size)
    inside = ~before & ~after
    ts = np.concatenate([[0.0] if before.any() else [], t[inside],
                         [t[after][0]] if after.any() else []])
    S = reference.sample(ts)
    b = 1 if before.any() else 0
    # row of ts for each instant: 0 before the start, then one each, the last after the end
    src = np.clip(np.arange(t.size) - int(before.sum()) + b, 0, ts.size - 1)
    src[before] = 0
    return S, src


def robot_refs(S: dict, system: CableSystem) -> np.ndarray:
    """(N, nR, REF_SIZE) controller references from a sampled reference."""
    N = S["p"].shape[0]
    out = np.zeros((N, len(system.robots), REF_SIZE))
    for j, r in enumerate(system.robots):
        Rr = S["robots"][r.name]
        out[:, j, 0:3] = S["p"][:, r.point - 1]
        out[:, j, 3:6] = S["v"][:, r.point - 1]
        out[:, j, 6:9] = Rr["thrust_vector"]
        out[:, j, 9] = Rr["yaw"]
        out[:, j, 10:13] = Rr["omega"]
        out[:, j, 13:16] = Rr["alpha"]
    return out


def initial_state(dyn, planning: CableSystem, S: dict, ie) -> tuple:
    """(x0 packed in ``dyn.layout``, a note on where the start came from).

    Parameters
    ----------
    dyn : :class:`~cableplan.sim.dynamics.Dynamics` of the true system.
    planning : the planning CableSystem.
    S : the sampled reference (``sample_grid``); its first instant is the planned start.
    ie : :class:`~cableplan.sim.options.InitialError` added to the start.
    """
    true, L = dyn.system, dyn.layout
    names = [r.name for r in true.robots]
    P0 = S["p"][0].copy()
    V0 = S["v"][0].copy()
    R0 = np.stack([S["robots"][nm]["R"][0] for nm in names])
    W0 = np.stack([S["robots"][nm]["omega"][0] for nm in names])
    f0 = np.array([S["robots"][nm]["thrust"][0] for nm in names])
    M0 = np.stack([S["robots"][nm]["torque"][0] for nm in names])
    note = "plan"
    if not same_cable(planning, true):
        at_rest = (np.abs(S["v"][0]).max() < 1e-9 and np.abs(S["acc"][0]).max() < 1e-9)
        if at_rest:
            from ..equilibrium import equilibrium_from_robots
            from ..errors import EquilibriumError
            try:
                P0 = equilibrium_from_robots(true, {nm: S["p"][0][true.robots[j].point - 1]
                                                    for j, nm in enumerate(names)},
                                             tension_min=None)
            except EquilibriumError as exc:
                raise ProblemError("cable", f"a true cable with a rest shape under the robots' "
                                   f"start positions ({exc})") from None
            V0 = np.zeros_like(P0)
            net = true.point_forces(P0, V0)
            for j, r in enumerate(true.robots):
                fv = -net[r.point - 1]
                R0[j] = _rot_from_thrust(fv, S["robots"][r.name]["yaw"][0])
                f0[j] = np.linalg.norm(fv)
            W0[:] = 0.0
            M0[:] = 0.0
            note = "true cable at rest under the planned robot start positions"
        else:
            note = "plan state (the plan does not start at rest)"
    P0 = P0 + np.asarray(ie.shift, float)
    V0 = V0 + np.asarray(ie.velocity, float)
    for j, r in enumerate(true.robots):
        P0[r.point - 1] += ie.per_robot("robot_offset", r.name)
        R0[j] = R0[j] @ _expm(ie.per_robot("attitude", r.name))
        W0[j] = W0[j] + np.asarray(ie.body_rate, float)
    motor0 = np.column_stack([f0, M0]) if L.motor_lag else None
    return L.pack(P0, V0, R0, W0, motor0), note
