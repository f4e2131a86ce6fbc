"""Collision-free front end: a geometric search over the robots' positions (OMPL).

When the straight motion's rest shapes run through an obstacle, the NLP would have to find the
way round from inside it (measured: c1 with a sphere at the lowest point's height, 229
iterations instead of 12).  The best trajectory optimizers start from a geometric path instead;
so does this one:

* the search space is the robots' positions: first the formation's (its centroid and its
  progress from the start formation to the goal's: 4 coordinates), then, if that finds
  nothing, every robot's (3 nR coordinates); bounded around the start, the goal and the
  obstacles;
* a state is valid when the statics give a stable rest shape that meets every limit, tightened
  by a margin (:class:`RestChecker`): each cable point and points along each segment clear every
  obstacle by the clearances, tensions stay above tension_min, hover thrust and tilt stay within
  the robots' limits, robots keep their separation and stay above the floor;
* motions are checked at a fine resolution (2.5 cm of robot motion), the end first, then
  the states between in order, each state's statics warm-started from the last
  (continuation along the motion) and the limits checked on stacks of states
  (:meth:`RestChecker.motion_valid`, OMPL's motion validator here);
* OMPL's RRT-Connect (bidirectional, fast in high dimension) finds a path, :func:`shortcut`
  drops the vertices a straight valid motion can skip; the corners are then rounded by a moving
  average and the rounded path is checked again (rounding less when it fails).  By default the
  path is *not* pulled taut: on the 48 generated obstacle problems solved within seconds,
  OMPL's simplifier and the elastic band (:func:`tighten`, ``taut=True``) tripled the front
  end's time (median 1.07 s against 0.35 s), and the plans the NLP made from the taut paths,
  which hug the obstacles' margins round sharp bends, had a median 2.2x the objective of the
  plans from the shortcut paths (42 of 48 lower by more than 5 %, 6 higher).  The taut path
  is the fallback (:meth:`.guide.Guide.detour`): c3_thin_cylinder's shortcut path swings
  wide round the pole, and only its taut path gives a plan.

The TRIES tries run in forked child processes, as many at once as this process has cores,
each with a fixed seed, so the result does not depend on what ran before in the same process
(OMPL's random generator can be seeded only once per process), on which try finishes
first, nor on the machine's load (each try's budget is a number of states checked, see
CHECK_S); without ``fork`` they run one after another in-process.  OMPL is an optional dependency
(``pip install ompl``); without it the front end reports itself unavailable.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import multiprocessing.connection
import os
import time

import numpy as np

from .rest_check import RestChecker

__all__ = ["available", "search", "shortcut", "smooth_path", "path_violation", "SearchResult"]

log = logging.getLogger("cableplan")

#: independent RRT-Connect searches; the shortest path wins (one search's detour can
#: loop round an anchor where another lifts the cable over the obstacle); the searches stop
#: early once one path is as short as any can be (measured on generated problems: half of
#: them, each try 1-3 s of statics checks)
TRIES = 3
#: the searches' budgets are work, not time: states checked, at CHECK_S seconds each (one
#: statics solve and its limits on the 2-core benchmark machine when each state was checked
#: alone; along a motion, with the limits checked on stacks of states, a state now takes
#: 0.2-0.5 ms: the budgets, in states, are unchanged), so a problem gets the
#: same path on a loaded machine as on an idle one (with time limits alone, OMPL's
#: simplifier, used before :func:`shortcut`, stopped at 1 s after 1,000-1,300 checks here,
#: earlier under load, and the path, hence the plan, depended on the load).  Time limits of
#: SAFETY x the budgets' nominal time remain as a backstop; a search stopped by one says so
#: (``stopped_by_time``).
CHECK_S = 1e-3
SAFETY = 4.0
#: a taut search's OMPL simplification budget (s of checks; measured, it converges within
#: 700-1,300 checks on the generated suite's obstacle problems)
TAUT_SIMPLIFY_S = 2.0
RESOLUTION = 0.025  # m of robot motion between the states checked along a motion (the
# smoothed path is checked again every centimetre)


def available() -> bool:
    """OMPL's Python bindings are importable."""
    import importlib
    try:
        importlib.import_module("ompl.geometric")
    except ImportError:
        return False
    return True


