"""The known part of a cable for identification: a ``cable:`` block read from a YAML file.

The file is a problem file or any YAML file with a ``cable:`` block (docs/problem-format.md,
*cable*) and an optional ``gravity``.  ``identify`` needs ``points`` and ``mass`` (rest lengths
optional); ``synth-data`` needs the whole block (its stiffness and damping are the truth).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ProblemError
from ..model import CableSystem

__all__ = ["CableConfig", "load_cable_config"]


@dataclass
class CableConfig:
    """The known part of a cable (from a ``cable:`` block): ``masses`` (n,), ``rest_lengths``
    (n-1,) or None (then estimated from the data), and, when given, ``stiffness``/``damping``
    (used by ``synth-data`` as the truth, by ``identify`` only with ``init='config'``)."""

    n: int
    masses: np.ndarray
    rest_lengths: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    damping: np.ndarray | None = None
    gravity: float = 9.81
    anchor: object = None
    raw: dict = field(default_factory=dict, repr=False)
    source: str | None = None

    def system(self) -> CableSystem:
        """The CableSystem (requires rest lengths and stiffness)."""
        if self.rest_lengths is None or self.stiffness is None:
            missing = "rest_length" if self.rest_lengths is None else "stiffness"
            raise ProblemError(f"cable.{missing}", "a value (needed for this command)")
        return CableSystem(self.masses, self.rest_lengths, self.stiffness,
                           self.damping if self.damping is not None else np.zeros(self.n),
                           gravity=self.gravity)


def load_cable_config(path, require_all: bool = False) -> CableConfig:
    """Read a problem file, or any YAML file with a ``cable:`` block (and optional ``gravity``)."""
    from ..problem import _num, _read_yaml, parse_cable

    data = _read_yaml(path)
    if "cable" not in data:
        raise ProblemError("cable", f"a cable: block in {path}")
    g = _num(data.get("gravity", 9.81), "gravity", lo=0.0)
    c = parse_cable(data["cable"], gravity=g, require_all=require_all)
    damping_given = isinstance(data["cable"], dict) and "damping" in data["cable"]
    return CableConfig(n=c["n"], masses=c["masses"], rest_lengths=c["rest_lengths"],
                       stiffness=c["stiffness"], damping=c["damping"] if damping_given else None,
                       gravity=g, anchor=c["anchor"], raw=data["cable"], source=str(path))
