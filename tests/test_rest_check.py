"""The front end's batched motion check decides as the state-by-state check does."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from cableplan.errors import EquilibriumError
from cableplan.planner.rest_check import RestChecker
from cableplan.problem import parse_problem, rest_positions

from test_frontend import C1_BLOCKED

PROB = parse_problem(C1_BLOCKED)
P0, P1 = rest_positions(PROB, PROB.start), rest_positions(PROB, PROB.goal)
R0, R1 = P0[[0, 5]], P1[[0, 5]]


@settings(max_examples=25, deadline=None)
@given(u=st.floats(0.0, 1.0), v=st.floats(0.0, 1.0), lift=st.floats(-0.2, 0.5),
       spread=st.floats(-0.1, 0.15), n=st.integers(1, 40))
def test_motion_valid_is_every_state_valid(u, v, lift, spread, n):
    """A motion between two configurations along (and above, below, wider or narrower than)
    the blocked straight route: valid exactly when each of its n states is valid on its own,
    decided by a fresh checker (statics from the sagging line, one state at a time)."""
    wide = np.array([[0.0, -spread, 0.0], [0.0, spread, 0.0]])
    A = R0 + u * (R1 - R0) + wide
    B = R0 + v * (R1 - R0) + [0.0, 0.0, lift]
    batched = RestChecker(PROB, 1.0)
    if not batched.valid(A):
        return  # a motion starts at a valid state (OMPL's and shortcut's use)
    ref = RestChecker(PROB, 1.0)
    states = [A + (B - A) * (k / n) for k in range(1, n + 1)]
    names = [r.name for r in PROB.system.robots]

    def alone(R):
        try:
            P = ref.statics.solve(dict(zip(names, R)))  # cold, from the sagging line
        except EquilibriumError:
            return False
        return ref.worst(P)[0] <= 0.0

    expected = all(alone(R) for R in states)
    assert batched.motion_valid(A, B, n) == expected
    # decided states are remembered: asking again gives the same answer from memory
    calls = batched.calls
    assert batched.motion_valid(A, B, n) == expected
    if expected:
        assert batched.calls == calls


def test_a_blocked_motion_stops_at_its_first_bad_chunk():
    """Start to goal, both valid, straight through the sphere: invalid, and the states beyond
    the first chunk that breaks a limit are not solved."""
    chk = RestChecker(PROB, 1.0)
    assert chk.valid(R0) and chk.valid(R1)
    calls, n = chk.calls, 160  # 1 cm steps
    assert not chk.motion_valid(R0, R1, n)
    assert chk.calls - calls < 0.75 * n
