"""Constraint families (one per module): each gives CasADi rows for one instant and a dense check."""
from .base import Constraint
from .body_rate import BodyRateConstraint
from .floor import FloorConstraint
from .obstacles import ObstacleConstraint, signed_distance
from .separation import SeparationConstraint
from .tension import TensionConstraint
from .thrust import ThrustConstraint
from .tilt import TiltConstraint

__all__ = ["Constraint", "FAMILIES", "ThrustConstraint", "TiltConstraint", "BodyRateConstraint",
           "TensionConstraint", "ObstacleConstraint", "SeparationConstraint", "FloorConstraint",
           "signed_distance"]

#: in the order of summary.json's ``check``
FAMILIES = (ThrustConstraint, TiltConstraint, TensionConstraint, ObstacleConstraint,
            SeparationConstraint, FloorConstraint, BodyRateConstraint)
