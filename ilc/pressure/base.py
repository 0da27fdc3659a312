"""The safety contract of every inner pressure loop: checked inputs, held faults, clamped current.

Every loop of :mod:`ilc.pressure` derives from :class:`_SafeLoop` and so implements
:class:`plant.interface.PressureLoop` (``reset()``, ``step(target_bar, measured_bar, dt_s)
-> current_a``). The returned current is always finite and within ``0..current_max_a``; a
non-finite or non-numeric measurement (a sensor fault), target or time step makes the loop
hold its last current and log a warning on the ``ilc.pressure`` logger, with its state
untouched. Why: the loop runs below the bench interface (on a TCU at 1 kHz), where one bad
sample must not become a current spike.

A loop whose arithmetic is compiled may also offer the optional ``compiled_step(dt_s)`` hook
of :class:`plant.interface.PressureLoop` (a :class:`CompiledStep`): the simulated bench then
runs a whole engagement, sensor, loop and plant, in one compiled call with these same
checks, hold and clamp (:class:`~ilc.pressure.compound.CompoundLoop` does).

Units: pressure in bar, current in A, time in s.
"""

from __future__ import annotations

import logging
import math
from typing import Any, NamedTuple

import numpy as np

log = logging.getLogger("ilc.pressure")

CURRENT_MAX_A = 1.2
"""Current range of the valve, 0..1.2 A."""

RELEASE_BAR = 0.05
"""Targets at or below this pressure mean "clutch open": the loops command 0 A, bar."""


class CompiledStep(NamedTuple):
    """A loop's compiled step, what the optional ``compiled_step(dt_s)`` hook of
    :class:`plant.interface.PressureLoop` returns (the contract is documented there).

    Attributes
    ----------
    function : numba dispatcher
        ``function(state, params, target_bar, measured_bar, dt_s, aux) -> current_a`` (A,
        before the loop's clamp), for finite inputs and ``dt_s > 0``; it updates ``state``
        in place and nothing else.
    state : ndarray
        The loop's state, float64, 1-D, C-contiguous; the loop's own, updated in place.
    params : ndarray
        The loop's settings and tables, float64, 1-D, C-contiguous; read only.
    aux : float
        A constant of the step for this ``dt_s`` (the compound loop's leak factor
        ``exp(-dt_s / leak_s)``, dimensionless).
    current_max_a : float
        The loop's current range 0..current_max_a, A.
    held : ndarray
        One float64: the current the loop holds on a fault (its last good output), A; the
        loop's own storage, read and written in place.
    """

    function: Any
    state: np.ndarray
    params: np.ndarray
    aux: float
    current_max_a: float
    held: np.ndarray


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
