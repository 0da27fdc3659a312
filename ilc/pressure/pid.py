"""PID pressure control of the valve current: the PID element and the PID-alone loop.

:class:`PID` has conditional-integration anti-windup (plus a leak beyond an error band and
bounds on the integral), a filtered derivative on the measurement (no kick on target
steps) and an output clamped to the current range; :class:`PIDGains` holds its gains and
limits. :class:`PIDLoop` is the PID alone, closed on the measured pressure, with
:data:`PID_ONLY_GAINS` (its integral carries the whole current). The compound and fuzzy
loops reuse :class:`PID` with scheduled gains.

Units: pressure in bar, current in A, time in s; every gain carries its unit in its name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ilc.pressure import compound_kernel as K
from ilc.pressure.base import CURRENT_MAX_A, RELEASE_BAR, _SafeLoop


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


PID_ONLY_GAINS = PIDGains(kp_a_per_bar=0.06, ki_a_per_bar_s=5.0, error_filter_s=0.002,
                          integral_min_a=0.0,
                          integral_max_a=CURRENT_MAX_A, integration_band_bar=math.inf)
"""PID alone: without a feed-forward the integral must carry the whole current."""


def pid_from_state(pid: PID, s: np.ndarray) -> PID:
    """``pid`` with its state (integral, filters) set from the PID entries of a compiled
    loop's state array ``s`` (:mod:`~ilc.pressure.compound_kernel`): the read-only
    snapshot the compiled loops show as their ``pid``."""
    pid.integral = float(s[K.S_INTEGRAL])
    pid.error = float(s[K.S_ERROR])
    pid._d = float(s[K.S_D])
    pid._prev = float(s[K.S_PID_PREV])
    return pid


class PIDLoop(_SafeLoop):
    """PID alone (no hysteresis compensation), closed on the measured pressure.

    The step runs compiled (:func:`~ilc.pressure.compound_kernel.pid_loop_step`, the
    arithmetic of :meth:`PID.update` in the same order; the leak factor computed here with
    :func:`math.exp`): the loop runs once per 1 kHz sample, and as Python it cost more
    than the bench's own step. :attr:`pid` is a snapshot of its state.
    """

    name = "pid"

    def __init__(self, gains: PIDGains = PID_ONLY_GAINS, *, release_bar: float = RELEASE_BAR,
                 current_max_a: float = CURRENT_MAX_A) -> None:
        super().__init__(current_max_a)
        self._pid = PID(gains, current_max_a)
        self.release_bar = float(release_bar)
        self._tables = K.pid_tables(gains, self.current_max_a)
        self._state = np.zeros(K.S_STACK)
        K.pid_reset_state(self._state)
        self._leak_dt = math.nan
        self._leak = 1.0

    @property
    def gains(self) -> PIDGains:
        """The PID's gains and limits."""
        return self._pid.gains

    @property
    def pid(self) -> PID:
        """The PID, its state (``integral``, ``error``) as of the last step: a snapshot of
        the compiled state, read-only (writes to it are not seen by the loop)."""
        return pid_from_state(self._pid, self._state)

    def _reset(self) -> None:
        K.pid_reset_state(self._state)

    def _compute(self, target: float, measured: float, dt: float) -> float:
        g = self._pid.gains
        if dt != self._leak_dt:  # exp in Python: the compiled step has no transcendentals
            self._leak = math.exp(-dt / g.leak_s)
            self._leak_dt = dt
        return K.pid_loop_step(self._state, self._tables, target, measured, dt, self._leak,
                               self.release_bar, g.kp_a_per_bar, g.ki_a_per_bar_s,
                               g.error_dead_zone_bar)
