"""Robustness sweeps: grid expansion, resume, failures, Dask against local, CLI, report."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from experiments.cli import main
from experiments.grid import Condition, expand_grid, grid_name, run_condition
from experiments.plots import last_iteration_traces
from experiments.sweep import run_sweep
from plant import BenchConfig
from plant.variation import VARIATION_SPREADS, random_config

FAST = {"iterations": 1, "inner_loop": "none", "plots": False, "baselines": False,
        "progress": False}
"""Tiny real campaigns: the feed-forward engagement plus one optimized one, current command."""

TIMING = ("wall_s", "median_solve_fraction", "median_estimation_fraction")
"""Columns that hold wall-clock measurements, which differ between runs."""


def _read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _numbers(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING and k != "status"} for r in rows]


# ---- grid expansion -------------------------------------------------------------------
def test_grid_expands_as_asked():
    conds = expand_grid([40, 70], [8.4, 28.6], variations=3, seed=5)
    assert [c.name for c in conds] == ["T40_J8.4", "T40_J28.6", "T70_J8.4", "T70_J28.6",
                                       "plant_000", "plant_001", "plant_002"]
    grid = conds[:4]
    assert [(c.temperature_c, c.inertia_kgm2) for c in grid] == [
        (40.0, 8.4), (40.0, 28.6), (70.0, 8.4), (70.0, 28.6)]
    assert all(c.group == "grid" and c.seed == 5 and c.overrides == () for c in grid)
    for i, c in enumerate(conds[4:]):
        # random plants at the nominal point when several values are given
        assert (c.group, c.seed, c.temperature_c, c.inertia_kgm2) == ("random", 5 + i, 40.0, 8.4)
        expected = random_config(5 + i, base=BenchConfig().replace(temperature_c=40.0,
                                                                   inertia_kgm2=8.4))
        cfg = c.bench_config()
        assert set(VARIATION_SPREADS) <= set(dict(c.overrides))  # and the driveline's
        assert cfg == expected  # the whole widened family's plant, exactly
    # the plants differ from each other and are reproducible
    assert conds[4].overrides != conds[5].overrides
    assert expand_grid([40, 70], [8.4, 28.6], 3, 5) == conds


def test_random_plants_at_the_single_point_given():
    conds = expand_grid([70], [28.6], variations=2, seed=0)
    assert [c.name for c in conds] == ["T70_J28.6", "plant_000", "plant_001"]
    assert all((c.temperature_c, c.inertia_kgm2) == (70.0, 28.6) for c in conds)
    assert conds[1].bench_config().temperature_c == 70.0


def test_names_are_filesystem_safe():
    assert grid_name(40.0, 8.4) == "T40_J8.4"
    assert grid_name(-10.0, 28.6) == "Tm10_J28.6"
    names = [c.name for c in expand_grid([40], [8.4], variations=1000)]
    assert names[1] == "plant_000" and names[-1] == "plant_999"
    assert all(n.replace("_", "").replace(".", "").isalnum() for n in names)


@pytest.mark.parametrize("temps, inertias, variations, match", [
    ([], [8.4], 0, "at least one"),
    ([40, 40], [8.4], 0, "twice"),
    ([float("nan")], [8.4], 0, "finite"),
    ([200], [8.4], 0, "<= 150"),
    ([40], [0.0], 0, ">= 1"),
    ([40], ["abc"], 0, "numbers"),
    ([40], [8.4], -1, "variations"),
])
def test_grid_rejects_bad_values(temps, inertias, variations, match):
    with pytest.raises(ValueError, match=match):
        expand_grid(temps, inertias, variations)


# ---- resume ---------------------------------------------------------------------------
def test_resume_skips_finished_conditions(tmp_path):
    conds = expand_grid([40], [8.4], variations=1, seed=3)
    first = run_sweep(conds, out=tmp_path, workers=0, **FAST)
    assert [r["status"] for r in first.rows] == ["ok", "ok"]
    stamp = {c.name: (tmp_path / c.name / "iterations.csv").stat().st_mtime_ns for c in conds}
    again = run_sweep(conds, out=tmp_path, workers=0, **FAST)
    assert [r["status"] for r in again.rows] == ["cached", "cached"]
    assert {c.name: (tmp_path / c.name / "iterations.csv").stat().st_mtime_ns
            for c in conds} == stamp
    assert _numbers(again.rows) == _numbers(first.rows)
    rows = _read(tmp_path / "sweep.csv")
    assert [r["status"] for r in rows] == ["cached", "cached"]
    # DESIGN.md: the summary.json keys are columns of sweep.csv (its scalars: the nested
    # provenance, configuration and models, is not)
    summary = json.loads((tmp_path / "T40_J8.4" / "summary.json").read_text())
    scalars = {k for k, v in summary.items() if not isinstance(v, dict | list)}
    assert {"configuration", "learned", "model_validation"} <= set(summary) - scalars
    assert scalars <= set(rows[0]) and {"name", "status", "error", "wall_s"} <= set(rows[0])


def test_more_iterations_continue_from_the_checkpoint(tmp_path):
    c = Condition("T40_J8.4", 40.0, 8.4, seed=1)
    run_condition(c, 1, tmp_path / "a", "none", plots=False)
    extended = run_condition(c, 2, tmp_path / "a", "none", plots=False)
    fresh = run_condition(c, 2, tmp_path / "b", "none", plots=False)
    assert extended["status"] == fresh["status"] == "ok"
    assert extended["iterations"] == 2
    # a resumed campaign re-solves its first LP cold (the warm solver is not pickled): the
    # numbers agree to rounding, not bit for bit
    a, b = _numbers([extended])[0], _numbers([fresh])[0]
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], float) and isinstance(b[k], float):
            assert a[k] == pytest.approx(b[k], rel=1e-9, nan_ok=True), k
        else:
            assert a[k] == b[k], k
    its = _read(tmp_path / "a" / "T40_J8.4" / "iterations.csv")
    assert [r["iteration"] for r in its] == ["0", "1", "2"]


def test_a_changed_condition_is_run_again(tmp_path):
    c = Condition("T40_J8.4", 40.0, 8.4, seed=1)
    run_condition(c, 1, tmp_path, "none", plots=False)
    other = Condition("T40_J8.4", 40.0, 8.4, seed=2)
    r = run_condition(other, 1, tmp_path, "none", plots=False)
    assert r["status"] == "ok" and r["seed"] == 2


# ---- failures -------------------------------------------------------------------------
def flaky_runner(condition, iterations, out_root, inner_loop, *, plots=True):
    """A fast stand-in for run_condition that raises for one condition (top level: picklable)."""
    if condition.name == "T70_J8.4":
        raise RuntimeError("boom in the campaign")
    return {"name": condition.name, "group": condition.group, "status": "ok", "error": "",
            "wall_s": 0.0, "iterations": iterations, "temperature_c": condition.temperature_c,
            "inertia_kgm2": condition.inertia_kgm2, "converged_iteration": None}


def test_a_raising_condition_is_reported_and_the_others_finish(tmp_path):
    conds = expand_grid([40, 70], [8.4], variations=1)
    res = run_sweep(conds, out=tmp_path, workers=0, runner=flaky_runner, **FAST)
    status = {r["name"]: r["status"] for r in res.rows}
    assert status == {"T40_J8.4": "ok", "T70_J8.4": "failed", "plant_000": "ok"}
    bad = next(r for r in res.rows if r["status"] == "failed")
    assert bad["error"] == "RuntimeError: boom in the campaign"
    assert "boom" in (tmp_path / "T70_J8.4" / "error.txt").read_text()
    rows = _read(tmp_path / "sweep.csv")
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"]
    assert rows[1]["error"] == "RuntimeError: boom in the campaign"


def test_local_pool_reports_a_bad_plant_and_matches_dask(tmp_path):
    """Process pool: one plant cannot be built, the other runs; Dask gives the same numbers."""
    from dask.distributed import LocalCluster

    good = expand_grid([40], [8.4], variations=1, seed=4)
    bad = Condition("bad_plant", 40.0, 8.4, 0, (("piston_gap_m", -1.0),), group="random")
    local = run_sweep(good + [bad], out=tmp_path / "local", workers=2, **FAST)
    status = {r["name"]: r["status"] for r in local.rows}
    assert status == {"T40_J8.4": "ok", "plant_000": "ok", "bad_plant": "failed"}
    assert "piston_gap_m" in local.rows[-1]["error"]

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:
        dask = run_sweep(good, out=tmp_path / "dask", scheduler=cluster.scheduler_address,
                         **FAST)
    assert [r["status"] for r in dask.rows] == ["ok", "ok"]
    assert _numbers(dask.rows) == _numbers(local.rows[:2])
    for row in dask.rows:
        assert math.isfinite(row["final_engagement_time_s"])
    a = _read(tmp_path / "local" / "sweep.csv")[:2]
    b = _read(tmp_path / "dask" / "sweep.csv")
    assert _numbers(a) == _numbers(b)


# ---- command line ---------------------------------------------------------------------
@pytest.mark.parametrize("argv, fragment", [
    (["--temperatures", "40,abc"], "'abc'"),
    (["--temperatures", "40,,70"], "'40,,70'"),
    (["--temperatures", "40,40"], "twice"),
    (["--temperatures", "400"], "'400'"),
    (["--inertias", "8.4,-1"], "'-1'"),
    (["--iterations", "0"], "'0'"),
    (["--variations", "-3"], "'-3'"),
    (["--workers", "two"], "'two'"),
    (["--inner-loop", "magic"], "'magic'"),
])
def test_cli_bad_values_give_one_line_naming_the_value(tmp_path, capsys, argv, fragment):
    with pytest.raises(SystemExit) as exc:
        main(["sweep", "--out", str(tmp_path), *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and fragment in err


def test_cli_report_without_a_sweep(tmp_path, capsys):
    assert main(["report", "--sweep", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "sweep.csv" in err and len(err.strip().splitlines()) == 1


def _random_rows(modes):
    return [{"name": f"plant_{i:03d}", "group": "random", "status": "ok", "iterations": "12",
             "converged_iteration": "6" if i % 2 == 0 else "", "converged_engagement_time_s":
             "0.9", "converged_max_abs_jerk": "500", "final_engagement_time_s": "0.9",
             "final_max_abs_jerk": "500" if i % 2 == 0 else "1500", "jerk_limit": "600",
             **({} if m is False else {"driveline_mode_hz": "" if m is None else str(m)})}
            for i, m in enumerate(modes)]


def _write_sweep_csv(d: Path, rows: list[dict]) -> None:
    d.mkdir(parents=True, exist_ok=True)
    with open(d / "sweep.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def test_report_counts_the_plants_whose_driveline_mode_was_seen(tmp_path):
    """Plants 0-3: a mode seen on 1 and 2 (plant 2 succeeds); the failing ones name it."""
    from experiments.report import write_report

    _write_sweep_csv(tmp_path / "new", _random_rows([None, 11.04, 6.5, None]))
    text = write_report(tmp_path / "new").read_text()
    assert "driveline mode in the measured slip of 2 / 4 plants (success among them 1 / 2, " \
           "among the others 1 / 2)" in text
    assert "| `plant_001` | ok | - | 0.900 | 1500 | 11.0 |" in text
    assert "| `plant_003` | ok | - | 0.900 | 1500 | - |" in text
    # a sweep written before the check: no count, the column empty
    _write_sweep_csv(tmp_path / "old", _random_rows([False] * 4))
    text = write_report(tmp_path / "old").read_text()
    assert "driveline check saw" not in text
    assert "| `plant_001` | ok | - | 0.900 | 1500 | - |" in text


def test_a_sweep_json_that_cannot_be_read_leaves_the_settings_out(tmp_path, capsys):
    # a folder named sweep.json ended the command with exit 1 ("Is a directory"), where a
    # sweep.json that is not JSON is skipped
    _write_sweep_csv(tmp_path, _random_rows([None, 11.04]))
    (tmp_path / "sweep.json").mkdir()
    assert main(["report", "--sweep", str(tmp_path)]) == 0
    assert "plant_001" in (tmp_path / "report.md").read_text()
    assert capsys.readouterr().err == ""


def test_a_convergence_at_an_iteration_never_run_is_no_success():
    from experiments.report import is_success

    ok, = _random_rows([False])
    assert is_success(ok)
    for bad in ("-3", "13", "1e9"):
        assert not is_success({**ok, "converged_iteration": bad}), bad


def test_cli_sweep_with_baselines_report_and_figure(tmp_path, capsys):
    """The whole pipeline, tiny: one grid condition, one random plant, 5-engagement searches."""
    out = tmp_path / "sw"
    rc = main(["sweep", "--temperatures", "40", "--inertias", "8.4", "--iterations", "1",
               "--variations", "1", "--seed", "2", "--inner-loop", "none", "--workers", "0",
               "--yardstick-budget", "5", "--out", str(out), "--quiet"])
    assert rc == 0
    rows = _read(out / "sweep.csv")
    assert [r["name"] for r in rows] == ["T40_J8.4", "plant_000"]
    base = _read(out / "baselines.csv")
    assert [r["method"] for r in base] == ["fixed_ff", "ff_pid", "classical_ilc", "yardstick"]
    assert all(r["status"] == "ok" and r["condition"] == "T40_J8.4" for r in base)
    assert all(float(r["jerk_limit"]) == 600.0 for r in base)
    tuned = json.loads((out / "feedforward_tuned.json").read_text())
    assert tuned["budget"] == 5 and tuned["current"]["kind"] == "current"
    assert (out / "robustness.png").stat().st_size > 1000
    tr = last_iteration_traces(out / "T40_J8.4")
    assert tr["iteration"] == 1 and tr["slip"].size == tr["t"].size
    report = (out / "report.md").read_text()
    for text in ("40 C, 8.4 kg m2", "(d) yardstick", "(c) classical ILC", "Random plants",
                 "Success", "Where the time goes"):
        assert text in report
    # the time budget: learning and yardstick rows add up to their engagement times
    lc_it = _read(out / "T40_J8.4" / "iterations.csv")[-1]
    ys = next(r for r in base if r["method"] == "yardstick")
    budget_rows = [line for line in report.splitlines() if line.startswith("| `T40_J8.4` |")
                   and ("learning controller" in line or "yardstick" in line
                        or "difference" in line)]
    assert len(budget_rows) == 3
    totals = [float(line.rstrip(" |").split("|")[-1]) for line in budget_rows]
    assert totals[0] == pytest.approx(float(lc_it["engagement_time_s"]), abs=1.5e-3)
    assert totals[1] == pytest.approx(float(ys["engagement_time_s"]), abs=1.5e-3)
    assert totals[2] == pytest.approx(totals[0] - totals[1], abs=2e-3)
    # report --sweep rewrites the same file
    (out / "report.md").unlink()
    assert main(["report", "--sweep", str(out)]) == 0
    assert (out / "report.md").read_text() == report
    # an edited table (a zero limit, a zero yardstick time) is reported with "-", not a crash
    for name, key, match in (("sweep.csv", "jerk_limit", None),
                             ("baselines.csv", "engagement_time_s", "yardstick")):
        table = _read(out / name)
        for r in table:
            if match is None or r["method"] == match:
                r[key] = "0"
        with open(out / name, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(table[0]))
            w.writeheader()
            w.writerows(table)
    assert main(["report", "--sweep", str(out)]) == 0
    assert "| - |" in (out / "report.md").read_text()
    capsys.readouterr()


def test_sweep_task_logs_carry_the_condition_name(caplog):
    """A hundred plants' warnings on one terminal: each names its plant; other libraries'
    records and records after the task are left alone."""
    import logging

    from experiments.sweep import tagged_logs

    with caplog.at_level(logging.INFO):
        with tagged_logs("plant_007"):
            logging.getLogger("ilc").warning("slip model update refused: fit %.1f %%", -3.3)
            logging.getLogger("distributed.worker").warning("heartbeat")
        logging.getLogger("ilc").warning("after")
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ["[plant_007] slip model update refused: fit -3.3 %", "heartbeat", "after"]
