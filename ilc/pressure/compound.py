"""Compound pressure control: the hysteresis feed-forward current plus a gain-scheduled PID.

Fig. 10 of the pressure-hysteresis paper (*Pressure control method of an electro-hydraulic
actuated clutch considering hysteresis*): the feed-forward of
:class:`~ilc.pressure.feedforward.HysteresisFeedforward` makes the current, a
:class:`~ilc.pressure.pid.PID` trims what the tables miss. The PID is scheduled for the
valve's stick-slip (hold / move / fill region, :class:`CompoundConfig`), because a gain
strong enough for a filling clutch hunts on a spool at rest.

Units: pressure in bar, current in A, time in s; every gain carries its unit in its name.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ilc.pressure import compound_kernel as K
from ilc.pressure.base import CURRENT_MAX_A, RELEASE_BAR, CompiledStep, _SafeLoop
from ilc.pressure.feedforward import HysteresisFeedforward
from ilc.pressure.pid import PID, PIDGains, pid_from_state

if TYPE_CHECKING:  # pragma: no cover - typing only
    from identification.hysteresis import ValveCharacterisation
    from ilc.pressure.tables import _FactorLookup, _Uniform1D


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


def _uniform(y_obj: _Uniform1D) -> list[float]:
    return [y_obj.x0, y_obj.inv_dx, float(y_obj.n), *y_obj.y]


def _factor(f: _FactorLookup) -> list[float]:
    rows = f.rows
    n_d = rows[0].n
    if any(r.n != n_d or r.x0 != rows[0].x0 or r.inv_dx != rows[0].inv_dx for r in rows):
        raise ValueError("Factor table rows on different distance grids")
    out = [rows[0].x0, rows[0].inv_dx, float(n_d), float(len(f.extrema)), *f.extrema]
    for r in rows:
        out.extend(r.y)
    return out


def build_tables(config: CompoundConfig, ff: HysteresisFeedforward, pid: PID, *,
                 release_bar: float, fill_limit_bar: float, dead_zone_bar: float
                 ) -> np.ndarray:
    """The settings and lookup tables of a compound loop as one flat array.

    Parameters
    ----------
    config : CompoundConfig
        Feedback settings.
    ff : HysteresisFeedforward
        The loop's feed-forward (its EOL table, Factor tables, landing table, dead band
        and step threshold are read).
    pid : PID
        The loop's PID (its gains and current range are read; the leak comes with each
        step).
    release_bar, fill_limit_bar, dead_zone_bar : float
        The loop's release pressure, fill limit and dead zone, bar.

    Returns
    -------
    ndarray
        float64, header of ``compound_kernel.N_HEADER`` entries (the ``T_*`` indices of
        :mod:`~ilc.pressure.compound_kernel`), then the tables.

    Raises
    ------
    TypeError
        For a landing that is not an :class:`identification.hysteresis.LandingTable`.
    """
    from identification.hysteresis import LandingTable

    g = pid.gains
    thr = ff.step_threshold_bar
    land = ff.landing
    if land is not None and not isinstance(land, LandingTable):
        raise TypeError(f"characterisation.landing must be a LandingTable or None, got "
                        f"{type(land).__name__}")
    head = K.pid_tables(g, pid.current_max_a).tolist()  # the T_PID_* entries, zeros else
    head[K.T_REF_TAU] = config.reference_time_constant_s
    head[K.T_RATE_TAU] = config.rate_filter_s
    head[K.T_HOLD_RATE] = config.hold_rate_bar_s
    head[K.T_HOLD_DELAY] = config.hold_delay_s
    head[K.T_STEP_GUARD] = config.step_guard_s
    head[K.T_RELEASE] = release_bar
    head[K.T_FILL_LIMIT] = fill_limit_bar
    head[K.T_DEAD_ZONE] = dead_zone_bar
    head[K.T_HOLD_KP] = config.hold_kp_a_per_bar
    head[K.T_HOLD_KI] = config.hold_ki_a_per_bar_s
    head[K.T_MOVE_KP] = config.move_kp_a_per_bar
    head[K.T_MOVE_KI] = config.move_ki_a_per_bar_s
    head[K.T_FILL_KP] = config.fill_kp_a_per_bar
    head[K.T_FILL_KI] = config.fill_ki_a_per_bar_s
    head[K.T_FILL_HOLD_DZ] = config.fill_hold_dead_zone_bar
    head[K.T_DEADBAND] = ff.memory.deadband_bar
    head[K.T_HAS_THR] = 0.0 if thr is None else 1.0
    head[K.T_THR] = 0.0 if thr is None else thr
    head[K.T_HAS_LANDING] = 0.0 if land is None else 1.0
    head[K.T_MEM_SIZE] = ff.memory.size
    body: list[float] = []
    for key, part in ((K.T_ASC, _uniform(ff.eol.ascending)),
                      (K.T_DESC, _uniform(ff.eol.descending)),
                      (K.T_FMAX, _factor(ff.f_maxima)), (K.T_FMIN, _factor(ff.f_minima))):
        head[key] = K.N_HEADER + len(body)
        body.extend(part)
    head[K.T_LAND] = K.N_HEADER + len(body)
    if land is not None:
        sizes = np.asarray(land.sizes_bar, dtype=np.float64).ravel()
        up = np.asarray(land.f_up, dtype=np.float64).ravel()
        down = np.asarray(land.f_down, dtype=np.float64).ravel()
        if not (sizes.size == up.size == down.size and sizes.size > 0):
            raise ValueError("landing table: sizes, f_up and f_down differ in length")
        body.extend([float(sizes.size), *sizes.tolist(), *up.tolist(), *down.tolist()])
    return np.array(head + body, dtype=np.float64)


class CompoundLoop(_SafeLoop):
    """Compound control (Fig. 10): hysteresis feed-forward current plus PID current.

    The PID acts on the residual ``r - p_measured`` where ``r`` is the target through the
    reference lag of :class:`CompoundConfig`. Its integral is a trim of the branch the
    feed-forward is on and of the region (fill or not), so it restarts when the
    feed-forward switches branch (a reversal or a step of the target) or the target
    crosses the fill limit, and waits ``step_guard_s`` after a step. Gains are scheduled
    (hold / move / fill, see :class:`CompoundConfig`).

    The arithmetic of a step runs compiled (:func:`~ilc.pressure.compound_kernel.compound_step`
    on a flat state array), bit for bit that of the feed-forward and PID classes it is built
    from; :attr:`ff` and :attr:`pid` show their state as of the last step. The loop offers
    it to the bench (:meth:`compiled_step`), which then runs a whole engagement compiled.

    Parameters
    ----------
    characterisation : ValveCharacterisation
    config : CompoundConfig
    deadband_bar, step_threshold_bar :
        Of :class:`HysteresisFeedforward`.
    release_bar, current_max_a : float
        As for the other loops.

    Raises
    ------
    TypeError
        For a ``characterisation.landing`` that is not a
        :class:`~identification.hysteresis.LandingTable` (nor None).
    """

    name = "compound"

    def __init__(self, characterisation: ValveCharacterisation,
                 config: CompoundConfig = CompoundConfig(), *, deadband_bar: float = 0.005,
                 step_threshold_bar: float | None = 0.1, release_bar: float = RELEASE_BAR,
                 current_max_a: float = CURRENT_MAX_A) -> None:
        self._held = np.zeros(1)  # the held current (_last), shared with a compiled run
        super().__init__(current_max_a)
        self.config = config
        self._ff = HysteresisFeedforward(characterisation, deadband_bar=deadband_bar,
                                         step_threshold_bar=step_threshold_bar,
                                         release_bar=release_bar, current_max_a=current_max_a)
        self._pid = PID(config.pid, current_max_a)
        self.release_bar = float(release_bar)
        kiss = float(characterisation.kiss_pressure_bar)
        self.fill_limit_bar = kiss + config.fill_margin_bar if math.isfinite(kiss) else -1.0
        width = float(characterisation.hysteresis_width_bar)
        self.dead_zone_bar = config.dead_zone_fraction * (width if math.isfinite(width) else 0.0)
        self._tables = build_tables(config, self._ff, self._pid, release_bar=self.release_bar,
                                    fill_limit_bar=self.fill_limit_bar,
                                    dead_zone_bar=self.dead_zone_bar)
        self._state = K.initial_state(self._ff.memory.size, self._ff.memory.initial_bar)
        self._leak_s = config.pid.leak_s
        self._leak_dt = math.nan
        self._leak = 1.0
        self._reset()

    def _reset(self) -> None:
        K.reset_state(self._state, self._ff.memory.initial_bar)

    @property
    def ff(self) -> HysteresisFeedforward:
        """The feed-forward, its state (``f``, ``stepped``, ``switched``, ``memory``) as of
        the last step: a snapshot of the compiled state, read-only (writes to it are not
        seen by the loop)."""
        s = self._state
        ff = self._ff
        mem = ff.memory
        mem.trend = int(s[K.S_TREND])
        mem.running = float(s[K.S_RUNNING])
        mem.stack = s[K.S_STACK:K.S_STACK + int(s[K.S_NSTACK])].tolist()
        ff.f = float(s[K.S_F])
        ff.stepped = bool(s[K.S_STEPPED])
        ff.switched = bool(s[K.S_SWITCHED])
        ff._prev = float(s[K.S_FF_PREV])
        ff._landed = float(s[K.S_LANDED])
        ff._landed_f = float(s[K.S_LANDED_F])
        return ff

    @property
    def pid(self) -> PID:
        """The PID, its state (``integral``, ``error``) as of the last step: a snapshot of
        the compiled state, read-only (writes to it are not seen by the loop)."""
        return pid_from_state(self._pid, self._state)

    @property
    def _last(self) -> float:
        """The current held on a fault (the last good output), A: ``_held[0]``."""
        return float(self._held[0])

    @_last.setter
    def _last(self, value: float) -> None:
        self._held[0] = value

    def _leak_for(self, dt: float) -> float:
        if dt != self._leak_dt:  # exp in Python: the compiled step has no transcendentals
            self._leak = math.exp(-dt / self._leak_s)
            self._leak_dt = dt
        return self._leak

    def _compute(self, target: float, measured: float, dt: float) -> float:
        return K.compound_step(self._state, self._tables, target, measured, dt,
                               self._leak_for(dt))

    def compiled_step(self, dt_s: float) -> CompiledStep | None:
        """The loop's step for a compiled run at the time step ``dt_s`` (s), the optional hook
        of :class:`plant.interface.PressureLoop`.

        Parameters
        ----------
        dt_s : float
            The constant time step of the run, s.

        Returns
        -------
        CompiledStep or None
            :func:`~ilc.pressure.compound_kernel.compound_step` on this loop's state, tables
            and held current, with the leak factor ``exp(-dt_s / leak_s)`` computed here
            (with :func:`math.exp`, as :meth:`step` does); None (run :meth:`step`) for a
            ``dt_s`` that is not a positive number, and for a subclass or an instance that
            overrides ``step`` or ``_compute``: its arithmetic is not the compiled one.
        """
        cls = type(self)
        if (cls.step is not _SafeLoop.step or cls._compute is not CompoundLoop._compute
                or "step" in vars(self) or "_compute" in vars(self)):
            return None
        try:
            dt = float(dt_s)
        except (TypeError, ValueError):
            return None
        if not (math.isfinite(dt) and dt > 0.0):
            return None
        return CompiledStep(K.compound_step, self._state, self._tables, self._leak_for(dt),
                            self.current_max_a, self._held)
