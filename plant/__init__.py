"""The simulated wet-clutch test bench.

``plant.interface`` holds the bench protocol and the measurement / truth types; it is the
only module of this package that the controller (:mod:`ilc`) and the estimators
(:mod:`identification`) may import.
"""

from plant.interface import (
    COMMAND_KINDS,
    Bench,
    Engagement,
    Measurement,
    PressureLoop,
    Truth,
    normalized_slip,
)

__all__ = [
    "COMMAND_KINDS",
    "Bench",
    "Engagement",
    "Measurement",
    "PressureLoop",
    "Truth",
    "normalized_slip",
]
