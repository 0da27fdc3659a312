"""Learning campaigns on any bench: feed-forward engagement, then plan -> engage -> learn.

:func:`run_campaign` is the Python API (do-mpc style: a bench, a controller and a
:class:`CampaignState` meet here; the loop can equally be written by hand, see
``experiments/examples/learning_campaign.py``); ``clutch-ilc campaign`` is its command line.
It takes any :class:`plant.interface.Bench`, touches no private attribute, and leaves the
truth-based columns NaN where an engagement has no ``truth`` (a real bench). Result files:
``iterations.csv``, ``summary.json``, ``traces.npz`` and figures; the state is checkpointed
after every engagement, so ``--resume DIR`` continues a killed campaign with the same
numbers as an uninterrupted one (where the bench can save and restore its noise generator:
``get_state()`` / ``set_state()``).
"""

from __future__ import annotations

import logging
import math
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from experiments.checkpoint import JSON_NAME, CampaignState
from experiments.export import iteration_record
from experiments.metrics import (
    MEASURED_COLUMNS,
    TIME_BUDGET_COLUMNS,
    engagement_time_s,
    max_abs_jerk,
    measured_metrics,
    time_budget,
)
from experiments.results import engagement_arrays, save_csv, save_json, save_npz, tidy
from experiments.validation import VALIDATION_COLUMNS, planned_command
from ilc.controller import LearningController, Plan
from plant import BenchConfig, make_bench
from plant.interface import Bench, Engagement

log = logging.getLogger("clutch_ilc")

COLUMNS = ["iteration", "engagement_time_s", "max_abs_jerk", "jerk_limit", "gamma", "p1_bar",
           "t_start_s", "t_start_predicted_s", "s1", "k1", "solve_time_s", "pressure_fit_pct",
           "slip_fit_pct", "estimation_time_s", "lp_status", "fallback", "t_contact_true_s",
           "t_lockup_true_s", "engagement_duration_s", "solve_fraction", "estimation_fraction",
           *TIME_BUDGET_COLUMNS, *MEASURED_COLUMNS, *VALIDATION_COLUMNS]
"""Columns of ``iterations.csv``: the result-file contract first, then diagnostics (five of
:func:`experiments.metrics.time_budget`, from the true signals), the engagement time, jerk
and output-motion time from the sensors alone (:func:`experiments.metrics.measured_metrics`:
filled with truth or without), and last the out-of-sample fits of the models of the
previous engagement on this one (:func:`experiments.validation.validation_columns`; computed
when the files are written). ``pressure_fit_pct`` / ``slip_fit_pct`` are the fits of the
LP's plan, ``engagement_duration_s`` the length of the record (the command with its lock-up
tail), not the engagement time."""

CHECKPOINT = JSON_NAME
"""The checkpoint's file (with the traces in ``checkpoint.traces/``):
:mod:`experiments.checkpoint`."""
CONVERGENCE_TOL = 0.02
"""Relative band of the convergence rule (engagement time, gamma and p1)."""

DEFAULT_INNER_LOOP = "compound"
"""Inner pressure loop of a campaign on the simulated bench unless told otherwise: with the
hysteresis-compensating compound loop under it the LP optimises a pressure command and the
models stay near-linear; ``"none"`` drives the valve current directly (the paper's setup)."""


def nominal_input_speed_rad_s(bench: Bench, e: Engagement) -> float:
    """The input speed the comfort limit refers to, rad/s.

    A bench may declare it (``input_speed_rad_s``, or ``config.input_speed_rad_s`` as the
    simulated bench does); otherwise the median measured input speed over the first 50 ms.
    """
    from experiments.benches import declared

    v = declared(bench, "input_speed_rad_s")
    if v is not None and v > 0:
        return v
    m = e.measurement
    head = m.speed_in_rad_s[m.t < m.t[0] + 0.05]
    head = head[np.isfinite(head)]
    return float(np.median(head)) if head.size else math.nan


def jerk_limit_rad_s3(controller: LearningController, input_speed_rad_s: float) -> float:
    """The comfort limit as output jerk: ``w_in * comfort_sddot_max_per_s2``, rad/s^3."""
    return float(input_speed_rad_s * controller.config.comfort_sddot_max_per_s2)


def converged_iteration(rows: list[dict], tol: float = CONVERGENCE_TOL) -> int | None:
    """First iteration from which every later row stays within ``tol`` of the last row.

    The convergence rule: the engagement time within 2 % of the last row's, gamma and p1
    within 2 % of their last values, and the jerk within its limit, in that row and every
    later one; None where there is none. An optimised engagement that repeated the
    feed-forward command because the low level never had an answer (``fallback`` and no
    K1*) has learned nothing and is not converged: a campaign whose every plan fell back
    repeats one command, and would otherwise count as converged at iteration 1.
    """
    if not rows:
        return None
    last = rows[-1]

    def close(r: dict, key: str) -> bool:
        a, b = float(r[key]), float(last[key])
        return math.isfinite(a) and math.isfinite(b) and abs(a - b) <= tol * abs(b)

    def repeated_feedforward(r: dict) -> bool:
        return (int(r["iteration"]) >= 1 and bool(int(float(r.get("fallback", 0))))
                and not math.isfinite(float(r.get("k1", math.nan))))

    first = None
    for r in reversed(rows):
        ok = (close(r, "engagement_time_s") and close(r, "gamma") and close(r, "p1_bar")
              and math.isfinite(float(r["max_abs_jerk"]))
              and float(r["max_abs_jerk"]) <= float(r["jerk_limit"])
              and not repeated_feedforward(r))
        if not ok:
            break
        first = int(r["iteration"])
    return first


def _truth_columns(e: Engagement) -> dict[str, float]:
    """The columns computed from ground truth (NaN where there is none), and those from the
    sensors (:data:`experiments.metrics.MEASURED_COLUMNS`, always)."""
    return {**_true_columns(e), **measured_metrics(e)}