class SearchResult(dict):
    """``path`` (M, nR, 3) robot configurations from start to goal (or None), ``status``,
    ``time_s``, ``checks`` (states checked), ``planner``."""


def _bounds(problem, R0, R1, pad: float):
    pts = [np.asarray(R0).reshape(-1, 3), np.asarray(R1).reshape(-1, 3)]
    for ob in problem.obstacles:
        if ob.type == "sphere":
            c, r = np.asarray(ob.center), ob.radius
            pts.append(np.array([c - r, c + r]))
        elif ob.type == "cylinder":
            c, r = np.asarray(ob.center), ob.radius
            z = np.clip(ob.z, -10, 10)
            pts.append(np.array([[c[0] - r, c[1] - r, z[0]], [c[0] + r, c[1] + r, z[1]]]))
        else:
            pts.append(np.array([ob.lo, ob.hi]))
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0) - pad, allp.max(axis=0) + pad
    if problem.floor is not None:
        lo[2] = max(lo[2], problem.floor + problem.clearance_robot)
    return lo, hi


class _Space:
    """The search coordinates and the robot configuration they stand for.

    ``robots``: all 3 nR robot coordinates.  ``formation``: the robots' centroid (3) and a
    progress coordinate u in [0, D] (D the centroid's straight distance): the robots sit at
    the centroid plus the formation interpolated between the start's and the goal's, so the
    search is 4-dimensional whatever the number of robots, and its detours carry the
    formation around the obstacle (a cable kept in shape) instead of tilting it at random.
    """

    def __init__(self, kind, R0, R1):
        self.kind = kind
        self.R0, self.R1 = np.asarray(R0, float), np.asarray(R1, float)
        self.c0, self.c1 = self.R0.mean(axis=0), self.R1.mean(axis=0)
        self.F0, self.F1 = self.R0 - self.c0, self.R1 - self.c1
        self.D = max(float(np.linalg.norm(self.c1 - self.c0)), 0.1)
        self.dim = 4 if kind == "formation" else self.R0.size

    def robots(self, q) -> np.ndarray:
        q = np.asarray(q, float)
        if self.kind == "robots":
            return q.reshape(self.R0.shape)
        u = float(np.clip(q[3] / self.D, 0.0, 1.0))
        return q[:3][None] + (1.0 - u) * self.F0 + u * self.F1

    def ends(self):
        if self.kind == "robots":
            return self.R0.ravel(), self.R1.ravel()
        return np.append(self.c0, 0.0), np.append(self.c1, self.D)

    def bounds(self, lo, hi):
        if self.kind == "robots":
            n = self.R0.shape[0]
            return np.tile(lo, n), np.tile(hi, n)
        spread = np.abs(np.concatenate([self.F0, self.F1])).max(axis=0)
        return np.append(lo + spread, 0.0), np.append(hi - spread, self.D)


