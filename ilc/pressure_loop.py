"""The inner pressure loop: hysteresis feed-forward, PID, their compound, and a fuzzy PID.

On a transmission these run on the TCU at 1 kHz, below the bench interface; every class
here implements :class:`plant.interface.PressureLoop` (``reset()``, ``step(target_bar,
measured_bar, dt_s) -> current_a``).

* :class:`HysteresisFeedforward` -- the feed-forward of the pressure-hysteresis paper
  (``../shared/papers/clutch-pressure-hysteresis-compensation.txt``, section 3.4, Fig. 9):
  initialisation, extremum and trend detection of the target (:class:`ExtremumMemory`),
  memory and erasing of the extrema, and the current from the EOL table and the Factor
  tables with eq. (9), ``h = s f + t (1 - f)``: with ``c1 = s^-1(p)`` and ``c2 = t^-1(p)``
  the current is ``c = f c1 + (1 - f) c2``. One extension (``step_threshold_bar``, off
  with ``None``): the paper's tables describe quasi-static sweeps, but after a fast change
  of the current the spool of the simulated valve overshoots and comes to rest on the
  *other* friction edge (a fast rise ends on the descending main loop); a jump of the
  target is therefore memorised as an overshoot and a return, and ``f`` is the measured
  landing of such steps (experiment 3 of :mod:`identification.hysteresis`).
* :class:`StaticInverseLoop` -- no compensation: one nominal static map (the mean of the
  two main-loop inverses), open loop.
* :class:`PIDLoop` -- PID alone; :class:`CompoundLoop` -- feed-forward current + PID
  current (Fig. 10). :class:`PID` has conditional-integration anti-windup (plus a leak
  beyond an error band and bounds), a filtered derivative on the measurement and an
  output clamped to the current range. The compound's PID is gain-scheduled for the
  valve's stick-slip (hold / move / fill region, :class:`CompoundConfig`).
* :class:`FuzzyPIDLoop` -- the fuzzy PID of the free-fall-hook paper
  (``../shared/papers/free-fall-hook-fuzzy-pid-braking.txt``, section 3.2): e and ec on
  [-6, 6], seven sets with hybrid membership functions, the 49 rules of
  :data:`FUZZY_RULES`, Mamdani inference, weighted-average defuzzification; the control
  surface is precomputed as a lookup table (:func:`fuzzy_surface`). Dead-zone compensation
  as in that paper: the current starts at the dead-zone edge as soon as pressure is asked.

Safety (all loops): the returned current is always finite and within
``0..current_max_a``; a non-finite measurement (a sensor fault), target or time step makes
the loop hold its last current and log a warning, with integrators frozen.

Units: pressure in bar, current in A, time in s. Gains carry their unit in the name.
"""

from __future__ import annotations

import bisect
import dataclasses
import logging
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover - typing only
    from identification.hysteresis import FactorTable, ValveCharacterisation

log = logging.getLogger("ilc.pressure_loop")

CURRENT_MAX_A = 1.2
"""Current range of the valve, 0..1.2 A."""

RELEASE_BAR = 0.05
"""Targets at or below this pressure mean "clutch open": the loops command 0 A, bar."""


# --------------------------------------------------------------------------------------
# fast scalar tables
# --------------------------------------------------------------------------------------
class _Uniform1D:
    """Linear interpolation on a uniform grid, clamped at the ends (pure-Python scalars)."""

    __slots__ = ("x0", "inv_dx", "n", "y")

    def __init__(self, x0: float, dx: float, y: np.ndarray) -> None:
        self.x0 = float(x0)
        self.inv_dx = 1.0 / float(dx)
        self.y = [float(v) for v in y]
        self.n = len(self.y)

    def __call__(self, x: float) -> float:
        u = (x - self.x0) * self.inv_dx
        if u <= 0.0:
            return self.y[0]
        i = int(u)
        if i >= self.n - 1:
            return self.y[-1]
        a = u - i
        return self.y[i] + a * (self.y[i + 1] - self.y[i])


class _FactorLookup:
    """``f(distance, extremum)`` of a :class:`~identification.hysteresis.FactorTable`."""

    def __init__(self, table: FactorTable) -> None:
        d = np.asarray(table.distance_bar, dtype=float)
        self.extrema = [float(x) for x in table.extremum_bar]
        self.rows = [_Uniform1D(d[0], d[1] - d[0], r) for r in np.asarray(table.f)]

    def __call__(self, distance_bar: float, extremum_bar: float) -> float:
        ex = self.extrema
        j = bisect.bisect_left(ex, extremum_bar)
        if j <= 0:
            return self.rows[0](distance_bar)
        if j >= len(ex):
            return self.rows[-1](distance_bar)
        a = (extremum_bar - ex[j - 1]) / (ex[j] - ex[j - 1])
        return (1.0 - a) * self.rows[j - 1](distance_bar) + a * self.rows[j](distance_bar)


