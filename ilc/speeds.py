"""Measured shaft speeds made fit for learning: period-timed tooth wheels re-timed.

A speed sensor that times the period between tooth edges reports, at each edge, the mean
speed over the tooth interval that just ended, holds it until the next edge, and reads zero
until two edges have passed (or after a timeout at low speed). The held value is late by
half a tooth interval and more: at a few rad/s with 60 teeth that is tens of ms, which is
what a contact detector and a slip model would read as a delay of the clutch. Here each
reading is put back at the middle of its interval and the readings are joined by straight
lines; encoders (M/T method), whose readings change every sample, pass unchanged. Units:
s, rad/s.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from scipy import signal

from plant.interface import Measurement

JERK_FILTER_HZ = 10.0
"""Bandwidth at which an output jerk is judged, Hz (the controller's and the evaluation's,
:mod:`experiments.metrics`).

A rigid driveline's output acceleration steps at lock-up, so the raw derivative would
depend only on the sample rate. Comfort is judged on low-passed acceleration (ISO 2631-1
weights whole-body vibration mostly below 10 Hz; drivelines filter the torque the same
way): the jerk is the derivative of the acceleration after a zero-phase 2nd-order
Butterworth low pass at this frequency."""

PAD_S = 0.3
"""Padding of the zero-phase filter at each end, s (the 10 Hz filter settles in ~0.1 s)."""

HELD_FRACTION = 0.5
"""A speed whose non-zero samples repeat the previous one this often is period-timed."""


def held_fraction(speed_rad_s: np.ndarray, max_speed_rad_s: float = math.inf) -> float:
    """Fraction of the non-zero samples (below ``max_speed_rad_s``, rad/s) that repeat the
    previous sample exactly."""
    w = np.asarray(speed_rad_s, dtype=float)
    if w.size < 2:
        return 0.0
    moving = (w[1:] != 0) & (np.abs(w[1:]) < max_speed_rad_s)
    same = (np.diff(w) == 0) & moving
    return float(same.sum() / max(int(moving.sum()), 1))


def is_period_timed(speed_rad_s: np.ndarray, max_speed_rad_s: float = math.inf) -> bool:
    """Whether a speed record looks like a held, edge-updated (period-timed) reading.

    ``max_speed_rad_s`` judges it on the slower samples only: a fine tooth wheel at speed
    gives a new reading nearly every sample, like an encoder, but holds its readings for
    many samples at low speed, where an encoder's still change every sample.
    """
    return held_fraction(speed_rad_s, max_speed_rad_s) > HELD_FRACTION


def retime_period_speed(t_s: np.ndarray, speed_rad_s: np.ndarray) -> np.ndarray:
    """A period-timed speed with every reading at the middle of its tooth interval.

    Parameters
    ----------
    t_s : ndarray
        Sample times, s (uniform).
    speed_rad_s : ndarray
        The held readings, rad/s; zero where the sensor shows no speed.

    Returns
    -------
    ndarray
        The speed on the same grid: straight lines between the re-timed readings, zero where
        the sensor read zero (a shaft at rest when the record starts: zero until its first
        edge, then a ramp to its first reading; a turning one: its first reading held). A
        reading's interval is the time since the previous reading; after a zero it follows
        from the tooth pitch, estimated as the median of reading x interval over intervals
        of at least 8 samples (one sample where there are not enough).
    """
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(speed_rad_s, dtype=float)
    k = np.flatnonzero((np.diff(w) != 0) & (w[1:] > 0)) + 1  # samples where a reading shows
    if k.size < 3 or t.size != w.size:
        return w.copy()
    dt = float(t[1] - t[0])
    iv = np.diff(t[k])
    wk = w[k[1:]]
    sel = (iv >= 8 * dt) & (w[k[:-1]] > 0)
    pitch = float(np.median(wk[sel] * iv[sel])) if sel.sum() >= 3 else math.nan
    after_zero = np.ones(k.size, dtype=bool)
    after_zero[1:] = w[k[1:] - 1] == 0
    half = 0.5 * pitch / w[k] if math.isfinite(pitch) else np.full(k.size, dt)
    t_mid = np.empty(k.size)
    t_mid[1:] = 0.5 * (t[k[1:]] + t[k[:-1]])
    t_mid[after_zero] = t[k[after_zero]] - half[after_zero]
    out = np.interp(t, t_mid, w[k])
    before = t < t_mid[0]
    if w[0] > 0:  # turning when the record starts: its reading from before holds
        out[before] = np.interp(t[before], [t[0], t_mid[0]], [w[0], w[k[0]]])
    else:  # at rest: zero until the first edge, then up to the first reading
        first_edge = t_mid[0] - half[0]
        out[before] = np.interp(t[before], [first_edge, t_mid[0]], [0.0, w[k[0]]], left=0.0)
    out[(w == 0) & (t > t_mid[0])] = 0.0  # a later timeout: the shaft (nearly) stood
    return out


def condition_measurement(m: Measurement) -> Measurement:
    """The measurement with its period-timed speed channels re-timed (others unchanged).

    A channel is period-timed where it holds its readings (:func:`is_period_timed`) over
    the whole record or below half the input's median speed: at speed a fine wheel, or
    any wheel sampled every 2 ms, gives a new reading nearly every sample, and only the
    slow part of the record shows what the sensor is.
    """
    changes = {}
    low = 0.5 * float(np.median(np.abs(np.asarray(m.speed_in_rad_s, dtype=float))))
    for name in ("speed_in_rad_s", "speed_out_rad_s"):
        w = getattr(m, name)
        if is_period_timed(w) or is_period_timed(w, low):
            changes[name] = retime_period_speed(m.t, w)
    return dataclasses.replace(m, **changes) if changes else m


@functools.lru_cache(maxsize=16)
def butter2(cutoff_hz: float, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """``(b, a)`` of the 2nd-order Butterworth low pass at ``cutoff_hz`` for a sampling rate
    of ``fs_hz`` (``scipy.signal.butter``), cached and read-only: designing it takes about
    0.7 ms, more than filtering an engagement's record with it."""
    b, a = signal.butter(2, cutoff_hz, fs=fs_hz)
    b.flags.writeable = False
    a.flags.writeable = False
    return b, a


