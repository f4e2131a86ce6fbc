"""Tilt of every robot (angle between its thrust axis and the vertical) below tilt_max."""
from __future__ import annotations

import numpy as np

from .base import Constraint

__all__ = ["TiltConstraint"]


class TiltConstraint(Constraint):
    family, unit = "tilt", "rad"
    margin = 0.002  # rad

    def structure(self):
        return tuple(r.point for r in self.problem.system.robots)

    def bounds(self):
        robots = self.problem.system.robots
        return ([float(np.cos(max(r.tilt_max - self.margin, 0.0))) for r in robots],
                [1.0 + 1e-9] * len(robots))

    def rows(self, J, p=None):
        ex = [J["robots"][r.name]["zb"].c[0][2] for r in self.problem.system.robots]
        return (ex, *self.bounds())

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
