"""The low level of the controller: the LP of eqs. (1a)-(1l), described once, and its solvers.

* :mod:`ilc.lowlevel.spec`: :class:`LPSpec` (the paper's parameters and typed extension
  blocks) and :class:`SolverOptions`;
* :mod:`ilc.lowlevel.inputs`: the validated inputs of one LP (:func:`make_lp_data`);
* :mod:`ilc.lowlevel.lp`: the sparse standard form with named row blocks
  (:class:`LPStructure`, :class:`LPInstance`);
* :mod:`ilc.lowlevel.backend_highs`, :mod:`ilc.lowlevel.backend_cvxpy`: back ends, one file
  each, that consume the same instance;
* :mod:`ilc.lowlevel.search`: the K1 search, solver-free;
* :mod:`ilc.lowlevel.optimizer`: :class:`LowLevelOptimizer`, which puts them together.
"""

from ilc.lowlevel.inputs import (
    INVALID_INPUT,
    MODEL_INVALID,
    MODEL_UNSTABLE,
    IOModel,
    LPData,
    Refused,
    make_lp_data,
)
from ilc.lowlevel.lp import (
    INACCURATE,
    INFEASIBLE,
    OPTIMAL,
    SOLVER_ERROR,
    TIME_LIMIT,
    LPInstance,
    LPOutcome,
    LPStructure,
    pre_switch_slip,
)
from ilc.lowlevel.optimizer import (
    INFEASIBLE_BRACKET,
    CandidateLog,
    LowLevelOptimizer,
    LowLevelResult,
    ModelSet,
    solve_low_level,
)
from ilc.lowlevel.spec import (
    FillCap,
    Landing,
    LPSpec,
    PressureDrivenPiston,
    PressureRamp,
    SolverOptions,
    SwitchJerk,
    ramp_samples,
)

__all__ = [
    "INACCURATE", "INFEASIBLE", "INFEASIBLE_BRACKET", "INVALID_INPUT", "MODEL_INVALID",
    "MODEL_UNSTABLE", "OPTIMAL", "SOLVER_ERROR", "TIME_LIMIT",
    "CandidateLog", "FillCap", "IOModel", "LPData", "LPInstance", "LPOutcome", "LPSpec",
    "LPStructure", "Landing", "LowLevelOptimizer", "LowLevelResult", "ModelSet",
    "PressureDrivenPiston", "PressureRamp", "Refused", "SolverOptions",
    "SwitchJerk", "make_lp_data", "pre_switch_slip", "ramp_samples", "solve_low_level",
]
