"""Campaign-level speed: where the time of a learning campaign and of a sweep goes.

A campaign here is the loop of ``experiments.campaign.run_campaign`` written with
:mod:`ilc` and :mod:`plant` directly (benchmarks do not import experiments): the valve
characterisation that builds the compound inner loop, then the feed-forward engagement and
``iterations`` optimised ones, each timed in four parts:

``simulate``
    ``bench.engage`` (the 1 kHz compound pressure loop and the integrator);
``plan``
    ``controller.plan()`` (the K1 search, one LP per candidate);
``estimate``
    the estimators' update inside ``controller.learn`` (``LearnReport.estimation_time_s``);
``bookkeeping``
    the rest of ``learn`` (model data, contact detection, fits, laws) and of the loop.

What a sweep adds on top (result rows, traces, checkpoints, figures) is experiments' and is
not timed here. Sweep throughput is the same per-condition work, a quick characterisation and
a campaign on a random plant, run on a local process pool (``concurrent.futures``), in
conditions per minute.

Run ``python -m benchmarks.campaign`` (or ``clutch-ilc bench``).
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing as mp
import os
import statistics
import time
from dataclasses import dataclass, field

import numpy as np

from identification.hysteresis import characterise_valve
from identification.hysteresis_quick import characterise_valve_quick
from ilc.controller import LearningController
from ilc.presets import default
from ilc.pressure import make_loop
from plant import BenchConfig, make_bench, random_config

PARTS = ("simulate", "plan", "estimate", "bookkeeping")
"""The parts of an engagement's time (see the module docstring)."""


@dataclass
class CampaignTiming:
    """Wall times of one benchmark campaign, s.

    Attributes
    ----------
    characterisation_s : float
        The valve characterisation (quick) and the loop built from it.
    parts : dict of str to list of float
        Per engagement (feed-forward first), the time of each of :data:`PARTS`.
    total_s : float
        The whole campaign after the characterisation.
    lps_per_plan : list of int
        LPs the K1 search solved per optimised engagement.
    k1 : list of int or None
        K1* per optimised engagement.
    """

    characterisation_s: float
    parts: dict[str, list[float]] = field(default_factory=dict)
    total_s: float = 0.0
    lps_per_plan: list[int] = field(default_factory=list)
    k1: list[int | None] = field(default_factory=list)


def benchmark_campaign(config: BenchConfig | None = None, *, iterations: int = 12,
                       seed: int = 0) -> CampaignTiming:
    """One campaign with the compound inner loop on a simulated bench, timed by part.

    Parameters
    ----------
    config : BenchConfig, optional
        The plant (default: the nominal bench, 40 C, 8.4 kg m2).
    iterations : int
        Optimised engagements after the feed-forward one.
    seed : int
        Sensor-noise seed of the bench (the characterisation uses seed 0, as a campaign).
    """
    cfg = config if config is not None else BenchConfig()
    t0 = time.perf_counter()
    char = characterise_valve_quick(make_bench(cfg, seed=0))
    loop = make_loop("compound", char, current_max_a=cfg.valve_current_max_a)
    timing = CampaignTiming(characterisation_s=time.perf_counter() - t0,
                            parts={p: [] for p in PARTS})
    bench = make_bench(cfg, seed=seed, pressure_loop=loop)
    ctl = LearningController(default("pressure"))
    ts = ctl.sample_time_s
    start = time.perf_counter()
    for i in range(iterations + 1):
        t_a = time.perf_counter()
        plan = ctl.feedforward_plan() if i == 0 else ctl.plan()
        t_b = time.perf_counter()
        e = bench.engage(plan.command, ts, kind="pressure")
        t_c = time.perf_counter()
        report = ctl.initialise(plan, e.measurement) if i == 0 else ctl.learn(plan,
                                                                               e.measurement)
        t_d = time.perf_counter()
        timing.parts["simulate"].append(t_c - t_b)
        timing.parts["plan"].append(t_b - t_a if i else 0.0)
        timing.parts["estimate"].append(report.estimation_time_s)
        timing.parts["bookkeeping"].append(t_d - t_c - report.estimation_time_s
                                           + (t_b - t_a if i == 0 else 0.0))
        if i:
            timing.lps_per_plan.append(plan.result.n_lps if plan.result is not None else 0)
            timing.k1.append(plan.k1)
    timing.total_s = time.perf_counter() - start
    return timing


