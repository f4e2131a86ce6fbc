"""The ``cableplan simulate`` subcommand (every option is documented in docs/cli.md).

``cableplan simulate DIR [--cable OTHER.yaml] [--feedback integral] [--ki K] ...`` loads the plan
in DIR (``cableplan.plan.load_plan``), flies it in closed loop and writes DIR/sim/ (see
:func:`cableplan.sim.output.write_sim`).  ``--setpoints fullstate|poly`` flies the exported
files through the firmware's controller instead of the plan's exact feed-forward
(:mod:`cableplan.sim.setpoints`).  :func:`add_run_options` and :func:`run_options` are the
options of a simulated run, shared with ``cableplan montecarlo``.  Wire it in with
``register(subparsers)``.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ..errors import ProblemError

__all__ = ["register", "cmd_simulate", "load_true_system", "add_run_options", "run_options",
           "FEEDBACK_CHOICES"]

FEEDBACK_CHOICES = ("none", "integral", "integral-literal", "integral-outputs")


def _vec3(text: str, flag: str):
    try:
        v = [float(x) for x in text.replace(" ", "").split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise ProblemError(flag, "three numbers 'x,y,z'", text)
    return v


def _nonneg(v, flag: str, positive=False):
    if v is None:
        return None
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        raise ProblemError(flag, f"a number {'>' if positive else '>='} 0", v)
    return v


def load_true_system(path, planning):
    """The planning system with its cable replaced by the ``cable:`` block of ``path``.

    ``path`` is a problem file or any YAML file with a ``cable:`` block; the robots (and
    gravity) of the plan are kept.  Raises ProblemError naming the key and what was expected.
    """
    from ..model import CableSystem
    from ..problem import _read_yaml, parse_cable
    data = _read_yaml(path)
    if "cable" not in data:
        raise ProblemError("cable", f"a 'cable:' block in {path}")
    cab = parse_cable(data["cable"], key="cable", gravity=planning.gravity)
    if cab["n"] != planning.n:
        raise ProblemError("cable.points", f"{planning.n} points, as the planned cable (flat "
                           "outputs and robots are numbered on it)", cab["n"])
    if (cab["anchor"] is None) != (planning.anchor is None):
        raise ProblemError("cable.anchor", "an anchor exactly when the planned cable has one "
                           f"(planned: {'anchored' if planning.anchor else 'not anchored'})")
    return CableSystem(masses=cab["masses"], rest_lengths=cab["rest_lengths"],
                       stiffness=cab["stiffness"], damping=cab["damping"],
                       robots=planning.robots, anchor=cab["anchor"], gravity=planning.gravity)


def run_options(args, plan) -> tuple:
    """(simulate's keyword arguments, true system or None, setpoint source or None) from the
    options :func:`add_run_options` added; raises ProblemError naming a bad flag."""
    ki = _nonneg(args.ki, "--ki")
    dt = _nonneg(args.dt, "--dt", positive=True)
    hold = _nonneg(args.hold, "--hold")
    t_end = _nonneg(args.t_end, "--t-end", positive=True)
    motor_tau = _nonneg(args.motor_tau, "--motor-tau", positive=True)
    noise = _nonneg(args.noise, "--noise")
    gust = _nonneg(args.gust, "--gust")
    gust_tau = _nonneg(args.gust_tau, "--gust-tau", positive=True)
    settle = _nonneg(args.feedback_settle, "--feedback-settle")
    wind = None
    if args.wind is not None or gust:
        wind = {"mean": _vec3(args.wind, "--wind") if args.wind else (0.0, 0.0, 0.0),
                "gust_std": gust or 0.0, "gust_tau": gust_tau}
    init = None
    if args.initial_offset is not None:
        init = {"robot_offset": _vec3(args.initial_offset, "--initial-offset")}
    true = load_true_system(args.cable, plan.system) if args.cable else None
    source, fw_gains = _onboard_options(args, plan)
    if t_end is None:
        t_end = plan.duration + (hold or 0.0)
    feedback = None
    if args.feedback != "none":
        feedback = {"mode": args.feedback, "ki": ki}
        if args.feedback_start is not None:
            feedback["start"] = args.feedback_start
        if settle is not None:
            feedback["settle"] = settle
    elif args.feedback_start is not None or settle is not None:
        raise ProblemError("--feedback-start/--feedback-settle", "--feedback integral (or "
                           "another feedback mode)")
    kw = dict(feedback=feedback, dt=dt, t_end=t_end, wind=wind, noise=noise,
              initial_error=init, motor_tau=motor_tau, firmware_gains=fw_gains,
              slack=not args.no_slack)
    return kw, true, source


def cmd_simulate(args) -> int:
    from ..plan import load_plan
    from .output import write_sim
    from .simulate import simulate

    rate = _nonneg(args.rate, "--rate", positive=True)
    if not Path(args.dir).is_dir():
        raise ProblemError("DIR", f"a plan directory written by 'cableplan solve'; no "
                           f"directory {args.dir!r}")
    plan = load_plan(args.dir)
    kw, true, source = run_options(args, plan)
    try:
        res = simulate(plan, true_system=true, seed=args.seed, progress=not args.quiet,
                       setpoints=source, **kw)
    except (ValueError, TypeError) as exc:
        if isinstance(exc, ProblemError):
            raise
        raise ProblemError("simulate", str(exc)) from None
    files = write_sim(res, args.dir, rate=rate, plots=not args.no_plots, animate=args.animate)
    s = res.summary
    if not args.quiet:
        print(f"simulated {s['simulated_s']:.2f} s ({s['real_time_factor']:.1f}x real time), "
              f"setpoints {res.settings['setpoints']}, feedback {res.settings['feedback']}: "
              f"output RMS {1e3 * s['output_rms_m']:.2f} "
              f"mm, max {1e3 * s['output_max_m']:.2f} mm; robot RMS "
              f"{1e3 * s['robot_rms_m']:.2f} mm; min tension {s['min_tension_N']:.4g} N; "
              f"max thrust {s['max_thrust_N']:.4g} N")
        print(f"wrote {Path(files['summary']).parent}")
    if res.diverged:
        print(f"cableplan: simulation diverged: {res.reason}", file=sys.stderr)
    return 0


def _onboard_options(args, plan):
    """(setpoint source or None, FirmwareGains or None) from the --setpoints flags."""
    import numpy as np

    from .firmware import FIRMWARE_GRAVITY, FirmwareGains
    from .setpoints import setpoint_source
    latency = _nonneg(args.latency, "--latency")
    fki = _nonneg(args.firmware_ki, "--firmware-ki")
    controller = getattr(args, "firmware_controller", None)
    if args.setpoints == "plan":
        for flag, v in (("--latency", args.latency), ("--accel", args.accel),
                        ("--firmware-mass", args.firmware_mass), ("--firmware-ki", fki),
                        ("--firmware-controller", controller)):
            if v is not None:
                raise ProblemError(flag, "--setpoints fullstate or poly (it sets what the "
                                   "onboard controller gets)")
        return None, None
    if args.feedback != "none" and (args.setpoints == "poly" or args.accel == "kinematic"):
        raise ProblemError("--feedback", "none with --setpoints poly or --accel kinematic "
                           "(the output feedback corrects the cmdFullState stream's position, "
                           "velocity and ax_cmd; an uploaded trajectory cannot be corrected)",
                           args.feedback)
    names = [r.name for r in plan.system.robots]
    source = setpoint_source(args.setpoints, args.dir, names, accel=args.accel or "cmd",
                             latency=latency or 0.0)
    mass = None
    if args.firmware_mass not in (None, "robot"):
        if args.firmware_mass == "hover":
            S = plan.sample(np.array([0.0]))
            mass = {nm: float(S["robots"][nm]["thrust_vector"][0, 2]) / FIRMWARE_GRAVITY
                    for nm in names}
        else:
            try:
                mass = float(args.firmware_mass)
            except ValueError:
                mass = -1.0
            if not (math.isfinite(mass) and mass > 0):
                raise ProblemError("--firmware-mass", "'robot', 'hover' or a mass in kg > 0",
                                   args.firmware_mass)
    if controller == "mellinger":
        if fki is not None:
            raise ProblemError("--firmware-ki", "no value with --firmware-controller mellinger "
                               "(it sets ctrlLee.Kpos_I; Mellinger's position integrals "
                               "ctrlMel.ki_xy, ki_z are on by default)", args.firmware_ki)
        from .mellinger import MellingerGains
        return source, MellingerGains(mass=mass)
    return source, FirmwareGains(mass=mass, Kpos_I=(fki or 0.0,) * 3)


def add_run_options(p: argparse.ArgumentParser):
    """The options of a simulated run (shared by ``simulate`` and ``montecarlo``)."""
    p.add_argument("--cable", metavar="OTHER.yaml", help="true cable (a problem file or a "
                   "file with a 'cable:' block); robots kept from the plan")
    p.add_argument("--feedback", choices=FEEDBACK_CHOICES, default="none",
                   help="cable-output feedback: 'integral' (well-posed: realizable directions "
                   "only, rate-limited, every corrected reference guarded through the exact "
                   "map), 'integral-literal' (the paper's equation: the integral added at the "
                   "next point of the propagation), 'integral-outputs' (each output corrected "
                   "on its own, unguarded)")
    p.add_argument("--ki", type=float, default=0.2, metavar="K",
                   help="integral gain K_I of the output feedback, 1/s (default 0.2)")
    p.add_argument("--feedback-start", choices=("hover", "zero"), default=None,
                   help="'hover': the feedback settles during a simulated hover at the start "
                   "before t = 0 (default for 'integral'); 'zero': switched on at t = 0 "
                   "(default for the others)")
    p.add_argument("--feedback-settle", type=float, default=None, metavar="S",
                   help="length of that hover in s (default 5/K_I, at most 60)")
    p.add_argument("--no-slack", action="store_true",
                   help="let the true cable push (linear springs both ways) instead of going "
                   "slack when shorter than its rest length")
    p.add_argument("--hold", type=float, default=None, metavar="S",
                   help="simulate S more seconds after the plan ends, reference at rest")
    p.add_argument("--t-end", type=float, default=None, metavar="S",
                   help="simulated time in s (default: the plan's duration + --hold)")
    p.add_argument("--dt", type=float, default=1e-3, metavar="S",
                   help="control and integration step in s (default 0.001)")
    p.add_argument("--wind", metavar="FX,FY,FZ", help="constant wind force per cable point, N")
    p.add_argument("--gust", type=float, default=None, metavar="STD",
                   help="gust force std per point and axis, N (Ornstein-Uhlenbeck)")
    p.add_argument("--gust-tau", type=float, default=1.0, metavar="S",
                   help="gust correlation time in s (default 1)")
    p.add_argument("--noise", type=float, default=None, metavar="STD",
                   help="position measurement noise std in m (robots and outputs)")
    p.add_argument("--initial-offset", metavar="DX,DY,DZ",
                   help="initial position error of every robot, m")
    p.add_argument("--motor-tau", type=float, default=None, metavar="S",
                   help="first-order motor lag time constant in s (default none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise and gusts")
    p.add_argument("--setpoints", choices=("plan", "fullstate", "poly"), default="plan",
                   help="what each robot's controller gets: the plan's exact feed-forward "
                   "(default), robots/NAME.csv streamed with cmdFullState at 100 Hz, or "
                   "robots/NAME.poly.csv on the high-level commander; with fullstate|poly "
                   "each robot flies a firmware controller (500 Hz; --firmware-controller)")
    p.add_argument("--latency", type=float, default=None, metavar="S",
                   help="radio latency in s: each fullstate packet (or the poly start) "
                   "arrives S late (default 0)")
    p.add_argument("--accel", choices=("cmd", "kinematic"), default=None,
                   help="fullstate: stream ax_cmd,ay_cmd,az_cmd (default: the planned cable "
                   "pull folded in) or the kinematic ax,ay,az")
    p.add_argument("--firmware-controller", choices=("lee", "mellinger"), default=None,
                   help="the onboard controller with --setpoints fullstate|poly: 'lee' "
                   "(controller_lee.c, stabilizer.controller = 5; default) or 'mellinger' "
                   "(controller_mellinger.c, stabilizer.controller = 2: feeds the packet's "
                   "body rates forward)")
    p.add_argument("--firmware-mass", metavar="KG|robot|hover", default=None,
                   help="the onboard controller's mass (ctrlLee.mass or ctrlMel.mass): the "
                   "robot's own "
                   "(default), 'hover' (planned start thrust / g, the cable's share included) "
                   "or a number in kg")
    p.add_argument("--firmware-ki", type=float, default=None, metavar="K",
                   help="the onboard position integral gain ctrlLee.Kpos_I, 1/s^3 (firmware "
                   "default 0)")


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``simulate`` subcommand to ``subparsers`` (of ``argparse``)."""
    p = subparsers.add_parser(
        "simulate", help="closed-loop simulation of a plan (full dynamics, Lee control, "
        "optional cable-output feedback); writes DIR/sim/",
        description="Fly the plan in DIR on the full cable + quadrotor dynamics with a "
        "geometric (Lee) controller per robot; write DIR/sim/summary.json, trajectory.csv "
        "and figures.")
    p.add_argument("dir", metavar="DIR", help="plan directory written by 'cableplan solve'")
    add_run_options(p)
    p.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                   help="sample rate of trajectory.csv (default 100)")
    p.add_argument("--animate", action="store_true", help="also write animation.gif")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    p.set_defaults(func=cmd_simulate)
    return p