class EOLTable:
    """Inverse main loops of the EOL table on a uniform pressure grid.

    Parameters
    ----------
    characterisation : ValveCharacterisation
        The measured main loops (``ascending`` = s, ``descending`` = t).
    step_bar : float
        Resolution of the pressure grid, bar.
    """

    def __init__(self, characterisation: ValveCharacterisation, step_bar: float = 0.005
                 ) -> None:
        top = max(characterisation.pressure_max_bar, 1.0) + 1.0
        p = np.arange(0.0, top + step_bar, step_bar)
        self.ascending = _Uniform1D(0.0, step_bar, characterisation.ascending.current(p))
        self.descending = _Uniform1D(0.0, step_bar, characterisation.descending.current(p))
        self.pressure_max_bar = float(characterisation.pressure_max_bar)
        self.dead_zone_current_a = float(characterisation.dead_zone_current_a)


# --------------------------------------------------------------------------------------
# extremum memory
# --------------------------------------------------------------------------------------
class ExtremumMemory:
    """Trend detection of the target and memory of its extrema, with erasing.

    The paper's steps 1-3 (Fig. 9). Initialisation: the target is taken as rising from a
    minimum ``initial_bar`` (``p_x = p_y = 0``). Trend: a reversal is detected when the
    target moves more than ``deadband_bar`` against the trend from the running extremum of
    the current monotone run; the running extremum is then memorised as a maximum (a
    rising run ends) or a minimum. Erasing: the memory is a stack of alternating extrema;
    when a rising target passes the last memorised maximum (or a falling one passes the
    last minimum) the inner loop they spanned is closed and both are erased, so the curve
    continues from the older extremum (wiping-out). The stack is bounded (``size``).

    Attributes
    ----------
    trend : int
        +1 rising, -1 falling.
    stack : list of float
        Memorised extrema, oldest first; the last is the one the present curve started
        from (a minimum while rising, a maximum while falling).
    """

    def __init__(self, deadband_bar: float = 0.005, initial_bar: float = 0.0,
                 size: int = 32) -> None:
        if not deadband_bar >= 0.0:
            raise ValueError(f"deadband_bar must be >= 0, got {deadband_bar!r}")
        if size < 2:
            raise ValueError(f"size must be >= 2, got {size!r}")
        self.deadband_bar = float(deadband_bar)
        self.initial_bar = float(initial_bar)
        self.size = int(size)
        self.reset()

    def reset(self) -> None:
        """Initialisation: rising from the minimum ``initial_bar``."""
        self.trend = 1
        self.stack = [self.initial_bar]
        self.running = self.initial_bar

    @property
    def extremum_bar(self) -> float:
        """The extremum the present curve started from, bar."""
        return self.stack[-1]

    @property
    def maximum_bar(self) -> float:
        """The last memorised maximum ``p_x`` (0 before any), bar."""
        k = len(self.stack) - (2 if self.trend > 0 else 1)
        return self.stack[k] if k >= 0 else 0.0

    @property
    def minimum_bar(self) -> float:
        """The last memorised minimum ``p_y``, bar."""
        return self.stack[-1] if self.trend > 0 else (
            self.stack[-2] if len(self.stack) > 1 else self.initial_bar)

    def update(self, target_bar: float) -> int:
        """Take one target sample; returns the trend (+1 rising, -1 falling)."""
        p = target_bar
        st = self.stack
        if self.trend > 0:
            if p > self.running:
                self.running = p
            elif p < self.running - self.deadband_bar:
                st.append(self.running)  # a maximum
                self.trend = -1
                self.running = p
        else:
            if p < self.running:
                self.running = p
            elif p > self.running + self.deadband_bar:
                st.append(self.running)  # a minimum
                self.trend = 1
                self.running = p
        # erase: passing the extremum before the last one closes the inner loop they span
        if self.trend > 0:
            while len(st) >= 3 and p >= st[-2]:
                del st[-2:]
        else:
            while len(st) >= 3 and p <= st[-2]:
                del st[-2:]
        if len(st) > self.size:
            del st[1:3]  # forget the oldest inner pair, keep the outermost extremum
        return self.trend


# --------------------------------------------------------------------------------------
# base class with the safety wrapper
# --------------------------------------------------------------------------------------
class _SafeLoop:
    """Input checks, hold on faults and output clamping around ``_compute``."""

    name = "loop"

    def __init__(self, current_max_a: float = CURRENT_MAX_A) -> None:
        if not (current_max_a > 0 and math.isfinite(current_max_a)):
            raise ValueError(f"current_max_a must be a positive number, got {current_max_a!r}")
        self.current_max_a = float(current_max_a)
        self.faults = 0
        self._last = 0.0

    def reset(self) -> None:
        """Forget all state (integrators, filters, extremum memory, the held current)."""
        if self.faults:
            log.warning("%s: %d step(s) held on non-finite inputs in the last run",
                        self.name, self.faults)
        self.faults = 0
        self._last = 0.0
        self._reset()

    def _reset(self) -> None:  # pragma: no cover - overridden
        pass

    def _hold(self, why: str) -> float:
        self.faults += 1
        if self.faults == 1 or self.faults % 1000 == 0:
            log.warning("%s: %s; holding %.4f A (%d held step(s) so far)", self.name, why,
                        self._last, self.faults)
        return self._last

    def step(self, target_bar: float, measured_bar: float, dt_s: float) -> float:
        """One control step: target and measured pressure in bar, dt in s; current in A."""
        try:
            target = float(target_bar)
            meas = float(measured_bar)
            dt = float(dt_s)
        except (TypeError, ValueError):
            return self._hold("non-numeric input")
        if not math.isfinite(target):
            return self._hold(f"target {target!r} bar")
        if not (math.isfinite(dt) and dt > 0.0):
            return self._hold(f"time step {dt!r} s")
        if not math.isfinite(meas):
            return self._hold(f"measured pressure {meas!r} bar")
        u = self._compute(target, meas, dt)
        if not math.isfinite(u):
            return self._hold(f"computed current {u!r} A")
        u = 0.0 if u < 0.0 else (self.current_max_a if u > self.current_max_a else u)
        self._last = u
        return u

    def _compute(self, target: float, measured: float, dt: float) -> float:  # pragma: no cover
        raise NotImplementedError


