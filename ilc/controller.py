"""The two-level learning controller (core paper Fig. 1).

The high level holds three models (filling-phase pressure, slip-phase pressure, slip), the
piston-model gain gamma and the transition pressure p1. Before an engagement the low level
(:class:`~ilc.optimizer.LowLevelOptimizer`) turns them into a command; after it the high
level detects the contact time and the slip at K1* from the measured speeds, updates gamma
and p1 (eqs. 2, 3) and re-estimates the models from the phase-segmented batch.

The controller only ever sees a :class:`~plant.interface.Measurement`: what a transmission
measures. Data path: measurement -> :func:`model_data` (10 ms, the models' sample time) ->
estimators -> models -> optimizer -> command.
"""

from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from identification import BatchRecursiveOE, OutputErrorModel, block_average, nrmse_fit
from identification.segments import lockup_index, split_engagement
from ilc.learning import (
    LearningLaws,
    contact_timing_error,
    crossing_time,
    detect_contact,
    slip_at,
    update_inverse_gamma,
    update_p1,
)
from ilc.optimizer import LowLevelConfig, LowLevelOptimizer, LowLevelResult, ModelSet
from plant.interface import Measurement, normalized_slip

SETTLED_STEP = 0.005
"""Relative step of gamma and of p1 below which an engagement counts as settled (see
``ControllerConfig.settled_band_factor``)."""

log = logging.getLogger("ilc")

COMMAND_KINDS = ("current", "pressure")


@dataclass(frozen=True)
class FeedforwardProfile:
    """The plain command of the first (identification) engagement.

    A sequence of segments ``(start_level, end_level, duration_s)``, each a linear ramp
    (a step when both levels are equal), in command units (A or bar). The default is what a
    calibration engineer would start from: a fill pulse, a hold near the kiss point, two
    pressure steps (constant levels make the slip's integrating behaviour and its kiss
    point identifiable), a ramp, and full command to clamp the clutch.
    """

    segments: tuple[tuple[float, float, float], ...] = (
        (1.2, 1.2, 0.08), (0.36, 0.36, 0.15), (0.45, 0.45, 0.25), (0.55, 0.55, 0.25),
        (0.55, 0.75, 0.5), (1.2, 1.2, 0.3))

    def __post_init__(self) -> None:
        try:
            segs = tuple(tuple(float(v) for v in s) for s in self.segments)
        except (TypeError, ValueError):
            raise ValueError("feedforward segments must be (start, end, duration) numbers"
                             ) from None
        if not segs or any(len(s) != 3 or s[2] < 0 or not all(math.isfinite(v) for v in s)
                           for s in segs):
            raise ValueError("feedforward segments must be (start, end, duration >= 0)")
        object.__setattr__(self, "segments", segs)

    def command(self, sample_time_s: float) -> np.ndarray:
        """The profile sampled at ``sample_time_s``."""
        parts = []
        for a, b, d in self.segments:
            n = int(round(d / sample_time_s))
            parts.append(np.linspace(a, b, n) if a != b else np.full(n, a))
        return np.concatenate(parts)


PRESSURE_FEEDFORWARD = FeedforwardProfile(segments=(
    (12.0, 12.0, 0.10), (3.6, 3.6, 0.15), (5.0, 5.0, 0.25), (6.5, 6.5, 0.25),
    (6.5, 10.0, 0.5), (12.0, 12.0, 0.3)))
