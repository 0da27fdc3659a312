"""Checkpoints of :class:`~identification.estimator.BatchRecursiveOE`: JSON state and snapshots.

* :func:`state_dict` returns a JSON-safe dict (schema 1) from which
  :func:`estimator_from_state` rebuilds an estimator that continues bit-identically (no
  pickle; the history of reports is not saved).
* :func:`snapshot` / :func:`restore` do the same in memory, cheaply, to revert to the last
  good models; :class:`EstimatorSnapshot` is the opaque in-memory copy.

The methods :meth:`BatchRecursiveOE.state_dict`, :meth:`BatchRecursiveOE.from_state_dict`,
:meth:`BatchRecursiveOE.snapshot` and :meth:`BatchRecursiveOE.restore` call these functions.
This module is the estimator's own serialisation: it reads and writes the estimator's
private learned state (``_model``, ``_info``, ``_info0``, ``_noise_var``, ``_u0``, ``_y0``,
``_offset_given``) and nothing else.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from numbers import Integral, Real
from typing import Any

import numpy as np

from .export import _check_keys, _finite_number
from .oe_model import OutputErrorModel
from .report import UpdateReport

__all__ = ["EstimatorSnapshot", "estimator_from_state", "restore", "snapshot", "state_dict"]


@dataclass(frozen=True, eq=False)
class EstimatorSnapshot:
    """Learned state of a :class:`BatchRecursiveOE`, from :meth:`BatchRecursiveOE.snapshot`.

    Opaque to the caller: give it back to :meth:`BatchRecursiveOE.restore`. The model and
    report are immutable and shared; the information matrix is a read-only copy.
    """

    structure: tuple
    model: OutputErrorModel | None
    information: np.ndarray | None
    noise_variance: float
    last_report: UpdateReport | None
    history_length: int


def state_dict(est: Any) -> dict[str, Any]:
    """Everything needed to continue estimating elsewhere, as a JSON-safe dict.

    An estimator rebuilt with :func:`estimator_from_state` from this dict (also after
    ``json.dumps`` / ``json.loads``: Python's :mod:`json` writes floats exactly) gives
    bit-identical models and reports on any later batch; a checkpoint without pickle.

    Parameters
    ----------
    est : BatchRecursiveOE
        The estimator to save.

    Returns
    -------
    dict
        ``schema`` (1), ``estimator`` (``"BatchRecursiveOE"``); the settings ``nb``,
        ``nf``, ``nk``, ``sample_time_s``, ``forgetting``, ``passes``, ``offset``,
        ``u_offset``, ``y_offset`` (the fixed offsets, or the starting value of the
        estimated one), ``stability_radius``, ``enable_adaptation``, ``tol``,
        ``min_samples``, ``initial_information`` (``R_0 = P_0^-1``, nested lists); the
        learned state ``model`` (:meth:`OutputErrorModel.to_dict` or None),
        ``information`` (``R_j``, nested lists, or None), ``noise_variance`` (None while
        unknown), ``offset_given`` (whether the estimated offset had a given starting
        value: it shapes the least-squares starts of the first batch) and
        ``last_report`` (the :class:`UpdateReport` as a dict, NaN written as None,
        +-inf as ``"inf"`` / ``"-inf"``; or None).

    Notes
    -----
    :attr:`BatchRecursiveOE.history` is not saved: the restored estimator starts with an
    empty history (its :attr:`BatchRecursiveOE.last_report` is restored).
    """
    return {
        "schema": _STATE_SCHEMA,
        "estimator": _STATE_KIND,
        "nb": est.nb,
        "nf": est.nf,
        "nk": est.nk,
        "sample_time_s": est.sample_time_s,
        "forgetting": est.forgetting,
        "passes": est.passes,
        "offset": est.offset,
        "u_offset": float(est._u0),
        "y_offset": float(est._y0),
        "stability_radius": est.stability_radius,
        "enable_adaptation": bool(est.enable_adaptation),
        "tol": est.tol,
        "min_samples": est.min_samples,
        "initial_information": est._info0.tolist(),
        "model": None if est._model is None else est._model.to_dict(),
        "information": None if est._info is None else est._info.tolist(),
        "noise_variance": (float(est._noise_var) if np.isfinite(est._noise_var)
                           else None),
        "offset_given": bool(est._offset_given),
        "last_report": (None if est.last_report is None
                        else _report_to_dict(est.last_report)),
    }


def estimator_from_state(
    d: Mapping[str, Any], *, cls: type
) -> Any:
    """Estimator rebuilt from :func:`state_dict` (e.g. read back with ``json.load``).

    Parameters
    ----------
    d : mapping
        A dict written by :func:`state_dict` (schema 1).
    cls : type
        The class to build (a subclass, for :meth:`BatchRecursiveOE.from_state_dict`).

    Returns
    -------
    BatchRecursiveOE
        Continues bit-identically to the estimator the dict was taken from; empty
        :attr:`~BatchRecursiveOE.history`, :attr:`~BatchRecursiveOE.last_report` restored.

    Raises
    ------
    ValueError
        Missing or unknown keys, an unknown schema, a value of the wrong type or shape,
        a non-finite number, a model whose structure differs from ``nb, nf, nk``; the
        message names the key.
    """
    _check_keys(d, _STATE_KEYS, "estimator state")
    if isinstance(d["schema"], bool) or d["schema"] != _STATE_SCHEMA:
        raise ValueError(f"key 'schema': expected {_STATE_SCHEMA}, got {d['schema']!r}")
    if d["estimator"] != _STATE_KIND:
        raise ValueError(f"key 'estimator': expected {_STATE_KIND!r}, got "
                         f"{d['estimator']!r}")
    ints = {k: _state_int(d, k) for k in ("nb", "nf", "nk", "passes", "min_samples")}
    nums = {k: _state_float(d, k) for k in ("sample_time_s", "forgetting", "u_offset",
                                            "y_offset", "stability_radius", "tol")}
    flags = {k: _state_bool(d, k) for k in ("enable_adaptation", "offset_given")}
    if not isinstance(d["offset"], str):
        raise ValueError(f"key 'offset': expected a string, got {d['offset']!r}")
    try:
        est = cls(ints["nb"], ints["nf"], ints["nk"], sample_time_s=nums["sample_time_s"],
                  forgetting=nums["forgetting"], passes=ints["passes"],
                  offset=d["offset"],  # type: ignore[arg-type]  # validated by __init__
                  u_offset=nums["u_offset"], y_offset=nums["y_offset"],
                  stability_radius=nums["stability_radius"],
                  enable_adaptation=flags["enable_adaptation"], tol=nums["tol"],
                  min_samples=ints["min_samples"])
    except ValueError as exc:
        raise ValueError(f"estimator state: {exc}") from exc
    n = est.n_params
    est._info0 = _state_matrix(d, "initial_information", n)
    model = None
    if d["model"] is not None:
        try:
            model = OutputErrorModel.from_dict(d["model"])
        except ValueError as exc:
            raise ValueError(f"key 'model': {exc}") from exc
        _check_model_structure(est, model, "model")
    info = None if d["information"] is None else _state_matrix(d, "information", n)
    if (model is None) != (info is None):
        raise ValueError("keys 'model' and 'information': both or neither must be None")
    noise_var = float("nan")
    if d["noise_variance"] is not None:
        noise_var = _state_float(d, "noise_variance")
        if noise_var < 0:
            raise ValueError(f"key 'noise_variance': must be >= 0, got {noise_var!r}")
    report = None
    if d["last_report"] is not None:
        report = _report_from_dict(d["last_report"])
        _check_model_structure(est, report.model, "last_report.model")
    est._model, est._info, est._noise_var = model, info, noise_var
    est._offset_given = flags["offset_given"]
    est.last_report = report
    return est


def snapshot(est: Any) -> EstimatorSnapshot:
    """A cheap, exact in-memory copy of the learned state of ``est``, for :func:`restore`.

    Copies the information matrix (a few parameters squared) and keeps references to the
    immutable model and report; the history is not copied (only its length is kept). The
    settings (public attributes such as :attr:`BatchRecursiveOE.forgetting`,
    :attr:`BatchRecursiveOE.enable_adaptation`) are not part of it.

    Parameters
    ----------
    est : BatchRecursiveOE
        The estimator.

    Returns
    -------
    EstimatorSnapshot
    """
    return EstimatorSnapshot(
        structure=_structure_key(est),
        model=est._model,
        information=None if est._info is None else _readonly_copy(est._info),
        noise_variance=est._noise_var,
        last_report=est.last_report,
        history_length=len(est.history),
    )


def restore(est: Any, snap: EstimatorSnapshot) -> None:
    """Revert ``est`` to the learned state of a :func:`snapshot` (e.g. the last good models).

    Afterwards the estimator continues exactly as it would have from the moment of the
    snapshot: same model, information matrix, noise variance and
    :attr:`~BatchRecursiveOE.last_report`. The reports appended to
    :attr:`~BatchRecursiveOE.history` since the snapshot are dropped (the list is truncated
    in place). The settings are left as they are.

    Parameters
    ----------
    est : BatchRecursiveOE
        The estimator to revert (modified in place).
    snap : EstimatorSnapshot
        A snapshot of an estimator of the same structure.

    Raises
    ------
    ValueError
        If ``snap`` is not an :class:`EstimatorSnapshot` or comes from an estimator of
        another structure (``nb, nf, nk``, offset mode, sample time, fixed offsets).
    """
    if not isinstance(snap, EstimatorSnapshot):
        raise ValueError(f"expected an EstimatorSnapshot, got {type(snap).__name__}")
    if snap.structure != _structure_key(est):
        raise ValueError(f"the snapshot is of an estimator with (nb, nf, nk, offset, "
                         f"sample_time_s, u_offset, y_offset, offset_given) = "
                         f"{snap.structure}, this one has {_structure_key(est)}")
    est._model = snap.model
    est._info = None if snap.information is None else snap.information.copy()
    est._noise_var = snap.noise_variance
    est.last_report = snap.last_report
    del est.history[snap.history_length:]


def _structure_key(est: Any) -> tuple:
    """What a snapshot must share with the estimator it is restored into (the fixed offsets
    are settings of the constructor: a snapshot does not carry them into another one)."""
    return (est.nb, est.nf, est.nk, est.offset, est.sample_time_s, est._u0, est._y0,
            est._offset_given)


def _check_model_structure(est: Any, model: OutputErrorModel, key: str) -> None:
    """ValueError naming ``key`` unless ``model`` has the structure and sample time of ``est``."""
    if (model.nb, model.nf, model.nk) != (est.nb, est.nf, est.nk):
        raise ValueError(f"key {key!r}: the model has nb={model.nb}, nf={model.nf}, "
                         f"nk={model.nk}; the estimator has nb={est.nb}, nf={est.nf}, "
                         f"nk={est.nk}")
    if model.sample_time_s != est.sample_time_s:
        raise ValueError(f"key {key!r}: the model's sample_time_s={model.sample_time_s!r} "
                         f"differs from the estimator's {est.sample_time_s!r}")


#: version of the :func:`state_dict` layout
_STATE_SCHEMA = 1
_STATE_KIND = "BatchRecursiveOE"
_STATE_KEYS = (
    "schema", "estimator", "nb", "nf", "nk", "sample_time_s", "forgetting", "passes",
    "offset", "u_offset", "y_offset", "stability_radius", "enable_adaptation", "tol",
    "min_samples", "initial_information", "model", "information", "noise_variance",
    "offset_given", "last_report",
)
_REPORT_FLOATS = ("fit_before_pct", "fit_after_pct", "candidate_fit_pct", "cost_before",
                  "cost_after")
_REPORT_INTS = ("n_samples", "passes", "evaluations")
_REPORT_BOOLS = ("accepted", "projected", "adaptation_enabled")


def _readonly_copy(a: np.ndarray) -> np.ndarray:
    """A read-only float copy of ``a``."""
    out = np.array(a, dtype=float, copy=True)
    out.setflags(write=False)
    return out


def _state_int(d: Mapping[str, Any], key: str) -> int:
    """``d[key]`` as an int (not a bool); ValueError naming the key."""
    val = d[key]
    if isinstance(val, bool) or not isinstance(val, Integral):
        raise ValueError(f"key {key!r}: expected an integer, got {val!r}")
    return int(val)


def _state_float(d: Mapping[str, Any], key: str) -> float:
    """``d[key]`` as a finite float (not a bool); ValueError naming the key."""
    return _finite_number(d[key], key)


def _state_bool(d: Mapping[str, Any], key: str) -> bool:
    """``d[key]`` as a bool (``True`` / ``False`` only); ValueError naming the key."""
    val = d[key]
    if not isinstance(val, bool | np.bool_):
        raise ValueError(f"key {key!r}: expected true or false, got {val!r}")
    return bool(val)


def _float_or_nan(val: Real) -> float:
    """``float(val)``; NaN where it does not fit a float (a 400-digit integer)."""
    try:
        return float(val)
    except OverflowError:
        return math.nan


def _state_matrix(d: Mapping[str, Any], key: str, n: int) -> np.ndarray:
    """``d[key]`` (nested lists) as a finite ``(n, n)`` float array."""
    val = d[key]
    if isinstance(val, str | bytes) or not isinstance(val, list | tuple | np.ndarray):
        raise ValueError(f"key {key!r}: expected a {n}x{n} nested list, got "
                         f"{type(val).__name__}")
    try:
        arr = np.array(val, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"key {key!r}: expected a {n}x{n} nested list of numbers") from exc
    if arr.shape != (n, n):
        raise ValueError(f"key {key!r}: expected shape ({n}, {n}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"key {key!r}: contains NaN or inf")
    if n and not np.allclose(arr, arr.T, rtol=1e-12, atol=0.0):
        raise ValueError(f"key {key!r}: must be symmetric")
    try:
        np.linalg.cholesky(arr)
    except np.linalg.LinAlgError as exc:
        raise ValueError(f"key {key!r}: must be positive definite") from exc
    return arr


def _json_float(x: float) -> float | str | None:
    """A float for JSON: NaN as None, +-inf as the strings "inf" / "-inf"."""
    if np.isnan(x):
        return None
    if np.isinf(x):
        return "inf" if x > 0 else "-inf"
    return float(x)


def _report_to_dict(report: UpdateReport) -> dict[str, Any]:
    """``report`` as a JSON-safe dict (model as a dict, NaN as None, +-inf as strings)."""
    out: dict[str, Any] = {}
    for fld in fields(report):
        val = getattr(report, fld.name)
        if fld.name == "model":
            out["model"] = val.to_dict()
        elif fld.name in _REPORT_FLOATS:
            out[fld.name] = _json_float(val)
        elif fld.name in _REPORT_BOOLS:
            out[fld.name] = bool(val)
        elif fld.name in _REPORT_INTS:
            out[fld.name] = int(val)
        else:
            out[fld.name] = val
    return out


def _report_from_dict(d: Any) -> UpdateReport:
    """Inverse of :func:`_report_to_dict`; ValueError naming ``last_report.<key>``."""
    if not isinstance(d, Mapping):
        raise ValueError(f"key 'last_report': expected a dict or None, got {type(d).__name__}")
    names = [fld.name for fld in fields(UpdateReport)]
    missing = [k for k in names if k not in d]
    unknown = sorted(str(k) for k in d if k not in names)
    if missing or unknown:
        raise ValueError(f"key 'last_report': missing key(s) {missing}, unknown key(s) "
                         f"{unknown}")
    kw: dict[str, Any] = {}
    try:
        kw["model"] = OutputErrorModel.from_dict(d["model"])
    except ValueError as exc:
        raise ValueError(f"key 'last_report.model': {exc}") from exc
    if not isinstance(d["reason"], str):
        raise ValueError(f"key 'last_report.reason': expected a string, got {d['reason']!r}")
    kw["reason"] = d["reason"]
    for key in _REPORT_FLOATS:
        val = d[key]
        if val is None:
            kw[key] = float("nan")
        elif isinstance(val, str) and val in ("inf", "-inf"):
            kw[key] = float(val)
        elif isinstance(val, Real) and not isinstance(val, bool) \
                and not math.isnan(_float_or_nan(val)):
            kw[key] = float(val)
        else:
            raise ValueError(f"key 'last_report.{key}': expected a number, None (NaN), "
                             f"'inf' or '-inf', got {val!r}")
    for key in _REPORT_INTS:
        val = d[key]
        if isinstance(val, bool) or not isinstance(val, Integral) or val < 0:
            raise ValueError(f"key 'last_report.{key}': expected a non-negative integer, "
                             f"got {val!r}")
        kw[key] = int(val)
    for key in _REPORT_BOOLS:
        val = d[key]
        if not isinstance(val, bool | np.bool_):
            raise ValueError(f"key 'last_report.{key}': expected true or false, got {val!r}")
        kw[key] = bool(val)
    return UpdateReport(**kw)