# --------------------------------------------------------------------------------------
# feed-forward and the static inverse
# --------------------------------------------------------------------------------------
class HysteresisFeedforward(_SafeLoop):
    """The hysteresis-compensating feed-forward (paper section 3.4, Fig. 9).

    Parameters
    ----------
    characterisation : ValveCharacterisation
        EOL table (main-loop fits) and Factor tables of the valve.
    deadband_bar : float
        Trend-detection dead band of :class:`ExtremumMemory`, bar.
    step_threshold_bar : float or None
        Step landing (an extension of the paper, ``None`` switches it off): a jump of the
        target by more than this within one step is memorised as an overshoot of the
        same size followed by a return, bar. The Factor tables come from quasi-static
        triangles; after a fast change the spool overshoots and comes to rest on the
        *other* friction edge (a fast rise ends on the descending main loop), which the
        memory then knows. Until the target moves on, ``f`` is then the measured landing
        of such a step (``characterisation.landing``, experiment 3) where there is one.
    release_bar : float
        Targets at or below this pressure give 0 A (clutch open), bar.
    current_max_a : float
        Upper end of the current range, A.

    Notes
    -----
    The measured pressure is not used (open loop) except for the fault hold. Rising from
    a minimum ``p_y`` the coefficient is ``f = F2(p - p_y; p_y)`` (experiment 2), falling from
    a maximum ``p_x`` it is ``f = F1(p_x - p; p_x)`` (experiment 1).
    """

    name = "ff"

    def __init__(self, characterisation: ValveCharacterisation, *,
                 deadband_bar: float = 0.005, step_threshold_bar: float | None = 0.1,
                 release_bar: float = RELEASE_BAR, current_max_a: float = CURRENT_MAX_A
                 ) -> None:
        super().__init__(current_max_a)

        if step_threshold_bar is not None and not step_threshold_bar > 0:
            raise ValueError(f"step_threshold_bar must be > 0 or None, got "
                             f"{step_threshold_bar!r}")
        self.eol = EOLTable(characterisation)
        self.f_maxima = _FactorLookup(characterisation.factor_maxima)
        self.f_minima = _FactorLookup(characterisation.factor_minima)
        self.landing = characterisation.landing
        self.memory = ExtremumMemory(deadband_bar)
        self.step_threshold_bar = step_threshold_bar
        self.release_bar = float(release_bar)
        self._reset()

    def _reset(self) -> None:
        self.memory.reset()
        self.f = 1.0
        self.stepped = False
        self.switched = False
        self._prev = self.memory.initial_bar
        self._landed = math.nan
        self._landed_f = 1.0

    def coefficient(self, target_bar: float) -> float:
        """Update the extremum memory with the target and return the coefficient ``f``."""
        mem = self.memory
        thr = self.step_threshold_bar
        prev = self._prev
        self._prev = target_bar
        old_trend = mem.trend
        self.stepped = thr is not None and abs(target_bar - prev) > thr
        if self.stepped:
            mem.update(target_bar + (target_bar - prev))  # the overshoot ...
        trend = mem.update(target_bar)                    # ... and the return
        self.switched = self.stepped or trend != old_trend
        if self.stepped and self.landing is not None:
            self._landed = target_bar
            self._landed_f = self.landing(target_bar - prev)
        if self._landed == self._landed:
            if abs(target_bar - self._landed) <= mem.deadband_bar:
                return self._landed_f  # resting where the step landed
            self._landed = math.nan
        ext = mem.stack[-1]
        if trend > 0:
            return self.f_minima(target_bar - ext, ext)
        return self.f_maxima(ext - target_bar, ext)

    def feedforward(self, target_bar: float) -> float:
        """The feed-forward current for a target, A (updates the memory)."""
        f = self.coefficient(target_bar)
        self.f = f
        if target_bar <= self.release_bar:
            return 0.0
        c1 = self.eol.ascending(target_bar)
        c2 = self.eol.descending(target_bar)
        return f * c1 + (1.0 - f) * c2

    def _compute(self, target: float, measured: float, dt: float) -> float:
        return self.feedforward(target)


