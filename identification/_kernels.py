"""Compiled kernels of the output-error estimator's Levenberg-Marquardt passes (numba).

The passes of :class:`identification.estimator.BatchRecursiveOE` run on short batches (tens
to a few hundred samples) of third-order models, thousands of times per learning campaign,
so their cost is call overhead: ``scipy.signal.lfilter`` with an initial state, the past
values turned into that state, the filtered regressors. These kernels do the same arithmetic
in one compiled call each.

Bit for bit
-----------
Every kernel performs exactly the floating-point operations, in exactly the order, of the
code it replaces, so that the estimates (and the campaigns, whose dead bands amplify a last
bit) do not change:

* :func:`lfilter` is the transposed direct form II of scipy's ``_linear_filter``
  (``filt`` in ``scipy/signal/_lfilter.cc``, formerly ``DOUBLE_filt`` in
  ``lfilter.c.src``): ``b`` and ``a`` zero-padded to ``nfilt = max(len(a), len(b))`` and
  divided by ``a[0]``, then per sample ``y = z[0] + b[0] x``, ``z[i] = (z[i+1] + x b[i+1])
  - y a[i+1]``, ``z[-1] = x b[-1] - y a[-1]``. scipy takes another path (a convolution)
  when ``len(a) == 1``; the estimator never does (its denominators are padded to the model
  order plus one).
* :func:`initial_state` is :func:`identification.oe_model.initial_state` (a Python loop over
  floats, i.e. IEEE double operations in the same order).
* The column norms of :func:`scaled_columns` are numpy's ``np.linalg.norm(a, axis=0)`` for
  a C-ordered ``a`` of at least two columns: ``sqrt`` of the squares summed row after row
  (numpy reduces the outer axis of such an array sequentially; a single column is summed
  pairwise, so the caller uses numpy then).
* :func:`lm_weights` sums fewer than 8 terms sequentially from 0, as numpy's ``np.sum``.

numba compiles without ``fastmath``: LLVM may then neither contract a multiply and an add
into a fused multiply-add nor reassociate, and ``x ** 2`` is written ``x * x`` (numpy's
``square``). Anything done by BLAS or LAPACK in the original (matrix products, dot
products, the SVD, the eigenvalues behind ``np.roots``) stays in numpy: their summation
order depends on the BLAS build and the processor.

This holds where scipy's C code is compiled without fused multiply-adds, as in the x86-64
wheels (their baseline has no FMA instructions); a build that contracts them (possible on
aarch64, where FMA is baseline) would differ from these kernels in last bits, and a golden
set recorded there with scipy would have to be re-recorded.

All arrays are float64 and C-contiguous; ``offset_mode`` is 0 (no estimated offset), 1 (the
last parameter is ``u_offset``) or 2 (it is ``y_offset``). Past values are passed as arrays
with a flag saying whether they were given (``None`` in the estimator: at rest, i.e. zero
deviations).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: ``offset_mode`` values of the kernels
OFFSET_FIXED, OFFSET_INPUT, OFFSET_OUTPUT = 0, 1, 2


@njit(cache=True)
def lfilter(b: np.ndarray, a: np.ndarray, x: np.ndarray, zi: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.lfilter(b, a, x, zi=zi)`` for 1-D float64 data, bit for bit.

    Parameters
    ----------
    b, a : ndarray
        Numerator and denominator coefficients (``a[0] != 0``; ``len(a) >= 2``, the case
        in which scipy runs this recursion).
    x : ndarray, shape (N,)
        Input.
    zi : ndarray, shape (max(len(a), len(b)) - 1,)
        Initial state of the transposed direct form II (zeros: at rest).

    Returns
    -------
    y : ndarray, shape (N,)
        Output.
    zf : ndarray
        Final state.
    """
    nfilt = max(a.size, b.size)
    a0 = a[0]
    bz = np.zeros(nfilt)
    az = np.zeros(nfilt)
    for i in range(b.size):
        bz[i] = b[i]
    for i in range(a.size):
        az[i] = a[i]
    for i in range(nfilt):
        bz[i] = bz[i] / a0
        az[i] = az[i] / a0
    z = zi.copy()
    y = np.empty(x.size)
    _filt(bz, az, x, y, z)
    return y, z


