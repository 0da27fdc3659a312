"""The one place for controller defaults: the paper's controller and the one that ships.

* :func:`paper` is the core paper's controller and nothing more: its LP (eqs. 1a-1l, the
  piston pole at 1 Hz), its laws (eqs. 2, 3), third-order models and a feed-forward first
  engagement. Where the paper gives no number (horizon, N, bounds, gains) the value is ours
  and the same in both presets unless said otherwise below.
* :func:`default` is the shipped controller: the paper plus the extension blocks of
  :mod:`ilc.config` and :mod:`ilc.lowlevel.spec`, with the values they were measured at
  (``docs/design-notes.md`` has the measurements). It differs from the paper in four of the
  paper's own numbers: the piston pole (1.5 Hz), beta, the LP's slip-acceleration bound (8 of
  the 12 /s^2 comfort limit: a design margin) and, for a pressure command, the slip-rate bound.

Options resolve in one order: an explicit value (argument, configuration file, CLI option)
over the preset over the dataclass literal. Both presets take ``command_kind``: ``"current"``
(valve current in A, the paper's setup) or ``"pressure"`` (a pressure target in bar for an
inner pressure loop on the bench); the command's units decide its bounds, beta and the
feed-forward profile.
"""

from __future__ import annotations

from ilc.config import (
    ContactShaping,
    ControllerConfig,
    DrivelineCheck,
    FeedforwardProfile,
    KissFloor,
    LockupTail,
    MeasuredS1,
    ModelDeadBand,
    PressurePoleLimit,
    SettledBands,
    SlipIntegrator,
    UpdateGate,
    ValveDeadZone,
)
from ilc.laws import LearningLaws, P1StepScaling
from ilc.lowlevel.spec import (
    FillCap,
    Landing,
    LPSpec,
    PressureDrivenPiston,
    PressureRamp,
    SwitchJerk,
)

PRESSURE_FEEDFORWARD = FeedforwardProfile(segments=(
    (12.0, 12.0, 0.10), (3.6, 3.6, 0.15), (5.0, 5.0, 0.25), (6.5, 6.5, 0.25),
    (6.5, 10.0, 0.5), (12.0, 12.0, 0.3)))
"""The feed-forward engagement of a pressure command, bar: fill pulse, hold, two steps, a
ramp, clamp (the current profile of :class:`~ilc.config.FeedforwardProfile` in bar)."""

PRESETS = ("paper", "default")
"""Names accepted by :func:`preset`."""


def _kind(command_kind: str) -> str:
    if command_kind not in ("current", "pressure"):
        raise ValueError(f"command_kind must be 'current' or 'pressure', got {command_kind!r}")
    return command_kind


def paper(command_kind: str = "current") -> ControllerConfig:
    """The core paper's controller, nothing more (see the module docstring).

    With a current command 1/gamma is in A (the piston model is driven by the command);
    the poor start is 1/gamma0 = 0.55 A and p1 = 6 bar. With a pressure command the bounds
    are 0-16 bar, 1/gamma is in bar (1/gamma0 = 5.5 bar) and rho = -0.6 bar.
    """
    if _kind(command_kind) == "current":
        return ControllerConfig()
    return ControllerConfig(command_kind="pressure", lp=LPSpec(u_ub=16.0),
                            laws=LearningLaws(rho=-0.6), feedforward=PRESSURE_FEEDFORWARD,
                            gamma0=1.0 / 5.5)


def default(command_kind: str = "pressure") -> ControllerConfig:
    """The shipped controller (see the module docstring).

    The pressure-command default (an inner pressure loop on the bench) bounds the command
    to 0-16 bar and the fill to 8 bar (a fill target the loop can follow keeps the models
    linear), ramps the clamp to 12 bar, bounds the contact pressure and keeps the models of
    engagements that went as predicted. The current-command default is the same method in
    A, without the contact and dead-band extensions (not measured there).
    """
    common = dict(
        laws=LearningLaws(rho=-0.6), gamma0=1.0 / 5.5, p1_0_bar=6.0,
        slip_integrator=SlipIntegrator(), pressure_poles=PressurePoleLimit(),
        kiss_floor=KissFloor(), measured_s1=MeasuredS1(), p1_step=P1StepScaling(),
        update_gate=UpdateGate(), driveline_check=DrivelineCheck())
    extensions = dict(pressure_piston=PressureDrivenPiston(), pressure_ramp=PressureRamp(),
                      switch_jerk=SwitchJerk(), landing=Landing(), piston_pole_hz=1.5,
                      sddot_max_per_s2=8.0)
    if _kind(command_kind) == "current":
        return ControllerConfig(
            lp=LPSpec(beta=1.0, **extensions), valve_dead_zone=ValveDeadZone(),
            tail=LockupTail(), **common)
    return ControllerConfig(
        command_kind="pressure",
        lp=LPSpec(u_ub=16.0, fill_cap=FillCap(8.0), beta=0.1, sdot_max_per_s=2.5,
                  **extensions),
        feedforward=PRESSURE_FEEDFORWARD, tail=LockupTail(rate_per_s=25.0, level=12.0),
        contact=ContactShaping(kiss_margin_bar=1.0, below_p1_bar=0.6),
        model_dead_band=ModelDeadBand(), settled=SettledBands(), **common)


def preset(name: str, command_kind: str | None = None) -> ControllerConfig:
    """A preset by name (``"paper"`` or ``"default"``); ``command_kind`` None: its own."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; expected one of {', '.join(PRESETS)}")
    fn = paper if name == "paper" else default
    return fn() if command_kind is None else fn(command_kind)
