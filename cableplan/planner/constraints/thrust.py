"""Collective thrust within [thrust_min, thrust_max] for every robot."""
from __future__ import annotations

from .base import Constraint

__all__ = ["ThrustConstraint"]


class ThrustConstraint(Constraint):
    family, unit = "thrust", "N"
    margin = 0.005  # fraction of the robot's range kept free between collocation instants

    def structure(self):
        return tuple(r.point for r in self.problem.system.robots)

    def bounds(self):
        lb, ub = [], []
        for r in self.problem.system.robots:
            m = self.margin * (r.thrust_max - r.thrust_min)
            lb.append(r.thrust_min + (m if r.thrust_min > 0 else 0.0))
            ub.append(r.thrust_max - m)
        return lb, ub

    def rows(self, J, p=None):
        ex = [J["robots"][r.name]["thrust"].c[0] for r in self.problem.system.robots]
        return (ex, *self.bounds())

    def worst(self, S):
        best = (0.0, self.family)
        for r in self.problem.system.robots:
            f = S["robots"][r.name]["thrust"]
            over = max(0.0, float(f.max() - r.thrust_max))
            under = max(0.0, float(r.thrust_min - f.min()))
            if over > best[0]:
                best = (over, f"thrust_max of {r.name} ({r.thrust_max:g} N; needs {f.max():.4g} N)")
            if under > best[0]:
                best = (under, f"thrust_min of {r.name} ({r.thrust_min:g} N; needs {f.min():.4g} N)")
        return best

    def violation(self, S):
        return self.worst(S)[0]
