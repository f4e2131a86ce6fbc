"""The repository documents itself: docs/problem-format.md and docs/cli.md cannot rot.

- every ```yaml example of docs/problem-format.md is a problem file that ``cableplan check``
  accepts, and together the examples reach every ``_keys`` call of the parser, so every key the
  parser accepts is in a table of the page;
- every option (and every choice of an option) of every subcommand is in its section of
  docs/cli.md;
- ``cableplan --version`` / ``python -m cableplan``;
- no file points outside the repository and every relative link of the Markdown files resolves.
"""
from __future__ import annotations

import ast
import contextlib
import importlib.metadata
import inspect
import io
import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from cableplan import cli, problem
from cableplan.identify import load_cable_config

ROOT = Path(__file__).resolve().parents[1]
PROBLEM_DOC = ROOT / "docs" / "problem-format.md"
CLI_DOC = ROOT / "docs" / "cli.md"


def yaml_blocks(path: Path) -> list[str]:
    return re.findall(r"^```yaml\n(.*?)^```", path.read_text(), re.S | re.M)


def run_main(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(argv)
        except SystemExit as exc:  # argparse (--help, --version, usage errors)
            code = exc.code
    return code, out.getvalue(), err.getvalue()


# -- docs/problem-format.md ------------------------------------------------------------------
EXAMPLES = yaml_blocks(PROBLEM_DOC)


def test_the_problem_format_page_has_its_examples():
    # one per class, start by points, waypoints, every path type, obstacles, free duration
    assert len(EXAMPLES) >= 12


@pytest.mark.parametrize("index", range(len(EXAMPLES)))
def test_every_problem_example_passes_check(tmp_path, index):
    f = tmp_path / f"example{index}.yaml"
    f.write_text(EXAMPLES[index])
    code, out, err = run_main(["check", str(f), "--json"])
    assert code == 0, (err, EXAMPLES[index])
    info = json.loads(out)
    assert info["class"] in ("a", "b", "c") and info["start"] is not None


def _keys_call_lines() -> set[int]:
    """Line numbers (in problem.py) of every call of problem._keys."""
    tree = ast.parse(inspect.getsource(problem))
    return {n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call)
            and isinstance(n.func, ast.Name) and n.func.id == "_keys"}


def test_every_key_the_parser_accepts_is_documented(monkeypatch):
    """Parse every example while recording each (key path, allowed keys) that problem._keys
    checks; every call site must be reached, and every allowed key must be in the page as
    `path.key` (indices written as [])."""
    import yaml
    seen, lines = {}, set()
    real = problem._keys

    def recording(d, key, allowed, required=()):
        lines.add(inspect.currentframe().f_back.f_lineno)
        seen.setdefault(re.sub(r"\[\d+\]", "[]", key), set()).update(allowed)
        return real(d, key, allowed, required)

    monkeypatch.setattr(problem, "_keys", recording)
    types = {"path": set(), "obstacle": set()}
    for text in EXAMPLES:
        data = yaml.load(text, Loader=problem._Loader)
        problem.parse_problem(data, source="example.yaml")
        if data["task"].get("path"):
            types["path"].add(data["task"]["path"]["type"])
        for ob in (data.get("constraints") or {}).get("obstacles") or []:
            types["obstacle"].add(ob["type"])
    assert lines == _keys_call_lines(), "a block of the parser no example reaches"
    assert types["path"] == set(problem.PATH_TYPES)
    assert types["obstacle"] == {"sphere", "cylinder", "box"}
    doc = PROBLEM_DOC.read_text()
    missing = sorted(f"{p}.{k}" if p else k for p, keys in seen.items() for k in keys
                     if f"`{p}.{k}`" not in doc and not (p == "" and f"`{k}`" in doc))
    assert not missing, f"keys accepted by cableplan/problem.py but not in the page: {missing}"


def test_the_identification_config_example_is_accepted(tmp_path):
    blocks = yaml_blocks(CLI_DOC)
    assert blocks
    for i, text in enumerate(blocks):
        f = tmp_path / f"cable{i}.yaml"
        f.write_text(text)
        cfg = load_cable_config(f, require_all=False)
        assert cfg.n >= 3


# -- docs/cli.md -----------------------------------------------------------------------------
def _subparsers():
    p = cli.build_parser()
    action = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction")
    return p, action.choices


def _section(doc: str, command: str) -> str:
    m = re.search(rf"^## `cableplan {re.escape(command)}`\n(.*?)(?=^## |\Z)", doc, re.S | re.M)
    assert m, f"docs/cli.md has no section '## `cableplan {command}`'"
    return m.group(1)


