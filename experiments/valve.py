"""Valve tests of the inner pressure loops on the simulated bench; ``clutch-ilc valve``.

The tests of the pressure-hysteresis paper, section 4, and the triangle commands of the
free-fall-hook paper, sections 4-5, run with the clutch filled (every test starts with a
settling period at its initial target) and the sensor noise on; errors are measured on the
TRUE line pressure at the sensor location (``engagement.truth.pressure_bar``):

* ``steady``: the target steps through 4, 5, ..., 10, 9, ..., 4 bar (both approach
  directions), each level held 100 ms; the error is taken over the steady part of every
  hold, the last ``STEADY_WINDOW_S`` of it (the first part is the step transient).
* ``dynamic``: ramps of 0.65 bar/s from 4 to 10 bar and back; the error over both ramps.
* ``step``: 4 -> 8 bar, held 0.5 s; the error from the step on (transient included), plus
  the rise time and the error over the last 0.2 s.
* ``triangle``: 0 -> A -> 0 bar triangles of period 10 s, A = 10, 11, ..., 18 bar (the
  paper's 50..90 bar commands scaled to our 20 bar range); the hysteresis of each loop is
  the largest difference between the falling and the rising branch of the true pressure
  at the same command, within 10-90 % of A, in % of A (the full scale of that command).

Metrics: ``max_abs_error_bar``, ``mean_abs_error_bar``, ``mean_rel_error_pct`` (absolute
error over the target, where the target is above 0.5 bar).

:func:`make_pressure_loop` builds the loops the campaign and ``clutch-ilc engage`` use; the
characterisation it needs (:func:`valve_characterisation`: the quick one by default) is run
once per valve and cached, in the process and, where ``CLUTCH_ILC_CACHE`` names a
folder (:mod:`experiments.cache`), on disk.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import math
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from experiments import cache as _cache
from experiments.config import bench_only_config
from experiments.results import ARRAY_KINDS, _atomic_write, load_arrays
from identification.hysteresis import (
    EXPERIMENT_1_PEAKS_A,
    TABLES_SCHEMA,
    ValveCharacterisation,
    characterisation_from_arrays,
    characterisation_to_arrays,
    characterise_valve,
)
from identification.hysteresis_quick import characterise_valve_quick
from ilc.pressure import loop_needs_characterisation, make_loop
from plant import BenchConfig, make_bench
from plant.interface import Engagement, PressureLoop

log = logging.getLogger("clutch_ilc")

CONTROLLERS = ("static", "ff", "pid", "compound", "fuzzy-pid")
"""The inner loops of the valve tests (:func:`run_valve_test`): every loop but ``none``."""

TESTS = ("steady", "dynamic", "step", "triangle")
"""Valve tests of :func:`run_valve_test`."""

SAMPLE_TIME_S = 0.001
SETTLE_S = 1.5
"""Settling period at the initial target before every test (fills the clutch), s."""
STEADY_LEVELS_BAR = (5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 9.0, 8.0, 7.0, 6.0, 5.0, 4.0)
STEADY_HOLD_S = 0.1
STEADY_WINDOW_S = 0.05
RAMP_RATE_BAR_S = 0.65
TRIANGLE_AMPLITUDES_BAR = tuple(float(a) for a in range(10, 19))
TRIANGLE_PERIOD_S = 10.0
REL_MIN_TARGET_BAR = 0.5


# --------------------------------------------------------------------------------------
# the loops
# --------------------------------------------------------------------------------------
CHARACTERISATIONS = ("quick", "full")
"""How :func:`valve_characterisation` measures the valve: ``"quick"``
(:func:`identification.hysteresis_quick.characterise_valve_quick`, ~0.4 s on the simulated bench)
or ``"full"`` (:func:`~identification.hysteresis.characterise_valve`, experiments 1-3 as
the paper runs them, ~4 s)."""

DEFAULT_CHARACTERISATION = "quick"
"""The characterisation of the loops the campaigns, sweeps and valve tests use."""

NOT_VALVE_FIELDS = (
    "inertia_kgm2", "input_speed_rad_s", "load_torque_nm", "load_damping_nms_per_rad",
    "hub_inertia_kgm2", "shaft_stiffness_nm_per_rad", "shaft_damping_nms_per_rad",
    "input_inertia_kgm2", "governor_torque_max_nm", "governor_bandwidth_hz",
    "governor_damping_ratio", "friction_surfaces", "friction_radius_outer_m",
    "friction_radius_inner_m", "friction_mu_slip_speed_rad_s", "friction_mu",
    "friction_mu_scale", "static_friction_peak", "drag_film_min_m", "encoder_counts_per_rev",
    "speed_window_s", "encoder_timer_hz", "encoder_line_error_counts", "speed_sensor",
    "tooth_wheel_teeth", "tooth_wheel_edge_error_pitches", "tooth_wheel_timer_hz",
    "tooth_wheel_min_speed_rad_s", "temperature_noise_c")
"""Bench fields a valve characterisation does not depend on: the driveline (load, hub,
shaft, input and governor, friction pack), the speed sensors and the temperature sensor's
noise. The characterisation reads the measured current and pressure only, which the
hydraulics, the oil and those two sensors make (the noise draws do not depend on these
fields either); :func:`valve_config` sets them to their defaults, so plants that differ
only there share one characterisation. Any other field, including one added later, counts."""

CACHE_ENV = _cache.CACHE_ENV
"""Environment variable naming the cache folder (:mod:`experiments.cache`; the older
``CLUTCH_ILC_VALVE_CACHE`` is read where it is unset): characterisation tables on disk in
files ``valve-<key>.npz``, read with ``allow_pickle=False``: a file from elsewhere can hold
only numbers and is checked before use."""

_CODE = ("plant", "identification")
"""The packages whose sources compute the tables (the bench, the characterisations, quick
and full): every ``.py`` file in them is part of the cache key."""


def valve_config(bench_config: BenchConfig | None = None) -> BenchConfig:
    """``bench_config`` with the :data:`NOT_VALVE_FIELDS` at their defaults."""
    cfg = bench_config if bench_config is not None else BenchConfig()
    if not isinstance(cfg, BenchConfig):
        raise ValueError(f"bench_config must be a BenchConfig, got {type(cfg).__name__}")
    base = BenchConfig()
    return cfg.replace(**{k: getattr(base, k) for k in NOT_VALVE_FIELDS})


def _code_hash() -> str | None:
    """SHA-256 of the :data:`_CODE` sources (:func:`experiments.cache.code_hash`, which
    keeps it per process); None where they cannot be read (no cache)."""
    return _cache.code_hash(_CODE)


def cache_key(bench_config: BenchConfig, seed: int, method: str) -> str:
    """SHA-256 of what a characterisation depends on: the valve fields of the plant
    (:func:`valve_config`), the noise seed, the method and the code that computes it."""
    cfg = valve_config(bench_config).to_dict()
    doc = {"schema": TABLES_SCHEMA, "method": method, "seed": int(seed), "code": _code_hash(),
           "config": {k: repr(v) for k, v in sorted(cfg.items())}}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _cache_path(folder: Path, key: str) -> Path:
    return folder / f"valve-{key[:40]}.npz"


def load_cached(folder: Path, key: str) -> ValveCharacterisation | None:
    """The tables cached under ``key`` in ``folder``; None where there are none or the
    file is not a valid cache file for this key (it is then ignored, never executed)."""
    path = _cache_path(folder, key)
    if not path.exists():
        return None
    try:
        if not path.is_file():  # a folder or a pipe named like the file: open() would wait
            raise ValueError("it is not a regular file")
        data = load_arrays(path, kinds=ARRAY_KINDS + "U")  # headers checked first
        if str(data.get("key")) != key:
            raise ValueError("the file is for another key")
        return characterisation_from_arrays(data)
    except Exception as exc:  # noqa: BLE001 - a damaged or foreign file: recompute
        log.warning("ignoring the valve cache file %s: %s", path, exc)
        return None


def save_cached(folder: Path, key: str, char: ValveCharacterisation) -> Path:
    """Write ``char``'s tables to ``folder`` under ``key`` (atomically); the path."""
    path = _cache_path(folder, key)
    arrays = characterisation_to_arrays(char)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:  # a file object: savez would append .npz to a name
            np.savez_compressed(fh, key=np.array(key), **arrays)

    _atomic_write(path, write)  # the mode of every result file, not mkstemp's 0600
    return path


