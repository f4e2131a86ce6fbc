"""The per-instant Function's cache (cableplan.planner.instant): one build per structure.

The cached Function must be the Function the flatness map builds for the problem at hand,
whatever its numbers (they are all inputs), and a change of structure must never hit another
structure's entry.  Checked against a fresh build of the edited problem at random inputs.
"""
from __future__ import annotations

import copy
import logging

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cableplan.planner import Planner, instant
from cableplan.planner.constraints import FAMILIES
from cableplan.problem import parse_problem

BASE = {
    "name": "cache", "cable": {"points": 5, "mass": 0.002, "rest_length": 0.2,
                               "stiffness": 10.0, "damping": 0.002},
    "robots": [
        {"name": "cf1", "point": 1, "mass": 0.032, "thrust_max": 0.6, "body_rate_max": 8.0},
        {"name": "cf2", "point": 5, "mass": 0.032, "thrust_max": 0.6}],
    "task": {"duration": 4.0,
             "start": {"robots": {"cf1": [0.0, -0.35, 1.0], "cf2": [0.0, 0.35, 1.0]}},
             "goal": {"robots": {"cf1": [1.0, -0.35, 1.0], "cf2": [1.0, 0.35, 1.0]}}},
    "constraints": {"tension_min": 0.001, "floor": 0.0, "robot_separation_min": 0.2,
                    "obstacles": [
                        {"type": "sphere", "center": [0.5, 0.0, 0.2], "radius": 0.1},
                        {"type": "cylinder", "center": [0.5, 0.8], "radius": 0.05,
                         "z": [0.0, 0.5]},
                        {"type": "box", "min": [0.4, -1.0, 0.0], "max": [0.6, -0.8, 0.3]}]},
    "solver": {"segments": 12, "compile": False},
}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CABLEPLAN_CACHE", str(tmp_path))
    monkeypatch.delenv("CABLEPLAN_INSTANT_CACHE", raising=False)
    monkeypatch.setattr(instant, "_MEMORY", {})
    return tmp_path


def _families(problem):
    return [c for c in (f(problem) for f in FAMILIES) if c.active]


def _problem(edit=None):
    d = copy.deepcopy(BASE)
    if edit:
        edit(d)
    return parse_problem(d)


def _same_function(f, g, rng, trials=3):
    """f and g agree at random inputs (every output)."""
    assert [f.size_in(i) for i in range(4)] == [g.size_in(i) for i in range(4)]
    for _ in range(trials):
        args = [rng.normal(scale=0.3, size=f.size_in(i)) for i in range(4)]
        args[0] = args[0] + 1.0
        args[1] = np.array([[0.5]])
        args[3] = np.abs(args[3]) + 0.1  # numbers: masses, stiffness, ... positive
        for a, b in zip(f(*args), g(*args)):
            a, b = np.asarray(a), np.asarray(b)
            assert np.allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True)


def test_a_second_planner_loads_the_function_and_builds_the_same_nlp(cache):
    p = _problem()
    first = Planner(p)
    assert first.instant_source == "built"
    assert len(list(cache.glob("instant_*[0-9a-f].casadi"))) == 1
    assert len(list(cache.glob("instant_*_jerk.casadi"))) == 1
    instant._MEMORY.clear()
    second = Planner(p)
    assert second.instant_source == "disk"
    third = Planner(p)
    assert third.instant_source == "memory"
    assert second.inst.serialize() == first.inst.serialize()
    assert np.array_equal(second.lbg, first.lbg) and np.array_equal(second.ubg, first.ubg)
    assert second.row_family == first.row_family and np.array_equal(second.theta, first.theta)


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mass=st.floats(0.0005, 0.01), stiff=st.floats(2.0, 40.0), rest=st.floats(0.12, 0.3),
       tmax=st.floats(0.4, 1.2), brate=st.floats(2.0, 20.0), radius=st.floats(0.02, 0.3),
       shift=st.floats(-0.5, 0.5), tmin=st.floats(0.0005, 0.05), sep=st.floats(0.1, 0.3),
       floor=st.floats(-0.5, 0.5), clearance=st.floats(0.0, 0.1))
