"""The exceptions of cableplan: one hierarchy, each with a message meant for the user."""
from __future__ import annotations

__all__ = ["CableplanError", "ProblemError", "NotFlatError", "EquilibriumError",
           "InfeasibleError", "PlanFileError"]


class CableplanError(Exception):
    """Base class of every error raised on purpose by cableplan."""


class ProblemError(CableplanError, ValueError):
    """Bad input: a key, a value or a file (CLI exit code 2).

    ``key`` is the key path (e.g. ``robots[1].point``), ``expected`` what was expected.
    """

    def __init__(self, key: str, expected: str, got=None):
        self.key, self.expected, self.got = key, expected, got
        msg = f"{key}: expected {expected}" if key else expected
        if got is not None:
            msg += f", got {got!r}"
        super().__init__(msg)


class NotFlatError(CableplanError, ValueError):
    """The chosen (or any) output set is not flat for this cable."""


class EquilibriumError(CableplanError, ValueError):
    """No rest configuration with every tension >= tension_min."""


class InfeasibleError(CableplanError):
    """A valid problem without a feasible plan (CLI exit code 3); ``limit`` names the binding one."""

    def __init__(self, message: str, limit: str | None = None):
        self.limit = limit
        super().__init__(message)


class PlanFileError(CableplanError, ValueError):
    """A plan directory that cannot be read."""
