"""Learning campaigns: feed-forward engagement, then optimize -> engage -> learn, repeated.

:func:`run_campaign` is the Python API (do-mpc style: bench, controller and a results
object meet here); ``clutch-ilc campaign`` is its command line. Results (DESIGN.md):
``iterations.csv``, ``summary.json``, ``traces.npz`` and figures. The whole state (the
controller with its models and estimator covariances, the bench's noise generator, the
rows so far) is checkpointed after every iteration, so ``--resume DIR`` continues a killed
campaign and gives the same numbers as an uninterrupted one.
"""

from __future__ import annotations

import logging
import math
import pickle
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from experiments.metrics import (
    TIME_BUDGET_COLUMNS,
    engagement_time_s,
    max_abs_jerk,
    time_budget,
)
from experiments.results import engagement_arrays, save_csv, save_json, save_npz
from ilc.controller import ControllerConfig, LearningController, Plan
from plant import BenchConfig, make_bench
from plant.interface import Engagement, PressureLoop

log = logging.getLogger("clutch_ilc")

COLUMNS = ["iteration", "engagement_time_s", "max_abs_jerk", "jerk_limit", "gamma", "p1_bar",
           "t_start_s", "t_start_predicted_s", "s1", "k1", "solve_time_s", "pressure_fit_pct",
           "slip_fit_pct", "estimation_time_s", "lp_status", "fallback", "t_contact_true_s",
           "t_lockup_true_s", "engagement_duration_s", "solve_fraction", "estimation_fraction",
           *TIME_BUDGET_COLUMNS]
"""Columns of ``iterations.csv``: the DESIGN.md contract first, then extra diagnostics
(the last five: :func:`experiments.metrics.time_budget`, from the true signals)."""

CHECKPOINT = "checkpoint.pkl"
CONVERGENCE_TOL = 0.02

DEFAULT_INNER_LOOP = "compound"
"""Inner pressure loop of a campaign unless told otherwise.

With the hysteresis-compensating compound loop under it, the LP optimizes a pressure
command and the three models are near-linear (the valve's hysteresis, dead zone and
stick-slip creep stay inside the loop); with ``"none"`` the LP drives the valve current
directly, as in the core paper's setup, and its models must absorb the valve's
nonlinearity (see the README for the measured comparison)."""


@dataclass
class CampaignState:
    """Everything needed to continue a campaign exactly where it stopped."""

    bench_config: BenchConfig
    controller: LearningController
    rng_state: dict
    seed: int
    iterations: int
    inner_loop: str
    rows: list[dict] = field(default_factory=list)
    traces: dict[str, np.ndarray] = field(default_factory=dict)
    done: int = 0
    """Engagements completed after the feed-forward one (0: only the feed-forward so far)."""
    feedforward_done: bool = False


def jerk_limit_rad_s3(controller: LearningController, input_speed_rad_s: float) -> float:
    """The comfort limit as output jerk: ``w_in * comfort_sddot_max_per_s2``, rad/s^3.

    (The LP plans with two thirds of it, ``low_level.sddot_max_per_s2``.)
    """
    return float(input_speed_rad_s * controller.config.comfort_sddot_max_per_s2)


def converged_iteration(rows: list[dict], tol: float = CONVERGENCE_TOL) -> int | None:
    """First iteration from which every later row stays within ``tol`` of the last row.

    DESIGN.md: engagement time within 2 % of the last row's, gamma and p1 within 2 % of
    their last values, and the jerk within its limit; None where there is none.
    """
    if not rows:
        return None
    last = rows[-1]

    def close(r: dict, key: str) -> bool:
        a, b = float(r[key]), float(last[key])
        return math.isfinite(a) and math.isfinite(b) and abs(a - b) <= tol * abs(b)

    first = None
    for r in reversed(rows):
        ok = (close(r, "engagement_time_s") and close(r, "gamma") and close(r, "p1_bar")
              and math.isfinite(float(r["max_abs_jerk"]))
              and float(r["max_abs_jerk"]) <= float(r["jerk_limit"]))
        if not ok:
            break
        first = int(r["iteration"])
    return first


