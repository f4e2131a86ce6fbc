"""Closed-loop simulation: full cable + quadrotor dynamics, Lee control, output feedback.

Public entry points: :func:`simulate` -> :class:`SimResult`, :func:`write_sim`.  The reference
protocol and an analytic reference are in :mod:`cableplan.sim.reference`.
"""
from .control import Gains
from .dynamics import Dynamics
from .output import write_sim
from .reference import AnalyticReference
from .simulate import Feedback, InitialError, Limits, Noise, SimResult, Wind, simulate

__all__ = ["simulate", "write_sim", "SimResult", "Wind", "Noise", "InitialError", "Limits",
           "Feedback", "Gains", "Dynamics", "AnalyticReference"]
