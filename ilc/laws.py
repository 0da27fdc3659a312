"""The high-level learning laws of the core paper (section V): eqs. (2) and (3).

* :func:`saturated` is the dimensionless learning function C of the paper's Fig. 3: a dead
  band (no needless corrections once close), linear in between, saturated at +-1 (bounded
  corrections).
* :func:`update_inverse_gamma` is eq. (2): ``1/gamma <- 1/gamma + rho C((t*_start - t_start)
  / sigma)``.
* :func:`update_p1` is eq. (3): ``p1 <- p1 + tau C((s1* - s1) / varsigma)``, optionally with
  the step scaled (:class:`P1StepScaling`, an extension).

Sign convention: the laws are written as in the paper, with signed gains. A piston that
touches earlier than predicted (``t*_start > t_start``) travels faster than the model says,
so 1/gamma (a measure of the travel) must shrink: ``rho < 0``. A slip at K1* below its target
(``s1 < s1*``, too much torque) needs a lower p1: ``tau < 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ilc.lowlevel.spec import _number as _finite


def saturated(x: float | np.ndarray, dead_band: float = 0.1) -> float | np.ndarray:
    """Dimensionless saturated learning function C (core paper Fig. 3).

    ``C(x) = 0`` for ``|x| <= dead_band``, ``sign(x) (|x| - dead_band) / (1 - dead_band)``
    for ``dead_band < |x| < 1`` and ``sign(x)`` for ``|x| >= 1``: odd, continuous, bounded.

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
    """Gains of eqs. (2) and (3).

    Attributes
    ----------
    rho : float
        Change of 1/gamma per unit of C, in the units of 1/gamma (bar for a
        pressure-driven piston model, else command units). Negative (module docstring).
    sigma_s : float
        Contact-time error that saturates C, s.
    tau_bar : float
        Change of p1 per unit of C, bar. Negative.
    varsigma : float
        Slip error that saturates C (dimensionless).
    dead_band : float
        Dead band of C, as a fraction of the saturating error.
    s1_target : float
        Desired slip at K1*, s1* (0.9 in the paper).
    inverse_gamma_bounds : tuple of float
        Safety bounds on 1/gamma, its units.
    p1_bounds_bar : tuple of float
        Safety bounds on p1, bar.
    """

    rho: float = -0.06
    sigma_s: float = 0.06
    tau_bar: float = -0.5
    varsigma: float = 0.04
    dead_band: float = 0.15
    s1_target: float = 0.9
    inverse_gamma_bounds: tuple[float, float] = (0.05, 20.0)
    p1_bounds_bar: tuple[float, float] = (0.5, 19.0)

    def __post_init__(self) -> None:
        for name in ("rho", "sigma_s", "tau_bar", "varsigma", "dead_band", "s1_target"):
            if not _finite(getattr(self, name)):
                raise ValueError(f"LearningLaws.{name} must be a finite number, "
                                 f"got {getattr(self, name)!r}")
        if not self.rho < 0:
            raise ValueError(f"LearningLaws.rho must be < 0 (a piston that touches early "
                             f"needs a smaller 1/gamma), got {self.rho!r}")
        if not self.tau_bar < 0:
            raise ValueError(f"LearningLaws.tau_bar must be < 0 (a slip below its target "
                             f"needs a lower p1), got {self.tau_bar!r}")
        if self.sigma_s <= 0 or self.varsigma <= 0:
            raise ValueError("LearningLaws.sigma_s and varsigma must be > 0, got "
                             f"{self.sigma_s!r} and {self.varsigma!r}")
        if not 0.0 <= self.dead_band < 1.0:
            raise ValueError(f"LearningLaws.dead_band must be in [0, 1), got {self.dead_band!r}")
        if not 0.0 < self.s1_target < 1.0:
            raise ValueError(f"LearningLaws.s1_target must be in (0, 1), got {self.s1_target!r}")
        for name in ("inverse_gamma_bounds", "p1_bounds_bar"):
            v = getattr(self, name)
            try:
                lo, hi = (float(x) for x in v)
            except (TypeError, ValueError):
                raise ValueError(f"LearningLaws.{name} must be (low, high), got {v!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
                raise ValueError(f"LearningLaws.{name} must be (low, high) with "
                                 f"0 < low < high, got {v!r}")
            object.__setattr__(self, name, (lo, hi))


@dataclass(frozen=True)
class P1StepScaling:
    """Extension of eq. (3): the p1 step scaled by the timing's trust and the load.

    Attributes
    ----------
    gate_by_timing : bool
        Scale the step by ``1 - |C_t|`` of the same engagement's contact-time error: the
        slip at K1* measures p1 only if the piston touched when planned (one that hits the
        plates early under fill pressure drags the slip down whatever p1 is).
    reference_sensitivity_per_bar : float
        Fall of s1 per bar of p1 for which ``tau_bar`` is tuned, 1/bar. With the slip
        model's own sensitivity the step is scaled by their ratio (clipped to 0.25-4), so one
        tau suits light and heavy loads. 0 switches this part off.
    secant : bool
        Bound the step by the secant of the last two engagements (:func:`secant_step_bar`):
        never further than the p1 at which the measured s1(p1) line reaches s1*. A
        saturated law whose step is larger than the plant needs otherwise alternates
        between two p1 for good (measured: 2-cycles of +-0.5 bar on rigid plants whose s1
        falls 0.14 per bar, three times the reference).
    """

    gate_by_timing: bool = True
    reference_sensitivity_per_bar: float = 0.04
    secant: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.secant, bool):
            raise ValueError(f"P1StepScaling.secant must be true or false, got {self.secant!r}")
        if not (_finite(self.reference_sensitivity_per_bar)
                and self.reference_sensitivity_per_bar >= 0):
            raise ValueError("P1StepScaling.reference_sensitivity_per_bar must be a number "
                             f">= 0, got {self.reference_sensitivity_per_bar!r}")


