"""The gcc cache (cableplan/compiled.py) on a tiny Function: compile, reuse, background,
failure, damaged library."""
from __future__ import annotations

import time

import casadi as ca
import numpy as np
import pytest

from cableplan import compiled


def _functions():
    x = ca.SX.sym("x", 3)
    return [ca.Function("tiny_sq", [x], [ca.sumsqr(x) + ca.sin(x[0])])]


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CABLEPLAN_CACHE", str(tmp_path))
    return tmp_path


def _wait(pred, timeout=120):
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout
        time.sleep(0.1)


def test_compile_then_reuse_without_building(cache):
    calls = []
    lib = compiled.compile_functions("t", _functions, key="tiny-v1", names=["tiny_sq"],
                                     on_compile=calls.append)
    assert calls and lib["library"].startswith(str(cache))
    x = np.array([0.3, -1.0, 2.0])
    assert float(lib["tiny_sq"](x)) == pytest.approx(x @ x + np.sin(0.3), rel=1e-14)

    def must_not_build():
        raise AssertionError("a cache hit must not build the Functions")

    compiled._LOADED.clear()
    again = compiled.compile_functions("t", must_not_build, key="tiny-v1", names=["tiny_sq"])
    assert again["library"] == lib["library"] and len(calls) == 1
    # another key is another library
    other = compiled.compile_functions("t", _functions, key="tiny-v2", names=["tiny_sq"])
    assert other["library"] != lib["library"]


def test_background_compile(cache, monkeypatch):
    monkeypatch.setenv("CABLEPLAN_BACKGROUND_COMPILE", "1")
    out = compiled.compile_functions("t", _functions, key="bg", names=["tiny_sq"], wait=False)
    assert out["pending"]
    lib = compiled.Path(out["library"])
    # the library appears (mv), then the shell removes its lock and build folder: wait for
    # both (under load the second step lags; asserting in between was a race)
    _wait(lambda: lib.is_file() and not compiled.building(lib)
          and sorted(p.name for p in cache.iterdir()) == [lib.name])
    assert not compiled.building(lib)
    done = compiled.compile_functions("t", _functions, key="bg", names=["tiny_sq"], wait=False)
    assert "pending" not in done and float(done["tiny_sq"]([1, 0, 0])) == pytest.approx(
        1 + np.sin(1.0))
    assert sorted(p.name for p in cache.iterdir()) == [out["library"].split("/")[-1]]


def test_background_compile_can_be_turned_off(cache, monkeypatch):
    """CABLEPLAN_BACKGROUND_COMPILE=0: wait=False starts no compiler (nothing appears in the
    cache, no lock), the caller stays on the virtual machine; a cached library is still used
    and wait=True still compiles."""
    monkeypatch.setenv("CABLEPLAN_BACKGROUND_COMPILE", "0")
    assert not compiled.background_allowed()
    out = compiled.compile_functions("t", _functions, key="off", names=["tiny_sq"], wait=False)
    assert out["pending"]
    time.sleep(1.0)
    assert list(cache.iterdir()) == [] and not compiled.building(compiled.Path(out["library"]))
    now = compiled.compile_functions("t", _functions, key="off", names=["tiny_sq"])
    assert now["library"] == out["library"]
    again = compiled.compile_functions("t", _functions, key="off", names=["tiny_sq"], wait=False)
    assert "pending" not in again and float(again["tiny_sq"]([1, 0, 0])) == pytest.approx(
        1 + np.sin(1.0))
    for v in ("1", "yes", ""):
        monkeypatch.setenv("CABLEPLAN_BACKGROUND_COMPILE", v)
        assert compiled.background_allowed()


def test_failed_background_compile_is_not_retried(cache, monkeypatch):
    monkeypatch.setenv("CABLEPLAN_BACKGROUND_COMPILE", "1")
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    out = compiled.compile_functions("t", _functions, key="fail", names=["tiny_sq"],
                                     wait=False)
    failed = compiled.Path(out["library"] + ".failed")
    _wait(failed.is_file)
    with pytest.raises(RuntimeError, match="failed"):
        compiled.compile_functions("t", _functions, key="fail", names=["tiny_sq"], wait=False)
    with pytest.raises(RuntimeError, match="false failed"):  # waiting shows gcc's own failure
        compiled.compile_functions("t", _functions, key="fail", names=["tiny_sq"])


def test_damaged_library_is_set_aside(cache):
    lib = compiled._path("t", "damaged")
    lib.parent.mkdir(parents=True, exist_ok=True)
    lib.write_bytes(b"not a shared object")
    with pytest.raises(RuntimeError):
        compiled.compile_functions("t", _functions, key="damaged", names=["tiny_sq"])
    assert not lib.exists() and lib.with_name(lib.name + ".bad").exists()
    ok = compiled.compile_functions("t", _functions, key="damaged", names=["tiny_sq"])
    assert float(ok["tiny_sq"]([0, 0, 0])) == 0.0