def _true_columns(e: Engagement) -> dict[str, float]:
    """The columns computed from ground truth; NaN where there is none."""
    if e.truth is None:
        return {"engagement_time_s": math.nan, "max_abs_jerk": math.nan,
                "t_contact_true_s": math.nan, "t_lockup_true_s": math.nan,
                **dict.fromkeys(TIME_BUDGET_COLUMNS, math.nan)}
    return {"engagement_time_s": engagement_time_s(e), "max_abs_jerk": max_abs_jerk(e),
            "t_contact_true_s": e.truth.contact_time_s,
            "t_lockup_true_s": e.truth.lockup_time_s, **time_budget(e)}


def _row(i: int, plan: Plan, e: Engagement, report, jerk_limit: float) -> dict:
    duration = e.measurement.t[-1] + e.measurement.sample_time_s
    solve = plan.result.solve_time_s if plan.result is not None else 0.0
    truth = _truth_columns(e)
    if report.measurement_refused:  # the sensors' record is not a figure
        truth.update(dict.fromkeys(MEASURED_COLUMNS, math.nan))
    budget = {k: truth.pop(k) for k in (*TIME_BUDGET_COLUMNS, *MEASURED_COLUMNS)}
    return {
        "iteration": i, "engagement_time_s": truth.pop("engagement_time_s"),
        "max_abs_jerk": truth.pop("max_abs_jerk"), "jerk_limit": jerk_limit,
        "gamma": report.gamma, "p1_bar": report.p1_bar, "t_start_s": report.t_start_s,
        "t_start_predicted_s": report.t_start_pred_s, "s1": report.s1,
        "k1": plan.k1 if plan.k1 is not None else math.nan, "solve_time_s": solve,
        "pressure_fit_pct": report.pressure_fit_pct, "slip_fit_pct": report.slip_fit_pct,
        "estimation_time_s": report.estimation_time_s,
        "lp_status": plan.result.status if plan.result is not None else "feedforward",
        "fallback": int(plan.fallback), **truth, "engagement_duration_s": duration,
        "solve_fraction": solve / duration,
        "estimation_fraction": report.estimation_time_s / duration, **budget,
    }


def _predictions(plan: Plan, prefix: str) -> dict[str, np.ndarray]:
    r = plan.used
    if r is None:
        return {}
    return {f"{prefix}predicted_pressure_bar": r.pressure_bar, f"{prefix}predicted_slip": r.slip,
            f"{prefix}predicted_position": r.position, f"{prefix}k1": np.asarray(r.k1)}


def _planned(plan: Plan, prefix: str) -> dict[str, np.ndarray]:
    """The controller's command: what its models take and it learnt from, in its command
    unit (``itNN_command`` is what the bench was sent: the current of the paper's current
    command, where the plan is in bar)."""
    return {f"{prefix}planned_command": np.array(plan.command, dtype=float)}


def _bench_state(bench: Bench) -> dict | None:
    get = getattr(bench, "get_state", None)
    return get() if callable(get) else None


def run_campaign(bench: Bench, controller: LearningController | None = None, *,
                 iterations: int = 12, out: Path | None = None,
                 state: CampaignState | None = None,
                 progress: Callable[[int, int, dict], None] | None = None,
                 plots: bool = True, meta: dict[str, Any] | None = None) -> CampaignState:
    """Run (or continue) a learning campaign on ``bench``.

    Parameters
    ----------
    bench : plant.interface.Bench
        Any bench: ``sample_time`` and ``engage(command, command_sample_time, *, kind)``;
        one that is not the built-in simulated bench runs through
        :class:`experiments.benches.UserBench` (a record off the protocol is a
        ``BenchError``).
    controller : LearningController, optional
        The controller of a new campaign (default: the shipped default for the command the
        bench declares, ``command_kind``, else a pressure command); ignored when ``state``
        is given. Its command kind must be the bench's.
    iterations : int
        Optimised engagements after the feed-forward one (iteration 0); iterations 1..N.
    out : Path or str, optional
        Result folder: a checkpoint after every engagement, the result files at the end. A
        new campaign (no ``state``) refuses a folder that holds one.
    state : CampaignState, optional
        A campaign to continue (:func:`load_checkpoint`); the bench must be in the state
        it was saved in (:func:`resume`) for the same numbers.
    progress : callable, optional
        Called as ``progress(done, total, row)`` after every engagement.
    plots : bool
        Write the figures at the end.
    meta : dict, optional
        Campaign description for the result files (see :class:`CampaignState`).
    """
    from experiments.benches import checked_bench

    if state is not None:
        meta = state.meta
    elif iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    else:
        meta = dict(meta or {})
    out = None if out is None else Path(out)
    if state is None and out is not None:
        from experiments import checkpoint

        if checkpoint.exists(out) or result_files_in(out):  # another campaign's: not lost
            raise ValueError(f"{out} holds a campaign: continue it with run_campaign(bench, "
                             f"state=load_checkpoint(out)), or give another out")
    _say_what_is_sent(bench, meta)
    bench = checked_bench(bench, meta)  # a user's bench: checked, its declarations in meta
    takes = getattr(bench, "command_kind", None)  # declared (checked above), or None
    if state is None:
        if controller is None:  # the shipped controller for what the bench takes
            from ilc.presets import default

            controller = LearningController(default(takes if takes == "current"
                                                     else "pressure"))
        state = CampaignState(controller=controller, iterations=iterations, meta=meta)
    ctl = state.controller
    if takes is not None and takes != ctl.config.command_kind:
        raise ValueError(f"the bench takes a {takes} command (its command_kind), the "
                         f"controller plans a {ctl.config.command_kind} one: give it a "
                         f"controller of ilc.presets.default({takes!r})")
    _check_command_range(bench, state)
    kind = ctl.config.command_kind
    ts = ctl.sample_time_s
    if not state.feedforward_done:
        plan = ctl.feedforward_plan()
        e = bench.engage(plan.command, ts, kind=kind)
        state.jerk_limit = jerk_limit_rad_s3(ctl, nominal_input_speed_rad_s(bench, e))
        report = ctl.initialise(plan, e.measurement)
        state.models.append(iteration_record(0, ctl, plan, report))
        row = _row(0, plan, e, report, state.jerk_limit)
        state.rows.append(row)
        state.traces.update(engagement_arrays(e, "it00_"))
        state.traces.update(_planned(plan, "it00_"))
        state.feedforward_done = True
        _commit(state, bench, out)
        if progress:
            progress(0, state.iterations, row)
    while state.done < state.iterations:
        i = state.done + 1
        t0 = time.perf_counter()
        plan = ctl.plan()
        wall_solve = time.perf_counter() - t0
        e = bench.engage(plan.command, ts, kind=kind)
        report = ctl.learn(plan, e.measurement)
        state.models.append(iteration_record(i, ctl, plan, report))
        row = _row(i, plan, e, report, state.jerk_limit)
        row["plan_wall_s"] = wall_solve
        state.rows.append(row)
        state.traces.update(engagement_arrays(e, f"it{i:02d}_"))
        state.traces.update(_predictions(plan, f"it{i:02d}_"))
        state.traces.update(_planned(plan, f"it{i:02d}_"))
        state.done = i
        _commit(state, bench, out)
        if progress:
            progress(i, state.iterations, row)
    if out is not None:
        write_results(state, out, plots=plots)
    return state


