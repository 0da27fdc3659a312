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


# --- what a sweep must not lose ---------------------------------------------------------------
def _sweep(out: Path, capsys, *extra: str) -> tuple[int, str]:
    from experiments.cli import main

    code = main(["sweep", "--temperatures", "40", "--inertias", "8.4", "--iterations", "1",
                 "--inner-loop", "none", "--workers", "0", "--no-baselines", "--no-plots",
                 "--quiet", "--out", str(out), *extra])
    return code, capsys.readouterr().err


def test_a_sweep_refuses_a_folder_that_is_not_a_sweep(tmp_path, capsys):
    (tmp_path / "report.md").write_text("my notes\n")
    (tmp_path / "sweep.csv").write_text("mine\n")
    code, err = _sweep(tmp_path, capsys)
    assert code == 2 and "holds no sweep (sweep.json)" in err, err
    assert (tmp_path / "report.md").read_text() == "my notes\n"
    assert (tmp_path / "sweep.csv").read_text() == "mine\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.md", "sweep.csv"]


def test_a_sweep_does_not_replace_campaigns_run_with_other_settings(tmp_path, capsys):
    """Another seed (other random plants) or fewer iterations would start finished
    campaigns afresh over the top: refused, one line naming the first; more iterations,
    or the same sweep again, continue; an edited cached summary is written again."""
    out = tmp_path / "sw"
    assert _sweep(out, capsys, "--variations", "1")[0] == 0
    before = (out / "plant_000" / "summary.json").read_text()
    code, err = _sweep(out, capsys, "--variations", "1", "--seed", "5")
    assert code == 2 and "T40_J8.4: another seed (0, this sweep 5)" in err, err
    assert "plant_000: another seed" in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert (out / "plant_000" / "summary.json").read_text() == before
    code, err = _sweep(out, capsys, "--iterations", "1")  # argparse keeps the last one
    assert code == 0, err
    from experiments.cli import main

    code = main(["sweep", "--temperatures", "40", "--inertias", "8.4", "--iterations", "2",
                 "--inner-loop", "none", "--workers", "0", "--no-baselines", "--no-plots",
                 "--quiet", "--out", str(out)])
    assert code == 0  # more iterations: the campaign continues
    rows = {r["name"]: r for r in _read(out / "sweep.csv")}
    assert rows["T40_J8.4"]["iterations"] == "2"
    code, err = _sweep(out, capsys)  # back to 1: the 2-iteration campaign would be lost
    assert code == 2 and "T40_J8.4: 2 iterations run, this sweep asks for 1" in err, err
    # a cached summary.json someone edited is not believed
    import json

    s = json.loads((out / "T40_J8.4" / "summary.json").read_text())
    true_time = s["final_engagement_time_s"]
    s.update(temperature_c=999.0, final_engagement_time_s="fast")
    (out / "T40_J8.4" / "summary.json").write_text(json.dumps(s))
    code = main(["sweep", "--temperatures", "40", "--inertias", "8.4", "--iterations", "2",
                 "--inner-loop", "none", "--workers", "0", "--no-baselines", "--no-plots",
                 "--quiet", "--out", str(out)])
    assert code == 0
    row = {r["name"]: r for r in _read(out / "sweep.csv")}["T40_J8.4"]
    assert row["status"] == "ok" and float(row["temperature_c"]) == 40.0
    assert float(row["final_engagement_time_s"]) == true_time


def test_edited_tuned_profiles_are_tuned_again(tmp_path, caplog):
    import json
    import logging

    run_sweep(expand_grid([40], [8.4]), out=tmp_path, runner=fake_runner, **TINY_BASELINES)
    path = tmp_path / "feedforward_tuned.json"
    good = json.loads(path.read_text())
    for edit in ({"current": {**good["current"], "fill_s": 1e12}},
                 {"current": good["pressure"], "pressure": good["current"]}):
        path.write_text(json.dumps({**good, **edit}))
        with caplog.at_level(logging.WARNING, logger="clutch_ilc"):
            caplog.clear()
            run_sweep(expand_grid([40], [8.4]), out=tmp_path, runner=fake_runner,
                      **TINY_BASELINES)
        assert "ignoring the tuned feed-forward profiles" in caplog.text
        assert json.loads(path.read_text()) == good  # tuned again, the same profiles
        assert all(r["status"] == "ok" for r in _read(tmp_path / "baselines.csv"))


def test_a_sweep_grown_past_a_power_of_ten_plants_is_refused(tmp_path):
    """1000 random plants are plant_000 .. plant_999, 1001 are plant_0000 .. plant_1000:
    grown in its folder, the sweep ran every plant again under the new names."""
    from experiments.grid import expand_grid
    from experiments.sweep import check_sweep_folder

    (tmp_path / "sweep.json").write_text("{}")
    (tmp_path / "plant_000").mkdir()
    check_sweep_folder(tmp_path, expand_grid([40], [8.4], 1000), 1, "compound")  # continues
    with pytest.raises(ValueError, match="with 3 digits .*with 4 and run every plant again"):
        check_sweep_folder(tmp_path, expand_grid([40], [8.4], 1001), 1, "compound")
