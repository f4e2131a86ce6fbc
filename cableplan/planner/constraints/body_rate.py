"""Body angular rate of every robot with a body_rate_max: |omega| <= body_rate_max."""
from __future__ import annotations

import casadi as ca
import numpy as np

from .base import Constraint

__all__ = ["BodyRateConstraint"]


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
                [(r.body_rate_max * (1 - self.margin)) ** 2 for r in self.robots])

    def rows(self, J, p=None):
        ex = [ca.sumsqr(J["robots"][r.name]["omega"].c[0]) for r in self.robots]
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
