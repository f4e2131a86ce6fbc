"""Cable parameter identification from recorded point positions (the paper's *Cable Parameter
Identification*; the command ``cableplan identify``, docs/cli.md).

Model.  The state is the positions and velocities of the inner points 2..n-1; the recorded
positions of the end points 1 and n are the inputs.  The dynamics are those of
:mod:`cableplan.model` (spring law eq. (1), viscous damping of each point's own velocity, gravity),
integrated with the 4th-order Runge-Kutta method, ``substeps`` steps per sample interval.  Inside
a step the end positions come from a cubic spline through the low-pass filtered end samples.  The
RK4 step is one CasADi Function, compiled to C with its adjoint (cached on disk), chained with
``mapaccum`` over the samples of a window and ``map``-ped (threads) over windows and over the
one-step predictions.  The unknowns, the homotopy cost and the windows are described in
:mod:`cableplan.identify.homotopy`.

Hessian.  ``exact``: forward differences of the exact adjoint gradient, one per coordinate of
(theta, one window's initial state), all windows perturbed at once; ``mixed``: exact in theta,
Gauss-Newton in the initial states; ``limited-memory``; ``ad`` (CasADi's own, uncompiled).

Data files may have NaN rows (dropouts), uneven time stamps (resampled onto a uniform grid) and
noise; unusable files raise :class:`~cableplan.errors.ProblemError`.  :func:`synthesize` makes
recorded-like data: the full cable integrated with both ends moved by hand-like smooth random
motions (sums of random sinusoids, seeded), DOP853 with tight tolerances, sampled, with Gaussian
noise.

Modules, in the order the data flows:

=================  ==============================================================================
``data``           DATA.csv reading/writing, the uniform grid (:func:`resample`)
``synthetic``      recorded-like data of a known cable (:func:`synthesize`)
``config``         the known part of the cable, from a ``cable:`` block
``prepare``        smoothed states, filtered inputs at the RK4 sub-times, weights, windows
``step``           the RK4 step as a (compiled) CasADi Function
``freerun``        the free-running simulation of the inner points (:func:`simulate_inner`)
``initial_guess``  the equation-error least-squares start
``homotopy``       the homotopy solve (:func:`identify`)
``hessian``        IPOPT's Hessian of the Lagrangian (``exact`` / ``mixed``)
``uncertainty``    standard errors (Gauss-Newton, Newey-West)
``results``        :class:`IdentificationResult` and RESULT.yaml
``plots``          RESULT.png
``cli``            ``cableplan identify`` and ``cableplan synth-data``
=================  ==============================================================================
"""
from __future__ import annotations

from .config import CableConfig, load_cable_config
from .data import IdentificationData, read_data, resample, write_data
from .defaults import DEFAULTS
from .freerun import simulate_inner
from .homotopy import identify
from .plots import plot_result
from .results import IdentificationResult, result_dict, write_result
from .synthetic import EndMotion, SyntheticRecord, hand_motion, synthesize

# private names of the former single module cableplan/identify.py, kept for tests and scripts
from . import initial_guess as _initial_guess, prepare as _prep, step as _stepm, synthetic as _syn

_synth_rhs = _syn._synth_rhs
_equation_error_guess = _initial_guess.equation_error_guess
_noise_level = _prep.noise_level
_prepare = _prep.prepare
_windows = _prep.window_starts
_STEPS = _stepm._STEPS
_step = _stepm.rk4_step
_q = _stepm.step_constants

__all__ = ["IdentificationData", "read_data", "write_data", "resample", "EndMotion",
           "hand_motion", "SyntheticRecord", "synthesize", "CableConfig", "load_cable_config",
           "identify", "IdentificationResult", "simulate_inner", "result_dict", "write_result",
           "plot_result", "DEFAULTS"]