class StaticInverseLoop(_SafeLoop):
    """No compensation: the mean of the two main-loop inverses, open loop."""

    name = "none"

    def __init__(self, characterisation: ValveCharacterisation, *,
                 release_bar: float = RELEASE_BAR, current_max_a: float = CURRENT_MAX_A
                 ) -> None:
        super().__init__(current_max_a)
        self.eol = EOLTable(characterisation)
        self.release_bar = float(release_bar)

    def _compute(self, target: float, measured: float, dt: float) -> float:
        if target <= self.release_bar:
            return 0.0
        return 0.5 * (self.eol.ascending(target) + self.eol.descending(target))


# --------------------------------------------------------------------------------------
# PID
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PIDGains:
    """Gains and limits of :class:`PID`.

    Attributes
    ----------
    kp_a_per_bar : float
        Proportional gain, A/bar.
    ki_a_per_bar_s : float
        Integral gain, A/(bar s).
    kd_a_s_per_bar : float
        Derivative gain (on the measurement), A s/bar.
    error_filter_s : float
        Time constant of the first-order filter of the error fed to P and I (the sensor
        noise, 0.02 bar on the bench), s.
    error_dead_zone_bar : float
        P and I see the filtered error shrunk by this dead zone, bar: errors within the
        valve's stick-slip resolution are left alone (after it comes to rest the spool sits
        at its static friction limit, and any nudge of the current makes it slip and jump).
    derivative_filter_s : float
        Time constant of the first-order filter of the derivative, s.
    integral_min_a, integral_max_a : float
        Bounds of the integral term, A.
    integration_band_bar : float
        While ``|e|`` is beyond this the integral does not integrate but leaks away with
        ``leak_s`` (a filling clutch, a step: large errors are left to the feed-forward
        and the proportional term, so the integral cannot wind up), bar; ``inf``: always
        integrate.
    leak_s : float
        Time constant of that leak, s.
    """

    kp_a_per_bar: float = 0.04
    ki_a_per_bar_s: float = 1.0
    kd_a_s_per_bar: float = 0.0
    error_filter_s: float = 0.01
    error_dead_zone_bar: float = 0.0
    derivative_filter_s: float = 0.005
    integral_min_a: float = -0.1
    integral_max_a: float = 0.1
    integration_band_bar: float = 0.6
    leak_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("kp_a_per_bar", "ki_a_per_bar_s", "kd_a_s_per_bar", "error_filter_s",
                     "error_dead_zone_bar", "derivative_filter_s", "integration_band_bar"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and v >= 0 and not math.isnan(v)):
                raise ValueError(f"{name} must be a number >= 0, got {v!r}")
        if not (isinstance(self.leak_s, int | float) and self.leak_s > 0):
            raise ValueError(f"leak_s must be a number > 0, got {self.leak_s!r}")
        if not self.integral_min_a <= self.integral_max_a:
            raise ValueError("integral_min_a must not exceed integral_max_a")


def _dead_zone(e: float, dz: float) -> float:
    """``e`` shrunk by the dead zone ``dz`` (0 inside it)."""
    if dz <= 0.0:
        return e
    return e - dz if e > dz else (e + dz if e < -dz else 0.0)


class PID:
    """Discrete PID with anti-windup, filtered derivative and clamped output.

    ``u = offset + kp e_f + I - kd dy_f/dt``, with ``e_f`` the filtered error
    ``reference - measured``. Anti-windup: the integral ``I += ki e_f dt`` is frozen
    (conditional integration) while the unclamped output is beyond the current range in
    the direction the error pushes; beyond the integration band it leaks towards zero
    instead; and it is bounded to ``[integral_min_a, integral_max_a]``. The derivative acts
    on the measurement (no kick on target steps) through a first-order filter. The output
    is clamped to ``[0, current_max_a]``.

    Parameters
    ----------
    gains : PIDGains
    current_max_a : float
        Upper end of the current range, A.
    """

    def __init__(self, gains: PIDGains, current_max_a: float = CURRENT_MAX_A) -> None:
        self.gains = gains
        self.current_max_a = float(current_max_a)
        self.reset()

    def reset(self) -> None:
        """Zero the integral and the filters."""
        self.integral = 0.0
        self.error = 0.0
        self._d = 0.0
        self._prev = math.nan

    def update(self, reference: float, measured: float, dt: float, offset: float = 0.0, *,
               kp: float | None = None, ki: float | None = None, kd: float | None = None,
               dead_zone: float | None = None, p_dead_zone: float | None = None,
               integrate: bool = True) -> float:
        """One step; ``kp, ki, kd, dead_zone`` override the gains (gain scheduling).

        ``p_dead_zone`` gives the proportional term a dead zone of its own (default: the
        common one); ``integrate=False`` holds the integral for this step.
        """
        g = self.gains
        kp = g.kp_a_per_bar if kp is None else kp
        ki = g.ki_a_per_bar_s if ki is None else ki
        kd = g.kd_a_s_per_bar if kd is None else kd
        a = g.error_filter_s / (g.error_filter_s + dt)
        self.error = a * self.error + (1.0 - a) * (reference - measured)
        dz = g.error_dead_zone_bar if dead_zone is None else dead_zone
        e = _dead_zone(self.error, dz)
        ep = e if p_dead_zone is None else _dead_zone(self.error, p_dead_zone)
        if self._prev != self._prev:  # first sample: no derivative
            self._prev = measured
        b = g.derivative_filter_s / (g.derivative_filter_s + dt)
        self._d = b * self._d + (1.0 - b) * (measured - self._prev) / dt
        self._prev = measured
        rest = offset + kp * ep - kd * self._d
        u = rest + self.integral
        if abs(e) >= g.integration_band_bar:
            self.integral *= math.exp(-dt / g.leak_s)
        elif integrate and not ((e > 0.0 and u >= self.current_max_a)
                                or (e < 0.0 and u <= 0.0)):
            i = self.integral + ki * e * dt
            self.integral = min(max(i, g.integral_min_a), g.integral_max_a)
        u = rest + self.integral
        return min(max(u, 0.0), self.current_max_a)


