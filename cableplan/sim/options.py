"""Options of a simulated run: disturbances (wind, measurement noise, initial error) and the
limits past which a run counts as diverged, with their coercion from plain values.

Each option is a frozen dataclass with SI units; :func:`coerce` turns ``None`` (the default), a
dict of the fields or a shorthand (a (3,) wind force, a noise number) into one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ..model import CableSystem

__all__ = ["Wind", "Noise", "InitialError", "Limits", "Feedback", "FEEDBACK_MODES", "coerce"]


@dataclass(frozen=True)
class Wind:
    """Wind as an external force on every cable point (robot points included).

    mean : (3,) N, constant part, per point.
    gust_std : N, standard deviation per axis of the gust, an Ornstein-Uhlenbeck process
        (first-order filtered white noise, stationary from t = 0, seeded), common to all points.
    gust_tau : s, correlation time of the gust.
    robot_factor : multiplier of the force at points held by a robot (a robot catches more air).
    """

    mean: tuple = (0.0, 0.0, 0.0)
    gust_std: float = 0.0
    gust_tau: float = 1.0
    robot_factor: float = 1.0

    def __post_init__(self):
        m = np.broadcast_to(np.asarray(self.mean, float), (3,))
        object.__setattr__(self, "mean", tuple(float(v) for v in m))
        if not (self.gust_std >= 0 and self.gust_tau > 0 and self.robot_factor >= 0):
            raise ValueError("wind: gust_std >= 0, gust_tau > 0, robot_factor >= 0 expected")

    def forces(self, steps: int, dt: float, system: CableSystem, rng) -> np.ndarray:
        """(steps, n, 3) force on every point, held over each step."""
        n = system.n
        if self.gust_std == 0 and not any(self.mean):
            return np.zeros((steps, n, 3))
        g = np.zeros((steps, 3))
        if self.gust_std > 0:
            a = math.exp(-dt / self.gust_tau)
            b = self.gust_std * math.sqrt(1.0 - a * a)
            xi = rng.standard_normal((steps, 3))
            g[0] = self.gust_std * xi[0]
            for k in range(1, steps):  # exact discretization of the OU process
                g[k] = a * g[k - 1] + b * xi[k]
        f = np.asarray(self.mean)[None, :] + g
        scale = np.ones(n)
        for r in system.robots:
            scale[r.point - 1] = self.robot_factor
        return f[:, None, :] * scale[None, :, None]


@dataclass(frozen=True)
class Noise:
    """White Gaussian measurement noise (standard deviations, per axis, seeded).

    position (m), velocity (m/s), attitude (rad, rotation vector), body_rate (rad/s): what each
    robot's controller measures.  output (m): the measured flat output points used by the
    output feedback.
    """

    position: float = 0.0
    velocity: float = 0.0
    attitude: float = 0.0
    body_rate: float = 0.0
    output: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            if not getattr(self, f.name) >= 0:
                raise ValueError(f"noise.{f.name} must be >= 0")


@dataclass(frozen=True)
class InitialError:
    """Error of the initial state with respect to the reference (or true rest) start.

    shift : (3,) m, rigid translation of the whole system (cable and robots).
    robot_offset : (3,) m or {robot name: (3,)}, the robots alone (stretches the cable).
    velocity : (3,) m/s added to every point.
    attitude : (3,) rad rotation vector or {robot name: (3,)}; R = R0 exp(hat(a)).
    body_rate : (3,) rad/s added to every robot.
    """

    shift: tuple = (0.0, 0.0, 0.0)
    robot_offset: object = (0.0, 0.0, 0.0)
    velocity: tuple = (0.0, 0.0, 0.0)
    attitude: object = (0.0, 0.0, 0.0)
    body_rate: tuple = (0.0, 0.0, 0.0)

    def per_robot(self, key, name):
        v = getattr(self, key)
        if isinstance(v, dict):
            v = v.get(name, (0.0, 0.0, 0.0))
        return np.broadcast_to(np.asarray(v, float), (3,))

    def to_dict(self):
        def conv(v):
            if isinstance(v, dict):
                return {k: np.asarray(x, float).tolist() for k, x in v.items()}
            return np.asarray(v, float).tolist()
        return {f.name: conv(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class Limits:
    """When a run counts as diverged (stopped and reported).

    floor : z of the ground in m; None: the plan's ``constraints.floor``, else 0.
    collapse_ratio : a segment shorter than this fraction of its rest length (cable collapsed).
    stretch_ratio : a segment longer than this multiple of its rest length (cable torn).
    max_error : m, a robot this far from its reference has run away.
    max_tilt_deg : a robot tilted more than this (upside down).
    """

    floor: float | None = None
    collapse_ratio: float = 0.5
    stretch_ratio: float = 3.0
    max_error: float = 5.0
    max_tilt_deg: float = 90.0


FEEDBACK_MODES = ("integral", "integral-literal", "integral-outputs")


@dataclass(frozen=True)
class Feedback:
    """Cable-output feedback (see :mod:`cableplan.sim.feedback`).

    mode : ``'integral'`` (the well-posed one, default: the integral acts only in the output
        directions the chain realizes with bounded robot motion, rate-limited, bounded, and
        every corrected reference guarded), ``'integral-literal'`` (the paper's equation: the
        integral of each output's error added to the next point of the propagation) or
        ``'integral-outputs'`` (each output's reference corrected by its own integral,
        unguarded: this package's earlier behaviour, for comparison).
    ki : K_I, 1/s, a number or a (3,) diagonal (paper: 0.2).
    rate : Hz, update rate of the corrected references (paper: 100).
    rate_limit : m/s, largest rate of change of any output's correction (``integral``).
    max_correction : m, largest correction of any output (``integral``).
    amplification : robot motion per unit of output motion above which a direction of the
        outputs is not integrated (``integral``; the chain's spacing direction needs ~100).
    shrink : factor applied per update to a correction the guard rejects (``integral``).
    robot_rate_limit : m/s, largest speed of a robot reference relative to the plan that the
        guard lets a correction cause (``integral``).
    tension_min, separation_min : N, m; the guard's limits (None: the plan's constraints, else
        1 mN and 0.1 m); thrust and tilt limits are the planning robots'.
    start : ``'hover'`` (before t = 0 the robots hover at the plan's start for ``settle`` s
        with the feedback on, simulated like the rest of the run and left out of the
        result: a flight starts after take-off and a hover) or ``'zero'`` (the feedback is
        switched on at t = 0, as in the paper's experiment).  None: ``'hover'`` for
        ``integral``, ``'zero'`` for the others.
    settle : s of that hover (None: 5 / K_I, at most 60 s; rounded to whole periods).
    """

    mode: str = "integral"
    ki: object = 0.2
    rate: float = 100.0
    rate_limit: float = 0.1
    max_correction: float = 0.5
    amplification: float = 4.0
    shrink: float = 0.9
    robot_rate_limit: float = 0.25
    tension_min: float | None = None
    separation_min: float | None = None
    start: str | None = None
    settle: float | None = None

    def __post_init__(self):
        if self.mode not in FEEDBACK_MODES:
            raise ValueError(f"feedback mode must be one of {FEEDBACK_MODES}, got {self.mode!r}")
        ki = np.broadcast_to(np.asarray(self.ki, float), (3,))
        if np.any(ki < 0) or not np.all(np.isfinite(ki)):
            raise ValueError("ki must be >= 0")
        object.__setattr__(self, "ki", tuple(float(v) for v in ki))
        for k in ("rate", "rate_limit", "max_correction", "amplification", "robot_rate_limit"):
            if not float(getattr(self, k)) > 0:
                raise ValueError(f"feedback {k} must be > 0")
        if not 0 <= self.shrink < 1:
            raise ValueError("feedback shrink must be in [0, 1)")
        if self.start is None:
            object.__setattr__(self, "start", "hover" if self.mode == "integral" else "zero")
        if self.start not in ("hover", "zero"):
            raise ValueError(f"feedback start must be 'hover' or 'zero', got {self.start!r}")
        if self.settle is not None and not float(self.settle) >= 0:
            raise ValueError("feedback settle must be >= 0 s")

    @property
    def settle_s(self) -> float:
        """s of simulated hover before t = 0 (0 with ``start='zero'``), whole periods."""
        if self.start != "hover":
            return 0.0
        ki = max(self.ki)
        s = min(60.0, 5.0 / ki) if self.settle is None and ki > 0 else float(self.settle or 0)
        return round(s * self.rate) / self.rate

    def to_dict(self) -> dict:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in fields(self)}


def coerce(cls, v, name):
    """``v`` as an instance of ``cls`` (Wind, Noise, InitialError or Limits).

    None gives the defaults; a dict gives its fields (unknown keys are a TypeError naming them);
    a (3,) sequence is a constant wind force; a number is a noise std on position and outputs.
    """
    if v is None:
        return cls()
    if isinstance(v, cls):
        return v
    if isinstance(v, dict):
        allowed = {f.name for f in fields(cls)}
        bad = sorted(set(v) - allowed)
        if bad:
            raise TypeError(f"{name}: unknown keys {bad}; allowed: {sorted(allowed)}")
        return cls(**v)
    if cls is Wind and np.ndim(v) == 1:
        return Wind(mean=tuple(v))
    if cls is Noise and np.ndim(v) == 0:
        return Noise(position=float(v), output=float(v))
    raise TypeError(f"{name}: expected a {cls.__name__}, a dict or None, got {v!r}")
