"""The ``cableplan generate`` subcommand.

``cableplan generate --family F --seed S --out problem.yaml [--certificate cert.json]`` writes a
seeded, provably feasible problem (see :mod:`cableplan.generator.core`).  Wire it in with
``register(subparsers)``, as ``cableplan.sim.cli.register``.

Exit codes: 0 written; 2 bad input (one line naming the flag); 3 no problem found for this
seed within ``--max-attempts`` draws.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..errors import ProblemError
from .core import ALL_FAMILIES, GenerationError, generate_problem, problem_yaml

__all__ = ["register", "cmd_generate"]


def _target(path: str, flag: str) -> Path:
    p = Path(path)
    if p.is_dir():
        raise ProblemError(flag, "a file path (it is a directory)", path)
    if p.parent.exists() and not p.parent.is_dir():
        raise ProblemError(flag, "a path whose parent is a directory", path)
    return p


def cmd_generate(args) -> int:
    """Generate, write the YAML (and the certificate), print one summary line."""
    from ..export.files import atomic_write_text
    if args.seed < 0:
        raise ProblemError("--seed", "an integer >= 0", args.seed)
    if args.max_attempts < 1:
        raise ProblemError("--max-attempts", "an integer >= 1", args.max_attempts)
    out = _target(args.out, "--out")
    cert_path = _target(args.certificate, "--certificate") if args.certificate else None
    try:
        problem, cert = generate_problem(args.seed, args.family,
                                         max_attempts=args.max_attempts,
                                         segments=args.segments)
    except GenerationError as exc:
        print(f"cableplan: no problem generated: {exc}", file=sys.stderr)
        return 3
    try:
        atomic_write_text(out, problem_yaml(problem, cert))
        if cert_path is not None:
            atomic_write_text(cert_path, json.dumps(cert.to_dict(), indent=1) + "\n")
    except OSError as exc:
        raise ProblemError("--out" if cert_path is None else "--out/--certificate",
                           f"a writable path ({exc.strerror})", str(exc.filename)) from None
    if not args.quiet:
        det = (f", detour {cert.detour['direction']}" if cert.detour else "")
        print(f"wrote {out}: class ({cert.system_class}), n={cert.n}, robots "
              f"{', '.join(f'{k}@{v}' for k, v in cert.robots.items())}, order "
              f"{cert.derivative_order}, {len(problem['constraints'].get('obstacles', []))} "
              f"obstacle(s), duration {cert.duration_s:g} s (witness passes the dense check; "
              f"shortest passing {cert.shortest_passing_duration_s:.2f} s{det})")
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``generate`` subcommand to ``subparsers`` (of ``argparse``)."""
    p = subparsers.add_parser(
        "generate", help="write a seeded, provably feasible planning problem",
        description="Draw a planning problem of a family (class a, b or c, optionally with "
        "obstacles on the straight path) from a seed, build a witness motion that meets every "
        "limit on the dense check, and write the problem (without the witness).")
    p.add_argument("--family", required=True, choices=ALL_FAMILIES,
                   help="a (anchored), b (free end), c (both ends held), *_obstacle, or "
                        "suite (any class, 0-3 obstacles, n up to 12, up to 4 robots)")
    p.add_argument("--seed", required=True, type=int, help="integer >= 0")
    p.add_argument("--out", required=True, metavar="PROBLEM.yaml", help="problem file to write")
    p.add_argument("--certificate", metavar="CERT.json",
                   help="also write the certificate (witness, dense checks, margins)")
    p.add_argument("--segments", choices=("auto", "default"), default="auto",
                   help="auto: write solver.segments when the default B-spline basis cannot "
                   "hold the witness; default: never (draw again instead)")
    p.add_argument("--max-attempts", type=int, default=60, metavar="N",
                   help="draws before giving up (default 60)")
    p.add_argument("--quiet", action="store_true", help="no summary line")
    p.set_defaults(func=cmd_generate)
    return p
