"""Robustness sweeps: learning campaigns over a grid of conditions and random plants.

``clutch-ilc sweep`` (DESIGN.md) runs one learning campaign (:mod:`experiments.campaign`)
per condition (:mod:`experiments.grid`):

* the grid: every combination of the oil temperatures and load inertias given;
* ``--variations N --seed S``: N random plants, plant ``i`` drawn by
  ``plant.variation.random_config(S + i)`` from the documented spreads
  (``plant.variation.VARIATION_SPREADS``), at the nominal operating point: 40 C and
  8.4 kg m2, or the temperature / inertia given when only one of each is given. Its
  campaign seed is ``S + i`` too.

Execution (:mod:`experiments.executors`): a local process pool by default (``workers``
processes, ``spawn`` start method; ``workers=0`` runs everything in this process, for
debugging), or a Dask distributed cluster (``scheduler``: the scheduler's address, or
``"local"`` to start a ``dask.distributed.LocalCluster`` of ``workers`` processes). The
same top-level functions run on either, so both give the same numbers for the same seeds.
Workers write the campaign folders themselves, so on a multi-machine cluster ``DIR`` must
be on a shared file system and clutch-ilc installed on every worker.

On disk (``DIR``): one campaign folder per condition (``DIR/<name>/``, the campaign's
result files plus ``condition.json``); ``sweep.csv`` (:mod:`experiments.tables`: a row
per condition), rewritten after every finished condition; ``sweep.json`` (the settings);
``robustness.png`` (core paper Fig. 8, :func:`experiments.plots.plot_robustness`); with
baselines, ``baselines.csv``, ``feedforward_tuned.json`` and ``report.md``
(:mod:`experiments.report`).

Resume: a condition whose folder holds a ``summary.json`` for the same condition, inner
loop and number of iterations is not run again (status ``cached``); one with an
unfinished checkpoint of the same condition continues from it (to more iterations, too).

Nothing is lost: a condition that raises (``SystemExit`` too; ``KeyboardInterrupt``
stops the sweep), returns something that is not a row, or kills its worker process twice
is recorded with status ``failed`` and its error, and the others go on; a worker's death
never fails another condition (:class:`experiments.executors.LocalExecutor`). At the end
``sweep.csv``, ``baselines.csv`` and ``report.md`` are rewritten for this sweep, or
removed when it ran without baselines (:func:`experiments.tables.settle_tables`).

Baselines (:mod:`experiments.baselines`, on by default, ``--no-baselines``): for every
grid condition (not the random plants), (a) the fixed feed-forward, (b) feed-forward +
PID, (c) classical ILC and (d) the yardstick. The fixed feed-forward profiles are tuned
once per sweep (two tasks that run first) at 40 C / 8.4 kg m2 of the grid's bench preset
and kept in ``feedforward_tuned.json`` (with the preset's name).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import math
import os
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from experiments.executors import NO_DASK, make_executor
from experiments.grid import (
    CONDITION_JSON,
    NOMINAL_INERTIA_KGM2,
    NOMINAL_TEMPERATURE_C,
    TUNED_JSON,
    Condition,
    condition_conflict,
    default_inner_loop,
    expand_grid,
    failed_baseline,
    failed_row,
    grid_name,
    run_condition,
    run_condition_baselines,
    save_tuned,
    tune_task,
    tuned_cache,
)
from experiments.tables import (
    BASELINE_COLUMNS,
    BASELINES_CSV,
    LEAD_COLUMNS,
    REPORT_MD,
    SWEEP_CSV,
    format_sweep,
    settle_tables,
    sweep_columns,
    write_tables,
)
from plant import bench_preset

__all__ = [
    "BASELINES_CSV", "BASELINE_COLUMNS", "CONDITION_JSON", "LEAD_COLUMNS",
    "NOMINAL_INERTIA_KGM2", "NOMINAL_TEMPERATURE_C", "SWEEP_CSV", "SWEEP_JSON", "TUNED_JSON",
    "Condition", "SweepResult", "cli_sweep", "expand_grid", "format_sweep", "grid_name",
    "run_condition", "run_condition_baselines", "run_sweep", "sweep_columns",
]
"""What this module offers; ``plot_robustness`` and ``last_iteration_traces`` are also
reachable here (from :mod:`experiments.plots`, on first use)."""

log = logging.getLogger("clutch_ilc")

SWEEP_JSON = "sweep.json"


def __getattr__(name: str) -> Any:
    """The robustness figure lives in :mod:`experiments.plots` (imported late: matplotlib)."""
    if name in ("plot_robustness", "last_iteration_traces"):
        from experiments import plots

        return getattr(plots, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --------------------------------------------------------------------------------------
# tasks (run in the workers) and their results (checked in this process)
# --------------------------------------------------------------------------------------
TASK_ERRORS = (Exception, SystemExit)
"""What a task may raise and still be just a failed row: anything but KeyboardInterrupt."""


def bad_return(result: Any) -> str | None:
    """Why ``result`` is not a condition's row, or None when it is one.

    A runner must return a dict with ``status`` ``ok``, ``cached`` or ``failed``; anything
    else (None, a list, a dict without a status) is the condition's failure, named.
    """
    if not isinstance(result, dict):
        text = repr(result)
        text = text if len(text) <= 60 else text[:57] + "..."
        return (f"bad return: the runner returned {type(result).__name__} ({text}), not the "
                "condition's row (a dict)")
    if result.get("status") not in ("ok", "cached", "failed"):
        return (f"bad return: the runner's row has status {result.get('status')!r}, not ok, "
                "cached or failed")
    return None


def check_row(condition: Condition, result: Any) -> dict[str, Any]:
    """The runner's ``result`` as the condition's ``sweep.csv`` row, or a ``failed`` row."""
    error = bad_return(result)
    if error is not None:
        return failed_row(condition, error)
    row = dict(result)
    for key, value in (("name", condition.name), ("group", condition.group), ("error", "")):
        row.setdefault(key, value)
    return row


TAGGED_LOGGERS = frozenset({"ilc", "identification", "plant", "experiments", "clutch_ilc"})
"""Top-level loggers whose records a sweep task tags with its condition's name."""


