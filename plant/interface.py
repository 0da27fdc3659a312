"""The bench interface: what a controller may see of a wet-clutch test bench.

This is the one module of :mod:`plant` that :mod:`ilc` and :mod:`identification` import.
A bench, simulated or real, implements :class:`Bench`; one engagement returns an
:class:`Engagement` whose ``measurement`` holds only what a production transmission
measures (valve current, line pressure, shaft speeds, oil temperature) and whose
``truth`` holds what only a simulator knows (piston position, torque, true pressure).
Controllers must read ``measurement`` only.

Conventions
-----------
* Time in seconds, on one uniform grid ``t`` with step ``Bench.sample_time`` (1 kHz for
  the simulated bench), starting at 0 when the command starts.
* Pressure in bar (gauge), current in A, speeds in rad/s, temperature in deg C,
  position in m, torque in N m. Names carry the unit.
* Normalised slip ``s = (w_in - w_out) / w_in``: 1 with the output at rest, 0 when
  synchronised. ``Measurement.slip`` uses the measured speeds of that sample.
* Shafts: the input speed sensor reads the clutch drum, the output speed sensor the
  clutch hub (the transmission side of the clutch). Behind the hub a shaft, rigid or
  compliant, drives the load; the truth's output speed and acceleration are the load's.

What a bench must provide
-------------------------
* ``engage`` returns a record of ``round(len(command) * command_sample_time /
  sample_time)`` samples (at least one) on the bench's own grid ``t = k * sample_time``;
  sample k is taken before command sample ``floor(k * sample_time /
  command_sample_time)`` acts. (A clutch-ilc campaign refuses a shorter record or
  other time stamps, and warns about a longer one.)
* ``current_a`` is the measured coil current (the current driver's feedback) for both
  kinds; under ``kind="pressure"`` it is the current the inner pressure loop commanded,
  as the driver delivered it (lagging by its time constant) and measured.
* Before contact the speeds are reported as measured: the drum at its speed, the hub
  standing or creeping under drag. Zeros are allowed (a tooth wheel reads 0 until it has
  seen two edges and below its minimum speed); NaN is not.
* The protocol is ``sample_time`` and ``engage(command, command_sample_time, *, kind)``,
  unchanged: a bench written against it keeps working. ``get_state() -> dict`` and
  ``set_state(dict)`` (JSON-serialisable) are OPTIONAL; a bench without them runs, but a
  campaign on it cannot be resumed bit-exactly.
* ``command_range`` is OPTIONAL too (an attribute or a property): the commands the bench
  accepts, in command units (A, bar), either a dict ``{"current": (low, high), "pressure":
  (low, high)}`` for a bench that takes both kinds (a kind it does not name has no declared
  range), or one ``(low, high)`` pair, the range of the one command kind the bench takes.
  :func:`declared_command_range` reads it. A campaign gives it to the controller
  (:meth:`ilc.LearningController.set_command_range`) at every start and resume: a
  configuration that leaves it (the LP's bounds, the feed-forward, the clamp level) is
  refused before the first engagement, and every command is clipped to it before it leaves
  the controller. Without it the configured bounds (``[controller.lp] u_lb, u_ub``) are the
  only ones. :class:`plant.SimulatedBench` declares 0..``valve_current_max_a`` A and
  0..20 bar (``plant.bench.PRESSURE_COMMAND_MAX_BAR``).
* A new bench (other valve, clutch or driveline) needs the controller's bench-specific
  defaults recalibrated: the feed-forward (fill/ramp) profile, the fill-current cap, the
  clamp level, and the initial piston gain ``gamma0`` and transition pressure ``p1_0``.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

COMMAND_KINDS = ("current", "pressure")


@dataclass(frozen=True)
class Measurement:
    """Sensor signals of one engagement, as a transmission control unit sees them.

    Attributes
    ----------
    t : ndarray
        Sample times, s.
    current_a : ndarray
        Valve solenoid current, A (the current driver's feedback).
    pressure_bar : ndarray
        Clutch line pressure from the pressure sensor (noise, quantisation), bar.
    speed_in_rad_s, speed_out_rad_s : ndarray
        Input (clutch drum) and output (clutch hub) speeds, rad/s, from incremental
        encoders (M/T method) or tooth wheels (period timing; 0 until two edges).
    temperature_c : ndarray
        Oil temperature, deg C.
    """

    t: np.ndarray
    current_a: np.ndarray
    pressure_bar: np.ndarray
    speed_in_rad_s: np.ndarray
    speed_out_rad_s: np.ndarray
    temperature_c: np.ndarray

    @property
    def sample_time_s(self) -> float:
        """Sample time of the measurement, s."""
        return float(self.t[1] - self.t[0]) if self.t.size > 1 else float("nan")

    @property
    def slip(self) -> np.ndarray:
        """Measured normalised slip ``(w_in - w_out) / w_in`` (dimensionless)."""
        return normalized_slip(self.speed_in_rad_s, self.speed_out_rad_s)


@dataclass(frozen=True)
class Truth:
    """Signals only a simulator knows; for evaluation and plots, never for control.

    Attributes
    ----------
    t : ndarray
        Sample times, s (the same grid as the measurement).
    pressure_bar : ndarray
        True line pressure at the sensor location (no noise), bar.
    chamber_pressure_bar : ndarray
        True pressure in the clutch piston chamber, bar.
    piston_position_m : ndarray
        Piston stroke from its rest stop, m.
    torque_nm : ndarray
        Torque transmitted by the clutch from drum to hub (drag or friction), N m.
    slip : ndarray
        True clutch slip ``(w_drum - w_hub) / w_drum`` of the true speeds (with a held
        input ``w_drum`` is the nominal input speed).
    speed_out_rad_s : ndarray
        True load (output) speed, rad/s; equals the hub's with a rigid shaft.
    accel_out_rad_s2 : ndarray
        True load angular acceleration, rad/s^2 (what an occupant feels).
    normal_force_n : ndarray
        Normal force on the friction plates, N (0 before contact).
    contact_time_s : float
        Time the piston first touches the plates, s (NaN if it never does).
    lockup_time_s : float
        Time the clutch first sticks (slip becomes zero), s (NaN if it never does).
    speed_in_rad_s, speed_hub_rad_s : ndarray or None
        True drum and hub speeds, rad/s.
    shaft_torque_nm : ndarray or None
        Torque in the shaft from hub to load, N m.
    input_torque_nm : ndarray or None
        Torque of the input drive on the drum (the governor's, or what holds a held
        drum), N m.

    The last four are ``None`` from a bench that does not provide them.
    """

    t: np.ndarray
    pressure_bar: np.ndarray
    chamber_pressure_bar: np.ndarray
    piston_position_m: np.ndarray
    torque_nm: np.ndarray
    slip: np.ndarray
    speed_out_rad_s: np.ndarray
    accel_out_rad_s2: np.ndarray
    normal_force_n: np.ndarray
    contact_time_s: float
    lockup_time_s: float
    speed_in_rad_s: np.ndarray | None = None
    speed_hub_rad_s: np.ndarray | None = None
    shaft_torque_nm: np.ndarray | None = None
    input_torque_nm: np.ndarray | None = None


@dataclass(frozen=True)
class Engagement:
    """One engagement: the command sent, what the sensors saw, and the ground truth.

    Attributes
    ----------
    command : ndarray
        The command signal as sent, in A (``kind="current"``) or bar (``kind="pressure"``).
    command_sample_time_s : float
        Sample time of ``command`` (zero-order hold), s.
    kind : str
        ``"current"`` or ``"pressure"``.
    measurement : Measurement
        What the sensors saw. The only part a controller may use.
    truth : Truth
        Simulator ground truth, ``None`` on a real bench.
    info : dict
        Bench metadata (configuration summary, seed); never used for control.
    """

    command: np.ndarray
    command_sample_time_s: float
    kind: str
    measurement: Measurement
    truth: Truth | None = None
    info: dict = field(default_factory=dict)


@runtime_checkable
class Bench(Protocol):
    """What the controller needs of a test bench, simulated or real.

    See the module notes for the record length, ``current_a``, the shafts the sensors
    read and the optional ``get_state()`` / ``set_state()``.
    """

    sample_time: float
    """Sample time of the measurement, s."""

    def engage(
        self, command: np.ndarray, command_sample_time: float, *, kind: str
    ) -> Engagement:
        """Run one engagement from the disengaged state with the given command.

        Parameters
        ----------
        command : array_like
            Command samples, held constant over ``command_sample_time`` each: valve
            current in A for ``kind="current"``, clutch pressure target in bar for
            ``kind="pressure"`` (then the bench's inner pressure loop makes the current).
        command_sample_time : float
            Sample time of the command, s.
        kind : {"current", "pressure"}
            What the command is.
        """
        ...


@runtime_checkable
class PressureLoop(Protocol):
    """An inner pressure controller that runs at the bench's sensor rate.

    On a real transmission it runs on the TCU at 1 kHz, below the bench interface; the
    simulated bench takes it as ``make_bench(..., pressure_loop=loop)``.

    Optional: a compiled step
    -------------------------
    A loop whose step is a numba function may also define ``compiled_step(dt_s) -> hook
    or None`` (a method of its class). :class:`plant.SimulatedBench` then runs a whole
    ``kind="pressure"`` engagement (sensor, loop, plant) in one compiled call instead of
    calling ``step`` at every sample; the engagement, the loop's state and the noise stream
    are bit for bit those of calling ``step``. ``dt_s`` is the bench's sample time (s),
    constant over the engagement; the bench asks after ``reset()``. The hook is an object
    with these attributes (:class:`ilc.pressure.base.CompiledStep` is one):

    * ``function``: a numba-compiled function ``function(state, params, target_bar,
      measured_bar, dt_s, aux) -> current_a`` of the signature
      :data:`plant.kernel.LOOP_STEP_SIGNATURE`: the loop's arithmetic for finite inputs and
      ``dt_s > 0``, before its clamp; it may change ``state`` and nothing else;
    * ``state``, ``params``: the loop's state (changed in place; the loop's own array,
      which its ``step`` uses) and its settings, 1-D C-contiguous writeable float64 arrays;
    * ``aux``: a number passed to every call, constant for this ``dt_s`` (e.g. a factor
      ``exp(-dt_s / tau)`` the compiled code does not compute);
    * ``current_max_a``: the loop's current range ``0..current_max_a``, A (finite, > 0);
    * ``held``: a float64 array of one element, the current the loop holds on a fault (its
      last good output, A), the loop's own storage, read and written in place.

    At each sample the bench does what ``step`` must do: where the target, the measurement
    and ``dt_s`` are finite (and ``dt_s > 0``) and ``function`` returns a finite current,
    that current clamped to ``0..current_max_a`` is stored in ``held[0]`` and used. At any
    other sample the bench restores ``state`` to what it was before the call and calls
    ``step`` for that sample (which holds, counts and logs as the loop does), then asks for
    the hook again. ``compiled_step`` returning None, or a hook that breaks these rules
    (logged once), means: call ``step`` at every sample. The bench uses the hook only where
    the loop's class defines ``compiled_step``, so a wrapper that forwards attributes to a
    loop runs its own ``step``; a loop whose ``step`` differs from ``function`` must not
    offer one. ``function`` is the loop's own code, trusted as ``step`` is: the bench checks
    the hook's types and layout but cannot know which elements of ``state`` and ``params``
    the function reads, and numba checks no index unless told to; an exception it raises
    ends the engagement, as one from ``step`` does. Compile it with ``boundscheck=True``
    while writing it.
    """

    def reset(self) -> None:
        """Forget all internal state (integrators, extremum memory) before an engagement."""
        ...

    def step(self, target_bar: float, measured_bar: float, dt_s: float) -> float:
        """One control step: pressure target and measurement in bar, returns current in A."""
        ...


def _defines(obj: object, name: str) -> bool:
    """Whether ``obj`` itself or its class defines ``name`` (without running a property):
    an AttributeError raised inside a property is the property's failure, not its absence."""
    return (name in getattr(obj, "__dict__", {})
            or inspect.getattr_static(type(obj), name, None) is not None)


def declared_command_range(bench: object, kind: str) -> tuple[float, float] | None:
    """The range a bench declares for commands of ``kind`` (module notes), or None.

    Parameters
    ----------
    bench : Bench
        Any bench; ``command_range`` is optional (missing or None: nothing declared).
    kind : {"current", "pressure"}
        The command kind of the campaign.

    Returns
    -------
    (low, high) or None
        In command units; None where the bench declares nothing for ``kind``.

    Raises
    ------
    ValueError
        Where the declaration is malformed: not a dict of kinds or a ``(low, high)`` pair,
        an unknown kind, bounds that are not finite numbers with ``low < high``; or where
        reading it raised (a property of the bench failed).
    """
    if kind not in COMMAND_KINDS:
        raise ValueError(f"kind must be one of {', '.join(COMMAND_KINDS)}, got {kind!r}")
    try:
        rng = bench.command_range  # type: ignore[attr-defined]
    except AttributeError as exc:
        if not _defines(bench, "command_range"):
            return None
        raise ValueError(f"reading command_range raised AttributeError: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - a property of the bench's own code
        raise ValueError(f"reading command_range raised {type(exc).__name__}: "
                         f"{' '.join(str(exc).split())}") from None
    if rng is None:
        return None
    if isinstance(rng, dict):
        unknown = sorted(str(k) for k in rng if k not in COMMAND_KINDS)
        if unknown:
            raise ValueError(f"command_range names unknown command kind(s) "
                             f"{', '.join(unknown)} (valid: {', '.join(COMMAND_KINDS)})")
        rng = rng.get(kind)
        if rng is None:
            return None
    if isinstance(rng, str | bytes):
        raise ValueError(f"command_range must be (low, high) or a dict of them, got {rng!r}")
    try:
        lo, hi = (float(v) for v in rng)
    except (TypeError, ValueError):
        raise ValueError(f"command_range must be (low, high) or a dict of them, "
                         f"got {rng!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(f"command_range must be finite with low < high, got {rng!r}")
    return lo, hi


def normalized_slip(speed_in_rad_s: np.ndarray, speed_out_rad_s: np.ndarray) -> np.ndarray:
    """Normalised slip ``(w_in - w_out) / w_in``.

    Parameters
    ----------
    speed_in_rad_s, speed_out_rad_s : array_like
        Input and output shaft speeds, rad/s. Where the input speed is not positive the
        slip is undefined and NaN is returned.
    """
    w_in = np.asarray(speed_in_rad_s, dtype=float)
    w_out = np.asarray(speed_out_rad_s, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (w_in - w_out) / w_in
    return np.where(w_in > 0, s, np.nan)
