"""Acceptance test of the identification (issue 6): 60 s at 100 Hz of the paper's Table I cable,
both ends moved by hand, 1 mm noise -> every stiffness within 5 %, the damping within 20 %, and the
mean position error of the fit per point (the paper reports < 0.02 m on its real data).
"""
from __future__ import annotations

import numpy as np
import pytest

from cableplan import identify as I
from cableplan.model import CableSystem

MASS = 1.16e-3
REST = np.array([0.1950, 0.1942, 0.1827, 0.1943, 0.1977])
STIFF = np.array([11.312, 5.411, 15.519, 7.008, 14.477])
DAMP = 0.002
TABLE1 = CableSystem(np.full(6, MASS), REST, STIFF, np.full(6, DAMP))

pytestmark = pytest.mark.slow


def _report(tag, res):
    ke = 100 * (res.stiffness / STIFF - 1)
    ce = 100 * (np.atleast_1d(res.damping) / DAMP - 1)
    print(f"\n{tag}: stiffness error % {np.round(ke, 2)}, damping error % {np.round(ce, 2)}, "
          f"mean position error per inner point mm {np.round(1e3 * res.fit_error, 3)}, "
          f"solve {res.solve_time_s:.1f} s")
    return ke, ce


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.extended),
                                  pytest.param(2, marks=pytest.mark.extended)])
def test_table1_60s_1mm(seed):
    rec = I.synthesize(TABLE1, duration=60.0, rate=100.0, noise=1e-3, seed=seed)
    res = I.identify(rec.to_data(), MASS, REST)
    ke, ce = _report(f"60 s, 1 mm, seed {seed}", res)
    assert res.success, res.status
    assert np.all(np.abs(ke) < 5.0)
    assert np.all(np.abs(ce) < 20.0)
    # the paper: < 0.02 m; 1 mm noise alone gives a mean |error| of 1.596 mm in 3D
    assert np.all(res.fit_error < 0.02)
    assert np.all(res.fit_error < 2.0e-3)


def test_table1_60s_damping_per_point():
    rec = I.synthesize(TABLE1, duration=60.0, rate=100.0, noise=1e-3, seed=0)
    res = I.identify(rec.to_data(), MASS, REST, damping="per_point")
    ke, ce = _report("60 s, 1 mm, damping per point", res)
    assert res.success and ce.shape == (4,)
    assert np.all(np.abs(ke) < 5.0) and np.all(np.abs(ce) < 20.0)


def test_table1_60s_noise_free_is_exact():
    """Without noise the method is consistent: every parameter to a fraction of a percent."""
    rec = I.synthesize(TABLE1, duration=60.0, rate=100.0, noise=0.0, seed=0)
    res = I.identify(rec.to_data(), MASS, REST)
    ke, ce = _report("60 s, noise-free", res)
    assert np.all(np.abs(ke) < 0.5) and np.all(np.abs(ce) < 0.5)
    assert np.all(res.fit_error < 1e-4)