def _say_what_is_sent(bench: Bench, meta: dict[str, Any]) -> None:
    """Where the bench sends the plan as a valve current (a ``CurrentCommandBench``), the
    result files say so (``command_sent``, ``valve_compensator``), as those of
    :func:`new_campaign` do."""
    from ilc.current_command import CurrentCommandBench

    if isinstance(bench, CurrentCommandBench):
        meta.setdefault("command_sent", "current")
        meta.setdefault("valve_compensator", {"name": getattr(bench.compensator, "name",
                                                              type(bench.compensator).__name__)})


def _check_command_range(bench: Bench, state: CampaignState) -> None:
    """Give the controller the bench's declared command range (a new campaign and a resumed
    one alike: the range is the bench's, not the checkpoint's); ``ValueError`` before any
    engagement where the configuration leaves it (:func:`plant.interface.declared_command_range`,
    :meth:`ilc.LearningController.set_command_range`). A bench that declares none keeps
    the configured bounds. A bench whose sample time does not divide the controller's is
    refused there too (:func:`experiments.benches.check_sample_time`)."""
    from experiments.benches import apply_command_range, check_sample_time

    m = state.meta
    who = m.get("bench_spec") or ("the simulated bench" if m.get("bench") == "simulated"
                                  else "the bench")
    check_sample_time(bench, state.controller, str(who))
    apply_command_range(bench, state.controller, str(who))


def _commit(state: CampaignState, bench: Bench, out: Path | None) -> None:
    state.bench_state = _bench_state(bench)
    if out is not None:
        save_checkpoint(state, out)


# ---- the simulated bench of a campaign ------------------------------------------------------
def simulated_bench(config: BenchConfig, *, seed: int = 0, inner_loop: str = DEFAULT_INNER_LOOP,
                    command_kind: str = "pressure") -> Bench:
    """The simulated bench of a campaign: ``config`` with the named inner pressure loop.

    With ``inner_loop="none"`` the bench takes the valve current. A controller that plans
    in bar (``command_kind="pressure"``, the default) then reaches it through the valve's
    measured hysteresis, compensated open loop at the command rate
    (:class:`ilc.current_command.CurrentCommandBench` with the
    :class:`~ilc.pressure.HysteresisFeedforward` of the valve test run on this bench
    first); one that plans the current itself
    (``command_kind="current"``, the paper's literal model) drives it directly.
    """
    from experiments.valve import make_pressure_loop, valve_characterisation

    if inner_loop != "none":
        return make_bench(config, seed=seed, pressure_loop=make_pressure_loop(inner_loop, config))
    bench = make_bench(config, seed=seed)
    if command_kind == "current":
        return bench
    from ilc.current_command import CurrentCommandBench
    from ilc.pressure import HysteresisFeedforward

    char = valve_characterisation(config)
    return CurrentCommandBench(bench, HysteresisFeedforward(
        char, current_max_a=config.valve_current_max_a))


def command_kind(inner_loop: str) -> str:
    """The command the default controller plans with this inner loop: a pressure (bar).

    Without an inner loop (``"none"``) the plan reaches the valve as a current through the
    valve's open-loop hysteresis compensation (:func:`simulated_bench`); a controller configured for
    ``command_kind="current"`` plans the current itself. ``ValueError`` for an unknown loop.
    """
    from ilc.pressure import loop_needs_characterisation

    loop_needs_characterisation(inner_loop)  # ValueError for an unknown name
    return "pressure"


def new_campaign(*, iterations: int, temperature_c: float, inertia_kgm2: float, seed: int,
                 bench_config: BenchConfig | None = None, controller_config=None,
                 inner_loop: str = DEFAULT_INNER_LOOP) -> tuple[Bench, CampaignState]:
    """A campaign on the simulated bench: the bench and a fresh state from the poor start."""
    from experiments.valve import valve_characterisation
    from ilc.current_command import CurrentCommandBench
    from ilc.presets import default

    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    cfg = (bench_config or BenchConfig()).replace(temperature_c=temperature_c,
                                                  inertia_kgm2=inertia_kgm2)
    ctl_cfg = controller_config or default(command_kind(inner_loop))
    bench = simulated_bench(cfg, seed=seed, inner_loop=inner_loop,
                            command_kind=ctl_cfg.command_kind)
    meta = {"temperature_c": cfg.temperature_c, "inertia_kgm2": cfg.inertia_kgm2,
            "seed": seed, "inner_loop": inner_loop, "bench": "simulated",
            "bench_config": cfg}
    if isinstance(bench, CurrentCommandBench):
        meta["command_sent"] = "current"
        meta["valve_compensator"] = {
            "name": bench.compensator.name,
            "characterisation": valve_characterisation(cfg).summary()}
    return bench, CampaignState(controller=LearningController(ctl_cfg), iterations=iterations,
                                meta=meta)