"""The default feed-forward engagement of a pressure command (bar)."""


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the learning controller is configured with.

    Attributes
    ----------
    command_kind : {"current", "pressure"}
        What the LP optimizes: the valve current (A) or, with an inner pressure loop on the
        bench, the pressure command (bar).
    low_level : LowLevelConfig
        The optimizer's horizon, bounds, weights and solver.
    laws : LearningLaws
        Gains of eqs. (2) and (3).
    comfort_sddot_max_per_s2 : float
        The comfort specification: largest slip acceleration, 1/s^2, i.e. an output jerk of
        ``input speed * comfort_sddot_max_per_s2`` (600 rad/s^3 at 50 rad/s). The LP's own
        bound ``low_level.sddot_max_per_s2`` (8) is two thirds of it: the margin absorbs
        what the linear models do not predict (the contact transient, lock-up).
    gamma0 : float
        Initial piston-model gain, normalised travel per bar (the piston model is driven
        by the predicted pressure). Deliberately poor, as in the paper: 1/gamma0 = 5.5 bar,
        about 40 % above what the default bench converges to at 40 C (~3.9 bar), so the
        first plans fill too long and the piston hits the plates under fill pressure.
    p1_0_bar : float
        Initial transition pressure, bar. Deliberately poor: 6 bar, about 1.5 bar above
        the converged value at 8.4 kg m2 (too much torque at K1*, s1 well below 0.9) and
        about 2.5 bar below the one at 28.6 kg m2.
    nb, nf, nk : int
        Structure of the three output-error models (third order, same small delay). The slip
        model is an integrator times a slip-rate model with ``nf - 1`` poles (the slip is
        the integral of the clutch torque); its estimator identifies the rate.
    valve_dead_zone_a : float
        Current below which the valve gives no pressure, A: the input offset of the
        pressure models for a current command (from the valve's EOL characterisation or
        its data sheet; about 130-150 mA).
    pressure_pole_radius : float
        Largest pole modulus of the two pressure models (0.98 at 10 ms: a time constant
        of 0.5 s; the valve with its loop settles within ~0.1 s).
    slip_nb : int
        Numerator length of the slip(-rate) model. One coefficient: more pressure can only
        make the slip fall faster (a numerator with sign changes fits a batch as well but
        lets the optimizer exploit a non-physical inverse response).
    slip_leak : float
        Pole of the slip model's integrator, just inside the unit circle (the optimizer
        accepts only strictly stable models; 0.9999 drifts by 1e-4 of the slip per sample).
    forgetting, passes : float, int
        Batch recursive OE settings (per-batch forgetting factor, passes per batch).
    feedforward : FeedforwardProfile
        The first engagement's command.
    tail_rate_per_s, tail_dwell_s, tail_hold_s, tail_margin_s : float
        ``tail_margin_s`` after the predicted synchronisation (or at the end of the LP
        horizon) the command dwells ``tail_dwell_s`` at its last value (a slip the plan
        has nearly closed closes at the landing torque, not under a rising one), then ramps
        to its upper bound at ``tail_rate_per_s`` (command units per s) and holds it for
        ``tail_hold_s`` to clamp the locked clutch, s. The rate
        sets the jerk on a slip that is not quite closed yet: about 21 rad/s^3 per bar/s at
        8.4 kg m2, so 1.5 A/s (25 bar/s) stays below the comfort limit.
    tail_level : float or None
        Command the clamping ramp goes to, command units (None: the upper bound u_ub). A
        locked clutch needs only its static torque capacity; a lower clamp ends the ramp,
        and its jerk on a slip not quite closed, sooner.
    use_measured_s1 : bool
        Start the LP's slip phase from the slip measured at K1* last time rather than from
        the target s1* (see ``slip_at_switch``).
    kiss_margin_bar : float
        1/gamma (the holding pressure at the predicted contact) stays at least this far
        above the kiss point the slip model estimates, bar (see ``holding_floor_bar``).
    sync_cut_slip : float
        Predicted slip that counts as synchronised for the tail: the model's slow approach
        to zero hangs on a kiss point a little too low, and a last 2 % of slip is closed by
        the clamping ramp with little jerk. Also the level at which ``model_dead_band_s``
        compares the measured and the predicted slip.
    model_dead_band_s : float or None
        Dead band of the model updates, s (None: update after every engagement, as in the
        paper). When the measured slip crosses ``sync_cut_slip`` within this time of the
        crossing the models predicted, the engagement went as planned and the three models
        are kept, and with them the LP's measured start slip s1: the next plan differs only
        by what gamma and p1 learn, and the engagement repeats. Without it every batch
        moves the models a little and the bisection re-plans the landing. The final
        approach to lock-up has little torque, so a small slip error takes long to close,
        and those small changes come out as 2-5 % of engagement time.
    settled_band_factor : float or None
        Hysteresis on learning, >= 1 (None: none, the paper's behaviour). After an
        engagement in which the models were kept (``model_dead_band_s``) and gamma and p1
        moved by less than :data:`SETTLED_STEP` (0.5 %), the next engagement is judged with
        the model dead band and the laws' dead band multiplied by this factor, and so on
        while it stays inside them; the first error outside the wider bands updates as
        usual and ends the settled state. A settled plan then stays unchanged under the
        bench's repeatability noise (the same command gives engagement times a few ms
        apart) instead of creeping: with the normal bands a contact-time error just outside
        the gamma law's 9 ms dead band moved 1/gamma by 0.2 % per engagement until K1
        stepped by one sample and the engagement time jumped by 3 %.
    contact_pressure_margin_bar : float or None
        The LP's pressure at the predicted contact K1-N is at most the slip model's kiss
        point plus this margin, bar (None: no bound, the paper's LP). The fill still
        brings the piston model to the plates at 1/gamma, but the pressure the plates meet,
        from which the ramp to p1 starts, is near the kiss point: where the piston touches
        at nearly p1 (1/gamma and p1 are both about 1.5 bar above the real kiss point here)
        the flow that was stroking it stops at once, the chamber pressure jumps by the
        line's pressure drop and the torque steps (the jerk at contact).
    contact_below_p1_bar : float or None
        The pressure at the predicted contact is also at most p1 less this, bar (None: no
        such bound), so that the ramp from contact to p1 rises by at least this much. Where
        p1 is at or below the kiss-point bound the ramp is otherwise flat: the plates meet
        p1 at once, and the line pressure overshoots it when the stroking flow stops.
    holding_pressure_margin_bar : float or None
        Preloaded piston model (an extension of the paper; None: the paper's model). The
        piston model's input gets the offset ``v0 = kiss + margin - z_final / gamma``
        (``piston_offset``), so that it holds at the plates (``z = z_final``) at the slip
        model's kiss point plus this margin, whatever gamma; gamma (eq. 2) then learns how
        fast the piston strokes per bar above its preload. Without it the model's holding
        pressure is ``1/gamma`` itself, which eq. (2) puts wherever the contact *time*
        fits -- on this bench about 1.5 bar above the real kiss point -- and (1d) slows the
        piston only there: it touches the plates at nearly p1 and the torque steps (the jerk
        at contact). Needs ``low_level.piston_offset_allowed`` and a pressure-driven piston
        model.
    """

    command_kind: str = "current"
    low_level: LowLevelConfig = field(
        default_factory=lambda: LowLevelConfig(beta=1.0, sddot_max_per_s2=8.0,
                                               landing_rate_per_s=15.0, piston_pole_hz=1.5))
    laws: LearningLaws = field(default_factory=LearningLaws)
    comfort_sddot_max_per_s2: float = 12.0
    gamma0: float = 1.0 / 5.5
    p1_0_bar: float = 6.0
    nb: int = 3
    nf: int = 3
    nk: int = 1
    forgetting: float = 0.9
    passes: int = 30
    slip_nb: int = 1
    pressure_pole_radius: float = 0.98
    valve_dead_zone_a: float = 0.14
    slip_leak: float = 0.9999
    feedforward: FeedforwardProfile = field(default_factory=FeedforwardProfile)
    tail_rate_per_s: float = 1.5
    tail_dwell_s: float = 0.08
    tail_hold_s: float = 0.2
    tail_margin_s: float = 0.02
    tail_level: float | None = None
    sync_cut_slip: float = 0.03
    kiss_margin_bar: float = 0.5
    use_measured_s1: bool = True
    holding_pressure_margin_bar: float | None = None
    contact_pressure_margin_bar: float | None = None
    model_dead_band_s: float | None = None
    contact_below_p1_bar: float | None = None
    settled_band_factor: float | None = None

    def __post_init__(self) -> None:
        if self.command_kind not in COMMAND_KINDS:
            raise ValueError(f"command_kind must be one of {COMMAND_KINDS}, "
                             f"got {self.command_kind!r}")
        for name in ("gamma0", "p1_0_bar", "tail_rate_per_s", "tail_hold_s", "tail_margin_s",
                     "tail_dwell_s",
                     "comfort_sddot_max_per_s2"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.gamma0 <= 0:
            raise ValueError(f"gamma0 must be > 0, got {self.gamma0!r}")
        if not 0 < self.forgetting <= 1:
            raise ValueError(f"forgetting must be in (0, 1], got {self.forgetting!r}")
        lvl = self.tail_level
        if lvl is not None and not (isinstance(lvl, int | float) and math.isfinite(lvl)
                                    and self.low_level.u_lb < lvl <= self.low_level.u_ub):
            raise ValueError(f"tail_level must be a number in (u_lb, u_ub] = "
                             f"({self.low_level.u_lb}, {self.low_level.u_ub}] or None, "
                             f"got {lvl!r}")
        for name, lo in (("contact_pressure_margin_bar", -math.inf),
                         ("contact_below_p1_bar", 0.0), ("model_dead_band_s", 0.0),
                         ("settled_band_factor", 1.0)):
            m = getattr(self, name)
            if m is not None and (not isinstance(m, int | float) or not math.isfinite(m)
                                  or m < lo):
                bound = "" if lo == -math.inf else f" >= {lo:g}"
                raise ValueError(f"{name} must be a finite number{bound} or None, got {m!r}")
        m = self.holding_pressure_margin_bar
        if m is not None:
            if not isinstance(m, int | float) or not math.isfinite(m):
                raise ValueError(f"holding_pressure_margin_bar must be a finite number or "
                                 f"None, got {m!r}")
            if not (self.low_level.piston_offset_allowed
                    and self.low_level.piston_input == "pressure"):
                raise ValueError("holding_pressure_margin_bar needs low_level."
                                 "piston_offset_allowed=True and piston_input='pressure'")

    def replace(self, **changes) -> ControllerConfig:
        """A validated copy with some fields changed."""
        return replace(self, **changes)


@dataclass
class Plan:
    """One planned engagement: the LP result and the command sent to the bench.

    Attributes
    ----------
    result : LowLevelResult
        The optimizer's answer for this engagement (its own status).
    used : LowLevelResult or None
        The result whose command was used: ``result`` if feasible, else the last feasible
        one (None for the feed-forward engagement).
    command : ndarray
        The command sent, LP horizon plus the lock-up tail, command units.
    fallback : bool
        True when the LP had no answer and the last feasible command was reused.
    """

    result: LowLevelResult | None
    used: LowLevelResult | None
    command: np.ndarray
    fallback: bool = False
    lp_samples: int = 0
    """How many leading samples of ``command`` are the LP's (the rest is the lock-up tail)."""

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
    """What the high level measured and changed after one engagement."""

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


def pressure_controller_config(**changes) -> ControllerConfig:
    """The default controller for a pressure command (an inner pressure loop on the bench).

    The command is bounded to 0-16 bar, and to 8 bar before the predicted contact: while the
    piston strokes, the valve's flow limit holds the pressure near 10-12 bar whatever the
    target, and a fill target the loop can follow keeps the command-to-pressure models
    linear (a 20 bar fill target saturates the loop and the LP then exploits the mis-fitted
    model). In the slip phase the full 16 bar lets a heavy load (28.6 kg m2, torque-limited
    at 12 bar) synchronise about 0.17 s sooner. The clamping ramp after synchronisation goes
    to 12 bar (``tail_level``), which holds the locked clutch. The pressure the plates meet
    at the predicted contact is at most the slip model's kiss point plus 1 bar
    (``contact_pressure_margin_bar``): without it the piston touches at nearly p1 and the
    torque steps. With that bound the slip rate may be 2.5 /s (the jerk is bounded by the
    slip acceleration; 1.5 /s cost about 0.1 s at 8.4 kg m2). The pressure at the predicted
    contact is also at most p1 less 0.6 bar (``contact_below_p1_bar``), so the torque rises
    over the ramp to p1 instead of stepping at contact where p1 is near the kiss-point
    bound (three of 100 random plants exceeded the jerk limit at contact without it). The
    models are kept after an engagement whose slip crossed ``sync_cut_slip`` within 30 ms
    of the prediction (``model_dead_band_s``): of 100 random plants at 40 C / 8.4 kg m2,
    92 then converge by iteration 10 instead of 49. Once an engagement has left models,
    gamma and p1 as they were, the next ones are judged with twice those dead bands
    (``settled_band_factor``): 98 of the 100 then converge by iteration 10. The
    feed-forward engagement is :data:`PRESSURE_FEEDFORWARD`; the |du| weight is per bar.
    """
    cfg = ControllerConfig(
        command_kind="pressure",
        low_level=LowLevelConfig(u_lb=0.0, u_ub=16.0, u_fill_max=8.0, beta=0.1,
                                 sdot_max_per_s=2.5, sddot_max_per_s2=8.0,
                                 landing_rate_per_s=15.0, piston_pole_hz=1.5),
        feedforward=PRESSURE_FEEDFORWARD, tail_rate_per_s=25.0, tail_level=12.0,
        contact_pressure_margin_bar=1.0, contact_below_p1_bar=0.6, model_dead_band_s=0.03,
        settled_band_factor=2.0)
    return cfg.replace(**changes) if changes else cfg


def integrate_slip_rate(rate: OutputErrorModel, leak: float = 0.9999) -> OutputErrorModel:
    """The slip model of a slip-rate model: ``s(k) = leak s(k-1) + rate(k)``.

    ``rate`` maps the command to the change of slip per sample (F'(q) ds = B(q)(u - u0));
    the slip model is ``F'(q)(1 - leak q^-1)(s - 1) = B(q)(u - u0)``: one order higher, the
    same numerator, delay and input offset (the kiss point). With ``leak = 1`` it is an
    exact integrator; just below 1 the slip drifts towards 1 (no torque, no slip change) by
    ``1 - leak`` of the difference per sample.
    """
    if not 0.0 < leak <= 1.0:
        raise ValueError(f"leak must be in (0, 1], got {leak!r}")
    f = np.convolve(np.concatenate([[1.0], rate.f]), [1.0, -leak])[1:]
    return OutputErrorModel(rate.b, f, rate.nk, sample_time_s=rate.sample_time_s,
                            u_offset=rate.u_offset, y_offset=1.0)


def model_data(measurement: Measurement, command: np.ndarray, sample_time_s: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measured signals on the models' time base: command, pressure (bar) and slip.

    Sample k of the output is the mean of the sensor samples in ``[k Ts, (k+1) Ts)``, the
    interval over which command sample k is held.
    """
    factor = int(round(sample_time_s / measurement.sample_time_s))
    if factor < 1 or abs(factor * measurement.sample_time_s - sample_time_s) > 1e-9:
        raise ValueError("the model sample time must be a multiple of the sensor sample time")
    p = block_average(measurement.pressure_bar, factor)
    s = block_average(normalized_slip(measurement.speed_in_rad_s, measurement.speed_out_rad_s),
                      factor)
    n = min(p.size, s.size, np.asarray(command).size)
    return np.asarray(command, dtype=float)[:n], p[:n], s[:n]


class LearningController:
    """Reference-free learning controller: LP low level, learning laws and OE estimators.

    Parameters
    ----------
    config : ControllerConfig, optional

    Attributes
    ----------
    gamma, p1_bar : float
        Current piston-model gain and transition pressure.
    models : ModelSet or None
        Current models (None before :meth:`initialise`).
    """

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config or ControllerConfig()
        cfg = self.config
        self.optimizer = LowLevelOptimizer(cfg.low_level)
        self.gamma = float(cfg.gamma0)
        self.p1_bar = float(cfg.p1_0_bar)
        ts = cfg.low_level.sample_time_s
        # offsets: with a pressure command the inner loop makes p follow the command at DC
        # (no offset); with a current command the pressure models start at the valve's
        # dead-zone current (an offset estimated from the fill data is ill-conditioned:
        # the fill pulse saturates the valve). The slip model estimates its kiss point.
        offsets = {"filling_pressure": "fixed", "slip_pressure": "fixed", "slip": "input"}
        u0 = 0.0 if cfg.command_kind == "pressure" else cfg.valve_dead_zone_a
        # the slip is the integral of the clutch torque: its model is an integrator times a
        # second-order slip-rate model, and the estimator identifies the slip rate
        orders = {"filling_pressure": (cfg.nb, cfg.nf), "slip_pressure": (cfg.nb, cfg.nf),
                  "slip": (cfg.slip_nb, cfg.nf - 1)}
        # pressure models: a valve with its loop settles within ~0.1 s; a pole beyond
        # pressure_pole_radius (0.98: time constant 0.5 s) is an artefact of the fill data
        radius = {"filling_pressure": cfg.pressure_pole_radius,
                  "slip_pressure": cfg.pressure_pole_radius, "slip": 0.999}
        self.estimators = {
            name: BatchRecursiveOE(*orders[name], cfg.nk, sample_time_s=ts,
                                   forgetting=cfg.forgetting, passes=cfg.passes,
                                   offset=offsets[name],
                                   u_offset=None if name == "slip" else u0,
                                   stability_radius=radius[name])
            for name in ("filling_pressure", "slip_pressure", "slip")}
        self._feasible_estimators: dict | None = None
        self.last_feasible: LowLevelResult | None = None
        self._feasible_params: tuple[float, float] | None = None
        self._last_s1 = math.nan
        self._settled = False

    # -------------------------------------------------------------------------------
    @property
    def sample_time_s(self) -> float:
        """The models' and the command's sample time, s."""
        return self.config.low_level.sample_time_s

    @property
    def models(self) -> ModelSet | None:
        """The three current models, or None before the first estimate."""
        ms = [self.estimators[n].model for n in ("filling_pressure", "slip_pressure", "slip")]
        if any(m is None for m in ms):
            return None
        return ModelSet(ms[0], ms[1], integrate_slip_rate(ms[2], self.config.slip_leak))

    def slip_at_switch(self) -> float:
        """The slip the LP starts its slip phase from at K1* (its ``s_init``).

        The target s1* of eq. (3), or, with ``use_measured_s1``, the slip measured at K1* in
        the last optimized engagement when it lies within 0.05 of the target: p1 learning
        leaves s1 inside its dead band, and planning from where the slip really is keeps
        the whole predicted slip trajectory, and the deceleration before lock-up, on time.
        """
        target = self.config.laws.s1_target
        s1 = self._last_s1
        if self.config.use_measured_s1 and math.isfinite(s1) and abs(s1 - target) <= 0.05:
            return float(s1)
        return target

    def kiss_point_bar(self) -> float:
        """The clutch's kiss point (pressure at which the plates start to transmit torque),
        bar, as the slip model estimates it: its input offset, converted to bar through the
        filling-pressure model for a current command. NaN without models."""
        rate = self.estimators["slip"].model
        if rate is None:
            return math.nan
        u0 = float(rate.u_offset)
        if self.config.command_kind == "pressure":
            return u0
        fill = self.estimators["filling_pressure"].model
        if fill is None:
            return math.nan
        return float(fill.y_offset + fill.dc_gain * (u0 - fill.u_offset))

    def contact_pressure_bar(self) -> float | None:
        """Bound of the LP's pressure at the predicted contact, bar (None: no bound):
        the slip model's kiss point plus ``contact_pressure_margin_bar``, and at most p1
        less ``contact_below_p1_bar``."""
        margin = self.config.contact_pressure_margin_bar
        below = self.config.contact_below_p1_bar
        if margin is None and below is None:
            return None
        kiss = self.kiss_point_bar()
        if not math.isfinite(kiss):
            return None
        cap = math.inf if margin is None else kiss + margin
        if below is not None:
            cap = min(cap, self.p1_bar - below)
        return max(cap, self.config.low_level.p_lb_bar + 0.1)

    def piston_offset_bar(self) -> float:
        """Input offset of the piston model, bar (0: the paper's model).

        With ``holding_pressure_margin_bar``: the slip model's kiss point plus the margin,
        less the travel ``z_final / gamma`` (0 while there is no kiss-point estimate).
        """
        margin = self.config.holding_pressure_margin_bar
        if margin is None:
            return 0.0
        kiss = self.kiss_point_bar()
        if not math.isfinite(kiss):
            return 0.0
        return kiss + margin - self.config.low_level.z_final / self.gamma

    def holding_floor_bar(self) -> float:
        """Lowest 1/gamma (the piston model's holding pressure), bar.

        At the predicted contact (1d) holds the pressure at most (1 + eps / 2 pi f) / gamma;
        below the kiss point the real piston would stop short of the plates and creep in
        only when the pressure ramps up after K1 - N (a late, ill-detected contact that sends
        eq. (2) the wrong way). 1/gamma is therefore kept at or above the slip model's kiss
        point plus ``kiss_margin_bar``.
        """
        kiss = self.kiss_point_bar()
        if not math.isfinite(kiss):
            return math.nan
        ll = self.config.low_level
        factor = ll.z_final + ll.epsilon_per_s / (2.0 * math.pi * ll.piston_pole_hz)
        return (kiss + self.config.kiss_margin_bar) / factor

    def p1_reach_bar(self) -> float:
        """Largest p1 the command can produce, bar: the pressure bound, and for a pressure
        command its upper bound less 0.5 bar (p(K1) = p1 must be reachable with margin)."""
        ll = self.config.low_level
        reach = ll.p_ub_bar
        if self.config.command_kind == "pressure":
            reach = min(reach, ll.u_ub - 0.5)
        return reach

    def p1_sensitivity(self) -> float:
        """Fall of the slip at K1* per bar of p1 predicted by the current slip model, 1/bar.

        Over the N samples from contact to K1* the pressure ramps linearly to p1, so one bar
        more of p1 adds on average half a bar; the slip model's rate gain (change of slip
        per sample per command unit at steady state, B(1)/F'(1)) turns that into slip. For
        a current command the pressure models' DC gain (bar per A) converts units. NaN
        without a model.
        """
        rate = self.estimators["slip"].model
        if rate is None:
            return math.nan
        gain = -float(rate.dc_gain)  # slip fall per sample per command unit
        if self.config.command_kind == "current":
            fill = self.estimators["filling_pressure"].model
            bar_per_unit = float(fill.dc_gain) if fill is not None else math.nan
            gain = gain / bar_per_unit if bar_per_unit > 0 else math.nan
        n = self.config.low_level.n_contact
        return gain * n / 2.0

    def with_tail(self, command: np.ndarray, sync_index: int | None = None) -> np.ndarray:
        """Append the lock-up tail: ramp to the command's upper bound, then hold it.

        With ``sync_index`` (the sample from which the LP predicts the slip at zero) the LP
        command is cut ``tail_margin_s`` after it: past synchronisation the slip model no
        longer applies (the clutch sticks) and a transmission control unit ramps the
        pressure up to clamp the clutch, rather than holding the kiss point the model's
        integrator asks for to keep a zero slip.
        """
        cfg = self.config
        ts = self.sample_time_s
        top = cfg.low_level.u_ub if cfg.tail_level is None else cfg.tail_level
        if sync_index is not None:
            command = command[:self.lp_samples(command.size, sync_index)]
        top = max(top, float(command[-1]))  # never drop a clutch that may still slip
        n_ramp = max(int(math.ceil(max(top - command[-1], 0.0) / (cfg.tail_rate_per_s * ts))), 1)
        dwell = np.full(int(round(cfg.tail_dwell_s / ts)), command[-1])
        ramp = np.linspace(command[-1], top, n_ramp + 1)[1:]
        hold = np.full(int(round(cfg.tail_hold_s / ts)), top)
        return np.clip(np.concatenate([command, dwell, ramp, hold]), cfg.low_level.u_lb,
                       cfg.low_level.u_ub)

    def sync_index(self, result: LowLevelResult) -> int | None:
        """First sample from which the predicted slip stays below ``sync_cut_slip``."""
        if result.slip is None:
            return None
        s = np.nan_to_num(result.slip, nan=1.0)
        above = np.flatnonzero(s > self.config.sync_cut_slip)
        if above.size == 0:
            return 0
        k = int(above[-1]) + 1
        return k if k < s.size else None

    def lp_samples(self, horizon: int, sync_index: int | None) -> int:
        """LP command samples applied before the tail (cut after predicted sync)."""
        if sync_index is None:
            return horizon
        cut = sync_index + int(round(self.config.tail_margin_s / self.sample_time_s))
        return max(min(cut, horizon), 1)

    # -------------------------------------------------------------------------------
    def feedforward_plan(self) -> Plan:
        """The first engagement: the plain fill pulse and ramp."""
        cfg = self.config
        cmd = np.clip(cfg.feedforward.command(self.sample_time_s), cfg.low_level.u_lb,
                      cfg.low_level.u_ub)
        return Plan(result=None, used=None, command=cmd)

    def _solve(self) -> LowLevelResult:
        """One low-level solve with the current models, gamma and p1.

        The contact-pressure bound is a preference: if the LP has no feasible K1 with it
        (the pressure models may not fall from the holding pressure 1/gamma to it within
        one sample) the plan is made without it.
        """
        args = dict(s_init=self.slip_at_switch(), piston_offset=self.piston_offset_bar())
        cap = self.contact_pressure_bar()
        res = self.optimizer.solve(self.models, self.gamma, self.p1_bar, **args,
                                   p_contact_max_bar=cap)
        if not res.ok and cap is not None:
            log.info("low level: %s with the contact-pressure bound %.2f bar; solved "
                     "without it", res.status, cap)
            res = self.optimizer.solve(self.models, self.gamma, self.p1_bar, **args)
        return res

    def plan(self) -> Plan:
        """Optimize the next command (bisection over K1, one LP per candidate).

        If the LP has no answer (no feasible K1, solver failure, refused model) the last
        feasible command is reused and the fact logged; before any feasible answer the
        feed-forward command is used.
        """
        if self.models is None:
            raise RuntimeError("initialise() the models with a feed-forward engagement first")
        res = self._solve()
        if not res.ok and self._feasible_params is not None \
                and self._feasible_params != (self.gamma, self.p1_bar):
            # the learning laws moved gamma or p1 where the LP has no answer (e.g. a p1 the
            # command cannot reach): go back to the last values that had one
            log.warning("low level: %s (%s) with gamma=%.4g, p1=%.3g bar; reverting to the "
                        "last feasible gamma=%.4g, p1=%.3g bar", res.status, res.message,
                        self.gamma, self.p1_bar, *self._feasible_params)
            self.gamma, self.p1_bar = self._feasible_params
            res = self._solve()
        if not res.ok and self._feasible_estimators is not None:
            # the re-estimated models make the LP infeasible: go back to the models of the
            # last feasible plan (the estimators with their covariances) and log it
            log.warning("low level: %s with the re-estimated models; reverting to the models "
                        "of the last feasible plan", res.status)
            self.estimators = copy.deepcopy(self._feasible_estimators)
            res = self._solve()
        if res.ok:
            self.last_feasible = res
            self._feasible_params = (self.gamma, self.p1_bar)
            self._feasible_estimators = copy.deepcopy(self.estimators)
            sync = self.sync_index(res)
            return Plan(result=res, used=res, command=self.with_tail(res.command, sync),
                        lp_samples=self.lp_samples(res.horizon, sync))
        if self.last_feasible is not None:
            log.warning("low level: %s (%s); keeping the last feasible command (K1*=%s)",
                        res.status, res.message, self.last_feasible.k1)
            last = self.last_feasible
            sync = self.sync_index(last)
            return Plan(result=res, used=last, command=self.with_tail(last.command, sync),
                        fallback=True, lp_samples=self.lp_samples(last.horizon, sync))
        log.warning("low level: %s (%s) and no feasible command yet; repeating the "
                    "feed-forward engagement", res.status, res.message)
        ff = self.feedforward_plan()
        return Plan(result=res, used=None, command=ff.command, fallback=True)

    # -------------------------------------------------------------------------------
    def learn(self, plan: Plan, measurement: Measurement) -> LearnReport:
        """High level after one engagement: detect, learn gamma and p1, re-estimate models.

        Parameters
        ----------
        plan : Plan
            The plan whose command was applied.
        measurement : Measurement
            What the sensors saw (nothing else reaches the controller).
        """
        import time

        cfg = self.config
        ts = self.sample_time_s
        u, p, s = model_data(measurement, plan.command, ts)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(s))):
            log.warning("measurement has NaN samples: models and learning laws left unchanged")
            return self._report(plan, math.nan, math.nan, math.nan, math.nan, 0.0,
                                {"all": "refused: NaN in the measurement"})
        t_start = detect_contact(measurement.t, measurement.speed_in_rad_s,
                                 measurement.speed_out_rad_s)
        used = plan.used
        n_contact = cfg.low_level.n_contact
        if used is not None:
            k1 = int(used.k1)
            s1 = slip_at(measurement.t, measurement.slip, k1 * ts)
        else:
            k1 = None
            s1 = math.nan
        # prediction fits before the update (the LP's predictions used this very command)
        pressure_fit = slip_fit = math.nan
        if used is not None:
            # only where the LP's command was applied (not the lock-up tail)
            kk = min(plan.lp_samples, used.pressure_bar.size, p.size)
            pressure_fit = float(nrmse_fit(p[:kk], used.pressure_bar[:kk]))
            end = lockup_index(s[:kk], k1) or kk
            if end - k1 > 3:
                slip_fit = float(nrmse_fit(s[k1:end], used.slip[k1:end]))
        # learning laws (only from an optimized engagement: they need t*_start and K1*)
        gamma_before, p1_before = self.gamma, self.p1_bar
        widen = self.band_factor()
        laws = cfg.laws if widen == 1.0 else replace(
            cfg.laws, dead_band=min(cfg.laws.dead_band * widen, 0.9))
        kept = self._as_predicted(plan, measurement, widen)
        if used is not None and not plan.fallback:
            if kept is None:  # an engagement as predicted leaves the LP's data as they were
                self._last_s1 = s1
            timing = contact_timing_error(used.t_start_pred_s, t_start, laws)
            inv = update_inverse_gamma(1.0 / self.gamma, used.t_start_pred_s, t_start, laws)
            floor = self.holding_floor_bar() if cfg.holding_pressure_margin_bar is None \
                else math.nan  # the preloaded model holds at the kiss point whatever gamma
            if math.isfinite(floor) and inv < floor:
                log.info("1/gamma %.3f bar below the kiss-point floor %.3f bar: clipped",
                         inv, floor)
                inv = floor
            self.gamma = 1.0 / inv
            p1 = update_p1(self.p1_bar, s1, laws, timing, self.p1_sensitivity())
            self.p1_bar = min(p1, self.p1_reach_bar())
        # settled: the models kept and gamma and p1 (almost) unchanged; the next engagement
        # is then judged with the wider bands (settled_band_factor) until an error leaves them
        settled = (kept is not None and used is not None and not plan.fallback
                   and abs(self.gamma / gamma_before - 1.0) <= SETTLED_STEP
                   and abs(self.p1_bar / p1_before - 1.0) <= SETTLED_STEP)
        was_settled = self.band_factor() > 1.0
        if cfg.settled_band_factor is not None and settled != was_settled:
            if settled:
                log.info("settled: the next engagement is judged with the dead bands x%g",
                         cfg.settled_band_factor)
            else:
                log.info("no longer settled: normal dead bands")
        self._settled = settled
        # re-estimate the three models on their segments (unless it went as predicted)
        t0 = time.perf_counter()
        if kept is not None:
            log.info("models kept: %s", kept)
            updates = {"all": f"kept: {kept}"}
        else:
            updates = self._estimate(u, p, s, k1, t_start, n_contact)
        est_time = time.perf_counter() - t0
        return self._report(plan, t_start, s1, pressure_fit, slip_fit, est_time, updates,
                            gamma_before=gamma_before, p1_before=p1_before)

    def initialise(self, plan: Plan, measurement: Measurement) -> LearnReport:
        """First models from the feed-forward engagement (same as :meth:`learn`)."""
        return self.learn(plan, measurement)

    def band_factor(self) -> float:
        """Factor on the model and learning-law dead bands for the next engagement: 1, or
        ``settled_band_factor`` once the last engagement left everything unchanged."""
        f = self.config.settled_band_factor
        return float(f) if f is not None and getattr(self, "_settled", False) else 1.0

    def _as_predicted(self, plan: Plan, measurement: Measurement,
                      widen: float = 1.0) -> str | None:
        """Why the models need no update after this engagement (None: they do).

        See ``ControllerConfig.model_dead_band_s``: the measured and the predicted
        crossing of ``sync_cut_slip`` within the dead band. (The contact timing is eq.
        (2)'s business: gamma learns it whatever the models do.)
        """
        cfg = self.config
        band = cfg.model_dead_band_s
        used = plan.used
        if band is not None:
            band = band * widen
        if band is None or used is None or plan.fallback or used.slip is None:
            return None
        level = cfg.sync_cut_slip
        t_pred = crossing_time(np.arange(used.slip.size) * self.sample_time_s, used.slip,
                               level, after_s=used.k1 * self.sample_time_s)
        t_meas = crossing_time(measurement.t, measurement.slip, level,
                               after_s=used.k1 * self.sample_time_s)
        if not (math.isfinite(t_pred) and math.isfinite(t_meas)):
            return None
        err = t_meas - t_pred
        if abs(err) > band:
            return None
        return (f"slip {level:g} crossed {1e3 * err:+.0f} ms from the prediction "
                f"(dead band {1e3 * band:.0f} ms)")

    # -------------------------------------------------------------------------------
    def _estimate(self, u, p, s, k1, t_start, n_contact) -> dict[str, str]:
        ts = self.sample_time_s
        n = u.size
        k_contact = None if not math.isfinite(t_start) else int(round(t_start / ts))
        if k1 is None:
            if k_contact is None:
                return {"all": "refused: no contact detected in the feed-forward engagement"}
            switch = k_contact + n_contact
        else:
            switch = k1
            if k_contact is not None and k_contact >= k1:
                # the piston touched after the planned switch: the slip phase starts later
                switch = k_contact + 2
        n_past = max(self.config.nf, self.config.nb + self.config.nk - 1)
        if not n_past <= switch < n - 5:
            return {"all": f"refused: switch index {switch} outside the record"}
        # the segments end at lock-up: a stuck clutch is outside the slip model
        seg = split_engagement(u, p, s, switch_index=switch, nb=self.config.nb,
                               nf=self.config.nf, nk=self.config.nk, lockup_margin=0)
        out = {}
        for name in ("filling_pressure", "slip_pressure", "slip"):
            sg = getattr(seg, name)
            est = self.estimators[name]
            y, kwargs = sg.y, sg.update_kwargs()
            if name == "slip":  # the estimator sees the slip rate (per sample)
                past = np.atleast_1d(np.asarray(sg.y_past, dtype=float))
                y = np.diff(np.concatenate([past[-1:], sg.y]))
                kwargs["y_past"] = np.diff(past) if past.size > 1 else 0.0
                n_u = est.nb + est.nk - 1
                up = np.atleast_1d(np.asarray(kwargs["u_past"], dtype=float))
                kwargs["u_past"] = up[up.size - n_u:] if n_u > 0 else None
            try:
                est.update(sg.u, y, **kwargs)
                rep = est.last_report
                out[name] = (f"{'accepted' if rep.accepted else 'kept'}: fit "
                             f"{rep.fit_before_pct:.1f} -> {rep.fit_after_pct:.1f} % "
                             f"({rep.reason})")
            except ValueError as exc:
                log.warning("%s model not updated: %s", name, exc)
                out[name] = f"refused: {exc}"
        return out

    def _report(self, plan, t_start, s1, pfit, sfit, est_time, updates, *,
                gamma_before=None, p1_before=None) -> LearnReport:
        return LearnReport(
            t_start_s=t_start, t_start_pred_s=plan.t_start_pred_s, s1=s1, k1=plan.k1,
            gamma_before=self.gamma if gamma_before is None else gamma_before, gamma=self.gamma,
            p1_before_bar=self.p1_bar if p1_before is None else p1_before, p1_bar=self.p1_bar,
            pressure_fit_pct=pfit, slip_fit_pct=sfit, estimation_time_s=est_time,
            model_updates=updates)

    # -------------------------------------------------------------------------------
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        # the optimizer's compiled problems and HiGHS models are caches: rebuilt on load
        state["optimizer"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.optimizer = LowLevelOptimizer(self.config.low_level)

    def copy(self) -> LearningController:
        """A deep copy (the optimizer caches are rebuilt)."""
        return copy.deepcopy(self)
