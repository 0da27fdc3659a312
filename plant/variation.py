"""Plant-to-plant variation: the random plant family of robustness sweeps.

:func:`random_config` draws a plant from the documented spreads, reproducibly from its
seed: wear, friction, springs, gap, valve hysteresis and noise for every plant
(:data:`VARIATION_SPREADS`), and for some a compliant driveline with tooth-wheel sensors and
a governed input (:class:`DrivelineSpreads`). Tuning uses seeds 1000 and above; reports use
seeds 0-99, which no tuning saw.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from plant.config import TOOTH_WHEEL_TEETH_RANGE, BenchConfig, _is_number, shaft_for_mode

VARIATION_SPREADS: dict[str, tuple[str, float, float]] = {
    # field: (kind, low, high); "scale" multiplies the base value, "uniform" draws the value
    "friction_mu_scale": ("scale", 0.85, 1.15),          # lining wear / oil ageing, +-15 %
    "return_spring_preload_n": ("scale", 0.90, 1.10),    # spring tolerance and set, +-10 %
    "return_spring_rate_n_per_m": ("scale", 0.90, 1.10),
    "piston_gap_m": ("scale", 0.85, 1.25),               # plate wear opens the gap
    "valve_hysteresis_width_bar": ("uniform", 0.3, 0.5),  # [HYS]: 0.3-0.5 bar
    "pressure_noise_bar": ("scale", 0.5, 1.5),
}
"""Continuous spreads of :func:`random_config`, applied to every plant: kind, low, high."""


@dataclass(frozen=True)
class DrivelineSpreads:
    """Categorical and driveline part of the random plant family (:func:`random_config`).

    With probability ``compliant_probability`` a plant gets a compliant shaft designed for
    a mode drawn in ``mode_frequency_hz`` and ``damping_ratio`` (at the base load inertia,
    see :func:`shaft_for_mode`), a hub of ``hub_inertia_kgm2`` and tooth-wheel speed
    sensors (teeth drawn as integers in ``tooth_wheel_teeth``, inclusive; edge errors in
    ``tooth_wheel_edge_error_pitches``); otherwise it keeps the base's driveline and
    sensors. Independently, with probability ``governed_probability`` the input gets a
    finite inertia and a speed governor drawn from the last three ranges; otherwise it
    keeps the base's input. Ranges are (low, high), drawn uniformly.
    """

    compliant_probability: float = 0.6      # at least half of seeds 0-99 and 1000-1099
    mode_frequency_hz: tuple[float, float] = (5.0, 20.0)     # transmission first modes
    damping_ratio: tuple[float, float] = (0.05, 0.20)
    hub_inertia_kgm2: tuple[float, float] = (0.5, 2.0)       # a light hub: 2-25 % of J_L
    tooth_wheel_teeth: tuple[int, int] = TOOTH_WHEEL_TEETH_RANGE
    tooth_wheel_edge_error_pitches: tuple[float, float] = (0.001, 0.005)  # 0.1-0.5 %
    governed_probability: float = 0.5
    input_inertia_kgm2: tuple[float, float] = (1.5, 5.0)     # engine or motor and drum
    governor_torque_max_nm: tuple[float, float] = (1500.0, 3000.0)  # ~10 % droop at 28.6
    governor_bandwidth_hz: tuple[float, float] = (2.0, 8.0)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_probability"):
                if not (_is_number(v) and 0.0 <= v <= 1.0):
                    raise ValueError(f"{f.name} must be within 0..1, got {v!r}")
            elif not (isinstance(v, tuple) and len(v) == 2 and all(_is_number(x) for x in v)
                      and 0 <= v[0] <= v[1]):
                raise ValueError(f"{f.name} must be a (low, high) pair with 0 <= low <= high, "
                                 f"got {v!r}")


DRIVELINE_SPREADS = DrivelineSpreads()
"""Default driveline part of the random family: 60 % compliant with tooth wheels (54 of
seeds 0-99, 60 of 1000-1099), 50 % with a governed input."""

DRIVELINE_KEY = "driveline"
"""Key of a :class:`DrivelineSpreads` in the ``spreads`` dict of :func:`random_config`."""


def random_overrides(seed: int, base: BenchConfig | None = None,
                     spreads: dict[str, Any] | None = None) -> dict[str, Any]:
    """The fields :func:`random_config` draws for ``seed``, as a dict of overrides.

    Parameters are those of :func:`random_config`; ``base.replace(**random_overrides(...))``
    is ``random_config(...)``. The dict holds every drawn field (also the driveline fields of
    a plant that keeps the base's), so it reproduces the plant on its own.
    """
    import numpy as np

    from plant.config import check_seed

    seed = check_seed(seed)
    if base is not None and not isinstance(base, BenchConfig):
        raise ValueError(f"base must be a BenchConfig, got {type(base).__name__}")
    base = base or BenchConfig()
    if spreads is None:
        spreads = {**VARIATION_SPREADS, DRIVELINE_KEY: DRIVELINE_SPREADS}
    rng = np.random.default_rng(seed)
    overrides: dict[str, Any] = {}
    # the continuous spreads first: a seed draws the same values as before the driveline
    for name, spread in spreads.items():
        if name == DRIVELINE_KEY:
            continue
        try:
            kind, lo, hi = spread
        except (TypeError, ValueError):
            raise ValueError(f"bad spread for {name}: {spread!r}") from None
        if kind not in ("scale", "uniform") or not lo <= hi:
            raise ValueError(f"bad spread for {name}: {(kind, lo, hi)!r}")
        draw = float(rng.uniform(lo, hi))
        overrides[name] = getattr(base, name) * draw if kind == "scale" else draw
    dl = spreads.get(DRIVELINE_KEY)
    if dl is not None:
        if not isinstance(dl, DrivelineSpreads):
            raise ValueError(f"spreads[{DRIVELINE_KEY!r}] must be a DrivelineSpreads, "
                             f"got {type(dl).__name__}")
        overrides.update(_draw_driveline(rng, base, dl))
    return overrides


def _draw_driveline(rng: Any, base: BenchConfig, dl: DrivelineSpreads) -> dict[str, Any]:
    # every number is drawn whatever the category, so one draw does not shift the others
    compliant = bool(rng.uniform() < dl.compliant_probability)
    f_hz = float(rng.uniform(*dl.mode_frequency_hz))
    zeta = float(rng.uniform(*dl.damping_ratio))
    j_hub = float(rng.uniform(*dl.hub_inertia_kgm2))
    teeth = int(rng.integers(dl.tooth_wheel_teeth[0], dl.tooth_wheel_teeth[1] + 1))
    edge_error = float(rng.uniform(*dl.tooth_wheel_edge_error_pitches))
    governed = bool(rng.uniform() < dl.governed_probability)
    j_in = float(rng.uniform(*dl.input_inertia_kgm2))
    t_max = float(rng.uniform(*dl.governor_torque_max_nm))
    bandwidth = float(rng.uniform(*dl.governor_bandwidth_hz))
    out: dict[str, Any] = {}
    if compliant:
        k, d = shaft_for_mode(f_hz, zeta, j_hub, base.inertia_kgm2)
        out.update(hub_inertia_kgm2=j_hub, shaft_stiffness_nm_per_rad=k,
                   shaft_damping_nms_per_rad=d, speed_sensor="tooth_wheel",
                   tooth_wheel_teeth=teeth, tooth_wheel_edge_error_pitches=edge_error)
    else:
        out.update({n: getattr(base, n) for n in (
            "hub_inertia_kgm2", "shaft_stiffness_nm_per_rad", "shaft_damping_nms_per_rad",
            "speed_sensor", "tooth_wheel_teeth", "tooth_wheel_edge_error_pitches")})
    if governed:
        out.update(input_inertia_kgm2=j_in, governor_torque_max_nm=t_max,
                   governor_bandwidth_hz=bandwidth)
    else:
        out.update({n: getattr(base, n) for n in (
            "input_inertia_kgm2", "governor_torque_max_nm", "governor_bandwidth_hz")})
    return out


def random_config(seed: int, base: BenchConfig | None = None,
                  spreads: dict[str, Any] | None = None) -> BenchConfig:
    """A randomly varied plant, reproducible from ``seed``.

    Parameters
    ----------
    seed : int
        Seed of the draw (a numpy Generator); the same seed gives the same plant.
    base : BenchConfig, optional
        The nominal plant (default: :class:`BenchConfig` defaults). Temperature and inertia
        are taken from it unchanged (they are the sweep's grid axes); a compliant plant's
        shaft is designed at ``base.inertia_kgm2``.
    spreads : dict, optional
        ``{field: ("scale" | "uniform", low, high)}``, each factor or value drawn uniformly in
        [low, high], plus optionally ``"driveline": DrivelineSpreads(...)`` for the
        categorical part. Default: :data:`VARIATION_SPREADS` and :data:`DRIVELINE_SPREADS`,
        so about 60 % of the plants are compliant with tooth wheels. A dict without the
        ``"driveline"`` key (e.g. ``VARIATION_SPREADS`` itself) varies only its fields, as
        before the driveline existed; the continuous draws of a seed are the same either way.
    """
    base = base or BenchConfig()
    return base.replace(**random_overrides(seed, base, spreads))