def resume(out: Path) -> tuple[Bench, CampaignState]:
    """The simulated bench and the state of the campaign checkpointed in ``out``."""
    state = load_checkpoint(out)
    m = state.meta
    cfg = m.get("bench_config")
    if not isinstance(cfg, BenchConfig):
        raise ValueError(f"{out}: the checkpoint is not of a simulated-bench campaign")
    try:
        bench = simulated_bench(cfg, seed=int(m.get("seed", 0)),
                                inner_loop=m.get("inner_loop", DEFAULT_INNER_LOOP),
                                command_kind=state.controller.config.command_kind)
        if state.bench_state is not None:
            bench.set_state(state.bench_state)
    except _CRAFTED as exc:
        raise ValueError(f"{out}: unusable checkpoint ({type(exc).__name__}: {exc})") from None
    return bench, state


# ---- files ----------------------------------------------------------------------------------
def save_checkpoint(state: CampaignState, out: Path) -> None:
    """Write the campaign state to ``out`` (:func:`experiments.checkpoint.save`)."""
    from experiments import checkpoint

    checkpoint.save(state, out)


_CRAFTED = (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError,
            ZeroDivisionError)
"""What a checkpoint with a valid checksum but values of the wrong kind (a file someone
crafted, or wrote with other code) makes the code that reads it raise."""


def load_checkpoint(out: Path) -> CampaignState:
    """Read the campaign state of ``out``; ``ValueError`` if there is none or it is unusable.

    Beyond the checkpoint's own checks (:func:`experiments.checkpoint.load`: checksums,
    schema, types of the top level), the state is read once by what the result files are
    made of (the validation, the summary, the models document, results.mat's content, the
    printed summary), so
    that a crafted
    checkpoint is refused here, with its folder named, and not half-way through a resumed
    campaign."""
    from experiments import checkpoint
    from experiments.export import models_document, results_mat_content

    state = checkpoint.load(out)
    try:
        v = validation_of(state)
        summary(state, v)
        models_document(state, v)
        results_mat_content(state, v)
        format_summary(state, out)
    except _CRAFTED as exc:
        raise ValueError(f"{out}: unusable checkpoint ({type(exc).__name__}: {exc})") from None
    _remember_last_record(state, out)
    return state


def _remember_last_record(state: CampaignState, out: Path) -> None:
    """Hand the controller the last engagement's record from the checkpoint's traces, for
    its frozen-record test (the controller's state holds no records); logged and skipped
    where the traces do not make one."""
    from experiments.validation import measurement_from_traces

    if not state.rows:
        return
    last = len(state.rows) - 1
    try:
        state.controller.remember_record(measurement_from_traces(state.traces, last),
                                         planned_command(state.traces, last))
    except (ValueError, TypeError) as exc:  # None for a record not in the traces
        log.info("%s: the last engagement's record is not in the checkpoint's traces (%s); "
                 "the frozen-record test starts with the next engagement", out, exc)


ITERATION_NUMBERING = ("iteration 0 is the feed-forward engagement, iterations 1..N the "
                       "optimised ones: --iterations N runs N + 1 engagements")
"""How the result files number the engagements (said once, in summary.json and the
terminal)."""

CONVERGENCE_RULE = ("converged at iteration i when that row and every later one keep the "
                    "engagement time within 2 % of the last row's, gamma and p1 within 2 % "
                    "of their last values, and the jerk within its limit, and none of them "
                    "repeats the feed-forward command for want of any LP answer")
""":func:`converged_iteration` in words (summary.json, README)."""


def has_truth(state: CampaignState) -> bool:
    """Whether the campaign's engagements carry the simulator's truth (``traces.npz``)."""
    return any(k.endswith("_true_t") for k in state.traces)


def figure_rows(state: CampaignState) -> list[dict]:
    """The rows whose ``engagement_time_s`` and ``max_abs_jerk`` are the campaign's figures.

    With truth the rows as they are; without (a user's bench) those two taken from the
    sensors (``engagement_time_measured_s``, ``max_abs_jerk_measured``).
    """
    if has_truth(state):
        return list(state.rows)
    return [_measured(r) for r in state.rows]


def _measured(r: dict) -> dict:
    return {**r, "engagement_time_s": r.get("engagement_time_measured_s", math.nan),
            "max_abs_jerk": r.get("max_abs_jerk_measured", math.nan)}


def _value(r: dict | None, key: str):
    if r is None:
        return None
    v = r.get(key)
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


def all_fell_back(state: CampaignState) -> bool:
    """Whether every optimised engagement fell back (nothing was learned: exit status 3)."""
    rows = [r for r in state.rows if r["iteration"] >= 1]
    return bool(rows) and all(int(r.get("fallback", 0)) for r in rows)


