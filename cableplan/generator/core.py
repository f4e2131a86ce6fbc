"""``generate_problem``: a seeded planning problem with a certificate of its feasibility.

What the certificate proves
---------------------------
That the problem *as written* (the returned dict: these rounded numbers, this duration) has a
motion meeting every limit: the witness, a B-spline of the planner's own basis (degree and
segments as :func:`cableplan.planner.resolve_segments` resolves them for this problem), at
rest at the problem's start and goal, whose flatness-map image passes ``Plan.check()`` (the
dense check of every constraint family, 10x the collocation grid) with zero violation, on the
problem and on a copy whose every limit is tightened by
:data:`~cableplan.generator.witness.REQUIRED_MARGINS`, again on 4000 instants, and on the
tightened copy at the planner's own collocation instants.  Each tightening exceeds the margin
the NLP adds to its rows (planner/constraints/*.py), so the witness's control points satisfy
every constraint row of the planner's NLP (default ``solver.samples``): the NLP is feasible,
and a planner that reports ``infeasible`` on it is wrong.

What it does not prove
----------------------
It says nothing about what lies between the dense-check instants beyond their spacing (the
witness is smooth and slow, and the margins cover that), nothing about the minimum feasible
duration (the witness's shortest passing duration is only an upper bound of it), and nothing
about a motion with the default basis when the problem carries ``solver.segments`` (written
only when the default basis could not hold the witness).  The statics along the witness path
are solved by the product's :func:`~cableplan.equilibrium.equilibrium_from_robots` and the
check is the product's own, so a bug shared by those and the planner would not show here; the
tests re-check certificates by integrating the point-mass dynamics forward independently.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np
import yaml

from ..errors import EquilibriumError, NotFlatError, ProblemError
from ..export.files import plain
from ..problem import parse_problem, rest_positions
from .obstacles import (clearance_margin, find_detour, floor_margin, place_obstacles,
                        straight_penetration)
from .sampling import Reject, draw_draft
from .statics import continuation_statics
from .witness import (REQUIRED_MARGINS, basis_of, check_instants, check_plan, clean,
                      fit_outputs,
                      hover_thrusts, make_plan, margins, robot_path, search_duration,
                      statics_along, tightened)

__all__ = ["FAMILIES", "GenerationError", "Certificate", "GeneratedProblem",
           "generate_problem", "witness_plan", "problem_yaml", "MAX_ORDER", "T_MAX"]

#: the families: class a (anchored), b (free end), c (both ends held), and with obstacles
FAMILIES = ("a", "b", "c", "a_obstacle", "b_obstacle", "c_obstacle")
#: the benchmark suite's family: per seed a class (a, b or c), 0-3 obstacles on the straight
#: path, class c with n up to 12 and two to four robots (drawn from the seed like the rest)
SUITE = "suite"
#: every family ``generate_problem`` accepts
ALL_FAMILIES = FAMILIES + (SUITE,)
#: obstacle counts of the suite and their probabilities
SUITE_OBSTACLES = ((0, 1, 2, 3), (0.4, 0.3, 0.2, 0.1))
#: highest derivative order drawn (class a with n = 8 needs 14)
MAX_ORDER = 14
#: longest duration a witness may take, s
T_MAX = 60.0
#: hover thrust ratio every robot keeps (thrust_max / thrust at rest with the cable)
HOVER_RATIO = 1.4
#: geometric margin (m, beyond clearances) of the detour and of the start/goal to obstacles
GEOMETRIC_MARGIN = 0.03
#: extra B-spline intervals tried when the default basis cannot hold the witness
SEGMENT_STEPS = (0, 6, 16)


class GenerationError(RuntimeError):
    """No valid problem with a witness was found in ``max_attempts`` draws."""


@dataclass
class Certificate:
    """The witness of a generated problem and the proof that it meets every limit.

    Attributes (SI units)
    ---------------------
    family, seed : what was asked.  attempts : draws used (1 = the first).
    system_class, n, robots ({name: point}), outputs, derivative_order : the topology.
    degree, segments : the witness's basis (the planner's for this problem);
    segments_source : ``"default"`` or ``"problem"`` (``solver.segments`` written).
    duration_s : the problem's duration, at which the witness was checked.
    shortest_passing_duration_s : the shortest duration (to 4 %) at which this witness path
        passed the tightened check; ``duration_slack`` = duration_s / that.
    detour : None or {``direction``, ``offset_m`` (3,), ``clearance_m``} (common robot offset).
    straight_penetration_m : how deep the straight path enters the obstacles (clearances
        included); > 0 for every obstacle family.
    check : ``Plan.check()`` of the witness on the problem (0 = met, per family).
    check_fine : the same on 4000 instants.  check_tightened : on the tightened problem.
    check_collocation : the tightened problem at the planner's collocation instants
        ``(i + 1/2) / solver.samples``.
    margins : smallest margin to each limit on 4000 instants (N, rad, m, rad/s).
    required_margins : :data:`REQUIRED_MARGINS`.
    hover_ratio_min : smallest thrust_max / static hover thrust along the witness path.
    statics_instants : instants where the statics were solved and fitted.
    statics_agreement_m : largest difference between the product's statics and the
        generator's own continuation statics along the witness path (m).
    coefficients : {output point: (size, 3) control points} of the witness (m).
    move, obstacles, tags : descriptions of the draw.  rejected : why each earlier draw of
    this seed was rejected.  generation_time_s : wall time.
    """

    family: str
    seed: int
    attempts: int
    system_class: str
    n: int
    robots: dict
    outputs: list
    derivative_order: int
    degree: int
    segments: int
    segments_source: str
    duration_s: float
    shortest_passing_duration_s: float
    duration_slack: float
    detour: dict | None
    straight_penetration_m: float | None
    check: dict
    check_fine: dict
    check_tightened: dict
    check_collocation: dict
    margins: dict
    required_margins: dict
    hover_ratio_min: float
    statics_instants: int
    statics_agreement_m: float
    coefficients: dict = field(repr=False)
    move: str = ""
    obstacles: list = field(default_factory=list)
    tags: list = field(default_factory=list)
    rejected: list = field(default_factory=list)
    generation_time_s: float = 0.0

    def to_dict(self) -> dict:
        """JSON-writable dict (numbers as floats, control points as nested lists)."""
        return plain(asdict(self))


class GeneratedProblem(NamedTuple):
    """``(problem, certificate)``: the SPEC problem dict and its :class:`Certificate`."""

    problem: dict
    certificate: Certificate


def _ceil(x, step=0.1):
    return round(math.ceil(x / step - 1e-9) * step, 6)


def _check_rest(prob, P, name):
    """Plausibility of a rest shape: tensions, floor, hover thrust ratio (Reject if not)."""
    T = prob.system.tensions(P)
    if T.min() < 3 * prob.tension_min:
        raise Reject(f"{name}: a tension of {T.min():.3g} N at rest")
    if floor_margin(prob, P) < 0.05:
        raise Reject(f"{name}: a point within 0.05 m of the floor")
    hover = hover_thrusts(prob.system, P)
    for r, h in zip(prob.system.robots, hover):
        if r.thrust_max < HOVER_RATIO * h or h < 1.2 * r.thrust_min:
            raise Reject(f"{name}: {r.name} hovers at {h:.3f} N")


def _draw_valid(rng, family: str, seed: int):
    """Draw a problem (without duration) whose start and goal are plausible rest states;
    returns (draft, data, problem, rest start, rest goal, obstacle descriptions)."""
    if family == SUITE:
        cls = str(rng.choice(["a", "b", "c"]))
        n_obst = int(rng.choice(SUITE_OBSTACLES[0], p=SUITE_OBSTACLES[1]))
        draft = draw_draft(rng, cls, far=n_obst > 0, wide=True)
    else:
        cls, with_obstacles = family[0], family.endswith("_obstacle")
        draft = draw_draft(rng, cls, far=with_obstacles)
        n_obst = int(rng.integers(1, 3)) if with_obstacles else 0
    data = draft.data
    data["name"] = f"generated_{family}_s{seed}"
    try:
        prob = parse_problem(data)
    except (ProblemError, NotFlatError) as exc:
        raise Reject(f"invalid draw ({exc})") from None
    if prob.flatmap.order > MAX_ORDER:
        raise Reject(f"derivative order {prob.flatmap.order}")
    try:
        Ps, Pg = rest_positions(prob, prob.start), rest_positions(prob, prob.goal)
    except EquilibriumError as exc:
        raise Reject(f"rest state ({exc})") from None
    _check_rest(prob, Ps, "start")
    _check_rest(prob, Pg, "goal")
    desc = []
    if n_obst:
        obs, desc = place_obstacles(rng, prob, draft.start, draft.goal, Ps, Pg, n_obst,
                                    need=GEOMETRIC_MARGIN + 0.01)
        data["constraints"]["obstacles"] = obs
        prob = parse_problem(data)
    return draft, data, prob, Ps, Pg, desc


def _with_segments(data: dict, segments: int | None):
    if segments is None:
        data.pop("solver", None)
    else:
        data["solver"] = {"segments": int(segments)}
    return parse_problem(data)


def _fit(prob, basis, start, goal, H, P0, product: bool):
    """(tau, shapes, control points) of the witness on ``basis``: the statics along the path
    by continuation (screening) or by the product's solver (``product``)."""
    K = prob.flatmap.order
    tau = np.linspace(0.0, 1.0, max(2 * basis.size, 60))
    path = robot_path(start, goal, H, basis, K, tau)
    try:
        P = statics_along(prob, path) if product else continuation_statics(prob.system, path, P0)
    except EquilibriumError as exc:
        raise Reject(f"statics along the path ({exc})") from None
    return tau, P, fit_outputs(prob, basis, tau, P)