@contextlib.contextmanager
def tagged_logs(name: str):
    """Within the block, every record of this package's loggers reads ``[name] message``.

    A sweep's workers share one terminal; without the tag nobody can tell which of a hundred
    plants refused a model update. Records of other libraries pass unchanged.
    """
    old = logging.getLogRecordFactory()

    def factory(*args: Any, **kwargs: Any) -> logging.LogRecord:
        rec = old(*args, **kwargs)
        if isinstance(rec.msg, str) and rec.name.split(".")[0] in TAGGED_LOGGERS:
            rec.msg = f"[{name}] {rec.msg}"
        return rec

    logging.setLogRecordFactory(factory)
    try:
        yield
    finally:
        logging.setLogRecordFactory(old)


def _safe(runner: Callable[..., dict], condition: Condition, args: tuple, kwargs: dict,
          out_root: str | Path) -> dict[str, Any]:
    """Run ``runner`` in the worker; an exception or a bad return becomes a ``failed`` row.

    The traceback (or the bad return) goes to ``out_root/<name>/error.txt``; the task's log
    records carry the condition's name (:func:`tagged_logs`).
    """
    try:
        with tagged_logs(condition.name):
            result = runner(condition, *args, **kwargs)
        error: BaseException | str | None = bad_return(result)
        trace = f"{error}\n"
    except TASK_ERRORS as exc:
        error, trace = exc, traceback.format_exc()
    if error is None:
        return check_row(condition, result)
    try:
        d = Path(out_root) / condition.name
        d.mkdir(parents=True, exist_ok=True)
        (d / "error.txt").write_text(trace)
    except OSError:
        pass
    return failed_row(condition, error)


