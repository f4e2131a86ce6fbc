"""The planner: B-spline flat outputs optimized with CasADi/IPOPT."""
from .nlp import Planner, solve

__all__ = ["Planner", "solve"]
