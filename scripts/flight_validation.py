#!/usr/bin/env python
"""Fly the exports of every shipped problem through the firmware's controller.

For each problem of problems/ (those with a ``task:``), solve it (or reuse ``--plans DIR/NAME``
when it holds a solved plan), export robots/NAME.csv and NAME.poly.csv, and simulate it
(``cableplan.sim.simulate``, plan duration + ``--hold`` s, nominal cable, no noise) with:

* ``plan``: the plan's exact feed-forward (Lee control with the cable forces): the best case;
* ``fullstate``, compensation on: robots/NAME.csv streamed with cmdFullState at 100 Hz, the
  acceleration columns ``ax_cmd, ay_cmd, az_cmd`` (the planned cable pull folded in), the
  firmware's controller_lee.c with its default gains and the robot's own mass;
* ``fullstate``, compensation off: the same stream with the kinematic ``ax, ay, az``;
* ``fullstate``, on, with ``--latency`` (default 20 ms) of radio latency;
* ``poly``, compensation off: NAME.poly.csv on the high-level commander, firmware defaults;
* ``poly``, compensation on: the user-side compensation the README recommends: ``ctrlLee.mass``
  = the planned start thrust / g ('hover' mass, the robot's share of the cable's weight
  included) and ``ctrlLee.Kpos_I`` = ``--ki`` (default 2) on every axis.

Writes results/flight_validation.json and results/flight_validation.md (output and robot RMS
and maxima in mm, per problem and mode).

    python scripts/flight_validation.py [--plans DIR] [--hold 0] [--latency 0.02] [--ki 2]
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def solved_plan(problem: Path, plan_dir: Path):
    """The plan of ``problem`` in ``plan_dir`` (solved there first unless already solved)."""
    from cableplan.export.writer import render_exports, summary_dict, write_files
    from cableplan.plan import load_plan
    summ = plan_dir / "summary.json"
    if not (summ.is_file() and json.loads(summ.read_text()).get("success")):
        from cableplan.planner import Planner
        from cableplan.problem import load_problem
        plan = Planner(load_problem(problem)).solve()
        if not plan.success:
            raise SystemExit(f"{problem.name}: no plan ({plan.status})")
        plan.save(plan_dir)
        files, report = render_exports(plan, 100.0, ("csv", "crazyswarm"))
        write_files(plan_dir, files, summary_dict(plan, report))
    plan = load_plan(plan_dir)
    files, _ = render_exports(plan, 100.0, ("csv", "crazyswarm"))   # this version's columns
    write_files(plan_dir, files)
    return plan


def modes(args):
    return [
        ("plan", "-", dict(setpoints=None)),
        ("fullstate", "on (ax_cmd)", dict(mode="fullstate", accel="cmd")),
        ("fullstate", "off (ax)", dict(mode="fullstate", accel="kinematic")),
        ("fullstate", f"on, latency {1e3 * args.latency:g} ms",
         dict(mode="fullstate", accel="cmd", latency=args.latency)),
        ("poly", "off (firmware defaults)", dict(mode="poly")),
        ("poly", f"on (hover mass, Kpos_I {args.ki:g})", dict(mode="poly", comp=True)),
    ]


def fly(plan, plan_dir: Path, spec: dict, args) -> dict:
    from cableplan.sim import simulate
    from cableplan.sim.firmware import FIRMWARE_GRAVITY, FirmwareGains
    from cableplan.sim.setpoints import setpoint_source
    names = [r.name for r in plan.system.robots]
    kw = {}
    if "mode" in spec:
        kw["setpoints"] = setpoint_source(spec["mode"], plan_dir, names,
                                          accel=spec.get("accel", "cmd"),
                                          latency=spec.get("latency", 0.0))
        if spec.get("comp"):
            S = plan.sample(np.array([0.0]))
            mass = {nm: float(S["robots"][nm]["thrust_vector"][0, 2]) / FIRMWARE_GRAVITY
                    for nm in names}
            kw["firmware_gains"] = FirmwareGains(mass=mass, Kpos_I=(args.ki,) * 3)
    t0 = time.perf_counter()
    r = simulate(plan, t_end=plan.duration + args.hold, **kw)
    s = r.summary
    mm = lambda v: None if v is None else round(1e3 * v, 2)  # noqa: E731
    return {"output_rms_mm": mm(s["output_rms_m"]), "output_max_mm": mm(s["output_max_m"]),
            "robot_rms_mm": mm(s["robot_rms_m"]), "robot_max_mm": mm(s["robot_max_m"]),
            "output_rms_move_mm": mm(s["output_rms_move_m"]),
            "min_tension_N": s["min_tension_N"], "diverged": s["diverged"],
            "reason": s["reason"], "wall_s": round(time.perf_counter() - t0, 2)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plans", default=None, help="folder of plan directories (one per "
                    "problem name; solved there when missing)")
    ap.add_argument("--hold", type=float, default=0.0, help="s simulated after the plan")
    ap.add_argument("--latency", type=float, default=0.02, help="radio latency case, s")
    ap.add_argument("--ki", type=float, default=2.0, help="Kpos_I of the poly compensation")
    ap.add_argument("--out", default=str(ROOT / "results"))
    args = ap.parse_args(argv)
    base = Path(args.plans) if args.plans else Path(tempfile.mkdtemp(prefix="cableplan_fly_"))
    problems = [p for p in sorted((ROOT / "problems").glob("*.yaml"))
                if "task:" in p.read_text()]
    rows = []
    for prob in problems:
        plan = solved_plan(prob, base / prob.stem)
        for mode, comp, spec in modes(args):
            res = fly(plan, base / prob.stem, spec, args)
            rows.append({"problem": prob.stem, "duration_s": plan.duration, "setpoints": mode,
                         "compensation": comp, **res})
            print(f"{prob.stem:18s} {mode:9s} {comp:32s} output RMS {res['output_rms_mm']} mm, "
                  f"robot RMS {res['robot_rms_mm']} mm{' DIVERGED' if res['diverged'] else ''}",
                  flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.machine(), "python": platform.python_version(),
            "hold_s": args.hold, "latency_s": args.latency, "poly_Kpos_I": args.ki,
            "controller": "Crazyflie firmware controller_lee.c reproduction (default gains), "
                          "500 Hz; nominal cable, no noise"}
    (out / "flight_validation.json").write_text(json.dumps({"meta": meta, "rows": rows},
                                                           indent=2) + "\n")
    lines = ["# Flight validation: the exports through the firmware's controller", "",
             "Produced by `python scripts/flight_validation.py` (plan duration + "
             f"{args.hold:g} s hold, nominal cable, no noise; the onboard controller is the "
             "firmware's `controller_lee.c` with its default gains at 500 Hz, knowing only the "
             "robot's mass and inertia). RMS and maxima over the whole run, in mm; `output` = "
             "the flat output points against the plan, `robot` = the robots against their "
             "planned positions.", "",
             "| problem | setpoints | compensation | output RMS | output max | robot RMS | "
             "robot max | diverged |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['problem']} | {r['setpoints']} | {r['compensation']} | "
                     f"{r['output_rms_mm']} | {r['output_max_mm']} | {r['robot_rms_mm']} | "
                     f"{r['robot_max_mm']} | {'yes: ' + r['reason'] if r['diverged'] else 'no'}"
                     " |")
    lines += ["", "Compensation: `fullstate` on = stream `ax_cmd, ay_cmd, az_cmd` (the planned "
              "cable pull folded into the acceleration setpoint); off = the kinematic `ax, ay, "
              "az`. `poly` on = `ctrlLee.mass` set to the planned start thrust / 9.81 (the "
              f"robot plus its share of the cable's weight) and `ctrlLee.Kpos_I` = {args.ki:g} "
              "(the integral starts converged, as after a hover at the start); off = firmware "
              "defaults with the robot's own mass.", ""]
    (out / "flight_validation.md").write_text("\n".join(lines))
    print(f"wrote {out / 'flight_validation.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