def _quasi_static_ok(prob, P):
    """Reason (str) why the static shapes ``P`` are implausible, or None."""
    hover = hover_thrusts(prob.system, P)
    tmax = np.array([r.thrust_max for r in prob.system.robots])
    ratio = float((tmax[None] / hover).min())
    if ratio < HOVER_RATIO:
        return f"hover thrust ratio {ratio:.2f} along the path"
    if prob.system.tensions(P).min() < 2 * prob.tension_min:
        return "a slack segment along the quasi-static path"
    if prob.obstacles and clearance_margin(prob, prob.obstacles, P) < 0.5 * GEOMETRIC_MARGIN:
        return "the fitted detour does not clear the obstacles"
    return None


def _attempt(rng, family: str, seed: int, attempt: int, segments: str):
    """One draw; returns (data, certificate fields) or raises Reject."""
    draft, data, prob, Ps, Pg, obstacle_desc = _draw_valid(rng, family, seed)
    slack = float(rng.uniform(1.05, 2.0))
    K = prob.flatmap.order
    start, goal = draft.start, draft.goal
    basis = basis_of(prob)
    seg0 = basis.segments
    detour, penetration, H = None, None, None
    if prob.obstacles:
        tau_c = np.linspace(0.0, 1.0, 61)
        penetration = straight_penetration(prob, prob.obstacles, start, goal, basis, K, tau_c,
                                           Ps)
        if penetration <= 0:
            raise Reject("the obstacles miss the straight path")
        found = find_detour(rng, prob, prob.obstacles, start, goal, basis, K, tau_c, Ps,
                            need=GEOMETRIC_MARGIN, floor_need=GEOMETRIC_MARGIN)
        if found is None:
            raise Reject("no detour clears the obstacles")
        H, name, clr = found
        detour = {"direction": name, "offset_m": H.tolist(), "clearance_m": clr}
    tight_data = tightened(data)
    last = "no basis tried"
    for step in (SEGMENT_STEPS if segments == "auto" else (0,)):
        seg = None if step == 0 else seg0 + step
        prob = _with_segments(data, seg)
        tight = _with_segments(tight_data, seg)
        basis = basis_of(prob)
        tau, P, C = _fit(prob, basis, start, goal, H, Ps, product=False)
        why = _quasi_static_ok(prob, P)
        if why:
            raise Reject(why)

        def passes(T, C=C, basis=basis, tight=tight):
            return clean(check_plan(make_plan(tight, basis, C, T)))

        if not passes(T_MAX):
            last = f"the witness fails even at {T_MAX:g} s with {basis.segments} segments"
            continue
        acc = max(float(np.linalg.norm(v, axis=1).max())
                  for v in robot_path(start, goal, H, basis, K, tau, nu=2).values())
        T_pass, _ = search_duration(passes, max(1.0, math.sqrt(acc / 0.5)), T_MAX)
        if T_pass is None:
            last = "no duration passes"
            continue
        if T_pass * 1.05 > T_MAX:
            raise Reject(f"the witness needs {T_pass:.1f} s (> {T_MAX / 1.05:.1f} s)")
        T = min(_ceil(T_pass * slack), T_MAX)
        for _ in range(6):
            if passes(T):
                break
            T = min(_ceil(1.2 * T), T_MAX)
        else:
            raise Reject("the duration search is not monotone here")
        # certify on the product's own statics (the screening used the continuation)
        _, P_prod, C = _fit(prob, basis, start, goal, H, Ps, product=True)
        agreement = float(np.abs(P_prod - P).max())
        data["task"]["duration"] = float(T)
        prob = parse_problem(data)
        plan = make_plan(prob, basis, C, T)
        chk, fine = check_plan(plan), check_plan(plan, samples=4000)
        chk_t = check_plan(make_plan(tight, basis, C, T))
        ns = prob.solver["samples"]
        chk_c = check_instants(make_plan(tight, basis, C, T), (np.arange(ns) + 0.5) / ns)
        if not (clean(chk) and clean(fine) and clean(chk_t) and clean(chk_c)):
            last = "the final check failed"
            continue
        cert = dict(
            family=family, seed=int(seed), attempts=attempt,
            system_class=prob.system.system_class,
            n=prob.system.n, robots={r.name: r.point for r in prob.system.robots},
            outputs=list(prob.outputs), derivative_order=K, degree=basis.degree,
            segments=basis.segments, segments_source="problem" if step else "default",
            duration_s=float(T), shortest_passing_duration_s=float(T_pass),
            duration_slack=float(T / T_pass), detour=detour,
            straight_penetration_m=penetration, check=chk, check_fine=fine,
            check_tightened=chk_t, check_collocation=chk_c, margins=margins(plan), required_margins=REQUIRED_MARGINS,
            hover_ratio_min=float((np.array([r.thrust_max for r in prob.system.robots])[None]
                                   / hover_thrusts(prob.system, P_prod)).min()),
            statics_instants=int(tau.size), statics_agreement_m=agreement,
            coefficients={int(q): c.tolist() for q, c in C.items()}, move=draft.move,
            obstacles=obstacle_desc, tags=draft.tags)
        return data, cert
    raise Reject(last)