def _row(i: int, plan: Plan, e: Engagement, report, jerk_limit: float) -> dict:
    duration = e.measurement.t[-1] + e.measurement.sample_time_s
    solve = plan.result.solve_time_s if plan.result is not None else 0.0
    lp_status = plan.result.status if plan.result is not None else "feedforward"
    return {
        "iteration": i, "engagement_time_s": engagement_time_s(e),
        "max_abs_jerk": max_abs_jerk(e), "jerk_limit": jerk_limit,
        "gamma": report.gamma, "p1_bar": report.p1_bar, "t_start_s": report.t_start_s,
        "t_start_predicted_s": report.t_start_pred_s, "s1": report.s1,
        "k1": plan.k1 if plan.k1 is not None else math.nan, "solve_time_s": solve,
        "pressure_fit_pct": report.pressure_fit_pct, "slip_fit_pct": report.slip_fit_pct,
        "estimation_time_s": report.estimation_time_s, "lp_status": lp_status,
        "fallback": int(plan.fallback), "t_contact_true_s": e.truth.contact_time_s,
        "t_lockup_true_s": e.truth.lockup_time_s, "engagement_duration_s": duration,
        "solve_fraction": solve / duration,
        "estimation_fraction": report.estimation_time_s / duration,
        **time_budget(e),
    }


def _predictions(plan: Plan, prefix: str) -> dict[str, np.ndarray]:
    r = plan.used
    if r is None:
        return {}
    return {f"{prefix}predicted_pressure_bar": r.pressure_bar, f"{prefix}predicted_slip": r.slip,
            f"{prefix}predicted_position": r.position, f"{prefix}k1": np.asarray(r.k1)}


def new_state(*, iterations: int, temperature_c: float, inertia_kgm2: float, seed: int,
              bench_config: BenchConfig | None = None,
              controller_config: ControllerConfig | None = None,
              inner_loop: str = DEFAULT_INNER_LOOP) -> CampaignState:
    """A fresh campaign: bench configuration, controller (from its poor start), seed."""
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    base = bench_config or BenchConfig()
    cfg = base.replace(temperature_c=temperature_c, inertia_kgm2=inertia_kgm2)
    ctl_cfg = controller_config or default_controller_config(inner_loop)
    controller = LearningController(ctl_cfg)
    rng = np.random.default_rng(seed)
    return CampaignState(bench_config=cfg, controller=controller,
                         rng_state=rng.bit_generator.state, seed=seed,
                         iterations=iterations, inner_loop=inner_loop)


def default_controller_config(inner_loop: str = DEFAULT_INNER_LOOP) -> ControllerConfig:
    """The default controller for a campaign with the given inner loop."""
    if inner_loop == "none":
        return ControllerConfig()
    from ilc.controller import pressure_controller_config

    return pressure_controller_config()


def _bench(state: CampaignState):
    loop: PressureLoop | None = None
    if state.inner_loop != "none":
        from experiments.valve import make_pressure_loop

        loop = make_pressure_loop(state.inner_loop, state.bench_config)
    bench = make_bench(state.bench_config, seed=state.seed, pressure_loop=loop)
    bench._rng.bit_generator.state = state.rng_state  # continue the noise sequence
    return bench


def save_checkpoint(state: CampaignState, out: Path) -> None:
    """Write the campaign state atomically to ``out/checkpoint.pkl``."""
    from experiments.results import _atomic_write

    blob = pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
    _atomic_write(out / CHECKPOINT, lambda tmp: tmp.write_bytes(blob))


def load_checkpoint(out: Path) -> CampaignState:
    """Read the campaign state of ``out``; ``ValueError`` if there is none or it is unreadable."""
    path = Path(out) / CHECKPOINT
    if not path.exists():
        raise ValueError(f"no campaign to resume in {out} ({CHECKPOINT} not found)")
    try:
        state = pickle.loads(path.read_bytes())
    except Exception as exc:  # a truncated or foreign file
        raise ValueError(f"cannot read {path}: {exc}") from exc
    if not isinstance(state, CampaignState):
        raise ValueError(f"{path} is not a clutch-ilc campaign checkpoint")
    return state


