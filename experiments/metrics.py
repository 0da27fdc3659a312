"""Engagement quality metrics: from the true signals, and the same figures from the sensors.

Plain functions over an :class:`~plant.interface.Engagement`, for evaluation only: the
controller never calls them. :func:`engagement_time_s`, :func:`max_abs_jerk` and
:func:`time_budget` read ``Engagement.truth`` (a simulator's); :func:`measured_metrics` and
the functions it calls give the engagement time and the jerk from ``Engagement.measurement``
alone, with the same definitions and the same 10 Hz filter, so a bench without truth (a real
one) has them too.

Measured against true on the simulator (:data:`MEASURED_ERROR`; every engagement of
12-iteration campaigns of the default controller: the default bench, the transmission preset,
the default bench with 60-tooth wheels, the transmission preset with encoders, each on the
2 x 2 grid 40/70 C x 8.4/28.6 kg m2, ``random_config`` seeds 0-19, and the example bench
``experiments/examples/user_bench.py`` on the grid with its compliant and a rigid shaft;
572 engagements; the table is in the README, section "Your own bench"):

* engagement time, rigid driveline: within 10 ms of the true one (8 ms seen), later by
  +1 to +3 ms on average: the 10 Hz filter rounds the slip's approach to lock-up;
* engagement time, compliant shaft: within 25 ms in 95 % of the engagements, up to 120 ms
  (170 ms measured earlier) where the slip rings about 0.01 after lock-up: the true definition
  takes the last crossing of the raw slip, the measured one that of the 10 Hz slip;
* max |jerk|, rigid driveline: 0.93-1.05 times the true one with encoders (within 11 %);
  0.35-1.8 times it with 60-tooth wheels (median 0.7-1.0), whose first edges come tens of ms after
  the output starts to move, so the onset at contact is seen smeared;
* max |jerk|, compliant shaft: the output sensor reads the clutch hub
  (:mod:`plant.interface`), the true jerk is the load's; the light hub rings in the shaft
  mode, so the measured jerk is 0.9-17 times the load's (median 3.4-8.4): no estimate of what
  an occupant feels (against the true hub's own jerk it is within 80 %).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from ilc.speeds import JERK_FILTER_HZ, butter2, lowpass, output_jerk_rad_s3
from plant.interface import Engagement, normalized_slip

SYNC_SLIP = 0.01
"""Slip below which the clutch counts as synchronised (DESIGN.md)."""

def _first_command_time(e: Engagement) -> float:
    nz = np.flatnonzero(np.asarray(e.command) > 0.0)
    return float(nz[0] * e.command_sample_time_s) if nz.size else math.nan


def _synchronised_s(t: np.ndarray, slip: np.ndarray, sync_slip: float) -> float:
    """Time of the first sample from which ``slip`` stays below ``sync_slip``, s (NaN: it
    does not by the end of the record)."""
    above = np.flatnonzero(slip >= sync_slip)
    if above.size == 0:
        return float(t[0])
    if above[-1] == slip.size - 1:
        return math.nan
    return float(t[above[-1] + 1])


def engagement_time_s(e: Engagement, sync_slip: float = SYNC_SLIP) -> float:
    """Time from the first non-zero command until the true slip stays below ``sync_slip``.

    Returns NaN when the clutch has not synchronised for good by the end of the record.
    """
    tr = _truth(e)
    return _synchronised_s(tr.t, tr.slip, sync_slip) - _first_command_time(e)


def jerk_rad_s3(e: Engagement, cutoff_hz: float = JERK_FILTER_HZ) -> np.ndarray:
    """Output shaft jerk d(alpha_out)/dt, rad/s^3, at the evaluation bandwidth ``cutoff_hz``."""
    tr = _truth(e)
    dt = float(tr.t[1] - tr.t[0])
    alpha = np.asarray(tr.accel_out_rad_s2, dtype=float)
    if cutoff_hz and cutoff_hz < 0.5 / dt:
        b, a = butter2(float(cutoff_hz), 1.0 / dt)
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


# ---- the same figures from the sensors ------------------------------------------------------
MEASURED_COLUMNS = ("engagement_time_measured_s", "max_abs_jerk_measured",
                    "t_contact_measured_s")
"""Keys of :func:`measured_metrics`, in order (the last columns of iterations.csv)."""

CONTACT_SLIP = 0.99
"""Measured slip below which the output counts as moving (the slip has left 1): the start
of the window of :func:`max_abs_jerk_measured`."""

MEASURED_ERROR = {
    "rigid, encoders": {"engagement_time_s": 0.010, "max_abs_jerk_ratio": (0.89, 1.1)},
    "rigid, 60-tooth wheels": {"engagement_time_s": 0.010, "max_abs_jerk_ratio": (0.35, 1.8)},
    "compliant": {"engagement_time_s": 0.025, "max_abs_jerk_ratio": None},
}
"""Error of the measured figures against the true ones on the simulator (module notes): the
largest ``|measured - true|`` engagement time in s (compliant: in 95 % of engagements) and
the range of measured / true max |jerk|; None: no bound (the measured jerk is the hub's, the
true one the load's)."""

def _fill_gaps(x: np.ndarray) -> np.ndarray:
    """Non-finite samples replaced by linear interpolation between their finite neighbours."""
    x = np.asarray(x, dtype=float)
    good = np.isfinite(x)
    if good.all() or not good.any():
        return x if good.all() else np.full_like(x, np.nan)
    k = np.arange(x.size)
    return np.interp(k, k[good], x[good])


def reconstruct_speed(t_s: np.ndarray, speed_rad_s: np.ndarray) -> np.ndarray:
    """A measured speed as a signal of time: held readings placed where they were measured.

    A speed sensor that times edges (tooth wheel, encoder) holds each reading until the
    next edge, and the reading is the mean speed over the period it timed. Each new reading
    (a sample where the value changes) is placed at the middle of the interval since the
    previous one, and the signal is interpolated linearly between them; with an encoder
    (a new reading every sample) this is the signal itself, half a sample earlier. A
    reading after zeros (a shaft starting from rest: no reading until two edges have
    passed) is placed half its period before it appeared, with a linear start from 0 at
    2.4 periods before it (constant acceleration from rest, first edge half a pitch away);
    the period is the tooth pitch over the reading, the pitch taken as the median of
    ``reading x interval`` over intervals of 4 samples or more (without such intervals:
    one sample). Without this a wheel's first reading is a step that no torque caused.

    Parameters
    ----------
    t_s : ndarray
        Uniform sample times, s.
    speed_rad_s : ndarray
        Measured speed, rad/s (non-finite samples are interpolated; all non-finite: NaN).

    Returns
    -------
    ndarray
        The speed on ``t_s``, rad/s.
    """
    t = np.asarray(t_s, dtype=float)
    w = _fill_gaps(speed_rad_s)
    if w.size < 3 or not np.isfinite(w).all():
        return w
    dt = float(t[1] - t[0])
    ch = np.flatnonzero(np.diff(w) != 0.0) + 1
    if ch.size == 0:
        return w
    tk, vk = t[ch], w[ch]
    before = np.concatenate([[w[0]], vk[:-1]])  # the reading each new one replaces
    gaps = np.diff(tk)
    use = (gaps >= 4 * dt - 1e-12) & (vk[1:] > 0) & (before[1:] > 0)
    pitch = float(np.median(vk[1:][use] * gaps[use])) if use.sum() >= 3 else math.nan
    xs, ys = [float(t[0])], [float(w[0])]
    last_pos = -1  # index in ch of the last positive reading
    # a reading after a positive one goes to the middle of its interval; runs of them (every
    # sample of an encoder) are placed at once, the same arithmetic as one by one
    prev_t = np.concatenate([[t[0]], tk[:-1]])
    plain = (vk > 0) & (before > 0)
    special = np.flatnonzero(~plain).tolist() + [ch.size]
    j, nxt = 0, 0
    while j < ch.size:
        if plain[j]:
            while special[nxt] < j:
                nxt += 1
            r = special[nxt]  # the run is j..r-1
            mids = np.maximum.accumulate(np.concatenate([[xs[-1]], 0.5 * (tk[j:r] + prev_t[j:r])]))
            xs += mids[1:].tolist()
            ys += vk[j:r].tolist()
            last_pos = r - 1
            j = r
            continue
        v = float(vk[j])
        tj = float(tk[j])
        if v > 0 and before[j] <= 0:  # the first reading after zeros
            period = pitch / v if math.isfinite(pitch) else dt
            if last_pos >= 0 and tj - period <= float(tk[last_pos + 1]) + dt:
                # the zeros were a timeout, not a stop: this period spans them; drop them
                while len(xs) > 1 and ys[-1] <= 0:
                    xs.pop()
                    ys.pop()
                xs.append(max(tj - 0.5 * period, xs[-1]))
                ys.append(v)
            else:  # from rest (or after a stop): a linear start from 0
                start = max(tj - 2.4 * period, xs[-1])
                xs += [start, max(tj - 0.5 * period, start)]
                ys += [0.0, v]
            last_pos = j
        else:  # a zero (timed out: below the sensor's minimum speed) or a negative reading
            xs.append(max(tj, xs[-1]))
            ys.append(v)
        j += 1
    # from the last reading's place to the end: its trend over the last 50 ms (a held value
    # would end the record with a drop in acceleration that no torque caused)
    xa, ya = np.asarray(xs), np.asarray(ys)
    tail = xa >= xa[-1] - 0.05
    slope = 0.0
    if tail.sum() >= 3 and np.ptp(xa[tail]) > 0 and (ya[tail] > 0).all():
        slope = float(np.polyfit(xa[tail], ya[tail], 1)[0])
    xs.append(max(float(t[-1]), xs[-1]))
    ys.append(ys[-1] + slope * (xs[-1] - xs[-2]))
    return np.interp(t, np.asarray(xs), np.asarray(ys))


def _reconstructed(e: Engagement) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample times (s) and both measured speeds through :func:`reconstruct_speed` (rad/s)."""
    m = e.measurement
    t = np.asarray(m.t, dtype=float)
    return t, reconstruct_speed(t, m.speed_in_rad_s), reconstruct_speed(t, m.speed_out_rad_s)


def _filtered_slip(t: np.ndarray, slip: np.ndarray, cutoff_hz: float) -> np.ndarray:
    s = _fill_gaps(slip)
    if t.size < 3 or not np.isfinite(s).all():
        return s
    return lowpass(s, float(t[1] - t[0]), cutoff_hz)


def _engagement_time(e: Engagement, t: np.ndarray, s: np.ndarray, sync_slip: float) -> float:
    if s.size == 0 or not np.isfinite(s).all():
        return math.nan
    return _synchronised_s(t, s, sync_slip) - _first_command_time(e)


def _contact_time(t: np.ndarray, slip: np.ndarray, level: float) -> float:
    k = np.flatnonzero(slip < level)
    return float(t[k[0]]) if k.size else math.nan


def _max_jerk_after(t: np.ndarray, w_out: np.ndarray, tc: float, cutoff_hz: float) -> float:
    if not math.isfinite(tc):
        return math.nan
    vals = np.abs(output_jerk_rad_s3(t, w_out, cutoff_hz)[t >= tc])
    return float(np.max(vals)) if vals.size and np.isfinite(vals).all() else math.nan


def measured_slip(e: Engagement, cutoff_hz: float = JERK_FILTER_HZ) -> np.ndarray:
    """The measured slip at the evaluation bandwidth: :func:`reconstruct_speed` of both
    speeds, the normalised slip, then the 10 Hz zero-phase low pass of :func:`jerk_rad_s3`
    (dimensionless; NaN where the input speed is not positive, interpolated over)."""
    t, w_in, w_out = _reconstructed(e)
    return _filtered_slip(t, normalized_slip(w_in, w_out), cutoff_hz)


def engagement_time_measured_s(e: Engagement, sync_slip: float = SYNC_SLIP,
                               cutoff_hz: float = JERK_FILTER_HZ) -> float:
    """:func:`engagement_time_s` from the sensors: until the 10 Hz measured slip stays below
    ``sync_slip``, s.

    The slip of encoders and tooth wheels is noisy and quantised near 0 (a 60-tooth wheel's
    pitch errors alone are ~0.5 % of slip), so the raw slip would cross 0.01 long after
    lock-up; :func:`measured_slip` is low-passed at the jerk's 10 Hz. Same convention as
    the true one: the first sample from which it stays below, minus the time of the first
    non-zero command; NaN when it does not by the end of the record. Error against the true
    one on the simulator: module notes.
    """
    t = np.asarray(e.measurement.t, dtype=float)
    return _engagement_time(e, t, measured_slip(e, cutoff_hz), sync_slip)


def measured_contact_time_s(e: Engagement, level: float = CONTACT_SLIP) -> float:
    """When the output starts to move by the sensors: the first sample with the measured
    slip (of :func:`reconstruct_speed`, unfiltered: the zero-phase filter would anticipate
    it) below ``level`` (0.99: the slip has left 1), s; NaN if it never does.

    It comes a few ms after the piston's contact, or before it where drag turns the output
    faster than 1 % of the input; the jerk there is small either way.
    """
    t, w_in, w_out = _reconstructed(e)
    return _contact_time(t, normalized_slip(w_in, w_out), level)


def jerk_measured_rad_s3(e: Engagement, cutoff_hz: float = JERK_FILTER_HZ) -> np.ndarray:
    """:func:`jerk_rad_s3` from the measured output speed, rad/s^3.

    The output speed (:func:`reconstruct_speed`) differentiated to an acceleration, the same
    10 Hz zero-phase 2nd-order Butterworth low pass as the true acceleration gets, and
    differentiated again. It is the jerk of the shaft the output sensor reads: the clutch
    hub, the load's only with a rigid shaft (:mod:`plant.interface`).
    """
    m = e.measurement
    t = np.asarray(m.t, dtype=float)
    return output_jerk_rad_s3(t, reconstruct_speed(t, m.speed_out_rad_s), cutoff_hz)


def max_abs_jerk_measured(e: Engagement, cutoff_hz: float = JERK_FILTER_HZ) -> float:
    """:func:`max_abs_jerk` from the sensors: the largest |jerk| of
    :func:`jerk_measured_rad_s3` from :func:`measured_contact_time_s` on, rad/s^3 (NaN
    without it). Error against the true (load's) one on the simulator: module notes.
    """
    t, w_in, w_out = _reconstructed(e)
    tc = _contact_time(t, normalized_slip(w_in, w_out), CONTACT_SLIP)
    return _max_jerk_after(t, w_out, tc, cutoff_hz)


def measured_metrics(e: Engagement) -> dict[str, float]:
    """The figures of :data:`MEASURED_COLUMNS` from the sensors alone (s, rad/s^3, s).

    Filled for every engagement, with truth or without; NaN where not reached (no
    synchronisation, the output never moving) or the sensors give nothing usable. Each
    speed is reconstructed once for all three.
    """
    t, w_in, w_out = _reconstructed(e)
    slip = normalized_slip(w_in, w_out)
    tc = _contact_time(t, slip, CONTACT_SLIP)
    return {"engagement_time_measured_s": _engagement_time(
                e, t, _filtered_slip(t, slip, JERK_FILTER_HZ), SYNC_SLIP),
            "max_abs_jerk_measured": _max_jerk_after(t, w_out, tc, JERK_FILTER_HZ),
            "t_contact_measured_s": tc}


def measured_vs_true(e: Engagement) -> dict[str, float]:
    """The measured figures of ``e`` against the true ones (needs ``e.truth``).

    Returns
    -------
    dict
        ``engagement_time_s``, ``engagement_time_measured_s`` and their difference
        ``engagement_time_error_s`` (measured - true, s); ``max_abs_jerk``,
        ``max_abs_jerk_measured`` and ``max_abs_jerk_ratio`` (measured / true).
    """
    m = measured_metrics(e)
    te, tm = engagement_time_s(e), m["engagement_time_measured_s"]
    jt, jm = max_abs_jerk(e), m["max_abs_jerk_measured"]
    return {"engagement_time_s": te, "engagement_time_measured_s": tm,
            "engagement_time_error_s": tm - te, "max_abs_jerk": jt,
            "max_abs_jerk_measured": jm, "max_abs_jerk_ratio": jm / jt if jt else math.nan}
