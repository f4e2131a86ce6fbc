"""Atomic file writing and the problem-as-solved YAML."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import yaml

__all__ = ["atomic_write_text", "atomic_write_bytes", "problem_yaml_text", "plain"]


def atomic_write_bytes(path, data: bytes):
    """Write to a temp file in the same folder, then rename: readers never see half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; results are for everyone to read
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path, text: str):
    atomic_write_bytes(path, text.encode())


def plain(x):
    """Plain Python containers/numbers of numpy data (for YAML and JSON)."""
    if isinstance(x, dict):
        return {(plain(k) if not isinstance(k, str) else k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return plain(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    return x


def problem_yaml_text(problem) -> str:
    """The problem as read (so the directory alone reproduces the run)."""
    header = f"# problem as solved by cableplan (source: {problem.source})\n"
    return header + yaml.safe_dump(plain(problem.raw), sort_keys=False)