@njit(cache=True, inline="always")
def _filt(bz: np.ndarray, az: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray
          ) -> None:
    """scipy's ``DOUBLE_filt`` on normalised, zero-padded coefficients; ``z`` updated in
    place, ``y`` written."""
    nfilt = bz.size
    for k in range(x.size):
        xn = x[k]
        if nfilt > 1:
            yn = z[0] + bz[0] * xn
            for i in range(nfilt - 2):
                z[i] = z[i + 1] + xn * bz[i + 1] - yn * az[i + 1]
            z[nfilt - 2] = xn * bz[nfilt - 1] - yn * az[nfilt - 1]
        else:
            yn = xn * bz[0]
        y[k] = yn


@njit(cache=True)
def initial_state(num: np.ndarray, den: np.ndarray, y_past_dev: np.ndarray,
                  u_past_dev: np.ndarray) -> np.ndarray:
    """:func:`identification.oe_model.initial_state`, compiled, bit for bit.

    Parameters
    ----------
    num, den : ndarray, shape (n + 1,)
        ``lfilter`` numerator and denominator of
        :func:`identification.oe_model.filter_coefficients`.
    y_past_dev : ndarray, shape (nf,)
        Past outputs as deviations from ``y_offset``, oldest first.
    u_past_dev : ndarray, shape (nb + nk - 1,)
        Past inputs as deviations from ``u_offset``, oldest first.

    Returns
    -------
    ndarray, shape (n,)
        ``x_i(0) = sum_{j>=i} (-den_j dy(i-1-j) + num_j du(i-1-j))``.
    """
    nf = y_past_dev.size
    n_up = u_past_dev.size
    n = num.size - 1
    x0 = np.zeros(n)
    for i in range(1, n + 1):
        acc = 0.0
        for j in range(i, n + 1):
            m = j - i + 1
            if m <= nf:
                acc -= den[j] * y_past_dev[nf - m]
            if m <= n_up:
                acc += num[j] * u_past_dev[n_up - m]
        x0[i - 1] = acc
    return x0


@njit(cache=True, inline="always")
def _offsets(theta: np.ndarray, offset_mode: int, u0: float, y0: float
             ) -> tuple[float, float]:
    if offset_mode == OFFSET_INPUT:
        u0 = theta[theta.size - 1]
    elif offset_mode == OFFSET_OUTPUT:
        y0 = theta[theta.size - 1]
    return u0, y0


@njit(cache=True, inline="always")
def _free_run(theta: np.ndarray, nb: int, nf: int, nk: int, u0: float, y0: float,
              u: np.ndarray, y_past: np.ndarray, has_y_past: bool, u_past: np.ndarray,
              has_u_past: bool) -> np.ndarray:
    """The estimator's ``_simulate`` at ``theta`` with the offsets ``u0``, ``y0``."""
    n = max(nf, nb + nk - 1)
    num = np.zeros(n + 1)
    den = np.zeros(n + 1)
    for j in range(nb):
        num[nk + j] = theta[j]
    den[0] = 1.0
    for i in range(nf):
        den[1 + i] = theta[nb + i]
    out = np.empty(u.size)
    if n == 0:
        for k in range(u.size):
            out[k] = y0 + num[0] * (u[k] - u0)
        return out
    n_up = nb + nk - 1
    yp = np.zeros(nf)
    if has_y_past:
        for i in range(nf):
            yp[i] = y_past[i] - y0
    up = np.zeros(n_up)
    if has_u_past:
        for i in range(n_up):
            up[i] = u_past[i] - u0
    z = initial_state(num, den, yp, up)
    du = np.empty(u.size)
    for k in range(u.size):
        du[k] = u[k] - u0
    bz = num / den[0]
    az = den / den[0]
    _filt(bz, az, du, out, z)
    for k in range(u.size):
        out[k] = out[k] + y0
    return out


@njit(cache=True)
def simulate(theta: np.ndarray, nb: int, nf: int, nk: int, offset_mode: int, u0: float,
             y0: float, u: np.ndarray, y_past: np.ndarray, has_y_past: bool,
             u_past: np.ndarray, has_u_past: bool) -> np.ndarray:
    """Free-run prediction (absolute) of a batch at ``theta = [b, f(, offset)]``.

    The arithmetic of ``BatchRecursiveOE._simulate`` (``filter_coefficients``,
    ``initial_state``, ``lfilter`` with that state), bit for bit. ``u0`` and ``y0`` are
    the fixed offsets (the estimated one is taken from ``theta``); ``theta`` and the
    offsets must be finite (the caller checks).

    Returns
    -------
    ndarray, shape (N,)
        ``yhat``, same units as the batch's output.
    """
    u0, y0 = _offsets(theta, offset_mode, u0, y0)
    return _free_run(theta, nb, nf, nk, u0, y0, u, y_past, has_y_past, u_past, has_u_past)


