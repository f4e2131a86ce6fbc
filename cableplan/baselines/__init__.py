"""Baselines that cableplan is measured against, and the tools to reproduce the paper.

* :mod:`~cableplan.baselines.outputs`: analytic flat-output curves (circle, quintic) with exact
  derivatives of any order, as a reference the simulator takes (:class:`OutputReference`).
* :mod:`~cableplan.baselines.numdiff`: the paper's way of computing the robots' references,
  the chain of eqs. (1)-(2) with *low-pass filtered numerical differentiation* of every
  quantity the chain produces (:class:`NumDiffReference`); the one place where finite
  differences are right, because they are the baseline being measured.
* :mod:`~cableplan.baselines.replay`: robots' trajectories replayed on another (e.g. finer)
  cable whose held points are prescribed positions (:func:`replay`, :func:`refine_cable`).
* :mod:`~cableplan.baselines.multiple_shooting`: direct multiple shooting on the full
  translational dynamics of every point (CasADi + IPOPT, RK4, thrust vectors as controls).
* :mod:`~cableplan.baselines.minsnap`: a minimum-snap polynomial of the flat outputs without
  constraints (what a generic trajectory tool gives) pushed through the exact map.
"""
from .minsnap import MinSnapReference, min_snap_coefficients, min_snap_path
from .multiple_shooting import MultipleShooting, ShootingReference, ShootingResult
from .numdiff import FilteredDifferentiator, NumDiffReference
from .outputs import OutputReference, StartAtRest, circle_path, quintic_path
from .replay import ReplayResult, refine_cable, replay

__all__ = ["OutputReference", "StartAtRest", "circle_path", "quintic_path",
           "FilteredDifferentiator", "NumDiffReference", "replay", "refine_cable",
           "ReplayResult", "MultipleShooting", "ShootingResult", "ShootingReference",
           "MinSnapReference", "min_snap_coefficients", "min_snap_path"]
