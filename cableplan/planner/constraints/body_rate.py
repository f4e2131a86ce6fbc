"""Body angular rate of every robot with a body_rate_max: |omega| <= body_rate_max."""
from __future__ import annotations

import casadi as ca
import numpy as np

from .base import Constraint

__all__ = ["BodyRateConstraint", "SMOOTH"]

#: rad/s.  The row is sqrt(|omega|^2 + SMOOTH^2) <= sqrt(limit^2 + SMOOTH^2): the same set as
#: |omega| <= limit, in rad/s (smooth at rest, where |omega| is not).  The squared norm it
#: replaces was in rad^2/s^2: a 3 % excess of a 10 rad/s limit read as a violation of 6, and
#: the feasible SQP rejects every trial step whose rows are violated by more than 1 after one
#: correction, so its trust region shrank on every step that brought the rate near the
#: limit (measured on c1_sphere_low: 79 iterations with the squared norm, 23 with this row,
#: the same optimum; 33 with no body-rate limit at all)
SMOOTH = 1.0


class BodyRateConstraint(Constraint):
    family, unit = "body_rate", "rad/s"
    margin = 0.01  # fraction

    @property
    def robots(self):
        return [r for r in self.problem.system.robots if r.body_rate_max is not None]

    @property
    def active(self):
        return bool(self.robots)

    def structure(self):
        return tuple(r.point for r in self.robots)

    def bounds(self):
        return ([-np.inf] * len(self.robots),
                [float(np.hypot(r.body_rate_max * (1 - self.margin), SMOOTH))
                 for r in self.robots])

    def rows(self, J, p=None):
        ex = [ca.sqrt(ca.sumsqr(J["robots"][r.name]["omega"].c[0]) + SMOOTH ** 2)
              for r in self.robots]
        return (ex, *self.bounds())

    def worst(self, S):
        best = (0.0, self.family)
        for r in self.robots:
            w = np.linalg.norm(S["robots"][r.name]["omega"], axis=1).max()
            v = max(0.0, float(w - r.body_rate_max))
            if v > best[0]:
                best = (v, f"body_rate_max of {r.name} ({r.body_rate_max:g} rad/s; needs {w:.3g})")
        return best

    def violation(self, S):
        return self.worst(S)[0]