def run_campaign(state: CampaignState, out: Path | None = None, *,
                 progress: Callable[[int, int, dict], None] | None = None,
                 plots: bool = True) -> CampaignState:
    """Run (or continue) a campaign until ``state.iterations`` optimized engagements.

    Parameters
    ----------
    state : CampaignState
        From :func:`new_state` or :func:`load_checkpoint`.
    out : Path, optional
        Result folder: checkpoint after every engagement, result files at the end.
    progress : callable, optional
        Called as ``progress(done, total, row)`` after every engagement.
    plots : bool
        Write the figures at the end.
    """
    bench = _bench(state)
    ctl = state.controller
    kind = ctl.config.command_kind
    ts = ctl.sample_time_s
    limit = jerk_limit_rad_s3(ctl, state.bench_config.input_speed_rad_s)
    total = state.iterations
    if not state.feedforward_done:
        plan = ctl.feedforward_plan()
        e = bench.engage(plan.command, ts, kind=kind)
        report = ctl.initialise(plan, e.measurement)
        row = _row(0, plan, e, report, limit)
        state.rows.append(row)
        state.traces.update(engagement_arrays(e, "it00_"))
        state.feedforward_done = True
        _commit(state, bench, out)
        if progress:
            progress(0, total, row)
    while state.done < total:
        i = state.done + 1
        t0 = time.perf_counter()
        plan = ctl.plan()
        wall_solve = time.perf_counter() - t0
        e = bench.engage(plan.command, ts, kind=kind)
        report = ctl.learn(plan, e.measurement)
        row = _row(i, plan, e, report, limit)
        row["plan_wall_s"] = wall_solve
        state.rows.append(row)
        state.traces.update(engagement_arrays(e, f"it{i:02d}_"))
        state.traces.update(_predictions(plan, f"it{i:02d}_"))
        state.done = i
        _commit(state, bench, out)
        if progress:
            progress(i, total, row)
    if out is not None:
        write_results(state, out, plots=plots)
    return state


def _commit(state: CampaignState, bench, out: Path | None) -> None:
    state.rng_state = bench._rng.bit_generator.state
    if out is not None:
        save_checkpoint(state, out)


def summary(state: CampaignState) -> dict:
    """The ``summary.json`` content (DESIGN.md keys first)."""
    rows = [r for r in state.rows if r["iteration"] >= 1]
    last = rows[-1] if rows else state.rows[-1]
    first = rows[0] if rows else last
    conv = converged_iteration(rows)
    conv_row = next((r for r in rows if r["iteration"] == conv), None)
    ctl = state.controller
    return {
        "iterations": len(rows), "temperature_c": state.bench_config.temperature_c,
        "inertia_kgm2": state.bench_config.inertia_kgm2, "jerk_limit": last["jerk_limit"],
        "final_engagement_time_s": last["engagement_time_s"],
        "final_max_abs_jerk": last["max_abs_jerk"], "converged_iteration": conv,
        "first_engagement_time_s": first["engagement_time_s"],
        "first_max_abs_jerk": first["max_abs_jerk"],
        "converged_engagement_time_s": conv_row["engagement_time_s"] if conv_row else None,
        "converged_max_abs_jerk": conv_row["max_abs_jerk"] if conv_row else None,
        "final_gamma": last["gamma"], "final_p1_bar": last["p1_bar"],
        "seed": state.seed, "inner_loop": state.inner_loop,
        "command_kind": ctl.config.command_kind, "solver": ctl.config.low_level.solver_name,
        "median_solve_fraction": float(np.median([r["solve_fraction"] for r in rows]))
        if rows else None,
        "median_estimation_fraction": float(np.median([r["estimation_fraction"] for r in rows]))
        if rows else None,
        "synchronised_from_3": all(math.isfinite(r["engagement_time_s"]) for r in rows
                                   if r["iteration"] >= 3),
    }


def write_results(state: CampaignState, out: Path, *, plots: bool = True) -> None:
    """``iterations.csv``, ``summary.json``, ``traces.npz`` and (optionally) the figures."""
    out.mkdir(parents=True, exist_ok=True)
    save_csv(out / "iterations.csv", state.rows, COLUMNS)
    save_json(out / "summary.json", summary(state))
    save_npz(out / "traces.npz", state.traces)
    if plots:
        from experiments.plots import plot_campaign

        plot_campaign(state, out)


