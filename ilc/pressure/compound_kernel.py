"""The per-sample arithmetic of :class:`~ilc.pressure.compound.CompoundLoop`, compiled with numba.

Why: the compound loop runs once per 1 kHz sample of a pressure-commanded engagement, and
as pure Python (the feed-forward's extremum memory and table lookups, the reference lag,
the rate filter, the gain-scheduled PID: a few hundred attribute look-ups and calls) it
cost about half of the engagement's time. :func:`compound_step` does the same
arithmetic in one compiled call on two flat arrays:

* the *state* (:func:`initial_state`, indexed by the ``S_*`` constants): the extremum
  memory (trend, running extremum, the stack of extrema from ``S_STACK`` on, its length),
  the feed-forward coefficient and flags, the reference, rate and timers of the loop, and
  the PID's integral and filters;
* the *tables* (:func:`ilc.pressure.compound.build_tables`, indexed by the ``T_*``
  constants): the settings, then the EOL inverses, the Factor tables and the landing
  table, each at the offset its header entry gives.

Bit for bit the Python arithmetic: every formula keeps the operation order of
:mod:`ilc.pressure.feedforward`, :mod:`ilc.pressure.tables` and :mod:`ilc.pressure.pid`;
the compiled code only adds, subtracts, multiplies, divides and compares (IEEE-exact in
numba without ``fastmath``, which is not used); ``min``/``max`` are written as the
comparisons Python's builtins make, and the leak factor ``exp(-dt / leak_s)`` (the only
transcendental function) comes from the caller, computed with :func:`math.exp`.

Units: pressure in bar, current in A, time in s.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---- state indices ------------------------------------------------------------------
(S_TREND, S_RUNNING, S_NSTACK, S_F, S_STEPPED, S_SWITCHED, S_FF_PREV, S_LANDED,
 S_LANDED_F, S_REF, S_RATE, S_PREV_TARGET, S_SINCE_STEP, S_STILL, S_IN_FILL, S_INTEGRAL,
 S_ERROR, S_D, S_PID_PREV, S_STACK) = range(20)
"""``S_STACK``: the extrema of the memory, oldest first, ``S_NSTACK`` of them."""

# ---- table header indices -------------------------------------------------------------
(T_REF_TAU, T_RATE_TAU, T_HOLD_RATE, T_HOLD_DELAY, T_STEP_GUARD, T_RELEASE, T_FILL_LIMIT,
 T_DEAD_ZONE, T_HOLD_KP, T_HOLD_KI, T_MOVE_KP, T_MOVE_KI, T_FILL_KP, T_FILL_KI,
 T_FILL_HOLD_DZ, T_DEADBAND, T_HAS_THR, T_THR, T_HAS_LANDING, T_MEM_SIZE, T_PID_KD,
 T_PID_EFS, T_PID_DFS, T_PID_IMIN, T_PID_IMAX, T_PID_BAND, T_PID_UMAX,
 T_ASC, T_DESC, T_FMAX, T_FMIN, T_LAND) = range(32)
"""``T_ASC``, ``T_DESC``: offset of a uniform table (x0, 1/dx, n, y...); ``T_FMAX``,
``T_FMIN``: offset of a Factor table (x0, 1/dx, n_distance, n_extrema, extrema...,
rows...); ``T_LAND``: offset of the landing table (n, sizes..., f_up..., f_down...)."""
N_HEADER = 32


def initial_state(memory_size: int, initial_bar: float) -> np.ndarray:
    """The reset state of a compound loop (the memory rising from ``initial_bar``, bar).

    Parameters
    ----------
    memory_size : int
        Bound of the extremum stack (:class:`~ilc.pressure.tables.ExtremumMemory`).
    initial_bar : float
        The minimum the memory starts rising from, bar.

    Returns
    -------
    ndarray
        float64 state indexed by the ``S_*`` constants, room for ``memory_size + 2``
        extrema.
    """
    s = np.zeros(S_STACK + memory_size + 2)
    reset_state(s, initial_bar)
    return s


def reset_state(s: np.ndarray, initial_bar: float) -> None:
    """Reset a state array in place (see :func:`initial_state`; ``initial_bar`` in bar)."""
    s[:] = 0.0
    s[S_TREND] = 1.0
    s[S_RUNNING] = initial_bar
    s[S_NSTACK] = 1.0
    s[S_STACK] = initial_bar
    s[S_F] = 1.0
    s[S_FF_PREV] = initial_bar
    s[S_LANDED] = math.nan
    s[S_LANDED_F] = 1.0
    s[S_REF] = math.nan
    s[S_PREV_TARGET] = math.nan
    s[S_SINCE_STEP] = math.inf
    s[S_PID_PREV] = math.nan


def pid_tables(gains, current_max_a: float) -> np.ndarray:
    """A table array holding the ``T_PID_*`` settings of ``gains`` (a
    :class:`~ilc.pressure.pid.PIDGains`) and the current range ``current_max_a`` (A): the
    tables of :func:`pid_loop_step`."""
    t = np.zeros(N_HEADER)
    t[T_PID_KD] = gains.kd_a_s_per_bar
    t[T_PID_EFS] = gains.error_filter_s
    t[T_PID_DFS] = gains.derivative_filter_s
    t[T_PID_IMIN] = gains.integral_min_a
    t[T_PID_IMAX] = gains.integral_max_a
    t[T_PID_BAND] = gains.integration_band_bar
    t[T_PID_UMAX] = float(current_max_a)
    return t


# ---- compiled parts -------------------------------------------------------------------
@njit(cache=True, inline="always")
def _uniform(t, grid: int, y: int, n: int, x: float) -> float:
    """:class:`~ilc.pressure.tables._Uniform1D`: ``t[grid]`` = x0 and ``t[grid + 1]`` = 1/dx
    of the grid, the ``n`` values from ``t[y]`` on."""
    u = (x - t[grid]) * t[grid + 1]
    if u <= 0.0:
        return t[y]
    if u >= n - 1:  # int(u) >= n - 1, without the conversion of a huge u
        return t[y + n - 1]
    i = int(u)
    a = u - i
    return t[y + i] + a * (t[y + i + 1] - t[y + i])


@njit(cache=True, inline="always")
def _lookup(t, off: int, x: float) -> float:
    """A uniform table at ``t[off]`` (x0, 1/dx, n, y...)."""
    return _uniform(t, off, off + 3, int(t[off + 2]), x)


@njit(cache=True, inline="always")
def _row(t, off: int, n_d: int, j: int, x: float) -> float:
    """Row ``j`` of the Factor table at ``t[off]``."""
    return _uniform(t, off, off + 4 + int(t[off + 3]) + j * n_d, n_d, x)


@njit(cache=True, inline="always")
def _factor_lookup(t, off: int, distance: float, extremum: float) -> float:
    """:class:`~ilc.pressure.tables._FactorLookup` at ``t[off]``."""
    n_d = int(t[off + 2])
    n_e = int(t[off + 3])
    ex = off + 4
    lo = 0  # bisect.bisect_left
    hi = n_e
    while lo < hi:
        mid = (lo + hi) // 2
        if t[ex + mid] < extremum:
            lo = mid + 1
        else:
            hi = mid
    j = lo
    if j <= 0:
        return _row(t, off, n_d, 0, distance)
    if j >= n_e:
        return _row(t, off, n_d, n_e - 1, distance)
    a = (extremum - t[ex + j - 1]) / (t[ex + j] - t[ex + j - 1])
    return (1.0 - a) * _row(t, off, n_d, j - 1, distance) + a * _row(t, off, n_d, j, distance)


@njit(cache=True, inline="always")
def _interp(x: float, t, xp: int, fp: int, n: int) -> float:
    """``np.interp(x, t[xp:xp+n], t[fp:fp+n])`` for one finite ``x`` (numpy's arithmetic)."""
    if n == 1 or x < t[xp]:
        return t[fp]
    if x >= t[xp + n - 1]:
        return t[fp + n - 1]
    j = 0  # the last grid point at or below x
    while t[xp + j + 1] <= x:
        j += 1
    if t[xp + j] == x:
        return t[fp + j]
    slope = (t[fp + j + 1] - t[fp + j]) / (t[xp + j + 1] - t[xp + j])
    r = slope * (x - t[xp + j]) + t[fp + j]
    if r != r:
        r = slope * (x - t[xp + j + 1]) + t[fp + j + 1]
        if r != r and t[fp + j] == t[fp + j + 1]:
            r = t[fp + j]
    return r


@njit(cache=True, inline="always")
def _landing(t, step: float) -> float:
    """:meth:`identification.hysteresis.LandingTable.__call__` of the table in ``t``."""
    off = int(t[T_LAND])
    n = int(t[off])
    fp = off + 1 + n if step > 0 else off + 1 + 2 * n
    return _interp(abs(step), t, off + 1, fp, n)


@njit(cache=True, inline="always")
def _memory_update(s, p: float, deadband: float, size: int) -> float:
    """:meth:`~ilc.pressure.tables.ExtremumMemory.update`; returns the trend."""
    n = int(s[S_NSTACK])
    if s[S_TREND] > 0:
        if p > s[S_RUNNING]:
            s[S_RUNNING] = p
        elif p < s[S_RUNNING] - deadband:
            s[S_STACK + n] = s[S_RUNNING]  # a maximum
            n += 1
            s[S_TREND] = -1.0
            s[S_RUNNING] = p
    else:
        if p < s[S_RUNNING]:
            s[S_RUNNING] = p
        elif p > s[S_RUNNING] + deadband:
            s[S_STACK + n] = s[S_RUNNING]  # a minimum
            n += 1
            s[S_TREND] = 1.0
            s[S_RUNNING] = p
    if s[S_TREND] > 0:
        while n >= 3 and p >= s[S_STACK + n - 2]:
            n -= 2
    else:
        while n >= 3 and p <= s[S_STACK + n - 2]:
            n -= 2
    if n > size:  # del st[1:3]
        for k in range(1, n - 2):
            s[S_STACK + k] = s[S_STACK + k + 2]
        n -= 2
    s[S_NSTACK] = n
    return s[S_TREND]


@njit(cache=True, inline="always")
def _coefficient(s, t, target: float) -> float:
    """:meth:`~ilc.pressure.feedforward.HysteresisFeedforward.coefficient`."""
    deadband = t[T_DEADBAND]
    size = int(t[T_MEM_SIZE])
    prev = s[S_FF_PREV]
    s[S_FF_PREV] = target
    old_trend = s[S_TREND]
    stepped = t[T_HAS_THR] != 0.0 and abs(target - prev) > t[T_THR]
    s[S_STEPPED] = 1.0 if stepped else 0.0
    if stepped:
        _memory_update(s, target + (target - prev), deadband, size)  # the overshoot ...
    trend = _memory_update(s, target, deadband, size)                # ... and the return
    s[S_SWITCHED] = 1.0 if (stepped or trend != old_trend) else 0.0
    if stepped and t[T_HAS_LANDING] != 0.0:
        s[S_LANDED] = target
        s[S_LANDED_F] = _landing(t, target - prev)
    if s[S_LANDED] == s[S_LANDED]:
        if abs(target - s[S_LANDED]) <= deadband:
            return s[S_LANDED_F]  # resting where the step landed
        s[S_LANDED] = math.nan
    ext = s[S_STACK + int(s[S_NSTACK]) - 1]
    if trend > 0:
        return _factor_lookup(t, int(t[T_FMIN]), target - ext, ext)
    return _factor_lookup(t, int(t[T_FMAX]), ext - target, ext)


@njit(cache=True, inline="always")
def _dead_zone(e: float, dz: float) -> float:
    """:func:`ilc.pressure.pid._dead_zone`."""
    if dz <= 0.0:
        return e
    return e - dz if e > dz else (e + dz if e < -dz else 0.0)


@njit(cache=True, inline="always")
def pid_reset_state(s) -> None:
    """:meth:`ilc.pressure.pid.PID.reset` on the PID entries of a state array, in place."""
    s[S_INTEGRAL] = 0.0
    s[S_ERROR] = 0.0
    s[S_D] = 0.0
    s[S_PID_PREV] = math.nan


@njit(cache=True, inline="always")
def _pid_update(s, t, reference: float, measured: float, dt: float, offset: float,
                kp: float, ki: float, dead_zone: float, p_dead_zone: float, has_p_dz: bool,
                integrate: bool, leak: float) -> float:
    """:meth:`ilc.pressure.pid.PID.update` (``kd`` from the gains; ``leak`` = exp(-dt/leak_s))."""
    efs = t[T_PID_EFS]
    a = efs / (efs + dt)
    s[S_ERROR] = a * s[S_ERROR] + (1.0 - a) * (reference - measured)
    e = _dead_zone(s[S_ERROR], dead_zone)
    ep = _dead_zone(s[S_ERROR], p_dead_zone) if has_p_dz else e
    if s[S_PID_PREV] != s[S_PID_PREV]:  # first sample: no derivative
        s[S_PID_PREV] = measured
    dfs = t[T_PID_DFS]
    b = dfs / (dfs + dt)
    s[S_D] = b * s[S_D] + (1.0 - b) * (measured - s[S_PID_PREV]) / dt
    s[S_PID_PREV] = measured
    rest = offset + kp * ep - t[T_PID_KD] * s[S_D]
    umax = t[T_PID_UMAX]
    u = rest + s[S_INTEGRAL]
    if abs(e) >= t[T_PID_BAND]:
        s[S_INTEGRAL] *= leak
    elif integrate and not ((e > 0.0 and u >= umax) or (e < 0.0 and u <= 0.0)):
        i = s[S_INTEGRAL] + ki * e * dt
        lo = t[T_PID_IMIN]  # min(max(i, lo), hi), as Python's builtins compare
        if lo > i:
            i = lo
        hi = t[T_PID_IMAX]
        if hi < i:
            i = hi
        s[S_INTEGRAL] = i
    u = rest + s[S_INTEGRAL]
    if 0.0 > u:  # min(max(u, 0.0), umax)
        u = 0.0
    if umax < u:
        u = umax
    return u


@njit(cache=True)
def compound_step(s: np.ndarray, t: np.ndarray, target: float, measured: float, dt: float,
                  leak: float) -> float:
    """One step of :meth:`ilc.pressure.compound.CompoundLoop._compute`, in place on ``s``.

    Parameters
    ----------
    s : ndarray
        State (:func:`initial_state`), updated.
    t : ndarray
        Settings and tables (:func:`ilc.pressure.compound.build_tables`).
    target, measured : float
        Target and measured pressure, finite, bar.
    dt : float
        Time step, finite and > 0, s.
    leak : float
        ``math.exp(-dt / leak_s)`` of the PID's leak, computed by the caller.

    Returns
    -------
    float
        The current before the loop's clamping, A.
    """
    # the feed-forward (HysteresisFeedforward.feedforward)
    f = _coefficient(s, t, target)
    s[S_F] = f
    release = t[T_RELEASE]
    if target <= release:
        ff = 0.0
    else:
        c1 = _lookup(t, int(t[T_ASC]), target)
        c2 = _lookup(t, int(t[T_DESC]), target)
        ff = f * c1 + (1.0 - f) * c2
    # the feedback (CompoundLoop._compute)
    if s[S_REF] != s[S_REF]:
        s[S_REF] = measured
        s[S_PREV_TARGET] = target
    tau = t[T_REF_TAU]
    a = tau / (tau + dt)
    s[S_REF] = a * s[S_REF] + (1.0 - a) * target
    if s[S_STEPPED] != 0.0:
        s[S_SINCE_STEP] = 0.0
    else:
        rf = t[T_RATE_TAU]
        b = rf / (rf + dt)
        s[S_RATE] = b * s[S_RATE] + (1.0 - b) * (target - s[S_PREV_TARGET]) / dt
    s[S_PREV_TARGET] = target
    if target <= release:
        pid_reset_state(s)
        return 0.0
    in_fill = target < t[T_FILL_LIMIT]
    if s[S_SWITCHED] != 0.0 or in_fill != (s[S_IN_FILL] != 0.0):
        s[S_INTEGRAL] = 0.0  # a trim of one branch and region only
    s[S_IN_FILL] = 1.0 if in_fill else 0.0
    s[S_SINCE_STEP] += dt
    s[S_STILL] = s[S_STILL] + dt if abs(s[S_RATE]) < t[T_HOLD_RATE] else 0.0
    integrate = s[S_SINCE_STEP] > t[T_STEP_GUARD]
    dz = t[T_DEAD_ZONE]
    ref = s[S_REF]
    if s[S_STILL] >= t[T_HOLD_DELAY]:
        if in_fill:  # still, but the piston may be stroking: big errors get the fill P
            return _pid_update(s, t, ref, measured, dt, ff, t[T_FILL_KP], t[T_HOLD_KI], dz,
                               t[T_FILL_HOLD_DZ], True, integrate, leak)
        return _pid_update(s, t, ref, measured, dt, ff, t[T_HOLD_KP], t[T_HOLD_KI], dz,
                           0.0, False, integrate, leak)
    if in_fill:
        kp = t[T_FILL_KP]
        ki = t[T_FILL_KI]
    else:
        kp = t[T_MOVE_KP]
        ki = t[T_MOVE_KI]
    return _pid_update(s, t, ref, measured, dt, ff, kp, ki, 0.0, dz, True, integrate, leak)


@njit(cache=True)
def pid_loop_step(s: np.ndarray, t: np.ndarray, target: float, measured: float, dt: float,
                  leak: float, release: float, kp: float, ki: float,
                  dead_zone: float) -> float:
    """One step of :meth:`ilc.pressure.pid.PIDLoop._compute`, in place on ``s`` (its PID
    entries, :func:`pid_reset_state`; tables of :func:`pid_tables`).

    ``target`` and ``measured`` in bar, ``dt`` in s, ``leak`` = exp(-dt / leak_s),
    ``release`` the release pressure (bar, at or below it: reset and 0 A), ``kp`` (A/bar),
    ``ki`` (A/(bar s)) and ``dead_zone`` (bar) the gains; returns the current, A.
    """
    if target <= release:
        pid_reset_state(s)
        return 0.0
    return _pid_update(s, t, target, measured, dt, 0.0, kp, ki, dead_zone, 0.0, False, True,
                       leak)
