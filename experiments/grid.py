"""The conditions of a sweep and their resume caches.

A :class:`Condition` is one learning campaign of a sweep: a grid point (oil temperature x
load inertia, :func:`expand_grid`) or a random plant drawn from
``plant.variation.VARIATION_SPREADS``. :func:`run_condition` runs, resumes or skips its
campaign (``DIR/<name>/condition.json``); :func:`run_condition_baselines` runs its
baselines (a)-(d) (``DIR/<name>/baselines.json``); the fixed feed-forward profiles tuned
once per sweep are kept in ``DIR/feedforward_tuned.json``. The runners are top-level and
picklable: they are what the workers of :mod:`experiments.executors` execute.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.cache import load_entry, save_entry
from plant import BENCH_PRESETS, BenchConfig, bench_preset
from plant.config import INERTIA_RANGE_KGM2, TEMPERATURE_RANGE_C
from plant.variation import random_overrides

log = logging.getLogger("clutch_ilc")

NOMINAL_TEMPERATURE_C = 40.0
"""Operating point of the random plants unless a single temperature is given, deg C."""
NOMINAL_INERTIA_KGM2 = 8.4
"""Operating point of the random plants unless a single inertia is given, kg m2."""

CONDITION_JSON = "condition.json"
"""Per-condition record of what its campaign folder holds (the resume key)."""
BASELINES_JSON = "baselines.json"
"""Per-condition cache of its baseline rows."""
TUNED_JSON = "feedforward_tuned.json"
"""Per-sweep cache of the two tuned fixed feed-forward profiles."""


# --------------------------------------------------------------------------------------
# conditions
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Condition:
    """One campaign of a sweep.

    Attributes
    ----------
    name : str
        Folder name, filesystem-safe: ``T40_J8.4`` for the grid, ``plant_007`` for the
        random plants.
    temperature_c : float
        Oil temperature, deg C.
    inertia_kgm2 : float
        Output (load) inertia, kg m2.
    seed : int
        Campaign seed (sensor noise).
    overrides : tuple of (str, value)
        Bench parameters that differ from the :class:`~plant.BenchConfig` defaults, JSON-safe
        (an infinite stiffness or inertia, a rigid shaft or a held input, as ``"inf"``).
    group : {"grid", "random"}
    base : str
        The bench preset the overrides apply to (:data:`plant.BENCH_PRESETS`).
    """

    name: str
    temperature_c: float
    inertia_kgm2: float
    seed: int
    overrides: tuple[tuple[str, Any], ...] = ()
    group: str = "grid"
    base: str = "default"

    def bench_config(self) -> BenchConfig:
        """The plant of this condition (temperature and inertia included)."""
        return BenchConfig.from_dict({**BENCH_PRESETS[self.base], **dict(self.overrides),
                                      "temperature_c": self.temperature_c,
                                      "inertia_kgm2": self.inertia_kgm2})

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (overrides as a dict)."""
        d = dataclasses.asdict(self)
        d["overrides"] = dict(self.overrides)
        return d


def _json_safe(v: Any) -> Any:
    """A drawn plant parameter as a JSON value (``"inf"`` for infinity)."""
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        return "inf" if v == math.inf else float(v)
    return v


def _tag(v: float) -> str:
    text = f"{v:g}".replace("-", "m").replace("+", "")
    return re.sub(r"[^A-Za-z0-9.]", "_", text)


def grid_name(temperature_c: float, inertia_kgm2: float) -> str:
    """Folder name of a grid condition, e.g. ``T40_J8.4`` (``Tm10`` for -10 C)."""
    return f"T{_tag(temperature_c)}_J{_tag(inertia_kgm2)}"


def _check_values(name: str, values: Sequence[float], *, lo: float | None = None,
                  strict: bool = False, hi: float | None = None) -> list[float]:
    out = []
    if len(values) == 0:
        raise ValueError(f"{name}: give at least one value")
    for v in values:
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be numbers, got {v!r}") from None
        if not math.isfinite(f):
            raise ValueError(f"{name} must be finite, got {v!r}")
        if lo is not None and (f <= lo if strict else f < lo):
            raise ValueError(f"{name} must be {'>' if strict else '>='} {lo:g}, got {v!r}")
        if hi is not None and f > hi:
            raise ValueError(f"{name} must be <= {hi:g}, got {v!r}")
        if f in out:
            raise ValueError(f"{name}: {v!r} is given twice")
        same = [g for g in out if _tag(g) == _tag(f)]
        if same:
            raise ValueError(f"{name}: {same[0]!r} and {f!r} name the same folder "
                             f"({_tag(f)}: six significant digits); give values that "
                             "differ there")
        out.append(f)
    return out


