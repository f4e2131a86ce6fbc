"""The result of a simulated run (:class:`SimResult`) and its summary (summary.json)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model import CableSystem

__all__ = ["SimResult", "summarize"]


@dataclass
class SimResult:
    """A simulated run.  Arrays over the K+1 logged instants ``t`` (every control step).

    t (K+1,) s; P, V (K+1, n, 3) point positions/velocities; R (K+1, nR, 3, 3); W (K+1, nR, 3);
    thrust (K+1, nR) applied collective thrust, N; torque (K+1, nR, 3) applied, N m;
    thrust_cmd_unsat (K+1, nR) the controller's thrust before saturation;
    tension (K+1, S) true tensions (anchor segment first when anchored), N;
    outputs: output points; y_ref (K+1, n_out, 3) planned outputs;
    robot_ref (K+1, nR, 3) planned robot positions; robot_cmd (K+1, nR, 3) the references the
    robots were given (planned + output feedback correction); correction (K+1, n_out, 3)
    the output feedback's correction of the output references (m).  slack_s (S,) s each
    segment spent shorter than its rest length (slack: no force on the true side);
    guard_counts: {status: feedback periods} of the well-posed feedback's guard, or None.
    ``summary`` is the dict written to summary.json.
    """

    t: np.ndarray
    P: np.ndarray
    V: np.ndarray
    R: np.ndarray
    W: np.ndarray
    thrust: np.ndarray
    torque: np.ndarray
    thrust_cmd_unsat: np.ndarray
    tension: np.ndarray
    outputs: tuple
    y_ref: np.ndarray
    robot_ref: np.ndarray
    robot_cmd: np.ndarray
    correction: np.ndarray
    system: CableSystem
    planning_system: CableSystem
    robot_names: tuple
    duration: float
    diverged: bool
    reason: str | None
    t_diverged: float | None
    settings: dict
    wall_time_s: float
    timing: dict = field(default_factory=dict)
    slack_s: np.ndarray | None = None
    guard_counts: dict | None = None
    summary: dict = field(default_factory=dict)

    @property
    def output_error(self) -> np.ndarray:
        """(K+1, n_out, 3) measured minus planned output positions (true, noise-free)."""
        idx = [q - 1 for q in self.outputs]
        return self.P[:, idx] - self.y_ref

    @property
    def robot_error(self) -> np.ndarray:
        """(K+1, nR, 3) true minus planned robot positions."""
        idx = [r.point - 1 for r in self.system.robots]
        return self.P[:, idx] - self.robot_ref


def _rms(a, axis=None):
    a = np.asarray(a)
    if a.size == 0:
        return None
    return float(np.sqrt(np.mean(a ** 2, axis=axis)))


def _min_separation(Pr: np.ndarray):
    """Smallest distance between two robots over the run (None with one robot)."""
    nR = Pr.shape[1]
    if nR < 2:
        return None
    d = [np.linalg.norm(Pr[:, a] - Pr[:, b], axis=-1).min()
         for a in range(nR) for b in range(a + 1, nR)]
    return float(min(d))


def _slack(res: SimResult) -> dict:
    """{segment number: s slack} (segment 0 is the anchor's)."""
    if res.slack_s is None:
        return {}
    first = 0 if res.system.anchor is not None else 1
    return {str(first + i): float(v) for i, v in enumerate(res.slack_s)}


def _guard(res: SimResult):
    """The feedback guard's counts and the fraction of periods it changed the candidate."""
    g = res.guard_counts
    if not g:
        return None
    tot = sum(g.values())
    return {"periods": dict(g), "intervened_fraction":
            (tot - g.get("accepted", 0)) / tot if tot else 0.0}


def summarize(res: SimResult) -> dict:
    """The summary dict (summary.json) of a run."""
    e = np.linalg.norm(res.output_error, axis=-1)      # (K+1, n_out)
    er = np.linalg.norm(res.robot_error, axis=-1)      # (K+1, nR)
    idx = [r.point - 1 for r in res.system.robots]
    ec = np.linalg.norm(res.P[:, idx] - res.robot_cmd, axis=-1)
    move = res.t <= res.duration + 1e-12
    after = ~move
    tilt = np.degrees(np.arccos(np.clip(res.R[..., 2, 2], -1, 1)))
    sat = (np.abs(res.thrust_cmd_unsat - res.thrust) > 1e-12) if not res.settings[
        "motor_tau_s"] else (res.thrust_cmd_unsat > np.array(
            [r.thrust_max for r in res.system.robots])) | (res.thrust_cmd_unsat < np.array(
                [r.thrust_min for r in res.system.robots]))
    sim_t = float(res.t[-1]) if res.t.size else 0.0
    last = res.t >= res.t[-1] - 1.0
    fin = lambda v: None if v is None or not np.isfinite(v) else float(v)  # noqa: E731
    out = {
        "output_rms_m": fin(_rms(e)),
        "output_max_m": fin(float(np.max(e))) if e.size else None,
        "robot_rms_m": fin(_rms(er)),
        "robot_max_m": fin(float(np.max(er))) if er.size else None,
        "min_tension_N": fin(float(np.min(res.tension))),
        "max_tension_N": fin(float(np.max(res.tension))),
        "max_thrust_N": fin(float(np.max(res.thrust))),
        "min_thrust_N": fin(float(np.min(res.thrust))),
        "diverged": bool(res.diverged),
        "setpoints": res.settings.get("setpoints", "plan"),
        "reason": res.reason,
        "t_diverged_s": res.t_diverged,
        "output_rms_per_point_m": {str(q): fin(_rms(e[:, a])) for a, q in
                                   enumerate(res.outputs)},
        "output_rms_move_m": fin(_rms(e[move])),
        "output_rms_after_m": fin(_rms(e[after])) if after.any() else None,
        "output_error_final_m": fin(float(np.mean(e[last]))) if e.size else None,
        "robot_tracking_rms_m": fin(_rms(ec)),
        "max_tilt_deg": fin(float(np.max(tilt))),
        "thrust_saturated_fraction": float(np.mean(sat)),
        "min_robot_z_m": fin(float(np.min(res.P[:, idx, 2]))),
        "min_robot_separation_m": fin(_min_separation(res.P[:, idx])),
        "min_point_z_m": fin(float(np.min(res.P[..., 2]))),
        "slack_time_s": _slack(res),
        "slack_total_s": float(np.sum(res.slack_s)) if res.slack_s is not None else 0.0,
        "feedback_guard": _guard(res),
        "simulated_s": sim_t,
        "wall_time_s": res.wall_time_s,
        "real_time_factor": ((sim_t + res.settings.get("feedback_settle_s", 0.0))
                             / res.wall_time_s if res.wall_time_s > 0 else None),
        "timing_s": dict(res.timing),
        "settings": res.settings,
    }
    return out