def _cache_folder() -> Path | None:
    folder = _cache.cache_folder()
    return folder if folder is not None and _code_hash() is not None else None


@lru_cache(maxsize=16)
def _characterisation(config: BenchConfig, seed: int, method: str) -> ValveCharacterisation:
    top = max(EXPERIMENT_1_PEAKS_A)
    if config.valve_current_max_a < top:  # the test's currents would leave the range
        raise ValueError(f"[bench] valve_current_max_a = {config.valve_current_max_a:g} A is "
                         f"below the valve test's {top:g} A: the hysteresis-compensating "
                         "inner loops and the compensated current command are built from "
                         f"that test: give the valve a range of at least {top:g} A")
    folder = _cache_folder()
    key = cache_key(config, seed, method) if folder is not None else ""
    if folder is not None:
        hit = load_cached(folder, key)
        if hit is not None:
            return hit
    log.info("characterising the valve (%s) for this configuration", method)
    run = characterise_valve_quick if method == "quick" else characterise_valve
    char = run(make_bench(config, seed=seed))
    if folder is not None:
        try:
            save_cached(folder, key, char)
        except OSError as exc:
            log.warning("could not write the valve cache in %s: %s", folder, exc)
    return char


def valve_characterisation(bench_config: BenchConfig | None = None, *, seed: int = 0,
                           method: str | None = None) -> ValveCharacterisation:
    """The characterisation of a simulated bench with this configuration (cached).

    Parameters
    ----------
    bench_config : BenchConfig, optional
        The plant (default ``BenchConfig()``). Only its valve fields count
        (:func:`valve_config`): a sweep over inertias, drivelines or speed sensors
        characterises each valve once.
    seed : int
        Sensor-noise seed of the characterisation bench.
    method : {"quick", "full"}, optional
        :data:`CHARACTERISATIONS`; default :data:`DEFAULT_CHARACTERISATION`.

    Returns
    -------
    ValveCharacterisation
        Cached in this process (the same object for the same valve, seed and method) and,
        where :data:`CACHE_ENV` names a folder, on disk: tables read back from there have
        no raw experiments (``experiment_1`` and ``experiment_2`` are None).
    """
    method = DEFAULT_CHARACTERISATION if method is None else method
    if method not in CHARACTERISATIONS:
        raise ValueError(f"method must be one of {CHARACTERISATIONS}, got {method!r}")
    return _characterisation(valve_config(bench_config), int(seed), method)