class _Search:
    """One search problem set up for OMPL: the space, the validity checker (with its memory
    of decided states and solved shapes), start and goal; :meth:`attempt` runs one try."""

    def __init__(self, problem, R0, R1, seed, scale, kind="formation", planner="RRTConnect",
                 taut=False):
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
        ou.setLogLevel(ou.LOG_NONE)
        try:
            ou.RNG.setSeed(int(seed))
        except Exception:  # already seeded in this process: still a valid (random) search
            pass
        self.space_def = space_def = _Space(kind, R0, R1)
        self.dim = dim = space_def.dim
        self.checker = checker = RestChecker(problem, scale)
        length = float(np.sum(problem.system.rest_lengths))
        lo, hi = _bounds(problem, R0, R1, pad=0.3 + 0.5 * length)
        lo, hi = space_def.bounds(lo, hi)
        hi = np.maximum(hi, lo + 1e-6)
        self.space = space = ob.RealVectorStateSpace(dim)
        b = ob.RealVectorBounds(dim)
        for i in range(dim):
            b.setLow(i, float(lo[i]))
            b.setHigh(i, float(hi[i]))
        space.setBounds(b)
        self.ssu = ssu = og.SimpleSetup(space)

        def valid(s):
            return bool(checker.valid(space_def.robots([s[i] for i in range(dim)])))

        ssu.setStateValidityChecker(valid)
        si = ssu.getSpaceInformation()
        si.setMotionValidator(_motion_validator(ob, si, checker, space_def, space))
        start, goal = space.allocState(), space.allocState()
        q0, q1 = space_def.ends()
        for i in range(dim):
            start[i] = float(q0[i])
            goal[i] = float(q1[i])
        ssu.setStartAndGoalStates(start, goal)
        si.setStateValidityCheckingResolution(RESOLUTION / max(space.getMaximumExtent(), 1e-9))
        if planner == "RRTConnect":
            ssu.setPlanner(og.RRTConnect(si))
        else:
            pdef = ssu.getProblemDefinition()
            pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
            ssu.setPlanner(getattr(og, planner)(si))
        self._keep = (start, goal, si, b)
        self.planner = f"RRTConnect ({kind} space, {dim}-D)"
        self.bound = _bound(R0, R1)
        self.tries = 0
        self.taut = taut
        self.stopped_by_time = False

    def budget(self, seconds: float):
        """An OMPL termination condition: ``seconds / CHECK_S`` more states checked (at least
        200), or SAFETY x ``seconds`` of wall time, whichever comes first."""
        from ompl import base as ob
        chk = self.checker
        stop_at = chk.calls + max(int(round(seconds / CHECK_S)), 200)
        t_end = time.perf_counter() + SAFETY * seconds

        def done() -> bool:
            if chk.calls >= stop_at:
                return True
            if time.perf_counter() >= t_end:
                self.stopped_by_time = True
                return True
            return False

        self._done = done  # kept alive while OMPL holds the condition
        return ob.PlannerTerminationCondition(done)

    def attempt(self, time_limit: float):
        """(length, path) of one RRT-Connect try (a budget of ``time_limit`` s of checks, see
        CHECK_S), its vertices shortcut (:func:`shortcut`), or None.  ``taut``: simplified by
        OMPL and pulled taut (:func:`tighten`) instead."""
        ssu = self.ssu
        if self.tries:
            ssu.clear()  # another tree from the same (seeded) random stream
        self.tries += 1
        solved = ssu.solve(self.budget(max(time_limit, 0.2)))
        if not (bool(solved) and ssu.haveExactSolutionPath()):
            return None
        if self.taut:
            ssu.simplifySolution(self.budget(TAUT_SIMPLIFY_S))
        p = ssu.getSolutionPath()
        dim = self.dim
        qs = [[p.getState(i)[j] for j in range(dim)] for i in range(p.getStateCount())]
        del p
        P = np.array([self.space_def.robots(q) for q in qs])
        path = tighten(self.checker, P) if self.taut else shortcut(self.checker, P)
        return float(np.abs(np.diff(path, axis=0)).max(axis=(1, 2)).sum()), path



def _motion_validator(ob, si, checker, space_def, space):
    """OMPL's motion validator over :meth:`RestChecker.motion_valid`: the states OMPL's
    discrete validator would check (``validSegmentCount`` steps, the end first), their
    statics solved by continuation from the motion's start and their limits checked in
    stacks.  The search coordinates map affinely to the robots' positions within the
    bounds, so the states are the robots' positions interpolated."""
    dim = space_def.dim

    class _Motion(ob.MotionValidator):
        def checkMotion(self, s1, s2, *last_valid):
            if last_valid:  # the overload reporting the last valid state: not used by
                raise NotImplementedError  # RRT-Connect, shortcut nor OMPL's simplifier
            A = space_def.robots([s1[i] for i in range(dim)])
            B = space_def.robots([s2[i] for i in range(dim)])
            return bool(checker.motion_valid(A, B, space.validSegmentCount(s1, s2)))

    return _Motion(si)


