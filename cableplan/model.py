"""The physical system: an elastic lumped-mass cable, its optional ground anchor and the robots.

Conventions (as in the paper, section *Model*): points are numbered 1..n; segment
``s`` joins point ``s`` and ``s + 1``; for an anchored cable (class a) the anchor is point 0 and
segment 0 joins it to point 1.  Internally arrays are 0-based: ``positions[i - 1]`` is point i,
``rest_lengths[s - 1]`` is segment s (``s >= 1``); the anchor's segment is stored apart.

The spring law is the paper's eq. (1): the force that segment ``s`` exerts on point ``s`` is

    F_s = -k_s [(p_s - p_{s+1}) - l_s (p_s - p_{s+1}) / |p_s - p_{s+1}|]

and ``-F_s`` acts on point ``s + 1``.  Its tension is ``k_s (|p_{s+1} - p_s| - l_s)`` (negative
when compressed: the paper's springs push).  Every point has viscous damping ``-c_i v_i``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Robot", "Anchor", "CableSystem"]


@dataclass(frozen=True)
class Robot:
    """One quadrotor holding a cable point at its centre of mass.

    Attributes (SI units): ``mass`` kg (robot alone), ``inertia`` kg m^2 (diagonal, shape (3,)),
    ``thrust_max``/``thrust_min`` N (collective), ``tilt_max`` rad, ``body_rate_max`` rad/s or None.
    """

    name: str
    point: int
    mass: float
    inertia: tuple = (1.66e-5, 1.66e-5, 2.93e-5)
    thrust_max: float = 0.6
    thrust_min: float = 0.0
    tilt_max: float = np.deg2rad(45.0)
    body_rate_max: float | None = None


@dataclass(frozen=True)
class Anchor:
    """Ground anchor (point 0) of a class (a) cable."""

    position: tuple
    rest_length: float
    stiffness: float


@dataclass(frozen=True)
class CableSystem:
    """n lumped masses joined by n-1 springs, robots on some points, optionally anchored.

    Attributes
    ----------
    masses : (n,) kg per point (the robot's mass is separate).
    rest_lengths, stiffness : (n-1,) m and N/m of segments 1..n-1.
    damping : (n,) viscous coefficient per point, N s/m.
    robots : robots, any order; at most one per point.
    anchor : :class:`Anchor` or None.
    gravity : m/s^2 (acts along -z).
    """

    masses: np.ndarray
    rest_lengths: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    robots: tuple = ()
    anchor: Anchor | None = None
    gravity: float = 9.81
    _by_point: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "masses", np.asarray(self.masses, float))
        object.__setattr__(self, "rest_lengths", np.asarray(self.rest_lengths, float))
        object.__setattr__(self, "stiffness", np.asarray(self.stiffness, float))
        object.__setattr__(self, "damping", np.asarray(self.damping, float))
        object.__setattr__(self, "robots", tuple(self.robots))
        object.__setattr__(self, "_by_point", {r.point: r for r in self.robots})

    # -- topology ---------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.masses)

    @property
    def robot_points(self) -> list[int]:
        return sorted(self._by_point)

    def robot_at(self, point: int) -> Robot | None:
        return self._by_point.get(point)

    @property
    def system_class(self) -> str | None:
        """'a' anchored, 'b' one free end, 'c' robots at both ends, None otherwise."""
        if self.anchor is not None:
            return "a"
        ends = (1 in self._by_point, self.n in self._by_point)
        if all(ends):
            return "c"
        if any(ends):
            return "b"
        return None

    def point_mass_total(self, point: int) -> float:
        """Mass accelerated at a point: the point plus the robot holding it (m-bar)."""
        r = self.robot_at(point)
        return self.masses[point - 1] + (r.mass if r else 0.0)

    @property
    def total_mass(self) -> float:
        return float(self.masses.sum() + sum(r.mass for r in self.robots))

    # -- forces -----------------------------------------------------------------------------
    def segment_forces(self, P: np.ndarray):
        """Spring forces for positions ``P`` of shape (..., n, 3).

        Returns ``(F, F0)``: ``F[..., s-1, :]`` is the force of segment s on point s (eq. 1),
        ``F0`` the anchor segment's force on the anchor (None when not anchored), so that
        ``-F0`` acts on point 1.
        """
        d = P[..., 1:, :] - P[..., :-1, :]
        L = np.linalg.norm(d, axis=-1, keepdims=True)
        F = self.stiffness[:, None] * (1.0 - self.rest_lengths[:, None] / L) * d
        F0 = None
        if self.anchor is not None:
            d0 = P[..., 0, :] - np.asarray(self.anchor.position, float)
            L0 = np.linalg.norm(d0, axis=-1, keepdims=True)
            F0 = self.anchor.stiffness * (1.0 - self.anchor.rest_length / L0) * d0
        return F, F0

    def tensions(self, P: np.ndarray) -> np.ndarray:
        """Segment tensions k(|d| - l), shape (..., n-1) or (..., n) with the anchor first."""
        d = np.linalg.norm(P[..., 1:, :] - P[..., :-1, :], axis=-1)
        T = self.stiffness * (d - self.rest_lengths)
        if self.anchor is not None:
            d0 = np.linalg.norm(P[..., 0, :] - np.asarray(self.anchor.position, float), axis=-1)
            T0 = self.anchor.stiffness * (d0 - self.anchor.rest_length)
            T = np.concatenate([T0[..., None], T], axis=-1)
        return T

    def point_forces(self, P: np.ndarray, V: np.ndarray, external=None) -> np.ndarray:
        """Net force on every point from springs, damping and gravity (no thrust), (..., n, 3).

        ``external`` (..., n, 3) is added (e.g. robot thrust vectors, wind).
        """
        F, F0 = self.segment_forces(P)
        net = np.zeros(np.broadcast_shapes(P.shape, V.shape))
        net[..., :-1, :] += F
        net[..., 1:, :] -= F
        if F0 is not None:
            net[..., 0, :] -= F0
        net -= self.damping[:, None] * V
        mbar = np.array([self.point_mass_total(i + 1) for i in range(self.n)])
        net[..., :, 2] -= mbar * self.gravity
        if external is not None:
            net += external
        return net

    def accelerations(self, P: np.ndarray, V: np.ndarray, external=None) -> np.ndarray:
        """Point accelerations of eqs. (2a) and (2d); robot thrust enters through ``external``."""
        mbar = np.array([self.point_mass_total(i + 1) for i in range(self.n)])
        return self.point_forces(P, V, external) / mbar[:, None]

    def with_cable(self, masses=None, rest_lengths=None, stiffness=None, damping=None,
                   anchor="keep") -> "CableSystem":
        """A copy with some cable parameters replaced (robots kept)."""
        return CableSystem(
            masses=self.masses if masses is None else masses,
            rest_lengths=self.rest_lengths if rest_lengths is None else rest_lengths,
            stiffness=self.stiffness if stiffness is None else stiffness,
            damping=self.damping if damping is None else damping,
            robots=self.robots,
            anchor=self.anchor if anchor == "keep" else anchor,
            gravity=self.gravity,
        )
