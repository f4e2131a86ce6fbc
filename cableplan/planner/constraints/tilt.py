"""Tilt of every robot (angle between its thrust axis and the vertical) below tilt_max."""
from __future__ import annotations

import numpy as np

from .base import Constraint

__all__ = ["TiltConstraint"]


class TiltConstraint(Constraint):
    family, unit = "tilt", "rad"
    margin = 0.002  # rad

    def rows(self, J, p=None):
        ex, lb, ub = [], [], []
        for r in self.problem.system.robots:
            ex.append(J["robots"][r.name]["zb"].c[0][2])
            lb.append(float(np.cos(max(r.tilt_max - self.margin, 0.0))))
            ub.append(1.0 + 1e-9)
        return ex, lb, ub

    def worst(self, S):
        best = (0.0, self.family)
        for r in self.problem.system.robots:
            tilt = S["robots"][r.name]["tilt"]
            v = max(0.0, float(tilt.max() - r.tilt_max))
            if v > best[0]:
                best = (v, f"tilt_max of {r.name} ({np.degrees(r.tilt_max):g} deg; needs "
                           f"{np.degrees(tilt.max()):.3g} deg)")
        return best

    def violation(self, S):
        return self.worst(S)[0]
