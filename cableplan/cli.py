"""The ``cableplan`` command line (docs/cli.md documents every command and option).

Each command group registers its own subcommands: ``check``, ``solve`` and ``export`` here,
``simulate`` in :mod:`cableplan.sim.cli`, ``identify`` and ``synth-data`` in
:mod:`cableplan.identify.cli`.  ``python -m cableplan`` runs the same :func:`main`.

Exit codes: 0 success, 2 bad input (one line on stderr naming what is wrong), 3 valid problem
without a feasible plan.  A user mistake never prints a traceback.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from .errors import CableplanError, EquilibriumError, InfeasibleError, ProblemError

__all__ = ["main"]

EXIT_OK, EXIT_INPUT, EXIT_INFEASIBLE = 0, 2, 3


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's own convention too)
        self.exit(EXIT_INPUT, f"cableplan: error: {message}\n")


def _rest_report(problem, key):
    from .problem import rest_positions
    spec = getattr(problem, key)
    if spec is None:
        return None
    P = rest_positions(problem, spec)
    sysm = problem.system
    return {
        "given_by": "points" if "points" in spec else "robots",
        "robots": {r.name: P[r.point - 1].round(6).tolist() for r in sysm.robots},
        "outputs": {str(q): P[q - 1].round(6).tolist() for q in problem.outputs},
        "points": P.round(6).tolist(),
        "tensions_N": sysm.tensions(P).round(6).tolist(),
    }


def cmd_check(args) -> int:
    from .problem import load_problem
    prob = load_problem(args.problem)
    fm = prob.flatmap
    sysm = prob.system
    try:
        start = _rest_report(prob, "start")
        goal = _rest_report(prob, "goal")
    except EquilibriumError as exc:
        raise ProblemError("task.start/goal", f"a reachable rest state ({exc})") from None
    hover = {r.name: None for r in sysm.robots}
    if start is not None:
        P = np.array(start["points"])
        st = fm.static_state({q: P[q - 1] for q in fm.outputs})
        hover = {nm: round(float(v["thrust"][0]), 6) for nm, v in st["robots"].items()}
    info = {
        "name": prob.name,
        "class": sysm.system_class,
        "points": sysm.n,
        "robots": {r.name: r.point for r in sysm.robots},
        "flat_outputs": {"points": list(fm.outputs), "yaw": [r.name for r in sysm.robots]},
        "scheme": fm.scheme.describe(),
        "derivative_order": fm.order,
        "derivative_orders": fm.orders,
        "start": start,
        "goal": goal,
        "hover_thrust_N": hover,
    }
    if args.json:
        print(json.dumps(info))
        return EXIT_OK
    print(f"problem          {prob.name}")
    print(f"class            ({info['class']})  n={sysm.n} points, robots "
          + ", ".join(f"{r.name}@{r.point}" for r in sysm.robots))
    print(f"flat outputs     points {list(fm.outputs)} + yaw of "
          + ", ".join(info["flat_outputs"]["yaw"]) + f"  [{fm.scheme.describe()}]")
    print(f"derivative order {fm.order} (torques); thrust {fm.orders['thrust']}, "
          f"tension {fm.orders['tension']}")
    for key, rep in (("start", start), ("goal", goal)):
        if rep is None:
            continue
        print(f"{key:5s} (rest, by {rep['given_by']})")
        for nm, p in rep["robots"].items():
            print(f"    robot {nm:8s} {np.array2string(np.array(p), precision=4)}")
        for q, p in rep["outputs"].items():
            print(f"    output p{q:<6s} {np.array2string(np.array(p), precision=4)}")
        print(f"    tensions N   {np.array2string(np.array(rep['tensions_N']), precision=4)}")
    print("hover thrust N   " + ", ".join(f"{k}={v}" for k, v in hover.items()))
    return EXIT_OK


def _say(args, msg):
    if not getattr(args, "quiet", False):
        print(msg, file=sys.stderr, flush=True)


def _earlier_good(out_dir) -> bool:
    from pathlib import Path
    f = Path(out_dir) / "summary.json"
    try:
        return bool(json.loads(f.read_text()).get("success"))
    except (OSError, ValueError):
        return False


def _write_failure(args, summary: dict) -> str:
    from pathlib import Path

    from .export.files import atomic_write_text
    out = Path(args.out)
    name = "failed_summary.json" if _earlier_good(out) else "summary.json"
    atomic_write_text(out / name, json.dumps(summary, indent=2) + "\n")
    return str(out / name)


def cmd_solve(args) -> int:
    import time

    from .export.writer import render_exports, summary_dict, write_files
    from .planner import Planner
    from .plots import plan_figure_png
    from .problem import load_problem
    if args.rate <= 0:
        raise ProblemError("--rate", "a positive rate in Hz", args.rate)
    prob = load_problem(args.problem)
    t0 = time.perf_counter()
    _say(args, f"cableplan: {prob.name}: class ({prob.system.system_class}), outputs "
               f"{list(prob.outputs)}, derivative order {prob.flatmap.order}; building NLP")
    try:
        planner = Planner(prob, progress=not args.quiet)
        _say(args, f"cableplan: NLP built in {planner.build_time_s:.2f} s "
                   f"({planner.nx} variables, {planner.ng} constraints); solving")
        plan = planner.solve()
    except InfeasibleError as exc:
        summary = {"status": f"infeasible: {exc}", "success": False, "solve_time_s": None,
                   "iterations": 0, "duration_s": prob.duration, "objective": None,
                   "flat_outputs": {"points": list(prob.outputs),
                                    "yaw": [r.name for r in prob.system.robots]},
                   "binding_limit": exc.limit, "check": {}, "verdict": "infeasible",
                   "optimal": False, "attempts": [], "proof": str(exc)}
        where = _write_failure(args, summary)
        print(f"cableplan: infeasible: {exc} (summary: {where})", file=sys.stderr)
        return EXIT_INFEASIBLE
    summary = summary_dict(plan)
    if not plan.success:
        where = _write_failure(args, summary)
        print(f"cableplan: no feasible plan found ({len(summary['attempts'])} attempts): "
              f"{plan.status} (summary: {where})", file=sys.stderr)
        return EXIT_INFEASIBLE
    files, report = render_exports(plan, rate=args.rate, formats=("csv", "crazyswarm"))
    files["plan.png"] = plan_figure_png(plan)
    summary = summary_dict(plan, exports=report)
    summary["wall_time_s"] = time.perf_counter() - t0
    plan.save(args.out)
    write_files(args.out, files, summary)
    _say(args, f"cableplan: solved in {plan.info['solve_time_s']:.2f} s, "
               f"{plan.info['iterations']} iterations, duration {plan.duration:.3f} s; "
               f"wrote {args.out}")
    return EXIT_OK


def cmd_export(args) -> int:
    from pathlib import Path

    from .export.writer import render_exports, write_files
    from .plan import load_plan
    if args.rate <= 0:
        raise ProblemError("--rate", "a positive rate in Hz", args.rate)
    plan = load_plan(args.dir)
    files, report = render_exports(plan, rate=args.rate, formats=(args.format,))
    summary = None
    f = Path(args.dir) / "summary.json"
    try:
        summary = json.loads(f.read_text())
        summary.setdefault("exports", {}).update(report)
    except (OSError, ValueError):
        summary = None
    write_files(args.dir, files, summary)
    for name in sorted(files):
        print(str(Path(args.dir) / name))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    p = _Parser(prog="cableplan", description="Plan trajectories for quadrotors carrying "
                "an elastic cable (flatness-based).")
    p.add_argument("--version", action="version", version=f"cableplan {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    c = sub.add_parser("check", help="validate a problem; print class, flat outputs, "
                       "derivative order and the rest start/goal")
    c.add_argument("problem")
    c.add_argument("--json", action="store_true", help="one JSON object on stdout")
    c.set_defaults(func=cmd_check)
    s = sub.add_parser("solve", help="plan and write DIR (robot CSVs, cable.csv, Crazyswarm "
                       "polynomials, summary.json, problem.yaml, plan.png)")
    s.add_argument("problem")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--rate", type=float, default=100.0, help="dense CSV rate in Hz (100)")
    s.add_argument("--quiet", action="store_true", help="no progress on stderr")
    s.set_defaults(func=cmd_solve)
    e = sub.add_parser("export", help="(re)write exports of a solved DIR without re-solving")
    e.add_argument("dir")
    e.add_argument("--format", required=True, choices=("crazyswarm", "csv", "npz"))
    e.add_argument("--rate", type=float, default=100.0, help="dense CSV/NPZ rate in Hz (100)")
    e.set_defaults(func=cmd_export)
    from .sim.cli import register as register_simulate
    register_simulate(sub)
    from .sim.montecarlo_cli import register as register_montecarlo
    register_montecarlo(sub)
    from .identify.cli import register as register_identify
    from .generator.cli import register as register_generate
    register_generate(sub)
    register_identify(sub)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:  # e.g. piped into head: not an error of ours
        sys.stderr.close()
        return EXIT_OK
    except ProblemError as exc:
        print(f"cableplan: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except InfeasibleError as exc:
        print(f"cableplan: infeasible: {exc}", file=sys.stderr)
        return EXIT_INFEASIBLE
    except CableplanError as exc:
        print(f"cableplan: error: {exc}", file=sys.stderr)
        return EXIT_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
