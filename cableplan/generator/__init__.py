"""Seeded generator of provably feasible planning problems (``cableplan generate``).

``generate_problem(seed, family)`` draws a problem of class a, b or c (optionally with
obstacles on the straight path) and returns it as a SPEC dict together with a
:class:`Certificate`: a witness motion of the planner's own B-spline basis that meets every
limit on the dense check.  See :mod:`cableplan.generator.core` for what the certificate proves
and what it does not.
"""
from .core import (FAMILIES, SUITE, Certificate, GeneratedProblem, GenerationError,
                   generate_problem, problem_yaml, witness_plan)
from .witness import REQUIRED_MARGINS

__all__ = ["FAMILIES", "SUITE", "Certificate", "GeneratedProblem", "GenerationError",
           "generate_problem", "problem_yaml", "witness_plan", "REQUIRED_MARGINS"]