@dataclass(frozen=True)
class SignChangeDecay:
    """Extension of eq. (2): the step shrinks each time the contact-time error changes sign.

    Kesten's rule for a learning law fed by a noisy measurement: after ``n`` sign changes of
    the error (engagement to engagement) the step of eq. (2) is ``1 / (1 + n)`` of the
    paper's, so a contact that the detector reads late, then early, then late (a soft
    contact read through encoder noise jitters by +-20 ms on some plants, more than the
    law's 9 ms dead band) makes 1/gamma settle between the readings instead of stepping
    back and forth for good. An error that saturates C (a real change: a new oil
    temperature, another plant) resets ``n``, so the law re-learns at full speed.
    """


def contact_timing_error(t_start_pred_s: float, t_start_s: float, laws: LearningLaws,
                         dead_band: float | None = None) -> float:
    """C of the contact-time error of eq. (2) (NaN if the contact was not detected).

    ``dead_band`` overrides ``laws.dead_band`` (the settled bands widen it).
    """
    if not (math.isfinite(t_start_s) and math.isfinite(t_start_pred_s)):
        return math.nan
    db = laws.dead_band if dead_band is None else dead_band
    return saturated((t_start_pred_s - t_start_s) / laws.sigma_s, db)


def update_inverse_gamma(inverse_gamma: float, t_start_pred_s: float, t_start_s: float,
                         laws: LearningLaws, dead_band: float | None = None,
                         step_scale: float = 1.0) -> float:
    """Eq. (2): the next 1/gamma from the predicted and the measured contact time.

    Parameters
    ----------
    inverse_gamma : float
        Current 1/gamma (its units).
    t_start_pred_s, t_start_s : float
        Predicted contact time ``(K1* - N) Ts`` and measured contact time, s.
    laws : LearningLaws
    dead_band : float, optional
        Overrides ``laws.dead_band``.
    step_scale : float
        Factor on the step, in (0, 1] (:class:`SignChangeDecay`; 1: the paper's law).

    Returns
    -------
    float
        The new 1/gamma within ``laws.inverse_gamma_bounds``; unchanged without a detected
        contact (NaN).
    """
    c = contact_timing_error(t_start_pred_s, t_start_s, laws, dead_band)
    if not math.isfinite(c):
        return inverse_gamma
    lo, hi = laws.inverse_gamma_bounds
    return float(np.clip(inverse_gamma + laws.rho * c * step_scale, lo, hi))


def p1_trust(timing: float, scaling: P1StepScaling | None) -> float:
    """Weight (0..1) of the p1 step given the contact timing's C: ``1 - min(|C|, 1)`` when
    ``scaling.gate_by_timing`` (0 without a detected contact), else 1. Where it is 0 the p1
    law has no input."""
    if scaling is None or not scaling.gate_by_timing:
        return 1.0
    return 0.0 if not math.isfinite(timing) else 1.0 - min(abs(timing), 1.0)