def _bound(R0, R1) -> float:
    """A path's length (the sum over its steps of the largest coordinate change of any robot)
    is at least the largest coordinate change from start to goal."""
    return float(np.abs(np.asarray(R1) - np.asarray(R0)).max())


def _at_bound(found, bound: float) -> bool:
    """A try's result (length, path) is as short as any path can be."""
    return found is not None and found[0] <= bound * (1.0 + 1e-9)


def _result(planner: str, bound: float, found: dict, time_s: float,
            checks: int) -> SearchResult:
    """The shortest of the tries' paths (ties: the earliest try)."""
    out = SearchResult(path=None, status="no path", checks=checks, time_s=time_s,
                       planner=planner, tries=len(found))
    paths = {k: v for k, v in sorted(found.items()) if v is not None}
    if paths:
        k = min(paths, key=lambda j: (paths[j][0], j))
        out.update(path=paths[k][1], status="found", length_m=paths[k][0],
                   lengths_m=[v[0] for v in paths.values()], shortest_possible_m=bound)
    return out


def _search_inprocess(problem, R0, R1, time_limit, seed, scale, kind="formation",
                      planner="RRTConnect", taut=False):
    """The TRIES tries one after another in this process (one random stream)."""
    t0 = time.perf_counter()
    sr = _Search(problem, R0, R1, int(seed) + 1, scale, kind, planner, taut)
    found = {}
    for k in range(TRIES):
        found[k] = sr.attempt(_try_s(time_limit))
        if _at_bound(found[k], sr.bound):
            break  # as short as any path can be: another try could only tie
    res = _result(sr.planner, sr.bound, found, time.perf_counter() - t0, sr.checker.calls)
    res["stopped_by_time"] = sr.stopped_by_time
    del sr
    return res


def _try_seed(seed: int, k: int) -> int:
    """The random seed of try k (try 0: the in-process search's stream)."""
    return int(seed) + 1 + 1000 * k


def _try_s(time_limit: float) -> float:
    """A try's RRT-Connect budget (s of checks): the same whatever the cores, so the tries'
    paths do not depend on the machine (in parallel on two cores, the tries take about
    ``time_limit`` in all, as before the budgets were work)."""
    return 0.5 * time_limit


def _child_try(conn, args, k, time_limit):
    """One try in a forked process; sends (length, path) or None, and the states checked."""
    try:
        problem, R0, R1, seed, scale, kind, taut = args
        sr = _Search(problem, R0, R1, _try_seed(seed, k), scale, kind, taut=taut)
        conn.send(("ok", sr.attempt(time_limit), sr.checker.calls, sr.planner,
                   sr.stopped_by_time))
    except Exception as exc:  # report, never hang the parent
        conn.send(("error", str(exc), 0, "RRTConnect", False))
    finally:
        conn.close()