def test_every_cli_option_is_documented():
    doc = CLI_DOC.read_text()
    top, commands = _subparsers()
    assert "`--version`" in doc or "[--version]" in doc
    assert len(commands) >= 6
    missing = []
    for name, sub in commands.items():
        sec = _section(doc, name)
        for a in sub._actions:
            for opt in a.option_strings:
                if opt in ("-h", "--help"):
                    continue
                if f"`{opt}" not in sec:
                    missing.append(f"{name} {opt}")
            for choice in a.choices or ():
                if f"`{choice}`" not in sec:
                    missing.append(f"{name} {'/'.join(a.option_strings)} {choice}")
    assert not missing, f"not in docs/cli.md: {missing}"


def test_every_documented_option_exists():
    """The other direction: an option in a command's table is one argparse knows."""
    doc = CLI_DOC.read_text()
    _, commands = _subparsers()
    for name, sub in commands.items():
        known = {o for a in sub._actions for o in a.option_strings}
        rows = re.findall(r"^\| `(--[a-z0-9-]+)", _section(doc, name), re.M)
        assert rows, name
        assert set(rows) <= known, (name, set(rows) - known)



def test_every_summary_json_key_is_documented():
    """The keys summary_dict writes (whatever the plan: they do not depend on its numbers)."""
    from types import SimpleNamespace

    from cableplan.export.writer import summary_dict
    plan = SimpleNamespace(info={}, duration=1.0,
                           flatmap=SimpleNamespace(outputs=(3, 4), order=8),
                           system=SimpleNamespace(robots=[], system_class="c"))
    keys = set(summary_dict(plan, exports={"rate_hz": 100.0})) | {"wall_time_s"}
    sec = re.search(r"^### `summary.json`\n(.*?)(?=^#)", CLI_DOC.read_text(), re.S | re.M)
    assert sec
    missing = sorted(k for k in keys if f"| `{k}` |" not in sec.group(1))
    assert not missing, f"summary.json keys not in docs/cli.md: {missing}"


def _table_cells(section: str) -> set[str]:
    """Every comma-separated name in the backticked first cells of a section's table rows."""
    cells = re.findall(r"^\| `([^`|]+)` \|", section, re.M)
    return {c.strip() for cell in cells for c in cell.split(",")}


def _subsection(doc: str, heading: str) -> str:
    m = re.search(rf"^#+ {re.escape(heading)}\n(.*?)(?=^#|\Z)", doc, re.S | re.M)
    assert m, f"docs/cli.md has no heading {heading!r}"
    return m.group(1)


def test_every_robot_csv_column_is_documented():
    from cableplan.export.csv import ROBOT_COLUMNS
    cells = _table_cells(_subsection(CLI_DOC.read_text(), "`robots/NAME.csv`"))
    missing = [c for c in ROBOT_COLUMNS if c not in cells]
    assert not missing, f"robots/NAME.csv columns not in docs/cli.md: {missing}"


def test_every_environment_variable_is_documented():
    """Every CABLEPLAN_* name the package reads is a row of the environment table."""
    names = set()
    for f in (ROOT / "cableplan").rglob("*.py"):
        names |= set(re.findall(r"\bCABLEPLAN_[A-Z][A-Z0-9_]*", f.read_text()))
    assert "CABLEPLAN_SIM_COMPILE" in names and "CABLEPLAN_CACHE" in names
    sec = re.search(r"^## Environment variables\n(.*?)(?=^## |\Z)", CLI_DOC.read_text(),
                    re.S | re.M)
    assert sec, "docs/cli.md has no section '## Environment variables'"
    missing = sorted(n for n in names if f"| `{n}` |" not in sec.group(1))
    assert not missing, f"environment variables not in docs/cli.md: {missing}"


@pytest.fixture(scope="module")
def sim_runs(tmp_path_factory):
    """A short real ``simulate`` and ``montecarlo`` of a plan: what they write, read back."""
    from cableplan.plan import load_plan
    from test_sim_output import _make_plan_dir
    d, _ = _make_plan_dir(tmp_path_factory.mktemp("docs_sim"), duration=1.0, dx=0.2)
    for argv in (["simulate", str(d), "--t-end", "0.2", "--no-plots", "--quiet"],
                 ["montecarlo", str(d), "--samples", "2", "--workers", "1", "--t-end", "0.2",
                  "--no-plots", "--quiet"]):
        code, _, err = run_main(argv)
        assert code == 0, err
    with open(d / "sim" / "trajectory.csv") as f:
        traj = f.readline().strip().split(",")
    with open(d / "montecarlo" / "samples.csv") as f:
        samples = f.readline().strip().split(",")
    robots = [r.name for r in load_plan(d).system.robots]
    return {"sim": json.loads((d / "sim" / "summary.json").read_text()), "traj": traj,
            "mc": json.loads((d / "montecarlo" / "summary.json").read_text()),
            "samples": samples, "robots": robots}


def test_every_sim_summary_key_is_documented(sim_runs):
    """The keys (and the settings' keys) of a real sim/summary.json are rows of its tables."""
    sec = _subsection(CLI_DOC.read_text(), "`sim/summary.json`")
    top, _, settings = sec.partition("\n`settings`:\n")
    assert settings, "no `settings`: table under sim/summary.json"
    s = sim_runs["sim"]
    missing = sorted(k for k in s if f"| `{k}` |" not in top)
    missing += sorted(f"settings.{k}" for k in s["settings"] if f"| `{k}` |" not in settings)
    assert not missing, f"sim/summary.json keys not in docs/cli.md: {missing}"


