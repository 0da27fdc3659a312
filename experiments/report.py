"""``DIR/report.md`` of a sweep: the learning controller against the baselines.

:func:`write_report` reads what :func:`experiments.sweep.run_sweep` wrote (``sweep.csv``,
``baselines.csv``, ``sweep.json``) and writes, in Markdown:

* per grid condition, a table of engagement time and max |jerk| after convergence and
  iterations to converge for the learning controller and baselines (a)-(d), the ratio of
  every engagement time to the yardstick's, and whether the learning controller beats
  each baseline (it must meet the jerk limit; a baseline that does not is beaten, one
  that does is compared on engagement time);
* an overview table over the grid;
* for the random plants, the success rate (converged by iteration
  :data:`SUCCESS_ITERATIONS` with the jerk within its limit: the campaign's
  ``converged_iteration``, which already requires the jerk within the limit from that
  iteration on), the median and worst engagement time and jerk, and the plants that did
  not succeed;
* where the time goes in each grid condition: the learning controller's engagement and
  the yardstick's split into the fill and four parts of the slip phase
  (:func:`experiments.metrics.time_budget`, the ``*_s`` columns of ``iterations.csv`` and
  ``baselines.csv``), with the difference part by part;
* failures, and wall times.

The learning controller's "after convergence" values are the summary's
``converged_engagement_time_s`` / ``converged_max_abs_jerk``; a campaign that did not
converge shows its last engagement, marked "not converged". Baselines (a), (b) and (d)
are single open-loop engagements (no iterations); (c) shows its last iteration and the
iteration from which it stays within 2 % (tracking error and engagement time) with the
jerk within the limit.

``clutch-ilc report --sweep DIR`` rewrites the report from the files.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from experiments.metrics import TIME_BUDGET_COLUMNS

SUCCESS_ITERATIONS = 10
"""A random plant succeeds when its campaign converged by this iteration (issue 7)."""

METHOD_LABELS = {
    "learning": "learning controller",
    "fixed_ff": "(a) fixed feed-forward",
    "ff_pid": "(b) feed-forward + PID",
    "classical_ilc": "(c) classical ILC",
    "yardstick": "(d) yardstick",
}


def _num(v: Any) -> float:
    if v is None or v == "" or v == "None":
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _int_or_none(v: Any) -> int | None:
    f = _num(v)
    return int(f) if math.isfinite(f) else None


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """Rows of a CSV file as dicts of strings ([] when the file does not exist)."""
    path = Path(path)
    if not path.exists():
        return []
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            return list(csv.DictReader(fh))
    except (UnicodeDecodeError, csv.Error) as exc:  # a binary or broken file
        raise ValueError(f"{path} is not a CSV text file: {exc}") from None


def _fmt(v: float, digits: int = 3) -> str:
    return f"{v:.{digits}f}" if math.isfinite(v) else "-"


def _fmt0(v: float) -> str:
    return f"{v:.0f}" if math.isfinite(v) else "-"


def learning_metrics(row: dict[str, str]) -> dict[str, Any]:
    """Engagement time, jerk, limit and convergence of one campaign row of ``sweep.csv``."""
    conv = _int_or_none(row.get("converged_iteration"))
    its = _int_or_none(row.get("iterations"))
    if conv is not None and not (conv >= 0 and (its is None or conv <= its)):
        conv = None  # an iteration the campaign did not run (an edited table): no convergence
    if conv is not None:
        t, j = _num(row.get("converged_engagement_time_s")), _num(row.get("converged_max_abs_jerk"))
    else:
        t, j = _num(row.get("final_engagement_time_s")), _num(row.get("final_max_abs_jerk"))
    limit = _num(row.get("jerk_limit"))
    return {"engagement_time_s": t, "max_abs_jerk": j, "jerk_limit": limit,
            "converged_iteration": conv, "iterations": its,
            "jerk_ok": math.isfinite(t) and math.isfinite(j) and j <= limit,
            "status": row.get("status", "")}


def is_success(row: dict[str, str], within: int = SUCCESS_ITERATIONS) -> bool:
    """Converged by iteration ``within`` with the jerk within the limit (and not failed)."""
    if row.get("status") == "failed":
        return False
    m = learning_metrics(row)
    return m["converged_iteration"] is not None and m["converged_iteration"] <= within \
        and m["jerk_ok"]


def _ratio(a: float, b: float) -> float:
    """``a / b``, NaN unless both are finite and ``b > 0`` (times and limits from a file
    that may have been edited)."""
    return a / b if math.isfinite(a) and math.isfinite(b) and b > 0 else math.nan


def _verdict(lc: dict, b: dict) -> str:
    if b.get("status") == "failed":
        return "n/a (failed)"
    if not lc["jerk_ok"]:
        return "no: learning controller over the jerk limit"
    bt, bj, lim = b["engagement_time_s"], b["max_abs_jerk"], b["jerk_limit"]
    if not math.isfinite(bt):
        return "yes (baseline never synchronises)"
    if math.isfinite(bj) and bj > lim:
        return f"yes (baseline jerk {_ratio(bj, lim):.1f}x the limit)"
    d = (_ratio(lc["engagement_time_s"], bt) - 1.0) * 100.0
    if not math.isfinite(d):
        return "-"
    return f"yes ({-d:.1f} % faster)" if d < 0 else f"no ({d:.1f} % slower)"


def _baseline_metrics(row: dict[str, str]) -> dict[str, Any]:
    t, j, lim = (_num(row.get(k)) for k in ("engagement_time_s", "max_abs_jerk", "jerk_limit"))
    return {"engagement_time_s": t, "max_abs_jerk": j, "jerk_limit": lim,
            "iterations_to_converge": _int_or_none(row.get("iterations_to_converge")),
            "settled_iteration": _int_or_none(row.get("settled_iteration")),
            "status": row.get("status", ""), "error": row.get("error", ""),
            "jerk_ok": math.isfinite(t) and (not math.isfinite(j) or j <= lim)}


def _condition_table(name: str, lc_row: dict | None, brows: dict[str, dict]) -> list[str]:
    ys = brows.get("yardstick")
    ys_t = ys["engagement_time_s"] if ys and ys["status"] != "failed" else math.nan
    lines = ["| method | engagement time [s] | max jerk [rad/s^3] | jerk / limit "
             "| iterations to converge | t / yardstick | learning controller better? |",
             "|---|---|---|---|---|---|---|"]

    def ratio(t: float) -> str:
        r = _ratio(t, ys_t)
        return f"{r:.3f}" if math.isfinite(r) else "-"

    lc = None
    if lc_row is not None:
        lc = learning_metrics(lc_row)
        if lc["status"] == "failed":
            lines.append(f"| {METHOD_LABELS['learning']} | failed: {lc_row.get('error', '')} "
                         "| | | | | |")
            lc = None
        else:
            conv = lc["converged_iteration"]
            it = str(conv) if conv is not None else (
                f"not converged in {lc['iterations']}")
            over = _ratio(lc["max_abs_jerk"], lc["jerk_limit"])
            lines.append(
                f"| {METHOD_LABELS['learning']} | {_fmt(lc['engagement_time_s'])} "
                f"| {_fmt0(lc['max_abs_jerk'])} | {_fmt(over, 2)} "
                f"| {it} | {ratio(lc['engagement_time_s'])} | |")
    for method in ("fixed_ff", "ff_pid", "classical_ilc", "yardstick"):
        b = brows.get(method)
        if b is None:
            continue
        if b["status"] == "failed":
            lines.append(f"| {METHOD_LABELS[method]} | failed: {b['error']} | | | | | |")
            continue
        if method == "classical_ilc":
            conv = b["iterations_to_converge"]
            it = str(conv) if conv is not None else (
                f"none (settles at {b['settled_iteration']}, jerk over the limit)"
                if b["settled_iteration"] is not None else "none")
        else:
            it = "n/a (open loop)"
        verdict = _verdict(lc, b) if lc is not None and method != "yardstick" else ""
        lines.append(
            f"| {METHOD_LABELS[method]} | {_fmt(b['engagement_time_s'])} "
            f"| {_fmt0(b['max_abs_jerk'])} | {_fmt(_ratio(b['max_abs_jerk'], b['jerk_limit']), 2)} "
            f"| {it} | {ratio(b['engagement_time_s'])} | {verdict} |")
    return lines


TIME_BUDGET_LABELS = ("to contact", "contact to 0.9", "0.9 to 0.5", "0.5 to 0.1",
                      "0.1 to sync")
"""Column labels of the time-budget table (slip levels)."""


def _learning_budget(d: Path, row: dict[str, str]) -> dict[str, float] | None:
    """The time budget of the campaign's converged (else last) iteration, from its
    ``iterations.csv``; None when the file or the columns are missing."""
    its = read_csv(d / row["name"] / "iterations.csv")
    if not its or TIME_BUDGET_COLUMNS[0] not in its[0]:
        return None
    conv = _int_or_none(row.get("converged_iteration"))
    pick = [r for r in its if _int_or_none(r.get("iteration")) == conv] if conv else []
    r = pick[0] if pick else its[-1]
    return {k: _num(r.get(k)) for k in TIME_BUDGET_COLUMNS}


def _time_budget_section(d: Path, grid: list[dict], raw_b: dict[str, dict]) -> list[str]:
    lines = ["### Where the time goes", "",
             "The learning controller's converged engagement (its last one where it did not "
             "converge) and the yardstick's, split "
             "at contact and at the first true slip below 0.9, 0.5 and 0.1 (s; the parts add "
             "up to the engagement time). The difference row shows which part makes the gap.",
             "", "| condition | method | " + " | ".join(TIME_BUDGET_LABELS) + " | total |",
             "|---|---|" + "---|" * (len(TIME_BUDGET_LABELS) + 1)]
    any_row = False
    for r in grid:
        lc = _learning_budget(d, r) if r.get("status") != "failed" else None
        y = raw_b.get(r["name"], {}).get("yardstick")
        ys = ({k: _num(y.get(k)) for k in TIME_BUDGET_COLUMNS}
              if y and y.get("status") != "failed" and TIME_BUDGET_COLUMNS[0] in y else None)
        for label, b in (("learning controller", lc), ("(d) yardstick", ys)):
            if b is not None:
                any_row = True
                lines.append(f"| `{r['name']}` | {label} | "
                             + " | ".join(_fmt(b[k]) for k in TIME_BUDGET_COLUMNS)
                             + f" | {_fmt(sum(b.values()))} |")
        if lc is not None and ys is not None:
            diff = {k: lc[k] - ys[k] for k in TIME_BUDGET_COLUMNS}
            lines.append(f"| `{r['name']}` | difference | "
                         + " | ".join(f"{diff[k]:+.3f}" if math.isfinite(diff[k]) else "-"
                                      for k in TIME_BUDGET_COLUMNS)
                         + f" | {sum(diff.values()):+.3f} |")
    return lines + [""] if any_row else []


def _quantiles(values: list[float]) -> tuple[float, float]:
    v = sorted(x for x in values if math.isfinite(x))
    if not v:
        return math.nan, math.nan
    n = len(v)
    med = v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])
    return med, v[-1]


def _need_columns(path: Path, rows: list[dict[str, str]], names: tuple[str, ...]) -> None:
    """ValueError naming the file where its rows lack one of the columns ``names``."""
    missing = [n for n in names if rows and any(r.get(n) is None for r in rows)]
    if missing:
        raise ValueError(f"{path} is not a table of a clutch-ilc sweep: no column "
                         f"{', '.join(repr(n) for n in missing)} in every row")


def write_report(sweep_dir: str | Path) -> Path:
    """Write ``sweep_dir/report.md`` from the sweep's files; return its path.

    Raises
    ------
    ValueError
        When ``sweep_dir`` holds no ``sweep.csv``.
    """
    from experiments.results import _atomic_write

    d = Path(sweep_dir)
    rows = read_csv(d / "sweep.csv")
    if not rows:
        raise ValueError(f"no sweep results in {d} (sweep.csv not found or empty)")
    _need_columns(d / "sweep.csv", rows, ("name", "group"))
    settings: dict[str, Any] = {}
    if (d / "sweep.json").exists():
        try:
            settings = json.loads((d / "sweep.json").read_text())
        except (OSError, ValueError, RecursionError):  # unreadable (a folder), not JSON, or
            settings = {}  # nested too deep: the report is written without the settings
        if not isinstance(settings, dict):
            settings = {}
        if not isinstance(settings.get("wall_s", 0.0), int | float):
            settings.pop("wall_s")
    brows_all = read_csv(d / "baselines.csv")
    _need_columns(d / "baselines.csv", brows_all, ("condition", "method"))
    by_cond: dict[str, dict[str, dict]] = {}
    raw_b: dict[str, dict[str, dict]] = {}
    for r in brows_all:
        by_cond.setdefault(r["condition"], {})[r["method"]] = _baseline_metrics(r)
        raw_b.setdefault(r["condition"], {})[r["method"]] = r

    grid = [r for r in rows if r.get("group") == "grid"]
    rand = [r for r in rows if r.get("group") == "random"]
    out = ["# Robustness sweep report", ""]
    out.append(f"Folder `{d}`: {len(rows)} conditions ({len(grid)} grid, {len(rand)} random "
               f"plants), {settings.get('iterations', '?')} iterations per campaign, inner "
               f"loop `{settings.get('inner_loop', '?')}`.")
    if "wall_s" in settings:
        out.append(f"Sweep wall time {settings['wall_s']:.1f} s on "
                   + (f"Dask scheduler `{settings['scheduler']}`" if settings.get("scheduler")
                      else f"{settings.get('workers', '?')} local workers")
                   + f" (started {settings.get('started', '?')}).")
    walls = [_num(r.get("wall_s")) for r in rows if r.get("status") == "ok"]
    med_w, max_w = _quantiles(walls)
    if math.isfinite(med_w):
        out.append(f"Campaign compute time: median {med_w:.1f} s, longest {max_w:.1f} s "
                   f"({len(walls)} run in this or an earlier invocation; cached ones keep "
                   "their first time).")
    out.append("")
    out.append("Learning controller: after convergence (`converged_iteration`, the "
               "README's convergence rule); "
               "baselines (a), (b), (d) are one open-loop engagement, (c) its last "
               "iteration. Jerk: max |d alpha_out/dt| after contact at 10 Hz, true signals.")
    out.append("")

    if grid:
        out.append("## Grid conditions")
        out.append("")
        overview = ["| condition | learning [s] | (a) [s] | (b) [s] | (c) [s] | "
                    "yardstick [s] | learning / yardstick | learning jerk ok |",
                    "|---|---|---|---|---|---|---|---|"]
        for r in grid:
            name = r["name"]
            b = by_cond.get(name, {})
            t, j = _num(r.get("temperature_c")), _num(r.get("inertia_kgm2"))
            out.append(f"### {t:g} C, {j:g} kg m2 (`{name}`)")
            out.append("")
            if not b:
                out.append("(no baselines for this condition)")
                out.append("")
            out.extend(_condition_table(name, r, b))
            out.append("")
            lc = learning_metrics(r) if r.get("status") != "failed" else None

            def cell(m: str, b=b) -> str:
                x = b.get(m)
                if x is None or x["status"] == "failed":
                    return "-"
                s = _fmt(x["engagement_time_s"])
                return s + ("" if x["jerk_ok"] else " (jerk!)")

            ys = b.get("yardstick")
            ratio = (_ratio(lc["engagement_time_s"], ys["engagement_time_s"])
                     if lc and ys and ys["status"] != "failed" else math.nan)
            overview.append(
                f"| `{name}` | {_fmt(lc['engagement_time_s']) if lc else 'failed'}"
                f"{'' if not lc or lc['jerk_ok'] else ' (jerk!)'} | {cell('fixed_ff')} "
                f"| {cell('ff_pid')} | {cell('classical_ilc')} | {cell('yardstick')} "
                f"| {_fmt(ratio)} | {'yes' if lc and lc['jerk_ok'] else 'no'} |")
        out.append("### Overview")
        out.append("")
        out.extend(overview)
        out.append("")
        out.append("`(jerk!)`: max jerk above the limit. (a) and (b) are tuned at 40 C / "
                   "8.4 kg m2 and (c)'s reference is drawn there; elsewhere they run "
                   "unchanged.")
        out.append("")
        out.extend(_time_budget_section(d, grid, raw_b))

    if rand:
        ok = [r for r in rand if is_success(r)]
        n = len(rand)
        out.append("## Random plants")
        out.append("")
        out.append(f"Success (converged by iteration {SUCCESS_ITERATIONS}, jerk within the "
                   f"limit): **{len(ok)} / {n} = {100.0 * len(ok) / n:.1f} %**.")
        ms = [learning_metrics(r) for r in rand if r.get("status") != "failed"]
        med_t, worst_t = _quantiles([m["engagement_time_s"] for m in ms])
        med_j, worst_j = _quantiles([m["max_abs_jerk"] for m in ms])
        out.append("")
        out.append("| | median | worst |")
        out.append("|---|---|---|")
        out.append(f"| engagement time [s] | {_fmt(med_t)} | {_fmt(worst_t)} |")
        out.append(f"| max jerk [rad/s^3] | {_fmt0(med_j)} | {_fmt0(worst_j)} |")
        conv = [m["converged_iteration"] for m in ms if m["converged_iteration"] is not None]
        med_c, worst_c = _quantiles([float(c) for c in conv])
        out.append(f"| iterations to converge | {_fmt(med_c, 1)} | {_fmt0(worst_c)} |")
        out.append("")
        out.append("(Converged values where the campaign converged, its last engagement "
                   "otherwise; failed campaigns excluded from the distribution.)")
        last_only = sum(1 for m in ms if m["converged_iteration"] is not None
                        and m["converged_iteration"] == m["iterations"])
        if last_only:
            out.append(f"{last_only} campaign(s) 'converged' only at their last iteration "
                       "(no later engagement confirms it).")
        checked = "driveline_mode_hz" in rand[0]  # sweeps before the driveline check: not
        if checked:
            has_mode = [math.isfinite(_num(r.get("driveline_mode_hz"))) for r in rand]
            seen = [r for r, m in zip(rand, has_mode, strict=True) if m]
            rest = [r for r, m in zip(rand, has_mode, strict=True) if not m]
            out.append("")
            out.append(f"The controller's driveline check saw a driveline mode in the measured "
                       f"slip of {len(seen)} / {n} plants (success among them "
                       f"{sum(map(is_success, seen))} / {len(seen)}, among the others "
                       f"{sum(map(is_success, rest))} / {len(rest)}).")
        bad = [r for r in rand if not is_success(r)]
        if bad:
            out.append("")
            out.append("Plants that did not succeed:")
            out.append("")
            out.append("| plant | status | converged at | engagement time [s] | "
                       "max jerk [rad/s^3] | driveline mode seen [Hz] | error |")
            out.append("|---|---|---|---|---|---|---|")
            for r in bad[:30]:
                m = learning_metrics(r)
                conv = m["converged_iteration"]
                out.append(f"| `{r['name']}` | {r.get('status')} | "
                           f"{conv if conv is not None else '-'} "
                           f"| {_fmt(m['engagement_time_s'])} | {_fmt0(m['max_abs_jerk'])} "
                           f"| {_fmt(_num(r.get('driveline_mode_hz')), 1)} "
                           f"| {r.get('error', '')} |")
            if len(bad) > 30:
                out.append(f"| ... {len(bad) - 30} more | | | | | | |")
        out.append("")

    failed = [r for r in rows if r.get("status") == "failed"]
    bfailed = [r for r in brows_all if r.get("status") == "failed"]
    if failed or bfailed:
        out.append("## Failures")
        out.append("")
        for r in failed:
            out.append(f"- condition `{r['name']}`: {r.get('error', '')}")
        for r in bfailed:
            out.append(f"- baseline {r['method']} at `{r['condition']}`: {r.get('error', '')}")
        out.append("")

    path = d / "report.md"
    text = "\n".join(out).rstrip() + "\n"
    _atomic_write(path, lambda tmp: tmp.write_text(text))
    return path


def cli_report(args) -> int:
    """``clutch-ilc report --sweep DIR``: (re)write ``DIR/report.md`` and print its path.

    ``DIR`` must be an existing folder this process can write into
    (:func:`experiments.paths.check_sweep_dir`), holding a ``sweep.csv``.
    """
    from experiments.paths import check_sweep_dir

    path = write_report(check_sweep_dir(args.sweep, "--sweep"))
    print(path)
    return 0
