"""Configuration of the simulated bench: one validated dataclass, SI units inside.

Every field name carries its unit (``_pa``, ``_m``, ``_kgm2`` ...), every field has a
documented default and the source of that default in its metadata, and
:func:`parameter_table` renders them as a Markdown table. Operating-point fields use the
units engineers quote (``temperature_c`` in deg C, ``..._bar`` for the valve hysteresis);
everything the integrator sees is converted to SI by :mod:`plant.bench`.

Sources quoted in the metadata:

* [FFH] W. Gao, S. Song, G. Yang, C. Wang, Y. Wang, L. Chen, W. Xu, C. Ai, "Research on
  flexible braking control of a crawler crane during the free-fall hook process",
  Processes 12 (2024) 250, Table 1 and section 2.3.1.
* [HYS] "Pressure control method of an electro-hydraulic actuated clutch considering
  hysteresis" (a dual-clutch-transmission valve study), section 3.3.
* [ILC] B. Depraetere, G. Pinte, J. Swevers, "A reference free iterative learning strategy
  for wet clutch control", Proc. American Control Conference, 2011, section VI.
* [MER] H. E. Merritt, Hydraulic Control Systems, Wiley 1967 (orifice flow, bulk modulus).
* [ISO] ISO 3448 viscosity grade VG 46 (46 mm2/s at 40 C) with viscosity index ~100
  (6.8 mm2/s at 100 C); ASTM D341 (Walther) for the temperature dependence.
* [DES] design value of this bench, chosen so that the torque, pressure and timing scales
  match a heavy-duty wet clutch like the one of [ILC] (see the comment of the field).
* [DRV] design value of the driveline and sensor model, in the range of vehicle
  transmissions: first torsional mode 5-20 Hz with damping ratio 0.05-0.2, speed-sensor
  tooth wheels of 30-120 teeth read by period timing (see :func:`shaft_for_mode`).

Driveline model (drum - clutch - hub - shaft - load)
----------------------------------------------------
The clutch torque acts between the input drum and the clutch hub (``hub_inertia_kgm2``);
the hub drives the load (``inertia_kgm2``, which carries ``load_torque_nm`` and
``load_damping_nms_per_rad``) through a shaft of stiffness k and damping d. With the
clutch slipping the hub is free, and the hub-load mode has

* ``f = sqrt(k (1/J_h + 1/J_L)) / (2 pi)`` (Hz) and
* ``zeta = d / (2 sqrt(k J_r))`` with ``J_r = J_h J_L / (J_h + J_L)``,

so ``k = (2 pi f)^2 J_r`` and ``d = 2 zeta sqrt(k J_r)``. Once the clutch sticks to a
held drum the hub is held too and the load swings at ``sqrt(k / J_L) / (2 pi)`` with
``zeta = d / (2 sqrt(k J_L))``. ``shaft_stiffness_nm_per_rad = inf`` (the default) is a
rigid shaft: hub and load are one body of J_h + J_L. The input
drum is held at ``input_speed_rad_s`` when ``input_inertia_kgm2 = inf`` (the default);
with a finite inertia a PI speed governor of finite torque drives it. The default
configuration is the rigid, held, encoder bench of earlier versions, bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
import stat
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


def _p(default: Any, unit: str, source: str, doc: str) -> Any:
    return field(default=default, metadata={"unit": unit, "source": source, "doc": doc})



def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file.

    Raises
    ------
    ValueError
        One line naming the path: missing, a folder, unreadable, not UTF-8 text (a binary
        file) or not valid TOML.
    """
    path = Path(path)
    try:
        mode = path.stat().st_mode
        if stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode):
            # a pipe (a shell's <(...)) is read once, and a command reads its tables in
            # turn: the later ones came back empty, without a word
            raise ValueError(f"config file {path} is a pipe, not a file: write the "
                             "configuration to a file")
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"config file not found: {path}") from None
    except IsADirectoryError:
        raise ValueError(f"config file {path} is a directory") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"config file {path} is not a TOML text file (not UTF-8 at byte "
                         f"{exc.start})") from None
    except OSError as exc:
        raise ValueError(f"cannot read config file {path}: {exc.strerror or exc}") from None
    if "\x00" in text:
        raise ValueError(f"config file {path} is not a TOML text file (it holds NUL bytes)")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config file {path} is not valid TOML: "
                         f"{' '.join(str(exc).split())}") from None
    except RecursionError:
        raise ValueError(f"config file {path} nests its arrays or tables too deeply to be "
                         "a configuration") from None


