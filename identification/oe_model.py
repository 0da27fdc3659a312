"""Discrete-time output-error (OE) models of the clutch pressure and slip.

Model structure
---------------
An :class:`OutputErrorModel` is the SISO discrete-time model

.. math::

    F(q)\\,(y(k) - y_0) = B(q)\\,(u(k - n_k) - u_0)

with, in the backward shift operator :math:`q^{-1}`,

* ``B(q) = b[0] + b[1] q^-1 + ... + b[nb-1] q^-(nb-1)``
* ``F(q) = 1 + f[0] q^-1 + ... + f[nf-1] q^-nf``
* ``nk`` samples of input delay,
* ``u_offset`` (:math:`u_0`) and ``y_offset`` (:math:`y_0`) the operating point: the input at
  which the output rests at ``y_offset``.

With both offsets 0 this is exactly ``y(k) = B(q)/F(q) u(k - nk)`` (MATLAB's ``idpoly(1, B,
1, 1, F)`` with ``nk`` leading zeros in ``B``). The dynamics act on the *deviations*
``u - u_offset`` and ``y - y_offset``; every method takes and returns absolute signals.

Offset convention for clutch data
---------------------------------
* Valve pressure: ``u_offset`` is the dead-zone current (the pressure is 0 bar below about
  0.13 A), ``y_offset = 0``. A filling segment that starts at rest (current below the dead
  zone, pressure 0) is simulated with the default initial condition.
* Slip: the slip model has a pole near 1 (nearly an integrator), so the offset is put on the
  input: ``u_offset`` is the "kiss point" command at which the clutch transmits no torque and
  the slip stays where it is. An output offset ``y_offset = c / F(1)`` would be ill
  conditioned there. The slip segment starts at its measured value (about 1), given as past
  outputs (``y_past``).

Initial conditions
------------------
Initial conditions are given as *past values* (input/output form), which is how the optimiser
carries the state across the filling/slip switch:

* ``y_past``: outputs at ``k < 0``; a scalar (held constant) or an array of length ``nf``,
  oldest first, most recent (``y(-1)``) last.
* ``u_past``: inputs at ``k < 0``; a scalar or an array of length ``nb + nk - 1``, oldest first.
* ``None`` (default): at rest at the operating point, ``y_past = y_offset`` and
  ``u_past = u_offset``: zero initial conditions of the deviation system (DESIGN.md's "zero
  initial conditions" when the offsets are 0).

A state-space initial state ``x0`` of :meth:`OutputErrorModel.to_ss` is accepted as well;
:meth:`OutputErrorModel.state_from_past` converts past values into that state.

State-space form
----------------
:meth:`OutputErrorModel.to_ss` returns the observer canonical form of order
``n = max(nf, nb + nk - 1)`` of the deviation system ``u - u_offset -> y - y_offset``::

    A = [[-a1, 1, 0, ...], [-a2, 0, 1, ...], ..., [-an, 0, ..., 0]]
    B = c[1:] - a * c[0],   C = [1, 0, ..., 0],   D = c[0]

where ``a`` is ``f`` padded with zeros to ``n`` and ``c = [0]*nk + b`` padded to ``n + 1``. The
state is the one of ``scipy.signal.lfilter`` (transposed direct form II), so
``x(0) = state_from_past(y_past, u_past)``.

Files and other tools
---------------------
:meth:`OutputErrorModel.to_dict` / :meth:`OutputErrorModel.from_dict` (a JSON-safe dict, exact
through :mod:`json`), :meth:`OutputErrorModel.to_matlab` (``idpoly`` / ``tf`` data for
MATLAB) and :meth:`OutputErrorModel.to_control` (a python-control ``TransferFunction``) are
implemented in :mod:`identification.export`. The transfer functions of the last two map
deviations, ``u - u_offset`` to ``y - y_offset``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy import signal

from . import _kernels, export

__all__ = ["OutputErrorModel", "filter_coefficients", "initial_state", "nrmse_fit", "poles_within",
           "stabilized_f"]

ArrayLike = float | Sequence[float] | np.ndarray


def nrmse_fit(y: ArrayLike, yhat: ArrayLike) -> float | np.ndarray:
    """Normalised root-mean-square fit in percent (MATLAB's ``compare`` fit).

    ``100 (1 - ||y - yhat|| / ||y - mean(y)||)``: 100 for a perfect prediction, 0 for a
    prediction as good as the mean of ``y``, negative when worse.

    Parameters
    ----------
    y : array_like
        Measured output, shape ``(N,)`` or ``(N, m)`` (then one fit per column, along axis 0).
    yhat : array_like
        Predicted output, the same shape as ``y``.

    Returns
    -------
    float or ndarray
        The fit in percent; NaN where ``y`` is constant (the fit is undefined).

    Raises
    ------
    ValueError
        If the shapes differ, the arrays are empty or contain NaN/inf.
    """
    y_arr = np.asarray(y, dtype=float)
    yhat_arr = np.asarray(yhat, dtype=float)
    if y_arr.shape != yhat_arr.shape:
        raise ValueError(f"y and yhat must have the same shape, got {y_arr.shape} and "
                         f"{yhat_arr.shape}")
    if y_arr.ndim not in (1, 2) or y_arr.shape[0] == 0:
        raise ValueError(f"y must be a non-empty 1-D or 2-D array, got shape {y_arr.shape}")
    if not (np.all(np.isfinite(y_arr)) and np.all(np.isfinite(yhat_arr))):
        raise ValueError("y and yhat must be finite (no NaN or inf)")
    num = np.linalg.norm(y_arr - yhat_arr, axis=0)
    den = np.linalg.norm(y_arr - y_arr.mean(axis=0), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        fit = np.where(den > 0, 100.0 * (1.0 - num / np.where(den > 0, den, 1.0)), np.nan)
    return float(fit) if y_arr.ndim == 1 else fit


POLE_MARGIN = 1e-12
"""Relative margin of the stability checks (``poles_within(f, radius * (1 - POLE_MARGIN))``):
the step-down test and ``np.roots`` can disagree by rounding for a pole at the radius; one
this close counts as outside, so a model that passes has ``max |poles| <= radius`` by
``np.roots`` too."""


MAX_ORDER = 1000
"""Most coefficients of ``b`` or ``f`` of a model or an estimator (a clutch model has 3;
beyond this every simulation is a matter of minutes)."""
MAX_DELAY = 10_000
"""Largest delay ``nk``, samples."""
MAX_STEP_SAMPLES = 10_000_000
"""Longest :meth:`OutputErrorModel.step_response`, samples (80 MB of float64; an engagement
has a few hundred): a longer one is a typo, not a request for terabytes."""


def integer_in(value: Any, name: str, low: int, high: int) -> int:
    """``value`` as an int in ``[low, high]`` (an integral float such as 3.0 too), else
    ``ValueError`` naming ``name``; a bool, a text or None is refused."""
    ok = not isinstance(value, bool | str | bytes) and value is not None
    try:
        v = int(value) if ok else None
        ok = ok and v == value
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok or not low <= v <= high:  # type: ignore[operator]
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    return int(v)  # type: ignore[arg-type]


def finite_real(value: Any, name: str) -> float:
    """``value`` as a finite float, else ``ValueError`` naming ``name`` (a bool, a text or
    None is refused)."""
    try:
        v = float(value) if not isinstance(value, bool | str | bytes) else math.nan
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return v


def poles_within(f: ArrayLike, radius: float = 1.0) -> bool:
    """Whether every root of ``z^n + f[0] z^(n-1) + ... + f[n-1]`` (the poles of ``1 / F``)
    lies strictly inside ``|z| < radius``, without computing the roots.

    The Schur-Cohn step-down recursion on ``F(radius z)``: the polynomial's reflection
    coefficients all lie in (-1, 1) exactly when its roots lie inside the unit circle. A few
    dozen float operations for the orders of these models, against ~100 us for
    ``np.roots`` (an eigenvalue problem); the estimator asks it of every candidate step.
    Empty ``f``: True (no poles); a non-finite coefficient: False. ValueError for a radius
    that is not a positive finite number.
    """
    r = float(radius)
    if not (math.isfinite(r) and r > 0.0):
        raise ValueError(f"radius must be a positive finite number, got {radius!r}")
    a = [1.0]
    scale = 1.0
    for v in f:
        scale /= r
        a.append(float(v) * scale)
    n = len(a) - 1
    while n > 0:
        k = a[n]
        if not abs(k) < 1.0:  # NaN too
            return False
        d = 1.0 - k * k
        a = [(a[i] - k * a[n - i]) / d for i in range(n)]
        n -= 1
    return True


def filter_coefficients(b: np.ndarray, f: np.ndarray, nk: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """``lfilter`` numerator and denominator of ``B(q) q^-nk / F(q)``, both padded to the
    order plus one (``max(len(f), len(b) + nk - 1) + 1``); ``f`` without its leading 1.
    :meth:`OutputErrorModel._num_den`; the estimator forms a candidate's filter with it
    without building a model."""
    nb, nf = len(b), len(f)
    n = max(nf, nb + nk - 1)
    num = np.zeros(n + 1)
    num[nk:nk + nb] = b
    den = np.zeros(n + 1)
    den[0] = 1.0
    den[1:nf + 1] = f
    return num, den


def initial_state(num: np.ndarray, den: np.ndarray, y_past_dev: ArrayLike,
                  u_past_dev: ArrayLike) -> np.ndarray:
    """The ``lfilter`` state (transposed direct form II) of :func:`filter_coefficients`'
    filter equivalent to past values, as deviations from the offsets.

    ``y_past_dev`` holds the ``nf`` past outputs, ``u_past_dev`` the ``nb + nk - 1`` past
    inputs, oldest first (their lengths give ``nf`` and ``nb + nk - 1``). Returns ``x0`` of
    length ``len(num) - 1``: ``x_i(0) = sum_{j>=i} (-den_j dy(i-1-j) + num_j du(i-1-j))``.
    :meth:`OutputErrorModel.state_from_past`. Compiled: the same sum in the same order
    (:func:`identification._kernels.initial_state`, which the estimator's passes call).
    """
    def arr(x: ArrayLike, name: str) -> np.ndarray:
        return np.ascontiguousarray(_as_1d_finite(x, name, allow_empty=True))

    num_, den_ = arr(num, "num"), arr(den, "den")
    yp, up = arr(y_past_dev, "y_past_dev"), arr(u_past_dev, "u_past_dev")
    if num_.size < 1 or den_.size != num_.size:
        raise ValueError(f"num and den must have the same length (at least 1), got "
                         f"{num_.size} and {den_.size}")
    n = num_.size - 1
    if yp.size > n or up.size > n:
        raise ValueError(f"y_past_dev and u_past_dev hold at most len(num) - 1 = {n} past "
                         f"values, got {yp.size} and {up.size}")
    return _kernels.initial_state(num_, den_, yp, up)


def stabilized_f(f: np.ndarray, radius: float) -> np.ndarray:
    """The denominator ``f`` with its poles moved within ``radius``.

    Poles outside the unit circle are reflected to ``1 / conj(p)``, poles still beyond
    ``radius`` pulled radially just inside it (``radius (1 - 1e-9)``, so that recomputed
    roots stay within it despite rounding). The arithmetic of
    :meth:`OutputErrorModel.stabilized`, which calls it; the estimator calls it on every
    projected step without building a model.

    Parameters
    ----------
    f : ndarray
        Denominator coefficients without the leading 1 (``F = 1 + f[0] q^-1 + ...``),
        finite, non-empty.
    radius : float
        Largest pole magnitude, ``0 < radius <= 1`` (not checked here: the callers do).

    Returns
    -------
    ndarray
        The new coefficients, same length as ``f``.
    """
    coeffs = np.concatenate([[1.0], f])
    nf = coeffs.size - 1
    if not (nf >= 1 and coeffs.dtype == _FLOAT64 and coeffs[-1] != 0.0
            and math.isfinite(coeffs.sum())):
        return _stabilized_f_reference(coeffs, radius)
    # np.roots(coeffs) without its generic steps (no leading or trailing zeros to strip):
    # the eigenvalues of the same companion matrix, real if all are real
    companion = np.zeros((nf, nf))
    companion[0, :] = -coeffs[1:] / coeffs[0]
    companion.ravel()[nf::nf + 1] = 1.0  # the sub-diagonal
    q = _moved_poles(np.linalg.eigvals(companion).astype(complex), radius)
    # np.poly(q): the same convolutions (the real part is what np.poly returns for
    # conjugate pairs, and what np.real takes otherwise)
    a = np.ones((1,), dtype=complex)
    for zero in q:
        a = np.convolve(a, np.array([1, -zero], dtype=complex), mode="full")
    return a.real[1:].copy()


_FLOAT64 = np.dtype(np.float64)


def _moved_poles(p: np.ndarray, radius: float) -> np.ndarray:
    """Poles ``p`` (complex) reflected inside the unit circle, then pulled within
    ``radius (1 - 1e-9)``: the arithmetic of :func:`stabilized_f` (``np.where`` of both
    branches; a branch no pole takes is not computed, which changes no value)."""
    mag = np.abs(p)
    outside = mag > 1.0
    if outside.any():
        q = np.where(outside, 1.0 / np.conj(p), p)
        mag_q = np.abs(q)
    else:
        q, mag_q = p, mag
    target = radius * (1.0 - 1e-9)
    beyond = mag_q > target
    if beyond.any():
        q = np.where(beyond, q * (target / np.maximum(mag_q, 1e-300)), q)
    return q


def _stabilized_f_reference(coeffs: np.ndarray, radius: float) -> np.ndarray:
    """:func:`stabilized_f` through ``np.roots`` and ``np.poly`` (``coeffs = [1, f]``), for
    the cases its direct path does not cover (trailing zeros, a non-float or non-finite
    ``f``)."""
    p = np.roots(coeffs).astype(complex)
    return np.real(np.poly(_moved_poles(p, radius)))[1:]


def _real(x: Any, name: str) -> np.ndarray:
    """``x`` as a float array; ValueError naming ``name`` for text, complex numbers or other
    things that are not real numbers (``np.asarray(x, dtype=float)`` parses ``"1"`` and drops
    an imaginary part with only a warning)."""
    try:
        arr = np.asarray(x)
        kind = arr.dtype.kind
        if kind == "O" and any(isinstance(v, str | bytes | complex) for v in arr.flat):
            kind = "U"
        if kind in "biufO":
            return arr.astype(float, copy=False)
    except (TypeError, ValueError):
        pass
    raise ValueError(f"{name} must be real numbers, got {x!r:.60}")


def _as_1d_finite(x: Any, name: str, *, allow_empty: bool = False) -> np.ndarray:
    """``x`` as a 1-D float array; ValueError naming ``name`` if it is not real numbers,
    not finite or not 1-D."""
    arr = _real(x, name)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {arr.shape}")
    if arr.size == 0 and not allow_empty:
        raise ValueError(f"{name} must not be empty")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def _past(value: ArrayLike | None, n: int, rest: float, name: str) -> np.ndarray:
    """Past values as an array of length ``n`` (oldest first); ``None`` means at ``rest``."""
    if value is None:
        return np.full(n, rest)
    arr = _real(value, name)
    if arr.ndim == 0:
        if not np.isfinite(arr):
            raise ValueError(f"{name} contains NaN or inf")
        return np.full(n, float(arr))
    if arr.ndim != 1 or arr.size != n:
        raise ValueError(f"{name} must be a scalar or an array of length {n} (oldest first), "
                         f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr.copy()


class OutputErrorModel:
    """SISO output-error model ``F(q) (y(k) - y_offset) = B(q) (u(k-nk) - u_offset)``.

    See the module docstring for the polynomial, offset and initial-condition conventions.

    Parameters
    ----------
    b : array_like
        Numerator coefficients ``b[0] + b[1] q^-1 + ...`` (``nb = len(b) >= 1``).
    f : array_like
        Denominator coefficients without the leading 1: ``F = 1 + f[0] q^-1 + ...``
        (``nf = len(f) >= 0``).
    nk : int, default 1
        Input delay in samples (``>= 0``).
    sample_time_s : float, default 1.0
        Sample time, s.
    u_offset, y_offset : float, default 0.0
        Operating point: input (e.g. A) at which the output rests at ``y_offset`` (e.g. bar).

    Examples
    --------
    >>> m = OutputErrorModel(b=[0.5], f=[-0.5], nk=1)
    >>> m.simulate([1.0, 1.0, 1.0]).tolist()
    [0.0, 0.5, 0.75]
    """

    __slots__ = ("_b", "_f", "_nk", "_sample_time_s", "_u_offset", "_y_offset")

    def __init__(
        self,
        b: ArrayLike,
        f: ArrayLike,
        nk: int = 1,
        *,
        sample_time_s: float = 1.0,
        u_offset: float = 0.0,
        y_offset: float = 0.0,
    ) -> None:
        arrays = []
        for name, v in (("b", b), ("f", f)):
            # real numbers (text was parsed: '0.5' and b'1' made models), and a copy: the
            # caller's array may change
            arr = np.array(_real(v, name), dtype=float)
            if arr.ndim > 1:
                raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
            arrays.append(arr.reshape(-1))
        b_arr = _as_1d_finite(arrays[0], "b")
        f_arr = _as_1d_finite(arrays[1], "f", allow_empty=True)
        for name, arr in (("b", b_arr), ("f", f_arr)):
            if arr.size > MAX_ORDER:
                raise ValueError(f"{name} has {arr.size} coefficients, more than {MAX_ORDER}")
        nk = integer_in(nk, "nk", 0, MAX_DELAY)
        sample_time_s = finite_real(sample_time_s, "sample_time_s")
        if not sample_time_s > 0:
            raise ValueError(f"sample_time_s must be positive and finite, got {sample_time_s!r}")
        u_offset = finite_real(u_offset, "u_offset")
        y_offset = finite_real(y_offset, "y_offset")
        b_arr.setflags(write=False)
        f_arr.setflags(write=False)
        self._b = b_arr
        self._f = f_arr
        self._nk = int(nk)
        self._sample_time_s = float(sample_time_s)
        self._u_offset = float(u_offset)
        self._y_offset = float(y_offset)

    # ------------------------------------------------------------------ structure
    @property
    def b(self) -> np.ndarray:
        """Numerator coefficients (read-only), ``B = b[0] + b[1] q^-1 + ...``."""
        return self._b

    @property
    def f(self) -> np.ndarray:
        """Denominator coefficients without the leading 1 (read-only)."""
        return self._f

    @property
    def nk(self) -> int:
        """Input delay, samples."""
        return self._nk

    @property
    def nb(self) -> int:
        """Number of numerator coefficients."""
        return self._b.size

    @property
    def nf(self) -> int:
        """Number of denominator coefficients (order of F)."""
        return self._f.size

    @property
    def order(self) -> int:
        """State dimension of :meth:`to_ss`: ``max(nf, nb + nk - 1)``."""
        return max(self.nf, self.nb + self.nk - 1)

    @property
    def n_u_past(self) -> int:
        """Number of past inputs the model needs: ``nb + nk - 1``."""
        return self.nb + self.nk - 1

    @property
    def sample_time_s(self) -> float:
        """Sample time, s."""
        return self._sample_time_s

    @property
    def u_offset(self) -> float:
        """Input operating point (input at which the output rests at ``y_offset``)."""
        return self._u_offset

    @property
    def y_offset(self) -> float:
        """Output operating point."""
        return self._y_offset

    def replace(self, **changes: Any) -> OutputErrorModel:
        """A copy with some of ``b, f, nk, sample_time_s, u_offset, y_offset`` changed."""
        kw: dict[str, Any] = {
            "b": self._b, "f": self._f, "nk": self._nk, "sample_time_s": self._sample_time_s,
            "u_offset": self._u_offset, "y_offset": self._y_offset,
        }
        unknown = set(changes) - set(kw)
        if unknown:
            raise TypeError(f"unknown fields: {sorted(unknown)}")
        kw.update(changes)
        return OutputErrorModel(kw.pop("b"), kw.pop("f"), kw.pop("nk"), **kw)

    def __repr__(self) -> str:
        return (f"OutputErrorModel(b={self._b.tolist()!r}, f={self._f.tolist()!r}, "
                f"nk={self._nk}, sample_time_s={self._sample_time_s!r}, "
                f"u_offset={self._u_offset!r}, y_offset={self._y_offset!r})")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, OutputErrorModel):
            return NotImplemented
        return (self._nk == other._nk and np.array_equal(self._b, other._b)
                and np.array_equal(self._f, other._f)
                and self._sample_time_s == other._sample_time_s
                and self._u_offset == other._u_offset and self._y_offset == other._y_offset)

    __hash__ = None  # type: ignore[assignment]  # mutable-looking numpy content

    # ------------------------------------------------------------------ filter form
    def _num_den(self) -> tuple[np.ndarray, np.ndarray]:
        """``lfilter`` numerator and denominator, both padded to length ``order + 1``."""
        return filter_coefficients(self._b, self._f, self._nk)

    def _past_deviations(
        self, y_past: ArrayLike | None, u_past: ArrayLike | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Past values as deviations from the offsets: (y of length nf, u of length nb+nk-1)."""
        yp = _past(y_past, self.nf, self._y_offset, "y_past") - self._y_offset
        up = _past(u_past, self.n_u_past, self._u_offset, "u_past") - self._u_offset
        return yp, up

    def state_from_past(
        self, y_past: ArrayLike | None = None, u_past: ArrayLike | None = None
    ) -> np.ndarray:
        """State ``x(0)`` of :meth:`to_ss` equivalent to the given past values.

        Parameters
        ----------
        y_past : float or array_like, optional
            Outputs at ``k < 0`` (scalar held, or ``nf`` values oldest first). Default: at rest
            at ``y_offset``.
        u_past : float or array_like, optional
            Inputs at ``k < 0`` (scalar held, or ``nb + nk - 1`` values oldest first). Default:
            at rest at ``u_offset``.

        Returns
        -------
        ndarray, shape (order,)
            ``x_i(0) = sum_{j=i}^{n} (-a_j dy(i-1-j) + c_j du(i-1-j))`` (deviations).
        """
        yp, up = self._past_deviations(y_past, u_past)
        num, den = self._num_den()
        return initial_state(num, den, yp, up)

    # ------------------------------------------------------------------ simulation
    def simulate(
        self,
        u: ArrayLike,
        *,
        y_past: ArrayLike | None = None,
        u_past: ArrayLike | None = None,
        x0: ArrayLike | None = None,
    ) -> np.ndarray:
        """Free-run simulation (the OE model's optimal prediction) of the output.

        Parameters
        ----------
        u : array_like, shape (N,)
            Input at ``k = 0 .. N-1`` (absolute, e.g. A).
        y_past, u_past : float or array_like, optional
            Past values (see the module docstring). Default: at rest at the offsets.
        x0 : array_like, shape (order,), optional
            Initial state of :meth:`to_ss` instead of past values (not both).

        Returns
        -------
        ndarray, shape (N,)
            Output ``y(0) .. y(N-1)`` (absolute).
        """
        u_arr = _as_1d_finite(u, "u")
        num, den = self._num_den()
        if x0 is not None:
            if y_past is not None or u_past is not None:
                raise ValueError("give either x0 or y_past/u_past, not both")
            zi = _real(x0, "x0")
            if zi.ndim != 1 or zi.size != self.order or not np.all(np.isfinite(zi)):
                raise ValueError(f"x0 must be {self.order} finite values, got {np.shape(x0)}")
        else:
            zi = self.state_from_past(y_past, u_past)
        if self.order == 0:
            return self._y_offset + num[0] * (u_arr - self._u_offset)
        dy, _ = signal.lfilter(num, den, u_arr - self._u_offset, zi=zi)
        return dy + self._y_offset

    def predict_one_step(
        self,
        u: ArrayLike,
        y: ArrayLike,
        *,
        y_past: ArrayLike | None = None,
        u_past: ArrayLike | None = None,
    ) -> np.ndarray:
        """One-step-ahead equation-error prediction from measured past outputs.

        ``yhat(k) = y_offset - sum_i f_i (y(k-i) - y_offset) + sum_j b_j (u(k-nk-j) - u_offset)``
        with the *measured* ``y`` (and ``y_past`` for ``k < 0``).

        Notes
        -----
        For an output-error model the noise is white on the output, so the optimal
        (minimum-variance) predictor ignores the measured outputs: it is the free-run
        simulation, :meth:`simulate`. This equation-error predictor is offered for
        diagnostics (and ARX-style initialisation); it is not the OE predictor.

        Parameters
        ----------
        u, y : array_like, shape (N,)
            Measured input and output.
        y_past, u_past : float or array_like, optional
            Past values (see the module docstring). Default: at rest at the offsets.

        Returns
        -------
        ndarray, shape (N,)
        """
        u_arr = _as_1d_finite(u, "u")
        y_arr = _as_1d_finite(y, "y")
        if u_arr.size != y_arr.size:
            raise ValueError(f"u and y must have the same length, got {u_arr.size} and "
                             f"{y_arr.size}")
        yp, up = self._past_deviations(y_past, u_past)
        du = np.concatenate([up, u_arr - self._u_offset])
        dy = np.concatenate([yp, y_arr - self._y_offset])
        n_samples = u_arr.size
        m, nf = self.n_u_past, self.nf
        pred = np.zeros(n_samples)
        for j, bj in enumerate(self._b):
            start = m - self._nk - j
            pred += bj * du[start:start + n_samples]
        for i, fi in enumerate(self._f, start=1):
            start = nf - i
            pred -= fi * dy[start:start + n_samples]
        return pred + self._y_offset

    def step_response(self, n: int, amplitude: float = 1.0) -> np.ndarray:
        """Deviation output ``y - y_offset`` for an input step of ``amplitude`` at ``k = 0``.

        The system starts at rest; ``u - u_offset = amplitude`` for ``k >= 0``. Returns the
        first ``n`` samples (the first ``nk`` are 0), ``n`` at most :data:`MAX_STEP_SAMPLES`.
        """
        n = integer_in(n, "n", 1, MAX_STEP_SAMPLES)
        u = np.full(n, self._u_offset + finite_real(amplitude, "amplitude"))
        return self.simulate(u) - self._y_offset

    # ------------------------------------------------------------------ analysis
    @property
    def poles(self) -> np.ndarray:
        """Roots of ``z^nf F(z)`` (the ``nf`` poles of B/F).

        The state-space realisation of order ``n > nf`` has ``n - nf`` more poles at the
        origin (delays), not listed here.
        """
        if self.nf == 0:
            return np.zeros(0, dtype=complex)
        return np.roots(np.concatenate([[1.0], self._f])).astype(complex)

    @property
    def zeros(self) -> np.ndarray:
        """Roots of ``z^(nb-1) B(z)`` (finite zeros of B)."""
        b = np.trim_zeros(self._b, "f")
        if b.size <= 1:
            return np.zeros(0, dtype=complex)
        return np.roots(b).astype(complex)

    def is_stable(self, radius: float = 1.0) -> bool:
        """True if all poles are strictly inside the circle ``|z| < radius``."""
        p = self.poles
        return bool(p.size == 0 or np.max(np.abs(p)) < radius)

    @property
    def dc_gain(self) -> float:
        """Static gain ``B(1) / F(1)`` of the deviation system (inf for an integrator)."""
        b1 = float(np.sum(self._b))
        f1 = 1.0 + float(np.sum(self._f))
        if f1 == 0.0:
            return float("nan") if b1 == 0.0 else float(np.copysign(np.inf, b1))
        return b1 / f1

    def stabilized(self, radius: float = 0.999) -> OutputErrorModel:
        """A copy whose poles are all within ``|z| <= radius`` (``0 < radius <= 1``).

        Poles outside the unit circle are reflected to ``1 / conj(p)`` (which keeps the
        magnitude of the frequency response up to a constant); poles still beyond ``radius``
        are pulled radially onto it (just inside). ``B`` and the offsets are unchanged.
        Returns ``self`` when nothing needs to move.
        """
        if not (0.0 < radius <= 1.0):
            raise ValueError(f"radius must be in (0, 1], got {radius!r}")
        if poles_within(self._f, radius * (1.0 - POLE_MARGIN)):
            return self
        return self.replace(f=stabilized_f(self._f, radius))

    # ------------------------------------------------------------------ conversions
    def to_ss(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Discrete state space (A, B, C, D) of the deviation system, observer canonical form.

        ``x(k+1) = A x(k) + B (u(k) - u_offset)``, ``y(k) - y_offset = C x(k) + D (u(k) -
        u_offset)``, at ``sample_time_s``, order ``max(nf, nb + nk - 1)``. Shapes
        ``(n, n), (n, 1), (1, n), (1, 1)``.
        """
        num, den = self._num_den()
        n = self.order
        a_mat = np.zeros((n, n))
        if n:
            a_mat[:, 0] = -den[1:]
            a_mat[:-1, 1:] = np.eye(n - 1)
        b_mat = (num[1:] - den[1:] * num[0]).reshape(n, 1)
        c_mat = np.zeros((1, n))
        if n:
            c_mat[0, 0] = 1.0
        d_mat = np.array([[num[0]]])
        return a_mat, b_mat, c_mat, d_mat

    def to_dlti(self) -> signal.dlti:
        """The deviation system as ``scipy.signal.dlti`` (transfer function, ``dt`` set)."""
        num, den = self._num_den()
        num = np.trim_zeros(num, "f")  # leading zeros in z: same transfer function
        return signal.dlti(num if num.size else [0.0], den, dt=self._sample_time_s)

    @classmethod
    def from_ss(
        cls,
        a: ArrayLike,
        b: ArrayLike,
        c: ArrayLike,
        d: ArrayLike,
        *,
        nb: int | None = None,
        nf: int | None = None,
        nk: int | None = None,
        sample_time_s: float = 1.0,
        u_offset: float = 0.0,
        y_offset: float = 0.0,
        tol: float = 1e-10,
    ) -> OutputErrorModel:
        """Model from a SISO discrete state space (any realisation).

        The transfer function is computed from the characteristic polynomial of ``A`` and the
        Markov parameters ``D, CB, CAB, ...``. Without ``nb``, ``nf``, ``nk`` the structure is
        inferred: ``nk`` leading and trailing numerator coefficients and trailing denominator
        coefficients below ``tol`` times the largest are dropped. With them given, the dropped
        coefficients must be below that tolerance, else ``ValueError``.

        Parameters
        ----------
        a, b, c, d : array_like
            Shapes ``(n, n), (n, 1), (1, n), (1, 1)`` (or broadcastable 1-D forms).
        nb, nf, nk : int, optional
            Structure to impose.
        sample_time_s, u_offset, y_offset : float
            As in the constructor.
        tol : float
            Relative tolerance for dropping coefficients.
        """
        a_m = np.atleast_2d(np.asarray(a, dtype=float))
        n = a_m.shape[0]
        if a_m.shape != (n, n):
            raise ValueError(f"A must be square, got shape {a_m.shape}")
        b_m = np.asarray(b, dtype=float).reshape(n, -1) if n else np.zeros((0, 1))
        c_m = np.asarray(c, dtype=float).reshape(-1, n) if n else np.zeros((1, 0))
        d_m = np.atleast_2d(np.asarray(d, dtype=float))
        if b_m.shape[1] != 1 or c_m.shape[0] != 1 or d_m.shape != (1, 1):
            raise ValueError("only SISO systems are supported (B: (n,1), C: (1,n), D: (1,1))")
        for name, mat in (("A", a_m), ("B", b_m), ("C", c_m), ("D", d_m)):
            if not np.all(np.isfinite(mat)):
                raise ValueError(f"{name} contains NaN or inf")
        den = np.real(np.poly(a_m)) if n else np.ones(1)
        markov = np.zeros(n + 1)
        markov[0] = d_m[0, 0]
        v = b_m[:, 0]
        for k in range(1, n + 1):
            markov[k] = float(c_m[0] @ v)
            v = a_m @ v
        num = np.array([np.dot(den[:i + 1], markov[i::-1]) for i in range(n + 1)])
        scale_num = max(float(np.max(np.abs(num))), np.finfo(float).tiny)
        small_num = np.abs(num) <= tol * scale_num
        if nk is None:
            nk = int(np.argmin(small_num)) if not np.all(small_num) else 0
        if nb is None:
            nz = np.nonzero(~small_num)[0]
            nb = int(nz[-1] - nk + 1) if nz.size else 1
        if nf is None:
            big = np.nonzero(np.abs(den[1:]) > tol)[0]
            nf = int(big[-1] + 1) if big.size else 0
        if nk < 0 or nb < 1 or nf < 0 or nk + nb > n + 1 or nf > n:
            raise ValueError(f"structure nb={nb}, nf={nf}, nk={nk} does not fit order {n}")
        outside_num = np.ones(n + 1, dtype=bool)
        outside_num[nk:nk + nb] = False
        if np.any(np.abs(num[outside_num]) > tol * scale_num) or np.any(
            np.abs(den[nf + 1:]) > tol
        ):
            raise ValueError(f"the system does not have the structure nb={nb}, nf={nf}, nk={nk}")
        return cls(num[nk:nk + nb], den[1:nf + 1], nk, sample_time_s=sample_time_s,
                   u_offset=u_offset, y_offset=y_offset)

    @classmethod
    def from_dlti(cls, system: signal.dlti, **kwargs: Any) -> OutputErrorModel:
        """Model from a ``scipy.signal.dlti`` (its ``dt`` becomes ``sample_time_s``).

        Keyword arguments are passed to :meth:`from_ss`.
        """
        ss = system.to_ss()
        kwargs.setdefault("sample_time_s", float(system.dt))
        return cls.from_ss(ss.A, ss.B, ss.C, ss.D, **kwargs)

    # ------------------------------------------------------------------ files and other tools
    def to_dict(self) -> dict[str, Any]:
        """The model as a JSON-safe dict, exact through :mod:`json` (no pickle).

        Returns
        -------
        dict
            Keys ``structure``, ``b``, ``f``, ``nk``, ``sample_time_s``, ``u_offset``,
            ``y_offset``; see :func:`identification.export.model_to_dict`.
        """
        return export.model_to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> OutputErrorModel:
        """Model from a dict written by :meth:`to_dict` (e.g. after ``json.load``).

        Parameters
        ----------
        d : mapping
            The dict; see :func:`identification.export.model_from_dict`.

        Returns
        -------
        OutputErrorModel

        Raises
        ------
        ValueError
            A missing or unknown key, a value of the wrong type or a non-finite number; the
            message names the key.
        """
        return export.model_from_dict(d, cls=cls)

    def to_matlab(self) -> dict[str, Any]:
        """``B``, ``F``, ``Ts``, ``num``, ``den``, ``nk`` and the offsets for MATLAB, savemat-ready.

        Returns
        -------
        dict
            See :func:`identification.export.model_to_matlab` (also for the MATLAB code that
            reads it).
        """
        return export.model_to_matlab(self)

    def to_control(self) -> Any:
        """The deviation system as a python-control ``TransferFunction`` (discrete time).

        Returns
        -------
        control.TransferFunction
            Maps ``u - u_offset`` to ``y - y_offset``; see
            :func:`identification.export.model_to_control`.

        Raises
        ------
        ImportError
            If python-control (an optional dependency) is not installed.
        """
        return export.model_to_control(self)
