"""CasADi Functions compiled to C once and cached on disk.

CasADi's virtual machine interprets a Function's instructions; the same Function generated to C
and compiled with ``-O1`` runs 5-15x faster (measured: the planner's per-instant constraint
Jacobian, 1.7 ms for 80 instants compiled vs 22 ms through CasADi's AD).  gcc takes seconds, so
the shared library is cached under ``$CABLEPLAN_CACHE`` (default ``~/.cache/cableplan``), keyed
by a hash of the generated code, the flags and the CasADi version: only the first run of a new
code pays the compiler.  Writes are atomic (temporary file + rename), so concurrent runs are safe.
The compiler can also run in the background (``wait=False``): the caller goes on with the
virtual machine, and a later run (or a later solve of the same planner) picks the library up.
"""
from __future__ import annotations

import hashlib
import logging
import os
import shlex
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca

__all__ = ["cache_dir", "compiler", "compile_functions", "library_path", "building"]

log = logging.getLogger("cableplan")

FLAGS = ("-O1", "-fPIC", "-shared")
_LOADED: dict = {}


def cache_dir() -> Path:
    env = os.environ.get("CABLEPLAN_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "cableplan"


def compiler() -> str | None:
    """The C compiler to use ($CC, gcc or cc), or None."""
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def library_path(name: str, functions: list) -> tuple[str, Path]:
    """(generated C code, the cached library's path) of ``functions``."""
    cg = ca.CodeGenerator(f"{name}.c")
    for f in functions:
        cg.add(f)
    code = cg.dump()
    digest = hashlib.sha1((code + " ".join(FLAGS) + ca.__version__).encode()).hexdigest()[:16]
    return code, cache_dir() / f"{name}_{digest}.so"


def compile_functions(name: str, functions: list, on_compile=None, wait: bool = True):
    """Generate ``functions`` into one C file, compile it (or reuse the cached library) and
    return ``{function name: external Function, "library": path}``.

    ``wait=False``: when the library is not cached yet, start the compiler in the background
    (a detached, niced process that renames its result into the cache) and return
    ``{"library": path, "pending": True}``; a later call finds the library.  ``on_compile(path)``: called before gcc runs.
    Raises RuntimeError when no compiler is found or compilation fails (``wait=True``).
    """
    code, lib = library_path(name, functions)
    key = str(lib)
    if key not in _LOADED:
        if not lib.is_file():
            if not wait:
                _spawn(code, lib, on_compile)
                return {"library": key, "pending": True}
            _compile_now(code, lib, on_compile)
        _LOADED[key] = {f.name(): ca.external(f.name(), str(lib)) for f in functions}
        _LOADED[key]["library"] = key
    return _LOADED[key]


def _compile_now(code: str, lib: Path, on_compile=None):
    cc = compiler()
    if not cc:
        raise RuntimeError("no C compiler (gcc/cc) on PATH")
    if on_compile is not None:
        on_compile(lib)
    lib.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "code.c"
        src.write_text(code)
        out = Path(tmp) / "lib.so"
        res = subprocess.run([cc, *FLAGS, str(src), "-o", str(out), "-lm"],
                             capture_output=True, text=True, timeout=900)
        if res.returncode != 0:
            raise RuntimeError(f"{cc} failed: {res.stderr.strip()[:300]}")
        dst = lib.parent / f".{lib.name}.{os.getpid()}.tmp"
        shutil.copyfile(out, dst)
        os.replace(dst, lib)
    log.info("compiled %s in %.1f s", lib.name, time.perf_counter() - t0)


def building(lib: Path) -> bool:
    """A background compile of ``lib`` is running (its lock is younger than 15 minutes)."""
    lock = Path(str(lib) + ".building")
    try:
        return time.time() - lock.stat().st_mtime < 900
    except OSError:
        return False


def _spawn(code: str, lib: Path, on_compile=None):
    cc = compiler()
    if not cc or building(lib):
        return
    lib.parent.mkdir(parents=True, exist_ok=True)
    lock = Path(str(lib) + ".building")
    lock.write_text(str(os.getpid()))
    tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=lib.parent))
    (tmp / "code.c").write_text(code)
    if on_compile is not None:
        on_compile(lib)
    q = shlex.quote
    cmd = (f"{q(cc)} {' '.join(FLAGS)} {q(str(tmp / 'code.c'))} -o {q(str(tmp / 'lib.so'))} -lm"
           f" && mv -f {q(str(tmp / 'lib.so'))} {q(str(lib))}; rm -rf {q(str(tmp))} {q(str(lock))}")
    nice = ["nice", "-n", "10"] if shutil.which("nice") else []
    subprocess.Popen([*nice, "/bin/sh", "-c", cmd], stdin=subprocess.DEVNULL,
                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                     start_new_session=True)
