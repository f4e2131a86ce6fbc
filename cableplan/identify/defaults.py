"""Default options of :func:`cableplan.identify.identify` and of ``cableplan identify``.

Chosen by measurements on the paper's Table I cable (see results/identify_benchmark.md).
"""
from __future__ import annotations

__all__ = ["DEFAULTS"]

#: default options of :func:`cableplan.identify.identify`
DEFAULTS = dict(
    lambdas=(0.9, 0.5, 0.1, 0.01),
    window=0.5,
    substeps=2,
    damping="common",
    hessian="exact",
    input_cutoff="auto",
    sg_window=0.11,
    velocity_weight=0.0,
    aux_velocity_weight=0.01,
    length_weight=3.0,
    fit_initial_states=True,
    max_gap=0.1,
    max_iter=100,
    tol=1e-8,
    stage_tol=1e-5,
    threads=2,
    compile=True,
)
