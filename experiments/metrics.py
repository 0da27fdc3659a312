"""Engagement quality metrics, from the simulator's true signals (evaluation only).

Plain functions over an :class:`~plant.interface.Engagement`. The controller never calls
these: they read ``Engagement.truth``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from plant.interface import Engagement

SYNC_SLIP = 0.01
"""Slip below which the clutch counts as synchronised (DESIGN.md)."""

JERK_FILTER_HZ = 10.0
"""Bandwidth at which the output jerk is evaluated, Hz.

The simulated driveline is rigid, so the output acceleration steps at lock-up and the raw
derivative would depend only on the sample rate. Comfort is judged on low-passed
acceleration (ISO 2631-1 weights whole-body vibration mostly below 10 Hz; drivelines
filter the torque the same way), so the jerk is the derivative of the true acceleration
after a zero-phase 2nd-order Butterworth low pass at this frequency.
"""


def _first_command_time(e: Engagement) -> float:
    nz = np.flatnonzero(np.asarray(e.command) > 0.0)
    return float(nz[0] * e.command_sample_time_s) if nz.size else math.nan


def engagement_time_s(e: Engagement, sync_slip: float = SYNC_SLIP) -> float:
    """Time from the first non-zero command until the true slip stays below ``sync_slip``.

    Returns NaN when the clutch has not synchronised for good by the end of the record.
    """
    tr = _truth(e)
    above = np.flatnonzero(tr.slip >= sync_slip)
    if above.size == 0:
        k = 0
    elif above[-1] == tr.slip.size - 1:
        return math.nan
    else:
        k = above[-1] + 1
    return float(tr.t[k] - _first_command_time(e))


def jerk_rad_s3(e: Engagement, cutoff_hz: float = JERK_FILTER_HZ) -> np.ndarray:
    """Output shaft jerk d(alpha_out)/dt, rad/s^3, at the evaluation bandwidth ``cutoff_hz``."""
    tr = _truth(e)
    dt = float(tr.t[1] - tr.t[0])
    alpha = np.asarray(tr.accel_out_rad_s2, dtype=float)
    if cutoff_hz and cutoff_hz < 0.5 / dt:
        b, a = signal.butter(2, cutoff_hz, fs=1.0 / dt)
        # the output is at rest before the engagement: pad with its initial value
        alpha = signal.filtfilt(b, a, alpha, padtype="constant",
                                padlen=min(300, alpha.size - 1))
    return np.gradient(alpha, dt)


def max_abs_jerk(e: Engagement, cutoff_hz: float = JERK_FILTER_HZ) -> float:
    """Largest |jerk| of the output shaft after contact, rad/s^3 (NaN without contact)."""
    tr = _truth(e)
    if not math.isfinite(tr.contact_time_s):
        return math.nan
    jerk = jerk_rad_s3(e, cutoff_hz)
    after = tr.t >= tr.contact_time_s
    return float(np.max(np.abs(jerk[after]))) if after.any() else math.nan


TIME_BUDGET_LEVELS = (0.9, 0.5, 0.1)
"""Slip levels that split the slip phase in :func:`time_budget` (0.9 is the paper's s1*)."""

TIME_BUDGET_COLUMNS = ("time_to_contact_s", "contact_to_s090_s", "s090_to_s050_s",
                       "s050_to_s010_s", "s010_to_sync_s")
"""Keys of :func:`time_budget`, in order (columns of iterations.csv and baselines.csv)."""


def time_budget(e: Engagement, sync_slip: float = SYNC_SLIP) -> dict[str, float]:
    """Where an engagement's time goes: the fill and four parts of the slip phase, s.

    The five durations, in :data:`TIME_BUDGET_COLUMNS` order: from the first non-zero
    command to the true contact; from contact to the first sample with the true slip below
    0.9; from there to below 0.5; to below 0.1; and from there to synchronisation as
    :func:`engagement_time_s` defines it. Together they add up to
    :func:`engagement_time_s`, so two methods can be compared part by part (the fill, the
    torque build-up after contact, the slip phase, the final approach to lock-up).

    Returns
    -------
    dict
        Duration per key, s; NaN from the first part that is not reached (no contact, or a
        slip that does not fall below the level, or no synchronisation).
    """
    tr = _truth(e)
    out = dict.fromkeys(TIME_BUDGET_COLUMNS, math.nan)
    t0 = _first_command_time(e)
    tc = float(tr.contact_time_s)
    if not (math.isfinite(t0) and math.isfinite(tc)):
        return out
    marks = [t0, max(tc, t0)]
    t = np.asarray(tr.t, dtype=float)
    slip = np.asarray(tr.slip, dtype=float)
    for level in TIME_BUDGET_LEVELS:
        below = np.flatnonzero((t >= marks[1]) & (slip < level))
        if below.size == 0:
            break
        marks.append(max(float(t[below[0]]), marks[-1]))
    else:
        sync = engagement_time_s(e, sync_slip)
        if math.isfinite(sync):
            marks.append(max(t0 + sync, marks[-1]))
    for key, a, b in zip(TIME_BUDGET_COLUMNS, marks[:-1], marks[1:], strict=False):
        out[key] = b - a
    return out


def _truth(e: Engagement):
    if e.truth is None:
        raise ValueError("this engagement has no ground truth (a real bench): metrics need it")
    return e.truth


def repeatability(times_s: np.ndarray, tol: float = 0.02) -> dict[str, float]:
    """How repeatable an engagement time is, against the convergence rule's band.

    For engagement times of the *same* command (fresh sensor noise each time): their
    spread, and how often they fail the time part of DESIGN.md's convergence rule on
    their own, i.e. the floor a learning controller cannot get under with this band.

    Parameters
    ----------
    times_s : array_like
        Engagement times, s (NaN: not synchronised; counts as out of band).
    tol : float
        Relative band of the rule (0.02).

    Returns
    -------
    dict
        ``n``; ``mean_s``, ``std_s``, ``range_s`` of the finite times; ``pair_out_of_band``:
        the fraction of ordered pairs (i, j), i != j, with ``|t_i - t_j| > tol t_j``;
        ``rule_pass_rate``: the fraction of ordered triples of distinct runs (a, b, c) with
        a and b within ``tol`` of c -- the chance that iterations 10, 11 and 12 of a
        campaign whose plan no longer changes pass the rule (NaN for fewer than 3 runs).
    """
    t = np.asarray(times_s, dtype=float).ravel()
    if not 0 < tol < 1:
        raise ValueError(f"tol must be in (0, 1), got {tol!r}")
    n = t.size
    fin = t[np.isfinite(t)]
    out = {"n": float(n), "mean_s": math.nan, "std_s": math.nan, "range_s": math.nan,
           "pair_out_of_band": math.nan, "rule_pass_rate": math.nan}
    if fin.size:
        out.update(mean_s=float(fin.mean()), std_s=float(fin.std()),
                   range_s=float(np.ptp(fin)))
    if n >= 2:
        with np.errstate(invalid="ignore"):
            close = np.abs(t[:, None] - t[None, :]) <= tol * np.abs(t[None, :])  # [i, j]
        off = ~np.eye(n, dtype=bool)
        out["pair_out_of_band"] = float(np.mean(~close[off]))
        if n >= 3:
            c = close & off  # c[i, j]: run i within the band of run j (i != j)
            # triples (a, b, j), a != b, both within the band of j
            per_j = c.sum(axis=0).astype(float)
            good = per_j * (per_j - 1)
            out["rule_pass_rate"] = float(good.sum() / (n * (n - 1) * (n - 2)))
    return out
