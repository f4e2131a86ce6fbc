"""Problem files (docs/problem-format.md): loading and validation that names the key path."""
from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from cableplan import ProblemError
from cableplan.problem import load_problem, parse_problem

from conftest import TABLE1_REST, TABLE1_STIFF

ROOT = Path(__file__).resolve().parents[1]
C1_FILE = ROOT / "problems" / "c1_rest_to_rest.yaml"

BASE = {
    "name": "t",
    "cable": {"points": 6, "mass": 1.16e-3, "rest_length": list(TABLE1_REST),
              "stiffness": list(TABLE1_STIFF), "damping": 0.002},
    "robots": [{"name": "cf1", "point": 1, "mass": 0.032, "thrust_max": 0.6},
               {"name": "cf2", "point": 6, "mass": 0.032, "thrust_max": 0.6}],
    "task": {"duration": 6.0,
             "start": {"robots": {"cf1": [0.0, -0.2, 1.0], "cf2": [0.0, 0.2, 1.0]}},
             "goal": {"robots": {"cf1": [1.5, -0.2, 1.0], "cf2": [1.5, 0.2, 1.0]}}},
}


def write(tmp_path, data, name="p.yaml") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return p


def mutate(path_value):
    """Copy of BASE with ``path_value`` = [(path tuple, value or DELETE)] applied."""
    d = copy.deepcopy(BASE)
    for path, value in path_value:
        node = d
        for k in path[:-1]:
            node = node[k]
        if value is DELETE:
            del node[path[-1]]
        else:
            node[path[-1]] = value
    return d


DELETE = object()


def test_shipped_c1_problem_loads():
    """The paper's Table I cable with Crazyflies on both ends (other keys of the shipped file
    may be tuned; these are the paper's)."""
    prob = load_problem(C1_FILE)
    s = prob.system
    assert s.system_class == "c" and s.n == 6
    assert prob.outputs == (3, 4) and prob.flatmap.order == 8
    np.testing.assert_allclose(s.masses, 1.16e-3)
    np.testing.assert_allclose(s.rest_lengths, TABLE1_REST)
    np.testing.assert_allclose(s.stiffness, TABLE1_STIFF)
    np.testing.assert_allclose(s.damping, 0.002)
    assert s.gravity == 9.81
    assert [(r.name, r.point, r.mass) for r in s.robots] == [("cf1", 1, 0.032),
                                                            ("cf2", 6, 0.032)]
    raw = yaml.safe_load(C1_FILE.read_text())
    r1 = s.robot_at(1)
    assert r1.thrust_max == raw["robots"][0]["thrust_max"]
    assert r1.tilt_max == pytest.approx(math.radians(raw["robots"][0].get("tilt_max_deg", 45)))


@pytest.mark.parametrize("path", sorted((ROOT / "problems").glob("*.yaml")),
                         ids=lambda p: p.stem)
def test_every_shipped_problem_is_valid(path):
    from conftest import propagate_orders
    prob = load_problem(path)
    s = prob.system
    assert s.system_class in ("a", "b", "c")
    oracle = propagate_orders(s, prob.outputs)
    assert oracle is not None and prob.flatmap.order == oracle["torque"]
    assert len(prob.outputs) == len(s.robots)


def test_defaults_and_start_by_points(tmp_path):
    d = mutate([(("task", "start"), {"points": {3: [0.0, -0.0915, 0.5],
                                                4: [0.0, 0.0915, 0.5]}}),
                (("task", "duration"), {"min": 1.0, "max": 20.0})])
    prob = load_problem(write(tmp_path, d))
    assert set(prob.start["points"]) == {3, 4}
    np.testing.assert_allclose(prob.start["points"][4], [0.0, 0.0915, 0.5])
    assert prob.free_duration and prob.duration_bounds == (1.0, 20.0)
    r = prob.system.robot_at(6)
    assert r.tilt_max == pytest.approx(math.radians(45)) and r.thrust_min == 0.0
    assert prob.system.gravity == 9.81