def _safe_baselines(condition: Condition, out_root: str, tuned: dict, budget: int,
                    ilc_iterations: int, jerk_limit: float) -> list[dict[str, Any]]:
    """:func:`run_condition_baselines`, an exception turned into ``failed`` rows."""
    try:
        with tagged_logs(condition.name):
            return run_condition_baselines(condition, out_root, tuned, budget=budget,
                                           ilc_iterations=ilc_iterations,
                                           jerk_limit=jerk_limit)
    except TASK_ERRORS as exc:
        return _failed_baselines(condition, jerk_limit, f"{type(exc).__name__}: {exc}")


def _failed_baselines(condition: Condition, limit: float, error: str) -> list[dict[str, Any]]:
    from experiments.baselines import METHODS

    return [failed_baseline(condition, m, limit, error) for m in METHODS]


def _campaign_result(condition: Condition, f: Any) -> dict[str, Any]:
    """The row of a finished campaign task (a lost worker or task is a failed row)."""
    try:
        return check_row(condition, f.result())
    except TASK_ERRORS as exc:  # the worker died, or the cluster lost the task
        return failed_row(condition, exc)


def _baselines_result(condition: Condition, f: Any, limit: float) -> list[dict[str, Any]]:
    """The rows of a finished baselines task (failed rows where it was lost or bad)."""
    try:
        rows = f.result()
    except TASK_ERRORS as exc:
        return _failed_baselines(condition, limit, f"{type(exc).__name__}: {exc}")
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        return _failed_baselines(condition, limit, f"bad return: {type(rows).__name__}, "
                                                   "not a list of rows")
    return rows


def _failed_future(exc: BaseException) -> cf.Future:
    f: cf.Future = cf.Future()
    f.set_exception(exc)
    return f


def _bar(total: int, enabled: bool):
    """A tqdm progress bar on stderr (a do-nothing one without tqdm)."""
    try:
        from tqdm import tqdm

        return tqdm(total=total, desc="sweep", unit="task", disable=not enabled,
                    file=sys.stderr, dynamic_ncols=True)
    except ImportError:  # pragma: no cover - tqdm is a dependency
        class _NoBar:
            def update(self, n: int = 1) -> None: ...
            def set_postfix(self, **kw) -> None: ...
            def close(self) -> None: ...
        return _NoBar()


# --------------------------------------------------------------------------------------
# the sweep
# --------------------------------------------------------------------------------------
@dataclass
class SweepResult:
    """What :func:`run_sweep` returns (and wrote to ``out``)."""

    out: Path
    rows: list[dict[str, Any]]
    """One row per condition, in the order of the conditions."""
    baseline_rows: list[dict[str, Any]]
    wall_s: float
    baselines: bool = False
    """Whether this sweep ran the baselines (and wrote ``baselines.csv``)."""
    report: Path | None = None
    """``report.md`` when this sweep wrote it."""
    removed: list[Path] = field(default_factory=list)
    """Stale files of an earlier sweep into the same folder that this one removed."""
    report_error: str = ""
    """Why ``report.md`` could not be written (the sweep's tables are kept)."""

    @property
    def failed(self) -> list[dict[str, Any]]:
        """The rows with status ``failed`` (conditions and baselines)."""
        return [r for r in self.rows + self.baseline_rows if r.get("status") == "failed"]


