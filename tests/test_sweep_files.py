"""A sweep folder's files: consistent after a re-run with other options, modes per umask."""

from __future__ import annotations

import csv
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from experiments.grid import expand_grid
from experiments.results import save_json, save_npz
from experiments.sweep import run_sweep
from experiments.tables import format_sweep

TINY_BASELINES = {"iterations": 1, "inner_loop": "none", "plots": False, "progress": False,
                  "workers": 0, "yardstick_budget": 3, "ilc_iterations": 0}
"""Real baselines with 3-engagement searches and no ILC iterations: about a second."""


def _read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def fake_runner(condition, iterations, out_root, inner_loop, *, plots=True):
    """A campaign stand-in that writes a summary and last-iteration traces, as one would."""
    d = Path(out_root) / condition.name
    row = {"iterations": iterations, "temperature_c": condition.temperature_c,
           "inertia_kgm2": condition.inertia_kgm2, "converged_iteration": 1,
           "converged_engagement_time_s": 0.8, "converged_max_abs_jerk": 500.0,
           "final_engagement_time_s": 0.8, "final_max_abs_jerk": 500.0, "jerk_limit": 600.0}
    save_json(d / "summary.json", row)
    t = np.linspace(0.0, 1.0, 11)
    save_npz(d / "traces.npz", {"it01_measured_t": t, "it01_measured_pressure_bar": t,
                                "it01_true_t": t, "it01_true_slip": 1.0 - t,
                                "it01_true_torque_nm": t})
    return {"name": condition.name, "group": condition.group, "status": "ok", "error": "",
            "wall_s": 0.0, **row}


def test_a_rerun_rewrites_or_removes_the_report(tmp_path):
    first = run_sweep(expand_grid([40], [8.4]), out=tmp_path, runner=fake_runner,
                      **TINY_BASELINES)
    assert first.report == tmp_path / "report.md"
    assert "T40_J8.4" in first.report.read_text()
    assert {r["condition"] for r in _read(tmp_path / "baselines.csv")} == {"T40_J8.4"}

    # without baselines: the earlier report and baseline table go, and the summary says so
    second = run_sweep(expand_grid([70], [8.4]), out=tmp_path, runner=fake_runner,
                       baselines=False, **TINY_BASELINES)
    assert not (tmp_path / "report.md").exists()
    assert not (tmp_path / "baselines.csv").exists()
    assert second.report is None
    assert sorted(p.name for p in second.removed) == ["baselines.csv", "report.md"]
    text = format_sweep(second)
    assert "report.md of an earlier sweep" in text and "ran without baselines" in text
    assert str(tmp_path / "report.md") not in text
    assert [r["name"] for r in _read(tmp_path / "sweep.csv")] == ["T70_J8.4"]
    assert (tmp_path / "T40_J8.4" / "baselines.json").exists()  # the caches stay

    # with baselines again, other conditions: report and tables describe this sweep only
    third = run_sweep(expand_grid([70], [8.4]), out=tmp_path, runner=fake_runner,
                      **TINY_BASELINES)
    report = third.report.read_text()
    assert "T70_J8.4" in report and "T40_J8.4" not in report
    assert {r["condition"] for r in _read(tmp_path / "baselines.csv")} == {"T70_J8.4"}
    assert str(tmp_path / "report.md") in format_sweep(third)
    assert third.removed == []

    # baselines on but no grid condition: an empty baselines.csv, not the earlier one
    rand = [c for c in expand_grid([70], [8.4], variations=1) if c.group == "random"]
    fourth = run_sweep(rand, out=tmp_path, runner=fake_runner, **TINY_BASELINES)
    assert _read(tmp_path / "baselines.csv") == []
    assert "T70_J8.4" not in fourth.report.read_text()


@pytest.fixture
def umask():
    """Set the process umask for one test, then put the old one back."""
    old = os.umask(0o022)
    os.umask(old)

    def set_umask(mask: int) -> None:
        os.umask(mask)

    yield set_umask
    os.umask(old)


@pytest.mark.parametrize("mask", [0o027, 0o002], ids=["umask027", "umask002"])
def test_result_files_follow_the_umask(tmp_path, umask, mask):
    """CSV, JSON, NPZ, Markdown and PNG alike: 0o666 less the umask (mkstemp gives 0600)."""
    umask(mask)
    run_sweep(expand_grid([40], [8.4]), out=tmp_path, runner=fake_runner,
              **{**TINY_BASELINES, "plots": True})
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    names = {p.name for p in files}
    assert {"sweep.csv", "sweep.json", "baselines.csv", "report.md", "robustness.png",
            "traces.npz", "summary.json", "baselines.json", "feedforward_tuned.json"} <= names
    modes = {p.relative_to(tmp_path).as_posix(): oct(stat.S_IMODE(p.stat().st_mode))
             for p in files}
    assert modes == dict.fromkeys(modes, oct(0o666 & ~mask))


def test_baselines_are_tuned_on_the_sweeps_bench_preset(tmp_path, monkeypatch):
    """With --bench-preset transmission the fixed feed-forward of baselines (a) and (b) is
    tuned on the transmission bench (it was tuned on the default one), the tuned file says
    on which, and a file tuned on another preset is not reused."""
    import json

    import experiments.baselines as bl
    from experiments.grid import TUNED_JSON, tuned_cache

    seen = []
    search = bl.yardstick

    def recording_yardstick(cfg, **kw):
        seen.append(cfg)
        return search(cfg, **kw)

    monkeypatch.setattr(bl, "yardstick", recording_yardstick)
    monkeypatch.setattr(bl, "_TUNED", {})
    run_sweep(expand_grid([40], [8.4], base="transmission"), out=tmp_path, runner=fake_runner,
              **TINY_BASELINES)
    tuning = [c for c in seen if c.temperature_c == 40.0 and c.inertia_kgm2 == 8.4]
    assert tuning and all(c.speed_sensor == "tooth_wheel" and c.hub_inertia_kgm2 > 0
                          for c in tuning)
    d = json.loads((tmp_path / TUNED_JSON).read_text())
    assert d["bench_preset"] == "transmission"
    assert tuned_cache(tmp_path, d["budget"], d["jerk_limit"], "transmission") is not None
    assert tuned_cache(tmp_path, d["budget"], d["jerk_limit"], "default") is None
    del d["bench_preset"]  # a file of an earlier version: tuned on the default bench
    (tmp_path / TUNED_JSON).write_text(json.dumps(d))
    assert tuned_cache(tmp_path, d["budget"], d["jerk_limit"], "default") is not None


def test_baselines_refuse_grid_conditions_of_two_presets(tmp_path):
    conds = expand_grid([40], [8.4]) + [
        c for c in expand_grid([70], [8.4], base="transmission")]
    with pytest.raises(ValueError, match="one bench preset"):
        run_sweep(conds, out=tmp_path, runner=fake_runner, **TINY_BASELINES)