@dataclass(frozen=True)
class CompoundConfig:
    """Feedback settings of :class:`CompoundLoop` (tuned on the simulated valve).

    Three regimes, each a PID with its own gains (the anti-windup of :class:`PID`):

    * *hold* -- the target has been still for ``hold_delay_s``: the spool is at rest and
      the feedback corrects where the feed-forward left it;
    * *move* -- the target moves: the spool slides in stick-slip and a strong feedback
      would hunt, so a weak proportional term for larger deviations and a slow integral;
    * *fill* -- the target is below ``characterisation.kiss_pressure_bar +
      fill_margin_bar``: the clutch piston strokes, the line pressure droops with the
      fill flow (which the quasi-static tables do not know), and the feedback must act:
      the fill gains while the target moves; while it holds still, the hold integral and
      the fill proportional gain on errors beyond ``fill_hold_dead_zone_bar``.

    Attributes
    ----------
    hold_kp_a_per_bar, hold_ki_a_per_bar_s : float
        Hold gains, A/bar and A/(bar s). With the spool stuck the line pressure follows a
        move of it only slowly (it relaxes through the valve's bleed, about 0.1 s), so a
        faster integral hunts on a long hold (a limit cycle of about +-0.1 bar at 2
        A/(bar s)).
    move_kp_a_per_bar, move_ki_a_per_bar_s : float
        Move gains.
    fill_kp_a_per_bar, fill_ki_a_per_bar_s : float
        Fill gains.
    fill_margin_bar : float
        Extent of the fill region above the kiss pressure, bar.
    fill_hold_dead_zone_bar : float
        Dead zone of the fill proportional term while the target is still, bar.
    dead_zone_fraction : float
        Error dead zone as a fraction of the measured hysteresis width (0.02 bar on the
        nominal valve). At hold it applies to P and I: after it comes to rest the spool
        sits at its static friction limit, and any nudge of the current makes it slip and
        jump, so errors within the valve's stick-slip resolution (which grows with its
        friction, i.e. with the hysteresis) are left alone. While moving it applies to
        the proportional term only; the slow integral sees the whole error.
    pid : PIDGains
        Filters, integral bounds, integration band and leak shared by the regimes (its
        gains and dead zone are replaced by the ones above).
    hold_rate_bar_s : float
        Rate of the (filtered) target below which it counts as still, bar/s.
    hold_delay_s : float
        The target must have been still this long before the hold gains apply, s.
    rate_filter_s : float
        Time constant of the target-rate filter, s.
    reference_time_constant_s : float
        The feedback compares the measurement with the target through this first-order
        lag (the valve's own step response), so the transient the feed-forward is
        already making is not fought or integrated, s.
    step_guard_s : float
        After a target step the integral waits this long (the landing transient), s.
    """

    hold_kp_a_per_bar: float = 0.01
    hold_ki_a_per_bar_s: float = 0.8
    move_kp_a_per_bar: float = 0.05
    move_ki_a_per_bar_s: float = 0.05
    fill_kp_a_per_bar: float = 0.2
    fill_ki_a_per_bar_s: float = 1.0
    fill_margin_bar: float = 0.2
    fill_hold_dead_zone_bar: float = 0.1
    dead_zone_fraction: float = 0.055
    pid: PIDGains = PIDGains()
    hold_rate_bar_s: float = 0.2
    hold_delay_s: float = 0.05
    rate_filter_s: float = 0.02
    reference_time_constant_s: float = 0.008
    step_guard_s: float = 0.03

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name != "pid" and not (isinstance(v, int | float) and v >= 0
                                        and math.isfinite(v)):
                raise ValueError(f"CompoundConfig.{f.name} must be a finite number >= 0, "
                                 f"got {v!r}")


PID_ONLY_GAINS = PIDGains(kp_a_per_bar=0.06, ki_a_per_bar_s=5.0, error_filter_s=0.002,
                          integral_min_a=0.0,
                          integral_max_a=CURRENT_MAX_A, integration_band_bar=math.inf)
"""PID alone: without a feed-forward the integral must carry the whole current."""


class PIDLoop(_SafeLoop):
    """PID alone (no hysteresis compensation), closed on the measured pressure."""

    name = "pid"

    def __init__(self, gains: PIDGains = PID_ONLY_GAINS, *, release_bar: float = RELEASE_BAR,
                 current_max_a: float = CURRENT_MAX_A) -> None:
        super().__init__(current_max_a)
        self.pid = PID(gains, current_max_a)
        self.release_bar = float(release_bar)

    def _reset(self) -> None:
        self.pid.reset()

    def _compute(self, target: float, measured: float, dt: float) -> float:
        if target <= self.release_bar:
            self.pid.reset()
            return 0.0
        return self.pid.update(target, measured, dt)