def summary(state: CampaignState, validation=None) -> dict:
    """The scalar content of ``summary.json``: the contract's keys first; sweep.csv's columns.

    ``figures_from`` says whether the engagement times and jerks (``final_*``, ``first_*``,
    ``feedforward_*``, ``converged_*``, and the convergence) come from the simulator's
    ``"truth"`` or, on a bench without truth, from the ``"sensors"``; the ``*_measured``
    keys are from the sensors either way. ``iterations`` counts the optimised engagements
    (1..N), ``engagements`` all N + 1; ``feedforward_*`` is iteration 0,
    ``first_optimised_*`` iteration 1 (``first_engagement_time_s`` / ``first_max_abs_jerk``:
    the same, the names before 0.2). Numbers in s, rad/s^3, bar; gamma in 1/command unit;
    floats with 15 significant digits (:func:`experiments.results.tidy`), so that the file
    and a sweep's row say the same.
    :func:`write_results` adds the nested provenance (:func:`provenance`). ``validation``:
    the campaign's :func:`~experiments.validation.validate_campaign`, where the caller has
    it already (computed here otherwise).
    """
    from experiments.export import command_sent, git_commit, inverse_gamma_unit, package_version
    from experiments.validation import validation_columns

    src = "truth" if has_truth(state) else "sensors"
    all_rows = figure_rows(state)
    rows = [r for r in all_rows if r["iteration"] >= 1]
    ff = next((r for r in all_rows if r["iteration"] == 0), None)
    last = rows[-1] if rows else all_rows[-1]
    first = rows[0] if rows else None
    conv = converged_iteration(rows)
    conv_row = next((r for r in rows if r["iteration"] == conv), None)
    measured = [_measured(r) for r in state.rows if r["iteration"] >= 1]
    conv_m = converged_iteration(measured)
    last_m = measured[-1] if measured else None
    v = validation if validation is not None else (validation_of(state) if rows else None)
    val = validation_columns(v, int(last["iteration"])) if rows else {}
    cfg = state.controller.config
    m = state.meta
    mode = state.controller.bank.driveline_mode()  # (Hz, damping ratio) or None
    out = {
        "iterations": len(rows), "temperature_c": m.get("temperature_c"),
        "inertia_kgm2": m.get("inertia_kgm2"), "jerk_limit": last["jerk_limit"],
        "final_engagement_time_s": last["engagement_time_s"],
        "final_max_abs_jerk": last["max_abs_jerk"], "converged_iteration": conv,
        "figures_from": src, "engagements": len(state.rows),
        "feedforward_engagement_time_s": _value(ff, "engagement_time_s"),
        "feedforward_max_abs_jerk": _value(ff, "max_abs_jerk"),
        "first_optimised_engagement_time_s": _value(first, "engagement_time_s"),
        "first_optimised_max_abs_jerk": _value(first, "max_abs_jerk"),
        "first_engagement_time_s": _value(first, "engagement_time_s"),
        "first_max_abs_jerk": _value(first, "max_abs_jerk"),
        "converged_engagement_time_s": _value(conv_row, "engagement_time_s"),
        "converged_max_abs_jerk": _value(conv_row, "max_abs_jerk"),
        "final_engagement_time_measured_s": _value(last_m, "engagement_time_s"),
        "final_max_abs_jerk_measured": _value(last_m, "max_abs_jerk"),
        "converged_iteration_measured": conv_m,
        "final_gamma": last["gamma"], "final_inverse_gamma": 1.0 / last["gamma"],
        "inverse_gamma_unit": inverse_gamma_unit(cfg), "final_p1_bar": last["p1_bar"],
        "command_sent": command_sent(state),
        "driveline_mode_hz": None if mode is None else mode[0],
        "driveline_damping_ratio": None if mode is None else mode[1],
        "final_pressure_validation_fit_pct": val.get("pressure_validation_fit_pct"),
        "final_slip_validation_fit_pct": val.get("slip_validation_fit_pct"),
        "seed": m.get("seed"), "inner_loop": m.get("inner_loop"),
        "command_kind": cfg.command_kind, "solver": cfg.solver.solver,
        "median_solve_fraction": float(np.median([r["solve_fraction"] for r in rows]))
        if rows else None,
        "median_estimation_fraction": float(np.median([r["estimation_fraction"] for r in rows]))
        if rows else None,
        "synchronised_from_3": all(math.isfinite(r["engagement_time_s"]) for r in rows
                                   if r["iteration"] >= 3),
        "fallbacks": sum(int(r.get("fallback", 0)) for r in rows),
        "all_fell_back": all_fell_back(state),
        "clutch_ilc_version": package_version(), "git_commit": git_commit(),
    }
    return {k: tidy(x) if isinstance(x, float) else x for k, x in out.items()}


