"""The learning controller's configuration: the paper's settings and typed extension blocks.

``ControllerConfig()`` is the core paper's controller for a current command and nothing more:
its LP (:class:`~ilc.lowlevel.spec.LPSpec`), its laws (:class:`~ilc.laws.LearningLaws`), its
models (:class:`Estimation`: third order, batch recursive output error) and a feed-forward
first engagement. Every extension is a frozen dataclass in a field of its own, None when off;
:mod:`ilc.presets` puts together the controller that ships. Units: command units are A for a
current command and bar for a pressure command; pressures in bar, times in s.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import types
import typing
from dataclasses import dataclass
from typing import Any

import numpy as np

from ilc.laws import LearningLaws, P1StepScaling, SignChangeDecay
from ilc.lowlevel.spec import LPSpec, SolverOptions
from ilc.lowlevel.spec import _check as _need
from ilc.lowlevel.spec import _number as _finite
from plant.interface import COMMAND_KINDS

log = logging.getLogger("ilc")


def _positive(obj: object, *names: str, strict: bool = True) -> None:
    for n in names:
        v = getattr(obj, n)
        _need(obj, n, _finite(v) and (v > 0 if strict else v >= 0),
              "a number > 0" if strict else "a number >= 0")


FEEDFORWARD_MAX_S = 60.0
"""Longest feed-forward profile, s (an engagement lasts about 1-2 s)."""


@dataclass(frozen=True)
class FeedforwardProfile:
    """The plain command of the first (identification) engagement.

    ``segments`` are ``(start_level, end_level, duration_s)``, each a linear ramp (a step
    when the levels are equal), in command units. The default, in A, is what a calibration
    engineer starts from: a fill pulse, a hold near the kiss point, two pressure steps (they
    make the slip's integrating behaviour and its kiss point identifiable), a ramp, and full
    command to clamp the clutch.
    """

    segments: tuple[tuple[float, float, float], ...] = (
        (1.2, 1.2, 0.08), (0.36, 0.36, 0.15), (0.45, 0.45, 0.25), (0.55, 0.55, 0.25),
        (0.55, 0.75, 0.5), (1.2, 1.2, 0.3))

    def __post_init__(self) -> None:
        try:
            segs = tuple(tuple(float(v) for v in s) for s in self.segments)
        except (TypeError, ValueError):
            raise ValueError("FeedforwardProfile.segments must be (start, end, duration_s) "
                             f"numbers, got {self.segments!r}") from None
        if not segs or any(len(s) != 3 or s[2] < 0 or not all(math.isfinite(v) for v in s)
                           for s in segs):
            raise ValueError("FeedforwardProfile.segments must be (start, end, duration_s "
                             f">= 0) triples, got {self.segments!r}")
        total = sum(s[2] for s in segs)
        if not 0.0 < total <= FEEDFORWARD_MAX_S:
            raise ValueError(f"FeedforwardProfile lasts {total:g} s; it must last more than 0 "
                             f"and at most {FEEDFORWARD_MAX_S:g} s")
        object.__setattr__(self, "segments", segs)

    def command(self, sample_time_s: float) -> np.ndarray:
        """The profile sampled at ``sample_time_s``, command units (at least one sample)."""
        if not (math.isfinite(sample_time_s) and sample_time_s > 0):
            raise ValueError(f"sample_time_s must be a positive number, got {sample_time_s!r}")
        parts = []
        for a, b, d in self.segments:
            n = int(round(d / sample_time_s))
            parts.append(np.linspace(a, b, n) if a != b else np.full(n, a))
        out = np.concatenate(parts)
        if out.size == 0:
            raise ValueError(f"the profile is shorter than one sample of {sample_time_s:g} s")
        return out

    def steps_end_s(self) -> float:
        """End of the profile's leading constant segments (fill pulse, hold and pressure
        steps, before its first ramp), s: a first contact after it leaves the kiss point
        unidentifiable from this engagement."""
        end = 0.0
        for a, b, d in self.segments:
            if a != b:
                break
            end += d
        return end


@dataclass(frozen=True)
class Estimation:
    """The three models and their batch recursive output-error estimation (paper IV).

    ``nb, nf, nk``: numerator length, order and delay of every model (third order, the same
    small delay); ``forgetting``: per-batch forgetting factor; ``passes``: parameter updates
    per batch.
    """

    nb: int = 3
    nf: int = 3
    nk: int = 1
    forgetting: float = 0.9
    passes: int = 30

    def __post_init__(self) -> None:
        # upper bounds: far beyond what a clutch model needs, short of a configuration that
        # allocates gigabytes (nb = 100000) or plans for minutes
        for name, low, high in (("nb", 1, 20), ("nf", 1, 20), ("nk", 0, 50),
                                ("passes", 1, 1000)):
            v = getattr(self, name)
            _need(self, name, isinstance(v, int) and not isinstance(v, bool)
                  and low <= v <= high, f"an integer in [{low}, {high}]")
        _need(self, "forgetting", _finite(self.forgetting) and 0 < self.forgetting <= 1,
              "in (0, 1]")


# ---------------------------------------------------------------------------------------------
# extension blocks
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ValveDeadZone:
    """Pressure models of a current command start at the valve's dead-zone current, A.

    An input offset estimated from the fill data is ill-conditioned (the fill pulse
    saturates the valve); the dead zone comes from the valve's data sheet or EOL test.
    """

    current_a: float = 0.14

    def __post_init__(self) -> None:
        _positive(self, "current_a", strict=False)


@dataclass(frozen=True)
class SlipIntegrator:
    """The slip model is an integrator times an identified slip-rate model.

    The slip is the integral of the clutch torque; a generic third-order fit was non-physical
    and the LP exploited it. The rate model has ``nb`` numerator coefficients (1: more
    pressure can only make the slip fall faster) and ``nf - 1`` poles; the integrator's pole
    is ``leak``, just inside the unit circle (the LP accepts only strictly stable models).
    """

    nb: int = 1
    leak: float = 0.9999

    def __post_init__(self) -> None:
        _need(self, "nb", isinstance(self.nb, int) and not isinstance(self.nb, bool)
              and 1 <= self.nb <= 20, "an integer in [1, 20]")
        _need(self, "leak", _finite(self.leak) and 0 < self.leak < 1, "in (0, 1)")


@dataclass(frozen=True)
class PressurePoleLimit:
    """Largest pole modulus of the two pressure models (0.98 at 10 ms: 0.5 s).

    A valve with its loop settles within about 0.1 s; a slower pole is an artefact of the
    fill data.
    """

    radius: float = 0.98

    def __post_init__(self) -> None:
        _need(self, "radius", _finite(self.radius) and 0 < self.radius < 1, "in (0, 1)")


TAIL_PART_MAX_S = 10.0
"""Longest dwell, hold, margin and ramp of the lock-up tail, s."""


@dataclass(frozen=True)
class LockupTail:
    """After the predicted synchronisation, dwell, then ramp up to clamp the clutch.

    ``margin_s`` after the predicted slip stays below ``sync_slip`` the LP command is cut;
    it dwells ``dwell_s`` at its last value, ramps at ``rate_per_s`` (command units per s) to
    ``level`` (None: the upper bound u_ub; never below the last command) and holds it
    ``hold_s``. Past synchronisation the slip model no longer applies and a TCU ramps the
    pressure to clamp; the rate bounds the jerk on a slip not quite closed.
    """

    rate_per_s: float = 1.5
    dwell_s: float = 0.08
    hold_s: float = 0.2
    margin_s: float = 0.02
    level: float | None = None
    sync_slip: float = 0.03

    def __post_init__(self) -> None:
        _positive(self, "rate_per_s", "sync_slip")
        _positive(self, "dwell_s", "hold_s", "margin_s", strict=False)
        for n in ("dwell_s", "hold_s", "margin_s"):  # a dwell of 1e9 s: 745 GiB of command
            _need(self, n, getattr(self, n) <= TAIL_PART_MAX_S,
                  f"at most {TAIL_PART_MAX_S:g} s (an engagement lasts about 1-2 s)")
        _need(self, "level", self.level is None or _finite(self.level), "a number or None")


@dataclass(frozen=True)
class KissFloor:
    """The holding pressure the piston model arrives with (``LPSpec.holding_factor``/gamma)
    stays at least ``margin_bar`` above the slip model's kiss point.

    Below the kiss point the real piston would stop short of the plates and creep in only
    when the pressure ramps up after K1-N: a late, ill-detected contact that sends eq. (2)
    the wrong way. Needs a pressure-driven piston model.
    """

    margin_bar: float = 0.5

    def __post_init__(self) -> None:
        _need(self, "margin_bar", _finite(self.margin_bar), "a finite number")


@dataclass(frozen=True)
class MeasuredS1:
    """The LP starts its slip phase from the slip measured at K1* last time.

    Used when it lies within ``window`` of the target s1*: p1 learning leaves s1 inside its
    dead band, and planning from where the slip really is keeps the predicted slip, and the
    deceleration before lock-up, on time.
    """

    window: float = 0.05

    def __post_init__(self) -> None:
        _positive(self, "window")


@dataclass(frozen=True)
class ContactShaping:
    """Bound on the LP's pressure at the predicted contact K1-N, bar.

    At most the slip model's kiss point plus ``kiss_margin_bar`` and at most p1 less
    ``below_p1_bar`` (either None: that part off). The paper's piston model has no spring
    preload, so it holds about 1.5 bar above the real kiss point; there the stroking flow
    stops at once when the piston touches, the chamber pressure jumps and the torque steps.
    The bound is a preference: where the LP has no feasible K1 with it, it plans without.
    """

    kiss_margin_bar: float | None = 1.0
    below_p1_bar: float | None = 0.6

    def __post_init__(self) -> None:
        _need(self, "kiss_margin_bar", self.kiss_margin_bar is None
              or _finite(self.kiss_margin_bar), "a number or None")
        _need(self, "below_p1_bar", self.below_p1_bar is None
              or (_finite(self.below_p1_bar) and self.below_p1_bar >= 0),
              "a number >= 0 or None")


@dataclass(frozen=True)
class ModelDeadBand:
    """Keep the models after an engagement that went as predicted.

    When the measured slip crosses ``slip_level`` within ``band_s`` of the predicted
    crossing, the three models (and the LP's measured start slip) are kept, so the next plan
    changes only by what gamma and p1 learn. Small model changes otherwise re-plan the
    low-torque final approach and cost 2-5 % of engagement time each time.
    """

    band_s: float = 0.03
    slip_level: float = 0.03

    def __post_init__(self) -> None:
        _positive(self, "band_s", "slip_level")


@dataclass(frozen=True)
class SettledBands:
    """Hysteresis on learning: once settled, judge with dead bands times ``factor``.

    Settled: the last engagement kept the models (:class:`ModelDeadBand`) and moved gamma
    and p1 by less than ``step`` (relative). The model dead band and the laws' dead band are
    then widened by ``factor`` until an error leaves them; the same command replayed gives
    engagement times a few ms apart, so a settled plan is worth keeping.
    """

    factor: float = 2.0
    step: float = 0.005

    def __post_init__(self) -> None:
        _need(self, "factor", _finite(self.factor) and self.factor >= 1, "a number >= 1")
        _positive(self, "step")


@dataclass(frozen=True)
class UpdateGate:
    """Refuse a model update whose new model still fits its own batch below ``min_fit_pct``.

    The estimator already keeps the previous model where the new one would fit the batch
    worse; a model that, fitted to the batch, explains it worse than its mean (NRMSE fit
    below 0 %) says the batch is not what the model structure describes: a faulty sensor,
    a fault the plausibility layer missed. Refusals are logged and counted.

    ``restart_after`` (an extension; None: off): where the gate has refused a model in that
    many engagements in a row and each time the current model fitted the batch below the
    floor too, it is the model, not the data, that is wrong (the plant changed: a heavier
    load, another oil); the model is then re-identified from the last engagement alone, as
    from the first one, and taken where that fit reaches ``restart_fit_pct`` and the floor
    (one engagement must explain itself well to replace the memory; the filling-pressure
    model, which fits 25-55 % at best, rarely does). Why: updates weighted by the old
    model's memory cannot leave it, and a gate that refuses them for good leaves the plans
    those of the old plant (docs/design-notes.md, "A model the plant has left").
    """

    min_fit_pct: float = 0.0
    restart_after: int | None = 2
    restart_fit_pct: float = 50.0

    def __post_init__(self) -> None:
        _need(self, "min_fit_pct", _finite(self.min_fit_pct) and self.min_fit_pct < 100,
              "a number below 100")
        _need(self, "restart_after", self.restart_after is None
              or (isinstance(self.restart_after, int) and not isinstance(self.restart_after, bool)
                  and self.restart_after >= 1), "an integer >= 1 or None")
        _need(self, "restart_fit_pct", _finite(self.restart_fit_pct)
              and self.restart_fit_pct < 100, "a number below 100")


@dataclass(frozen=True)
class JerkGuard:
    """The LP's design margin removed where the sensors can watch the jerk.

    The LP plans the slip phase at ``lp.sddot_max_per_s2`` (8 /s^2 in the default, 2/3 of
    the comfort limit: a margin for what the linear models do not predict) and ramps the
    pressure from contact over ``lp.n_contact`` samples. Where the speed sensors show the
    output jerk well (not period-timed: a tooth wheel smears the jerk at contact), the plan
    starts instead at ``start_fraction`` of the comfort limit, with N the ramp that spends
    the same budget (:func:`~ilc.lowlevel.spec.ramp_samples`), and each phase backs off where
    the measurement says it must: after an engagement near plan (contact within
    ``sigma_s / 2`` of the prediction, no more than ``varsigma / 2`` of extra slip drop at
    K1*), a measured jerk ``r`` (over the limit) above ``jerk_fraction`` from contact to K1*
    lengthens N to the ramp that would have given 0.9 (the ramp's jerk falls with 1/N^2:
    ``ceil(N sqrt(r / 0.9))``, at least one sample), and one from K1* to slip 0.1 lowers the
    slip-acceleration bound to ``0.9 / r`` of itself (at least by ``sddot_step``); neither
    below the LP's own numbers, neither ever forward again (so they cannot chatter). Without
    a usable measurement the plan is the LP's, as without the guard.
    """

    start_fraction: float = 1.0
    jerk_fraction: float = 0.95
    sddot_step: float = 0.1

    def __post_init__(self) -> None:
        for name in ("start_fraction", "jerk_fraction"):
            _need(self, name, _finite(getattr(self, name))
                  and 0.0 < getattr(self, name) <= 1.0, "in (0, 1]")
        _need(self, "sddot_step", _finite(self.sddot_step) and 0.0 < self.sddot_step < 1.0,
              "in (0, 1)")


@dataclass(frozen=True)
class DrivelineCheck:
    """Watch the measured slip for a driveline mode: a diagnostic, the plan is unchanged.

    Beside the slip model, a slip-rate model with ``nb`` numerator coefficients and
    ``n_poles`` poles (the rigid pressure-to-torque lag and the pair of a shaft between the
    clutch hub and the load) is fitted to the same slip segments. A pair of its poles with a
    damping ratio below ``max_damping_ratio`` and a frequency within ``band_hz`` is the
    driveline's first mode with the clutch slipping, and the controller says so once
    (a warning, ``summary.json``'s ``driveline_mode_hz``). Why: on such a driveline the
    speed sensor reads the hub, which rings at that mode; the slip model (one numerator
    coefficient, two poles) then spends its poles on the ringing and its kiss point on the
    rest, and the LP's comfort rows bound the hub's slip, not the load's. First modes of
    drivelines lie at 5-20 Hz with damping ratios 0.05-0.2; the pressure-to-torque path of a
    rigid bench fits as a pair damped at 0.34 or more (docs/design-notes.md, "A driveline
    mode in the measured slip").
    """

    nb: int = 3
    n_poles: int = 3
    max_damping_ratio: float = 0.3
    band_hz: tuple[float, float] = (2.0, 25.0)

    def __post_init__(self) -> None:
        for name, low in (("nb", 1), ("n_poles", 2)):
            v = getattr(self, name)
            _need(self, name, isinstance(v, int) and not isinstance(v, bool)
                  and low <= v <= 20, f"an integer in [{low}, 20]")
        _need(self, "max_damping_ratio", _finite(self.max_damping_ratio)
              and 0.0 < self.max_damping_ratio < 1.0, "in (0, 1)")
        band = self.band_hz
        ok = (isinstance(band, tuple | list) and len(band) == 2
              and all(_finite(v) for v in band) and 0.0 < band[0] < band[1])
        _need(self, "band_hz", ok, "two frequencies 0 < low < high, Hz")
        if ok:
            object.__setattr__(self, "band_hz", (float(band[0]), float(band[1])))


_EXTENSIONS = {"valve_dead_zone": ValveDeadZone, "slip_integrator": SlipIntegrator,
               "pressure_poles": PressurePoleLimit, "tail": LockupTail,
               "kiss_floor": KissFloor, "measured_s1": MeasuredS1, "contact": ContactShaping,
               "p1_step": P1StepScaling, "model_dead_band": ModelDeadBand,
               "settled": SettledBands, "update_gate": UpdateGate, "jerk_guard": JerkGuard,
               "gamma_decay": SignChangeDecay, "driveline_check": DrivelineCheck}


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the learning controller is configured with.

    Attributes
    ----------
    command_kind : {"current", "pressure"}
        What the LP optimises: the valve current (A) or, with an inner pressure loop on the
        bench, the pressure command (bar).
    lp : LPSpec
        The low-level LP.
    solver : SolverOptions
        How its LPs are solved.
    laws : LearningLaws
        Gains of eqs. (2) and (3).
    estimation : Estimation
        Model orders and estimator settings.
    feedforward : FeedforwardProfile
        The first engagement's command.
    comfort_sddot_max_per_s2 : float
        The comfort specification, 1/s^2: an output jerk of ``input speed x`` this (600
        rad/s^3 at 50 rad/s for 12). The LP's own bound ``lp.sddot_max_per_s2`` may be lower
        (a design margin).
    gamma0 : float
        Initial piston-model gain, 1 per unit of its input (bar or command units).
    p1_0_bar : float
        Initial transition pressure, bar.
    valve_dead_zone, slip_integrator, pressure_poles, tail, kiss_floor, measured_s1, contact,
    p1_step, model_dead_band, settled, update_gate, jerk_guard, gamma_decay,
    driveline_check
        Extension blocks (see their classes); None: off.
    """

    command_kind: str = "current"
    lp: LPSpec = LPSpec()
    solver: SolverOptions = SolverOptions()
    laws: LearningLaws = LearningLaws()
    estimation: Estimation = Estimation()
    feedforward: FeedforwardProfile = FeedforwardProfile()
    comfort_sddot_max_per_s2: float = 12.0
    gamma0: float = 1.0 / 0.55
    p1_0_bar: float = 6.0
    valve_dead_zone: ValveDeadZone | None = None
    slip_integrator: SlipIntegrator | None = None
    pressure_poles: PressurePoleLimit | None = None
    tail: LockupTail | None = None
    kiss_floor: KissFloor | None = None
    measured_s1: MeasuredS1 | None = None
    contact: ContactShaping | None = None
    p1_step: P1StepScaling | None = None
    model_dead_band: ModelDeadBand | None = None
    settled: SettledBands | None = None
    update_gate: UpdateGate | None = None
    jerk_guard: JerkGuard | None = None
    gamma_decay: SignChangeDecay | None = None
    driveline_check: DrivelineCheck | None = None

    def __post_init__(self) -> None:
        if self.command_kind not in COMMAND_KINDS:
            raise ValueError(f"ControllerConfig.command_kind must be one of {COMMAND_KINDS}, "
                             f"got {self.command_kind!r}")
        for name, cls in (("lp", LPSpec), ("solver", SolverOptions), ("laws", LearningLaws),
                          ("estimation", Estimation), ("feedforward", FeedforwardProfile),
                          *_EXTENSIONS.items()):
            v = getattr(self, name)
            if not (isinstance(v, cls) or (name in _EXTENSIONS and v is None)):
                raise ValueError(f"ControllerConfig.{name} must be a {cls.__name__}"
                                 f"{' or None' if name in _EXTENSIONS else ''}, got {v!r}")
        _positive(self, "gamma0", "comfort_sddot_max_per_s2")
        _need(self, "p1_0_bar", _finite(self.p1_0_bar)
              and self.lp.p_lb_bar <= self.p1_0_bar <= self.lp.p_ub_bar,
              f"within the pressure bounds [{self.lp.p_lb_bar}, {self.lp.p_ub_bar}] bar")
        lo, hi = self.laws.p1_bounds_bar
        if not (self.lp.p_lb_bar <= lo and hi <= self.lp.p_ub_bar):
            raise ValueError(f"LearningLaws.p1_bounds_bar {self.laws.p1_bounds_bar} must lie "
                             f"within the LP's pressure bounds [{self.lp.p_lb_bar}, "
                             f"{self.lp.p_ub_bar}] bar (the LP refuses a p1 outside them)")
        if not lo <= self.p1_0_bar <= hi:
            raise ValueError(f"ControllerConfig.p1_0_bar = {self.p1_0_bar} must lie within "
                             f"LearningLaws.p1_bounds_bar {self.laws.p1_bounds_bar}")
        g_lo, g_hi = self.laws.inverse_gamma_bounds
        if not g_lo <= 1.0 / self.gamma0 <= g_hi:
            raise ValueError(f"1 / ControllerConfig.gamma0 = {1.0 / self.gamma0:.4g} must lie "
                             f"within LearningLaws.inverse_gamma_bounds "
                             f"{self.laws.inverse_gamma_bounds}")
        if self.tail is not None and self.tail.level is not None \
                and not self.lp.u_lb < self.tail.level <= self.lp.u_ub:
            raise ValueError(f"LockupTail.level must be in (u_lb, u_ub] = ({self.lp.u_lb}, "
                             f"{self.lp.u_ub}], got {self.tail.level!r}")
        if self.tail is not None:
            ramp_s = (self.lp.u_ub - self.lp.u_lb) / self.tail.rate_per_s
            if not ramp_s <= TAIL_PART_MAX_S:
                raise ValueError(f"LockupTail.rate_per_s = {self.tail.rate_per_s:g} ramps "
                                 f"from u_lb to u_ub in {ramp_s:.3g} s; at most "
                                 f"{TAIL_PART_MAX_S:g} s: a rate of at least "
                                 f"{(self.lp.u_ub - self.lp.u_lb) / TAIL_PART_MAX_S:.3g} "
                                 f"command units per s")
        try:
            self.feedforward.command(self.lp.sample_time_s)
        except ValueError:  # no segment lasts half a sample
            longest = max((d for _, _, d in self.feedforward.segments), default=0.0)
            raise ValueError(f"lp.sample_time_s = {self.lp.sample_time_s:g} s is at least "
                             f"twice the feed-forward profile's longest segment "
                             f"({longest:g} s): the first engagement would have no "
                             "sample") from None
        if self.lp.sddot_max_per_s2 > self.comfort_sddot_max_per_s2:
            log.warning("the LP's slip-acceleration bound lp.sddot_max_per_s2 = %g /s^2 lies "
                        "above the comfort limit comfort_sddot_max_per_s2 = %g /s^2: the LP "
                        "may plan engagements over the jerk limit the campaign judges by",
                        self.lp.sddot_max_per_s2, self.comfort_sddot_max_per_s2)
        if self.settled is not None and self.model_dead_band is None:
            raise ValueError("SettledBands needs ModelDeadBand (settled means the models "
                             "were kept)")
        if self.kiss_floor is not None and self.lp.pressure_piston is None:
            raise ValueError("KissFloor needs a pressure-driven piston model "
                             "(lp.pressure_piston)")
        if self.slip_integrator is not None and self.estimation.nf < 2:
            raise ValueError("SlipIntegrator needs estimation.nf >= 2 (the rate model has "
                             "nf - 1 poles)")

    @property
    def sample_time_s(self) -> float:
        """The models' and the command's sample time, s."""
        return self.lp.sample_time_s

    def extensions(self) -> dict[str, object]:
        """Every extension block that is on (controller and LP), by field name."""
        out = {n: getattr(self, n) for n in _EXTENSIONS if getattr(self, n) is not None}
        out.update({f"lp.{k}": v for k, v in self.lp.extensions().items()})
        return out

    def replace(self, **changes) -> ControllerConfig:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)


# ---------------------------------------------------------------------------------------------
# plain dicts (checkpoints, provenance)
# ---------------------------------------------------------------------------------------------
def to_dict(obj: Any) -> dict[str, Any]:
    """A configuration dataclass as a JSON-safe dict (nested tables, tuples as lists)."""
    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        return v
    return plain(obj)


def _block_type(tp: Any) -> tuple[type | None, bool]:
    """``(dataclass type or None, None allowed)`` of a field's type."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1 and dataclasses.is_dataclass(inner[0]):
            return inner[0], len(inner) < len(args)
        return None, len(inner) < len(args)
    return (tp if dataclasses.is_dataclass(tp) else None), False


def _tuples(v: Any) -> Any:
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def from_dict(cls: type, d: dict[str, Any], where: str | None = None) -> Any:
    """Inverse of :func:`to_dict`: the dataclass ``cls`` from a dict, validated.

    Every key must be a field; missing fields take the class literal. Errors are
    ``ValueError`` naming the table and key.
    """
    where = where or cls.__name__
    if not isinstance(d, dict):
        raise ValueError(f"[{where}] must be a table, got {d!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"unknown key(s) in [{where}]: {', '.join(unknown)}")
    kwargs = {}
    for key, v in d.items():
        block, nullable = _block_type(hints[key])
        if block is not None and v is not None:
            kwargs[key] = from_dict(block, v, f"{where}.{key}")
        elif block is not None and not nullable:
            raise ValueError(f"[{where}] {key} cannot be None")
        else:
            kwargs[key] = _tuples(v)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"bad value in [{where}]: {exc}") from None
