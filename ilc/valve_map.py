"""The paper's current command through the valve's measured static characteristic.

Without an inner pressure loop (the paper's configuration) the low level plans the valve
current and the pressure model is linear in it. A proportional valve with hysteresis, a
dead zone and stick-slip creep is not linear in its current: fitted on the simulated
valve such a model explains 20-45 % of the pressure and the campaigns do not converge
(docs/design-notes.md, "The paper's current command"). The valve test that starts every
campaign measures the static characteristic (the two main loops of
:mod:`identification.hysteresis`). Taken as the input nonlinearity of a Hammerstein
pressure model -- a static map followed by the linear third-order dynamics -- it is
inverted ahead of the valve: the low level plans its output, a pressure-equivalent in bar
(so the shipped pressure-command settings apply), and the current sent is the map's
inverse of the plan, sample by sample at the command rate, open loop. No pressure
feedback and no 1 kHz loop: the bench still receives a current profile computed before
the engagement, as the paper's TCU did.

* :class:`StaticValveMap` -- pressure-equivalent (bar) -> valve current (A): the mean of
  the two main-loop inverses, the numbers of :class:`ilc.pressure.StaticInverseLoop`;
* :class:`CurrentCommandBench` -- any current-commanded :class:`~plant.interface.Bench`
  seen as one that takes the plan in bar (``kind="pressure"``).

Units: pressure in bar, current in A, time in s.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ilc.pressure.base import CURRENT_MAX_A, RELEASE_BAR
from ilc.pressure.tables import EOLTable

if TYPE_CHECKING:  # pragma: no cover - typing only
    from identification.hysteresis import ValveCharacterisation
    from plant.interface import Bench, Engagement


class StaticValveMap:
    """The valve's static characteristic, inverted: valve current for a pressure.

    The mean of the inverse ascending and descending main loops of the valve test
    (:class:`~ilc.pressure.tables.EOLTable`), on a uniform pressure grid with linear
    interpolation, clamped at the grid's ends; targets at or below ``release_bar`` give
    0 A (clutch open); the current is clipped to ``0..current_max_a``. The same floating
    point operations as :class:`ilc.pressure.StaticInverseLoop`, vectorised: a command
    sent through the map equals, sample for sample, the current that loop makes of the
    same target.

    Parameters
    ----------
    characterisation : ValveCharacterisation
        The valve test's main-loop fits (measured data only).
    release_bar : float
        At or below this pressure the current is 0 A, bar.
    current_max_a : float
        Upper end of the valve-current range, A.
    """

    def __init__(self, characterisation: ValveCharacterisation, *,
                 release_bar: float = RELEASE_BAR, current_max_a: float = CURRENT_MAX_A
                 ) -> None:
        if not (current_max_a > 0 and math.isfinite(current_max_a)):
            raise ValueError(f"current_max_a must be a positive number, got {current_max_a!r}")
        eol = EOLTable(characterisation)
        self._tables = [(t.x0, t.inv_dx, np.asarray(t.y, dtype=float))
                        for t in (eol.ascending, eol.descending)]
        self.release_bar = float(release_bar)
        self.current_max_a = float(current_max_a)
        self.pressure_max_bar = float(characterisation.pressure_max_bar)
        """Highest pressure of the valve test's main loops, bar (the map is clamped beyond)."""

    def current_a(self, pressure_bar: np.ndarray) -> np.ndarray:
        """Valve current (A) for each pressure (bar); ``ValueError`` for NaN or inf."""
        p = np.asarray(pressure_bar, dtype=float)
        if not np.all(np.isfinite(p)):
            raise ValueError("the pressure plan holds NaN or inf samples")
        asc, desc = (self._lookup(t, p) for t in self._tables)
        i = 0.5 * (asc + desc)
        i = np.where(p <= self.release_bar, 0.0, i)
        return np.clip(i, 0.0, self.current_max_a)

    def table(self, step_bar: float = 0.1) -> dict[str, Any]:
        """The map sampled every ``step_bar`` up to its highest pressure, JSON-safe: for
        result files, so that the Hammerstein model can be used elsewhere."""
        p = np.round(np.arange(0.0, self.pressure_max_bar + step_bar, step_bar), 9)
        return {"pressure_bar": p.tolist(), "current_a": self.current_a(p).tolist(),
                "release_bar": self.release_bar,
                "note": "valve current (A) of a planned pressure (bar): linear "
                        "interpolation, 0 A at or below release_bar, the last current "
                        "beyond the table (the mean of the valve test's two main loops)"}

    @staticmethod
    def _lookup(table: tuple[float, float, np.ndarray], x: np.ndarray) -> np.ndarray:
        # _Uniform1D.__call__ of ilc.pressure.tables, element by element
        x0, inv_dx, y = table
        u = (x - x0) * inv_dx
        i = np.clip(np.floor(u), 0, y.size - 2).astype(int)
        a = u - i
        out = y[i] + a * (y[i + 1] - y[i])
        out = np.where(u <= 0.0, y[0], out)
        return np.where(np.floor(u) >= y.size - 1, y[-1], out)


class CurrentCommandBench:
    """A current-commanded bench seen as one that takes a pressure plan (bar).

    ``engage(plan_bar, ts, kind="pressure")`` engages the wrapped bench with
    ``kind="current"`` and the current ``valve_map.current_a(plan_bar)`` at the same
    command sample time: open loop, no pressure feedback. The engagement returned is the
    wrapped bench's (its ``command`` the current sent, ``kind="current"``). Every other
    attribute (``sample_time``, ``config``, ``get_state`` / ``set_state``, ...) is the
    wrapped bench's.

    Parameters
    ----------
    bench : Bench
        A bench that takes ``kind="current"``.
    valve_map : StaticValveMap
        Its valve's measured characteristic.
    """

    command_kind = "pressure"
    """What this bench takes (the plan, bar); the wrapped bench receives a current."""

    def __init__(self, bench: Bench, valve_map: StaticValveMap) -> None:
        self.bench = bench
        self.valve_map = valve_map
        self.command_range = (0.0, max(valve_map.pressure_max_bar, 16.0))
        """Plans up to the valve test's highest pressure (at least the shipped 16 bar
        bound; above the test's range the map holds its last current), bar."""

    def engage(self, command: np.ndarray, command_sample_time: float, *,
               kind: str = "pressure") -> Engagement:
        """Engage the wrapped bench with the current of the pressure plan ``command`` (bar).

        Raises
        ------
        ValueError
            For ``kind`` other than ``"pressure"`` or a NaN / inf plan sample.
        """
        if kind != "pressure":
            raise ValueError(f"this bench takes a pressure plan (kind='pressure'), got "
                             f"kind={kind!r}")
        current = self.valve_map.current_a(command)
        return self.bench.engage(current, command_sample_time, kind="current")

    def __getattr__(self, name: str) -> Any:
        if name in ("bench", "valve_map"):  # not set yet (copy, unpickling)
            raise AttributeError(name)
        return getattr(self.bench, name)