class CompoundLoop(_SafeLoop):
    """Compound control (Fig. 10): hysteresis feed-forward current plus PID current.

    The PID acts on the residual ``r - p_measured`` where ``r`` is the target through the
    reference lag of :class:`CompoundConfig`. Its integral is a trim of the branch the
    feed-forward is on and of the region (fill or not), so it restarts when the
    feed-forward switches branch (a reversal or a step of the target) or the target
    crosses the fill limit, and waits ``step_guard_s`` after a step. Gains are scheduled
    (hold / move / fill, see :class:`CompoundConfig`).

    Parameters
    ----------
    characterisation : ValveCharacterisation
    config : CompoundConfig
    deadband_bar, step_threshold_bar :
        Of :class:`HysteresisFeedforward`.
    release_bar, current_max_a : float
        As for the other loops.
    """

    name = "compound"

    def __init__(self, characterisation: ValveCharacterisation,
                 config: CompoundConfig = CompoundConfig(), *, deadband_bar: float = 0.005,
                 step_threshold_bar: float | None = 0.1, release_bar: float = RELEASE_BAR,
                 current_max_a: float = CURRENT_MAX_A) -> None:
        super().__init__(current_max_a)
        self.config = config
        self.ff = HysteresisFeedforward(characterisation, deadband_bar=deadband_bar,
                                        step_threshold_bar=step_threshold_bar,
                                        release_bar=release_bar, current_max_a=current_max_a)
        self.pid = PID(config.pid, current_max_a)
        self.release_bar = float(release_bar)
        kiss = float(characterisation.kiss_pressure_bar)
        self.fill_limit_bar = kiss + config.fill_margin_bar if math.isfinite(kiss) else -1.0
        width = float(characterisation.hysteresis_width_bar)
        self.dead_zone_bar = config.dead_zone_fraction * (width if math.isfinite(width) else 0.0)
        self._reset()

    def _reset(self) -> None:
        self.ff.reset()
        self.pid.reset()
        self._ref = math.nan
        self._rate = 0.0
        self._prev_target = math.nan
        self._since_step = math.inf
        self._still_s = 0.0
        self._in_fill = False

    def _compute(self, target: float, measured: float, dt: float) -> float:
        cfg = self.config
        ff = self.ff.feedforward(target)
        if self._ref != self._ref:
            self._ref = measured
            self._prev_target = target
        a = cfg.reference_time_constant_s / (cfg.reference_time_constant_s + dt)
        self._ref = a * self._ref + (1.0 - a) * target
        if self.ff.stepped:
            self._since_step = 0.0
        else:
            b = cfg.rate_filter_s / (cfg.rate_filter_s + dt)
            self._rate = b * self._rate + (1.0 - b) * (target - self._prev_target) / dt
        self._prev_target = target
        if target <= self.release_bar:
            self.pid.reset()
            return 0.0
        in_fill = target < self.fill_limit_bar
        if self.ff.switched or in_fill != self._in_fill:
            self.pid.integral = 0.0  # a trim of one branch and region only
        self._in_fill = in_fill
        self._since_step += dt
        self._still_s = self._still_s + dt if abs(self._rate) < cfg.hold_rate_bar_s else 0.0
        integrate = self._since_step > cfg.step_guard_s
        dz = self.dead_zone_bar
        if self._still_s >= cfg.hold_delay_s:
            if in_fill:  # still, but the piston may be stroking: big errors get the fill P
                return self.pid.update(self._ref, measured, dt, offset=ff,
                                       kp=cfg.fill_kp_a_per_bar, ki=cfg.hold_ki_a_per_bar_s,
                                       dead_zone=dz, p_dead_zone=cfg.fill_hold_dead_zone_bar,
                                       integrate=integrate)
            return self.pid.update(self._ref, measured, dt, offset=ff,
                                   kp=cfg.hold_kp_a_per_bar, ki=cfg.hold_ki_a_per_bar_s,
                                   dead_zone=dz, integrate=integrate)
        if in_fill:
            kp, ki = cfg.fill_kp_a_per_bar, cfg.fill_ki_a_per_bar_s
        else:
            kp, ki = cfg.move_kp_a_per_bar, cfg.move_ki_a_per_bar_s
        return self.pid.update(self._ref, measured, dt, offset=ff, kp=kp, ki=ki,
                               dead_zone=0.0, p_dead_zone=dz, integrate=integrate)


# --------------------------------------------------------------------------------------
# fuzzy PID
# --------------------------------------------------------------------------------------
FUZZY_SETS = ("NB", "NM", "NS", "Z", "PS", "PM", "PB")
"""The seven linguistic values, in order on [-6, 6]."""

_T = {name: k for k, name in enumerate(FUZZY_SETS)}


def _table(text: str) -> tuple[tuple[int, ...], ...]:
    rows = [line.split() for line in text.strip().splitlines()]
    return tuple(tuple(_T[v] for v in r) for r in rows)