def workers() -> int:
    """Processes the front end's tries run in at once (the cores this process may use)."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(TRIES, n))


def _search_parallel(ctx, problem, R0, R1, time_limit, seed, scale, kind, taut=False):
    """The TRIES tries in forked processes, ``workers()`` at a time, each with its own seed.

    The result is the one the tries would give one after another: the shortest path, ties
    to the earliest try; once a try reaches the bound and every earlier try has finished,
    the later ones are stopped (they could only tie).  Each try gets the same budget of
    states checked (:func:`_try_s`) whatever the number of cores."""
    t0 = time.perf_counter()
    nw = workers()
    per_try = _try_s(time_limit)
    args = (problem, R0, R1, seed, scale, kind, taut)
    bound = _bound(R0, R1)
    running, found, checked, timed_out = {}, {}, {}, {}
    nxt = 0

    def settled() -> bool:
        for k in range(TRIES):
            if k not in found:
                return False
            if _at_bound(found[k], bound):
                return True
        return True

    planner, error = None, None
    # a hung try is given up after the backstop time of every round of tries, and 30 s more
    polish = TAUT_SIMPLIFY_S if taut else 0.0
    wait_until = t0 + int(np.ceil(TRIES / nw)) * SAFETY * (per_try + polish) \
        + 30.0
    while True:
        while len(running) < nw and nxt < TRIES:
            a, b = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_child_try, daemon=True,
                               args=(b, args, nxt, per_try))
            proc.start()
            b.close()
            running[a] = (nxt, proc)
            nxt += 1
        if not running or settled():
            break
        ready = mp.connection.wait(list(running),
                                   timeout=max(wait_until - time.perf_counter(), 0.0))
        if not ready:
            break  # a try hung: the others' results stand
        for a in ready:
            k, proc = running.pop(a)
            try:
                status, value, n, planner, timed = a.recv()
            except EOFError:
                status, value, n, timed = "error", "the search process died", 0, False
            proc.join(5.0)
            checked[k], timed_out[k] = n, timed
            if status == "ok":
                found[k] = value
            else:
                found[k], error = None, value
    for a, (k, proc) in running.items():  # later tries, not needed (or hung)
        proc.kill()
        proc.join(5.0)
    # the tries the result depends on (up to the first that reached the bound, as one after
    # another): a later try that happened to finish first on a loaded machine is left out of
    # the lengths, tries and states checked reported, so they are the same on every run,
    # like the path
    decisive = next((k for k in range(TRIES) if k in found and _at_bound(found[k], bound)
                     and all(j in found for j in range(k))), TRIES - 1)
    found = {k: v for k, v in found.items() if k <= decisive}
    checks = sum(n for k, n in checked.items() if k <= decisive)
    by_time = any(t for k, t in timed_out.items() if k <= decisive)
    res = _result(planner or f"RRTConnect ({kind} space)", bound, found,
                  time.perf_counter() - t0, checks)
    if res["path"] is None and error is not None:
        res["status"] = f"error: {error}"
    res["stopped_by_time"] = by_time
    return res


def _motion_valid(checker, A, B, step=RESOLUTION) -> bool:
    n = max(1, int(np.ceil(np.abs(B - A).max() / step)))
    return checker.motion_valid(A, B, n)


def shortcut(checker, path: np.ndarray) -> np.ndarray:
    """The vertices of a valid path (M, nR, 3) that a straight valid motion cannot skip:
    from each kept vertex, the farthest later vertex it reaches directly (checked every
    RESOLUTION), greedily.  Deterministic; the path stays in its homotopy class."""
    keep, i = [0], 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and not _motion_valid(checker, path[i], path[j]):
            j -= 1
        keep.append(j)
        i = j
    return path[keep]


def tighten(checker, path: np.ndarray, vertices: int = 16, rounds: int = 12) -> np.ndarray:
    """Pull a valid path (M, nR, 3) taut, as an elastic band: resampled to ``vertices``
    vertices, each interior vertex moved toward its neighbours' midpoint by the largest of 1,
    1/2, 1/4, 1/8 of the way that keeps the vertex and both its motions valid, ``rounds``
    times.  The path stays in its homotopy class (it never jumps an obstacle) and comes out
    about as short as that class allows (measured: c1 round a sphere at the cable's height,
    RRT-Connect's centroid 0.34 m aside, where 0.13 m of lift was enough)."""
    P = resample(path, max(np.abs(path[-1] - path[0]).max(), 1e-3) / (vertices - 1))
    if len(P) < 3:
        return P
    for rnd in range(rounds):
        moved = False
        for i in range(1, len(P) - 1):
            target = 0.5 * (P[i - 1] + P[i + 1])
            d = target - P[i]
            if np.abs(d).max() < 2e-3:
                continue
            for a in (1.0, 0.5, 0.25, 0.125):
                c = P[i] + a * d
                if checker.valid(c) and _motion_valid(checker, P[i - 1], c) and \
                        _motion_valid(checker, c, P[i + 1]):
                    P[i], moved = c, True
                    break
        if not moved:
            break
    return P


def search(problem, R0, R1, time_limit: float = 5.0, seed: int = 0,
           scale: float = 1.0, kind: str = "formation", taut: bool = False) -> SearchResult:
    """A collision-free path of robot configurations from R0 to R1 ((nR, 3) each).

    ``kind``: the search space (see :class:`_Space`: ``formation`` 4-D, ``robots`` 3 nR-D).
    ``scale`` scales the margins of :class:`RestChecker`.  ``taut``: each try's path
    simplified by OMPL and pulled taut (:func:`tighten`), at about 3x the checks, instead of
    only shortcut (:func:`shortcut`).  Returns a :class:`SearchResult`;
    ``path`` is None when OMPL is missing or no path was found.  ``time_limit`` sets the
    budgets of work (see CHECK_S: a try's RRT-Connect half of it; a taut try's simplification
    TAUT_SIMPLIFY_S), not a wall-clock limit: the result does not depend on the load unless a
    backstop time limit stopped a try (``stopped_by_time``).
    """
    if not available():
        return SearchResult(path=None, status="unavailable (pip install ompl)", time_s=0.0,
                            checks=0, planner=None)
    R0, R1 = np.asarray(R0, float), np.asarray(R1, float)
    try:
        ctx = mp.get_context("fork")
    except ValueError:
        ctx = None
    if ctx is None or mp.current_process().daemon:  # (a pool's worker may not fork)
        return _search_inprocess(problem, R0, R1, time_limit, seed, scale, kind, taut=taut)
    return _search_parallel(ctx, problem, R0, R1, time_limit, seed, scale, kind, taut)


def resample(path: np.ndarray, step: float) -> np.ndarray:
    """The polyline through ``path`` (M, nR, 3) resampled every ``step`` m (max over robots)."""
    X = path.reshape(len(path), -1)
    seg = np.array([np.abs(path[i + 1] - path[i]).max() for i in range(len(path) - 1)])
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(np.ceil(cum[-1] / step)) + 1)
    u = np.linspace(0.0, cum[-1], n)
    return np.stack([np.interp(u, cum, X[:, j]) for j in range(X.shape[1])],
                    axis=1).reshape(n, *path.shape[1:])