def update_p1(p1_bar: float, s1: float, laws: LearningLaws, *, timing: float = 0.0,
              sensitivity_per_bar: float | None = None, scaling: P1StepScaling | None = None,
              dead_band: float | None = None) -> float:
    """Eq. (3): the next transition pressure p1 from the slip s1 measured at K1*, bar.

    Parameters
    ----------
    p1_bar : float
        Current p1, bar.
    s1 : float
        Measured slip at K1*.
    laws : LearningLaws
    timing : float
        C of the same engagement's contact-time error (used by ``scaling``; NaN: no
        detected contact, no step when gated).
    sensitivity_per_bar : float, optional
        Fall of s1 per bar of p1 predicted by the slip model, 1/bar (used by ``scaling``).
    scaling : P1StepScaling, optional
        The extension; None: the paper's law.
    dead_band : float, optional
        Overrides ``laws.dead_band``.

    Returns
    -------
    float
        The new p1 within ``laws.p1_bounds_bar``; unchanged if ``s1`` is NaN.
    """
    if not math.isfinite(s1):
        return p1_bar
    trust, scale = p1_trust(timing, scaling), 1.0
    if scaling is not None:
        ref = scaling.reference_sensitivity_per_bar
        if ref > 0 and sensitivity_per_bar is not None and math.isfinite(sensitivity_per_bar) \
                and sensitivity_per_bar > 0:
            scale = float(np.clip(ref / sensitivity_per_bar, 0.25, 4.0))
    db = laws.dead_band if dead_band is None else dead_band
    c = saturated((laws.s1_target - s1) / laws.varsigma, db)
    lo, hi = laws.p1_bounds_bar
    return float(np.clip(p1_bar + laws.tau_bar * c * trust * scale, lo, hi))


SECANT_MIN_DP_BAR = 0.1
"""Smallest p1 difference between two engagements from which their secant is taken, bar:
below it the slip's noise (a few 1e-3) would dominate the measured slope."""

SECANT_MAX_INVERSE_GAMMA_CHANGE = 0.05
"""Largest relative change of 1/gamma between the two engagements of a secant: where the
piston model moved more, the contact moved too and s1 did not change by p1 alone."""


def secant_step_bar(step_bar: float, p1_bar: float, s1: float,
                    previous: tuple[float, float, float] | None, inverse_gamma: float,
                    s1_target: float) -> float:
    """The p1 step of eq. (3) bounded by the secant through the last two engagements, bar.

    With ``(p1_prev, s1_prev)`` of the previous engagement and ``(p1_bar, s1)`` of this one,
    the measured fall of s1 per bar is ``m = (s1_prev - s1) / (p1_bar - p1_prev)``. Where
    ``m > 0`` (s1 falls as p1 rises, as it must) the step is limited in size to the secant
    step ``|s1 - s1_target| / m``, never changed in sign: the law still decides the
    direction, the measured plant how far it may go. A plain function of the numbers, no
    state; no bound without a usable previous engagement.

    Parameters
    ----------
    step_bar : float
        The step of eq. (3), bar.
    p1_bar, s1 : float
        p1 used in this engagement (bar) and the slip measured at K1*.
    previous : tuple of float or None
        ``(p1_bar, s1, inverse_gamma)`` of the previous engagement with a measured s1.
    inverse_gamma : float
        1/gamma used in this engagement (its units).
    s1_target : float
        s1*.
    """
    if previous is None or not (math.isfinite(step_bar) and math.isfinite(s1)):
        return step_bar
    p_prev, s_prev, inv_prev = previous
    dp = p1_bar - p_prev
    if not (math.isfinite(dp) and math.isfinite(s_prev) and abs(dp) >= SECANT_MIN_DP_BAR):
        return step_bar
    if not (inv_prev > 0 and abs(inverse_gamma / inv_prev - 1.0)
            <= SECANT_MAX_INVERSE_GAMMA_CHANGE):
        return step_bar
    fall_per_bar = (s_prev - s1) / dp
    if not fall_per_bar > 0:
        return step_bar
    reach = abs(s1 - s1_target) / fall_per_bar
    return float(math.copysign(min(abs(step_bar), reach), step_bar))
