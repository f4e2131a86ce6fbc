"""Every segment stays in tension: k (|d| - l) >= tension_min (a cable cannot push)."""
from __future__ import annotations

import numpy as np

from .base import Constraint

__all__ = ["TensionConstraint"]


class TensionConstraint(Constraint):
    family, unit = "tension", "N"
    margin = 0.02  # fraction of tension_min (plus 1e-5 N)

    def _segments(self):
        s = self.problem.system
        return ([0] if s.anchor is not None else []) + list(range(1, s.n))

    def structure(self):
        return tuple(self._segments())

    def bounds(self):
        k = len(self._segments())
        return [self.problem.tension_min * (1 + self.margin) + 1e-5] * k, [np.inf] * k

    def rows(self, J, p=None):
        return ([J["tension"][g].c[0] for g in self._segments()], *self.bounds())

    def worst(self, S):
        T = S["tension"]
        v = max(0.0, float(self.problem.tension_min - T.min()))
        seg = self._segments()[int(np.argmin(T.min(axis=0)))]
        return v, f"tension_min ({self.problem.tension_min:g} N; segment {seg} reaches {T.min():.4g} N)"

    def violation(self, S):
        return self.worst(S)[0]