def make_pressure_loop(name: str, bench_config: BenchConfig | None = None, *,
                       seed: int = 0) -> PressureLoop | None:
    """A fresh inner pressure loop for a simulated bench with this configuration.

    Parameters
    ----------
    name : {"none", "static", "ff", "pid", "compound", "fuzzy-pid"}
        As for :func:`ilc.pressure.make_loop`: ``none`` is no loop (None: the controller
        commands the valve current); ``static``: the mean of the two main-loop inverses,
        open loop; ``ff``: the hysteresis feed-forward alone; ``pid``: PID alone;
        ``compound``: feed-forward + PID; ``fuzzy-pid``: the fuzzy PID with dead-zone
        compensation.
    bench_config : BenchConfig, optional
        The bench the loop will run on; its valve is characterised
        (:func:`valve_characterisation`, measured data only) once and cached, for the loops
        that need it.
    seed : int
        Sensor-noise seed of the characterisation bench.

    Returns
    -------
    PressureLoop or None
        None for ``none``.
    """
    needs = loop_needs_characterisation(name)  # ValueError for an unknown name
    i_max = (bench_config or BenchConfig()).valve_current_max_a
    char = valve_characterisation(bench_config, seed=seed) if needs else None
    return make_loop(name, char, current_max_a=i_max)


def default_pressure_loop(bench_config: BenchConfig | None = None) -> PressureLoop:
    """The inner loop used under pressure commands by default: the compound loop."""
    loop = make_pressure_loop("compound", bench_config)
    assert loop is not None
    return loop


# --------------------------------------------------------------------------------------
# the tests
# --------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ValveTest:
    """A test command at the bench rate and the samples its errors are taken over.

    Attributes
    ----------
    name : str
    target_bar : ndarray
        Pressure target, one value per bench sample (1 kHz), bar.
    evaluate : ndarray of bool
        Samples the errors are computed over.
    """

    name: str
    target_bar: np.ndarray
    evaluate: np.ndarray


