"""Pairwise distance between robots at least robot_separation_min."""
from __future__ import annotations

import itertools

import casadi as ca
import numpy as np

from .base import Constraint

__all__ = ["SeparationConstraint"]


class SeparationConstraint(Constraint):
    family, unit = "separation", "m"
    margin = 2e-3

    def _pairs(self):
        return list(itertools.combinations(self.problem.system.robots, 2))

    @property
    def active(self):
        return self.problem.robot_separation_min is not None and bool(self._pairs())

    def structure(self):
        return tuple((a.point, b.point) for a, b in self._pairs())

    def bounds(self):
        d = self.problem.robot_separation_min + self.margin
        k = len(self._pairs())
        return [d * d] * k, [np.inf] * k

    def rows(self, J, p=None):
        ex = [ca.sumsqr(J["P"][a.point].c[0] - J["P"][b.point].c[0]) for a, b in self._pairs()]
        return (ex, *self.bounds())

    def worst(self, S):
        best = (0.0, self.family)
        for a, b in self._pairs():
            dist = np.linalg.norm(S["p"][:, a.point - 1] - S["p"][:, b.point - 1], axis=1).min()
            v = max(0.0, float(self.problem.robot_separation_min - dist))
            if v > best[0]:
                best = (v, f"robot_separation_min ({a.name}-{b.name} at {dist:.3g} m)")
        return best

    def violation(self, S):
        return self.worst(S)[0]