@njit(cache=True)
def simulate_residual(theta: np.ndarray, nb: int, nf: int, nk: int, offset_mode: int,
                      u0: float, y0: float, u: np.ndarray, y: np.ndarray,
                      y_past: np.ndarray, has_y_past: bool, u_past: np.ndarray,
                      has_u_past: bool) -> tuple[np.ndarray, np.ndarray, bool]:
    """:func:`simulate` plus the residual ``y - yhat`` and whether ``yhat`` is finite.

    Returns
    -------
    yhat, residual : ndarray, shape (N,)
    finite : bool
        ``np.all(np.isfinite(yhat))``.
    """
    yhat = simulate(theta, nb, nf, nk, offset_mode, u0, y0, u, y_past, has_y_past, u_past,
                    has_u_past)
    res = np.empty(y.size)
    finite = True
    for k in range(y.size):
        res[k] = y[k] - yhat[k]
        if not math.isfinite(yhat[k]):
            finite = False
    return yhat, res, finite


@njit(cache=True)
def jacobian_into(out: np.ndarray, theta: np.ndarray, yhat: np.ndarray, nb: int, nf: int,
                  nk: int, offset_mode: int, u0: float, y0: float, u: np.ndarray,
                  y_past: np.ndarray, has_y_past: bool, u_past: np.ndarray,
                  has_u_past: bool) -> None:
    """Write ``d yhat / d theta`` (the filtered regressors) into ``out[:N]``.

    The arithmetic of ``BatchRecursiveOE._jacobian``, bit for bit: the regressors
    ``phi(k) = [du(k-nk) .. du(k-nk-nb+1), -dy(k-1) .. -dy(k-nf)]`` (deviations, past values
    from the batch) filtered by ``1 / F`` (``lfilter([1], [1, f], phi, axis=1)``, at rest),
    and for an estimated offset the exact difference ``simulate(theta + e_last) - yhat``.

    Parameters
    ----------
    out : ndarray, shape (M, n_params), M >= N
        Rows ``0 .. N-1`` are written; the others are left alone.
    theta, yhat : ndarray
        Parameters and the free-run prediction at them.
    """
    n = u.size
    m_u = nb + nk - 1
    u0t, y0t = _offsets(theta, offset_mode, u0, y0)
    du = np.empty(m_u + n)
    dy = np.empty(nf + n)
    for i in range(m_u):
        du[i] = (u_past[i] - u0t) if has_u_past else 0.0
    for k in range(n):
        du[m_u + k] = u[k] - u0t
    for i in range(nf):
        dy[i] = (y_past[i] - y0t) if has_y_past else 0.0
    for k in range(n):
        dy[nf + k] = yhat[k] - y0t
    nbf = nb + nf
    row = np.empty(n)
    filtered = np.empty(n)
    bz = np.zeros(nf + 1)
    az = np.zeros(nf + 1)
    bz[0] = 1.0
    az[0] = 1.0
    for i in range(nf):
        az[1 + i] = theta[nb + i]
    z = np.zeros(max(nf, 1))
    for col in range(nbf):
        if col < nb:
            start = m_u - nk - col
            for k in range(n):
                row[k] = du[start + k]
        else:
            start = nf - (col - nb + 1)
            for k in range(n):
                row[k] = -dy[start + k]
        if nf:
            for i in range(nf):
                z[i] = 0.0
            _filt(bz, az, row, filtered, z)
            for k in range(n):
                out[k, col] = filtered[k]
        else:
            for k in range(n):
                out[k, col] = row[k]
    if offset_mode != OFFSET_FIXED:
        theta_1 = theta.copy()
        theta_1[theta.size - 1] += 1.0
        u1, y1 = _offsets(theta_1, offset_mode, u0, y0)
        y_1 = _free_run(theta_1, nb, nf, nk, u1, y1, u, y_past, has_y_past, u_past,
                        has_u_past)
        last = theta.size - 1
        for k in range(n):
            out[k, last] = y_1[k] - yhat[k]


