"""cableplan: flatness-based planning for quadrotors carrying elastic cables."""
from .errors import CableplanError, EquilibriumError, InfeasibleError, NotFlatError, ProblemError
from .flatness import FlatMap
from .model import Anchor, CableSystem, Robot

__all__ = ["FlatMap", "CableSystem", "Robot", "Anchor", "CableplanError", "ProblemError",
           "NotFlatError", "EquilibriumError", "InfeasibleError", "__version__"]


def _version() -> str:
    """The installed distribution's version (one source: pyproject.toml's ``version``)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("cableplan")
    except PackageNotFoundError:  # a source tree that was never installed
        return "0+unknown"


__version__ = _version()