def check_sweep_folder(out: Path, conditions: Sequence[Condition], iterations: int,
                       inner_loop: str) -> None:
    """``ValueError`` where a sweep into ``out`` would lose what is there, before anything
    is written: a folder that is not empty and holds no sweep (``sweep.json``: a sweep
    writes and removes its tables there), or campaigns of ``conditions`` run with other
    settings (another plant, seed, inner loop or bench, more iterations:
    :func:`experiments.grid.condition_conflict`), which would be started afresh over the
    top. The same sweep again, or with more iterations or more conditions, continues."""
    if not out.exists() or not out.is_dir() or not any(out.iterdir()):
        return
    if not (out / SWEEP_JSON).is_file():
        raise ValueError(f"{out} is not empty and holds no sweep ({SWEEP_JSON}): a sweep "
                         "writes and removes files there; give a new or empty folder")
    mine = {len(c.name) - len("plant_") for c in conditions if c.group == "random"}
    there = {len(d.name) - len("plant_") for d in out.iterdir()
             if d.is_dir() and d.name.startswith("plant_") and d.name[6:].isdigit()}
    if mine and there and mine != there:  # e.g. 1000 plants grown to 1001
        w, w2 = min(there), min(mine)
        raise ValueError(f"{out} names its random plants with {w} digits (plant_{'0' * w}, "
                         f"...), this sweep would name them with {w2} and run every plant "
                         "again under the new names: run the further plants as a sweep of "
                         "their own (another --out, --seed past the plants already run)")
    conflicts = [f"{c.name}: {why}" for c in conditions
                 if (why := condition_conflict(c, iterations, out, inner_loop)) is not None]
    if conflicts:
        more = f" and {len(conflicts) - 2} more" if len(conflicts) > 2 else ""
        raise ValueError(f"{out} holds campaigns that this sweep would replace "
                         f"({'; '.join(conflicts[:2])}{more}): give another --out, or remove "
                         "those folders to run them afresh")


