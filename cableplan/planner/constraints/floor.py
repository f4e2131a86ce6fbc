"""Robots and cable points stay above the floor."""
from __future__ import annotations

import numpy as np

from .base import Constraint

__all__ = ["FloorConstraint"]


class FloorConstraint(Constraint):
    family, unit = "floor", "m"
    margin = 1e-3

    @property
    def active(self):
        return self.problem.floor is not None

    def structure(self):
        return ()

    def bounds(self):
        n = self.problem.system.n
        return [self.problem.floor + self.margin] * n, [np.inf] * n

    def rows(self, J, p=None):
        n = self.problem.system.n
        return ([J["P"][q].c[0][2] for q in range(1, n + 1)], *self.bounds())

    def worst(self, S):
        zmin = S["p"][:, :, 2].min()
        v = max(0.0, float(self.problem.floor - zmin))
        q = int(np.argmin(S["p"][:, :, 2].min(axis=0))) + 1
        return v, f"floor (z = {self.problem.floor:g} m; point {q} reaches {zmin:.4g} m)"

    def violation(self, S):
        return self.worst(S)[0]