# ---- command line -------------------------------------------------------------------------
def cli_campaign(args) -> int:
    """``clutch-ilc campaign``: run or resume a campaign, write results, print a summary."""
    out: Path = args.out
    if args.resume is not None:
        out = args.resume
        state = load_checkpoint(out)
        log.info("resuming %s after %d of %d iterations", out, state.done, state.iterations)
        if args.iterations is not None and args.iterations != state.iterations:
            raise ValueError(f"--iterations {args.iterations} differs from the resumed "
                             f"campaign's {state.iterations}")
    else:
        if out is None:
            raise ValueError("--out DIR is required (or --resume DIR)")
        if (out / CHECKPOINT).exists() and not args.force:
            raise ValueError(f"{out} already holds a campaign: use --resume {out} or --force")
        bench_cfg = None
        ctl_cfg = default_controller_config(args.inner_loop)
        if args.config is not None:
            from experiments.config import load_config

            bench_cfg, ctl_cfg = load_config(args.config, ctl_cfg)
        if args.solver is not None:
            ll = ctl_cfg.low_level.replace(solver=args.solver,
                                           path="auto" if args.solver != "HIGHS"
                                           else ctl_cfg.low_level.path)
            ctl_cfg = ctl_cfg.replace(low_level=ll)
        state = new_state(iterations=args.iterations or 12, temperature_c=args.temperature,
                          inertia_kgm2=args.inertia, seed=args.seed, bench_config=bench_cfg,
                          controller_config=ctl_cfg, inner_loop=args.inner_loop)
    bar = None
    try:
        from tqdm import tqdm

        bar = tqdm(total=state.iterations + 1, initial=state.done + int(state.feedforward_done),
                   desc="campaign", unit="eng", leave=False, disable=args.quiet)
    except ImportError:  # pragma: no cover - tqdm is a dependency
        pass

    def progress(i: int, total: int, row: dict) -> None:
        if bar is not None:
            bar.update(1)
            bar.set_postfix(t_eng=f"{row['engagement_time_s']:.3f}",
                            jerk=f"{row['max_abs_jerk']:.0f}")

    run_campaign(state, out, progress=progress, plots=not args.no_plots)
    if bar is not None:
        bar.close()
    if not args.quiet:
        print(format_summary(state, out))
    return 0


def format_summary(state: CampaignState, out: Path) -> str:
    """A one-screen summary of a campaign."""
    s = summary(state)
    lines = [f"clutch-ilc campaign: {s['temperature_c']:g} C, {s['inertia_kgm2']:g} kg m2, "
             f"inner loop {s['inner_loop']}, seed {s['seed']} -> {out}",
             f"{'it':>3} {'t_eng[s]':>9} {'jerk':>8} {'gamma':>7} {'p1[bar]':>8} "
             f"{'t_start':>8} {'t*_start':>8} {'s1':>6} {'K1':>4} {'solve[s]':>8} "
             f"{'p_fit%':>7} {'s_fit%':>7}"]
    for r in state.rows:
        lines.append(
            f"{r['iteration']:>3} {r['engagement_time_s']:>9.3f} {r['max_abs_jerk']:>8.0f} "
            f"{r['gamma']:>7.3f} {r['p1_bar']:>8.2f} {r['t_start_s']:>8.3f} "
            f"{r['t_start_predicted_s']:>8.3f} {r['s1']:>6.3f} {_int(r['k1']):>4} "
            f"{r['solve_time_s']:>8.3f} {r['pressure_fit_pct']:>7.1f} {r['slip_fit_pct']:>7.1f}")
    conv = s["converged_iteration"]
    lines.append(f"jerk limit {s['jerk_limit']:.0f} rad/s^3; converged at iteration "
                 f"{conv if conv is not None else 'none'}; final engagement "
                 f"{s['final_engagement_time_s']:.3f} s, jerk {s['final_max_abs_jerk']:.0f}")
    return "\n".join(lines)


def _int(v) -> str:
    try:
        return str(int(v))
    except (TypeError, ValueError):
        return "-"