def _n(seconds: float) -> int:
    return int(round(seconds / SAMPLE_TIME_S))


def make_test(name: str, *, settle_s: float = SETTLE_S, scale: float = 1.0) -> ValveTest:
    """The command of a valve test (see the module docstring).

    Parameters
    ----------
    name : {"steady", "dynamic", "step", "triangle"}
    settle_s : float
        Settling period at the initial target, s.
    scale : float
        Shortens the test (ramps, holds and triangles) by this factor, for quick runs;
        1 is the full test.
    """
    if name not in TESTS:
        raise ValueError(f"unknown valve test {name!r}; expected one of {', '.join(TESTS)}")
    if not 0 < scale <= 1:
        raise ValueError(f"scale must be within (0, 1], got {scale!r}")
    settle = np.full(_n(settle_s), 4.0)
    if name == "steady":
        levels = STEADY_LEVELS_BAR if scale >= 1 else STEADY_LEVELS_BAR[:max(
            int(len(STEADY_LEVELS_BAR) * scale), 2)]
        hold = _n(STEADY_HOLD_S)
        win = _n(STEADY_WINDOW_S)
        parts, mask = [settle], [np.zeros(settle.size, bool)]
        for lv in levels:
            parts.append(np.full(hold, lv))
            m = np.zeros(hold, bool)
            m[hold - win:] = True
            mask.append(m)
        return ValveTest(name, np.concatenate(parts), np.concatenate(mask))
    if name == "dynamic":
        lo, hi = 4.0, 4.0 + 6.0 * scale
        n = _n((hi - lo) / RAMP_RATE_BAR_S)
        up = np.linspace(lo, hi, n + 1)[1:]
        ramp = np.concatenate([up, up[::-1][1:], [lo]])
        target = np.concatenate([settle, ramp])
        mask = np.concatenate([np.zeros(settle.size, bool), np.ones(ramp.size, bool)])
        return ValveTest(name, target, mask)
    if name == "step":
        after = np.full(_n(0.5), 8.0)
        target = np.concatenate([settle, after])
        mask = np.concatenate([np.zeros(settle.size, bool), np.ones(after.size, bool)])
        return ValveTest(name, target, mask)
    amps = TRIANGLE_AMPLITUDES_BAR if scale >= 1 else TRIANGLE_AMPLITUDES_BAR[:1]
    half = _n(TRIANGLE_PERIOD_S * scale / 2.0)
    parts = [np.zeros(_n(0.2))]
    for a in amps:
        up = np.linspace(0.0, a, half + 1)[1:]
        parts += [up, up[::-1][1:], [0.0]]
    target = np.concatenate(parts)
    return ValveTest(name, target, np.ones(target.size, bool))


def error_metrics(target_bar: np.ndarray, actual_bar: np.ndarray, evaluate: np.ndarray
                  ) -> dict[str, float]:
    """Max and mean absolute error (bar) and mean relative error (%) over ``evaluate``."""
    tgt = np.asarray(target_bar, dtype=float)[evaluate]
    err = np.abs(tgt - np.asarray(actual_bar, dtype=float)[evaluate])
    rel = tgt > REL_MIN_TARGET_BAR
    return {"max_abs_error_bar": float(err.max()), "mean_abs_error_bar": float(err.mean()),
            "mean_rel_error_pct": float(100.0 * np.mean(err[rel] / tgt[rel]))
            if rel.any() else math.nan}


