"""High-level learning laws (core paper section V) and what they need from the sensors.

* :func:`saturated` is the dimensionless learning function C of the paper's Fig. 3: a dead
  band for small errors (no needless corrections once close), linear in between, and
  saturation at +-1 (bounded corrections).
* :func:`update_inverse_gamma` is eq. (2):
  ``1/gamma <- 1/gamma + rho C((t*_start - t_start)/sigma)``.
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
    inverse_gamma_bounds : tuple of float
        Safety bounds on 1/gamma, command units.
    p1_bounds_bar : tuple of float
        Safety bounds on p1, bar.
    """

    rho: float = -0.4
    sigma_s: float = 0.05
    tau_bar: float = -0.5
    varsigma: float = 0.04
    dead_band: float = 0.2
    s1_target: float = 0.9
    inverse_gamma_bounds: tuple[float, float] = (0.05, 20.0)
    p1_bounds_bar: tuple[float, float] = (0.5, 19.0)

    def __post_init__(self) -> None:
        for name in ("rho", "sigma_s", "tau_bar", "varsigma", "dead_band", "s1_target"):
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
    if not (math.isfinite(t_start_s) and math.isfinite(t_start_pred_s)):
        return inverse_gamma
    c = saturated((t_start_pred_s - t_start_s) / laws.sigma_s, laws.dead_band)
    lo, hi = laws.inverse_gamma_bounds
    return float(np.clip(inverse_gamma + laws.rho * c, lo, hi))


def update_p1(p1_bar: float, s1: float, laws: LearningLaws) -> float:
    """Eq. (3): the next transition pressure p1 from the measured slip s1 at K1*, bar.

    Returns p1 unchanged if ``s1`` is NaN; the result is clipped to ``laws.p1_bounds_bar``.
    """
    if not math.isfinite(s1):
        return p1_bar
    c = saturated((laws.s1_target - s1) / laws.varsigma, laws.dead_band)
    lo, hi = laws.p1_bounds_bar
    return float(np.clip(p1_bar + laws.tau_bar * c, lo, hi))


# --------------------------------------------------------------------------------------
def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x.copy()
    k = np.ones(n) / n
    pad = np.concatenate([np.full(n // 2, x[0]), x, np.full(n - 1 - n // 2, x[-1])])
    return np.convolve(pad, k, mode="valid")


def detect_contact(t_s: np.ndarray, speed_in_rad_s: np.ndarray, speed_out_rad_s: np.ndarray,
                   *, threshold: float = 0.02, window_s: float = 0.12,
                   smooth_s: float = 0.005) -> float:
    """Contact time from the measured shaft speeds: when the slip starts to fall.

    Before contact only the oil-film drag acts, so the slip falls slowly and almost
    linearly; after contact the friction torque builds up and the slip bends down. The
    detector (1) finds the first time the smoothed slip is ``threshold`` below its
    initial value, then (2) locates the knee before it by least squares: for each
    candidate knee ``t0`` in the preceding ``window_s`` it fits
    ``s = a + b t + c max(t - t0, 0)^2`` (linear drag phase, torque ramping after contact)
    and keeps the ``t0`` with the smallest residual. Quantisation and noise of the encoders
    average out in the fit.

    Parameters
    ----------
    t_s : ndarray
        Sample times, s.
    speed_in_rad_s, speed_out_rad_s : ndarray
        Measured input and output shaft speeds, rad/s.
    threshold : float
        Slip drop that certainly means contact (dimensionless).
    window_s : float
        How far before the threshold crossing the knee is searched, s.
    smooth_s : float
        Moving-average length applied to the slip before the threshold test, s.

    Returns
    -------
    float
        Contact time in s, or NaN if the slip never drops by ``threshold``.
    """
    t = np.asarray(t_s, dtype=float)
    s = normalized_slip(speed_in_rad_s, speed_out_rad_s)
    if t.size != s.size or t.size < 10:
        raise ValueError("t_s and the speeds must have the same length (at least 10 samples)")
    if not np.all(np.isfinite(s)):
        good = np.isfinite(s)
        if good.sum() < 10:
            return math.nan
        s = np.interp(t, t[good], s[good])
    dt = float(t[1] - t[0])
    ss = _moving_average(s, max(int(round(smooth_s / dt)), 1))
    s0 = float(np.median(ss[: max(int(0.02 / dt), 1)]))
    below = np.flatnonzero(ss < s0 - threshold)
    if below.size == 0:
        return math.nan
    k_thr = int(below[0])
    k_lo = max(k_thr - int(round(window_s / dt)), 0)
    k_hi = min(k_thr + int(round(0.03 / dt)), s.size)
    tt = t[k_lo:k_hi]
    yy = s[k_lo:k_hi]
    best, best_t0 = math.inf, float(t[k_thr])  # fallback: the threshold crossing
    base = np.column_stack([np.ones_like(tt), tt - tt[0]])
    for t0 in tt[:-5]:
        knee = np.maximum(tt - t0, 0.0) ** 2
        a = np.column_stack([base, knee])
        coef, *_ = np.linalg.lstsq(a, yy, rcond=None)
        r = yy - a @ coef
        sse = float(r @ r)
        if sse < best and coef[2] < 0:
            best, best_t0 = sse, float(t0)
    return best_t0


def slip_at(t_s: np.ndarray, slip: np.ndarray, time_s: float, half_window_s: float = 0.005
            ) -> float:
    """Mean measured slip in ``time_s +- half_window_s`` (s1 at K1*); NaN outside the record."""
    t = np.asarray(t_s, dtype=float)
    s = np.asarray(slip, dtype=float)
    sel = (t >= time_s - half_window_s) & (t <= time_s + half_window_s) & np.isfinite(s)
    return float(np.mean(s[sel])) if sel.any() else math.nan
