"""Initial guesses for the output splines: straight, ruckig (jerk-limited) or toppra.

Each guess is a trajectory of the output points sampled on a fine grid, then fitted to the
splines with rest at both ends (:meth:`BSplineBasis.rest_fit`).  Ruckig's profiles are only C2,
so they are never pushed through the flatness map directly - only fitted.
"""
from __future__ import annotations

import numpy as np

__all__ = ["output_limits", "straight_guess", "ruckig_guess", "toppra_guess"]


def output_limits(problem) -> tuple[float, float, float]:
    """Conservative (v_max, a_max, j_max) for the output points from the robots' limits."""
    s = problem.system
    g = s.gravity
    a_tilt = min(g * np.tan(r.tilt_max) for r in s.robots)
    share = s.total_mass / len(s.robots)
    a_thrust = min(r.thrust_max / share - g for r in s.robots)
    a_max = max(0.05, 0.4 * min(a_tilt, max(a_thrust, 0.1 * g)))
    return 1.5, a_max, 4.0 * a_max


def straight_guess(t, T, start: dict, goal: dict) -> dict:
    """Straight lines with a smooth (degree-7 rest-to-rest) timing law."""
    u = np.clip(np.asarray(t) / T, 0, 1)
    s = 35 * u ** 4 - 84 * u ** 5 + 70 * u ** 6 - 20 * u ** 7
    return {q: start[q][None] + s[:, None] * (goal[q] - start[q])[None] for q in start}


def _ruckig_profile(p0, p1, limits, min_duration=None):
    from ruckig import InputParameter, Result, Ruckig, Trajectory
    inp = InputParameter(3)
    inp.current_position = list(map(float, p0))
    inp.target_position = list(map(float, p1))
    inp.current_velocity = inp.current_acceleration = [0.0] * 3
    inp.target_velocity = inp.target_acceleration = [0.0] * 3
    v, a, j = limits
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v] * 3, [a] * 3, [j] * 3
    if min_duration is not None:
        inp.minimum_duration = float(min_duration)
    traj = Trajectory(3)
    res = Ruckig(3).calculate(inp, traj)
    if res not in (Result.Working, Result.Finished):
        raise RuntimeError(f"ruckig failed: {res}")
    return traj


def ruckig_guess(problem, start: dict, goal: dict, T: float | None):
    """Jerk-limited rest-to-rest of every output point (synchronized to the slowest).

    Returns (duration, sampler) with ``sampler(t) -> {point: (N, 3)}``.
    """
    limits = output_limits(problem)
    if T is None:
        T = max(_ruckig_profile(start[q], goal[q], limits).duration for q in start)
        T = max(T * 1.3, 1e-2)
    trajs = {q: _ruckig_profile(start[q], goal[q], limits, T) for q in start}

    def sampler(t):
        out = {}
        for q, tr in trajs.items():
            tt = np.clip(t * tr.duration / T, 0, tr.duration)
            out[q] = np.array([tr.at_time(float(x))[0] for x in tt])
        return out

    return T, sampler


def toppra_guess(problem, start: dict, goal: dict, T: float | None, waypoints=()):
    """Time-parameterize the path start -> waypoints -> goal with toppra under (v, a) limits.

    Returns (duration, sampler); with a fixed T the toppra timing is stretched to T.
    """
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint
    ta.setup_logging("WARNING")
    outs = sorted(start)
    pts = [np.concatenate([start[q] for q in outs])]
    for w in sorted(waypoints, key=lambda w: w["t"]):
        # other outputs keep their offset from the waypoint's point
        base = pts[-1].reshape(-1, 3)
        i = outs.index(w["point"])
        shift = w["position"] - base[i]
        pts.append((base + shift).ravel())
    pts.append(np.concatenate([goal[q] for q in outs]))
    way = np.array(pts)
    seg = np.linalg.norm(np.diff(way, axis=0), axis=1)
    if np.all(seg < 1e-9):
        T = T or 1.0
        return T, lambda t: {q: np.repeat(start[q][None], len(np.atleast_1d(t)), 0) for q in outs}
    ss = np.concatenate([[0], np.cumsum(np.maximum(seg, 1e-6))])
    ss = ss / ss[-1]
    path = ta.SplineInterpolator(ss, way, bc_type="clamped")
    v, a, _ = output_limits(problem)
    dof = way.shape[1]
    pc_vel = constraint.JointVelocityConstraint(np.tile([-v, v], (dof, 1)))
    pc_acc = constraint.JointAccelerationConstraint(
        np.tile([-a, a], (dof, 1)), discretization_scheme=constraint.DiscretizationType.Interpolation)
    inst = algo.TOPPRA([pc_vel, pc_acc], path, parametrizer="ParametrizeConstAccel")
    jnt = inst.compute_trajectory(0, 0)
    if jnt is None:
        raise RuntimeError("toppra found no parameterization")
    Tt = float(jnt.duration)
    if T is None:
        T = Tt * 1.3

    def sampler(t):
        q = jnt(np.clip(np.asarray(t) * Tt / T, 0, Tt))
        return {p: q[:, 3 * k:3 * k + 3] for k, p in enumerate(outs)}

    return T, sampler