def triangle_hysteresis(target_bar: np.ndarray, actual_bar: np.ndarray,
                        band: tuple[float, float] = (0.1, 0.9), bins: int = 80
                        ) -> list[dict[str, float]]:
    """Hysteresis of every 0 -> A -> 0 triangle in a command: % of A (its full scale).

    The rising and falling halves are binned on the command (``bins`` levels within
    ``band`` of A); the hysteresis is the largest falling-minus-rising difference of the
    mean actual pressure per level.
    """
    tgt = np.asarray(target_bar, dtype=float)
    act = np.asarray(actual_bar, dtype=float)
    zero = tgt <= 1e-9
    starts = np.flatnonzero(zero[:-1] & ~zero[1:]) + 1
    out = []
    for s in starts:
        rest = np.flatnonzero(zero[s:])
        e = s + (rest[0] if rest.size else tgt.size - s)
        seg_t, seg_a = tgt[s:e], act[s:e]
        k = int(np.argmax(seg_t))
        amp = float(seg_t[k])
        edges = np.linspace(band[0] * amp, band[1] * amp, bins + 1)
        up = _bin_mean(seg_t[:k + 1], seg_a[:k + 1], edges)
        down = _bin_mean(seg_t[k:], seg_a[k:], edges)
        gap = down - up
        ok = np.isfinite(gap)
        h = float(np.max(np.abs(gap[ok]))) if ok.any() else math.nan
        out.append({"amplitude_bar": amp, "hysteresis_bar": h,
                    "hysteresis_pct": 100.0 * h / amp})
    return out


def _bin_mean(x: np.ndarray, y: np.ndarray, edges: np.ndarray) -> np.ndarray:
    idx = np.digitize(x, edges) - 1
    ok = (idx >= 0) & (idx < edges.size - 1)
    s = np.bincount(idx[ok], weights=y[ok], minlength=edges.size - 1)
    c = np.bincount(idx[ok], minlength=edges.size - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(c > 0, s / np.maximum(c, 1), np.nan)


def run_valve_test(test: str, controller: str, bench_config: BenchConfig | None = None, *,
                   seed: int = 0, scale: float = 1.0) -> tuple[dict[str, Any], Engagement]:
    """Run one valve test with one inner loop; returns the metrics and the engagement."""
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown valve-test controller {controller!r}; expected one of "
                         f"{', '.join(CONTROLLERS)}")
    cfg = bench_config if bench_config is not None else BenchConfig()
    spec = make_test(test, scale=scale)
    loop = make_pressure_loop(controller, cfg, seed=seed)
    bench = make_bench(cfg, pressure_loop=loop, seed=seed + 1)
    e = bench.engage(spec.target_bar, SAMPLE_TIME_S, kind="pressure")
    n = e.truth.t.size
    target, actual, mask = spec.target_bar[:n], e.truth.pressure_bar, spec.evaluate[:n]
    res: dict[str, Any] = {"test": test, "controller": controller,
                           **error_metrics(target, actual, mask)}
    if test == "step":
        k0 = int(np.flatnonzero(mask)[0])
        after = actual[k0:]
        rise = np.flatnonzero(after >= 4.0 + 0.9 * 4.0)
        res["rise_time_90_s"] = float(rise[0] * SAMPLE_TIME_S) if rise.size else math.nan
        tail = np.zeros(n, bool)
        tail[n - _n(0.2):] = True
        res["final_mean_abs_error_bar"] = error_metrics(target, actual, tail)[
            "mean_abs_error_bar"]
    if test == "triangle":
        loops = triangle_hysteresis(target, actual)
        res["triangles"] = loops
        res["hysteresis_pct"] = float(np.mean([x["hysteresis_pct"] for x in loops]))
        res["hysteresis_max_pct"] = float(np.max([x["hysteresis_pct"] for x in loops]))
    if getattr(loop, "faults", 0):
        res["held_steps"] = int(loop.faults)
    return res, e


# --------------------------------------------------------------------------------------
# figures and tables
# --------------------------------------------------------------------------------------
def plot_valve_test(test: str, runs: dict[str, tuple[dict, Engagement]], path: Path) -> Path:
    """Target and true pressure per controller (one panel each), as a PNG."""
    from experiments.plots import plt  # Agg backend

    n = len(runs)
    tri = test == "triangle"
    fig, axes = plt.subplots(n, 2 if tri else 1, figsize=(11 if tri else 9, 2.2 * n + 0.6),
                             squeeze=False, sharex="col")
    for row, (name, (res, e)) in enumerate(runs.items()):
        t = e.truth.t
        tgt = np.asarray(e.command, dtype=float)[:t.size]
        ax = axes[row, 0]
        ax.plot(t, tgt, lw=1.0, color="k", label="target")
        ax.plot(t, e.truth.pressure_bar, lw=0.8, color="C1", label="actual (true)")
        label = f"{name}: mean |e| {res['mean_abs_error_bar']:.3f} bar"
        if tri:
            label += f", hysteresis {res['hysteresis_pct']:.2f} %"
        ax.set_title(label, fontsize=9, loc="left")
        ax.set_ylabel("p [bar]")
        if test != "triangle":
            ax.set_xlim(SETTLE_S - 0.2, t[-1])
            lo, hi = float(tgt[_n(SETTLE_S):].min()), float(tgt.max())
            ax.set_ylim(lo - 0.6, hi + 0.6)
        ax.legend(fontsize=7, loc="upper right")
        if tri:
            ax2 = axes[row, 1]
            ax2.plot(tgt, e.truth.pressure_bar, lw=0.6)
            ax2.plot([0, tgt.max()], [0, tgt.max()], "k:", lw=0.8)
            ax2.set_xlabel("target [bar]")
            ax2.set_ylabel("actual [bar]")
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"valve test: {test}", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