def test_every_trajectory_column_is_documented(sim_runs):
    """Each column of a real trajectory.csv, robot names written NAME and numbers generic."""
    cells = _table_cells(_subsection(CLI_DOC.read_text(), "`trajectory.csv`"))
    names = sorted(sim_runs["robots"], key=len, reverse=True)
    missing = []
    for col in sim_runs["traj"]:
        g = col
        for nm in names:
            if g.startswith(nm + "_"):
                g = "NAME" + g[len(nm):]
                break
        g = re.sub(r"^ref_p\d+_", "ref_pQ_", g)
        g = re.sub(r"^p\d+_", "p1_", g)
        g = re.sub(r"^tension_[1-9]\d*$", "tension_1", g)
        if g not in cells:
            missing.append(col)
    assert not missing, f"trajectory.csv columns not in docs/cli.md: {missing}"


def test_every_montecarlo_summary_key_and_column_is_documented(sim_runs):
    """The keys of a real montecarlo/summary.json (its settings' and simulate options' keys in
    the settings row) and the columns of its samples.csv are in their tables."""
    from cableplan.sim.montecarlo import SPREAD_KEYS
    doc = CLI_DOC.read_text()
    sec = _subsection(doc, "`montecarlo/summary.json`")
    s = sim_runs["mc"]
    missing = sorted(k for k in s if f"| `{k}` |" not in sec)
    row = re.search(r"^\| `settings` \|.*$", sec, re.M)
    assert row
    nested = set(s["settings"]) | set(s["settings"]["simulate_options"])
    missing += sorted(f"settings.{k}" for k in nested if f"`{k}`" not in row.group(0))
    cells = _table_cells(_subsection(doc, "`samples.csv`"))
    for col in sim_runs["samples"]:
        key, _, idx = col.rpartition("_")
        g = f"{key}_1" if key in SPREAD_KEYS and idx.isdigit() else col
        if g not in cells:
            missing.append(f"samples.csv {col}")
    assert not missing, f"montecarlo keys/columns not in docs/cli.md: {missing}"


# -- --version, python -m cableplan ----------------------------------------------------------
def test_version_comes_from_the_package_metadata():
    import cableplan
    meta = importlib.metadata.version("cableplan")
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert meta == declared == cableplan.__version__
    code, out, _ = run_main(["--version"])
    assert code == 0 and out.strip() == f"cableplan {meta}"


def test_python_dash_m_cableplan(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "cableplan", "--version"], capture_output=True,
                       text=True, cwd=tmp_path, env=env, timeout=120)
    assert r.returncode == 0 and r.stdout.strip().startswith("cableplan ")
    r = subprocess.run([sys.executable, "-m", "cableplan", "check", "missing.yaml"],
                       capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "missing.yaml" in r.stderr


# -- the repository stands on its own --------------------------------------------------------
_SKIP_DIRS = {".git", "__pycache__", ".hypothesis", ".pytest_cache", "out", "build", "dist"}
_TEXT = {".py", ".md", ".yaml", ".yml", ".toml", ".txt", ".cfg", ".ini", ".sh", ".json", ""}


def _repo_text_files():
    for dirpath, dirnames, filenames in os.walk(ROOT):
        dirnames[:] = [d for d in dirnames if d not in _SKIP_DIRS and not d.endswith(".egg-info")]
        for f in filenames:
            if f in _SKIP_DIRS:  # a worktree's .git is a file
                continue
            p = Path(dirpath) / f
            if p.suffix in _TEXT and p.stat().st_size < 2_000_000:
                yield p


def test_nothing_points_outside_the_repository():
    outside = ["../" + "shared", "shared" + "/seed", "shared" + "/SPEC", "/" + "work/"]
    bad = []
    for p in _repo_text_files():
        try:
            text = p.read_text()
        except UnicodeDecodeError:
            continue
        bad += [f"{p.relative_to(ROOT)}: {s}" for s in outside if s in text]
    assert not bad


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    s = heading.strip().lower()
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def test_relative_links_of_the_markdown_files_resolve():
    files = [ROOT / "README.md", ROOT / "CONTRIBUTING.md", *sorted((ROOT / "docs").glob("*.md"))]
    broken = []
    for md in files:
        text = md.read_text()
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+://", target):
                continue
            path, _, anchor = target.partition("#")
            dest = (md.parent / path) if path else md
            if not dest.exists():
                broken.append(f"{md.name}: {target}")
                continue
            if anchor and dest.suffix == ".md":
                heads = re.findall(r"^#+ (.*)$", dest.read_text(), re.M)
                if anchor not in {_slug(h) for h in heads}:
                    broken.append(f"{md.name}: {target} (no such heading)")
    assert not broken
