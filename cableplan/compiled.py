"""CasADi Functions compiled to C once and cached on disk.

CasADi's virtual machine interprets a Function's instructions; the same Function generated to C
and compiled with ``-O1`` runs 5-15x faster (measured: the planner's constraint Jacobian of c1,
80 instants, about 2.5 ms compiled vs 22 ms through CasADi's AD).  gcc takes seconds, so
the shared library is cached under ``$CABLEPLAN_CACHE`` (default ``~/.cache/cableplan``), keyed
by a hash of the generated code, the flags and the CasADi version: only the first run of a new
code pays the compiler.  Writes are atomic (temporary file + rename), so concurrent runs are safe.
The compiler can also run in the background (``wait=False``): the caller goes on with the
virtual machine, and a later run (or a later solve of the same planner) picks the library up.
``CABLEPLAN_BACKGROUND_COMPILE=0`` turns the background compiler off: the caller stays on the
virtual machine (cached libraries are still used; ``wait=True`` still compiles), for machines
where every run starts with an empty cache and gcc would only compete with the run itself
(a CI job, the test suite).
"""
from __future__ import annotations

import hashlib
import logging
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca

__all__ = ["cache_dir", "compiler", "compile_functions", "building", "background_allowed",
           "env_switch"]

log = logging.getLogger("cableplan")

FLAGS = ("-O1", "-fPIC", "-shared")
_LOADED: dict = {}


def cache_dir() -> Path:
    env = os.environ.get("CABLEPLAN_CACHE")
    if env:
        return Path(env).expanduser().resolve()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return ((Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "cableplan").resolve()


def env_switch(name: str) -> bool:
    """An on/off environment switch: on when unset or anything but 0/false/no/off."""
    v = os.environ.get(name, "1").strip().lower()
    return v not in ("0", "false", "no", "off")


def background_allowed() -> bool:
    """Whether ``wait=False`` may start gcc in the background (CABLEPLAN_BACKGROUND_COMPILE,
    see :func:`env_switch`)."""
    return env_switch("CABLEPLAN_BACKGROUND_COMPILE")


def compiler() -> str | None:
    """The C compiler command to use ($CC, which may carry arguments; gcc; cc), or None."""
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def _compiler_argv() -> list[str]:
    cc = compiler()
    if not cc:
        raise RuntimeError("no C compiler (gcc/cc) on PATH")
    return shlex.split(cc)


def _generate(functions) -> str:
    cg = ca.CodeGenerator("code.c")
    for f in functions:
        cg.add(f)
    return cg.dump()


def _path(name: str, key: str) -> Path:
    # the machine and the compiler are part of the key: a cache shared between machines
    # never loads a library built for another one
    ident = "|".join([key, " ".join(FLAGS), ca.__version__, platform.machine(), sys.platform,
                      compiler() or ""])
    digest = hashlib.sha1(ident.encode()).hexdigest()[:16]
    return cache_dir() / f"{name}_{digest}.so"


def _load(path: str, names) -> dict:
    try:
        out = {nm: ca.external(nm, path) for nm in names}
    except RuntimeError:
        # damaged or foreign library: move it aside so the next run compiles it again
        os.replace(path, path + ".bad")
        raise
    out["library"] = path
    return out


def compile_functions(name: str, functions, on_compile=None, wait: bool = True,
                      key: str | None = None, names=None):
    """Generate ``functions`` into one C file, compile it (or reuse the cached library) and
    return ``{function name: external Function, "library": path}``.

    ``functions``: a list of Functions, or a callable returning it (called only when the
    library has to be compiled; then ``key``, a string that determines the code, and
    ``names``, the functions' names, are required: a cache hit then costs neither building
    the Functions nor generating their code).  Without ``key`` the generated code is the key.
    ``wait=False``: when the library is not cached yet, start the compiler in the background
    (a detached, niced process that renames its result into the cache) and return
    ``{"library": path, "pending": True}``; a later call finds the library.
    ``on_compile(path)``: called before gcc runs.  Raises RuntimeError when no compiler is
    found or compilation fails (``wait=True``).
    """
    code = None
    if key is None:
        functions = functions() if callable(functions) else functions
        code = _generate(functions)
        key = code
        names = [f.name() for f in functions]
    lib = _path(name, key)
    path = str(lib)
    if path not in _LOADED:
        if not lib.is_file():
            failed = Path(path + ".failed")
            if not wait and failed.is_file():
                raise RuntimeError(f"an earlier background compile failed: see {failed} "
                                   "(delete it to try again)")
            if not wait and not background_allowed():
                return {"library": path, "pending": True}
            if code is None:
                functions = functions() if callable(functions) else functions
                code = _generate(functions)
            if not wait:
                _spawn(code, lib, on_compile)
                return {"library": path, "pending": True}
            _compile_now(code, lib, on_compile)
        _LOADED[path] = _load(path, names)
    return _LOADED[path]


def _compile_now(code: str, lib: Path, on_compile=None):
    argv = _compiler_argv()
    if on_compile is not None:
        on_compile(lib)
    lib.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "code.c"
        src.write_text(code)
        out = Path(tmp) / "lib.so"
        try:
            res = subprocess.run([*argv, *FLAGS, str(src), "-o", str(out), "-lm"],
                                 capture_output=True, text=True, timeout=900)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise RuntimeError(f"{argv[0]} could not run: {exc}") from None
        if res.returncode != 0:
            raise RuntimeError(f"{argv[0]} failed: {res.stderr.strip()[:300]}")
        dst = lib.parent / f".{lib.name}.{os.getpid()}.tmp"
        shutil.copyfile(out, dst)
        os.replace(dst, lib)
    log.info("compiled %s in %.1f s", lib.name, time.perf_counter() - t0)


_CHILDREN: list = []


def building(lib: Path) -> bool:
    """A background compile of ``lib`` is running (its lock is younger than 15 minutes)."""
    for p in list(_CHILDREN):  # reap finished compilers (no zombies in long-lived processes)
        if p.poll() is not None:
            _CHILDREN.remove(p)
    lock = Path(str(lib) + ".building")
    try:
        return time.time() - lock.stat().st_mtime < 900
    except OSError:
        return False


def _spawn(code: str, lib: Path, on_compile=None):
    """Compile in a detached, niced shell: gcc's messages go to ``lib.log``; success renames
    the library into place, failure leaves ``lib.failed`` (no retry until it is deleted)."""
    try:
        argv = _compiler_argv()
    except RuntimeError:
        return
    if building(lib):
        return
    lib.parent.mkdir(parents=True, exist_ok=True)
    lock = Path(str(lib) + ".building")
    try:
        if lock.exists():  # stale (older than 15 minutes)
            lock.unlink()
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except OSError:
        return  # another process took the lock first
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=lib.parent))
    try:
        (tmp / "code.c").write_text(code)
        if on_compile is not None:
            on_compile(lib)
        q = shlex.quote
        cc = " ".join(q(a) for a in argv)
        src, out = q(str(tmp / "code.c")), q(str(tmp / "lib.so"))
        log_, failed = q(str(lib) + ".log"), q(str(lib) + ".failed")
        cmd = (f"if {cc} {' '.join(FLAGS)} {src} -o {out} -lm > {log_} 2>&1; "
               f"then mv -f {out} {q(str(lib))}; rm -f {log_}; else mv -f {log_} {failed}; fi; "
               f"rm -rf {q(str(tmp))} {q(str(lock))}")
        nice = ["nice", "-n", "10"] if shutil.which("nice") else []
        _CHILDREN.append(subprocess.Popen(
            [*nice, "/bin/sh", "-c", cmd], stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        lock.unlink(missing_ok=True)