def expand_grid(temperatures: Sequence[float], inertias: Sequence[float],
                variations: int = 0, seed: int = 0, *,
                spreads: dict[str, tuple[str, float, float]] | None = None,
                base: str = "default") -> list[Condition]:
    """The conditions of a sweep: the grid, then ``variations`` random plants.

    Parameters
    ----------
    temperatures : sequence of float
        Oil temperatures, deg C (:data:`plant.config.TEMPERATURE_RANGE_C`: 0..150).
    inertias : sequence of float
        Load inertias, kg m2 (:data:`plant.config.INERTIA_RANGE_KGM2`: 1..1000).
    variations : int
        Number of random plants (``plant_000`` ...), drawn by ``random_config(seed + i)``
        at 40 C / 8.4 kg m2 (or the single temperature / inertia given).
    seed : int
        Campaign seed of the grid conditions; base seed of the random plants.
    spreads : dict, optional
        Spreads of the random plants (default: the whole family of
        :func:`plant.variation.random_config`, about half of it compliant with tooth
        wheels; ``plant.variation.VARIATION_SPREADS`` alone: the rigid family with
        encoders).
    base : str
        The bench preset of every condition (:data:`plant.BENCH_PRESETS`): the grid's
        plant, and the nominal plant the random ones vary.

    Returns
    -------
    list of Condition
        The grid in temperature-major order, then the random plants.

    Raises
    ------
    ValueError
        For an empty, non-finite, out-of-range or repeated value, ``variations < 0`` or
        ``seed < 0`` (numpy's generators take no negative seed).
    """
    temps = _check_values("temperatures", temperatures, lo=TEMPERATURE_RANGE_C[0],
                          hi=TEMPERATURE_RANGE_C[1])
    inert = _check_values("inertias", inertias, lo=INERTIA_RANGE_KGM2[0],
                          hi=INERTIA_RANGE_KGM2[1])
    if isinstance(variations, bool) or not isinstance(variations, int | np.integer) \
            or variations < 0:
        raise ValueError(f"variations must be an integer >= 0, got {variations!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if base not in BENCH_PRESETS:
        raise ValueError(f"bench preset {base!r} unknown; valid: {', '.join(BENCH_PRESETS)}")
    out = [Condition(grid_name(t, j), t, j, int(seed), base=base) for t in temps
           for j in inert]
    if variations:
        t0 = temps[0] if len(temps) == 1 else NOMINAL_TEMPERATURE_C
        j0 = inert[0] if len(inert) == 1 else NOMINAL_INERTIA_KGM2
        nominal = bench_preset(base, temperature_c=t0, inertia_kgm2=j0)
        width = max(3, len(str(variations - 1)))
        for i in range(variations):
            drawn = random_overrides(int(seed) + i, base=nominal, spreads=spreads)
            over = tuple((k, _json_safe(v)) for k, v in drawn.items())
            out.append(Condition(f"plant_{i:0{width}d}", t0, j0, int(seed) + i, over,
                                 group="random", base=base))
    return out


# --------------------------------------------------------------------------------------
# rows and caches
# --------------------------------------------------------------------------------------
def default_inner_loop() -> str:
    """The campaign's default inner pressure loop (imported late: campaigns are heavy)."""
    from experiments.campaign import DEFAULT_INNER_LOOP

    return DEFAULT_INNER_LOOP


def _canon(obj: Any) -> Any:
    return json.loads(json.dumps(obj))


def read_json(path: Path) -> dict | None:
    """The JSON object in ``path``, or None where it is missing, unreadable or not an object."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError):  # RecursionError: nested too deep
        return None
    return doc if isinstance(doc, dict) else None


SUMMARY_FIGURES = ("final_engagement_time_s", "final_max_abs_jerk", "converged_iteration",
                   "converged_engagement_time_s", "converged_max_abs_jerk", "jerk_limit")
"""Keys of a cached ``summary.json`` that must be numbers (or null) to be used as is."""


def _summary_mismatch(condition: Condition, summary: dict) -> str | None:
    """Why a cached ``summary.json`` is not this condition's (None: it is)."""
    for key, want in (("temperature_c", condition.temperature_c),
                      ("inertia_kgm2", condition.inertia_kgm2), ("seed", condition.seed)):
        got = summary.get(key)
        if (isinstance(got, bool) or not isinstance(got, int | float)
                or float(got) != float(want)):
            return f"says {key} = {got!r}, the condition {want!r}"
    for key in SUMMARY_FIGURES:
        v = summary.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
            return f"holds {key} = {v!r}, not a number"
    return None


def condition_conflict(condition: Condition, iterations: int, out_root: str | Path,
                       inner_loop: str | None = None) -> str | None:
    """Why running ``condition`` into ``out_root`` would replace a campaign there that
    was run with other settings (None: nothing would be lost).

    :func:`run_condition` starts a condition afresh where its folder holds a campaign of
    another plant, seed, inner loop or bench, or more iterations than asked; a sweep
    checks every condition with this first (:func:`experiments.sweep.run_sweep`), so
    finished campaigns are not overwritten by a sweep into the wrong folder.
    """
    from experiments.checkpoint import JSON_NAME

    out = Path(out_root) / condition.name
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        return None
    if not out.is_dir():
        return "a file, not a campaign folder"
    meta = read_json(out / CONDITION_JSON)
    if meta is None:  # a grid folder may hold its baselines alone; a campaign checkpoints
        return (f"a campaign without a readable {CONDITION_JSON}"
                if (out / JSON_NAME).exists() else None)
    loop = inner_loop if inner_loop is not None else default_inner_loop()
    spec = _canon({"condition": condition.to_dict(), "inner_loop": loop})
    old = meta.get("condition") if isinstance(meta.get("condition"), dict) else {}
    for key, want in spec["condition"].items():
        if old.get(key) != want:
            return f"another {key} ({old.get(key)!r}, this sweep {want!r})"
    if meta.get("inner_loop") != spec["inner_loop"]:
        return f"the inner loop {meta.get('inner_loop')!r}, this sweep {spec['inner_loop']!r}"
    done = meta.get("iterations")
    if isinstance(done, int) and not isinstance(done, bool) and done > iterations:
        ck = read_json(out / JSON_NAME) or {}
        body = ck.get("checkpoint") if isinstance(ck.get("checkpoint"), dict) else {}
        ran = body.get("done", done if meta.get("complete") else 0)
        if isinstance(ran, int) and ran > iterations:
            return f"{ran} iterations run, this sweep asks for {iterations}"
    return None


def _summary_row(condition: Condition, summary: dict, status: str, wall_s: float | None
                 ) -> dict[str, Any]:
    row: dict[str, Any] = {"name": condition.name, "group": condition.group, "status": status,
                           "error": "", "wall_s": wall_s}
    # the scalars of summary.json (its nested provenance is no column)
    row.update({k: v for k, v in summary.items() if not isinstance(v, dict | list)})
    row.update(dict(condition.overrides))
    return row


def failed_row(condition: Condition, error: BaseException | str) -> dict[str, Any]:
    """The ``sweep.csv`` row of a condition that failed; ``error`` on one line."""
    text = f"{type(error).__name__}: {error}" if isinstance(error, BaseException) else error
    return {"name": condition.name, "group": condition.group, "status": "failed",
            "error": text.replace("\n", " "), "wall_s": None,
            "temperature_c": condition.temperature_c, "inertia_kgm2": condition.inertia_kgm2,
            "seed": condition.seed, **dict(condition.overrides)}


def failed_baseline(c: Condition, method: str, limit: float, error: str) -> dict[str, Any]:
    """The ``baselines.csv`` row of a baseline that could not run; ``limit`` in rad/s^3."""
    return {"condition": c.name, "temperature_c": c.temperature_c,
            "inertia_kgm2": c.inertia_kgm2, "method": method, "status": "failed",
            "error": error.replace("\n", " "), "engagement_time_s": math.nan,
            "max_abs_jerk": math.nan, "jerk_limit": limit, "jerk_ok": False,
            "iterations_to_converge": None}


def tuned_cache(out: Path, budget: int, jerk_limit: float, base: str = "default"
                ) -> dict[str, dict] | None:
    """The tuned profiles in ``out/feedforward_tuned.json`` if tuned with these settings
    (a file without ``bench_preset`` was tuned on the default bench)."""
    d = read_json(out / TUNED_JSON)
    if d and d.get("budget") == budget and d.get("jerk_limit") == jerk_limit \
            and d.get("bench_preset", "default") == base:
        tuned = _checked_tuned(d, out / TUNED_JSON)
        if tuned is not None:
            return tuned
    shared = load_entry("tuned", _tuned_spec(budget, jerk_limit, base))
    tuned = _checked_tuned(shared, "the cache's tuned profiles")
    if tuned is not None:
        _write_tuned(out, budget, jerk_limit, tuned, base)  # the sweep's own copy
    return tuned


def _checked_tuned(d: Any, where: object) -> dict[str, dict] | None:
    """The ``current`` and ``pressure`` profiles of ``d`` where both are valid profiles of
    their kind; else None (tuned again), with a warning where they are there but bad."""
    from experiments.yardstick import FillRampProfile

    if not isinstance(d, dict) or not all(isinstance(d.get(k), dict)
                                          for k in ("current", "pressure")):
        return None
    try:
        for kind in ("current", "pressure"):
            if FillRampProfile.from_dict(d[kind]).kind != kind:
                raise ValueError(f"the {kind} profile is of kind {d[kind].get('kind')!r}")
    except (TypeError, ValueError) as exc:
        log.warning("ignoring the tuned feed-forward profiles of %s (%s): tuning again",
                    where, exc)
        return None
    return {"current": d["current"], "pressure": d["pressure"]}


def _tuned_spec(budget: int, jerk_limit: float, base: str) -> dict[str, Any]:
    return {"budget": budget, "jerk_limit": jerk_limit,
            "bench": {k: repr(v) for k, v in sorted(bench_preset(base).to_dict().items())}}


def save_tuned(out: Path, budget: int, jerk_limit: float, tuned: dict[str, dict],
               base: str = "default") -> None:
    """Keep the tuned profiles (``{"current": ..., "pressure": ...}``) for later sweeps, in
    ``out`` and in the cache folder (:mod:`experiments.cache`)."""
    _write_tuned(out, budget, jerk_limit, tuned, base)
    save_entry("tuned", _tuned_spec(budget, jerk_limit, base), tuned)


def _write_tuned(out: Path, budget: int, jerk_limit: float, tuned: dict[str, dict],
                 base: str) -> None:
    from experiments.results import save_json

    save_json(out / TUNED_JSON, {"budget": budget, "jerk_limit": jerk_limit,
                                 "bench_preset": base, **tuned})


# --------------------------------------------------------------------------------------
# one condition (runs in a worker)
# --------------------------------------------------------------------------------------
def run_condition(condition: Condition, iterations: int, out_root: str | Path,
                  inner_loop: str | None = None, *, plots: bool = True) -> dict[str, Any]:
    """Run (or resume, or skip) the campaign of one condition; return its sweep row.

    Top-level and picklable, for process pools and Dask workers.

    Parameters
    ----------
    condition : Condition
    iterations : int
        Optimized engagements of the campaign (after the feed-forward one).
    out_root : path
        The sweep folder; the campaign goes to ``out_root / condition.name``.
    inner_loop : str, optional
        ``"none"``, ``"compound"`` or ``"fuzzy-pid"``; default the campaign's default.
    plots : bool
        Write the campaign figures.

    Returns
    -------
    dict
        ``name``, ``group``, ``status`` (``ok`` or ``cached``), ``error``, ``wall_s`` (the
        campaign's compute time, s; for a resumed campaign the part run now), the
        summary.json keys and the plant overrides. Exceptions propagate (the sweep
        records them).
    """
    from experiments.campaign import (
        CHECKPOINT,
        new_campaign,
        resume,
        run_campaign,
        summary,
    )
    from experiments.results import save_json

    loop = inner_loop if inner_loop is not None else default_inner_loop()
    out = Path(out_root) / condition.name
    spec = _canon({"condition": condition.to_dict(), "inner_loop": loop})
    meta = read_json(out / CONDITION_JSON)
    same = meta is not None and {k: meta.get(k) for k in spec} == spec
    if same and meta.get("complete") and meta.get("iterations") == iterations:
        s = read_json(out / "summary.json")
        if s is not None and s.get("iterations") == iterations:
            why = _summary_mismatch(condition, s)
            if why is None:
                return _summary_row(condition, s, "cached", meta.get("wall_s"))
            log.warning("%s: summary.json %s (edited or copied?): written again from the "
                        "checkpoint", condition.name, why)
    t0 = time.perf_counter()
    state = None
    if same and (out / CHECKPOINT).exists():
        try:
            bench, state = resume(out)
        except ValueError as exc:
            log.warning("%s: unreadable checkpoint, starting afresh (%s)", condition.name, exc)
        if state is not None and state.done > iterations:
            state = None  # more iterations done than asked: start afresh
        if state is not None:
            state.iterations = iterations
    if state is None:
        (out / "summary.json").unlink(missing_ok=True)
        bench, state = new_campaign(iterations=iterations, temperature_c=condition.temperature_c,
                                    inertia_kgm2=condition.inertia_kgm2, seed=condition.seed,
                                    bench_config=condition.bench_config(), inner_loop=loop)
    out.mkdir(parents=True, exist_ok=True)
    save_json(out / CONDITION_JSON, {**spec, "iterations": iterations, "complete": False})
    run_campaign(bench, state=state, out=out, plots=plots)
    wall = time.perf_counter() - t0
    save_json(out / CONDITION_JSON, {**spec, "iterations": iterations, "complete": True,
                                     "wall_s": wall})
    return _summary_row(condition, summary(state), "ok", wall)


# --------------------------------------------------------------------------------------
# baselines of one condition (runs in a worker)
# --------------------------------------------------------------------------------------
def tune_task(kind: str, budget: int, jerk_limit: float, base: str = "default"
              ) -> dict[str, Any]:
    """Tune one fixed feed-forward profile at the nominal point of bench preset ``base``;
    its dict.

    ``kind`` is ``"current"`` (baseline (a)) or ``"pressure"`` ((b)); ``budget`` in
    engagements, ``jerk_limit`` in rad/s^3. Top-level: one of a sweep's worker tasks.
    """
    from experiments.baselines import tune_feedforward

    return tune_feedforward(kind, budget=budget, jerk_limit=jerk_limit,
                            base=bench_preset(base)).to_dict()


def run_condition_baselines(condition: Condition, out_root: str | Path,
                            tuned: dict[str, dict], *, budget: int, ilc_iterations: int,
                            jerk_limit: float) -> list[dict[str, Any]]:
    """Baselines (a)-(d) of one condition, cached in ``out_root/<name>/baselines.json``.

    Parameters
    ----------
    condition : Condition
    out_root : path
        The sweep folder.
    tuned : dict
        The tuned ``"current"`` and ``"pressure"`` profiles (``FillRampProfile.to_dict``).
    budget : int
        Engagements of the yardstick search.
    ilc_iterations : int
        Iterations of the classical ILC.
    jerk_limit : float
        The campaign's jerk limit, rad/s^3.

    Returns
    -------
    list of dict
        One ``baselines.csv`` row per method (JSON-safe; the profile as a JSON string). The
        cache is used when every argument is the same, so a resumed sweep does not repeat
        the searches.
    """
    from experiments.baselines import FillRampProfile, run_baselines
    from experiments.results import save_json

    out = Path(out_root) / condition.name
    spec = _canon({"condition": condition.to_dict(), "tuned": tuned, "budget": budget,
                   "ilc_iterations": ilc_iterations, "jerk_limit": jerk_limit})
    cached = read_json(out / BASELINES_JSON)
    if cached is not None and cached.get("spec") == spec:
        return cached["rows"]
    shared = _shared_rows(spec)
    if shared is not None:  # another sweep's, in the cache folder
        out.mkdir(parents=True, exist_ok=True)
        save_json(out / BASELINES_JSON, {"spec": spec, "rows": shared})
        return shared
    profiles = {k: FillRampProfile.from_dict(v) for k, v in tuned.items()}
    rows = run_baselines(condition.bench_config(), profiles, seed=condition.seed,
                         budget=budget, ilc_iterations=ilc_iterations, jerk_limit=jerk_limit)
    clean = []
    for r in rows:
        r = dict(r)
        prof = r.pop("profile", None)
        r["profile"] = json.dumps(prof.to_dict()) if prof is not None else ""
        r["ilc_rows"] = r.pop("rows", None)
        r.update(condition=condition.name, temperature_c=condition.temperature_c,
                 inertia_kgm2=condition.inertia_kgm2)
        clean.append(r)
    out.mkdir(parents=True, exist_ok=True)
    save_json(out / BASELINES_JSON, {"spec": spec, "rows": clean})
    save_entry("baselines", spec, clean)
    return _canon(clean)


def _shared_rows(spec: dict) -> list[dict] | None:
    """The baselines rows of ``spec`` from the cache folder (:mod:`experiments.cache`), or
    None; rows that are not one dict per method are ignored."""
    from experiments.baselines import METHODS

    rows = load_entry("baselines", spec)
    if not (isinstance(rows, list) and all(isinstance(r, dict) for r in rows)
            and sorted(str(r.get("method")) for r in rows) == sorted(METHODS)):
        return None
    return rows
