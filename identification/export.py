"""Export of :class:`~identification.oe_model.OutputErrorModel`: JSON dicts, MATLAB, python-control.

* :func:`model_to_dict` / :func:`model_from_dict`: a JSON-safe dict, exact through
  :mod:`json` (models in open files, no pickle).
* :func:`model_to_matlab`: ``B``, ``F``, ``Ts``, ``num``, ``den`` and the offsets for MATLAB's
  ``idpoly(1, B, 1, 1, F, 0, Ts)`` / ``tf(num, den, Ts, 'Variable', 'z^-1')``, ready for
  ``scipy.io.savemat``.
* :func:`model_to_control`: a python-control ``TransferFunction`` (optional dependency).

The transfer functions of the last two map deviations, ``u - u_offset`` to ``y - y_offset``.
The methods :meth:`OutputErrorModel.to_dict`, :meth:`OutputErrorModel.from_dict`,
:meth:`OutputErrorModel.to_matlab` and :meth:`OutputErrorModel.to_control` call these
functions.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from numbers import Integral, Real
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

MAX_ORDER = 100
"""Most ``b`` or ``f`` coefficients of a model read from a dict or file (a clutch model has
3; a million would make every simulation take minutes)."""
MAX_DELAY = 10_000
"""Largest delay ``nk`` of a model read from a dict or file, samples."""

__all__ = ["model_from_dict", "model_to_control", "model_to_dict", "model_to_matlab"]

#: value of the ``structure`` key of a model dict
_STRUCTURE_TAG = "output-error"
_DICT_KEYS = ("structure", "b", "f", "nk", "sample_time_s", "u_offset", "y_offset")


def model_to_dict(model: Any) -> dict[str, Any]:
    """The model as a JSON-safe dict (lists of floats, an int, floats and a tag).

    Parameters
    ----------
    model : OutputErrorModel
        The model to write.

    Returns
    -------
    dict
        Keys ``structure`` (``"output-error"``), ``b``, ``f`` (lists of float), ``nk`` (int),
        ``sample_time_s`` (s), ``u_offset``, ``y_offset`` (float), the constructor's
        conventions. Written with Python's :mod:`json` (which prints the shortest repr of
        each float) and read back with :func:`model_from_dict`, the model is reproduced bit
        for bit; this is the format for saving models in open files without pickle.

    Examples
    --------
    >>> from identification import OutputErrorModel
    >>> m = OutputErrorModel([0.5], [-0.5], 1, sample_time_s=0.01)
    >>> model_from_dict(model_to_dict(m), cls=OutputErrorModel) == m
    True
    """
    return {
        "structure": _STRUCTURE_TAG,
        "b": [float(v) for v in model.b],
        "f": [float(v) for v in model.f],
        "nk": model.nk,
        "sample_time_s": model.sample_time_s,
        "u_offset": model.u_offset,
        "y_offset": model.y_offset,
    }


def model_from_dict(
    d: Mapping[str, Any], *, cls: type
) -> Any:
    """Model from a dict written by :func:`model_to_dict` (e.g. after ``json.load``).

    Parameters
    ----------
    d : mapping
        Keys ``structure`` (must be ``"output-error"``), ``b`` (non-empty list of numbers),
        ``f`` (list of numbers, may be empty), ``nk`` (int >= 0), ``sample_time_s`` (> 0),
        ``u_offset``, ``y_offset`` (numbers); no other keys.
    cls : type
        The class to build (a subclass, for :meth:`OutputErrorModel.from_dict`);
        ``identification.model_from_dict`` defaults it to :class:`OutputErrorModel`.

    Returns
    -------
    OutputErrorModel

    Raises
    ------
    ValueError
        A missing or unknown key, a value of the wrong type (a string, a bool, a float
        ``nk``, a nested list) or a non-finite number; the message names the key.
    """
    _check_keys(d, _DICT_KEYS, "model dict")
    if d["structure"] != _STRUCTURE_TAG:
        raise ValueError(f"key 'structure': expected {_STRUCTURE_TAG!r}, got "
                         f"{d['structure']!r}")
    b = _number_list(d["b"], "b", allow_empty=False)
    f = _number_list(d["f"], "f", allow_empty=True)
    for key, v in (("b", b), ("f", f)):
        if len(v) > MAX_ORDER:
            raise ValueError(f"key {key!r}: {len(v)} coefficients, more than the "
                             f"{MAX_ORDER} a model read from a file may have")
    nk = d["nk"]
    if not isinstance(nk, Integral) or isinstance(nk, bool) or nk < 0:
        raise ValueError(f"key 'nk': expected a non-negative integer, got {_short(nk)}")
    if nk > MAX_DELAY:
        raise ValueError(f"key 'nk': {_short(nk)} samples of delay, more than the {MAX_DELAY} a "
                         "model read from a file may have")
    ts = _finite_number(d["sample_time_s"], "sample_time_s")
    if ts <= 0:
        raise ValueError(f"key 'sample_time_s': must be positive, got {ts!r}")
    model = cls(b, f, int(nk), sample_time_s=ts,
                u_offset=_finite_number(d["u_offset"], "u_offset"),
                y_offset=_finite_number(d["y_offset"], "y_offset"))
    radius = float(np.max(np.abs(model.poles))) if f else 0.0
    if radius > 1.0 + 1e-9:  # on the circle (an integrator) is a model's choice
        logger.warning("the model read has a pole at |z| = %.4g, outside the unit circle: "
                       "its free-run simulation diverges", radius)
    return model


def model_to_matlab(model: Any) -> dict[str, Any]:
    """What MATLAB (System Identification / Control System Toolbox) needs, savemat-ready.

    Parameters
    ----------
    model : OutputErrorModel
        The model to export.

    Returns
    -------
    dict
        * ``B``: ``[0]*nk + b``, MATLAB's ``idpoly`` numerator (the leading zeros are the
          delay ``nk``), float array.
        * ``F``: ``[1, f...]``, float array.
        * ``Ts``: sample time, s.
        * ``num``, ``den``: the discrete transfer function in powers of ``z^-1``, of equal
          length ``max(nk + nb, nf + 1)`` (zero padded), float arrays.
        * ``nk``: the delay, samples (float, for MATLAB).
        * ``u_offset``, ``y_offset``: the operating point, floats.

    Notes
    -----
    The transfer function maps *deviations*:
    ``y(k) - y_offset = B(q)/F(q) (u(k) - u_offset)`` (``B`` carries the ``nk`` samples of
    delay). Save with ``scipy.io.savemat("model.mat", m.to_matlab())`` (1-D arrays become
    row vectors) and, in MATLAB::

        S = load('model.mat');
        sys = idpoly(1, S.B, 1, 1, S.F, 0, S.Ts);        % OE model B/F, delay in B
        G = tf(S.num, S.den, S.Ts, 'Variable', 'z^-1');  % same transfer function
        y = S.y_offset + lsim(G, u - S.u_offset);        % = m.simulate(u), u a column

    (or ``sim(sys, u - S.u_offset) + S.y_offset``). Both start at rest at the operating
    point, as :meth:`OutputErrorModel.simulate` does by default.
    """
    num, den = model._num_den()  # both of length order + 1 = max(nk + nb, nf + 1)
    return {
        "B": np.concatenate([np.zeros(model.nk), model.b]).astype(float),
        "F": np.concatenate([[1.0], model.f]).astype(float),
        "Ts": model.sample_time_s,
        "num": num,
        "den": den,
        "nk": float(model.nk),
        "u_offset": model.u_offset,
        "y_offset": model.y_offset,
    }


def model_to_control(model: Any) -> Any:
    """The deviation system as a python-control ``TransferFunction`` (discrete time).

    ``control.TransferFunction(num, den, dt=sample_time_s)`` with ``num``, ``den`` as in
    :func:`model_to_matlab` (equal lengths, so the coefficients in ``z^-1`` are also those in
    descending powers of ``z``). python-control is an optional dependency
    (``pip install clutch-ilc[control]``, i.e. ``pip install control``).

    Parameters
    ----------
    model : OutputErrorModel
        The model to export.

    Returns
    -------
    control.TransferFunction
        Maps the *deviations* ``u - u_offset`` to ``y - y_offset``: a transfer function has
        no operating point. With ``m = model``::

            t, dy = control.forced_response(m.to_control(), inputs=u - m.u_offset)
            y = dy + m.y_offset        # = m.simulate(u)

    Raises
    ------
    ImportError
        If python-control is not installed.
    """
    try:
        import control
    except ImportError as exc:
        raise ImportError(
            "OutputErrorModel.to_control needs python-control: "
            "pip install clutch-ilc[control] (or pip install control)") from exc
    num, den = model._num_den()
    return control.TransferFunction(num, den, model.sample_time_s)


def _check_keys(d: Any, keys: Any, what: str) -> None:
    """ValueError unless ``d`` is a mapping with exactly ``keys`` (``what`` names it)."""
    if not isinstance(d, Mapping):
        raise ValueError(f"expected a dict, got {type(d).__name__}")
    missing = [k for k in keys if k not in d]
    if missing:
        raise ValueError(f"{what} is missing key(s) {missing}")
    unknown = sorted(str(k) for k in d if k not in keys)
    if unknown:
        raise ValueError(f"{what} has unknown key(s) {unknown}")


def _finite_number(value: Any, key: str) -> float:
    """``value`` as a finite float; ValueError naming ``key`` for a bool, a string, NaN/inf."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"key {key!r}: expected a number, got {type(value).__name__} "
                         f"{value!r}")
    try:
        out = float(value)
    except OverflowError:  # a JSON integer of 400 digits
        out = math.inf
    if not np.isfinite(out):
        raise ValueError(f"key {key!r}: must be finite, got {_short(value)}")
    return out


def _short(value: Any) -> str:
    """``repr(value)``, cut to 60 characters (a crafted file's 400-digit number)."""
    r = repr(value)
    return r if len(r) <= 60 else f"{r[:30]}...{r[-10:]} ({len(r)} characters)"


def _number_list(value: Any, key: str, *, allow_empty: bool) -> list[float]:
    """``value`` (list, tuple or 1-D array of numbers) as a list of finite floats."""
    if isinstance(value, np.ndarray):
        if value.ndim != 1:
            raise ValueError(f"key {key!r}: expected a 1-D list of numbers, got shape "
                             f"{value.shape}")
        value = value.tolist()
    if not isinstance(value, list | tuple):
        raise ValueError(f"key {key!r}: expected a list of numbers, got "
                         f"{type(value).__name__}")
    if not value and not allow_empty:
        raise ValueError(f"key {key!r}: must not be empty")
    return [_finite_number(v, key) for v in value]