# Rows: e = NB .. PB; columns: ec = NB .. PB. From the tuning logic of section 3.2.3:
# |e| large: raise kp whatever ec does, ki to zero, small kd; e and ec of one sign (|e|
# growing): large |e| -> larger kp, smaller ki and kd; small |e| -> medium kp, more ki, less
# kd; opposite signs (|e| shrinking): small |e| -> smaller kp, larger ki, smaller kd; large
# |e| -> moderate kp, small ki, moderate kd. The gains depend on |e| and on the sign of
# e*ec only, so every table is point-symmetric: T[i][j] == T[6-i][6-j].
FUZZY_RULES: dict[str, tuple[tuple[int, ...], ...]] = {
    "dkp": _table("""
        PB PB PB PB PM PM PS
        PB PM PM PM PS PS Z
        PM PS PS Z  NS NM NM
        PS Z  Z  Z  Z  Z  PS
        NM NM NS Z  PS PS PM
        Z  PS PS PM PM PM PB
        PS PM PM PB PB PB PB"""),
    "dki": _table("""
        NB NB NB NB NB NB NB
        NM NM NM NS NS NS NS
        PS PS PS PS PM PM PS
        NS Z  Z  Z  Z  Z  NS
        PS PM PM PS PS PS PS
        NS NS NS NS NM NM NM
        NB NB NB NB NB NB NB"""),
    "dkd": _table("""
        NS NS NS NS Z  PS PS
        NS NS NS Z  Z  PS PS
        NS NS NS Z  NS NS Z
        PS Z  Z  Z  Z  Z  PS
        Z  NS NS Z  NS NS NS
        PS PS Z  Z  NS NS NS
        PS PS Z  NS NS NS NS"""),
}
"""The 49 rules for each of dkp, dki, dkd: index into :data:`FUZZY_SETS`."""


def _zmf(x: np.ndarray, a: float, b: float) -> np.ndarray:
    """Z-shaped (spline) membership: 1 below a, 0 above b."""
    m = (a + b) / 2.0
    y = np.where(x <= a, 1.0, 0.0)
    y = np.where((x > a) & (x <= m), 1.0 - 2.0 * ((x - a) / (b - a)) ** 2, y)
    return np.where((x > m) & (x < b), 2.0 * ((x - b) / (b - a)) ** 2, y)


def _trimf(x: np.ndarray, a: float, b: float, c: float) -> np.ndarray:
    return np.maximum(np.minimum((x - a) / (b - a), (c - x) / (c - b)), 0.0)


def membership(x: np.ndarray) -> np.ndarray:
    """Hybrid membership of ``x`` (on [-6, 6], clipped) in the seven sets, shape (..., 7).

    Triangles of half-width 2 for NM..PM (the small-error region); a Z-shaped function
    for NB (1 at -6, 0 at -4) and its mirror, an S-shaped function, for PB.
    """
    x = np.clip(np.asarray(x, dtype=float), -6.0, 6.0)
    cols = [_zmf(x, -6.0, -4.0)]
    cols += [_trimf(x, c - 2.0, c, c + 2.0) for c in (-4.0, -2.0, 0.0, 2.0, 4.0)]
    cols.append(_zmf(-x, -6.0, -4.0))
    return np.stack(cols, axis=-1)


@lru_cache(maxsize=4)
def fuzzy_surface(n: int = 121, n_out: int = 241) -> dict[str, np.ndarray]:
    """The control surfaces dkp, dki, dkd (on [-6, 6]) over an ``n`` x ``n`` grid of e, ec.

    Mamdani inference: rule strength ``min(mu_e, mu_ec)``, implication ``min``,
    aggregation ``max`` over the 49 rules (eqs. 26-28), then weighted-average
    defuzzification over the output universe sampled at ``n_out`` points. Returns
    ``{"grid": (n,), "dkp": (n, n), "dki": (n, n), "dkd": (n, n)}``, indexed [e, ec].
    """
    grid = np.linspace(-6.0, 6.0, n)
    y = np.linspace(-6.0, 6.0, n_out)
    mu = membership(grid)                      # (n, 7)
    mu_out = membership(y).T                   # (7, n_out)
    w = np.minimum(mu[:, None, :, None], mu[None, :, None, :])  # (n, n, 7e, 7ec)
    out = {"grid": grid}
    for name, rules in FUZZY_RULES.items():
        agg = np.zeros((n, n, n_out))
        for i in range(7):
            for j in range(7):
                np.maximum(agg, np.minimum(w[:, :, i, j, None], mu_out[rules[i][j]]), out=agg)
        den = agg.sum(axis=-1)
        out[name] = np.where(den > 0, (agg * y).sum(axis=-1) / np.where(den > 0, den, 1.0), 0.0)
        out[name].flags.writeable = False
    grid.flags.writeable = False
    return out


