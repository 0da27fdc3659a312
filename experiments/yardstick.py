"""(d) The yardstick: the best fill-ramp profile found by direct search on the simulator.

Per condition, offline, with the TRUE engagement time and jerk (:mod:`experiments.metrics`):
minimise the engagement time subject to ``max_abs_jerk <= jerk_limit``. It is the
yardstick of what is achievable, and tunes the fixed feed-forward of baselines (a) and (b)
(:func:`experiments.baselines.tune_feedforward`). The profile family it searches
(:class:`FillRampProfile`), one engagement on a fresh bench (:func:`engage`) and the
campaign's jerk limit live here too: the baselines of :mod:`experiments.baselines` use
them as well, and import them from here.

The profile family
------------------
A plain fill pulse + monotone ramp cannot lock the clutch within the jerk limit on this
bench: the driveline is rigid, so the output acceleration drops to zero at lock-up and
the 10 Hz jerk is about 22 rad/s^3 per rad/s^2 of acceleration left at lock-up; the best
monotone fill + ramp found at 40 C / 8.4 kg m2 (differential evolution, ~2000
engagements) needs 1.72 s. So the ramp here is followed by a *release* ramp that lowers
the torque before lock-up (``release_s = 0`` gives the plain fill + ramp back), and the
command then ramps to its maximum to clamp the locked clutch, as the learning
controller's command does.

The search
----------
Eight parameters (fill level and duration, hold level and duration, ramp peak and
duration, release level and duration), normalised to [0, 1] within :func:`search_bounds`.
The objective is ``t_eng + 2 * max(0, jerk / limit - 1)`` (s), ``50 + 10 * final slip``
where the clutch never synchronises. A coarse grid of :data:`_TEMPLATE_GRID` start
profiles (plus the given start) is evaluated, then Nelder-Mead (adaptive, a simplex of
0.1 of the range per parameter, restarted where it stops) runs from the best few, within
a hard budget of engagements (:data:`DEFAULT_BUDGET`, ~5 ms each for a current command,
~20 ms for a pressure command through the loop). The result is the best *feasible*
profile seen (jerk within the limit). It is a local search: different budgets or starts
find optima that differ by several percent, so treat the yardstick as "achievable", not
as a proven lower bound.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize

from experiments.metrics import engagement_time_s, max_abs_jerk, time_budget
from ilc.config import FeedforwardProfile
from plant import BenchConfig, make_bench
from plant.interface import Engagement, PressureLoop

log = logging.getLogger("clutch_ilc")

COMMAND_SAMPLE_TIME_S = 0.01
"""Sample time of every baseline command, s (the learning controller's)."""

PRESSURE_COMMAND_MAX_BAR = 12.0
"""Largest pressure command of the pressure baselines, bar (the level of the shipped
controller's lock-up tail, ``ilc.presets.default("pressure").tail.level``: the clamping
pressure; its LP may command up to ``lp.u_ub`` = 16 bar)."""

DEFAULT_BUDGET = 800
"""Engagements per yardstick search (~4-6 s for a current command)."""

SEARCH_FIELDS = ("fill_level", "fill_s", "hold_level", "hold_s", "peak_level", "ramp_s",
                 "release_level", "release_s")
"""The profile parameters the search varies (the clamp is fixed)."""


# --------------------------------------------------------------------------------------
# the profile
# --------------------------------------------------------------------------------------
MAX_PROFILE_S = 60.0
"""Longest fill-ramp profile, s (an engagement is about 1 s; the engage command's limit)."""


@dataclass(frozen=True)
class FillRampProfile:
    """Fill pulse, hold, ramp, release ramp, then a ramp to full command (clamp).

    Levels are in command units: A for ``kind="current"``, bar for ``kind="pressure"``;
    durations in s. Segments, in order: ``fill_level`` for ``fill_s``; ``hold_level`` for
    ``hold_s``; a linear ramp from ``hold_level`` to ``peak_level`` over ``ramp_s``; a
    linear ramp to ``release_level`` over ``release_s``; a linear ramp to
    ``clamp_level`` over ``clamp_ramp_s``, held for ``clamp_hold_s``.
    """

    fill_level: float
    fill_s: float
    hold_level: float
    hold_s: float
    peak_level: float
    ramp_s: float
    release_level: float
    release_s: float
    clamp_level: float
    kind: str = "current"
    clamp_ramp_s: float = 0.1
    clamp_hold_s: float = 0.8

    def __post_init__(self) -> None:
        if self.kind not in ("current", "pressure"):
            raise ValueError(f"kind must be 'current' or 'pressure', got {self.kind!r}")
        for f in dataclasses.fields(self):
            if f.name == "kind":
                continue
            v = getattr(self, f.name)
            if (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
                    or v < 0):
                raise ValueError(f"{f.name} must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        total = sum(getattr(self, f.name) for f in dataclasses.fields(self)
                    if f.name.endswith("_s"))
        if total > MAX_PROFILE_S:
            raise ValueError(f"the profile lasts {total:g} s, more than {MAX_PROFILE_S:g} s")

    def command(self, sample_time_s: float = COMMAND_SAMPLE_TIME_S) -> np.ndarray:
        """The profile sampled at ``sample_time_s`` (command units, one value per sample)."""
        segments = ((self.fill_level, self.fill_level, self.fill_s),
                    (self.hold_level, self.hold_level, self.hold_s),
                    (self.hold_level, self.peak_level, self.ramp_s),
                    (self.peak_level, self.release_level, self.release_s),
                    (self.release_level, self.clamp_level, self.clamp_ramp_s),
                    (self.clamp_level, self.clamp_level, self.clamp_hold_s))
        return FeedforwardProfile(segments=segments).command(sample_time_s)

    def window(self, sample_time_s: float = COMMAND_SAMPLE_TIME_S) -> tuple[int, int]:
        """Sample indices ``[start, stop)`` from the end of the fill pulse to the clamp."""
        def n(d: float) -> int:
            return int(round(d / sample_time_s))
        start = n(self.fill_s)
        return start, start + n(self.hold_s) + n(self.ramp_s) + n(self.release_s)

    def vector(self) -> np.ndarray:
        """The searched parameters (:data:`SEARCH_FIELDS`) as an array."""
        return np.array([getattr(self, k) for k in SEARCH_FIELDS])

    def with_vector(self, x: np.ndarray) -> FillRampProfile:
        """A copy with the searched parameters replaced by ``x``."""
        return dataclasses.replace(self, **{k: float(v) for k, v in zip(SEARCH_FIELDS, x,
                                                                          strict=True)})

    def to_dict(self) -> dict[str, Any]:
        """All fields as a plain dict (JSON-friendly)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FillRampProfile:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown profile field(s): {', '.join(unknown)}")
        return cls(**d)


def command_max(kind: str, config: BenchConfig | None = None) -> float:
    """Upper bound of a baseline command: the valve's current range (A) or 12 bar."""
    if kind == "current":
        return (config or BenchConfig()).valve_current_max_a
    return PRESSURE_COMMAND_MAX_BAR


# --------------------------------------------------------------------------------------
# evaluation
# --------------------------------------------------------------------------------------
def campaign_jerk_limit(config: BenchConfig, inner_loop: str | None = None) -> float:
    """The learning campaign's jerk limit for this plant, rad/s^3.

    ``jerk_limit_rad_s3`` of the default controller for ``inner_loop`` (the campaign's
    default when None) at the plant's input speed.
    """
    from experiments.campaign import DEFAULT_INNER_LOOP, command_kind
    from ilc.presets import default

    loop = inner_loop if inner_loop is not None else DEFAULT_INNER_LOOP
    comfort = default(command_kind(loop)).comfort_sddot_max_per_s2
    return float(config.input_speed_rad_s * comfort)


def engage(command: np.ndarray, config: BenchConfig, *, kind: str = "current",
           pressure_loop: PressureLoop | None = None, seed: int = 0) -> Engagement:
    """One engagement on a fresh bench (so the same arguments give the same traces)."""
    bench = make_bench(config, seed=seed, pressure_loop=pressure_loop)
    return bench.engage(command, COMMAND_SAMPLE_TIME_S, kind=kind)


def baseline_row(method: str, t_eng: float, jerk: float, limit: float, **extra: Any
                 ) -> dict[str, Any]:
    """The common keys of every baseline's result, plus ``extra``.

    ``t_eng`` in s (NaN: never synchronised), ``jerk`` and ``limit`` in rad/s^3;
    ``jerk_ok`` is True where the clutch synchronised within the limit.
    """
    ok = math.isfinite(t_eng) and (not math.isfinite(jerk) or jerk <= limit)
    row = {"method": method, "engagement_time_s": t_eng, "max_abs_jerk": jerk,
           "jerk_limit": limit, "jerk_ok": bool(ok), "iterations_to_converge": None}
    row.update(extra)
    return row


# --------------------------------------------------------------------------------------
# the search space
# --------------------------------------------------------------------------------------
def search_bounds(kind: str, config: BenchConfig | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of the searched parameters, command units and s.

    In the order of :data:`SEARCH_FIELDS`; ``kind`` is
    ``"current"`` (A) or ``"pressure"`` (bar).
    """
    top = command_max(kind, config)
    floor = 0.15 if kind == "current" else 0.0  # just above the valve's 133 mA dead zone
    lo = np.array([0.4 * top, 0.0, floor, 0.0, floor, 0.02, floor, 0.0])
    hi = np.array([top, 0.3, top, 0.6, top, 1.0, top, 1.0])
    return lo, hi


# levels as fractions of the command maximum, durations in s:
# hold level, hold duration, ramp peak, release level, release duration
_TEMPLATE_GRID = {
    "current": ((0.25, 0.375), (0.03, 0.19), (0.54, 0.75, 1.0), (0.21, 0.375), (0.4, 0.7)),
    "pressure": ((0.29, 0.42), (0.03, 0.19), (0.6, 0.8, 1.0), (0.27, 0.42), (0.4, 0.7)),
}
"""Coarse grid of search start profiles (fill at full command for 0.1 s, ramp 0.3 s)."""


def template_profiles(kind: str, config: BenchConfig | None = None) -> list[FillRampProfile]:
    """The coarse grid of start profiles of the search (48 profiles of ``kind``)."""
    top = command_max(kind, config)
    out = []
    for hl, hs, pk, rl, rs in itertools.product(*_TEMPLATE_GRID[kind]):
        out.append(FillRampProfile(fill_level=top, fill_s=0.1, hold_level=hl * top, hold_s=hs,
                                   peak_level=pk * top, ramp_s=0.3, release_level=rl * top,
                                   release_s=rs, clamp_level=top, kind=kind))
    return out


def objective(t_eng: float, jerk: float, limit: float, final_slip: float = 1.0) -> float:
    """The search objective, s: engagement time plus the jerk penalty.

    ``t_eng`` in s, ``jerk`` and ``limit`` in rad/s^3; ``t_eng + 2 * max(0, jerk / limit -
    1)``, or ``50 + 10 * final_slip`` where the clutch never synchronised (``t_eng`` NaN),
    so any synchronised engagement scores better than one that never locks.
    """
    if not math.isfinite(t_eng):
        return 50.0 + 10.0 * (final_slip if math.isfinite(final_slip) else 1.0)
    excess = max(0.0, jerk / limit - 1.0) if math.isfinite(jerk) else 0.0
    return t_eng + 2.0 * excess


# --------------------------------------------------------------------------------------
# the search
# --------------------------------------------------------------------------------------
class _BudgetExhausted(Exception):
    """Raised inside the objective when the engagement budget is spent."""


def yardstick(config: BenchConfig, *, kind: str = "current", budget: int = DEFAULT_BUDGET,
              start: FillRampProfile | None = None, jerk_limit: float | None = None,
              seed: int = 0, starts: int = 2, templates: bool = True,
              pressure_loop: str = "pid") -> dict[str, Any]:
    """(d) The best profile found by direct search on the simulator, with true metrics.

    Parameters
    ----------
    config : BenchConfig
        The plant (operating point included).
    kind : {"current", "pressure"}
        Current profile (A, straight to the valve) or pressure profile (bar, through the
        ``pressure_loop`` inner loop).
    budget : int
        Hard limit on simulated engagements (objective evaluations).
    start : FillRampProfile, optional
        A start profile, evaluated first and considered with the template grid.
    jerk_limit : float, optional
        rad/s^3; default :func:`campaign_jerk_limit`.
    seed : int
        Sensor-noise seed of the bench (every evaluation uses a fresh bench with it).
    starts : int
        Nelder-Mead runs from the best ``starts`` start profiles.
    templates : bool
        Include the coarse grid of :func:`template_profiles` among the start profiles.
    pressure_loop : str
        Inner loop for ``kind="pressure"`` (``experiments.valve.make_pressure_loop``).

    Returns
    -------
    dict
        The common baseline keys, plus ``profile`` (the best feasible one, or the best
        penalised one when none is feasible: ``feasible`` False), ``objective``,
        ``start_objective`` (of ``start``, NaN without one), ``evaluations``, ``wall_s``.
    """
    if budget < 1:
        raise ValueError(f"budget must be >= 1, got {budget}")
    t0 = time.perf_counter()
    limit = campaign_jerk_limit(config) if jerk_limit is None else float(jerk_limit)
    loop = None
    if kind == "pressure":
        from experiments.valve import make_pressure_loop

        loop = make_pressure_loop(pressure_loop, config, seed=seed)
    lo, hi = search_bounds(kind, config)
    base = start if start is not None else template_profiles(kind, config)[0]
    if base.kind != kind:
        raise ValueError(f"start profile is a {base.kind} profile, the search is {kind}")
    state = {"n": 0, "best": None, "best_pen": None}

    def evaluate(z: np.ndarray) -> float:
        if state["n"] >= budget:
            raise _BudgetExhausted
        zc = np.clip(z, 0.0, 1.0)
        prof = base.with_vector(lo + (hi - lo) * zc)
        state["n"] += 1
        e = engage(prof.command(), config, kind=kind, pressure_loop=loop, seed=seed)
        t_eng, jerk = engagement_time_s(e), max_abs_jerk(e)
        f = objective(t_eng, jerk, limit, float(e.truth.slip[-1]))
        rec = (f, t_eng, jerk, prof, time_budget(e))
        if math.isfinite(t_eng) and (not math.isfinite(jerk) or jerk <= limit):
            if state["best"] is None or t_eng < state["best"][1]:
                state["best"] = rec
        if state["best_pen"] is None or f < state["best_pen"][0]:
            state["best_pen"] = rec
        return f + float(np.sum(np.abs(z - zc)))  # out of the box: pushed back

    def to_z(p: FillRampProfile) -> np.ndarray:
        return np.clip((p.vector() - lo) / (hi - lo), 0.0, 1.0)

    cands = ([start] if start is not None else []) + (
        template_profiles(kind, config) if templates else [])
    if not cands:
        cands = [base]
    start_obj = math.nan
    scored = []
    try:
        for i, p in enumerate(cands):
            z = to_z(p)
            f = evaluate(z)
            if i == 0 and start is not None:
                start_obj = f
            scored.append((f, i, z))
        scored.sort(key=lambda s: (s[0], s[1]))
        picks = [s[2] for s in scored[:max(starts, 1)]]
        remaining = budget - state["n"]
        for k, z in enumerate(picks):
            stop = state["n"] + remaining // len(picks) if k < len(picks) - 1 else budget
            _nelder_mead(evaluate, z, lambda stop=stop: stop - state["n"])
    except _BudgetExhausted:
        pass
    best = state["best"] or state["best_pen"]
    f, t_eng, jerk, prof, budget_s = best
    log.info("yardstick (%s): %.3f s, jerk %.0f (limit %.0f) after %d engagements",
             kind, t_eng, jerk, limit, state["n"])
    return baseline_row("yardstick", t_eng, jerk, limit, profile=prof, objective=f,
                start_objective=start_obj, evaluations=state["n"],
                feasible=state["best"] is not None, wall_s=time.perf_counter() - t0,
                **budget_s)


def _nelder_mead(fun: Callable[[np.ndarray], float], z0: np.ndarray,
                 left: Callable[[], int], step: float = 0.1) -> np.ndarray:
    """Nelder-Mead from ``z0`` with a ``step``-sized simplex, restarted where it stops."""
    z = np.asarray(z0, dtype=float)
    while left() > z.size + 1:
        eye = np.eye(z.size)
        simplex = np.vstack([z] + [z + step * eye[k] * (1.0 if z[k] < 0.5 else -1.0)
                                   for k in range(z.size)])
        r = optimize.minimize(fun, z, method="Nelder-Mead",
                              options={"maxfev": left(), "adaptive": True, "xatol": 1e-4,
                                       "fatol": 1e-5, "initial_simplex": simplex})
        if np.allclose(r.x, z, atol=1e-4):
            break
        z = r.x
    return z
