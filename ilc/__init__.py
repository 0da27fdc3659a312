"""The controller: low-level LP optimizer, high-level learning laws, inner pressure loop.

Nothing in this package may import the simulator: it sees the bench only through
:mod:`plant.interface`.
"""

# Low level (issue 4): bisection over K1 with one LP per candidate.
from ilc.optimizer import (
    IOModel,
    LowLevelConfig,
    LowLevelOptimizer,
    LowLevelResult,
    ModelSet,
    solve_low_level,
)

__all__ = [
    "IOModel",
    "LowLevelConfig",
    "LowLevelOptimizer",
    "LowLevelResult",
    "ModelSet",
    "solve_low_level",
]
