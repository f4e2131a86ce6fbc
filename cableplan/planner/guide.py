"""Preparation of a cold solve: the motions to start from and the B-spline size they need.

A :class:`Guide` looks at the problem before the NLP exists:

1. the start and goal rest shapes and the straight robot motion between them;
2. whether the straight motion's rest shapes run into an obstacle (beyond its clearance): then
   the collision-free front end (:mod:`.frontend`) searches a detour first;
3. which segment count the B-splines need so that the quasi-static guess is a good plan: the
   smallest of a few candidates whose guess passes the dense check (every limit on a fine grid,
   the real dynamics), else the one with the smallest violation.  A rigid translation needs
   no more than the default (the straight guess is exact); an anchored order-12 chain changing
   shape needed 24 instead of 16 (measured: with 16 the fitted outputs were 0.6 mm off the
   rest shapes and the robots 0.28 m off, tilt 128 deg; with 24, 0.4 um and feasible).
"""
from __future__ import annotations

import time

import numpy as np

from ..bspline import BSplineBasis
from ..plan import Plan, dense_check
from . import frontend
from .quasistatic import Motion, rest_shape
from .rest_check import RestChecker
from .tracking import track_robots

__all__ = ["Guide", "violation_score"]

#: relative scales to compare violations across families (as the dense check does)
_SCALES = {"thrust": 0.01, "tilt": 0.01, "body_rate": 0.1, "collision": 0.005,
           "separation": 0.005, "floor": 0.005}
FAMILIES = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")
#: the smoothed robot-tracking fit (Guide.smoothed): the tracking least squares with the
#: outputs' snap added, at these weights in turn (each warm-started from the last; a weight
#: w makes the first fit's snap count as a robots' RMS error of sqrt(w) mm), keeping the last
#: fit whose dense check is clean.  A front end's path has corners that the exact tracking
#: follows; the feasible SQP then walks the outputs smooth in steps that the flatness map's
#: curvature keeps to a few mm.  Measured on generated s92 (n 12, four robots, a box): the
#: guess's snap 16x lower at 1e4 (robots 9.9 mm off the path), and the feasible SQP from it
#: converged in 166 iterations to the optimum it reached in 457 from the plain fit
SMOOTH_WEIGHTS = (1e2, 1e3, 1e4)
SMOOTH_ITER = 40
#: ... and only when that fit's snap is at most SMOOTH_MIN_GAIN of the plain fit's: where the
#: snap is the path's own (generated s55: x0.74 at weight 1e3, the next weight broke a
#: limit), the plain fit stays (s55's feasible SQP took 3 iterations from it, 128 from the
#: smoothed one)
SMOOTH_MIN_GAIN = 0.1


def violation_score(check: dict, tension_min: float) -> float:
    """One number for a dense check: the largest violation relative to its family's scale
    (inf when a quantity is not finite)."""
    if not check.get("finite", True):
        return np.inf
    sc = dict(_SCALES, tension=max(tension_min, 1e-3))
    return max(float(check[f]) / sc[f] for f in FAMILIES)


def _tracking_instants(basis) -> np.ndarray:
    """The normalized instants where the robot-tracking fit (plain and smoothed) compares the
    robots with their path."""
    return np.linspace(0.0, 1.0, basis.size + 24)


def _segment_candidates(problem, order: int, base: int) -> list[int]:
    out = [base]
    for s in (order + 8, order + 12, order + 20, 2 * order + 24):
        if s > out[-1] and s <= 200:
            out.append(s)
    return out