class _Surface2D:
    """Bilinear lookup of a precomputed surface on a uniform square grid (scalars)."""

    __slots__ = ("x0", "inv_dx", "n", "z")

    def __init__(self, grid: np.ndarray, z: np.ndarray) -> None:
        self.x0 = float(grid[0])
        self.inv_dx = 1.0 / float(grid[1] - grid[0])
        self.n = int(grid.size)
        self.z = [[float(v) for v in row] for row in z]

    def __call__(self, x: float, y: float) -> float:
        n1 = self.n - 1
        u = min(max((x - self.x0) * self.inv_dx, 0.0), n1 - 1e-9)
        v = min(max((y - self.x0) * self.inv_dx, 0.0), n1 - 1e-9)
        i, j = int(u), int(v)
        a, b = u - i, v - j
        z0, z1 = self.z[i], self.z[i + 1]
        return ((1 - a) * ((1 - b) * z0[j] + b * z0[j + 1])
                + a * ((1 - b) * z1[j] + b * z1[j + 1]))


@dataclass(frozen=True)
class FuzzyPIDConfig:
    """Scaling of the fuzzy PID to our units.

    Attributes
    ----------
    base : PIDGains
        ``k_p0, k_i0, k_d0`` and the limits (eq. 29). The paper found its base gains by test
        on its bench (0.05, 0.03, 0.001 in its units); ours are found the same way, on the
        simulated valve.
    error_full_scale_bar : float
        ``|e|`` mapped to 6 on the quantised domain, bar.
    error_rate_full_scale_bar_s : float
        ``|ec|`` mapped to 6, bar/s.
    error_rate_filter_s : float
        Time constant of the first-order filter of ``ec`` (the sensor noise), s.
    dkp_full_scale_a_per_bar, dki_full_scale_a_per_bar_s, dkd_full_scale_a_s_per_bar : float
        Gain changes at output 6 of the surface.
    dead_zone_current_a : float
        Dead-zone compensation: current added as soon as pressure is asked, A.
    """

    base: PIDGains = PID_ONLY_GAINS
    error_full_scale_bar: float = 3.0
    error_rate_full_scale_bar_s: float = 50.0
    error_rate_filter_s: float = 0.01
    dkp_full_scale_a_per_bar: float = 0.03
    dki_full_scale_a_per_bar_s: float = 6.0
    dkd_full_scale_a_s_per_bar: float = 0.0
    dead_zone_current_a: float = 0.133


class FuzzyPIDLoop(_SafeLoop):
    """Fuzzy PID with dead-zone compensation (free-fall-hook paper, section 3.2).

    ``e = target - measured`` and its filtered rate ``ec`` are quantised onto [-6, 6];
    the precomputed surfaces give ``dkp, dki, dkd`` on [-6, 6], scaled to gain changes;
    ``k = k0 + dk`` (eq. 29, ``ki`` and ``kd`` kept >= 0) and
    ``u = i_dz + kp e + I + D`` (eq. 30), ``I += ki e dt`` with the anti-windup of
    :class:`PID`, where ``i_dz`` is the dead-zone current (the paper starts the current
    above the dead zone so the idle stroke is crossed at once).
    """

    name = "fuzzy-pid"

    def __init__(self, config: FuzzyPIDConfig = FuzzyPIDConfig(), *,
                 release_bar: float = RELEASE_BAR, current_max_a: float = CURRENT_MAX_A
                 ) -> None:
        super().__init__(current_max_a)
        self.config = config
        s = fuzzy_surface()
        self.dkp = _Surface2D(s["grid"], s["dkp"])
        self.dki = _Surface2D(s["grid"], s["dki"])
        self.dkd = _Surface2D(s["grid"], s["dkd"])
        self.pid = PID(config.base, current_max_a)
        self.release_bar = float(release_bar)
        self._reset()

    def _reset(self) -> None:
        self.pid.reset()
        self._e_prev = math.nan
        self._ec = 0.0
        self.gains = (self.config.base.kp_a_per_bar, self.config.base.ki_a_per_bar_s,
                      self.config.base.kd_a_s_per_bar)

    def _compute(self, target: float, measured: float, dt: float) -> float:
        cfg = self.config
        if target <= self.release_bar:
            self.pid.reset()
            self._e_prev = math.nan
            self._ec = 0.0
            return 0.0
        e = target - measured
        if self._e_prev != self._e_prev:
            self._e_prev = e
        a = cfg.error_rate_filter_s / (cfg.error_rate_filter_s + dt)
        self._ec = a * self._ec + (1.0 - a) * (e - self._e_prev) / dt
        self._e_prev = e
        eq = 6.0 * e / cfg.error_full_scale_bar
        ecq = 6.0 * self._ec / cfg.error_rate_full_scale_bar_s
        b = cfg.base
        kp = max(b.kp_a_per_bar + self.dkp(eq, ecq) / 6.0 * cfg.dkp_full_scale_a_per_bar, 0.0)
        ki = max(b.ki_a_per_bar_s + self.dki(eq, ecq) / 6.0 * cfg.dki_full_scale_a_per_bar_s,
                 0.0)
        kd = max(b.kd_a_s_per_bar + self.dkd(eq, ecq) / 6.0 * cfg.dkd_full_scale_a_s_per_bar,
                 0.0)
        self.gains = (kp, ki, kd)
        return self.pid.update(target, measured, dt, offset=cfg.dead_zone_current_a,
                               kp=kp, ki=ki, kd=kd)