def run_sweep(conditions: Sequence[Condition], *, iterations: int, out: str | Path,
              workers: int = 2, scheduler: Any = None, inner_loop: str | None = None,
              plots: bool = True, baselines: bool = True, yardstick_budget: int | None = None,
              ilc_iterations: int | None = None, progress: bool = True,
              runner: Callable[..., dict] = run_condition) -> SweepResult:
    """Run the campaigns of ``conditions`` (and the baselines of the grid ones).

    Nothing a condition does stops the sweep: an exception (``SystemExit`` included,
    ``KeyboardInterrupt`` not), a bad return or the death of its worker process becomes
    that condition's ``failed`` row, and ``sweep.csv`` keeps every row.

    Parameters
    ----------
    conditions : sequence of Condition
        From :func:`expand_grid`; names must be unique.
    iterations : int
        Optimized engagements per campaign.
    out : path
        The sweep folder (created).
    workers : int
        Local worker processes (0: in this process); for ``scheduler="local"``, the
        LocalCluster's workers.
    scheduler : str or LocalCluster, optional
        A Dask scheduler address (``tcp://host:8786``), ``"local"``, or a cluster object.
    inner_loop : str, optional
        Inner pressure loop of the campaigns (default: the campaign's default).
    plots : bool
        ``robustness.png``, and the campaign figures of the grid conditions (the random
        plants' campaigns write none: a hundred sets of figures cost more than their
        campaigns, and their traces are in ``robustness.png`` and ``traces.npz``).
    baselines : bool
        Run baselines (a)-(d) for the grid conditions and write ``report.md``; without,
        an earlier sweep's ``baselines.csv`` and ``report.md`` in ``out`` are removed.
    yardstick_budget, ilc_iterations : int, optional
        Engagements per yardstick search (also used to tune the fixed feed-forward) and
        classical-ILC iterations; defaults of :mod:`experiments.baselines`.
    progress : bool
        A tqdm progress bar on stderr.
    runner : callable
        The per-condition function, ``runner(condition, iterations, out, inner_loop,
        plots=...)`` returning the condition's row (top-level and picklable;
        :func:`run_condition`).

    Returns
    -------
    SweepResult

    Raises
    ------
    ValueError
        For bad arguments, a missing Dask or an unreachable scheduler (before anything is
        written to ``out``).
    """
    from experiments import baselines as bl
    from experiments.results import save_json

    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    if workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    names = [c.name for c in conditions]
    if len(set(names)) != len(names):
        raise ValueError("condition names must be unique")
    out = Path(out)
    loop = inner_loop if inner_loop is not None else default_inner_loop()
    budget = int(yardstick_budget or bl.DEFAULT_BUDGET)
    n_ilc = int(bl.DEFAULT_ILC_ITERATIONS if ilc_iterations is None else ilc_iterations)
    grid = [c for c in conditions if c.group == "grid"] if baselines else []
    bases = sorted({c.base for c in grid})
    if len(bases) > 1:
        raise ValueError(f"the baselines are tuned on one bench preset; the grid conditions "
                         f"have {', '.join(bases)}")
    base = bases[0] if bases else "default"
    limit = bl.campaign_jerk_limit(bench_preset(base), loop) if grid else math.nan
    check_sweep_folder(out, conditions, iterations, loop)
    ex = make_executor(workers, scheduler)  # first: an unreachable scheduler writes nothing
    try:
        out.mkdir(parents=True, exist_ok=True)
        settings = {"iterations": iterations, "inner_loop": loop, "workers": workers,
                    "scheduler": None if scheduler is None else str(scheduler),
                    "conditions": len(conditions), "grid": [c.name for c in conditions
                                                            if c.group == "grid"],
                    "random_plants": sum(c.group == "random" for c in conditions),
                    "baselines": bool(baselines), "yardstick_budget": budget,
                    "ilc_iterations": n_ilc, "cache": _cache_name(),
                    "started": time.strftime("%Y-%m-%d %H:%M:%S")}
        save_json(out / SWEEP_JSON, settings)
    except BaseException:
        ex.close()
        raise

    t0 = time.perf_counter()
    rows: dict[str, dict] = {}
    brows: dict[str, list[dict]] = {}
    tuned = tuned_cache(out, budget, limit, base) if grid else None
    tuned_parts: dict[str, dict] = {}
    bar = _bar(len(conditions) + len(grid), progress)
    pending: dict[Any, tuple[str, Any]] = {}

    def submit(what: str, item: Any, fn: Callable[..., Any], *args: Any, **kw: Any) -> None:
        try:
            f = ex.submit(fn, *args, **kw)
        except Exception as exc:  # e.g. a cluster gone: the task's failure, not the sweep's
            f = _failed_future(exc)
        pending[f] = (what, item)

    def submit_baselines() -> None:
        for c in grid:
            submit("baselines", c, _safe_baselines, c, str(out), tuned, budget, n_ilc, limit)

    def settle(f: Any, what: str, item: Any) -> None:
        nonlocal tuned
        if what == "tune":
            try:
                tuned_parts[item] = f.result()
            except TASK_ERRORS as exc:
                log.warning("tuning the %s feed-forward failed: %s", item, exc)
                tuned_parts[item] = {"error": f"{type(exc).__name__}: {exc}"}
            if len(tuned_parts) == 2:
                tuned = dict(tuned_parts)
                if all("error" not in v for v in tuned.values()):
                    save_tuned(out, budget, limit, tuned, base)
                    submit_baselines()
                else:
                    err = "; ".join(v["error"] for v in tuned.values() if "error" in v)
                    for c in grid:
                        brows[c.name] = _failed_baselines(c, limit, err)
                        bar.update(1)
            return
        if what == "campaign":
            rows[item.name] = _campaign_result(item, f)
            if rows[item.name]["status"] == "failed":
                log.warning("condition %s failed: %s", item.name, rows[item.name]["error"])
        else:
            brows[item.name] = _baselines_result(item, f, limit)
        bar.update(1)
        bar.set_postfix(failed=sum(r["status"] == "failed" for r in rows.values()))
        try:
            write_tables(out, conditions, rows, brows)
        except OSError as exc:  # written again at the end
            log.warning("could not update %s: %s", SWEEP_CSV, exc)

    try:
        if grid and tuned is None:  # first, so the baselines can follow early
            for kind in ("pressure", "current"):
                submit("tune", kind, tune_task, kind, budget, limit, base, priority=10)
        for c in conditions:
            submit("campaign", c, _safe, runner, c, (iterations, str(out), loop),
                   {"plots": plots and c.group == "grid"}, str(out))
        if grid and tuned is not None:
            submit_baselines()
        while pending:
            ready = {f for f in pending if isinstance(f, cf.Future) and f.done()}
            try:
                done = ready or ex.wait_any(set(pending))
            except Exception as exc:  # the back end itself failed: every task left fails
                log.warning("the executor failed: %s", exc)
                pending = {_failed_future(exc): v for v in pending.values()}
                continue
            for f in done:
                what, item = pending.pop(f)
                settle(f, what, item)
    finally:
        bar.close()
        ex.close()
    wall = time.perf_counter() - t0
    for c in conditions:  # every condition has a row, whatever happened
        rows.setdefault(c.name, failed_row(c, "not run"))
    removed = settle_tables(out, conditions, rows, brows, baselines=baselines)
    settings.update(wall_s=wall, finished=time.strftime("%Y-%m-%d %H:%M:%S"))
    save_json(out / SWEEP_JSON, settings)
    ordered = [rows[c.name] for c in conditions]
    flat_b = [r for c in conditions for r in brows.get(c.name, [])]
    if plots:
        try:
            from experiments.plots import plot_robustness

            plot_robustness(out, conditions, ordered)
        except Exception as exc:  # a figure must not lose the sweep's numbers
            log.warning("robustness figure failed: %s", exc)
    report, report_error = None, ""
    if baselines:
        from experiments.report import write_report

        try:
            report = write_report(out)
        except Exception as exc:  # the tables are written: keep them, drop a stale report
            report_error = f"{type(exc).__name__}: {exc}".replace("\n", " ")
            log.warning("report.md failed: %s", report_error)
            (out / REPORT_MD).unlink(missing_ok=True)
    return SweepResult(out=out, rows=ordered, baseline_rows=flat_b, wall_s=wall,
                       baselines=bool(baselines), report=report, removed=removed,
                       report_error=report_error)


