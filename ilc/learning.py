"""High-level learning laws (core paper section V) and what they need from the sensors.

* :func:`saturated` is the dimensionless learning function C of the paper's Fig. 3: a dead
  band for small errors (no needless corrections once close), linear in between, and
  saturation at +-1 (bounded corrections).
* :func:`update_inverse_gamma` is eq. (2):
  ``1/gamma <- 1/gamma + rho C((t*_start - t_start)/sigma)`` (with an optional margin on
  t*_start, :attr:`LearningLaws.contact_margin_s`).
* :func:`update_p1` is eq. (3): ``p1 <- p1 + tau C((s1* - s1)/varsigma)``.
* :func:`detect_contact` finds the contact time from the measured shaft speeds only;
  :func:`slip_at` reads the measured slip s1 at the planned transition K1*.

Sign convention. The laws are written exactly as in the paper, with signed gains. When the
piston touches the plates earlier than predicted (``t*_start > t_start``) the model
under-estimates the piston's speed, so gamma must grow and 1/gamma (a measure of the
travel) must shrink: ``rho < 0``. When the slip at K1* is below its target
(``s1 < s1*``, too much torque) p1 must fall: ``tau < 0``. The defaults of
:class:`LearningLaws` are negative for that reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant.interface import normalized_slip


def saturated(x: float | np.ndarray, dead_band: float = 0.1) -> float | np.ndarray:
    """Dimensionless saturated learning function C (core paper Fig. 3).

    ``C(x) = 0`` for ``|x| <= dead_band``, ``sign(x) (|x| - dead_band) / (1 - dead_band)``
    for ``dead_band < |x| < 1`` and ``sign(x)`` for ``|x| >= 1``: odd, continuous,
    bounded by 1.

    Parameters
    ----------
    x : float or ndarray
        Normalised error (dimensionless).
    dead_band : float
        Half-width of the dead band, in [0, 1).
    """
    if not 0.0 <= dead_band < 1.0:
        raise ValueError(f"dead_band must be in [0, 1), got {dead_band!r}")
    xa = np.asarray(x, dtype=float)
    if np.any(np.isnan(xa)):
        raise ValueError("saturated() got NaN: the error of a learning law is undefined")
    mag = np.clip((np.abs(xa) - dead_band) / (1.0 - dead_band), 0.0, 1.0)
    out = np.sign(xa) * mag
    return float(out) if np.ndim(x) == 0 else out


@dataclass(frozen=True)
class LearningLaws:
    """Gains of the high-level learning laws (eqs. 2 and 3).

    Attributes
    ----------
    rho : float
        Change of 1/gamma per unit of C, in command units (A for a current command, bar
        for a pressure command). Negative: see the module's sign convention. Default
        -0.06 A: a saturated contact-time error moves the model's holding level by 60 mA.
    sigma_s : float
        Contact-time error that saturates C, s. Default 0.05 s (five LP samples).
    tau_bar : float
        Change of p1 per unit of C, bar. Negative (module docstring). Default -0.5 bar.
    varsigma : float
        Slip error that saturates C (dimensionless). Default 0.04.
    dead_band : float
        Dead band of C (fraction of the saturating error). Default 0.12: contact-time
        errors below 6 ms and slip errors below 0.005 leave gamma and p1 unchanged, which
        is what lets the campaign settle (core paper section V-A).
    s1_target : float
        Desired slip at K1*, s1* (0.9 in the paper).
    contact_margin_s : float
        How long after the predicted contact t*_start the piston should actually touch, s:
        eq. (2) drives ``t_start`` to ``t*_start + contact_margin_s``. The plan drops the
        fill pressure at t*_start (1d); a piston that touches exactly then still carries
        the fill pressure into the plates, one that arrives a little later creeps in at
        the holding pressure. 0 gives the paper's law.
    gate_p1_by_timing : bool
        Scale the p1 step by the confidence in the contact timing (:func:`update_p1`).
    p1_reference_sensitivity : float
        Fall of s1 per bar of p1 for which ``tau_bar`` is tuned, 1/bar (0.04: the default
        bench at 8.4 kg m2). With the slip model's own sensitivity the controller scales
        the p1 step by the ratio (:func:`update_p1`).
    inverse_gamma_bounds : tuple of float
        Safety bounds on 1/gamma, command units.
    p1_bounds_bar : tuple of float
        Safety bounds on p1, bar.
    """

    rho: float = -0.6
    sigma_s: float = 0.06
    tau_bar: float = -0.5
    varsigma: float = 0.04
    dead_band: float = 0.15
    s1_target: float = 0.9
    contact_margin_s: float = 0.0
    gate_p1_by_timing: bool = True
    p1_reference_sensitivity: float = 0.04
    inverse_gamma_bounds: tuple[float, float] = (0.05, 20.0)
    p1_bounds_bar: tuple[float, float] = (0.5, 19.0)

    def __post_init__(self) -> None:
        for name in ("rho", "sigma_s", "tau_bar", "varsigma", "dead_band", "s1_target",
                 "contact_margin_s"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if self.sigma_s <= 0 or self.varsigma <= 0:
            raise ValueError("sigma_s and varsigma must be > 0")
        if not 0.0 <= self.dead_band < 1.0:
            raise ValueError(f"dead_band must be in [0, 1), got {self.dead_band!r}")
        if not 0.0 < self.s1_target < 1.0:
            raise ValueError(f"s1_target must be in (0, 1), got {self.s1_target!r}")
        for name in ("inverse_gamma_bounds", "p1_bounds_bar"):
            lo, hi = getattr(self, name)
            if not 0 < lo < hi:
                raise ValueError(f"{name} must be (low, high) with 0 < low < high")


def update_inverse_gamma(inverse_gamma: float, t_start_pred_s: float, t_start_s: float,
                         laws: LearningLaws) -> float:
    """Eq. (2): the next 1/gamma from the predicted and the measured contact time.

    Parameters
    ----------
    inverse_gamma : float
        Current 1/gamma (command units).
    t_start_pred_s, t_start_s : float
        Predicted contact time ``(K1* - N) Ts`` and measured contact time, s.
    laws : LearningLaws

    Returns
    -------
    float
        The new 1/gamma, clipped to ``laws.inverse_gamma_bounds``. If the measured
        contact time is undefined (NaN: no contact detected) 1/gamma is unchanged.
    """
    c = contact_timing_error(t_start_pred_s, t_start_s, laws)
    if not math.isfinite(c):
        return inverse_gamma
    lo, hi = laws.inverse_gamma_bounds
    return float(np.clip(inverse_gamma + laws.rho * c, lo, hi))


def contact_timing_error(t_start_pred_s: float, t_start_s: float, laws: LearningLaws
                         ) -> float:
    """C of the contact-time error of eq. (2) (0 in the dead band, +-1 saturated; NaN if
    the contact was not detected)."""
    if not (math.isfinite(t_start_s) and math.isfinite(t_start_pred_s)):
        return math.nan
    return saturated((t_start_pred_s + laws.contact_margin_s - t_start_s) / laws.sigma_s,
                     laws.dead_band)


def update_p1(p1_bar: float, s1: float, laws: LearningLaws, timing: float = 0.0,
              sensitivity_per_bar: float | None = None) -> float:
    """Eq. (3): the next transition pressure p1 from the measured slip s1 at K1*, bar.

    Parameters
    ----------
    p1_bar : float
        Current p1, bar.
    s1 : float
        Measured slip at K1*.
    laws : LearningLaws
    timing : float
        C of the same engagement's contact-time error (:func:`contact_timing_error`). The
        slip at K1* measures p1 only if the piston touched when planned: a piston that hits
        the plates early under fill pressure drags the slip down whatever p1 is. The step
        of eq. (3) is therefore scaled by ``1 - |timing|`` (with ``laws.gate_p1_by_timing``):
        full when the timing is within its dead band, none when its error saturates. NaN
        (no contact detected) gives no step.
    sensitivity_per_bar : float, optional
        How much s1 falls per bar of p1, predicted by the current slip model (see
        :func:`ilc.controller.LearningController.p1_sensitivity`). With it the step is scaled
        by ``laws.p1_reference_sensitivity / sensitivity_per_bar`` (clipped to a factor
        0.25-4): a heavy load, whose slip hardly moves per bar, gets a larger step, a light
        one a smaller step, so one gain tau suits every load.

    Returns p1 unchanged if ``s1`` is NaN; the result is clipped to ``laws.p1_bounds_bar``.
    """
    if not math.isfinite(s1):
        return p1_bar
    trust = 1.0
    if laws.gate_p1_by_timing:
        trust = 0.0 if not math.isfinite(timing) else 1.0 - min(abs(timing), 1.0)
    scale = 1.0
    if sensitivity_per_bar is not None and math.isfinite(sensitivity_per_bar) \
            and sensitivity_per_bar > 0:
        scale = float(np.clip(laws.p1_reference_sensitivity / sensitivity_per_bar, 0.25, 4.0))
    c = saturated((laws.s1_target - s1) / laws.varsigma, laws.dead_band)
    lo, hi = laws.p1_bounds_bar
    return float(np.clip(p1_bar + laws.tau_bar * c * trust * scale, lo, hi))


# --------------------------------------------------------------------------------------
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
    moving = np.flatnonzero(np.isfinite(w_out) & (w_out > 0))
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
    k_hi = min(k_drop + int(0.05 / dt), s.size)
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