def test_numbers_share_the_entry_and_the_entry_is_their_function(cache, mass, stiff, rest, tmax,
                                                                 brate, radius, shift, tmin,
                                                                 sep, floor, clearance):
    """Edited numbers: the same key, and the cached Function with the edited problem's
    theta is what a fresh build of the edited problem computes; the bounds are the edited
    problem's limits."""
    base = _problem()
    key = instant.instant_key(base, _families(base))
    instant.instant_function(base, _families(base))

    def edit(d):
        d["cable"].update(mass=mass, stiffness=stiff, rest_length=rest)
        d["robots"][0].update(thrust_max=tmax, body_rate_max=brate)
        d["robots"][1]["thrust_max"] = tmax * 1.1
        obs = d["constraints"]["obstacles"]
        obs[0]["radius"] = radius
        obs[1]["center"] = [0.5 + shift, 0.8]
        obs[2]["max"] = [0.6 + abs(shift), -0.8, 0.3]
        d["constraints"].update(tension_min=tmin, robot_separation_min=sep, floor=floor,
                                clearance={"robot": clearance, "cable": clearance / 2})
    p = _problem(edit)
    fams = _families(p)
    assert instant.instant_key(p, fams) == key
    cached = instant.instant_function(p, fams)
    assert cached.source == "memory"
    fresh, counts, _ = instant.build(p, fams)
    assert cached.counts == counts
    _same_function(cached.function, fresh, np.random.default_rng(0))
    pl = Planner(p)
    assert pl.instant_source == "memory"
    # the bounds come from the edited limits, the numbers from the edited problem
    fam = np.array(pl.row_family)
    assert np.allclose(pl.instant_rows[0][fam == "tension"], tmin * 1.02 + 1e-5)
    assert np.allclose(pl.instant_rows[0][fam == "floor"], floor + 1e-3)
    assert np.isclose(pl.instant_rows[1][fam == "thrust"][0], tmax - 0.005 * tmax)
    assert np.isclose(pl.instant_rows[1][fam == "body_rate"][0], np.hypot(brate * 0.99, 1.0))
    off, size = pl.param_offsets["collision"]
    assert np.allclose(pl.theta[off:off + size], fams[[c.family for c in fams].index(
        "collision")].params())


def _edits():
    def obstacle_type(d):
        d["constraints"]["obstacles"][0] = {"type": "box", "min": [0.4, -0.1, 0.1],
                                            "max": [0.6, 0.1, 0.3]}

    def obstacle_order(d):  # the same numbers in theta (4 + 5 + 6), another layout
        obs = d["constraints"]["obstacles"]
        obs[0], obs[1] = obs[1], obs[0]

    def fewer_obstacles(d):
        d["constraints"]["obstacles"].pop()

    def no_body_rate(d):
        del d["robots"][0]["body_rate_max"]

    def body_rate_elsewhere(d):
        del d["robots"][0]["body_rate_max"]
        d["robots"][1]["body_rate_max"] = 8.0

    def no_floor(d):
        del d["constraints"]["floor"]

    def no_separation(d):
        del d["constraints"]["robot_separation_min"]

    def robot_moved(d):
        d["robots"][1]["point"] = 4

    def more_points(d):
        d["cable"]["points"] = 6
        d["robots"][1]["point"] = 6

    def outputs(d):
        d["outputs"] = {"points": [3, 4]}  # the default is [2, 3], the same order

    return [obstacle_type, obstacle_order, fewer_obstacles, no_body_rate, body_rate_elsewhere, no_floor,
            no_separation, robot_moved, more_points, outputs]


@pytest.mark.parametrize("edit", _edits(), ids=lambda f: f.__name__)
def test_a_change_of_structure_never_hits_another_entry(cache, edit):
    base = _problem()
    p = _problem(edit)
    assert instant.instant_key(p, _families(p)) != instant.instant_key(base, _families(base))
    instant.instant_function(base, _families(base))
    got = instant.instant_function(p, _families(p))
    assert got.source == "built"
    fresh, counts, _ = instant.build(p, _families(p))
    assert got.counts == counts
    _same_function(got.function, fresh, np.random.default_rng(1))


def test_a_change_of_the_code_changes_the_key(cache, monkeypatch):
    p = _problem()
    key = instant.instant_key(p, _families(p))
    monkeypatch.setattr(instant, "_SOURCE_DIGEST", "another source")
    assert instant.instant_key(p, _families(p)) != key


@pytest.mark.parametrize("damage", [b"", b"counts 1 2\nnot a function", b"\x00\xff garbage"])
def test_a_damaged_entry_is_rebuilt(cache, caplog, damage):
    p = _problem()
    fams = _families(p)
    good = instant.instant_function(p, fams)
    path = cache / f"instant_{good.key}.casadi"
    path.write_bytes(damage)
    instant._MEMORY.clear()
    with caplog.at_level(logging.WARNING, logger="cableplan"):
        again = instant.instant_function(p, fams)
    assert again.source == "built" and "unusable" in caplog.text
    assert again.function.serialize() == good.function.serialize()
    instant._MEMORY.clear()
    assert instant.instant_function(p, fams).source == "disk"  # the entry was written again


def test_the_disk_cache_can_be_turned_off(cache, monkeypatch):
    monkeypatch.setenv("CABLEPLAN_INSTANT_CACHE", "0")
    p = _problem()
    assert instant.instant_function(p, _families(p)).source == "built"
    assert not list(cache.iterdir())
    instant._MEMORY.clear()
    assert instant.instant_function(p, _families(p)).source == "built"


def test_every_family_declares_its_structure_and_its_bounds(cache):
    """A family added without structure() or bounds() cannot be cached by mistake."""
    p = _problem()
    for c in _families(p):
        assert isinstance(c.structure(), tuple)
        lo, hi = c.bounds()
        assert len(lo) == len(hi) > 0
    from cableplan.planner.constraints.base import Constraint
    with pytest.raises(NotImplementedError):
        Constraint(p).structure()
    with pytest.raises(NotImplementedError):
        Constraint(p).bounds()
