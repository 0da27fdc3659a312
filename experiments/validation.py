"""Validation of a campaign's models on the engagements they did not see.

After every engagement the controller re-estimates three output-error models (filling-phase
pressure, slip-phase pressure, slip; :class:`ilc.model_bank.ModelBank`). A campaign records
them per engagement (:func:`experiments.export.iteration_record`, ``CampaignState.models``);
this module simulates them on the recorded engagements:

* **fit** (in-sample): the models after engagement ``i`` simulated on engagement ``i``, the
  data they were (last) estimated from;
* **validation fit** (out-of-sample): the models after engagement ``i - 1`` -- estimated from
  engagements ``0 .. i-1`` only -- simulated on engagement ``i``. These are the
  ``pressure_validation_fit_pct`` and ``slip_validation_fit_pct`` columns of
  ``iterations.csv``;
* **residual analysis** (:func:`identification.validation.residual_analysis`, MATLAB's
  ``resid``) of the last models that have unseen data -- those after engagement ``N - 1`` --
  on the last engagement ``N``.

The data are those the controller learns from: the measurement conditioned as the
controller conditions it (:func:`ilc.speeds.condition_measurement`), on the models' 10 ms
time base (:func:`ilc.controller.model_data`), cut into the three segments the estimators
see (:func:`identification.segments.split_engagement`: filling pressure from rest up to the
phase switch, slip-phase pressure and slip from the switch to lock-up, with the measured
values before the switch as past values) at the switch the controller used (K1*, or the
detected contact where it came later; the feed-forward engagement: the contact plus
``lp.n_contact``). The plausibility layer's repairs are not replayed (on clean data there are
none). Each model is simulated free-run over its segment from the state the past values give
(``x0``, the initial state of :meth:`~identification.OutputErrorModel.to_ss` and of
``scipy.signal.lfilter`` / MATLAB's ``filter``).

These differ from ``pressure_fit_pct`` / ``slip_fit_pct``: those are the fits of the *LP's
plan* (its predicted pressure and slip over the LP's part of the command), which also carry
the plan's assumptions (the slip starting from s1* at K1*, the piston model, the phase
switch at K1*); the validation fits here judge each model alone, on its own segment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from identification import OutputErrorModel, nrmse_fit, residual_analysis, split_engagement
from identification.validation import ResidualAnalysis
from ilc.controller import model_data
from ilc.speeds import condition_measurement
from plant.interface import Measurement

MODEL_NAMES = ("filling_pressure", "slip_pressure", "slip")
"""The three models of a record, in :class:`ilc.lowlevel.ModelSet` order."""

MAX_LAG = 25
"""Largest lag of the residual analysis (MATLAB's default), samples; fewer on short
segments: at most a quarter of the segment."""

CONFIDENCE = 0.99
"""Level of the residual bounds and tests."""

VALIDATION_COLUMNS = ["pressure_validation_fit_pct", "slip_validation_fit_pct"]
"""The out-of-sample columns of ``iterations.csv`` (:func:`validation_columns`)."""


@dataclass(frozen=True, eq=False)
class SegmentFit:
    """One model simulated on one segment of one engagement (10 ms samples).

    Attributes
    ----------
    name : str
        ``"filling_pressure"``, ``"slip_pressure"`` or ``"slip"``.
    start, stop : int
        The segment is samples ``[start, stop)`` of the engagement (0-based).
    u : ndarray
        The command over the segment, command units (bar or A).
    y : ndarray
        The measured output over the segment: pressure (bar) or normalised slip (-).
    y_past, u_past : float, ndarray or None
        The past values the simulation starts from (None: at rest at the model's offsets).
    x0 : ndarray
        The initial state they give: ``y_pred = y_offset + lfilter(num, den, u - u_offset,
        zi=x0)``.
    y_pred : ndarray
        The model's free-run simulation, the units of ``y``.
    fit_pct : float
        NRMSE fit of ``y_pred`` on ``y``, % (NaN where ``y`` is constant or too short).
    """

    name: str
    start: int
    stop: int
    u: np.ndarray
    y: np.ndarray
    y_past: float | np.ndarray | None
    u_past: float | np.ndarray | None
    x0: np.ndarray
    y_pred: np.ndarray
    fit_pct: float


@dataclass
class CampaignValidation:
    """The models of a campaign simulated on its engagements.

    Attributes
    ----------
    iterations : list of int
        The iterations with a record, in order.
    fits : dict of int to dict
        Iteration ``i`` -> ``{name: SegmentFit}`` of the models after engagement ``i`` on
        engagement ``i`` (in-sample); a name is missing where its segment could not be
        simulated.
    validations : dict of int to dict
        Iteration ``i >= 1`` -> ``{name: SegmentFit}`` of the models after engagement
        ``i - 1`` on engagement ``i`` (out-of-sample).
    residuals : dict of str to ResidualAnalysis or str
        Residual analysis of the models after engagement ``N - 1`` on engagement ``N``, the
        last; a str says why a model has none.
    residual_iteration : int or None
        ``N`` (None: no engagement with unseen data).
    """

    iterations: list[int]
    fits: dict[int, dict[str, SegmentFit]]
    validations: dict[int, dict[str, SegmentFit]]
    residuals: dict[str, ResidualAnalysis | str]
    residual_iteration: int | None


def record_models(record: dict | None) -> dict[str, OutputErrorModel] | None:
    """The three models of a record as :class:`~identification.OutputErrorModel`."""
    if not record or not record.get("models"):
        return None
    return {name: OutputErrorModel.from_dict(record["models"][name]) for name in MODEL_NAMES}


def measurement_from_traces(traces: dict[str, np.ndarray], iteration: int) -> Measurement | None:
    """The :class:`~plant.interface.Measurement` of an engagement from ``traces.npz``."""
    p = f"it{iteration:02d}_measured_"
    try:
        return Measurement(**{f.name: np.asarray(traces[p + f.name], dtype=float)
                              for f in fields(Measurement)})
    except KeyError:
        return None


def engagement_signals(traces: dict[str, np.ndarray], iteration: int, sample_time_s: float
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Command, pressure (bar) and slip of an engagement on the models' time base.

    As the controller sees them: conditioned speeds, block averages over each command
    sample (:func:`ilc.controller.model_data`). None where the traces lack the engagement.
    """
    m = measurement_from_traces(traces, iteration)
    cmd = planned_command(traces, iteration)
    if m is None or cmd is None:
        return None
    return model_data(condition_measurement(m), cmd, sample_time_s)


def planned_command(traces: dict[str, np.ndarray], iteration: int) -> np.ndarray | None:
    """The controller's command of an engagement (its command unit, one value per command
    sample): ``itNN_planned_command``, or in traces written before that key existed
    ``itNN_command`` (the same there, but in a current-command campaign, whose
    ``itNN_command`` is the current sent). None where neither is in the traces."""
    p = f"it{iteration:02d}_"
    cmd = traces.get(p + "planned_command", traces.get(p + "command"))
    return None if cmd is None else np.asarray(cmd, dtype=float)


def _past(values: Any, n: int) -> float | np.ndarray | None:
    """The last ``n`` past values (held where fewer are given); None: at rest."""
    if values is None or n == 0:
        return None
    arr = np.atleast_1d(np.asarray(values, dtype=float))
    if arr.size == 1:
        return float(arr[0])
    if arr.size >= n:
        return arr[arr.size - n:]
    return np.concatenate([np.full(n - arr.size, arr[0]), arr])


def segment_fits(models: dict[str, OutputErrorModel], u: np.ndarray, p: np.ndarray,
                 s: np.ndarray, switch: int, *, nb: int, nf: int, nk: int
                 ) -> dict[str, SegmentFit]:
    """Simulate each model on its segment of one engagement.

    Parameters
    ----------
    models : dict
        ``{name: OutputErrorModel}`` for :data:`MODEL_NAMES`.
    u, p, s : ndarray
        Command (command units), pressure (bar) and slip (-) on the models' time base.
    switch : int
        The phase switch, samples.
    nb, nf, nk : int
        The estimators' orders (``ControllerConfig.estimation``): how the segments are cut.

    Returns
    -------
    dict
        ``{name: SegmentFit}``; empty where the switch leaves no segments.
    """
    try:
        seg = split_engagement(u, p, s, switch_index=int(switch), nb=nb, nf=nf, nk=nk,
                               lockup_margin=0)
    except ValueError:
        return {}
    out = {}
    for name in MODEL_NAMES:
        sg = getattr(seg, name)
        m = models[name]
        if sg.u.size < 2:
            continue
        y_past = _past(sg.y_past, m.nf)
        u_past = _past(sg.u_past, m.nb + m.nk - 1)
        x0 = m.state_from_past(y_past, u_past)
        y_pred = m.simulate(sg.u, x0=x0)
        fit = float(nrmse_fit(sg.y, y_pred)) if np.all(np.isfinite(y_pred)) else math.nan
        out[name] = SegmentFit(name=name, start=int(sg.start), stop=int(sg.stop),
                               u=np.asarray(sg.u, dtype=float),
                               y=np.asarray(sg.y, dtype=float), y_past=y_past,
                               u_past=u_past, x0=np.asarray(x0, dtype=float), y_pred=y_pred,
                               fit_pct=fit if math.isfinite(fit) else math.nan)
    return out


def _residuals(fit: SegmentFit, model: OutputErrorModel) -> ResidualAnalysis | str:
    n = fit.u.size
    lag = min(MAX_LAG, n // 4)
    if lag < 1:
        return f"segment of {n} samples: too short for a residual analysis"
    try:
        return residual_analysis(model, fit.u, fit.y, max_lag=lag, confidence=CONFIDENCE,
                                 y_past=fit.y_past, u_past=fit.u_past)
    except ValueError as exc:
        return str(exc)


def validate_campaign(state: Any) -> CampaignValidation:
    """Simulate the recorded models of a campaign on its recorded engagements.

    Parameters
    ----------
    state : experiments.checkpoint.CampaignState
        A campaign with its model records (``state.models``) and traces.

    Returns
    -------
    CampaignValidation
    """
    ctl = state.controller
    est = ctl.config.estimation
    ts = ctl.sample_time_s
    records = {int(r["iteration"]): r for r in state.models}
    iterations = sorted(records)
    fits: dict[int, dict[str, SegmentFit]] = {}
    vals: dict[int, dict[str, SegmentFit]] = {}
    for i in iterations:
        rec = records[i]
        data = engagement_signals(state.traces, i, ts)
        switch = rec.get("switch_index")
        if data is None or switch is None:
            continue
        orders = {"nb": est.nb, "nf": est.nf, "nk": est.nk}
        now = record_models(rec)
        if now is not None:
            fits[i] = segment_fits(now, *data, switch, **orders)
        before = record_models(records.get(i - 1))
        if before is not None:
            vals[i] = segment_fits(before, *data, switch, **orders)
    residuals: dict[str, ResidualAnalysis | str] = {}
    last = max(vals) if vals else None
    if last is not None:
        before = record_models(records[last - 1])
        for name in MODEL_NAMES:
            fit = vals[last].get(name)
            residuals[name] = (_residuals(fit, before[name]) if fit is not None
                               else "no segment to analyse")
    return CampaignValidation(iterations=iterations, fits=fits, validations=vals,
                              residuals=residuals, residual_iteration=last)


def _joint_fit(parts: list[SegmentFit]) -> float:
    """NRMSE fit (%) of several segments' predictions taken together."""
    if not parts:
        return math.nan
    y = np.concatenate([f.y for f in parts])
    yp = np.concatenate([f.y_pred for f in parts])
    if not np.all(np.isfinite(yp)):
        return math.nan
    fit = float(nrmse_fit(y, yp))
    return fit if math.isfinite(fit) else math.nan


def validation_columns(v: CampaignValidation, iteration: int) -> dict[str, float]:
    """The out-of-sample columns of ``iterations.csv`` for one engagement, %.

    ``pressure_validation_fit_pct``: the two pressure models of the previous engagement,
    each on its phase of this engagement, one NRMSE fit over both phases together;
    ``slip_validation_fit_pct``: the slip model on the slip phase. NaN for iteration 0
    (no earlier model) and where a segment could not be simulated.
    """
    f = v.validations.get(iteration, {})
    pressure = [f[n] for n in ("filling_pressure", "slip_pressure") if n in f]
    return {"pressure_validation_fit_pct": _joint_fit(pressure) if len(pressure) == 2
            else math.nan,
            "slip_validation_fit_pct": f["slip"].fit_pct if "slip" in f else math.nan}


def residual_summary(v: CampaignValidation) -> dict[str, Any]:
    """The residual analysis as JSON-safe numbers (``summary.json``, ``models.json``)."""
    out: dict[str, Any] = {
        "engagement": v.residual_iteration,
        "models_of_iteration": None if v.residual_iteration is None
        else v.residual_iteration - 1,
        "confidence": CONFIDENCE,
    }
    for name, ra in v.residuals.items():
        fit = v.validations[v.residual_iteration].get(name)
        if isinstance(ra, str):
            out[name] = {"error": ra, "fit_pct": None if fit is None else fit.fit_pct}
            continue
        out[name] = {
            "fit_pct": None if fit is None else fit.fit_pct, "n_samples": ra.n_samples,
            "max_lag": ra.max_lag, "auto_bound": ra.auto_bound,
            "cross_bound": ra.cross_bound,
            "auto_fraction_outside": ra.auto_fraction_outside,
            "cross_fraction_outside": ra.cross_fraction_outside,
            "ljung_box_q": ra.ljung_box_q, "white_p_value": ra.white_p_value,
            "white": bool(ra.white), "independent_p_value": ra.independent_p_value,
            "independent": bool(ra.independent), "passed": bool(ra.passed),
        }
    return out