def test_anchored_problem(tmp_path):
    d = mutate([(("cable", "points"), 7), (("cable", "rest_length"), 0.15),
                (("cable", "stiffness"), 10.0),
                (("cable", "anchor"), {"rest_length": 0.2, "stiffness": 10.0}),
                (("robots",), [{"name": "r4", "point": 4, "mass": 0.03, "thrust_max": 0.6},
                               {"name": "r7", "point": 7, "mass": 0.03, "thrust_max": 0.6}]),
                (("task", "start"), {"robots": {"r4": [0.4, 0, 0.5], "r7": [0.85, 0.1, 0.75]}}),
                (("task", "goal"), {"robots": {"r4": [0.4, 0, 0.6], "r7": [0.85, 0.1, 0.8]}})])
    prob = load_problem(write(tmp_path, d))
    assert prob.system.system_class == "a"
    assert prob.system.anchor.position == (0.0, 0.0, 0.0)
    assert prob.outputs == (1, 5) and prob.flatmap.order == 12
    np.testing.assert_allclose(prob.system.rest_lengths, [0.15] * 6)


def test_yaml_11_floats_accepted(tmp_path):
    text = """
name: floats
cable:
  points: 3
  mass: 2e-3
  rest_length: [1e-1, 1.5E-1]
  stiffness: 1e3
  damping: 5e-4
robots:
  - {name: a, point: 1, mass: 3.2e-2, thrust_max: 6e-1}
  - {name: b, point: 3, mass: 32e-3, thrust_max: 1e0, thrust_min: 5e-2}
task:
  duration: 6e0
  start: {robots: {a: [0, 0, 1], b: [0.3, 0, 1]}}
  goal: {robots: {a: [1e0, 0, 1], b: [1.3, 0, 1]}}
constraints:
  tension_min: 1e-3
"""
    # plain PyYAML (YAML 1.1) reads these as strings; the problem loader must not
    assert isinstance(yaml.safe_load("x: 2e-3")["x"], str)
    prob = load_problem(write(tmp_path, text))
    s = prob.system
    np.testing.assert_array_equal(s.masses, [2e-3] * 3)
    np.testing.assert_array_equal(s.rest_lengths, [0.1, 0.15])
    np.testing.assert_array_equal(s.stiffness, [1000.0, 1000.0])
    np.testing.assert_array_equal(s.damping, [5e-4] * 3)
    assert s.robot_at(1).mass == 0.032 and s.robot_at(3).mass == 0.032
    assert s.robot_at(1).thrust_max == 0.6 and s.robot_at(3).thrust_min == 0.05
    assert prob.duration == 6.0 and prob.tension_min == 1e-3
    np.testing.assert_array_equal(prob.goal["robots"]["a"], [1.0, 0.0, 1.0])