def _json_config(v):
    """A configuration dict for JSON: infinities as ``"inf"`` / ``"-inf"`` (as the sweep's
    overrides and ``BenchConfig.from_dict`` write and read them), tuples as lists."""
    if isinstance(v, dict):
        return {k: _json_config(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_config(x) for x in v]
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


def provenance(state: CampaignState, validation=None) -> dict:
    """The nested part of ``summary.json``: how the numbers were made and what was learned.

    Returns
    -------
    dict
        ``definitions`` (``iteration_numbering``, ``convergence_rule``, ``figures_from``:
        text); ``configuration``:
        ``campaign`` (iterations, seed, inner loop, the bench's description),
        ``controller`` (:func:`ilc.config.to_dict` of the resolved configuration) and
        ``bench`` (:meth:`plant.BenchConfig.to_dict` on the simulated bench, else None);
        ``learned``: ``gamma``, ``inverse_gamma`` with its unit, ``p1_bar``, ``k1`` and the
        three ``models`` (:meth:`identification.OutputErrorModel.to_dict`) after the last
        engagement; ``model_validation``: the residual analysis of the last engagement
        (:func:`experiments.validation.residual_summary`); ``platform``: what the numbers
        were computed on (:func:`experiments.export.platform_info`).
    """
    from experiments.export import inverse_gamma_unit, platform_info
    from experiments.validation import residual_summary
    from ilc.config import to_dict

    v = validation if validation is not None else validation_of(state)
    m = state.meta
    bench = m.get("bench_config")
    described = {k: x for k, x in m.items() if k != "bench_config"}
    rec = state.models[-1] if state.models else {}
    cfg = state.controller.config
    return {
        "definitions": {"iteration_numbering": ITERATION_NUMBERING,
                        "convergence_rule": CONVERGENCE_RULE,
                        "figures_from": "truth: the simulator's true signals; sensors: the "
                                        "measured ones (a bench without truth)"},
        "configuration": _json_config({
            "campaign": {"iterations": state.iterations, **described},
            "controller": to_dict(cfg),
            "bench": bench.to_dict() if isinstance(bench, BenchConfig) else None,
        }),
        "learned": {
            "after_iteration": rec.get("iteration"), "gamma": state.controller.gamma,
            "inverse_gamma": 1.0 / state.controller.gamma,
            "inverse_gamma_unit": inverse_gamma_unit(cfg),
            "p1_bar": state.controller.p1_bar, "k1": rec.get("k1"),
            "models": rec.get("models"), "slip_rate_model": rec.get("slip_rate_model"),
        },
        "model_validation": residual_summary(v),
        "platform": platform_info(),
    }


def validation_of(state: CampaignState):
    """:func:`experiments.validation.validate_campaign` of ``state``, computed once while its
    rows and model records are the same lists of the same lengths (a campaign only appends
    to them; the result files and the sweep's row both need it)."""
    from experiments.validation import validate_campaign

    hit = state._validated
    if hit is None or not (hit[0] is state.rows and hit[1] is state.models
                           and hit[2] == (state.done, len(state.rows), len(state.models))):
        # the lists themselves are held: compared by identity, never by a reused id()
        hit = state._validated = (state.rows, state.models,
                                  (state.done, len(state.rows), len(state.models)),
                                  validate_campaign(state))
    return hit[3]


RESULT_FILES = ("iterations.csv", "summary.json", "traces.npz", "models.json", "results.mat",
                "config.toml")
"""The files :func:`write_results` always writes (the figures besides, unless told not)."""


def result_files_in(folder: str | Path) -> list[str]:
    """The names of :data:`RESULT_FILES` that ``folder`` holds (none for a folder that is
    not one)."""
    d = Path(folder)
    return [n for n in RESULT_FILES if (d / n).exists()] if d.is_dir() else []


def write_results(state: CampaignState, out: Path, *, plots: bool = True) -> None:
    """The result files of a campaign in ``out``.

    ``iterations.csv`` (:data:`COLUMNS`; the out-of-sample validation columns computed
    here), ``summary.json`` (:func:`summary` and :func:`provenance`), ``traces.npz``,
    ``models.json``, ``results.mat``, ``config.toml`` (:mod:`experiments.export`) and,
    with ``plots``, the figures (:func:`experiments.plots.plot_campaign`, ``validation.png``
    among them).
    """
    from experiments.export import save_config_toml, save_models_json, save_results_mat
    from experiments.validation import validation_columns

    out.mkdir(parents=True, exist_ok=True)
    v = validation_of(state)
    rows = [{**r, **validation_columns(v, int(r["iteration"]))} for r in state.rows]
    save_csv(out / "iterations.csv", rows, COLUMNS)
    save_json(out / "summary.json", {**summary(state, v), **provenance(state, v)})
    save_npz(out / "traces.npz", state.traces)
    save_models_json(out / "models.json", state, v)
    save_results_mat(out / "results.mat", state, v)
    save_config_toml(out / "config.toml", state)
    if plots:
        from experiments.plots import plot_campaign

        plot_campaign(state, out, validation=v)


# ---- command line -------------------------------------------------------------------------
EXIT_ALL_FELL_BACK = 3
"""Exit status of ``clutch-ilc campaign`` when every optimised engagement fell back (the
planning budget spent, an LP without a feasible K1, no models): the result files are
written, ``summary.json`` says ``all_fell_back: true``, and one line on stderr says so."""

RESUME_FIXED = ("temperature", "inertia", "seed", "solver", "config", "inner_loop",
                "bench_preset")
"""Options a resumed campaign takes from its checkpoint (giving one is an error)."""


def _confirm_user_bench(state: CampaignState, spec: str | None, out: Path) -> None:
    """A ``--bench`` campaign resumes only with ``--bench`` given again, the same bench.

    A checkpoint is data: it names the bench's module and factory but never chooses the
    code that runs (a checkpoint someone sent could name any importable callable, with
    arguments). ``ValueError`` where ``spec`` is missing or names another bench.
    """
    from experiments.benches import bench_location

    m = state.meta
    recorded = f"{m.get('bench_module')}:{m.get('bench_factory')}"
    if spec is None:
        raise ValueError(f"{out} is a campaign on the bench {recorded}, its checkpoint "
                         f"says: to resume it give that bench again if you trust its code, "
                         f"--resume {out} --bench MODULE:FACTORY (a checkpoint never chooses "
                         "the code that runs)")
    if bench_location(spec) != (m.get("bench_module"), m.get("bench_factory")):
        raise ValueError(f"--bench {spec} is not the bench of the campaign in {out} "
                         f"({recorded}): --bench cannot change it")


def campaign_from_args(args) -> tuple[Bench, CampaignState]:
    """The bench and state of ``clutch-ilc campaign`` (new or resumed) from its options.

    Precedence: explicit options over the ``--config`` file over the preset. With
    ``--bench MODULE:FACTORY`` the bench is the user's (:mod:`experiments.benches`): the
    simulator options are refused, the controller comes from ``--config`` / the preset for
    the bench's command kind, and ``--resume`` makes the bench again from the checkpoint.
    """
    from experiments.paths import check_output_dir

    bench_spec = getattr(args, "bench", None)
    bench_items = getattr(args, "bench_arg", None)
    if args.resume is not None:
        given = [f"--{k.replace('_', '-')}" for k in (*RESUME_FIXED, "bench_arg")
                 if getattr(args, k, None) is not None]
        if given:
            raise ValueError(f"--resume continues the checkpointed campaign as it was "
                             f"configured; {', '.join(given)} cannot change it")
        if getattr(args, "force", False):
            raise ValueError(f"--force starts a campaign afresh and --resume continues one: "
                             f"give one of them (--resume {args.resume})")
        if args.out is not None and Path(args.out).absolute() != Path(args.resume).absolute():
            raise ValueError(f"--out {args.out}: a resumed campaign writes into its own "
                             f"folder, --resume {args.resume}")
        check_output_dir(args.resume, "--resume", must_exist=True)
        state = load_checkpoint(args.resume)
        if args.iterations is not None and args.iterations != state.iterations:
            raise ValueError(f"--iterations {args.iterations} differs from the resumed "
                             f"campaign's {state.iterations}")
        if state.meta.get("bench") == "user":
            from experiments.benches import resume_user_bench

            _confirm_user_bench(state, bench_spec, args.resume)
            bench = resume_user_bench(state, args.resume)
        else:
            if bench_spec is not None:
                raise ValueError(f"--bench {bench_spec}: {args.resume} is a campaign on the "
                                 "simulated bench, --bench cannot change it")
            bench, state = resume(args.resume)
        log.info("resuming %s after %d of %d iterations", args.resume, state.done,
                 state.iterations)
        return bench, state
    if bench_items is not None and bench_spec is None:
        raise ValueError("--bench-arg needs --bench MODULE:FACTORY")
    if args.out is None:
        raise ValueError("--out DIR is required (or --resume DIR)")
    check_output_dir(args.out, "--out")
    from experiments import checkpoint

    if checkpoint.exists(args.out) and not args.force:
        raise ValueError(f"{args.out} already holds a campaign: use --resume {args.out} "
                         "or --force")
    found = result_files_in(args.out)
    if found and not args.force:  # results without a checkpoint: sent, or copied
        raise ValueError(f"{args.out} holds a campaign's result files ({', '.join(found)}) "
                         "and no checkpoint to resume: use another --out, or --force to "
                         "overwrite them")
    from experiments.config import apply_campaign_table, bench_from_args, load_config
    from ilc.presets import default

    args = apply_campaign_table(args)  # the file's [campaign] table where no option was given
    if bench_spec is not None:
        given = [f"--{k.replace('_', '-')}" for k in ("temperature", "inertia", "seed",
                                                      "inner_loop", "bench_preset")
                 if getattr(args, k, None) is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: an option of the simulated bench; with "
                             "--bench the bench has its own settings: pass them as "
                             "--bench-arg KEY=VALUE")
        from experiments.benches import bench_args, new_user_campaign

        return new_user_campaign(bench_spec, bench_args(bench_items),
                                 iterations=args.iterations or 12, config=args.config,
                                 solver=args.solver)
    inner = args.inner_loop or DEFAULT_INNER_LOOP
    kind = command_kind(inner)
    bench_values: dict = {}
    ctl_cfg = default(kind)
    if args.config is not None:  # without an inner loop the file may pick either kind
        bench_values, ctl_cfg = load_config(args.config, None if inner == "none" else kind)
    if args.solver is not None:
        ctl_cfg = ctl_cfg.replace(solver=ctl_cfg.solver.replace(solver=args.solver,
                                                                path="auto"))
    bench_cfg = bench_from_args(args, bench_values)
    return new_campaign(iterations=args.iterations or 12, temperature_c=bench_cfg.temperature_c,
                        inertia_kgm2=bench_cfg.inertia_kgm2,
                        seed=0 if args.seed is None else args.seed, bench_config=bench_cfg,
                        controller_config=ctl_cfg, inner_loop=inner)


def cli_campaign(args) -> int:
    """``clutch-ilc campaign``: run or resume a campaign, write results, print a summary."""
    bench, state = campaign_from_args(args)
    _check_command_range(bench, state)  # before the progress bar (run_campaign checks again)
    out: Path = args.resume if args.resume is not None else args.out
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

    try:
        run_campaign(bench, state=state, out=out, progress=progress, plots=not args.no_plots)
    finally:
        if bar is not None:
            bar.close()
    if not args.quiet:
        print(format_summary(state, out))
    if all_fell_back(state):
        rows = [r for r in state.rows if r["iteration"] >= 1]
        status = sorted({str(r.get("lp_status")) for r in rows})
        print(f"clutch-ilc: campaign: every optimised engagement ({len(rows)} of "
              f"{len(rows)}) fell back to an earlier plan or the feed-forward (LP status "
              f"{', '.join(status)}): nothing was learned; see {out / 'iterations.csv'}",
              file=sys.stderr)
        return EXIT_ALL_FELL_BACK
    return 0


def _convergence(conv: int | None, n: int) -> str:
    if conv is None:
        return f"not converged within {n} iteration{'s' if n != 1 else ''}"
    return f"converged at iteration {conv}"


def format_summary(state: CampaignState, out: Path) -> str:
    """A one-screen summary of a campaign, with units and a legend.

    One row per engagement (iteration 0, the feed-forward one, marked ``ff``; values that
    do not exist for it shown as ``-``): the true engagement time and jerk (left out on a
    bench without truth), the same figures from the sensors (``t_eng_m``, ``jerk_m``), the
    learning (``t_start``, ``t*_start``, ``s1``, ``K1``, ``1/gamma``, ``p1``), the LP's time
    and the fits (the LP's plan: ``p_fit``, ``s_fit``; the previous engagement's models,
    out-of-sample: ``p_val``, ``s_val``). The last lines give the convergence (the rule of
    :func:`converged_iteration`) by the true and by the measured figures.
    """
    from experiments.export import command_unit, compensated, inverse_gamma_unit
    from experiments.validation import validate_campaign, validation_columns

    v = validate_campaign(state)
    s = summary(state, v)
    m = state.meta
    cfg = state.controller.config
    truth = s["figures_from"] == "truth"
    if m.get("bench") == "user":
        args = ", ".join(f"{k}={v!r}" for k, v in (m.get("bench_args") or {}).items())
        temp = m.get("temperature_c")
        src = m.get("temperature_source")
        inertia = m.get("inertia_kgm2")
        head = (f"clutch-ilc campaign: bench {m.get('bench_spec')}"
                f"{f' ({args})' if args else ''}, "
                f"{'?' if temp is None else f'{temp:g}'} C{f' ({src})' if src else ''}, "
                f"{'inertia not declared' if inertia is None else f'{inertia:g} kg m2'}, "
                f"{m.get('command_kind')} command -> {out}")
    else:
        t, j = m.get("temperature_c"), m.get("inertia_kgm2")
        mapped = " (a valve current, its hysteresis compensated open loop)" \
            if compensated(state) else ""
        head = (f"clutch-ilc campaign: {'?' if t is None else f'{t:g}'} C, "
                f"{'?' if j is None else f'{j:g}'} kg m2, inner loop {m.get('inner_loop')}, "
                f"seed {m.get('seed')}, {cfg.command_kind} command{mapped} -> {out}")
    n = s["iterations"]
    lines = [head, f"iteration 0 is the feed-forward engagement (ff), iterations 1-{n} the "
                   f"optimised ones: {s['engagements']} engagements"]
    g_unit = inverse_gamma_unit(cfg)
    # (title, unit, key or function of the row, width, digits; None: an integer)
    cols = [("it", "", None, 4, None)]
    if truth:
        cols += [("t_eng", "s", "engagement_time_s", 6, 3), ("jerk", "rad/s3", "max_abs_jerk",
                                                               7, 0)]
    cols += [("t_eng_m", "s", "engagement_time_measured_s", 7, 3),
             ("jerk_m", "rad/s3", "max_abs_jerk_measured", 7, 0),
             ("t_start", "s", "t_start_s", 7, 3), ("t*_start", "s", "t_start_predicted_s", 8, 3),
             ("s1", "-", "s1", 6, 3), ("K1", "samples", "k1", 7, None),
             ("1/gamma", g_unit, lambda r: 1.0 / r["gamma"], 7, 3),
             ("p1", "bar", "p1_bar", 6, 2), ("solve", "s", "solve_time_s", 6, 3),
             ("p_fit", "%", "pressure_fit_pct", 6, 1), ("s_fit", "%", "slip_fit_pct", 6, 1),
             ("p_val", "%", "pressure_validation_fit_pct", 6, 1),
             ("s_val", "%", "slip_validation_fit_pct", 6, 1)]
    cols = [(t, u, k, max(w, len(t), len(u) + 2 if u else 0), d) for t, u, k, w, d in cols]
    lines.append(" ".join(f"{t:>{w}}" for t, _, _, w, _ in cols))
    lines.append(" ".join(f"{f'[{u}]' if u else '':>{w}}" for _, u, _, w, _ in cols))
    for r in state.rows:
        i = int(r["iteration"])
        row = {**r, **validation_columns(v, i)}
        if i == 0:  # the feed-forward engagement was not planned and has no solve time
            row.update(solve_time_s=math.nan, k1=math.nan)
        cells = [f"{f'{i} ff' if i == 0 else i:>4}"]
        for _, _, key, w, d in cols[1:]:
            val = key(row) if callable(key) else row.get(key)
            cells.append(f"{_int(val):>{w}}" if d is None else _num(val, w, d))
        lines.append(" ".join(cells))
    sent = ", sent to the valve as a current, its hysteresis compensated open loop" \
        if compensated(state) else ""
    legend = (
        "t_eng: engagement time, from the first command until the slip stays below 0.01; "
        "jerk: max |d alpha/dt| of the load (10 Hz); _m: the same from the sensors; "
        "t_start: the detected contact; t*_start: the contact the LP predicted; s1: the slip "
        f"at K1; K1: the filling duration the LP chose ({1e3 * cfg.sample_time_s:g} ms "
        "samples); 1/gamma: the piston-model gain; p1: the transition pressure; solve: LP "
        "time; p_fit, s_fit: fit of the LP's predicted pressure and slip on the engagement; "
        "p_val, s_val: fit of the models of the previous engagement on this one "
        f"(out-of-sample). Command in {command_unit(cfg)}{sent}; the files: iterations.csv, "
        "summary.json, models.json, results.mat, config.toml (README: Result files).")
    lines += textwrap.wrap(legend, 100)
    sensors = "" if truth else " (from the sensors: this bench has no truth)"
    lines.append(f"jerk limit {s['jerk_limit']:.0f} rad/s^3; "
                 f"{_convergence(s['converged_iteration'], n)}{sensors}; final engagement "
                 f"{_num(s['final_engagement_time_s'], 0, 3)} s, jerk "
                 f"{_num(s['final_max_abs_jerk'], 0, 0)} rad/s^3, 1/gamma "
                 f"{s['final_inverse_gamma']:.3f} {g_unit}, p1 {s['final_p1_bar']:.2f} bar")
    if truth:
        lines.append(f"from the sensors: {_convergence(s['converged_iteration_measured'], n)}"
                     f"; final engagement {_num(s['final_engagement_time_measured_s'], 0, 3)}"
                     f" s, jerk {_num(s['final_max_abs_jerk_measured'], 0, 0)} rad/s^3")
    if state.controller.period_timed_speeds and (
            s["converged_iteration"] is None or s.get("converged_iteration_measured") is None):
        lines += textwrap.wrap(
            "note: the speed sensors are period-timed (tooth wheels): the contact and the "
            "jerk are seen through them late and coarsely, and on such benches, above all "
            "with a compliant driveline, the controller does not yet converge reliably "
            "(README: 'Any clutch: what holds today').", 100)
    if s.get("driveline_mode_hz") is not None:
        lines += textwrap.wrap(
            f"note: the measured slip rings with a driveline mode at "
            f"{s['driveline_mode_hz']:.1f} Hz (damping ratio about "
            f"{s['driveline_damping_ratio']:.2f}); the plan's comfort rows see the clutch hub, "
            "not the load (README: 'Any clutch: what holds today').", 100)
    return "\n".join(lines)


def _num(v, width: int, digits: int) -> str:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return f"{'-':>{width}}"
    return f"{f:>{width}.{digits}f}" if math.isfinite(f) else f"{'-':>{width}}"


def _int(v) -> str:
    try:
        return str(int(v))
    except (TypeError, ValueError, OverflowError):
        return "-"