def _condition(index: int, iterations: int) -> float:
    """One sweep condition: random plant ``index`` (40 C, 8.4 kg m2); its wall time, s.
    The controller's log (what it learned of the plant) is not the benchmark's output: only
    errors reach the console from the pool's workers."""
    for name in ("ilc", "identification"):
        logging.getLogger(name).setLevel(logging.ERROR)
    t0 = time.perf_counter()
    benchmark_campaign(random_config(index), iterations=iterations, seed=index)
    return time.perf_counter() - t0


def sweep_throughput(conditions: int = 4, *, workers: int = 2, iterations: int = 12,
                     warm_up: bool = True) -> dict[str, float]:
    """Conditions per minute on a local process pool (the work of a sweep's conditions).

    Each condition is a quick characterisation and a campaign of ``iterations`` on random
    plant ``i`` (:func:`plant.random_config`); with ``warm_up`` the pool runs one short
    campaign per worker first (imports and compiled kernels), so the figure is the steady
    rate of a long sweep. Returns ``sweep_conditions_per_min``, ``sweep_condition_wall_s``
    (median wall time of one condition in the pool), ``sweep_workers`` and
    ``sweep_conditions``.
    """
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        if warm_up:
            list(pool.map(_condition, [1000 + k for k in range(workers)], [1] * workers))
        t0 = time.perf_counter()
        walls = list(pool.map(_condition, range(conditions), [iterations] * conditions))
        wall = time.perf_counter() - t0
    return {"sweep_conditions_per_min": 60.0 * conditions / wall,
            "sweep_condition_wall_s": float(statistics.median(walls)),
            "sweep_workers": workers, "sweep_conditions": conditions}


def _median_ms(values: list[float]) -> float:
    return 1e3 * float(np.median(values)) if values else float("nan")


def run_campaign_benchmark(repeats: int = 3, quick: bool = False) -> dict:
    """The ``bench.json`` keys of the campaign benchmark.

    Parameters
    ----------
    repeats : int
        Campaigns timed after a warm-up one (the best of them is reported, which is the
        least disturbed by other load on the machine); quick characterisations timed.
    quick : bool
        A smoke run (CI): 3 iterations, no full characterisation, one pool condition of
        one iteration per worker, no pool warm-up.

    Returns
    -------
    dict
        ``campaign_*``: the characterisation (``campaign_characterisation_s``), the
        campaign after it (``campaign_total_s``, 12 iterations), medians and means per
        optimised engagement of every part (``campaign_<part>_ms``,
        ``campaign_<part>_mean_ms``) and the median of the LPs per plan;
        ``characterisation_quick_s`` (median of ``repeats``), ``characterisation_full_s``
        (one, not in quick mode); the :func:`sweep_throughput` keys.
    """
    n = max(int(repeats), 1)
    iterations = 3 if quick else 12
    benchmark_campaign(iterations=1)  # warm-up: kernels, imports, HiGHS
    runs = [benchmark_campaign(iterations=iterations) for _ in range(1 if quick else n)]
    best = min(runs, key=lambda r: r.total_s)
    out: dict = {"campaign_iterations": iterations,
                 "campaign_characterisation_s": min(r.characterisation_s for r in runs),
                 "campaign_total_s": best.total_s,
                 "campaign_with_characterisation_s": best.total_s + best.characterisation_s}
    for p in PARTS:
        out[f"campaign_{p}_ms"] = _median_ms(best.parts[p][1:])
        # the mean too: a median hides the few engagements that cost (first plans, the
        # model updates before the models are kept)
        vals = best.parts[p][1:]
        out[f"campaign_{p}_mean_ms"] = 1e3 * float(np.mean(vals)) if vals else float("nan")
    out["campaign_feedforward_ms"] = 1e3 * sum(best.parts[p][0] for p in PARTS)
    out["campaign_lps_per_plan"] = float(np.median(best.lps_per_plan))
    out["campaign_plan_max_ms"] = 1e3 * max(best.parts["plan"][1:])
    chars = [r.characterisation_s for r in runs]
    if not quick:
        for _ in range(n):
            t0 = time.perf_counter()
            characterise_valve_quick(make_bench(seed=0))
            chars.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        characterise_valve(make_bench(seed=0))
        out["characterisation_full_s"] = time.perf_counter() - t0
    out["characterisation_quick_s"] = float(statistics.median(chars))
    workers = min(2, os.cpu_count() or 1)
    out.update(sweep_throughput(workers if quick else 4, workers=workers,
                                iterations=1 if quick else 12, warm_up=not quick))
    return out


if __name__ == "__main__":
    for key, value in run_campaign_benchmark().items():
        print(f"{key:34s} {value:.4g}" if isinstance(value, float) else f"{key:34s} {value}")
