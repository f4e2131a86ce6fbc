"""Divergence detection: the first logged state of a chunk at which a run must stop.

A run diverges on a non-finite state, a robot below the floor, a robot more than
``limits.max_error`` from its planned position, a robot tilted beyond ``limits.max_tilt_deg``,
or a segment collapsed below ``limits.collapse_ratio`` (torn beyond ``limits.stretch_ratio``) of
its rest length.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["first_divergence"]


def first_divergence(xs, L, system, floor, limits, robot_ref, seg_rest):
    """(index in xs, reason) of the first diverged state, or None.

    Parameters
    ----------
    xs : (m, L.size) plant states (the layout L of :class:`~cableplan.sim.dynamics.Dynamics`).
    system : the true CableSystem; floor : z of the ground, m; limits : :class:`Limits`.
    robot_ref : (m, nR, 3) planned robot positions, m; seg_rest : (n-1,) rest lengths, m.
    """
    st = L.unpack(xs)
    P = st["P"]
    checks = []
    finite = np.all(np.isfinite(xs), axis=1)
    if not finite.all():
        checks.append((int(np.argmin(finite)), "non-finite state (NaN or inf)"))
    with np.errstate(invalid="ignore"):
        for j, r in enumerate(system.robots):
            z = P[:, r.point - 1, 2]
            below = z < floor
            if below.any():
                i = int(np.argmax(below))
                checks.append((i, f"robot {r.name} crashed below the floor (z = {z[i]:.4f} m "
                                  f"< {floor:g} m)"))
            err = np.linalg.norm(P[:, r.point - 1] - robot_ref[:, j], axis=1)
            far = err > limits.max_error
            if far.any():
                i = int(np.argmax(far))
                checks.append((i, f"robot {r.name} ran away ({err[i]:.2f} m from its "
                                  "reference)"))
            cz = st["R"][:, j, 2, 2]
            flip = cz < math.cos(math.radians(limits.max_tilt_deg))
            if flip.any():
                i = int(np.argmax(flip))
                checks.append((i, f"robot {r.name} tilted beyond {limits.max_tilt_deg:g} deg"))
        d = np.linalg.norm(P[:, 1:] - P[:, :-1], axis=-1)  # (m, n-1)
        lengths, rest = d, seg_rest
        if system.anchor is not None:
            d0 = np.linalg.norm(P[:, 0] - np.asarray(system.anchor.position), axis=-1)
            lengths = np.column_stack([d0, d])
            rest = np.concatenate([[system.anchor.rest_length], seg_rest])
        first = 0 if system.anchor is not None else 1
        col = lengths < limits.collapse_ratio * rest
        if col.any():
            i = int(np.argmax(col.any(axis=1)))
            s = int(np.argmax(col[i])) + first
            checks.append((i, f"tension collapse: segment {s} compressed to "
                              f"{lengths[i, s - first]:.3f} m (rest {rest[s - first]:.3f} m)"))
        tear = lengths > limits.stretch_ratio * rest
        if tear.any():
            i = int(np.argmax(tear.any(axis=1)))
            s = int(np.argmax(tear[i])) + first
            checks.append((i, f"cable torn: segment {s} stretched to "
                              f"{lengths[i, s - first]:.3f} m (rest {rest[s - first]:.3f} m)"))
    if not checks:
        return None
    return min(checks, key=lambda c: c[0])
