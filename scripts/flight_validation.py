#!/usr/bin/env python
"""Fly the exports of every shipped problem through the firmware's controllers.

For each problem of problems/ (those with a ``task:``), solve it (or reuse ``--plans DIR/NAME``
when it holds a solved plan), export robots/NAME.csv and NAME.poly.csv, and simulate it
(``cableplan.sim.simulate``, plan duration + ``--hold`` s, nominal cable, no noise) with:

* ``plan``: the plan's exact feed-forward (Lee control with the cable forces): the best case;
* ``fullstate``: robots/NAME.csv streamed with cmdFullState at 100 Hz into the firmware's
  ``controller_lee.c`` (``lee``, default gains, the robot's own mass) or
  ``controller_mellinger.c`` (``mellinger``, default gains, the robot's own mass, which feeds
  the packet's body rates forward), each with the acceleration columns ``ax_cmd, ay_cmd,
  az_cmd`` (compensation on: the planned cable pull folded in) or the kinematic ``ax, ay, az``
  (off), with ``--latency`` (default 20 ms) of radio latency, and for Mellinger with
  ``ctrlMel.massThrust`` = 65535 / (4 THRUST_MAX) (the firmware's own thrust model made exact)
  and with an assumed first-order motor lag of ``--motor-tau`` (default 20 ms; the
  simulator's robots otherwise have ideal motors);
* ``poly``: NAME.poly.csv on the high-level commander: Lee with firmware defaults, Lee with the
  user-side compensation (``ctrlLee.mass`` = the planned start thrust / g, the robot's share of
  the cable's weight included, and ``ctrlLee.Kpos_I`` = ``--ki``, default 2), Mellinger with
  its defaults (its position integrals are on) and with ``ctrlMel.mass`` = the hover mass.

Writes results/flight_validation.json and results/flight_validation.md (output and robot RMS
and maxima in mm, per problem and mode).

    python scripts/flight_validation.py [--plans DIR] [--hold 0] [--latency 0.02] [--ki 2]
                                        [--motor-tau 0.02] [--only NAME,...]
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


EXACT_MASS_THRUST = 65535.0 / (4 * 0.12)     # ctrlMel.massThrust of the thrust model


def modes(args):
    """(setpoints, controller, compensation label, spec) of every simulated case."""
    lat = f"latency {1e3 * args.latency:g} ms"
    lag = f"motor lag {1e3 * args.motor_tau:g} ms"
    out = [("plan", "-", "-", dict(setpoints=None))]
    for ctl in ("lee", "mellinger"):
        out += [("fullstate", ctl, "on (ax_cmd)", dict(mode="fullstate", ctl=ctl)),
                ("fullstate", ctl, "off (ax)", dict(mode="fullstate", ctl=ctl,
                                                    accel="kinematic")),
                ("fullstate", ctl, f"on, {lat}", dict(mode="fullstate", ctl=ctl,
                                                      latency=args.latency))]
    out += [("fullstate", "mellinger", "on, massThrust 136531",
             dict(mode="fullstate", ctl="mellinger", massThrust=EXACT_MASS_THRUST)),
            ("fullstate", "mellinger", f"on, {lag}",
             dict(mode="fullstate", ctl="mellinger", motor_tau=args.motor_tau)),
            ("fullstate", "lee", f"on, {lag}", dict(mode="fullstate", ctl="lee",
                                                    motor_tau=args.motor_tau)),
            ("poly", "lee", "off (firmware defaults)", dict(mode="poly", ctl="lee")),
            ("poly", "lee", f"on (hover mass, Kpos_I {args.ki:g})",
             dict(mode="poly", ctl="lee", comp=True)),
            ("poly", "mellinger", "off (firmware defaults)", dict(mode="poly", ctl="mellinger")),
            ("poly", "mellinger", "on (hover mass)", dict(mode="poly", ctl="mellinger",
                                                          comp=True))]
    return out


def fly(plan, plan_dir: Path, spec: dict, args) -> dict:
    from cableplan.sim import simulate
    from cableplan.sim.firmware import FIRMWARE_GRAVITY, FirmwareGains
    from cableplan.sim.mellinger import MellingerGains
    from cableplan.sim.setpoints import setpoint_source
    names = [r.name for r in plan.system.robots]
    kw = {}
    if "mode" in spec:
        kw["setpoints"] = setpoint_source(spec["mode"], plan_dir, names,
                                          accel=spec.get("accel", "cmd"),
                                          latency=spec.get("latency", 0.0))
        mass = None
        if spec.get("comp"):
            S = plan.sample(np.array([0.0]))
            mass = {nm: float(S["robots"][nm]["thrust_vector"][0, 2]) / FIRMWARE_GRAVITY
                    for nm in names}
        if spec["ctl"] == "mellinger":
            extra = {"massThrust": spec["massThrust"]} if "massThrust" in spec else {}
            kw["firmware_gains"] = MellingerGains(mass=mass, **extra)
        else:
            kw["firmware_gains"] = FirmwareGains(
                mass=mass, Kpos_I=(args.ki if spec.get("comp") else 0.0,) * 3)
        if spec.get("motor_tau"):
            kw["motor_tau"] = spec["motor_tau"]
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
    ap.add_argument("--motor-tau", type=float, default=0.02,
                    help="assumed motor lag of the robustness rows, s")
    ap.add_argument("--only", default=None, help="comma-separated problem names")
    ap.add_argument("--out", default=str(ROOT / "results"))
    args = ap.parse_args(argv)
    base = Path(args.plans) if args.plans else Path(tempfile.mkdtemp(prefix="cableplan_fly_"))
    problems = [p for p in sorted((ROOT / "problems").glob("*.yaml"))
                if "task:" in p.read_text()]
    if args.only:
        problems = [p for p in problems if p.stem in args.only.split(",")]
    rows = []
    for prob in problems:
        plan = solved_plan(prob, base / prob.stem)
        for mode, ctl, comp, spec in modes(args):
            res = fly(plan, base / prob.stem, spec, args)
            rows.append({"problem": prob.stem, "duration_s": plan.duration, "setpoints": mode,
                         "controller": ctl, "compensation": comp, **res})
            print(f"{prob.stem:18s} {mode:9s} {ctl:9s} {comp:28s} output RMS "
                  f"{res['output_rms_mm']} mm, robot RMS {res['robot_rms_mm']} mm"
                  f"{' DIVERGED' if res['diverged'] else ''}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.machine(), "python": platform.python_version(),
            "hold_s": args.hold, "latency_s": args.latency, "poly_Kpos_I": args.ki,
            "motor_tau_s": args.motor_tau,
            "controllers": "Crazyflie firmware controller_lee.c and controller_mellinger.c "
                           "reproductions (default gains), 500 Hz, gyro low-pass 80 Hz; "
                           "nominal cable, no noise"}
    (out / "flight_validation.json").write_text(json.dumps({"meta": meta, "rows": rows},
                                                           indent=2) + "\n")
    lines = ["# Flight validation: the exports through the firmware's controllers", "",
             "Produced by `python scripts/flight_validation.py` (plan duration + "
             f"{args.hold:g} s hold, nominal cable, no noise, ideal motors unless a motor lag "
             "is given; the onboard controller is the firmware's `controller_lee.c` "
             "(`lee`, `stabilizer.controller = 5`) or `controller_mellinger.c` (`mellinger`, "
             "`stabilizer.controller = 2`) with its default gains at 500 Hz on the 80 Hz "
             "low-passed gyro, knowing only the mass parameter). RMS and maxima over the "
             "whole run, in mm; `output` = the flat output points against the plan, `robot` = "
             "the robots against their planned positions.", "",
             "| problem | setpoints | controller | compensation | output RMS | output max | "
             "robot RMS | robot max | diverged |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['problem']} | {r['setpoints']} | {r['controller']} | "
                     f"{r['compensation']} | {r['output_rms_mm']} | {r['output_max_mm']} | "
                     f"{r['robot_rms_mm']} | {r['robot_max_mm']} | "
                     f"{'yes: ' + r['reason'] if r['diverged'] else 'no'} |")
    lines += ["", "Compensation: `fullstate` on = stream `ax_cmd, ay_cmd, az_cmd` (the planned "
              "cable pull folded into the acceleration setpoint) with the body rates `wx, wy, "
              "wz`; off = the kinematic `ax, ay, az`. `massThrust 136531` = `ctrlMel.massThrust` "
              "set to 65535 / (4 x 0.12 N), which makes Mellinger's thrust exact in the "
              "firmware's battery-compensated thrust model (default 132000: 3.3 % short). "
              f"`motor lag` = an assumed first-order lag of thrust and torque "
              f"({1e3 * args.motor_tau:g} ms). `poly` on = the mass parameter set to the "
              "planned start thrust / 9.81 (the robot plus its share of the cable's weight), "
              f"for Lee with `ctrlLee.Kpos_I` = {args.ki:g} (Mellinger's position integrals "
              "are on by default); off = firmware defaults with the robot's own mass. The "
              "integrals start converged, as after a hover at the start.", ""]
    (out / "flight_validation.md").write_text("\n".join(lines))
    print(f"wrote {out / 'flight_validation.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
