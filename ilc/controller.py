"""The two-level learning controller (core paper Fig. 1).

Data path of one engagement: :meth:`LearningController.plan` turns the models, gamma and p1
into a command (the low level, :mod:`ilc.lowlevel`); the bench engages; :meth:`learn` reads
the :class:`~plant.interface.Measurement` (never ground truth) on the models' time base
(:func:`model_data`), detects the contact (:mod:`ilc.contact`), applies the laws of eqs. (2)
and (3) (:mod:`ilc.laws`) and re-estimates the models (:class:`~ilc.model_bank.ModelBank`).
All state is in the instance: a second clutch is a second controller.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, fields, replace

import numpy as np

from identification import block_average, nrmse_fit
from identification.segments import lockup_index
from ilc.config import ControllerConfig
from ilc.contact import crossing_time, detect_contact, piston_stop_time, slip_at
from ilc.laws import (
    contact_timing_error,
    p1_trust,
    secant_step_bar,
    update_inverse_gamma,
    update_p1,
)
from ilc.lowlevel import LowLevelOptimizer, LowLevelResult, LPSpec, ModelSet, ramp_samples
from ilc.model_bank import ModelBank
from ilc.plausibility import check_measurement
from ilc.speeds import condition_measurement, is_period_timed, output_jerk_rad_s3
from plant.interface import Measurement, normalized_slip

log = logging.getLogger("ilc")


STOP_LEAD_S = 0.025
"""How much earlier than the speeds' contact a piston's stop in the line pressure must be
to be taken instead, s: beyond the speed detector's own error (up to about 10 ms where the
torque builds up slowly) and beyond the stop's own lead in more viscous oil (at 30 C the
valve's transient at the end of the fill shows as a stop 15-30 ms before the touch), so
that it only corrects contacts the speeds see late (measured: docs/design-notes.md, "The
contact in cold oil and where the first touch moves nothing")."""

STOP_KISS_TOLERANCE_BAR = 0.5
"""A piston's stop whose line pressure stays more than this below the kiss-point estimate
is a stop short of the plates, not a contact, bar (``_stopped_at_the_plates``)."""

STOP_SEARCH_PAST_S = 0.02
"""The piston's stop is searched up to this long after the speeds' contact, s."""

EARLIEST_CONTACT_FRACTION = 0.5
"""No later contact is plausible before this fraction of the feed-forward engagement's
(whose fill pulse is the fastest the controller sends)."""


@dataclass
class Plan:
    """One planned engagement: the LP result and the command sent to the bench.

    Attributes
    ----------
    result : LowLevelResult or None
        The optimiser's answer for this engagement (None for a feed-forward engagement).
    used : LowLevelResult or None
        The result whose command was used: ``result`` if feasible, else the last feasible
        one (None for a feed-forward engagement).
    command : ndarray
        The command sent, LP horizon plus the lock-up tail, command units.
    fallback : bool
        True when the LP had no answer and an earlier command was reused.
    lp_samples : int
        How many leading samples of ``command`` are the LP's (the rest is the tail).
    """

    result: LowLevelResult | None
    used: LowLevelResult | None
    command: np.ndarray
    fallback: bool = False
    lp_samples: int = 0

    @property
    def k1(self) -> int | None:
        """K1* of the command used, samples."""
        return None if self.used is None else self.used.k1

    @property
    def t_start_pred_s(self) -> float:
        """Predicted contact time of the command used, s."""
        return math.nan if self.used is None else self.used.t_start_pred_s


@dataclass
class LearnReport:
    """What the high level measured and changed after one engagement.

    Times in s, pressures in bar, fits in % (NRMSE of the prediction on this engagement,
    before the update); ``model_updates`` says per model what happened;
    ``measurement_refused`` is True where the sensor plausibility layer refused the record
    (nothing was learnt from it, and no figure should be taken from it).
    """

    t_start_s: float
    t_start_pred_s: float
    s1: float
    k1: int | None
    gamma_before: float
    gamma: float
    p1_before_bar: float
    p1_bar: float
    pressure_fit_pct: float
    slip_fit_pct: float
    estimation_time_s: float
    model_updates: dict[str, str]
    measurement_refused: bool = False


def samples_per_model_step(sensor_sample_time_s: float, model_sample_time_s: float) -> int:
    """Sensor samples per model (command) sample; ``ValueError`` where the model's sample
    time is not a whole number of the sensor's (the models average each block)."""
    factor = int(round(model_sample_time_s / sensor_sample_time_s))
    if factor < 1 or abs(factor * sensor_sample_time_s - model_sample_time_s) > 1e-9:
        raise ValueError("the model sample time must be a multiple of the sensor sample time")
    return factor


def model_data(measurement: Measurement, command: np.ndarray, sample_time_s: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measured signals on the models' time base: command, pressure (bar) and slip.

    Sample k is the mean of the sensor samples in ``[k Ts, (k+1) Ts)``, the interval over
    which command sample k is held.
    """
    factor = samples_per_model_step(measurement.sample_time_s, sample_time_s)
    p = block_average(measurement.pressure_bar, factor)
    s = block_average(normalized_slip(measurement.speed_in_rad_s, measurement.speed_out_rad_s),
                      factor)
    n = min(p.size, s.size, np.asarray(command).size)
    return np.asarray(command, dtype=float)[:n], p[:n], s[:n]


class LearningController:
    """Reference-free learning controller: LP low level, learning laws, OE model bank.

    Parameters
    ----------
    config : ControllerConfig, optional
        Default: the shipped controller, :func:`ilc.presets.default`.

    Attributes
    ----------
    gamma, p1_bar : float
        Current piston-model gain and transition pressure (bar).
    bank : ModelBank
        The three models and their estimators.
    optimizer : LowLevelOptimizer
        The low level (keeps its caches for the whole campaign).
    last_feasible : LowLevelResult or None
        The last plan the LP found.
    """

    def __init__(self, config: ControllerConfig | None = None) -> None:
        if config is None:
            from ilc.presets import default

            config = default()
        if not isinstance(config, ControllerConfig):
            raise ValueError(f"config must be a ControllerConfig, got {type(config).__name__}")
        self.config = config
        self.optimizer = LowLevelOptimizer(config.lp, config.solver)
        self.bank = ModelBank(config)
        self.gamma = float(config.gamma0)
        self.p1_bar = float(config.p1_0_bar)
        self.last_feasible: LowLevelResult | None = None
        self._feasible_params: tuple[float, float] | None = None
        self._feasible_models: tuple | None = None
        self._last_s1 = math.nan
        self._settled = False
        self._earliest_contact_s = math.nan
        self._p1_secant: tuple[float, float, float] | None = None
        """(p1 in bar, s1, 1/gamma) of the last engagement whose s1 the p1 law used."""
        self.period_timed_speeds = False
        """Whether a measured speed was period-timed (a tooth wheel) and re-timed
        (:mod:`ilc.speeds`): contact and jerk seen through it are coarse."""
        self.command_range: tuple[float, float] | None = None
        self.inactive = {"gamma": 0, "p1": 0}
        """Optimised engagements in a row in which each law had no input."""
        self.refused_measurements = 0
        """Engagements whose measurement the plausibility layer refused."""
        self._last_measurement: Measurement | None = None
        self._last_updates: dict[str, str] = {}  # the last learn()'s model-update messages
        self._last_command: np.ndarray | None = None  # the command of _last_measurement
        self.ramp_samples = int(config.lp.n_contact)
        """N of the next plan: samples of the pressure ramp from contact to K1*
        (:class:`~ilc.config.JerkGuard` lengthens it)."""
        self.lp_sddot_max_per_s2 = float(config.lp.sddot_max_per_s2)
        """The LP's slip-acceleration bound of the next plan, 1/s^2 (:class:`~ilc.config.
        JerkGuard` lowers it)."""
        self._gamma_signs = (0, 0)
        """(sign of the last non-zero C of eq. 2, sign changes so far)."""
        self._driveline_said_hz: float | None = None
        """The driveline mode last warned about, Hz (:class:`~ilc.config.DrivelineCheck`)."""
        self._issued: Plan | None = None
        """The last plan from :meth:`plan` not yet learnt from: learn() takes a plan with a
        low-level result only if it is this one (once)."""

    # -- what the plan is made of ---------------------------------------------------------
    @property
    def sample_time_s(self) -> float:
        """The models' and the command's sample time, s."""
        return self.config.sample_time_s

    @property
    def models(self) -> ModelSet | None:
        """The three current models, or None before the first estimate."""
        return self.bank.models

    def kiss_point_bar(self) -> float:
        """The kiss point the slip model estimates, bar (NaN without models)."""
        return self.bank.kiss_point_bar()

    def slip_at_switch(self) -> float:
        """The slip the LP starts its slip phase from at K1*: s1*, or the slip measured at
        K1* last time (:class:`~ilc.config.MeasuredS1`)."""
        target = self.config.laws.s1_target
        ext = self.config.measured_s1
        s1 = self._last_s1
        if ext is not None and math.isfinite(s1) and abs(s1 - target) <= ext.window:
            return float(s1)
        return target

    def contact_pressure_bar(self) -> float | None:
        """Bound of the LP's pressure at the predicted contact, bar (None: no bound)."""
        ext = self.config.contact
        if ext is None or (ext.kiss_margin_bar is None and ext.below_p1_bar is None):
            return None
        kiss = self.kiss_point_bar()
        if not math.isfinite(kiss):
            return None
        cap = math.inf if ext.kiss_margin_bar is None else kiss + ext.kiss_margin_bar
        if ext.below_p1_bar is not None:
            cap = min(cap, self.p1_bar - ext.below_p1_bar)
        return max(cap, self.config.lp.p_lb_bar + 0.1)

    def holding_floor_bar(self) -> float:
        """Lowest 1/gamma, bar (:class:`~ilc.config.KissFloor`; NaN: no floor).

        At the predicted contact (1d) holds the pressure at most
        :attr:`~ilc.lowlevel.spec.LPSpec.holding_factor` / gamma; this keeps that at the
        kiss point plus the margin.
        """
        ext = self.config.kiss_floor
        kiss = self.kiss_point_bar()
        if ext is None or not math.isfinite(kiss):
            return math.nan
        return (kiss + ext.margin_bar) / self.config.lp.holding_factor

    def p1_reach_bar(self) -> float:
        """Largest p1 the command can produce, bar: the pressure bound, and for a pressure
        command its upper bound less 0.5 bar (p(K1) = p1 must be reachable with margin)."""
        lp = self.config.lp
        if self.config.command_kind == "pressure":
            return min(lp.p_ub_bar, lp.u_ub - 0.5)
        return lp.p_ub_bar

    def lp_spec(self) -> LPSpec:
        """The LP of the next plan: ``config.lp`` with N = :attr:`ramp_samples` and the
        slip-acceleration bound :attr:`lp_sddot_max_per_s2`."""
        lp = self.config.lp
        if lp.n_contact == self.ramp_samples and \
                lp.sddot_max_per_s2 == self.lp_sddot_max_per_s2:
            return lp
        return lp.replace(n_contact=self.ramp_samples,
                          sddot_max_per_s2=self.lp_sddot_max_per_s2)

    # -- the lock-up tail -----------------------------------------------------------------
    def sync_index(self, result: LowLevelResult) -> int | None:
        """First sample from which the predicted slip stays below the tail's ``sync_slip``
        (None: never, or no tail)."""
        tail = self.config.tail
        if result.slip is None or tail is None:
            return None
        return lockup_index(result.slip, threshold=tail.sync_slip)

    def lp_samples(self, horizon: int, sync_index: int | None) -> int:
        """LP command samples applied before the tail (cut after the predicted sync)."""
        tail = self.config.tail
        if sync_index is None or tail is None:
            return horizon
        cut = sync_index + int(round(tail.margin_s / self.sample_time_s))
        return max(min(cut, horizon), 1)

    def with_tail(self, command: np.ndarray, sync_index: int | None = None) -> np.ndarray:
        """The LP command cut after the predicted sync, with the lock-up tail appended
        (:class:`~ilc.config.LockupTail`; without it the command as planned)."""
        cfg = self.config
        tail = cfg.tail
        if tail is None:
            return np.clip(command, cfg.lp.u_lb, cfg.lp.u_ub)
        ts = self.sample_time_s
        top = cfg.lp.u_ub if tail.level is None else tail.level
        if sync_index is not None:
            command = command[:self.lp_samples(command.size, sync_index)]
        top = max(top, float(command[-1]))  # never drop a clutch that may still slip
        n_ramp = max(int(math.ceil(max(top - command[-1], 0.0) / (tail.rate_per_s * ts))), 1)
        dwell = np.full(int(round(tail.dwell_s / ts)), command[-1])
        ramp = np.linspace(command[-1], top, n_ramp + 1)[1:]
        hold = np.full(int(round(tail.hold_s / ts)), top)
        return np.clip(np.concatenate([command, dwell, ramp, hold]), cfg.lp.u_lb, cfg.lp.u_ub)

    # -- planning -------------------------------------------------------------------------
    def feedforward_plan(self) -> Plan:
        """The first engagement: the configured feed-forward profile."""
        lp = self.config.lp
        cmd = np.clip(self.config.feedforward.command(self.sample_time_s), lp.u_lb, lp.u_ub)
        return Plan(result=None, used=None, command=cmd)

    def _solve(self, deadline_s: float | None) -> LowLevelResult:
        """One low-level solve; the contact-pressure bound is a preference (dropped where
        the LP has no feasible K1 with it)."""
        cap = self.contact_pressure_bar()
        s_init = self.slip_at_switch()
        self.optimizer.spec = self.lp_spec()
        res = self.optimizer.solve(self.models, self.gamma, self.p1_bar, s_init=s_init,
                                   p_contact_max_bar=cap, deadline_s=deadline_s)
        if not res.ok and cap is not None and not self._spent(deadline_s):
            log.info("low level: %s with the contact-pressure bound %.2f bar; solved "
                     "without it", res.status, cap)
            res = self.optimizer.solve(self.models, self.gamma, self.p1_bar, s_init=s_init,
                                       deadline_s=deadline_s)
        return res

    @staticmethod
    def _spent(deadline_s: float | None) -> bool:
        return deadline_s is not None and time.perf_counter() > deadline_s

    def set_command_range(self, lo: float, hi: float) -> None:
        """Declare the bench's command range (command units) and check the configuration.

        Raises ``ValueError`` where the LP's bounds, the fill cap, the clamp level or the
        feed-forward profile leave it; every command is also clipped to it before it leaves
        the controller (:meth:`plan`).
        """
        lp = self.config.lp
        if not all(isinstance(v, int | float | np.integer | np.floating)
                   and not isinstance(v, bool) for v in (lo, hi)) \
                or not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"command range must be (low, high) with low < high, got "
                             f"({lo!r}, {hi!r})")
        ff = self.config.feedforward.command(self.sample_time_s)
        tail = self.config.tail
        for what, v in (("lp.u_lb", lp.u_lb), ("lp.u_ub", lp.u_ub),
                        ("the feed-forward profile's lowest level", float(ff.min())),
                        ("the feed-forward profile's highest level", float(ff.max())),
                        ("tail.level", None if tail is None else tail.level)):
            if v is not None and not lo - 1e-12 <= v <= hi + 1e-12:
                raise ValueError(f"{what} = {v:g} is outside the bench's command range "
                                 f"[{lo:g}, {hi:g}] ({self.config.command_kind} command)")
        self.command_range = (float(lo), float(hi))

    def _guard(self, plan: Plan) -> Plan:
        """The last guard: the command clipped to the LP's bounds and the bench's range."""
        lp = self.config.lp
        lo, hi = lp.u_lb, lp.u_ub
        if self.command_range is not None:
            lo, hi = max(lo, self.command_range[0]), min(hi, self.command_range[1])
        cmd = np.asarray(plan.command, dtype=float)
        safe = np.clip(np.nan_to_num(cmd, nan=lo), lo, hi)
        if not np.array_equal(safe, cmd):
            bad = int(np.sum(safe != cmd))
            log.warning("%d command samples outside [%g, %g] (or NaN) clipped before they "
                        "left the controller", bad, lo, hi)
            plan.command = safe
        return plan

    def _plan_from(self, result: LowLevelResult, used: LowLevelResult) -> Plan:
        """The plan that applies ``used`` (``result``: this engagement's own answer)."""
        sync = self.sync_index(used)
        return Plan(result=result, used=used, command=self.with_tail(used.command, sync),
                    fallback=used is not result, lp_samples=self.lp_samples(used.horizon, sync))

    def plan(self) -> Plan:
        """Optimise the next command (the K1 search, one LP per candidate).

        Where the LP has no answer, the last feasible gamma and p1, then the last feasible
        models are tried; failing those the last feasible command is reused, and before any
        the feed-forward command (also while there are no models). Past the planning budget
        (``solver.plan_budget_s``) nothing more is tried. Each step is logged; the command
        is clipped to the actuator's range before it leaves.
        """
        if self.models is None:
            hint = ""
            if any("input is constant" in str(v) for v in self._last_updates.values()):
                hint = ("; its pressure did not change while the clutch slipped (it locked "
                        "before the profile's steps: a light load or a strong clutch?), so "
                        "no slip model can be fitted and a repeat gives none either: give "
                        "[controller.feedforward] segments a shorter fill and lower, earlier "
                        "steps, so that the clutch slips through them")
            log.warning("no models yet (the feed-forward engagement gave none): repeating "
                        "the feed-forward engagement%s", hint)
            return self._guard(Plan(result=None, used=None,
                                    command=self.feedforward_plan().command, fallback=True))
        budget = self.config.solver.plan_budget_s
        deadline = None if budget is None else time.perf_counter() + budget
        res = self._solve(deadline)
        if not res.ok and self._spent(deadline):
            log.warning("low level: the planning budget of %g s is spent (%s)", budget,
                        res.message)
        elif not res.ok and self._feasible_params is not None \
                and self._feasible_params != (self.gamma, self.p1_bar):
            log.warning("low level: %s (%s) with gamma=%.4g, p1=%.3g bar; reverting to the "
                        "last feasible gamma=%.4g, p1=%.3g bar", res.status, res.message,
                        self.gamma, self.p1_bar, *self._feasible_params)
            self.gamma, self.p1_bar = self._feasible_params
            res = self._solve(deadline)
        if not res.ok and self._feasible_models is not None and not self._spent(deadline):
            log.warning("low level: %s with the re-estimated models; reverting to the models "
                        "of the last feasible plan", res.status)
            self.bank.load_state_dict(self._feasible_models[1])
            res = self._solve(deadline)
        if res.ok:
            self.last_feasible = res
            self._feasible_params = (self.gamma, self.p1_bar)
            if self._feasible_models is None or self._feasible_models[0] != self.bank.version:
                self._feasible_models = (self.bank.version, self.bank.state_dict())
            return self._issue(self._plan_from(res, res))
        if self.last_feasible is not None:
            log.warning("low level: %s (%s); keeping the last feasible command (K1*=%s)",
                        res.status, res.message, self.last_feasible.k1)
            return self._issue(self._plan_from(res, self.last_feasible))
        log.warning("low level: %s (%s) and no feasible command yet; repeating the "
                    "feed-forward engagement%s", res.status, res.message, self._why_infeasible())
        return self._guard(Plan(result=res, used=None,
                                command=self.feedforward_plan().command, fallback=True))

    def _issue(self, plan: Plan) -> Plan:
        """``plan`` guarded, remembered as the one learn() expects next."""
        self._issued = self._guard(plan)
        return self._issued

    def _why_infeasible(self) -> str:
        """What in the models makes every LP infeasible, where it can be named ('' if not).

        A slip model whose kiss point (input offset) lies outside the LP's pressure bounds
        has the clutch brake at zero pressure (or never): no command keeps its slip within
        the LP's rows. Measured on compliant tooth-wheel plants, where the ringing hub's
        slip is explained by a tiny gain times a huge offset (kiss points of -88 bar), and
        in cold oil, where the feed-forward fill met the plates only after the profile's
        pressure steps (10 C: at 0.76 s, -9.1 bar), which the message then names.
        """
        kiss, lp = self.kiss_point_bar(), self.config.lp
        if not math.isfinite(kiss) or lp.p_lb_bar <= kiss <= lp.p_ub_bar:
            return ""
        why = (f"; the slip model puts the kiss point at {kiss:.1f} bar, outside the "
               f"pressure bounds [{lp.p_lb_bar:g}, {lp.p_ub_bar:g}] bar: it does not describe "
               f"this clutch")
        t_ff = self._earliest_contact_s / EARLIEST_CONTACT_FRACTION  # the feed-forward's
        steps = self.config.feedforward.steps_end_s()
        if math.isfinite(t_ff) and t_ff > steps:
            return (f"{why}: the feed-forward engagement met the plates at {t_ff:.2f} s, "
                    f"after the {steps:.2f} s of its fill and pressure steps that make the "
                    f"kiss point identifiable; the clutch fills more slowly than the profile "
                    f"assumes (cold oil, a longer stroke): a longer fill or hold in the "
                    f"profile ([controller.feedforward] segments) lets the first engagement "
                    f"meet the plates within them")
        return (f"{why} (the measured slip is not what a rigid driveline gives: check the "
                f"speed sensors and the driveline)")

    # -- learning -------------------------------------------------------------------------
    def band_factor(self) -> float:
        """Factor on the model and law dead bands for the next engagement: 1, or the
        settled factor once the last engagement left everything as it was."""
        ext = self.config.settled
        return float(ext.factor) if ext is not None and self._settled else 1.0

    def _as_predicted(self, plan: Plan, measurement: Measurement, widen: float) -> str | None:
        """Why the models need no update after this engagement (None: they do); see
        :class:`~ilc.config.ModelDeadBand`."""
        ext = self.config.model_dead_band
        used = plan.used
        if ext is None or used is None or plan.fallback or used.slip is None:
            return None
        band = ext.band_s * widen
        after = used.k1 * self.sample_time_s
        t_pred = crossing_time(np.arange(used.slip.size) * self.sample_time_s, used.slip,
                               ext.slip_level, after_s=after)
        t_meas = crossing_time(measurement.t, measurement.slip, ext.slip_level, after_s=after)
        if not (math.isfinite(t_pred) and math.isfinite(t_meas)):
            return None
        err = t_meas - t_pred
        if abs(err) > band:
            return None
        return (f"slip {ext.slip_level:g} crossed {1e3 * err:+.0f} ms from the prediction "
                f"(dead band {1e3 * band:.0f} ms)")

    def _fits(self, plan: Plan, p: np.ndarray, s: np.ndarray) -> tuple[float, float]:
        """NRMSE fits (%) of the plan's predictions on the measured pressure and slip, where
        the LP's command was applied (not the tail)."""
        used = plan.used
        if used is None:
            return math.nan, math.nan
        kk = min(plan.lp_samples, used.pressure_bar.size, p.size)
        pressure_fit = float(nrmse_fit(p[:kk], used.pressure_bar[:kk]))
        end = lockup_index(s[:kk], used.k1) or kk
        slip_fit = math.nan
        if end - used.k1 > 3:
            slip_fit = float(nrmse_fit(s[used.k1:end], used.slip[used.k1:end]))
        return pressure_fit, slip_fit

    def _apply_laws(self, used: LowLevelResult, t_start: float, s1: float, widen: float
                    ) -> None:
        """Eqs. (2) and (3) after an optimised engagement (dead bands widened by ``widen``)."""
        laws = self.config.laws
        db = laws.dead_band if widen == 1.0 else min(laws.dead_band * widen, 0.9)
        timing = contact_timing_error(used.t_start_pred_s, t_start, laws, db)
        inv_used, p1_used = 1.0 / self.gamma, self.p1_bar
        inv = update_inverse_gamma(inv_used, used.t_start_pred_s, t_start, laws, db,
                                   step_scale=self._gamma_step_scale(timing))
        floor = self.holding_floor_bar()
        if math.isfinite(floor) and inv < floor:
            log.info("1/gamma %.3f bar below the kiss-point floor %.3f bar: clipped", inv, floor)
            inv = floor
        self.gamma = 1.0 / inv
        p1 = update_p1(self.p1_bar, s1, laws, timing=timing,
                       sensitivity_per_bar=self.bank.p1_sensitivity_per_bar(
                           self.ramp_samples),
                       scaling=self.config.p1_step, dead_band=db)
        p1_ok = math.isfinite(s1) and p1_trust(timing, self.config.p1_step) > 0.0
        if self.config.p1_step is not None and self.config.p1_step.secant and p1_ok:
            bounded = p1_used + secant_step_bar(p1 - p1_used, p1_used, s1, self._p1_secant,
                                                inv_used, laws.s1_target)
            if bounded != p1:
                log.info("p1 step %+.3f bar bounded to %+.3f bar by the secant of the last "
                         "two engagements", p1 - p1_used, bounded - p1_used)
            p1 = bounded
            self._p1_secant = (p1_used, s1, inv_used)
        self.p1_bar = min(p1, self.p1_reach_bar())
        self._track_laws(math.isfinite(timing), p1_ok)

    def _gamma_step_scale(self, timing: float) -> float:
        """Factor on the step of eq. (2) (:class:`~ilc.laws.SignChangeDecay`): ``1 / (1 +
        n)`` after ``n`` sign changes of C, ``n`` reset by a saturated C; 1 without it."""
        if self.config.gamma_decay is None or not math.isfinite(timing) or timing == 0.0:
            return 1.0
        sign = 1 if timing > 0 else -1
        last, n = self._gamma_signs
        if abs(timing) >= 1.0:
            n = 0
        elif last and sign != last:
            n += 1
        self._gamma_signs = (sign, n)
        return 1.0 / (1.0 + n)

    INACTIVE_WARNING = 3
    """Optimised engagements in a row without an input to a law before it is warned about."""

    def _track_laws(self, gamma_ok: bool, p1_ok: bool) -> None:
        """Count engagements in a row in which a law had nothing to learn from, and warn."""
        for name, ok, why in (
                ("gamma", gamma_ok, "no plausible contact detected"),
                ("p1", p1_ok, "no slip at K1* measured, or the contact timing saturated")):
            n = 0 if ok else self.inactive[name] + 1
            self.inactive[name] = n
            if n and n % self.INACTIVE_WARNING == 0:
                log.warning("the %s law has been inactive for %d engagements (%s)", name, n,
                            why)

    def _switch_index(self, k1: int | None, t_start: float) -> int | str:
        """Sample of the phase switch for the estimators (or why there is none)."""
        k_contact = None if not math.isfinite(t_start) else int(round(t_start / self.sample_time_s))
        if k1 is None:
            if k_contact is None:
                return "refused: no contact detected in the feed-forward engagement"
            return k_contact + self.config.lp.n_contact
        if k_contact is not None and k_contact >= k1:
            return k_contact + 2  # the piston touched after the planned switch
        return k1

    def learn(self, plan: Plan, measurement: Measurement) -> LearnReport:
        """High level after one engagement: detect, learn gamma and p1, re-estimate models.

        Parameters
        ----------
        plan : Plan
            The plan whose command was applied.
        measurement : Measurement
            What the sensors saw (nothing else reaches the controller).
        """
        if not isinstance(plan, Plan):
            raise ValueError(f"learn() needs the Plan whose command was applied (from plan() "
                             f"or feedforward_plan()), got {type(plan).__name__}")
        if plan.used is not None:
            # the laws step gamma and p1 from the plan's K1* and predictions: a plan learnt
            # from twice would step them twice, another controller's from another model
            if plan is not self._issued:
                raise ValueError("learn() takes the last plan this controller's plan() gave, "
                                 "once: this one was learnt from already, is an earlier "
                                 "one, or is another controller's")
        ts = self.sample_time_s
        check = check_measurement(measurement, command=plan.command, command_sample_time_s=ts,
                                  command_kind=self.config.command_kind,
                                  previous=self._last_measurement,
                                  previous_command=self._last_command)
        self._issued = None  # a measurement that is one: the plan is spent
        self._keep_record(measurement, plan.command)
        if check.refused:
            log.warning("measurement refused, models and learning laws left unchanged: %s",
                        check.summary())
            self.refused_measurements += 1
            return self._report(plan, math.nan, math.nan, (math.nan, math.nan), 0.0,
                                {"all": check.summary()}, refused=True)
        if check.verdict == "repaired":
            log.info("measurement repaired: %s", check.summary())
        measurement = condition_measurement(check.measurement)
        if measurement is not check.measurement and not self.period_timed_speeds:
            log.info("speed sensors period-timed (tooth wheels): readings re-timed")
            self.period_timed_speeds = True
        u, p, s = model_data(measurement, plan.command, ts)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(s))):
            log.warning("measurement has NaN samples: models and learning laws left unchanged")
            return self._report(plan, math.nan, math.nan, (math.nan, math.nan), 0.0,
                                {"all": "refused: NaN in the measurement"})
        t_start = self._plausible_contact(self._contact_time(check.measurement, measurement,
                                                             plan), plan)
        used = plan.used
        s1 = math.nan if used is None else slip_at(measurement.t, measurement.slip,
                                                   used.k1 * ts)
        fits = self._fits(plan, p, s)
        before = (self.gamma, self.p1_bar)
        widen = self.band_factor()
        kept = self._as_predicted(plan, measurement, widen)
        optimised = used is not None and not plan.fallback
        if optimised:
            if kept is None:  # an engagement as predicted leaves the LP's data as they were
                self._last_s1 = s1
            self._apply_laws(used, t_start, s1, widen)
            self._guard_jerk(used, measurement, t_start, s1)
        self._update_settled(optimised and kept is not None, before)
        t0 = time.perf_counter()
        if kept is not None:
            log.info("models kept: %s", kept)
            updates = {"all": f"kept: {kept}"}
        else:
            switch = self._switch_index(None if used is None else int(used.k1), t_start)
            updates = ({"all": switch} if isinstance(switch, str)
                       else self.bank.update(u, p, s, switch))
            self._last_updates = dict(updates)
            self._say_driveline()
        return self._report(plan, t_start, s1, fits, time.perf_counter() - t0, updates,
                            before=before)

    DRIVELINE_MOVE = 0.2
    """Relative change of the driveline mode's frequency that is warned about again."""

    def _say_driveline(self) -> None:
        """Warn once where the measured slip shows a driveline mode (and again where its
        frequency moves by more than :attr:`DRIVELINE_MOVE`): the plan's comfort rows then
        bound the clutch hub's slip, not the load's."""
        mode = self.bank.driveline_mode()
        said = self._driveline_said_hz
        if mode is None or (said is not None and abs(mode[0] / said - 1.0) < self.DRIVELINE_MOVE):
            return
        self._driveline_said_hz = mode[0]
        log.warning("the measured slip rings with a driveline mode at %.1f Hz (damping ratio "
                    "about %.2f): the output speed sensor reads a clutch hub that a compliant "
                    "shaft joins to the load; the slip model and the LP's comfort rows see the "
                    "hub, so the load's jerk can exceed the plan's", mode[0], mode[1])

    def measured_jerk_ratios(self, measurement: Measurement, k1: int, t_start_s: float
                             ) -> tuple[float, float]:
        """Largest output jerk the sensors show from contact to K1* and from K1* until the
        measured slip falls below 0.1 (the landing and lock-up after it are the tail's), each
        over the comfort limit (``comfort_sddot_max_per_s2`` x the input speed before
        contact); NaN where it cannot be told (no contact, no input speed, NaN samples)."""
        t = np.asarray(measurement.t, dtype=float)
        if not math.isfinite(t_start_s) or t.size < 3:
            return math.nan, math.nan
        w_in = np.asarray(measurement.speed_in_rad_s, dtype=float)
        before = w_in[t < t_start_s]
        speed = float(np.median(before)) if before.size else math.nan
        if not (math.isfinite(speed) and speed > 0):
            return math.nan, math.nan
        limit = self.config.comfort_sddot_max_per_s2 * speed
        jerk = np.abs(output_jerk_rad_s3(t, measurement.speed_out_rad_s))
        t_switch = k1 * self.sample_time_s
        t_land = crossing_time(t, measurement.slip, 0.1, after_s=t_switch)
        if not math.isfinite(t_land):
            t_land = math.inf
        out = []
        for sel in ((t >= t_start_s) & (t < t_switch),
                    (t >= max(t_switch, t_start_s)) & (t < t_land)):
            vals = jerk[sel]
            out.append(float(vals.max()) / limit if vals.size and np.isfinite(vals).all()
                       else math.nan)
        return out[0], out[1]

    def _start_guard(self) -> None:
        """:class:`~ilc.config.JerkGuard` after the feed-forward engagement: where the speeds
        are not period-timed the plan starts at the jerk budget instead of the LP's margin."""
        ext = self.config.jerk_guard
        if ext is None or self.period_timed_speeds:
            if ext is not None:
                log.info("jerk guard: period-timed speeds, the jerk at contact cannot be "
                         "measured; the LP keeps its margin")
            return
        lp = self.config.lp
        a = max(ext.start_fraction * self.config.comfort_sddot_max_per_s2,
                lp.sddot_max_per_s2)
        self.lp_sddot_max_per_s2 = a
        self.ramp_samples = min(ramp_samples(a, self.config.laws.s1_target, lp.sample_time_s),
                                lp.n_contact)
        log.info("jerk guard: plans start at %.1f /s^2 with a ramp of N = %d samples",
                 a, self.ramp_samples)

    GUARD_TARGET = 0.9
    """Measured jerk over the comfort limit that a :class:`~ilc.config.JerkGuard` back-off
    aims at."""

    def _guard_jerk(self, used: LowLevelResult, measurement: Measurement, t_start: float,
                    s1: float) -> None:
        """:class:`~ilc.config.JerkGuard` after an optimised engagement near plan: where the
        measured jerk of a phase is above the guard's fraction of the limit, that phase backs
        off to where it would have been at :attr:`GUARD_TARGET` of the limit (the ramp from
        contact longer, the LP's slip-acceleration bound lower), never beyond the LP's own
        numbers, never forward. Near plan: the contact within half the timing law's scale
        of its prediction, no more than half its slip scale of extra slip drop at K1*
        (otherwise the jerk is that of a wrong gamma or p1, not of the plan)."""
        ext, lp, laws = self.config.jerk_guard, self.config.lp, self.config.laws
        n, a = self.ramp_samples, self.lp_sddot_max_per_s2
        if ext is None or self.period_timed_speeds \
                or (n >= lp.n_contact and a <= lp.sddot_max_per_s2):  # nothing to back off
            return
        if not (abs(used.t_start_pred_s - t_start) <= 0.5 * laws.sigma_s
                and laws.s1_target - s1 <= 0.5 * laws.varsigma):
            return
        r_ramp, r_slip = self.measured_jerk_ratios(measurement, int(used.k1), t_start)
        target = self.GUARD_TARGET
        if n < lp.n_contact and math.isfinite(r_ramp) and r_ramp > ext.jerk_fraction:
            # the ramp's jerk falls with 1/N^2: the N that brings it to the target
            self.ramp_samples = min(max(int(math.ceil(n * math.sqrt(r_ramp / target))),
                                        n + 1), lp.n_contact)
            self._p1_secant = None  # the s1(p1) line of another ramp
            log.info("jerk guard: jerk from contact to K1* %.2f of the limit; N %d -> %d "
                     "samples", r_ramp, n, self.ramp_samples)
        if a > lp.sddot_max_per_s2 and math.isfinite(r_slip) and r_slip > ext.jerk_fraction:
            # the slip-phase jerk scales with the bound: the one that brings it to the target
            self.lp_sddot_max_per_s2 = max(min(a * target / r_slip,
                                               a * (1.0 - ext.sddot_step)),
                                           lp.sddot_max_per_s2)
            log.info("jerk guard: slip-phase jerk %.2f of the limit; LP slip acceleration "
                     "%.2f -> %.2f /s^2", r_slip, a, self.lp_sddot_max_per_s2)

    def _contact_time(self, raw: Measurement, conditioned: Measurement, plan: Plan) -> float:
        """The contact time of one engagement, s (NaN: none found).

        From the speeds (:func:`~ilc.contact.detect_contact`), except where the output
        speed is period-timed (judged below half the input speed) and reads zero when the
        record starts: a tooth wheel on a shaft that starts from rest reads nothing until
        two edges have passed, and the speed-based estimate errs by tens of ms either way.
        There the piston's stop in the line pressure (:func:`~ilc.contact.piston_stop_time`)
        is taken where it shows, searched from the earliest plausible contact to the wheel's
        first reading (the torque has moved the hub by then); where the piston arrived too
        gently to show, the speeds tell.

        Elsewhere, too, a piston's stop more than :data:`STOP_LEAD_S` before the speeds'
        contact is the contact: the speeds see the torque, and where the first touch
        transmits little of it (a soft contact in thin oil at a heavy load, a load torque
        to overcome first, a sensor that cannot see a shaft rolling back) they find the
        contact tens of ms late, the pressure at the touch itself. A stop whose pressure
        lies below the kiss point is the piston against its spring short of the plates, and
        is not taken.
        """
        w = np.asarray(raw.speed_out_rad_s, dtype=float)
        moving = np.flatnonzero(w > 0)
        if (moving.size and moving[0] > 0
                and is_period_timed(w, 0.5 * float(np.median(np.abs(raw.speed_in_rad_s))))):
            t_stop = piston_stop_time(raw.t, raw.pressure_bar, raw.current_a,
                                      after_s=self._earliest_plausible_s(plan),
                                      before_s=float(raw.t[moving[0]]))
            if math.isfinite(t_stop):
                log.debug("contact from the piston's stop in the line pressure: %.3f s",
                          t_stop)
                return t_stop
        t_speeds = detect_contact(conditioned.t, conditioned.speed_in_rad_s,
                                  conditioned.speed_out_rad_s)
        if not math.isfinite(t_speeds):
            return t_speeds
        t_stop = piston_stop_time(raw.t, raw.pressure_bar, raw.current_a,
                                  after_s=self._earliest_plausible_s(plan),
                                  before_s=t_speeds + STOP_SEARCH_PAST_S)
        if math.isfinite(t_stop) and t_speeds - t_stop > STOP_LEAD_S \
                and self._stopped_at_the_plates(raw, t_stop):
            log.debug("contact from the piston's stop in the line pressure: %.3f s (the "
                      "speeds: %.3f s)", t_stop, t_speeds)
            return t_stop
        return t_speeds

    def _stopped_at_the_plates(self, raw: Measurement, t_stop_s: float) -> bool:
        """Whether a piston's stop at ``t_stop_s`` was against the plates, not against its
        spring short of them: the line pressure over the 5-20 ms after it at least the kiss
        point less :data:`STOP_KISS_TOLERANCE_BAR` (a piston held below the kiss point stops
        where the pressure balances its spring, and creeps in once the pressure rises).
        True where there is no kiss-point estimate yet (the feed-forward engagement, whose
        fill pulse is the strongest the controller sends)."""
        kiss = self.kiss_point_bar()
        if not math.isfinite(kiss):
            return True
        after = (raw.t >= t_stop_s + 0.005) & (raw.t <= t_stop_s + 0.02)
        p = np.asarray(raw.pressure_bar, dtype=float)[after]
        p = p[np.isfinite(p)]
        return bool(p.size) and float(np.median(p)) >= kiss - STOP_KISS_TOLERANCE_BAR

    def _earliest_plausible_s(self, plan: Plan) -> float:
        """Earliest plausible contact of ``plan``'s engagement, s (see _plausible_contact)."""
        nz = np.flatnonzero(np.asarray(plan.command) > 0)
        earliest = (nz[0] if nz.size else 0) * self.sample_time_s + 0.02
        if math.isfinite(self._earliest_contact_s):
            earliest = max(earliest, self._earliest_contact_s)
        return float(earliest)

    def _plausible_contact(self, t_start: float, plan: Plan) -> float:
        """The detected contact time, or NaN where it cannot be true.

        A contact cannot come before the fill has had time: not within 20 ms of the first
        non-zero command, nor before half the contact time of the feed-forward engagement
        (whose fill pulse is the fastest the controller sends). Refusals are logged.
        """
        if not math.isfinite(t_start):
            return t_start
        earliest = self._earliest_plausible_s(plan)
        if t_start < earliest:
            log.warning("contact detected at %.3f s, before the earliest plausible %.3f s: "
                        "not used", t_start, earliest)
            return math.nan
        if plan.used is None and not math.isfinite(self._earliest_contact_s):
            self._earliest_contact_s = EARLIEST_CONTACT_FRACTION * t_start
        return t_start

    def initialise(self, plan: Plan, measurement: Measurement) -> LearnReport:
        """First models from the feed-forward engagement (the same as :meth:`learn`); the
        :class:`~ilc.config.JerkGuard` sets the first plan's budget from what it showed."""
        report = self.learn(plan, measurement)
        self._start_guard()
        return report

    def _update_settled(self, kept: bool, before: tuple[float, float]) -> None:
        """Settled: models kept and gamma and p1 moved by less than the settled step."""
        ext = self.config.settled
        if ext is None:
            self._settled = False
            return
        settled = (kept and abs(self.gamma / before[0] - 1.0) <= ext.step
                   and abs(self.p1_bar / before[1] - 1.0) <= ext.step)
        if settled and not self._settled:
            log.info("settled: the next engagement is judged with the dead bands x%g",
                     ext.factor)
        elif self._settled and not settled:
            log.info("no longer settled: normal dead bands")
        self._settled = settled

    def _report(self, plan: Plan, t_start: float, s1: float, fits: tuple[float, float],
                est_time: float, updates: dict[str, str], *,
                before: tuple[float, float] | None = None,
                refused: bool = False) -> LearnReport:
        g0, p0 = before if before is not None else (self.gamma, self.p1_bar)
        return LearnReport(t_start_s=t_start, t_start_pred_s=plan.t_start_pred_s, s1=s1,
                           k1=plan.k1, gamma_before=g0, gamma=self.gamma, p1_before_bar=p0,
                           p1_bar=self.p1_bar, pressure_fit_pct=fits[0], slip_fit_pct=fits[1],
                           estimation_time_s=est_time, model_updates=updates,
                           measurement_refused=refused)

    # -- state ----------------------------------------------------------------------------
    def remember_record(self, measurement: Measurement, command: np.ndarray) -> None:
        """Take ``measurement`` and its ``command`` (command units, one value per
        :attr:`sample_time_s`) as the engagement learnt from last.

        The frozen-record test compares each record with the previous one; a controller
        rebuilt by :meth:`from_state_dict` has none (the state holds no records), so a
        campaign resumed from its checkpoint hands it the last engagement's record.
        ``ValueError`` for a record or command that is not one.
        """
        if command is None:
            raise ValueError("remember_record needs the command of the record (one value per "
                             "sample_time_s, command units)")
        check_measurement(measurement, command=command, command_sample_time_s=self.sample_time_s,
                          command_kind=self.config.command_kind)  # ValueError: not one
        self._keep_record(measurement, command)

    def _keep_record(self, measurement: Measurement, command: np.ndarray) -> None:
        """A copy of the record and its command for the next frozen-record test (a bench
        may reuse the arrays it handed out: the next record would be compared with itself)."""
        self._last_measurement = replace(measurement, **{
            f.name: np.array(getattr(measurement, f.name), dtype=float)
            for f in fields(measurement)})
        self._last_command = np.array(command, dtype=float)

    def state_dict(self) -> dict:
        """Everything the controller has learned, JSON-safe (no pickle): configuration,
        gamma, p1, the three estimators, the last feasible plan and what it reverts to.
        :meth:`from_state_dict` rebuilds a controller that continues with the same numbers
        (the solver's caches are rebuilt)."""
        from ilc.config import to_dict

        fm = self._feasible_models
        return {
            "schema": 1, "config": to_dict(self.config), "gamma": self.gamma,
            "p1_bar": self.p1_bar, "last_s1": None if math.isnan(self._last_s1)
            else self._last_s1, "settled": self._settled, "bank": self.bank.state_dict(),
            "earliest_contact_s": None if math.isnan(self._earliest_contact_s)
            else self._earliest_contact_s, "inactive": dict(self.inactive),
            "p1_secant": None if self._p1_secant is None else list(self._p1_secant),
            "period_timed_speeds": self.period_timed_speeds,
            "refused_measurements": self.refused_measurements,
            "feasible_params": None if self._feasible_params is None
            else list(self._feasible_params),
            "feasible_models": None if fm is None else {"version": fm[0], "state": fm[1]},
            "last_feasible": None if self.last_feasible is None
            else self.last_feasible.to_dict(),
            "k1_previous": self.optimizer._k1_previous,
            "ramp_samples": self.ramp_samples,
            "lp_sddot_max_per_s2": self.lp_sddot_max_per_s2,
            "gamma_signs": list(self._gamma_signs),
        }

    @classmethod
    def from_state_dict(cls, state: dict) -> LearningController:
        """A controller from :meth:`state_dict`; ``ValueError`` for a state it cannot use."""
        from ilc.config import from_dict

        if not isinstance(state, dict) or state.get("schema") != 1:
            raise ValueError("not a learning-controller state of schema 1")
        at = "config"  # the key being read, named in the error
        try:
            ctl = cls(from_dict(ControllerConfig, state["config"], "controller"))
            at = "gamma"
            ctl.gamma = float(state["gamma"])
            at = "p1_bar"
            ctl.p1_bar = float(state["p1_bar"])
            at = "last_s1"
            s1 = state["last_s1"]
            ctl._last_s1 = math.nan if s1 is None else float(s1)
            at = "settled"
            ctl._settled = bool(state["settled"])
            at = "inactive"
            ctl.inactive.update({k: int(v) for k, v in state["inactive"].items()})
            at = "refused_measurements"
            ctl.refused_measurements = int(state["refused_measurements"])
            at = "earliest_contact_s"
            ec = state["earliest_contact_s"]
            ctl._earliest_contact_s = math.nan if ec is None else float(ec)
            at = "period_timed_speeds"
            ctl.period_timed_speeds = bool(state.get("period_timed_speeds", False))
            at = "p1_secant"
            sec = state.get("p1_secant")  # absent in states written before it existed
            ctl._p1_secant = None if sec is None else (float(sec[0]), float(sec[1]),
                                                       float(sec[2]))
            at = "bank"
            ctl.bank.load_state_dict(state["bank"])
            ctl.bank.version = int(state["bank"]["version"])
            at = "feasible_params"
            fp = state["feasible_params"]
            ctl._feasible_params = None if fp is None else (float(fp[0]), float(fp[1]))
            at = "feasible_models"
            fm = state["feasible_models"]
            ctl._feasible_models = None if fm is None else (int(fm["version"]), fm["state"])
            at = "last_feasible"
            lf = state["last_feasible"]
            ctl.last_feasible = None if lf is None else LowLevelResult.from_dict(lf)
            at = "k1_previous"
            k1 = state["k1_previous"]
            ctl.optimizer._k1_previous = None if k1 is None else int(k1)
            at = "ramp_samples"
            ctl.ramp_samples = int(state.get("ramp_samples", ctl.config.lp.n_contact))
            at = "lp_sddot_max_per_s2"
            ctl.lp_sddot_max_per_s2 = float(state.get("lp_sddot_max_per_s2",
                                                      ctl.config.lp.sddot_max_per_s2))
            at = "gamma_signs"
            gs = state.get("gamma_signs", [0, 0])
            ctl._gamma_signs = (int(gs[0]), int(gs[1]))
            at = "ramp_samples and lp_sddot_max_per_s2"
            ctl.lp_spec()  # the LP the state asks for must be one (N, the slip bound)
        except (KeyError, TypeError, IndexError, AttributeError) as exc:
            raise ValueError(f"incomplete learning-controller state at {at!r}: "
                             f"{exc!r}") from None
        except ValueError as exc:
            raise ValueError(f"unusable learning-controller state at {at!r}: {exc}") from None
        if not (math.isfinite(ctl.gamma) and ctl.gamma > 0 and math.isfinite(ctl.p1_bar)):
            raise ValueError(f"learning-controller state with gamma={ctl.gamma!r}, "
                             f"p1_bar={ctl.p1_bar!r}")
        fp = ctl._feasible_params
        if fp is not None and not (math.isfinite(fp[0]) and fp[0] > 0 and math.isfinite(fp[1])):
            raise ValueError(f"learning-controller state with feasible_params={list(fp)!r}")
        lf = ctl.last_feasible
        if lf is not None and lf.command is not None and not np.all(np.isfinite(lf.command)):
            raise ValueError("learning-controller state whose last feasible command is not "
                             "finite")
        return ctl
