"""The tables of a sweep (``sweep.csv``, ``baselines.csv``) and its terminal summary.

At the end of a sweep the folder's top-level files describe that sweep and no earlier one:
:func:`settle_tables` rewrites ``sweep.csv`` and ``baselines.csv`` from its rows and, for a
sweep without baselines, removes the ``baselines.csv`` and ``report.md`` an earlier sweep
into the same folder left (the per-condition caches stay, so nothing is lost).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from experiments.metrics import TIME_BUDGET_COLUMNS
from plant.variation import VARIATION_SPREADS

if TYPE_CHECKING:
    from experiments.grid import Condition

SWEEP_CSV = "sweep.csv"
BASELINES_CSV = "baselines.csv"
REPORT_MD = "report.md"

LEAD_COLUMNS = ["name", "group", "status", "error", "wall_s"]
"""First columns of ``sweep.csv``; the summary.json keys and the plant parameters follow."""

BASELINE_COLUMNS = ["condition", "temperature_c", "inertia_kgm2", "method", "status", "error",
                    "engagement_time_s", "max_abs_jerk", "jerk_limit", "jerk_ok",
                    "iterations_to_converge", "settled_iteration", "rms_error_bar",
                    "feasible", "evaluations", "wall_s", *TIME_BUDGET_COLUMNS, "profile"]
"""Columns of ``baselines.csv`` (one row per grid condition and baseline); the time budget
(:func:`experiments.metrics.time_budget`) is that of the engagement the row reports."""


class SweepOutcome(Protocol):
    """What :func:`format_sweep` reads of :class:`experiments.sweep.SweepResult`."""

    out: Path
    rows: list[dict[str, Any]]
    wall_s: float
    baselines: bool
    report: Path | None
    removed: list[Path]
    report_error: str

    @property
    def failed(self) -> list[dict[str, Any]]:
        """The failed rows, conditions and baselines."""


def sweep_columns(rows: Sequence[dict]) -> list[str]:
    """Columns of ``sweep.csv``: :data:`LEAD_COLUMNS`, summary keys, plant parameters.

    The summary keys in the order the rows give them, the varied plant parameters
    (``plant.variation.VARIATION_SPREADS``) last, so grid and random rows line up.
    """
    cols = list(LEAD_COLUMNS)
    spread_keys = [k for r in rows for k in r if k in VARIATION_SPREADS]
    for r in rows:
        for k in r:
            if k not in cols and k not in spread_keys:
                cols.append(k)
    for k in spread_keys:
        if k not in cols:
            cols.append(k)
    return cols


def write_tables(out: Path, conditions: Sequence[Condition], rows: dict[str, dict],
                 baseline_rows: dict[str, list[dict]], *, always_baselines: bool = False
                 ) -> None:
    """Write ``out/sweep.csv`` (and ``baselines.csv`` when there are baseline rows, or
    always with ``always_baselines``).

    Rows are keyed by condition name and written in the order of ``conditions``;
    conditions without a row yet are left out.
    """
    from experiments.results import save_csv

    ordered = [rows[c.name] for c in conditions if c.name in rows]
    save_csv(out / SWEEP_CSV, ordered, sweep_columns(ordered))
    if baseline_rows or always_baselines:
        brows = [r for c in conditions for r in baseline_rows.get(c.name, [])]
        save_csv(out / BASELINES_CSV, brows, BASELINE_COLUMNS)


def settle_tables(out: Path, conditions: Sequence[Condition], rows: dict[str, dict],
                  baseline_rows: dict[str, list[dict]], *, baselines: bool) -> list[Path]:
    """The final tables of a sweep; the stale files removed.

    Writes ``sweep.csv`` and, with ``baselines``, ``baselines.csv`` (even with no rows, so
    the report never reads an earlier sweep's); without, removes ``baselines.csv`` and
    ``report.md`` of an earlier sweep (the report is written by the caller).

    Returns
    -------
    list of Path
        The files removed.
    """
    removed = []
    write_tables(out, conditions, rows, baseline_rows if baselines else {},
                 always_baselines=baselines)
    if not baselines:
        for name in (BASELINES_CSV, REPORT_MD):
            if (out / name).exists():
                (out / name).unlink()
                removed.append(out / name)
    return removed


def format_sweep(res: SweepOutcome) -> str:
    """A few lines for the terminal: counts per status, failures, the files of the sweep.

    Lists the files this sweep wrote (``report.md`` only when it wrote it), the stale
    ones it removed, and why ``report.md`` is missing where it is.
    """
    counts: dict[str, int] = {}
    for r in res.rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    lines = [f"clutch-ilc sweep: {len(res.rows)} conditions in {res.wall_s:.1f} s ("
             + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + f") -> {res.out}"]
    for r in res.failed:
        lines.append(f"  failed: {r.get('name') or r.get('condition')}"
                     f"{' ' + r['method'] if 'method' in r else ''}: {r['error']}")
    files = [res.out / SWEEP_CSV]
    if res.baselines:
        files.append(res.out / BASELINES_CSV)
    if res.report is not None:
        files.append(res.report)
    lines.append("  " + ", ".join(str(f) for f in files))
    if res.removed:
        lines.append("  removed " + ", ".join(f.name for f in res.removed)
                     + " of an earlier sweep: this one ran without baselines")
    if res.report_error:
        lines.append(f"  {REPORT_MD} not written: {res.report_error}")
    return "\n".join(lines)