def smooth_path(path: np.ndarray, width: float, step: float = 0.01) -> np.ndarray:
    """Round the corners of ``path`` (M, nR, 3): a moving average of ``width`` m (about) over
    the resampled polyline, the ends held (mirrored padding keeps them in place)."""
    P = resample(path, step)
    k = int(round(width / step))
    if k < 2 or len(P) < 3:
        return P
    X = P.reshape(len(P), -1)
    w = np.hanning(2 * k + 3)[1:-1]
    w /= w.sum()
    pad = np.concatenate([2 * X[:1] - X[k:0:-1], X, 2 * X[-1:] - X[-2:-k - 2:-1]])
    Y = np.stack([np.convolve(pad[:, j], w, mode="valid") for j in range(X.shape[1])], axis=1)
    Y[0], Y[-1] = X[0], X[-1]
    return Y.reshape(P.shape)


def path_violation(checker: RestChecker, path: np.ndarray, P0: np.ndarray):
    """(worst violation, where, shapes) of the rest shapes along ``path`` (M, nR, 3), each
    statics solve warm-started from the previous (P0 the first shape)."""
    try:
        shapes = checker.statics.along(path, guess=P0)
    except Exception:
        return np.inf, "the statics failed along the path", None
    v, where = checker.worst(shapes)
    return v, where, shapes