@njit(cache=True)
def scaled_columns(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Columns of ``a`` divided by their Euclidean norms (a zero norm taken as 1).

    ``scale = np.linalg.norm(a, axis=0); scale[scale == 0] = 1; a / scale`` bit for bit
    for a C-ordered ``a`` with at least two columns (see the module docstring).

    Returns
    -------
    scaled : ndarray, shape of ``a``
    scale : ndarray, shape (a.shape[1],)
    """
    rows, cols = a.shape
    acc = np.zeros(cols)
    for i in range(rows):
        for j in range(cols):
            acc[j] = acc[j] + a[i, j] * a[i, j]
    scale = np.empty(cols)
    for j in range(cols):
        s = math.sqrt(acc[j])
        scale[j] = 1.0 if s == 0.0 else s
    scaled = np.empty((rows, cols))
    for i in range(rows):
        for j in range(cols):
            scaled[i, j] = a[i, j] / scale[j]
    return scaled, scale


@njit(cache=True)
def lm_weights(sv: np.ndarray, c: np.ndarray, mu: float) -> tuple[np.ndarray, float]:
    """Damped least-squares weights of one Levenberg-Marquardt try, in SVD coordinates.

    ``w = sv / (sv**2 + mu) * c`` (the step is ``vt.T @ w`` in scaled coordinates) and the
    predicted cost decrease ``sum(c**2 * (1 - (mu / (sv**2 + mu))**2))``, as the numpy
    expressions of the passes, bit for bit, for fewer than 8 parameters (numpy sums longer
    arrays pairwise; the caller uses numpy then).

    Parameters
    ----------
    sv : ndarray
        Singular values of the scaled ``[J; S]``.
    c : ndarray
        ``U^T rhs``.
    mu : float
        Damping, relative to unit-scaled columns.
    """
    p = sv.size
    w = np.empty(p)
    predicted = 0.0
    for i in range(p):
        s2mu = sv[i] * sv[i] + mu
        w[i] = sv[i] / s2mu * c[i]
        r = mu / s2mu
        predicted += c[i] * c[i] * (1.0 - r * r)
    return w, predicted


@njit(cache=True)
def poles_within(f: np.ndarray, radius: float) -> bool:
    """:func:`identification.oe_model.poles_within` (Schur-Cohn step-down), compiled.

    The same float operations in the same order, so the same verdict; ``radius`` must be
    a positive finite number (not checked here).
    """
    n = f.size
    a = np.empty(n + 1)
    tmp = np.empty(n + 1)
    a[0] = 1.0
    scale = 1.0
    for i in range(n):
        scale /= radius
        a[i + 1] = f[i] * scale
    while n > 0:
        k = a[n]
        if not abs(k) < 1.0:
            return False
        d = 1.0 - k * k
        for i in range(n):
            tmp[i] = (a[i] - k * a[n - i]) / d
        for i in range(n):
            a[i] = tmp[i]
        n -= 1
    return True


@njit(cache=True)
def lm_candidate(theta: np.ndarray, s: np.ndarray, scale: np.ndarray, radius: float,
                 nb: int, nf: int, nk: int, offset_mode: int, u0: float, y0: float,
                 u: np.ndarray, y: np.ndarray, y_past: np.ndarray, has_y_past: bool,
                 u_past: np.ndarray, has_u_past: bool
                 ) -> tuple[np.ndarray, np.ndarray, int, np.ndarray, np.ndarray, bool]:
    """Candidate of one Levenberg-Marquardt try, simulated if it is within the radius.

    ``step = s / scale``, ``cand = theta + step`` (``s = vt.T @ w`` in scaled coordinates);
    if ``cand`` is finite and ``F = 1 + cand[nb:nb+nf]`` has all poles within ``radius``
    (:func:`poles_within`), :func:`simulate_residual` at ``cand``.

    Returns
    -------
    cand, step : ndarray
    status : int
        0: ``cand`` is not finite; 1: finite, with a pole not within ``radius`` (to be
        projected by the caller); 2: finite, within, and simulated.
    yhat, residual : ndarray
        The prediction at ``cand`` and ``y - yhat`` (status 2; empty otherwise).
    finite : bool
        Whether ``yhat`` is finite (status 2).
    """
    p = theta.size
    step = np.empty(p)
    cand = np.empty(p)
    finite = True
    for i in range(p):
        step[i] = s[i] / scale[i]
        cand[i] = theta[i] + step[i]
        if not math.isfinite(cand[i]):
            finite = False
    empty = np.empty(0)
    if not finite:
        return cand, step, 0, empty, empty, False
    if not poles_within(cand[nb:nb + nf], radius):
        return cand, step, 1, empty, empty, False
    yhat, res, ok = simulate_residual(cand, nb, nf, nk, offset_mode, u0, y0, u, y, y_past,
                                      has_y_past, u_past, has_u_past)
    return cand, step, 2, yhat, res, ok
