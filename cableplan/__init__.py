"""cableplan: flatness-based planning for quadrotors carrying elastic cables."""
from .errors import CableplanError, EquilibriumError, InfeasibleError, NotFlatError, ProblemError
from .flatness import FlatMap
from .model import Anchor, CableSystem, Robot

__all__ = ["FlatMap", "CableSystem", "Robot", "Anchor", "CableplanError", "ProblemError",
           "NotFlatError", "EquilibriumError", "InfeasibleError"]
__version__ = "0.1.0"