@dataclass(frozen=True)
class BenchConfig:
    """Parameters of the simulated wet-clutch test bench.

    All fields are keyword arguments of :func:`plant.make_bench`. Construction validates
    every field and raises ``ValueError`` naming the offending one.
    """

    # --- operating point -------------------------------------------------------------
    temperature_c: float = _p(40.0, "degC", "ILC", "Oil temperature (40 and 70 C in [ILC]).")
    inertia_kgm2: float = _p(
        8.4, "kg m2", "ILC", "Load (output) inertia J_L; [ILC] uses 8.4 and 28.6.")
    input_speed_rad_s: float = _p(
        50.0, "rad/s", "DES",
        "Input drum speed (~480 rpm at the first-gear clutch): held by the motor, or the "
        "governor's set point with a finite input_inertia_kgm2.")
    load_torque_nm: float = _p(0.0, "N m", "DES", "Constant load torque on the output shaft.")
    load_damping_nms_per_rad: float = _p(
        0.02, "N m s/rad", "DES", "Viscous bearing loss on the output shaft.")

    # --- driveline: clutch hub, shaft, load ------------------------------------------
    hub_inertia_kgm2: float = _p(
        0.0, "kg m2", "DRV",
        "Clutch hub (transmission input) inertia, driven by the clutch; with a rigid shaft "
        "it adds to inertia_kgm2. Must be > 0 with a finite shaft stiffness.")
    shaft_stiffness_nm_per_rad: float = _p(
        math.inf, "N m/rad", "DRV",
        "Torsional stiffness k of the shaft from hub to load; inf = rigid. Slipping mode: "
        "f = sqrt(k (1/J_h + 1/J_L)) / (2 pi).")
    shaft_damping_nms_per_rad: float = _p(
        0.0, "N m s/rad", "DRV",
        "Torsional damping d of the shaft; zeta = d / (2 sqrt(k J_h J_L / (J_h + J_L))).")

    # --- input drive: drum inertia and speed governor ----------------------------------
    input_inertia_kgm2: float = _p(
        math.inf, "kg m2", "DRV",
        "Inertia of the input drum and its motor or engine; inf = held at "
        "input_speed_rad_s exactly, finite = driven by the speed governor (it droops "
        "when the clutch grabs).")
    governor_torque_max_nm: float = _p(
        1500.0, "N m", "DRV",
        "Torque limit of the speed governor (both signs), for a finite input inertia.")
    governor_bandwidth_hz: float = _p(
        4.0, "Hz", "DRV",
        "Natural frequency w of the PI speed governor on the input inertia alone: "
        "Kp = 2 zeta w J_in, Ki = w^2 J_in; set point input_speed_rad_s.")
    governor_damping_ratio: float = _p(
        1.0, "-", "DRV", "Damping ratio zeta of the PI speed governor on the input inertia.")

    # --- oil -------------------------------------------------------------------------
    oil_viscosity_40c_mm2_s: float = _p(46.0, "mm2/s", "ISO", "Kinematic viscosity at 40 C.")
    oil_viscosity_100c_mm2_s: float = _p(6.8, "mm2/s", "ISO", "Kinematic viscosity at 100 C.")
    oil_density_15c_kg_m3: float = _p(870.0, "kg/m3", "ISO", "Oil density at 15 C.")
    oil_thermal_expansion_per_k: float = _p(
        6.5e-4, "1/K", "MER", "Volumetric thermal expansion of mineral oil.")
    bulk_modulus_pa: float = _p(
        1.0e9, "Pa", "MER",
        "Effective bulk modulus (oil ~1.5 GPa, lowered by entrained air and hoses).")

    # --- supply ----------------------------------------------------------------------
    supply_pressure_pa: float = _p(
        22.0e5, "Pa", "HYS", "Regulated line pressure feeding the valve (clutch range 0-20 bar).")

    # --- proportional pressure-reducing valve ----------------------------------------
    valve_current_max_a: float = _p(1.2, "A", "HYS", "Current range of the valve, 0-1200 mA.")
    coil_time_constant_s: float = _p(
        0.002, "s", "DES", "Closed-loop time constant of the PWM current driver.")
    solenoid_force_gain_n_per_a: float = _p(
        24.0, "N/A", "DES",
        "Linear solenoid force coefficient (with the quadratic term: dead zone at 133 mA "
        "[FFH] and ~18.5 bar at 1.2 A, like the EOL curve of [HYS] eq. 7).")
    solenoid_force_quadratic_n_per_a2: float = _p(
        -2.8, "N/A2", "DES", "Quadratic solenoid force coefficient (magnetic saturation).")
    spool_mass_kg: float = _p(0.0131, "kg", "FFH", "Spool mass (Table 1: 13.1 g).")
    spool_spring_rate_n_per_m: float = _p(500.0, "N/m", "FFH", "Spool return spring (0.5 N/mm).")
    spool_spring_preload_n: float = _p(2.4, "N", "FFH", "Spool spring preload (Table 1).")
    spool_feedback_area_m2: float = _p(
        1.14e-5, "m2", "FFH",
        "Pressure feedback area: annulus between the 9.5 mm and 8.7 mm diameters of Table 1.")
    spool_damping_ns_per_m: float = _p(
        15.0, "N s/m", "DES",
        "Viscous spool damping at 40 C (damping orifice of the feedback chamber), scaled "
        "with oil viscosity.")
    valve_hysteresis_width_bar: float = _p(
        0.4, "bar", "HYS",
        "Width of the current-pressure hysteresis; sets the spool Coulomb friction "
        "F_c = width * A_fb / 2 ([HYS] measured up to 0.48 bar).")
    spool_static_friction_ratio: float = _p(
        1.05, "-", "DES", "Static (breakaway) over Coulomb friction of the spool (stick-slip).")
    spool_tank_edge_m: float = _p(0.84e-3, "m", "FFH", "Spool travel at which A-T closes.")
    spool_supply_edge_m: float = _p(
        1.10e-3, "m", "FFH", "Spool travel at which P-A opens (overlap: the dead zone).")
    spool_stroke_max_m: float = _p(1.6e-3, "m", "FFH", "Maximum spool travel.")
    supply_edge_width_m: float = _p(
        0.015, "m", "DES", "Area gradient of the P-A metering edge (7.5 mm2 fully open).")
    tank_edge_width_m: float = _p(0.016, "m", "DES", "Area gradient of the A-T metering edge.")
    valve_bleed_m3: float = _p(
        1.1e-12, "m3", "DES",
        "Control bleed of the valve outlet to tank through the spool clearance: "
        "Q = coefficient * p / dynamic viscosity (about 1.7 l/min at 10 bar and 40 C). "
        "Like a variable-bleed solenoid, it damps the valve's pressure-feedback loop.")
    valve_leak_area_m2: float = _p(
        1.0e-9, "m2", "DES", "Radial-clearance leakage area of the A-T edge when closed.")
    discharge_coefficient: float = _p(0.7, "-", "MER", "Orifice discharge coefficient.")
    flow_force_coefficient: float = _p(
        0.43, "-", "MER",
        "Steady flow force F = coefficient * A * dp (2 Cd Cv cos 69 deg), closing the edge.")
    orifice_transition_reynolds: float = _p(
        50.0, "-", "MER", "Reynolds number of the laminar-turbulent orifice transition.")
    orifice_hydraulic_diameter_m: float = _p(
        4.0e-4, "m", "DES", "Hydraulic diameter of the metering edges (for the transition).")

    # --- line and chamber ------------------------------------------------------------
    line_volume_m3: float = _p(1.5e-5, "m3", "DES", "Oil volume between valve and feed orifice.")
    line_length_m: float = _p(0.8, "m", "DES", "Length of the drilled feed passages.")
    line_diameter_m: float = _p(
        5.5e-3, "m", "DES", "Diameter of the feed passages (laminar, Hagen-Poiseuille).")
    feed_orifice_area_m2: float = _p(
        2.0e-5, "m2", "DES", "Rotary-feed orifice area (turbulent part of the line loss).")
    chamber_dead_volume_m3: float = _p(
        3.0e-5, "m3", "DES", "Chamber oil volume with the piston at rest.")
    seal_leakage_m3: float = _p(
        6.0e-14, "m3", "DES",
        "Rotating-seal leakage: Q = coefficient * p / dynamic viscosity (laminar gap).")

    # --- piston ----------------------------------------------------------------------
    piston_area_m2: float = _p(
        0.010, "m2", "DES", "Piston annulus area (outer/inner radius ~ 95/73 mm).")
    return_spring_preload_n: float = _p(
        1000.0, "N", "DES", "Return spring preload (1 bar on the piston).")
    return_spring_rate_n_per_m: float = _p(
        6.67e5, "N/m", "DES",
        "Return spring stiffness: the kiss point is at 3 bar, so the piston follows the "
        "pressure like a first-order lag (time constant R_line A^2 / k, ~0.3 s at 40 C, "
        "~0.1 s at 70 C), as the 1 Hz piston model of [ILC] section V-A assumes.")
    piston_gap_m: float = _p(
        3.0e-3, "m", "DES", "Piston stroke to the plates (30 cm3 fill volume).")
    cushion_stiffness_n_per_m: float = _p(
        3.0e7, "N/m", "DES",
        "Stiffness of the plate pack's cushion (wave) springs after contact: 0.33 mm "
        "compression at 10 bar net; it makes the torque rise progressive.")
    piston_damping_ns_per_m: float = _p(
        1.0e4, "N s/m", "DES", "Seal friction and squeeze film at 40 C, scaled with viscosity.")

    # --- friction pack ---------------------------------------------------------------
    friction_surfaces: int = _p(14, "-", "DES", "Number of friction surfaces (7 discs).")
    friction_radius_outer_m: float = _p(0.120, "m", "DES", "Outer radius of the friction lining.")
    friction_radius_inner_m: float = _p(0.090, "m", "DES", "Inner radius of the friction lining.")
    friction_mu_slip_speed_rad_s: tuple[float, ...] = _p(
        (0.0, 2.0, 10.0, 30.0, 100.0), "rad/s", "DES",
        "Slip speeds of the friction-coefficient table (as Modelica's Clutch mu_pos).")
    friction_mu: tuple[float, ...] = _p(
        (0.105, 0.110, 0.118, 0.125, 0.130), "-", "DES",
        "Kinetic friction coefficient at those slip speeds (paper-based lining in ATF, "
        "rising with slip speed: no shudder).")
    friction_mu_scale: float = _p(1.0, "-", "DES", "Wear factor on the friction coefficient.")
    static_friction_peak: float = _p(
        1.15, "-", "DES", "Static over kinetic friction at zero slip (Modelica peak).")
    drag_film_min_m: float = _p(
        1.5e-4, "m", "DES", "Smallest oil film per surface in the drag-torque model.")

    # --- sensors and integration -----------------------------------------------------
    sample_time_s: float = _p(0.001, "s", "ILC", "Sensor sample time (1 kHz).")
    pressure_noise_bar: float = _p(0.02, "bar", "DES", "Std of the pressure sensor noise.")
    pressure_resolution_bar: float = _p(
        0.006, "bar", "DES", "Pressure quantisation (12 bit over 25 bar).")
    pressure_sensor_time_constant_s: float = _p(
        5.0e-4, "s", "DES", "Pressure transducer time constant.")
    encoder_counts_per_rev: int = _p(
        4096, "-", "DES", "Incremental encoder counts per revolution (1024 lines x 4).")
    speed_window_s: float = _p(
        0.004, "s", "DES",
        "Window of the speed estimate: edges counted over it and timed (M/T method).")
    encoder_timer_hz: float = _p(
        1.0e6, "Hz", "DES", "Clock that time-stamps encoder edges (capture timer).")
    encoder_line_error_counts: float = _p(
        0.05, "count", "DES", "Std of the encoder line-position errors, in counts.")
    speed_sensor: str = _p(
        "encoder", "-", "DRV",
        "Kind of both speed sensors: 'encoder' (incremental, M/T method) or 'tooth_wheel' "
        "(period timing). The input sensor reads the drum, the output sensor the clutch hub.")
    tooth_wheel_teeth: int = _p(
        60, "-", "DRV", "Teeth per tooth wheel (an edge every 2.1 ms at 50 rad/s with 60).")
    tooth_wheel_edge_error_pitches: float = _p(
        0.003, "pitch", "DRV",
        "Std of the tooth-edge position errors in tooth pitches, fixed per bench from its "
        "seed; a tooth's pitch errs by the difference of its two edges.")
    tooth_wheel_timer_hz: float = _p(
        1.0e6, "Hz", "DRV", "Capture timer that time-stamps the tooth edges.")
    tooth_wheel_min_speed_rad_s: float = _p(
        2.0, "rad/s", "DRV",
        "Smallest measurable speed: without an edge for one pitch at this speed the "
        "tooth-wheel reading falls to zero (until then it holds the last period).")
    current_noise_a: float = _p(0.001, "A", "DES", "Std of the current feedback noise.")
    temperature_noise_c: float = _p(0.1, "degC", "DES", "Std of the temperature sensor noise.")
    substeps_per_sample: int = _p(
        10, "-", "DES", "Integrator sub-steps per sensor sample (0.1 ms at 1 kHz).")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # numpy scalars and lists: plain Python values
            v = getattr(self, f.name)
            if isinstance(v, np.generic) and not isinstance(v, np.bool_):
                object.__setattr__(self, f.name, v.item())
            elif f.name in _TUPLE_FIELDS and isinstance(v, list | np.ndarray):
                object.__setattr__(self, f.name, tuple(
                    x.item() if isinstance(x, np.generic) else x for x in v))
        for name in _INT_FIELDS:  # 4096.0 from a file is the integer 4096 (else refused)
            v = getattr(self, name)
            if isinstance(v, float) and v.is_integer():
                object.__setattr__(self, name, int(v))
        _validate(self)

    # --- conveniences ----------------------------------------------------------------
    def replace(self, **overrides: Any) -> BenchConfig:
        """A copy with some fields replaced (validated); unknown names raise ``ValueError``."""
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ValueError(f"unknown bench parameter(s): {', '.join(unknown)}")
        return dataclasses.replace(self, **overrides)

    def to_dict(self) -> dict[str, Any]:
        """All fields as a plain dict (tuples kept)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> BenchConfig:
        """Build from a dict, e.g. parsed TOML; unknown keys raise ``ValueError``."""
        if not isinstance(values, Mapping) or not all(isinstance(k, str) for k in values):
            what = ("a dict with keys that are not text" if isinstance(values, Mapping)
                    else f"a {type(values).__name__}")
            raise ValueError(f"a bench configuration is a dict of field names, got {what}")
        return cls().replace(**_coerce(values))

    @classmethod
    def from_toml(cls, path: str | Path) -> BenchConfig:
        """Load from a TOML file: top-level keys, or a ``[bench]`` table, are field names."""
        data = read_toml(path)
        if "bench" in data and isinstance(data["bench"], dict):
            data = data["bench"]
        return cls.from_dict(data)


_INT_FIELDS = {"friction_surfaces", "encoder_counts_per_rev", "substeps_per_sample",
               "tooth_wheel_teeth"}
_TUPLE_FIELDS = {"friction_mu_slip_speed_rad_s", "friction_mu"}
_STR_FIELDS = {"speed_sensor"}
_INF_OK = {"shaft_stiffness_nm_per_rad", "input_inertia_kgm2"}
"""Fields where ``math.inf`` is a valid value (rigid shaft, held input)."""

SPEED_SENSORS = ("encoder", "tooth_wheel")
"""Valid values of ``BenchConfig.speed_sensor``."""

TEMPERATURE_RANGE_C = (0.0, 150.0)
"""Valid ``temperature_c``, deg C, inclusive: where the bench's oil model holds.