def lowpass(x: np.ndarray, dt_s: float, cutoff_hz: float = JERK_FILTER_HZ) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low pass of a uniformly sampled signal.

    Each end is padded over :data:`PAD_S` with the median of its first or last 20 ms
    instead of the end sample alone, so the noise of one sample at the end of a measured
    record makes no spike. A cutoff of 0 or at or above Nyquist returns the signal.
    """
    x = np.asarray(x, dtype=float)
    if not cutoff_hz or cutoff_hz >= 0.5 / dt_s or x.size < 3:
        return x
    b, a = butter2(float(cutoff_hz), 1.0 / dt_s)
    n = max(int(round(PAD_S / dt_s)), 3)
    m = max(int(round(0.02 / dt_s)), 1)
    xp = np.concatenate([np.full(n, np.median(x[:m])), x, np.full(n, np.median(x[-m:]))])
    return signal.filtfilt(b, a, xp, padtype=None)[n:-n]


def output_jerk_rad_s3(t_s: np.ndarray, speed_out_rad_s: np.ndarray,
                       cutoff_hz: float = JERK_FILTER_HZ) -> np.ndarray:
    """The output shaft's jerk from its measured speed, rad/s^3: differentiated, low-passed
    at ``cutoff_hz`` (:func:`lowpass`) and differentiated again. NaN everywhere where the
    speed is not finite or the record has fewer than 3 samples.

    It is the jerk of the shaft the output sensor reads (the clutch hub: the load's with a
    rigid shaft, more than the load's where a compliant shaft lets the hub ring).
    """
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(speed_out_rad_s, dtype=float)
    if t.size < 3 or w.shape != t.shape or not np.isfinite(w).all():
        return np.full(t.shape, np.nan)
    dt = float(t[1] - t[0])
    return np.gradient(lowpass(np.gradient(w, dt), dt, cutoff_hz), dt)
