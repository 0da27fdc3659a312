"""What goes into one low-level LP: the three models, gamma, p1 and the past, validated.

:func:`make_lp_data` checks every input once (models strictly stable and finite, gamma > 0,
p1 within the pressure bounds, the slip at the switch in [0, 1]) and returns the numbers as
an :class:`LPData`; a refused input raises :class:`Refused` with a status instead of
reaching a solver. Units: bar for pressures, command units for the command, normalised
travel per unit of the piston model's input for gamma.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from identification import OutputErrorModel
from ilc.lowlevel.spec import LPSpec

INF = math.inf

# statuses of refused inputs
MODEL_INVALID = "model_invalid"
MODEL_UNSTABLE = "model_unstable"
INVALID_INPUT = "invalid_input"


@runtime_checkable
class IOModel(Protocol):
    """What the low level needs of a model (:class:`identification.OutputErrorModel` has it).

    ``F(q) (y(k) - y_offset) = B(q) (u(k - nk) - u_offset)`` with ``B = b[0] + b[1] q^-1 +
    ...`` and ``F = 1 + f[0] q^-1 + ... + f[nf-1] q^-nf``.
    """

    b: np.ndarray
    f: np.ndarray
    nk: int
    u_offset: float
    y_offset: float


class Refused(ValueError):
    """An input the low level will not solve for; ``status`` says which kind."""

    def __init__(self, status: str, message: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class LPData:
    """The numbers of one low-level problem (everything that changes between engagements).

    Build with :func:`make_lp_data`, which validates them.

    Attributes
    ----------
    filling, slip_pressure, slip : OutputErrorModel
        Filling-phase pressure (command -> bar), slip-phase pressure (command -> bar) and
        slip (command -> normalised slip) models.
    gamma : float
        Piston model gain, normalised travel per unit of its input (bar or command units).
    p1_bar : float
        Pressure at the phase switch (1f), bar.
    s_init : float
        Slip wanted at K1 (the start of the slip phase), dimensionless.
    u_past, p_past : ndarray
        Commands and pressures before k = 0, chronological (last element is k = -1);
        older samples repeat the first element.
    p_contact_max_bar : float
        Upper bound of the pressure at the contact sample K1-N, bar (``inf``: none).
    """

    filling: OutputErrorModel
    slip_pressure: OutputErrorModel
    slip: OutputErrorModel
    gamma: float
    p1_bar: float
    s_init: float
    u_past: np.ndarray
    p_past: np.ndarray
    p_contact_max_bar: float = INF

    @property
    def orders(self) -> tuple[tuple[int, int, int], ...]:
        """``(nb, nf, nk)`` of the three models; part of the key of every cached problem."""
        return tuple((m.nb, m.nf, m.nk) for m in (self.filling, self.slip_pressure, self.slip))

    def theta(self) -> np.ndarray:
        """The parameter vector ``[1, f1, b1, f2, b2, fs, bs, gamma]``."""
        parts = [np.ones(1)]
        for m in (self.filling, self.slip_pressure, self.slip):
            parts += [m.f, m.b]
        parts.append(np.array([self.gamma]))
        return np.concatenate(parts)


def _coefficients(v: object, name: str, which: str) -> np.ndarray:
    """A model's ``b`` or ``f`` as a 1-D float array; ``Refused`` for what is not real
    numbers or has more than one dimension (never parsed, never flattened)."""
    arr = np.atleast_1d(np.asarray(v))
    if arr.dtype.kind not in "iuf" or arr.ndim != 1:
        raise Refused(MODEL_INVALID, f"{name}: {which} must be a 1-D array of real numbers, "
                      f"got {arr.ndim}-D {arr.dtype}")
    return arr.astype(float)


def validated_model(model: IOModel, name: str = "model") -> OutputErrorModel:
    """An :class:`IOModel` as a validated, strictly stable :class:`OutputErrorModel`.

    Raises
    ------
    Refused
        ``model_invalid`` (missing attributes, NaN/inf, bad ``nk``) or ``model_unstable``
        (a root of ``z^nf + f[0] z^(nf-1) + ... + f[nf-1]`` with modulus >= 1).
    """
    try:
        b = _coefficients(model.b, name, "b")
        f = _coefficients(model.f, name, "f")
        nk = model.nk
        u_off = float(getattr(model, "u_offset", 0.0))
        y_off = float(getattr(model, "y_offset", 0.0))
    except (AttributeError, TypeError, ValueError) as exc:
        raise Refused(MODEL_INVALID, f"{name}: not a usable model ({exc})") from exc
    if isinstance(nk, bool) or not isinstance(nk, int | np.integer) or nk < 0:
        raise Refused(MODEL_INVALID, f"{name}: delay nk must be an integer >= 0, got {nk!r}")
    try:
        m = OutputErrorModel(b, f, int(nk), u_offset=u_off, y_offset=y_off)
    except ValueError as exc:
        raise Refused(MODEL_INVALID, f"{name}: {exc}") from exc
    if m.nf:
        radius = float(np.max(np.abs(np.roots(np.concatenate([[1.0], m.f])))))
        if not radius < 1.0:
            raise Refused(MODEL_UNSTABLE,
                          f"{name}: unstable F (largest pole modulus {radius:.6g} >= 1)")
    return m


def _finite_number(name: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer) \
            or not math.isfinite(v):
        raise Refused(INVALID_INPUT, f"{name} must be a finite number, got {v!r}")
    return float(v)


def _past_array(value, default: float, name: str) -> np.ndarray:
    try:
        arr = np.atleast_1d(np.asarray(default if value is None else value,
                                       dtype=float)).ravel()
    except (TypeError, ValueError):
        raise Refused(INVALID_INPUT, f"{name} must be numbers, got {value!r}") from None
    if arr.size == 0 or not np.all(np.isfinite(arr)):
        raise Refused(INVALID_INPUT, f"{name} must be finite and non-empty, got {value!r}")
    return arr


def make_lp_data(spec: LPSpec, models, gamma: float, p1_bar: float, *, s_init: float = 0.9,
                 u_past=None, p_past=None, p_contact_max_bar: float | None = None) -> LPData:
    """Validate the inputs of one low-level problem.

    Parameters
    ----------
    spec : LPSpec
    models : sequence of three IOModel
        Filling-phase pressure, slip-phase pressure and slip models.
    gamma : float
        Piston model gain (> 0).
    p1_bar : float
        Pressure at the switch, bar, within the pressure bounds.
    s_init : float
        Slip wanted at K1, in [0, 1].
    u_past, p_past : float or array_like, optional
        Commands and pressures before k = 0 (chronological); default: the filling model's
        offsets (at rest).
    p_contact_max_bar : float, optional
        Upper bound of the pressure at the contact sample K1-N, bar (None: none).

    Raises
    ------
    Refused
        With ``status`` ``model_invalid``, ``model_unstable`` or ``invalid_input``.
    """
    try:
        m1, m2, ms = models
    except (TypeError, ValueError) as exc:
        raise Refused(MODEL_INVALID, f"models must be three models ({exc})") from exc
    fill = validated_model(m1, "filling pressure model")
    slipp = validated_model(m2, "slip-phase pressure model")
    slip = validated_model(ms, "slip model")
    gamma = _finite_number("gamma", gamma)
    p1 = _finite_number("p1_bar", p1_bar)
    s0 = _finite_number("s_init", s_init)
    if not gamma > 0:
        raise Refused(INVALID_INPUT, f"gamma must be > 0, got {gamma}")
    if not spec.p_lb_bar <= p1 <= spec.p_ub_bar:
        raise Refused(INVALID_INPUT, f"p1_bar={p1} outside the pressure bounds "
                      f"[{spec.p_lb_bar}, {spec.p_ub_bar}]")
    if not 0.0 <= s0 <= 1.0:
        raise Refused(INVALID_INPUT, f"s_init must be in [0, 1], got {s0}")
    cap = INF if p_contact_max_bar is None else p_contact_max_bar
    if isinstance(cap, bool) or not isinstance(cap, int | float | np.floating | np.integer) \
            or math.isnan(cap) or not cap > spec.p_lb_bar:
        raise Refused(INVALID_INPUT, f"p_contact_max_bar must be a number above "
                      f"p_lb_bar={spec.p_lb_bar} (or None), got {p_contact_max_bar!r}")
    return LPData(filling=fill, slip_pressure=slipp, slip=slip, gamma=gamma, p1_bar=p1,
                  s_init=s0, u_past=_past_array(u_past, fill.u_offset, "u_past"),
                  p_past=_past_array(p_past, fill.y_offset, "p_past"),
                  p_contact_max_bar=float(cap))