The viscosity comes from ASTM D341 (Walther) through the 40 C and 100 C points of the oil
(VG 46: 577 mm2/s at 0 C, 12.5 times its 40 C value; 2.9 mm2/s at 150 C). Below 0 C the
extrapolation runs towards the pour point of such an oil (about -15 to -30 C: 1474 mm2/s at
-10 C, 17 400 at -30 C) and the open pack's viscous drag (Couette film, ~215 N m at 0 C
against ~40 N m at 40 C) takes over: at -10 C the fill no longer reaches the plates within
the feed-forward engagement, at -30 C the drag alone drags the load to speed, an
"engagement" of 0.29 s with the piston on its stop. Above 150 C a mineral oil is beyond its
service range (an automatic transmission's sump stays below it)."""

INERTIA_RANGE_KGM2 = (1.0, 1000.0)
"""Valid ``inertia_kgm2`` (the load), kg m2, inclusive: loads the simulated clutch engages.

At its full capacity (the ~19 bar the valve delivers: about 2900 N m) the pack synchronises
1 kg m2 from 50 rad/s in 17 ms (17 sensor samples) and 1000 kg m2 in 17 s. Lighter loads
are dragged towards the input speed by the open clutch's drag before the plates touch
(0.3 kg m2 at 40 C: a slip of 0.67 left at contact; 1e-9 kg m2 breaks the integrator),
heavier ones need engagements of tens of seconds (1e6 kg m2: a clutch that never locks).
[ILC] uses 8.4 and 28.6."""

TOOTH_WHEEL_TEETH_RANGE = (30, 120)
"""Valid ``tooth_wheel_teeth``, inclusive: the range of transmission speed-sensor wheels."""


def _coerce(values: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in values.items():
        if k in _TUPLE_FIELDS and isinstance(v, list):
            v = tuple(v)
        if k in _INF_OK and v == "inf":  # JSON has no infinity: files write "inf"
            v = math.inf
        out[k] = v
    return out


def check_seed(seed: Any, name: str = "seed") -> int:
    """``seed`` as a non-negative Python int, else ``ValueError`` naming ``name``: a bool,
    None (numpy would draw from the OS entropy: not reproducible), a float or a text is
    refused."""
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"{name} must be an integer >= 0 (the same seed gives the same "
                         f"numbers), got {seed!r}")
    return int(seed)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _validate(cfg: BenchConfig) -> None:
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if f.name in _STR_FIELDS:
            continue
        if f.name in _TUPLE_FIELDS:
            if not isinstance(v, tuple) or not all(_is_number(x) for x in v):
                raise ValueError(f"{f.name} must be a sequence of numbers, got {v!r}")
            if not all(math.isfinite(x) for x in v):
                raise ValueError(f"{f.name} must be finite, got {v!r}")
            continue
        if not _is_number(v):
            raise ValueError(f"{f.name} must be a number, got {v!r}")
        if not math.isfinite(v) and not (f.name in _INF_OK and v == math.inf):
            raise ValueError(f"{f.name} must be finite, got {v!r}")
        if f.name in _INT_FIELDS and (int(v) != v or v < 1):
            raise ValueError(f"{f.name} must be a positive integer, got {v!r}")
    free_sign = {"temperature_c", "solenoid_force_quadratic_n_per_a2"}
    for f in dataclasses.fields(cfg):
        if f.name in _TUPLE_FIELDS or f.name in _STR_FIELDS or f.name in free_sign:
            continue
        v = getattr(cfg, f.name)
        if f.name in _NONNEG:
            if v < 0:
                raise ValueError(f"{f.name} must be >= 0, got {v!r}")
        elif v <= 0:
            raise ValueError(f"{f.name} must be > 0, got {v!r}")
    _check_scale(cfg)
    lo, hi = TEMPERATURE_RANGE_C
    if not lo <= cfg.temperature_c <= hi:
        raise ValueError(f"temperature_c must be within {lo:g}..{hi:g} C (the range of the "
                         f"simulated bench's oil and drag model), got {cfg.temperature_c!r}")
    lo, hi = INERTIA_RANGE_KGM2
    if not lo <= cfg.inertia_kgm2 <= hi:
        raise ValueError(f"inertia_kgm2 must be within {lo:g}..{hi:g} kg m2 (the loads the "
                         f"simulated clutch can engage), got {cfg.inertia_kgm2!r}")
    if cfg.oil_viscosity_100c_mm2_s >= cfg.oil_viscosity_40c_mm2_s:
        raise ValueError("oil_viscosity_100c_mm2_s must be below oil_viscosity_40c_mm2_s")
    if not cfg.spool_tank_edge_m < cfg.spool_supply_edge_m < cfg.spool_stroke_max_m:
        raise ValueError(
            "spool_supply_edge_m must lie between spool_tank_edge_m and spool_stroke_max_m")
    if cfg.friction_radius_inner_m >= cfg.friction_radius_outer_m:
        raise ValueError("friction_radius_inner_m must be below friction_radius_outer_m")
    x, mu = cfg.friction_mu_slip_speed_rad_s, cfg.friction_mu
    if len(x) != len(mu) or len(x) < 1:
        raise ValueError("friction_mu and friction_mu_slip_speed_rad_s must have equal length")
    if x[0] != 0.0 or any(b <= a for a, b in zip(x, x[1:], strict=False)):
        raise ValueError("friction_mu_slip_speed_rad_s must start at 0 and increase")
    if any(m <= 0 for m in mu):
        raise ValueError("friction_mu must be > 0")
    if cfg.static_friction_peak < 1.0:
        raise ValueError("static_friction_peak must be >= 1")
    if cfg.spool_static_friction_ratio < 1.0:
        raise ValueError("spool_static_friction_ratio must be >= 1")
    max_force = (cfg.solenoid_force_gain_n_per_a * cfg.valve_current_max_a
                 + cfg.solenoid_force_quadratic_n_per_a2 * cfg.valve_current_max_a ** 2)
    if max_force <= cfg.spool_spring_preload_n:
        raise ValueError("solenoid force at valve_current_max_a does not overcome the preload")
    if cfg.speed_window_s < cfg.sample_time_s:
        raise ValueError("speed_window_s must be at least one sample_time_s")
    if cfg.speed_sensor not in SPEED_SENSORS:
        raise ValueError(f"speed_sensor must be one of {', '.join(map(repr, SPEED_SENSORS))}, "
                         f"got {cfg.speed_sensor!r}")
    lo, hi = TOOTH_WHEEL_TEETH_RANGE
    if not lo <= cfg.tooth_wheel_teeth <= hi:
        raise ValueError(f"tooth_wheel_teeth must be within {lo}..{hi}, "
                         f"got {cfg.tooth_wheel_teeth!r}")
    # sensor imperfections small against what the sensors measure (else the readings are
    # noise, and a std of 1e300 overflows the simulation)
    for name, hi, why in (
            ("pressure_noise_bar", 1.0, "bar: 4 % of the sensor's 25 bar"),
            ("pressure_resolution_bar", 1.0, "bar"),
            ("current_noise_a", 0.1 * cfg.valve_current_max_a, "A: 10 % of valve_current_max_a"),
            ("temperature_noise_c", 10.0, "C"),
            ("encoder_line_error_counts", 0.5, "counts (lines would reorder)")):
        if getattr(cfg, name) > hi:
            raise ValueError(f"{name} must be <= {hi:g} {why}, got {getattr(cfg, name)!r}")
    if cfg.tooth_wheel_edge_error_pitches > 0.1:
        raise ValueError("tooth_wheel_edge_error_pitches must be <= 0.1 (edges would reorder), "
                         f"got {cfg.tooth_wheel_edge_error_pitches!r}")
    if math.isfinite(cfg.shaft_stiffness_nm_per_rad) and cfg.hub_inertia_kgm2 <= 0.0:
        raise ValueError("hub_inertia_kgm2 must be > 0 with a finite shaft_stiffness_nm_per_rad")


_NONNEG = {"load_torque_nm", "load_damping_nms_per_rad", "valve_leak_area_m2",
           "pressure_noise_bar", "pressure_resolution_bar", "current_noise_a",
           "temperature_noise_c", "pressure_sensor_time_constant_s", "seal_leakage_m3",
           "hub_inertia_kgm2", "shaft_damping_nms_per_rad", "tooth_wheel_edge_error_pitches"}
"""Fields that may be zero (a perfect sensor, no leak, no load); the others must be > 0."""

SCALE_FACTOR = 100.0
"""A parameter with a finite, non-zero default must lie within this factor of it, either way
(unless :data:`_RANGES` gives its range): a simulated bench of another size is 0.3-2 times
the defaults (the presets, :func:`plant.random_config`); a value 10^300 times off is a
typing error, and it divided by zero, overflowed or asked for terabytes of memory in the
simulation."""

_RANGES = {
    "input_speed_rad_s": (1.0, 1500.0),  # a drum speed: up to 14 000 rpm
    "hub_inertia_kgm2": (0.0, 100.0),
    "shaft_stiffness_nm_per_rad": (10.0, math.inf),
    "shaft_damping_nms_per_rad": (0.0, 1.0e5),
    "input_inertia_kgm2": (1.0e-3, math.inf),
    "load_torque_nm": (0.0, 1.0e4),
    "substeps_per_sample": (1, 1000),
    "solenoid_force_quadratic_n_per_a2": (-280.0, 280.0),  # free sign: 100 x |-2.8|
}
"""Ranges of the fields whose default is zero or infinite, or whose size the simulation's
cost follows (the input speed sets the encoder edges per sample; the sub-steps the time)."""

_SCALE_EXEMPT = {"temperature_c", "inertia_kgm2", "tooth_wheel_teeth"}
"""Fields with their own range check below."""

_SMALL_OK = _NONNEG | {"encoder_line_error_counts"}
"""Imperfections and losses: any small value is a better bench, only the upper bound holds."""


def _check_scale(cfg: BenchConfig) -> None:
    """Every number within :data:`_RANGES` or :data:`SCALE_FACTOR` of its default."""
    for f in dataclasses.fields(cfg):
        if f.name in _TUPLE_FIELDS or f.name in _STR_FIELDS or f.name in _SCALE_EXEMPT:
            continue
        v = getattr(cfg, f.name)
        if f.name in _RANGES:
            lo, hi = _RANGES[f.name]
            if not lo <= v <= hi:
                raise ValueError(f"{f.name} must be within {lo:g}..{hi:g} "
                                 f"{f.metadata['unit']}, got {v!r}")
            continue
        d = f.default  # the field's literal default
        if not _is_number(d) or d == 0 or not math.isfinite(d) or v == 0:
            continue  # zero where allowed: the checks above
        lo = 0.0 if f.name in _SMALL_OK else d / SCALE_FACTOR
        if not lo <= v <= d * SCALE_FACTOR:
            raise ValueError(f"{f.name} must be within a factor of {SCALE_FACTOR:g} of its "
                             f"default {d:g} {f.metadata['unit']} (a bench of another size is "
                             f"0.3-2 times the defaults), got {v!r}")


def parameter_table(cfg: BenchConfig | None = None) -> str:
    """The parameters as a Markdown table: name, value, unit, source, meaning."""
    cfg = cfg or BenchConfig()
    rows = ["| parameter | value | unit | source | meaning |", "|---|---|---|---|---|"]
    for f in dataclasses.fields(cfg):
        m = f.metadata
        rows.append(f"| `{f.name}` | {getattr(cfg, f.name)} | {m['unit']} | {m['source']} "
                    f"| {m['doc']} |")
    return "\n".join(rows)


# --- driveline design ----------------------------------------------------------------
def shaft_for_mode(mode_frequency_hz: float, damping_ratio: float, hub_inertia_kgm2: float,
                   load_inertia_kgm2: float) -> tuple[float, float]:
    """Shaft stiffness and damping that give the hub-load mode ``f`` and ``zeta``.

    ``k = (2 pi f)^2 J_r`` and ``d = 2 zeta sqrt(k J_r)`` with the reduced inertia
    ``J_r = J_h J_L / (J_h + J_L)`` (the mode with the clutch slipping: hub free).

    Returns
    -------
    (stiffness_nm_per_rad, damping_nms_per_rad)
    """
    if not (mode_frequency_hz > 0 and damping_ratio >= 0 and hub_inertia_kgm2 > 0
            and load_inertia_kgm2 > 0):
        raise ValueError("shaft_for_mode needs f > 0, zeta >= 0 and positive inertias")
    j_r = hub_inertia_kgm2 * load_inertia_kgm2 / (hub_inertia_kgm2 + load_inertia_kgm2)
    k = (2.0 * math.pi * mode_frequency_hz) ** 2 * j_r
    return k, 2.0 * damping_ratio * math.sqrt(k * j_r)


def driveline_mode(cfg: BenchConfig) -> tuple[float, float]:
    """First torsional mode of the hub-shaft-load chain with the clutch slipping.

    Returns
    -------
    (frequency_hz, damping_ratio)
        ``f = sqrt(k (1/J_h + 1/J_L)) / (2 pi)``, ``zeta = d / (2 sqrt(k J_r))``;
        ``(inf, 0.0)`` for a rigid shaft. Load damping is neglected.
    """
    k = cfg.shaft_stiffness_nm_per_rad
    if not math.isfinite(k):
        return math.inf, 0.0
    j_r = cfg.hub_inertia_kgm2 * cfg.inertia_kgm2 / (cfg.hub_inertia_kgm2 + cfg.inertia_kgm2)
    return (math.sqrt(k / j_r) / (2.0 * math.pi),
            cfg.shaft_damping_nms_per_rad / (2.0 * math.sqrt(k * j_r)))


# --- named benches ----------------------------------------------------------------------
_TRANSMISSION_HUB_KGM2 = 1.0
_TRANSMISSION_K, _TRANSMISSION_D = shaft_for_mode(11.0, 0.10, _TRANSMISSION_HUB_KGM2, 8.4)

BENCH_PRESETS: dict[str, dict[str, Any]] = {
    # the bench of earlier versions: rigid shaft, input held, incremental encoders
    "default": {},
    # a transmission-like bench: a 1 kg m2 hub on a shaft tuned to 11 Hz / zeta 0.10 at
    # 8.4 kg m2 (10.6 Hz / 0.096 at 28.6 kg m2), 60-tooth wheels read by period timing, an
    # engine-like input of 3 kg m2 with a 4 Hz, 2000 N m PI speed governor
    "transmission": {
        "hub_inertia_kgm2": _TRANSMISSION_HUB_KGM2,
        "shaft_stiffness_nm_per_rad": round(_TRANSMISSION_K, 1),
        "shaft_damping_nms_per_rad": round(_TRANSMISSION_D, 3),
        "input_inertia_kgm2": 3.0,
        "governor_torque_max_nm": 2000.0,
        "governor_bandwidth_hz": 4.0,
        "governor_damping_ratio": 1.0,
        "speed_sensor": "tooth_wheel",
        "tooth_wheel_teeth": 60,
        "tooth_wheel_edge_error_pitches": 0.003,
    },
}
"""Named bench configurations: field overrides of :class:`BenchConfig` per name."""


def bench_preset(name: str, **overrides: Any) -> BenchConfig:
    """The named bench of :data:`BENCH_PRESETS`, with optional field overrides.

    Parameters
    ----------
    name : str
        ``"default"`` or ``"transmission"`` (see :data:`BENCH_PRESETS`).
    **overrides
        :class:`BenchConfig` fields replacing the preset's, e.g. ``inertia_kgm2=28.6``.

    Raises
    ------
    ValueError
        For an unknown name (the message lists the valid ones) or a bad field.
    """
    if name not in BENCH_PRESETS:
        raise ValueError(f"unknown bench preset {name!r}; valid: {', '.join(BENCH_PRESETS)}")
    return BenchConfig().replace(**{**BENCH_PRESETS[name], **overrides})