class Guide:
    """The motions a cold solve starts from, for one problem's start and goal.

    Parameters
    ----------
    problem : the Problem (no ``task.path``).
    start, goal : rest output positions {point: (3,)}.
    progress : print what it does on stderr.
    """

    def __init__(self, problem, start: dict, goal: dict, progress: bool = False):
        self.problem = problem
        self.fm = problem.flatmap
        self.start, self.goal = start, goal
        self.P0 = rest_shape(self.fm, start)
        self.P1 = rest_shape(self.fm, goal)
        self.rpts = [r.point - 1 for r in problem.system.robots]
        self.R0, self.R1 = self.P0[self.rpts], self.P1[self.rpts]
        self.progress = progress
        self.log = []  # what was done: (step, seconds, note)
        self._motions = {}
        self._guesses = {}
        t = time.perf_counter()
        self.straight = Motion(problem, self.P0, self.P1)
        own = RestChecker(problem, scale=0.0)
        S = self.straight.at(np.linspace(0, 1, 101))
        viol = own.violations(S)
        self.straight_violation = own.worst(S)
        # the detour first: an obstacle entered deeply, or another limit broken at rest on
        # the way (a chain swinging round its anchor through the floor, a segment gone
        # slack, a robot's hover thrust or tilt over its limit)
        others = any(v > 0 for fam, (v, _) in viol.items() if fam != "collision")
        self.blocked = others or (bool(problem.obstacles) and _deeply_blocked(problem, S))
        self.detour_useful = self.blocked or viol.get("collision", (0.0, None))[0] > 0
        self.log.append(("straight motion", time.perf_counter() - t,
                         f"blocked: {self.straight_violation[1]}" if self.blocked else
                         "clear"))

    def motion(self, kind: str = "straight", seed: int = 0, time_limit: float = 5.0):
        """The straight motion, or a detour from the front end (None when it finds none):
        ``detour`` the searches' shortest path shortcut, ``taut`` pulled taut (see
        :func:`.frontend.search`; another seed's detour is always taut)."""
        key = (kind, seed)
        if key in self._motions:
            return self._motions[key]
        if kind == "straight":
            m = self.straight
        else:
            m = self._detour(seed, time_limit, taut=kind == "taut" or seed != 0)
        self._motions[key] = m
        return m

    def _detour(self, seed, time_limit, taut):
        t = time.perf_counter()
        res = frontend.search(self.problem, self.R0, self.R1, time_limit=time_limit,
                              seed=seed, scale=1.0 + 0.5 * seed,
                              kind="formation" if seed == 0 else "robots", taut=taut)
        if res["path"] is None and seed == 0:
            res = frontend.search(self.problem, self.R0, self.R1, time_limit=time_limit,
                                  seed=seed, scale=1.0, kind="robots", taut=taut)
        note = f"{res['status']} by {res.get('planner')} ({res.get('checks', 0)} states checked)"
        if res.get("stopped_by_time"):
            note += "; a try stopped at its backstop time limit (the path may depend on the load)"
        path = res["path"]
        if path is not None:
            # round the corners, as much as the limits allow (the rounded path is checked)
            chk = RestChecker(self.problem, scale=0.5)
            for width in (0.3, 0.15, 0.07, 0.0):
                sm = frontend.smooth_path(path, width)
                v, _, _ = frontend.path_violation(chk, sm, self.P0)
                if v <= 0.0:
                    path = sm
                    note += f"; corners rounded over {width:g} m"
                    break
            else:
                path = frontend.resample(path, 0.01)
                note += "; corners kept"
        self.log.append((f"front end (seed {seed}{', taut' if taut else ''})",
                         time.perf_counter() - t, note))
        if self.progress:
            import sys
            print(f"  front end: {note}, {time.perf_counter() - t:.2f} s", file=sys.stderr,
                  flush=True)
        if path is None:
            return None
        return Motion(self.problem, self.P0, self.P1, via=path, taut=taut)

    def detour(self, degree: int, segments: int, order: int, duration: float, samples: int):
        """The detour a cold solve starts from: the shortcut path, or the taut one when the
        shortcut path's guess on the base B-spline breaks a limit (measured: c3_thin_cylinder's
        shortcut path, a wide swing round the pole, fitted with a 92 mm robot error and no
        plan; its taut path solves in 33 iterations).  None when the front end finds none."""
        m = self.motion("detour")
        if m is not None and self.guess(m, BSplineBasis(degree, segments), order, duration,
                                        samples)[1] <= 0.0:
            return m
        return self.motion("taut") or m

    def guess(self, motion: Motion, basis, order: int, duration: float, samples: int):
        """(control points, violation score, how) of the guess along ``motion`` in ``basis``:
        the rest-shape fit, or, when that violates a limit, the robot-tracking fit
        (:func:`.tracking.track_robots`) if it does better.  Remembered per basis."""
        key = (id(motion), basis.degree, basis.segments, float(duration))
        if key in self._guesses:
            return self._guesses[key]
        outs = self.fm.outputs
        C = motion.coeffs(basis, order, outs)
        score = self._score(basis, C, duration, samples)
        how = "rest-shape fit"
        if score > 0.0 and not motion.translation:
            tau = _tracking_instants(basis)
            Ct, info = track_robots(self.problem, basis, order, C,
                                    motion.robots(basis, order, tau), tau, duration)
            st = self._score(basis, Ct, duration, samples)
            if st < score:
                C, score = Ct, st
                how = (f"robot-tracking fit (robots' RMS error {1e3 * info['rms_m'][0]:.3g} -> "
                       f"{1e3 * info['rms_m'][1]:.3g} mm)")
        self._guesses[key] = (C, score, how)
        return C, score, how

    def smoothed(self, motion: Motion, basis, order: int, duration: float, samples: int,
                 accept=None):
        """:meth:`guess`, and when that is a robot-tracking fit whose dense check is clean,
        the smoothest of its smoothed fits (SMOOTH_WEIGHTS) whose dense check is clean too,
        if its snap is at most SMOOTH_MIN_GAIN of the plain fit's: (control points,
        violation score, how).  ``accept(C) -> bool`` (the planner's rows met, see
        ladder._rows_met): when it holds for the plain fit, a smoothed one must meet it too
        (measured on unseen seeds 184 and 186: smoothed fits with a clean dense check missed
        rows of the NLP by 1-2 mm, the feasible SQP could not start, and IPOPT diverged).
        Remembered per basis."""
        key = ("smoothed", id(motion), basis.degree, basis.segments, float(duration))
        if key in self._guesses:
            return self._guesses[key]
        C, score, how = self.guess(motion, basis, order, duration, samples)
        best = (C, score, how)
        if score <= 0.0 and how.startswith("robot-tracking"):
            t = time.perf_counter()
            tau = _tracking_instants(basis)
            robots = motion.robots(basis, order, tau)
            Cw, ref, gain = C, None, 1.0
            rows = accept is not None and accept(C)
            for w in SMOOTH_WEIGHTS:
                Cw, info = track_robots(self.problem, basis, order, Cw, robots, tau, duration,
                                        max_iter=SMOOTH_ITER, smooth=w, snap_ref=ref)
                ref = info["snap_ref"]  # the plain fit's snap, for every weight
                if self._score(basis, Cw, duration, samples) > 0.0 or (rows and not accept(Cw)):
                    break
                gain = info["snap"][1] / max(ref, 1e-300)
                best = (Cw, 0.0, f"{how}, smoothed (snap weight {w:g}: snap x{gain:.2g}, "
                                 f"robots' RMS error {1e3 * info['rms_m'][1]:.3g} mm)")
            if gain > SMOOTH_MIN_GAIN:
                best = (C, score, how)
            self.log.append(("smoothed tracking fit", time.perf_counter() - t, best[2]))
        self._guesses[key] = best
        return best

    def _score(self, basis, C, duration, samples):
        plan = Plan(self.problem, basis, C, duration, info={"samples": samples})
        return violation_score(dense_check(plan), self.problem.tension_min)

    def choose_segments(self, motion: Motion, order: int, degree: int, base: int,
                        duration: float, samples: int) -> tuple[int, float]:
        """(segments, guess score): the smallest candidate whose guess passes the dense check
        (else the one with the smallest violation)."""
        if motion.translation and motion.kind == "straight":
            return base, 0.0
        t = time.perf_counter()
        best = None
        budget = GUIDE_SHARE * float(self.problem.solver["time_limit"])
        for seg in _segment_candidates(self.problem, order, base):
            if best is not None and time.perf_counter() - t > budget:
                break
            C, score, how = self.guess(motion, BSplineBasis(degree, seg), order, duration,
                                       samples)
            if best is None or score < best[1]:
                best = (seg, score, how)
            if score <= 0.0:
                break
        self.log.append(("segments", time.perf_counter() - t,
                         f"{best[0]} ({best[2]}; guess violation score {best[1]:.3g})"))
        return best[0], best[1]


#: an obstacle blocks the straight motion when a rest shape enters it (its clearance zone
#: excluded) deeper than this fraction of its size (radius, or a box's smallest half-side):
#: then the detour is tried first.  Shallower, the NLP pushes the cable out in a few
#: iterations (the shipped c1: 17 % of the sphere's radius, 12 iterations from straight).
DEEP = 0.3
#: share of solver.time_limit the segment choice may spend on guesses
GUIDE_SHARE = 0.15


def _deeply_blocked(problem, shapes) -> bool:
    from .constraints.base import segment_samples
    from .constraints.obstacles import signed_distance
    pts = np.concatenate([shapes, segment_samples(shapes)], axis=1)
    for ob in problem.obstacles:
        size = ob.radius if ob.type in ("sphere", "cylinder") else \
            0.5 * float(np.min(np.subtract(ob.hi, ob.lo)))
        if -float(signed_distance(ob, pts).min()) > DEEP * size:
            return True
    return False