def generate_problem(seed: int, family: str, *, max_attempts: int = 60,
                     segments: str = "auto") -> GeneratedProblem:
    """A feasible planning problem drawn with ``numpy.random.default_rng(seed)``.

    Parameters
    ----------
    seed : int >= 0; the same seed and family give the same problem.
    family : one of :data:`FAMILIES`: ``a`` (anchored, n 3..8, one or two robots), ``b`` (a
        free end, n 3..7, one or two robots), ``c`` (both ends held, n 4..10, two or three
        robots, Table I-like cables among them), each optionally ``_obstacle`` (one or two
        obstacles on the straight path of a robot or a low cable point).
    max_attempts : draws before giving up (a draw is rejected when it is implausible or no
        witness passes).
    segments : ``"auto"``: when the planner's default basis cannot hold the witness, write
        ``solver.segments`` with more intervals; ``"default"``: never (draw again instead).

    Returns
    -------
    GeneratedProblem ``(problem, certificate)``: ``problem`` a SPEC-valid, YAML-writable dict
    (``cableplan.problem.parse_problem`` accepts it) without the witness;  ``certificate`` a
    :class:`Certificate` (see this module's docstring for what it proves).

    Raises
    ------
    ValueError for an unknown family or a bad seed; GenerationError when no draw succeeds.
    """
    if family not in ALL_FAMILIES:
        raise ValueError(f"family: expected one of {', '.join(ALL_FAMILIES)}, got {family!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    if segments not in ("auto", "default"):
        raise ValueError(f"segments: expected 'auto' or 'default', got {segments!r}")
    t0 = time.perf_counter()
    rng = np.random.default_rng(int(seed))
    reasons = []
    for attempt in range(1, max_attempts + 1):
        try:
            data, cert = _attempt(rng, family, int(seed), attempt, segments)
        except Reject as exc:
            reasons.append(str(exc))
            continue
        cert["generation_time_s"] = time.perf_counter() - t0
        cert["rejected"] = reasons
        return GeneratedProblem(plain(data), Certificate(**cert))
    raise GenerationError(f"family {family}, seed {seed}: no problem with a witness in "
                          f"{max_attempts} draws (last reasons: {'; '.join(reasons[-3:])})")


def witness_plan(problem, certificate):
    """The witness :class:`~cableplan.plan.Plan` of a certificate, on ``problem`` (a dict or
    a validated Problem: the generated one, or a copy with other limits)."""
    from ..bspline import BSplineBasis
    from ..plan import Plan
    prob = parse_problem(problem) if isinstance(problem, dict) else problem
    c = certificate.to_dict() if isinstance(certificate, Certificate) else certificate
    basis = BSplineBasis(int(c["degree"]), int(c["segments"]))
    coeffs = {int(q): np.asarray(v, float) for q, v in c["coefficients"].items()}
    return Plan(prob, basis, coeffs, float(c["duration_s"]),
                info={"samples": prob.solver["samples"], "witness": True})


def problem_yaml(problem: dict, certificate: Certificate | None = None) -> str:
    """The problem as YAML text (flow-style leaves), with a comment header on the witness."""
    head = []
    if certificate is not None:
        c = certificate
        head = [f"# generated: family {c.family}, seed {c.seed} (cableplan generate)",
                f"# class ({c.system_class}), n={c.n}, robots {c.robots}, derivative order "
                f"{c.derivative_order}; move: {c.move}",
                f"# feasible: a witness motion ({c.degree}-degree B-spline, {c.segments} "
                f"segments) passes the dense check at {c.duration_s:g} s with margins "
                f"(shortest passing duration {c.shortest_passing_duration_s:.2f} s)"]
        if c.detour:
            head.append(f"# the witness detours: {c.detour['direction']} by "
                        f"{np.linalg.norm(c.detour['offset_m']):.3f} m")
    body = yaml.safe_dump(problem, sort_keys=False, default_flow_style=None, width=100)
    return "\n".join(head + [body])