_METRIC_COLS = ("max_abs_error_bar", "mean_abs_error_bar", "mean_rel_error_pct")


def format_table(results: dict[str, dict[str, dict]]) -> str:
    """Markdown table: a row per controller and test, like the paper's Tables 1-2."""
    lines = ["| test | controller | max abs error [bar] | mean abs error [bar] | "
             "mean rel error [%] | hysteresis [% of A] |", "|---|---|---|---|---|---|"]
    for test, per in results.items():
        for ctl, r in per.items():
            h = r.get("hysteresis_pct")
            lines.append(f"| {test} | {ctl} | {r['max_abs_error_bar']:.3f} | "
                         f"{r['mean_abs_error_bar']:.4f} | {r['mean_rel_error_pct']:.3f} | "
                         f"{'' if h is None else f'{h:.2f}'} |")
    return "\n".join(lines)


MIN_SCALE = 0.01
"""Shortest ``--scale`` of ``clutch-ilc valve``: at 1 % each slope of the triangle test
still lasts 50 ms (at 1e-9 no sample is left: no hysteresis to measure)."""


def cli_valve(args: argparse.Namespace) -> int:
    """``clutch-ilc valve``: run tests, write ``valve.json``, PNGs and a table."""
    from experiments.paths import check_output_dir
    from experiments.results import save_csv, save_json

    out: Path = check_output_dir(args.out, "--out")
    cfg = bench_only_config(args)
    seed = args.seed or 0
    tests = list(TESTS) if args.test == "all" else [args.test]
    ctls = list(CONTROLLERS) if args.controller == "all" else [args.controller]
    scale = float(getattr(args, "scale", 1.0) or 1.0)
    if not MIN_SCALE <= scale <= 1.0:
        raise ValueError(f"--scale {scale:g}: must be within {MIN_SCALE:g}..1 (shorter tests "
                         "leave too few samples to measure)")
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, dict]] = {}
    for test in tests:
        runs = {c: run_valve_test(test, c, cfg, seed=seed, scale=scale) for c in ctls}
        results[test] = {c: r for c, (r, _) in runs.items()}
        name = f"valve_{test}.png" if len(ctls) > 1 or len(tests) > 1 else "valve.png"
        plot_valve_test(test, runs, out / name)

    def strip(r: dict) -> dict:
        return {k: v for k, v in r.items() if k not in ("test", "controller")}

    if len(tests) == 1 and len(ctls) == 1:
        doc: dict[str, Any] = results[tests[0]][ctls[0]]
    elif len(tests) == 1:
        doc = {"test": tests[0], "controllers": ctls,
               **{c: strip(r) for c, r in results[tests[0]].items()}}
    else:
        doc = {"tests": tests, "controllers": ctls,
               **{t: {c: strip(r) for c, r in per.items()} for t, per in results.items()}}
    char = valve_characterisation(cfg, seed=seed)
    doc["characterisation"] = char.summary()
    doc["temperature_c"] = cfg.temperature_c
    doc["seed"] = seed
    save_json(out / "valve.json", doc)
    rows = [{"test": t, "controller": c, **r} for t, per in results.items()
            for c, r in per.items()]
    save_csv(out / "valve_table.csv", rows,
             ["test", "controller", *_METRIC_COLS, "hysteresis_pct"])
    table = format_table(results)
    (out / "valve_table.md").write_text(table + "\n")
    print(table)
    print(f"-> {out}")
    return 0