BAD = [
    # id, mutation, key path, a word of the explanation
    ("unknown_top", [(("colour",), "red")], "colour", "allowed"),
    ("unknown_cable", [(("cable", "foo"), 1)], "cable.foo", "allowed"),
    ("unknown_robot_key", [(("robots", 0, "colour"), 1)], "robots[0].colour", "allowed"),
    ("unknown_task_start", [(("task", "start", "foo"), 1)], "task.start.foo", "allowed"),
    ("unknown_constraint", [(("constraints",), {"tension": 1})], "constraints.tension",
     "allowed"),
    ("rest_length_size", [(("cable", "rest_length"), [0.2] * 4)], "cable.rest_length", "5"),
    ("stiffness_size", [(("cable", "stiffness"), [10.0] * 6)], "cable.stiffness", "5"),
    ("mass_size", [(("cable", "mass"), [1e-3] * 5)], "cable.mass", "6"),
    ("damping_size", [(("cable", "damping"), [1e-3] * 2)], "cable.damping", "6"),
    ("n_too_small", [(("cable", "points"), 1)], "cable.points", ">= 2"),
    ("n_not_int", [(("cable", "points"), 2.5)], "cable.points", "integer"),
    ("mass_zero", [(("cable", "mass"), 0)], "cable.mass", "> 0"),
    ("mass_negative", [(("cable", "mass"), -1e-3)], "cable.mass", "> 0"),
    ("mass_item_zero", [(("cable", "mass"), [1e-3, 1e-3, 0.0, 1e-3, 1e-3, 1e-3])],
     "cable.mass[2]", "> 0"),
    ("mass_string", [(("cable", "mass"), "heavy")], "cable.mass", "number"),
    ("stiffness_zero", [(("cable", "stiffness"), 0.0)], "cable.stiffness", "> 0"),
    ("stiffness_item_negative", [(("cable", "stiffness"), [10.0, -1.0, 10.0, 10.0, 10.0])],
     "cable.stiffness[1]", "> 0"),
    ("rest_length_zero", [(("cable", "rest_length"), 0)], "cable.rest_length", "> 0"),
    ("anchor_stiffness", [(("cable", "anchor"), {"rest_length": 0.2, "stiffness": 0})],
     "cable.anchor.stiffness", "> 0"),
    ("robot_point_missing", [(("robots", 1, "point"), 7)], "robots[1].point", "<= 6"),
    ("robot_point_zero", [(("robots", 1, "point"), 0)], "robots[1].point", ">= 1"),
    ("two_robots_one_point", [(("robots", 1, "point"), 1)], "robots[1].point", "cf1"),
    ("robot_mass", [(("robots", 1, "mass"), 0.0)], "robots[1].mass", "> 0"),
    ("robot_name_dup", [(("robots", 1, "name"), "cf1")], "robots[1].name", "unique"),
    ("robot_thrust_missing", [(("robots", 0, "thrust_max"), DELETE)], "robots[0].thrust_max",
     "required"),
    ("robot_inertia_shape", [(("robots", 0, "inertia"), [1e-5, 1e-5])], "robots[0].inertia",
     "3"),
    ("no_robots", [(("robots",), [])], "robots", "non-empty"),
    ("outputs_not_flat", [(("outputs",), {"points": [2, 4]})], "outputs.points", "flat"),
    ("outputs_no_point", [(("outputs",), {"points": [3, 9]})], "outputs.points[1]", "<= 6"),
    ("no_end_robot", [(("robots",), [{"name": "m", "point": 3, "mass": 0.03,
                                      "thrust_max": 0.6}])], "robots", "either end"),
    ("anchored_no_last_robot", [(("cable", "anchor"), {"rest_length": 0.2, "stiffness": 10}),
                                (("robots", 1, "point"), 3)], "robots", "last point"),
    ("start_missing_robot", [(("task", "start", "robots"), {"cf1": [0, 0, 1]})],
     "task.start.robots", "cf2"),
    ("start_unknown_robot", [(("task", "start", "robots", "cf3"), [0, 0, 1])],
     "task.start.robots.cf3", "robot name"),
    ("start_both", [(("task", "start", "points"), {3: [0, 0, 1], 4: [0, 0.2, 1]})],
     "task.start", "exactly one"),
    ("start_non_output_point", [(("task", "start"), {"points": {2: [0, 0, 1], 3: [0, 0, 1]}})],
     "task.start.points.2", "output"),
    ("start_vector_size", [(("task", "start", "robots", "cf1"), [0, 1])],
     "task.start.robots.cf1", "3"),
    ("duration_missing", [(("task", "duration"), DELETE)], "task.duration", "duration"),
    ("duration_negative", [(("task", "duration"), -1.0)], "task.duration", "> 0"),
    ("obstacle_type", [(("constraints",), {"obstacles": [{"type": "cone"}]})],
     "constraints.obstacles[0].type", "sphere"),
    ("gravity_string", [(("gravity",), "strong")], "gravity", "number"),
    ("stationary_negative", [(("solver",), {"stationary": -1e-3})], "solver.stationary",
     ">= 0"),
    ("cable_missing", [(("cable",), DELETE)], "cable", "required"),
]


@pytest.mark.parametrize("mut,key,word", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_validation_names_key_path(tmp_path, mut, key, word):
    path = write(tmp_path, mutate(mut))
    with pytest.raises(ProblemError) as exc:
        load_problem(path)
    e = exc.value
    assert e.key == key, f"key {e.key!r} for {str(e)!r}"
    msg = str(e)
    assert msg.startswith(key + ":"), msg
    assert word in msg, msg
    assert "\n" not in msg


def test_missing_file(tmp_path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ProblemError, match="nope.yaml"):
        load_problem(missing)


def test_bad_yaml(tmp_path):
    path = write(tmp_path, "cable: [1, 2\nrobots: {\n")
    with pytest.raises(ProblemError) as exc:
        load_problem(path)
    assert "YAML" in str(exc.value) and "line" in str(exc.value)


def test_top_level_not_a_mapping(tmp_path):
    with pytest.raises(ProblemError, match="mapping"):
        load_problem(write(tmp_path, "- 1\n- 2\n"))


def test_parse_problem_from_dict():
    prob = parse_problem(copy.deepcopy(BASE))
    assert prob.outputs == (3, 4)
    with pytest.raises(ProblemError) as exc:
        parse_problem(mutate([(("cable", "points"), "six")]))
    assert exc.value.key == "cable.points"
