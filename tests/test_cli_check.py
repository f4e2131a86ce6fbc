"""``cableplan check`` (docs/cli.md): JSON keys, exit codes, one-line errors."""
from __future__ import annotations

import copy
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cableplan.cli import main

from test_problem import BASE, C1_FILE, mutate

ROOT = Path(__file__).resolve().parents[1]


def _bad_files(d: Path) -> dict:
    d.mkdir(parents=True, exist_ok=True)
    files = {}

    def put(name, data):
        p = d / f"{name}.yaml"
        p.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
        files[name] = p

    put("bad_yaml", "cable: [1, 2\nrobots: {\n")
    put("unknown_key", mutate([(("cable", "foo"), 1)]))
    put("robot_point", mutate([(("robots", 1, "point"), 7)]))
    put("not_flat", mutate([(("outputs",), {"points": [2, 4]})]))
    put("too_close", mutate([(("task", "start", "robots"),
                              {"cf1": [0.0, -0.05, 1.0], "cf2": [0.0, 0.05, 1.0]}),
                             (("constraints",), {"tension_min": 1e-3})]))
    return files


# bad inputs run in a fresh interpreter (the rest in-process through main(), same code path)
SUBPROCESS = ("robot_point", "too_close")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Run every CLI case at once (each is a fresh interpreter), collect the results."""
    d = tmp_path_factory.mktemp("cli")
    files = _bad_files(d)
    cmd = [sys.executable, "-m", "cableplan.cli", "check"]
    cases = {
        "json": cmd + [str(C1_FILE), "--json"],
        "bad_flag": cmd + [str(C1_FILE), "--bogus"],
        **{k: cmd + [str(p)] for k, p in files.items() if k in SUBPROCESS},
    }
    exe = shutil.which("cableplan")
    if exe:
        cases["script"] = [exe, "check", str(C1_FILE), "--json"]
    procs = {k: subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 cwd=d) for k, c in cases.items()}
    out = {}
    for k, p in procs.items():
        so, se = p.communicate(timeout=120)
        out[k] = (p.returncode, so, se)
    return out


def test_check_json(runs):
    rc, out, err = runs["json"]
    assert rc == 0, err
    info = json.loads(out)  # one JSON object
    assert info["class"] == "c"
    assert info["flat_outputs"] == {"points": [3, 4], "yaw": ["cf1", "cf2"]}
    assert info["derivative_order"] == 8
    # the start given by robots: the rest shape holds them where asked
    assert info["start"]["robots"] == {"cf1": [0.0, -0.2, 1.0], "cf2": [0.0, 0.2, 1.0]}
    assert len(info["start"]["points"]) == 6
    assert min(info["start"]["tensions_N"]) > 0


def test_check_text(capsys):
    assert main(["check", str(C1_FILE)]) == 0
    out = capsys.readouterr().out
    assert "(c)" in out and "[3, 4]" in out and "8" in out


def test_console_script(runs):
    if "script" not in runs:
        pytest.skip("no cableplan script on PATH")
    rc, out, err = runs["script"]
    assert rc == 0, err
    assert json.loads(out)["derivative_order"] == 8


@pytest.mark.parametrize("case,needle", [
    ("missing_file", "nope.yaml"),
    ("bad_flag", "--bogus"),
    ("bad_yaml", "YAML"),
    ("unknown_key", "cable.foo"),
    ("robot_point", "robots[1].point"),
    ("not_flat", "outputs.points"),
    ("too_close", "tension_min"),
])
def test_bad_input_exit_2_one_line(runs, tmp_path, capsys, case, needle):
    if case in runs:
        rc, out, err = runs[case]
    else:
        files = _bad_files(tmp_path)
        path = files.get(case, tmp_path / "nope.yaml")
        rc = main(["check", str(path)])
        cap = capsys.readouterr()
        out, err = cap.out, cap.err
    assert rc == 2, (rc, out, err)
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert needle in lines[0], lines[0]
    assert out == ""


def test_main_in_process(tmp_path, capsys):
    p = tmp_path / "ok.yaml"
    p.write_text(yaml.safe_dump(copy.deepcopy(BASE)))
    assert main(["check", str(p), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["flat_outputs"]["points"] == [3, 4]
    p.write_text(yaml.safe_dump(mutate([(("cable", "points"), 1)])))
    assert main(["check", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cable.points" in err