# --------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------
def _cache_name() -> str | None:
    """The cache folder this process reads (:mod:`experiments.cache`), for ``sweep.json``."""
    from experiments.cache import cache_folder

    folder = cache_folder()
    return None if folder is None else str(folder)


def cli_sweep(args) -> int:
    """``clutch-ilc sweep``: expand the grid, run the sweep, print a short summary.

    Exit status 0 when every condition ran (or was cached), 1 when some failed (they are
    in ``sweep.csv`` with their errors), 2 on bad input (raised as ``ValueError``: also a
    missing Dask or an unreachable ``--scheduler``).
    """
    from experiments.paths import check_output_dir

    check_output_dir(args.out, "--out")  # before the scheduler is reached or a file written
    if getattr(args, "cache", None) is not None:
        from experiments.cache import CACHE_ENV

        # the local worker processes inherit it (experiments.cache)
        os.environ[CACHE_ENV] = str(check_output_dir(args.cache, "--cache").absolute())
    if args.scheduler is not None and logging.getLogger().getEffectiveLevel() > logging.INFO:
        try:
            import distributed  # noqa: F401 - its import sets its loggers to INFO
        except ImportError:
            raise ValueError(NO_DASK) from None

        # they would reach the root handler of the CLI: keep them for --verbose
        logging.getLogger("distributed").setLevel(logging.WARNING)
    conditions = expand_grid(args.temperatures, args.inertias, args.variations, args.seed,
                             base=args.bench_preset or "default")
    res = run_sweep(conditions, iterations=args.iterations, out=args.out,
                    workers=args.workers, scheduler=args.scheduler,
                    inner_loop=args.inner_loop, plots=not args.no_plots,
                    baselines=args.baselines, yardstick_budget=args.yardstick_budget,
                    progress=not args.quiet)
    if not args.quiet:
        print(format_sweep(res))
    return 1 if any(r["status"] == "failed" for r in res.rows) else 0
