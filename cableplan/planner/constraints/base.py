"""Base class of a constraint family: CasADi rows for one instant, a numpy check on a dense grid."""
from __future__ import annotations

import numpy as np

__all__ = ["Constraint", "segment_samples", "SEGMENT_FRACTIONS"]

#: fractions along each segment where the cable is checked against obstacles
SEGMENT_FRACTIONS = (0.25, 0.5, 0.75)


class Constraint:
    """One family of path constraints.

    ``family`` is the key in summary.json's ``check``; ``unit`` its unit.  Subclasses implement
    :meth:`rows` (CasADi expressions of the jets of one instant, with numeric bounds) and
    :meth:`violation` (the largest violation on a dense numeric sample, 0 when met).
    """

    family = "base"
    unit = ""

    def __init__(self, problem):
        self.problem = problem

    @property
    def active(self) -> bool:
        return True

    def params(self) -> np.ndarray:
        """Numbers the rows' expressions use (not their bounds), passed to :meth:`rows` as
        ``p`` (symbolic in the planner, so generated code serves changed numbers)."""
        return np.zeros(0)

    def rows(self, J, p=None) -> tuple[list, list, list]:
        """(expressions, lower bounds, upper bounds) for one instant; ``J`` from FlatMap.jets,
        ``p`` as :meth:`params` (default: its numbers).  The bounds are :meth:`bounds`."""
        raise NotImplementedError

    def bounds(self) -> tuple[list, list]:
        """(lower, upper) bounds of :meth:`rows`, one per row, without building the rows
        (the planner caches the rows' Function per structure, see :mod:`..instant`)."""
        raise NotImplementedError

    def structure(self) -> tuple:
        """What the rows' expressions take from the problem besides the system's topology and
        :meth:`params` (the key of the cached rows, see :mod:`cableplan.planner.instant`):
        every family says it explicitly, ``()`` when nothing."""
        raise NotImplementedError

    def violation(self, S) -> float:
        """Largest violation on a dense sample ``S`` (FlatMap.evaluate layout)."""
        raise NotImplementedError

    def worst(self, S) -> tuple[float, str]:
        """(violation, description of where) - used to name the binding limit."""
        return self.violation(S), self.family


def segment_samples(P, fractions=SEGMENT_FRACTIONS):
    """Points along every segment: P (N, n, 3) -> (N, (n-1)*len(fractions), 3)."""
    a, b = P[:, :-1], P[:, 1:]
    return np.concatenate([(1 - f) * a + f * b for f in fractions], axis=1)
