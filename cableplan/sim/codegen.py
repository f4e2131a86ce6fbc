"""The simulator's chunk functions compiled to C once and cached (:mod:`cableplan.compiled`).

A chunk (hundreds of control steps accumulated by CasADi's ``mapaccum``) runs about twice as
fast generated to C and compiled with gcc as in CasADi's virtual machine (c1: ~7 us against
~14 us per 1 ms step on this machine; ``scripts/bench_sim.py``).  The true cable's numbers are
an *input* of the generated code (:meth:`~cableplan.sim.dynamics.Dynamics.cable_values`), so
one library serves every true cable of a topology: a Monte-Carlo sweep compiles once.

The cache key is a hash of the simulator's source files and of a description of everything
the builder bakes into the code (topology, robots, gains, planning model, step sizes); a hit
costs neither building the CasADi graph nor generating its code.  Without a C compiler, with
``CABLEPLAN_SIM_COMPILE=0``, or when gcc fails, the functions run in CasADi's virtual machine
(same numbers to rounding, slower).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
from pathlib import Path

import numpy as np

__all__ = ["compiled_function", "describe", "compile_enabled"]

log = logging.getLogger("cableplan")

_MEMO: dict = {}
_SOURCES: str | None = None
# the modules whose code ends up in the generated C (a change in any invalidates the cache)
_MODULES = ("sim/dynamics.py", "sim/control.py", "sim/loop.py", "sim/feedback.py",
            "sim/guard.py", "sim/firmware.py", "sim/mellinger.py", "sim/onboard.py",
            "sim/codegen.py",
            "flatness.py", "jets.py")


def compile_enabled() -> bool:
    """Whether chunk functions are compiled (a C compiler and not ``CABLEPLAN_SIM_COMPILE=0``)."""
    from ..compiled import compiler
    return os.environ.get("CABLEPLAN_SIM_COMPILE", "1") not in ("0", "false", "no") and \
        compiler() is not None


def _sources() -> str:
    global _SOURCES
    if _SOURCES is None:
        root = Path(__file__).resolve().parent.parent
        h = hashlib.sha1()
        for m in _MODULES:
            f = root / m
            h.update(f.read_bytes() if f.is_file() else b"-")
        _SOURCES = h.hexdigest()
    return _SOURCES


def _plain(x):
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _plain(getattr(x, f.name)) for f in dataclasses.fields(x)
                if f.repr or f.compare}
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in sorted(x.items(), key=lambda kv: str(kv[0]))}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return [float(v).hex() for v in x.ravel()] + [list(x.shape)]
    if isinstance(x, (float, np.floating)):
        return float(x).hex()
    if isinstance(x, np.integer):
        return int(x)
    return x


def describe(*parts) -> str:
    """A canonical text of ``parts`` (dataclasses, arrays, numbers exact to the bit)."""
    return json.dumps(_plain(list(parts)), sort_keys=True, default=repr)


def compiled_function(name: str, builder, spec: str, compile: bool | None = None):
    """The CasADi Function ``builder()`` (named ``name``), compiled to C and cached.

    Parameters
    ----------
    name : the Function's name (``builder()`` must return a Function of that name).
    builder : callable returning the Function; called only when it is not cached.
    spec : :func:`describe` of everything ``builder`` bakes into the code.
    compile : None (compile when :func:`compile_enabled`), True or False.
    """
    use_c = compile_enabled() if compile is None else bool(compile)
    key = hashlib.sha1((_sources() + "|" + name + "|" + spec).encode()).hexdigest()
    memo = (key, use_c)
    hit = _MEMO.get(memo)
    if hit is not None:
        return hit
    fun = None
    if use_c:
        from ..compiled import compile_functions
        try:
            fun = compile_functions("sim_" + name, lambda: [builder()], key=key,
                                    names=[name])[name]
        except RuntimeError as exc:  # no compiler after all, or gcc failed: interpret
            log.warning("simulator: compiling %s failed (%s); using CasADi's VM", name, exc)
    if fun is None:
        fun = builder()
    if len(_MEMO) > 64:
        _MEMO.clear()
    _MEMO[memo] = fun
    return fun
