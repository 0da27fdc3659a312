"""What the high level reads from the measured speeds: contact time, slip at K1*, crossings.

Plain functions over arrays (s, rad/s, bar, A, dimensionless slip). :func:`detect_contact`
finds when the torque transfer commences (the paper's t_start) from the speeds,
:func:`piston_stop_time` when the piston stopped against the plates from the line pressure,
:func:`slip_at` reads the slip s1 at the planned switch K1*, :func:`crossing_time` when a slip
falls below a level for good.
"""

from __future__ import annotations

import math

import numpy as np

from plant.interface import normalized_slip


def slip_rate_per_s(t_s: np.ndarray, slip: np.ndarray, window_s: float = 0.01) -> np.ndarray:
    """Rate of fall of the slip, -ds/dt in 1/s, by a centred local linear fit over ``window_s``.

    (Savitzky-Golay derivative of order 1; the ends are padded with the end values.)
    """
    t = np.asarray(t_s, dtype=float)
    s = np.asarray(slip, dtype=float)
    dt = float(t[1] - t[0])
    n = max(int(round(window_s / dt)) | 1, 3)
    k = np.arange(n) - (n - 1) / 2
    w = k / (k @ k) / dt
    pad = np.concatenate([np.full(n // 2, s[0]), s, np.full(n // 2, s[-1])])
    return -np.convolve(pad, w[::-1], mode="valid")


def detect_contact(t_s: np.ndarray, speed_in_rad_s: np.ndarray, speed_out_rad_s: np.ndarray,
                   *, drop: float = 0.03, rise_fraction: float = 0.2, window_s: float = 0.02,
                   search_s: float = 0.3) -> float:
    """Contact time from the measured shaft speeds: when the torque transfer commences.

    Before contact only the oil-film drag acts and the slip falls slowly; once the piston
    presses the plates the friction torque builds up and the rate of fall of the slip rises
    steeply. The detector

    1. finds the first big slip drop (the slip ``drop`` below its initial value),
    2. takes the peak slip rate in the 50 ms after it and the drag-phase rate before it
       (median over the preceding ``search_s``, with its noise level),
    3. finds the first time the rate rises for good above a threshold (``rise_fraction`` of
       the way from the drag rate to the peak, and at least four noise deviations): its
       mean over the next 10 ms must stay above the threshold, so encoder noise and
       single-edge blips at a nearly standing shaft do not count,
    4. and refines it by a straight line through the rate's rise there, extrapolated back
       to the drag rate.
    5. In cold oil the drag of the open clutch (highest in viscous oil, and rising as the
       piston closes the gap) can bring the load up to speed before the plates touch, and
       the slip drop of step 1 is the drag's (:func:`_drag_moved`). Steps 2-4 are then run
       again from the first time the slip's fall rate rises past the drag-phase rate
       before (:func:`_past_drag`); where that contact is more than :data:`DRAG_AGREE_S`
       later than the first, it is the one.

    On the simulated bench (M/T encoders) the error is a few ms when the contact transmits
    torque at once, up to about 10 ms when the torque builds up slowly (heavy load); a
    contact at the kiss point that transmits no torque is found when the torque builds up.

    Parameters
    ----------
    t_s : ndarray
        Sample times, s.
    speed_in_rad_s, speed_out_rad_s : ndarray
        Measured input and output shaft speeds, rad/s.
    drop : float
        Slip drop that certainly means the clutch is transmitting torque.
    rise_fraction : float
        Fraction of the rate rise that marks its start.
    window_s : float
        Length of the local fit of the slip rate, s.
    search_s : float
        How far before the slip drop the drag-phase rate is taken, s.

    Returns
    -------
    float
        Contact time in s, or NaN if the slip never drops by ``drop``.
    """
    t = np.asarray(t_s, dtype=float)
    w_out = np.array(speed_out_rad_s, dtype=float)
    if t.size != w_out.size or t.size < 10:
        raise ValueError("t_s and the speeds must have the same length (at least 10 samples)")
    # an encoder reads 0 until the shaft has turned through two edges: the first reading
    # is a step from 0 that no torque caused; ramp from rest to it instead
    moving = np.flatnonzero(np.isfinite(w_out) & (w_out != 0))  # a load torque: it may roll back
    if moving.size and moving[0] > 0:
        k0 = int(moving[0])
        w_out[:k0] = w_out[k0] * (t[:k0] - t[0]) / max(t[k0] - t[0], 1e-12)
    s = normalized_slip(speed_in_rad_s, w_out)
    good = np.isfinite(s)
    if good.sum() < 10:
        return math.nan
    if not good.all():
        s = np.interp(t, t[good], s[good])
    dt = float(t[1] - t[0])
    r = slip_rate_per_s(t, s, window_s)
    s0 = float(np.median(s[: max(int(0.02 / dt), 1)]))
    below = np.flatnonzero(s < s0 - drop)
    if below.size == 0:
        return math.nan
    k_drop = int(below[0])
    refine = _rise_start(t, r, k_drop, rise_fraction, window_s, search_s)
    if moving.size == 0 or not _drag_moved(t, s, r, w_out, speed_in_rad_s, int(moving[0]),
                                           k_drop, refine, window_s):
        return refine
    k_drag = _past_drag(t, r, k_drop, int(moving[0]), window_s)
    if k_drag > k_drop:
        later = _rise_start(t, r, k_drag, rise_fraction, window_s, search_s)
        if later - refine > DRAG_AGREE_S:
            return later
    return refine


def _rise_start(t: np.ndarray, r: np.ndarray, k_drop: int, rise_fraction: float,
                window_s: float, search_s: float) -> float:
    """Steps 2-4 of :func:`detect_contact`: where the slip rate ``r`` (1/s) began its rise
    to the drop at ``k_drop``, s."""
    dt = float(t[1] - t[0])
    k_hi = min(k_drop + int(0.05 / dt), r.size)
    k_peak = k_drop + int(np.argmax(r[k_drop:k_hi]))
    peak = float(r[k_peak])
    k_lo = max(k_drop - int(search_s / dt), 0)
    n_win = max(int(round(window_s / dt)), 2)
    pre = r[k_lo:max(k_drop - n_win, k_lo + 1)]
    base = float(np.median(pre)) if pre.size > 5 else 0.0
    noise = 1.4826 * float(np.median(np.abs(pre - base))) if pre.size > 5 else 0.0
    thr = base + max(rise_fraction * (peak - base), min(4.0 * noise, 0.5 * (peak - base)))
    n_keep = max(int(round(0.01 / dt)), 1)
    ahead = np.convolve(r, np.ones(n_keep) / n_keep, mode="full")[n_keep - 1:]  # mean of next
    up = np.flatnonzero((r[k_lo:k_peak + 1] > thr) & (ahead[k_lo:k_peak + 1] > thr))
    k_c = k_lo + int(up[0]) if up.size else k_peak
    n_fit = max(int(round(0.01 / dt)), 2)
    a, b = max(k_c - n_fit // 2, 0), min(k_c + n_fit, k_peak)
    if b - a < 3:
        return float(t[k_c])
    slope, icpt = np.polyfit(t[a:b + 1], r[a:b + 1], 1)
    if slope <= 0:
        return float(t[k_c])
    return float(np.clip((base - icpt) / slope, t[max(k_c - 2 * n_fit, 0)], t[k_c]))


DRAG_AGREE_S = 0.02
"""Where the contact found past the drag (:func:`_past_drag`) is no more than this later
than the one found from the first big drop, the first stands (the detector's own error
is about 10 ms), s."""

DRAG_LAG_S = 0.1
"""How long before a sample the window of its drag-phase rate ends in :func:`_past_drag`,
s (a slow torque build-up must not reach into it)."""

DRAG_WINDOW_S = 0.1
"""Length of the window whose median slip fall rate is the drag-phase rate in
:func:`_past_drag`, s."""

DRAG_RATE_RATIO = 2.0
"""A slip fall rate this many times the drag-phase rate is a contact's (:func:`_past_drag`)."""

DRAG_CONSISTENCY = 4.0
"""Largest ratio of the drag-phase output acceleration to the mean acceleration from rest to
the output's first reading that :func:`_drag_moved` takes as one drag acting since the start
(the drag rises as the piston closes the gap, by about 2 times on the simulated bench)."""


def _drag_moved(t: np.ndarray, s: np.ndarray, r: np.ndarray, w_out: np.ndarray,
                w_in: np.ndarray, k_first: int, k_drop: int, contact_s: float,
                window_s: float) -> bool:
    """Whether the oil drag, not a contact, made the slip drop at ``k_drop``.

    The drag-phase rate is the median slip fall rate from the output's first reading
    (sample ``k_first``) to the contact found from the drop (``contact_s``), or to the
    drop where that leaves too few samples. The drag made the drop where that rate,
    over the time from the first reading to the drop, explains at least half the slip's
    fall in it, and where it is the drag that moved the output from rest: the output
    acceleration it gives is at most :data:`DRAG_CONSISTENCY` times the mean one from rest
    to the first reading (a contact before the first reading gives a rate the record's
    start cannot have had).
    """
    dt = float(t[1] - t[0])
    guard = max(int(round(window_s / dt)), 3)
    a = k_first + guard
    b = int(np.searchsorted(t, contact_s)) - guard
    if b - a < guard:
        b = k_drop
    if b - a < guard:
        return False
    rate = float(np.median(r[a:b]))
    fall = float(s[k_first] - s[k_drop])
    if not rate * (t[k_drop] - t[k_first]) >= 0.5 * fall:
        return False
    speed_in = float(np.nanmedian(np.asarray(w_in, dtype=float)[:k_drop + 1]))
    from_rest = float(w_out[k_first]) / max(float(t[k_first] - t[0]), dt)
    return bool(rate * speed_in <= DRAG_CONSISTENCY * from_rest)


def _past_drag(t: np.ndarray, r: np.ndarray, k_drop: int, k_first: int,
               window_s: float) -> int:
    """The first sample from ``k_drop`` on at which the slip fall rate ``r`` (1/s, fitted
    over ``window_s``) rises past what the oil drag gives, -1 where none does (see
    :func:`detect_contact`).

    The drag-phase rate at sample k is the median rate over the :data:`DRAG_WINDOW_S` that
    ends :data:`DRAG_LAG_S` before k (from the output's first reading ``k_first`` on); the
    rate past it is one whose mean over the next 10 ms is at least
    :data:`DRAG_RATE_RATIO` times that and four of the window's noise deviations above
    it (the drag of a closing gap rises by tens of per cent over that lag, a contact's
    friction torque by many times).
    """
    dt = float(t[1] - t[0])
    lag = max(int(round(DRAG_LAG_S / dt)), 1)
    win = max(int(round(DRAG_WINDOW_S / dt)), 3)
    guard = max(int(round(window_s / dt)), 3)  # the rate's fit window at the first reading
    start = k_first + guard
    n_keep = max(int(round(0.01 / dt)), 1)
    ahead = np.convolve(r, np.ones(n_keep) / n_keep, mode="full")[n_keep - 1:]
    k0 = max(k_drop, start + guard + lag)
    full = max(k0, start + lag + win)  # from here on every window is win samples long
    for k in range(k0, min(full, r.size)):  # windows clipped at the first reading
        pre = r[start:k - lag]
        drag = float(np.median(pre))
        noise = 1.4826 * float(np.median(np.abs(pre - drag)))
        if ahead[k] >= DRAG_RATE_RATIO * drag and ahead[k] - drag >= 4.0 * noise:
            return k
    if full >= r.size:
        return -1
    pre = np.lib.stride_tricks.sliding_window_view(r, win)[full - lag - win:r.size - lag - win]
    drag = np.median(pre, axis=1)
    noise = 1.4826 * np.median(np.abs(pre - drag[:, None]), axis=1)
    a = ahead[full:]
    hit = np.flatnonzero((a >= DRAG_RATE_RATIO * drag) & (a - drag >= 4.0 * noise))
    return int(full + hit[0]) if hit.size else -1


def piston_stop_time(t_s: np.ndarray, pressure_bar: np.ndarray, current_a: np.ndarray, *,
                     after_s: float, before_s: float | None = None,
                     rise_bar: float = 0.3, noise_factor: float = 8.0,
                     window_s: float = 0.005, quiet_s: float = 0.02,
                     current_tolerance: float = 0.01) -> float:
    """When the piston stopped against the plates, from the line pressure, s.

    While the piston strokes, the oil that moves it flows through the valve and the line
    pressure stays below what the valve would hold in a closed chamber; when the piston
    meets the plates the flow stops and the pressure jumps within a few ms (about 1 bar in
    5 ms where the fill pulse is still on). A pressure rise that the valve did not cause is
    that stop: the first time ``t`` in ``[after_s, before_s]`` at which

    1. the pressure has risen by at least ``max(rise_bar, noise_factor x noise)`` over
       ``window_s`` (the noise: of that rise, from the record's second differences, which
       ramps do not inflate),
    2. over the ``window_s`` before it the pressure rose by less than a third of that (an
       onset, not the end of a slower rise such as the fill's start),
    3. and the measured valve current did not rise over the ``quiet_s`` before it by more
       than ``current_tolerance`` of its range (the valve did not drive the rise: not a
       loop's recovery after a step, not a ramp).

    The time returned is the first sample of that window at which the pressure is a
    quarter of the way (and three noise deviations) above its level before. A stop at
    the holding pressure, where the piston arrives slowly, may leave no such rise (NaN):
    then the speeds must tell. A current that never changes says nothing about what drove
    the pressure (NaN too). How it was measured: docs/design-notes.md, "The piston's stop
    in the line pressure".

    Parameters
    ----------
    t_s, pressure_bar, current_a : ndarray
        Sample times (s, uniform), measured line pressure (bar) and valve current (A).
    after_s, before_s : float
        Search window, s (``before_s`` None: to the end of the record).
    rise_bar : float
        Smallest rise that counts, bar.
    noise_factor : float
        The rise must also be this many times the noise of a ``window_s`` rise.
    window_s, quiet_s : float
        Length of the rise and of the current's quiet time before it, s.
    current_tolerance : float
        Largest current rise over ``quiet_s``, as a fraction of the record's current range.

    Returns
    -------
    float
        The stop time in s, or NaN where no such rise is in the window.
    """
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(pressure_bar, dtype=float)
    cur = np.asarray(current_a, dtype=float)
    if t.size < 10 or p.shape != t.shape or cur.shape != t.shape:
        return math.nan
    good = np.isfinite(p) & np.isfinite(cur)
    if good.sum() < 10:
        return math.nan
    if not good.all():
        p = np.interp(t, t[good], p[good])
        cur = np.interp(t, t[good], cur[good])
    dt = float(t[1] - t[0])
    n = max(int(round(window_s / dt)), 1)
    m = max(int(round(quiet_s / dt)), 1)
    if t.size <= n + m + 2:
        return math.nan
    rise = np.full(t.size, -np.inf)
    rise[n:] = p[n:] - p[:-n]
    prev = np.full(t.size, np.inf)
    prev[2 * n:] = rise[n:-n]
    # the current's rise over the last quiet_s: running maximum minus its value then
    win = np.lib.stride_tricks.sliding_window_view(cur, m + 1)
    cur_rise = np.full(t.size, np.inf)
    cur_rise[m:] = win.max(axis=1) - cur[:-m]
    span = float(cur.max() - cur.min())
    if not span > 0.0:
        return math.nan
    d2 = p[2:] - 2.0 * p[1:-1] + p[:-2]
    noise = math.sqrt(2.0 / 6.0) * 1.4826 * float(np.median(np.abs(d2 - np.median(d2))))
    thr = max(rise_bar, noise_factor * noise)
    inside = t >= after_s
    if before_s is not None:
        inside &= t <= before_s
    cand = np.flatnonzero(inside & (rise >= thr) & (prev < thr / 3.0)
                          & (cur_rise <= current_tolerance * span))
    if cand.size == 0:
        return math.nan
    k = int(cand[0])
    base = float(np.mean(p[max(k - 3 * n, 0):k - n + 1]))  # the level before the rise
    seg = p[k - n:k + 1] - base
    level = max(0.25 * seg[-1], 3.0 * noise / math.sqrt(2.0))
    return float(t[k - n + int(np.argmax(seg >= level))])


def slip_at(t_s: np.ndarray, slip: np.ndarray, time_s: float, half_window_s: float = 0.005
            ) -> float:
    """Mean measured slip in ``time_s +- half_window_s`` (s1 at K1*); NaN outside the record."""
    t = np.asarray(t_s, dtype=float)
    s = np.asarray(slip, dtype=float)
    sel = (t >= time_s - half_window_s) & (t <= time_s + half_window_s) & np.isfinite(s)
    return float(np.mean(s[sel])) if sel.any() else math.nan


def crossing_time(t_s: np.ndarray, slip: np.ndarray, level: float, after_s: float = 0.0
                  ) -> float:
    """When the slip falls below ``level`` for good after ``after_s``, s (interpolated).

    The last downward crossing of ``level`` after ``after_s``: the first sample from which
    the slip stays at or below it, with the time interpolated linearly between that sample
    and the one before. NaN if the slip is still above ``level`` at the end of the record
    (or never was above it after ``after_s``). NaN samples count as above.

    Parameters
    ----------
    t_s, slip : array_like
        Sample times, s, and the normalised slip at them (measured or predicted).
    level : float
        Slip level (dimensionless), e.g. the synchronisation threshold.
    after_s : float
        Only the record from this time on is searched, s.
    """
    t = np.asarray(t_s, dtype=float)
    s = np.nan_to_num(np.asarray(slip, dtype=float), nan=np.inf)
    sel = np.flatnonzero(t >= after_s)
    if sel.size == 0:
        return math.nan
    t, s = t[sel], s[sel]
    above = np.flatnonzero(s > level)
    if above.size == 0 or above[-1] == s.size - 1:
        return math.nan
    k = int(above[-1])
    s0, s1 = s[k], s[k + 1]
    if not math.isfinite(s0):
        return float(t[k + 1])
    frac = (s0 - level) / (s0 - s1) if s0 != s1 else 1.0
    return float(t[k] + frac * (t[k + 1] - t[k]))
