"""Identification: output-error models, the batch recursive OE estimator, valve hysteresis.

Public API (DESIGN.md, "Identification API")::

    from identification import OutputErrorModel, BatchRecursiveOE
    m = OutputErrorModel(b=[...], f=[...], nk=1)   # y(k) = B(q)/F(q) u(k-nk)
    y = m.simulate(u)                              # zero initial conditions
    est = BatchRecursiveOE(nb=3, nf=3, nk=1)
    m = est.update(u, y)                           # one batch; returns the new model

    ra = residual_analysis(m, u_val, y_val)        # MATLAB's resid: ra.white, ra.independent
    fit = compare(m, u_val, y_val).fit_pct         # MATLAB's compare, NRMSE fit in %
    d = m.to_dict()                                # JSON-safe; OutputErrorModel.from_dict(d)
    ckpt = est.state_dict()                        # JSON-safe; BatchRecursiveOE.from_state_dict

Modules: :mod:`identification.oe_model` (the model, :func:`nrmse_fit`),
:mod:`identification.export` (the model to and from dicts, to MATLAB and python-control),
:mod:`identification.estimator` (the estimator), :mod:`identification.estimator_state` (its
checkpoints: JSON state and in-memory snapshots), :mod:`identification.validation` (residual
analysis and simulation fit on validation data), :mod:`identification.segments` (cutting an
engagement into the filling / slip segments the three models are estimated from),
:mod:`identification.hysteresis` (valve hysteresis characterisation).
"""

from .estimator import BatchRecursiveOE, UpdateReport
from .estimator_state import EstimatorSnapshot
from .export import model_from_dict as _model_from_dict
from .export import model_to_control, model_to_dict, model_to_matlab
from .oe_model import OutputErrorModel, nrmse_fit
from .segments import (
    EngagementSegments,
    Segment,
    block_average,
    contact_index_from_time,
    split_engagement,
)
from .validation import Comparison, ResidualAnalysis, compare, residual_analysis


def model_from_dict(d, *, cls: type = OutputErrorModel) -> OutputErrorModel:
    """:func:`identification.export.model_from_dict`, building an :class:`OutputErrorModel`
    unless another class is given."""
    return _model_from_dict(d, cls=cls)


__all__ = [
    "BatchRecursiveOE",
    "Comparison",
    "EngagementSegments",
    "EstimatorSnapshot",
    "OutputErrorModel",
    "ResidualAnalysis",
    "Segment",
    "UpdateReport",
    "block_average",
    "compare",
    "contact_index_from_time",
    "model_from_dict",
    "model_to_control",
    "model_to_dict",
    "model_to_matlab",
    "nrmse_fit",
    "residual_analysis",
    "split_engagement",
]

# Valve hysteresis characterisation (issue 6): experiments 1-3, EOL and Factor tables.
from .hysteresis import (  # noqa: E402
    FactorTable,
    HysteresisExperiment,
    LandingTable,
    MainLoopFit,
    ValveCharacterisation,
    characterise_valve,
    run_experiment_1,
    run_experiment_2,
    run_experiment_3,
)

__all__ += [
    "FactorTable",
    "HysteresisExperiment",
    "LandingTable",
    "MainLoopFit",
    "ValveCharacterisation",
    "characterise_valve",
    "run_experiment_1",
    "run_experiment_2",
    "run_experiment_3",
]
