"""The paper's current command: the valve's measured hysteresis compensated open loop.

Without an inner pressure loop (the paper's configuration) the low level planned the valve
current on pressure models linear in it. A proportional valve with hysteresis, a dead zone
and stick-slip creep is not linear in its current: fitted on the simulated valve such a
model explains 20-45 % of the pressure and the campaigns do not converge
(docs/design-notes.md, "The paper's current command"). The valve test that starts every
campaign measures the valve's hysteresis (:mod:`identification.hysteresis`: the main loops,
the Factor tables of its inner curves, the landing of steps). With it the pressure model
becomes a hysteresis operator followed by the linear third-order dynamics, and the
operator is inverted ahead of the valve: the low level plans a pressure (bar, so the
shipped pressure-command settings apply) and the current sent is what an open-loop
compensator (:class:`~ilc.pressure.HysteresisFeedforward` by default, the feed-forward of
the pressure-hysteresis paper) makes of the plan, sample by sample at the command rate,
before the engagement. No pressure feedback and no 1 kHz loop: the bench receives a
current profile, as the paper's TCU did.

:class:`CurrentCommandBench` -- any current-commanded :class:`~plant.interface.Bench` seen
as one that takes the plan in bar (``kind="pressure"``).

Units: pressure in bar, current in A, time in s.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover - typing only
    from plant.interface import Bench, Engagement, PressureLoop


class CurrentCommandBench:
    """A current-commanded bench seen as one that takes a pressure plan (bar).

    ``engage(plan_bar, ts, kind="pressure")`` resets ``compensator``, steps it once per
    plan sample (``step(target_bar, target_bar, ts)``: an open-loop compensator reads no
    measurement, and the target stands in for it) and engages the wrapped bench with
    ``kind="current"`` and those currents at the same command sample time. The
    engagement returned is the wrapped bench's (its ``command`` the current sent,
    ``kind="current"``). Every other attribute (``sample_time``, ``config``,
    ``get_state`` / ``set_state``, ...) is the wrapped bench's.

    Parameters
    ----------
    bench : Bench
        A bench that takes ``kind="current"``.
    compensator : PressureLoop
        An open-loop current for a pressure target, e.g.
        :class:`ilc.pressure.HysteresisFeedforward` built from this valve's test. Stepped
        at the command rate: one whose output depends on the sample time or on the
        measured pressure is not open loop and does not belong here.
    pressure_max_bar : float
        Highest plan accepted, bar (the shipped LP plans up to 16 bar).

    Notes
    -----
    Stepping an open-loop compensator once per command sample gives the currents that it
    gives at the sensor rate under the zero-order hold of the same plan (repeating a
    target changes none of its memory): the same engagement as a bench whose 1 kHz inner
    loop is that compensator (``tests/test_current_command.py``).
    """

    command_kind = "pressure"
    """What this bench takes (the plan, bar); the wrapped bench receives a current."""

    def __init__(self, bench: Bench, compensator: PressureLoop, *,
                 pressure_max_bar: float = 20.0) -> None:
        if not (pressure_max_bar > 0 and math.isfinite(pressure_max_bar)):
            raise ValueError(f"pressure_max_bar must be a positive number, got "
                             f"{pressure_max_bar!r}")
        self.bench = bench
        self.compensator = compensator
        self.command_range = {"pressure": (0.0, float(pressure_max_bar))}
        """The plans this bench takes, bar (:func:`plant.interface.declared_command_range`)."""

    def currents_a(self, plan_bar: np.ndarray, command_sample_time: float) -> np.ndarray:
        """The currents the compensator makes of a plan, A (one per plan sample).

        Raises
        ------
        ValueError
            For NaN or inf plan samples, or a plan outside ``0..pressure_max_bar``.
        """
        p = np.asarray(plan_bar, dtype=float).ravel()
        if not np.all(np.isfinite(p)):
            raise ValueError("the pressure plan holds NaN or inf samples")
        lo, hi = self.command_range["pressure"]
        if p.size and (p.min() < lo or p.max() > hi + 1e-12):
            raise ValueError(f"the pressure plan leaves {lo:g}..{hi:g} bar")
        comp = self.compensator
        comp.reset()
        ts = float(command_sample_time)
        return np.array([comp.step(x, x, ts) for x in p.tolist()], dtype=float)

    def engage(self, command: np.ndarray, command_sample_time: float, *,
               kind: str = "pressure") -> Engagement:
        """Engage the wrapped bench with the currents of the pressure plan ``command`` (bar).

        Raises
        ------
        ValueError
            For ``kind`` other than ``"pressure"``, or a plan :meth:`currents_a` refuses.
        """
        if kind != "pressure":
            raise ValueError(f"this bench takes a pressure plan (kind='pressure'), got "
                             f"kind={kind!r}")
        current = self.currents_a(command, command_sample_time)
        return self.bench.engage(current, command_sample_time, kind="current")

    def __getattr__(self, name: str) -> Any:
        if name in ("bench", "compensator"):  # not set yet (copy, unpickling)
            raise AttributeError(name)
        return getattr(self.bench, name)
