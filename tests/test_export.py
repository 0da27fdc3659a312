"""A campaign's models and configuration in open files (issue 15).

models.json, results.mat (loaded back with scipy.io.loadmat: a model simulated from it
reproduces the stored prediction), summary.json's provenance, config.toml (re-run: the same
iterations.csv), the out-of-sample columns, CSV floats and the terminal summary.
"""

from __future__ import annotations

import csv
import importlib.metadata
import json
import math
import platform
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from scipy import signal

from experiments.campaign import (
    COLUMNS,
    converged_iteration,
    format_summary,
    load_checkpoint,
    run_campaign,
    summary,
)
from experiments.cli import main
from experiments.config import campaign_table, load_config
from experiments.export import command_unit, inverse_gamma_unit
from experiments.results import save_csv
from experiments.validation import MODEL_NAMES
from identification import OutputErrorModel, nrmse_fit
from ilc import LearningController, presets
from ilc.config import to_dict
from plant import make_bench

WALL_CLOCK = {"solve_time_s", "estimation_time_s", "solve_fraction", "estimation_fraction",
              "plan_wall_s"}


def _rows(folder: Path) -> list[dict[str, str]]:
    with open(folder / "iterations.csv") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "c"
    assert main(["campaign", "--iterations", "3", "--seed", "1", "--temperature", "55",
                 "--inertia", "12", "--out", str(out), "--quiet"]) == 0
    return out


def _mat(folder: Path):
    return scipy.io.loadmat(folder / "results.mat", squeeze_me=True, struct_as_record=False)


def test_every_result_file_is_written(campaign):
    for name in ("iterations.csv", "summary.json", "traces.npz", "models.json", "results.mat",
                 "config.toml", "checkpoint.json", "validation.png", "learning.png",
                 "predictions.png", "engagements.png", "performance.png"):
        assert (campaign / name).stat().st_size > 0, name


def test_results_mat_model_reproduces_the_stored_prediction(campaign):
    mat = _mat(campaign)
    assert {"info", "it00", "it01", "it02", "it03"} <= set(mat)
    assert mat["info"].engagements == 4 and mat["info"].iterations == 3
    for i in range(1, 4):
        for name in MODEL_NAMES:
            m = getattr(mat[f"it{i - 1:02d}"].models, name)   # the models planned with
            v = getattr(mat[f"it{i:02d}"].validation, name)   # ... on engagement i
            x0 = np.atleast_1d(v.x0)
            # MATLAB: y = y_offset + filter(num, den, u - u_offset, x0)
            y, _ = signal.lfilter(m.num, m.den, v.u - m.u_offset, zi=x0)
            np.testing.assert_allclose(y + m.y_offset, v.y_pred, rtol=1e-12, atol=1e-12)
            # idpoly's B (delay as leading zeros) and F give the same model
            nk = int(m.nk)
            model = OutputErrorModel(np.atleast_1d(m.B)[nk:], np.atleast_1d(m.F)[1:], nk,
                                     sample_time_s=float(m.Ts), u_offset=float(m.u_offset),
                                     y_offset=float(m.y_offset))
            np.testing.assert_allclose(model.simulate(v.u, x0=x0), v.y_pred, rtol=1e-12,
                                       atol=1e-12)
            assert v.fit_pct == pytest.approx(float(nrmse_fit(v.y, v.y_pred)), rel=1e-12)
            assert v.stop - v.start == np.atleast_1d(v.u).size


def test_results_mat_holds_command_measurements_and_lp_predictions(campaign):
    mat = _mat(campaign)
    traces = np.load(campaign / "traces.npz")
    for i in range(4):
        s = mat[f"it{i:02d}"]
        np.testing.assert_array_equal(s.command, traces[f"it{i:02d}_command"])
        np.testing.assert_array_equal(s.measured.pressure_bar,
                                      traces[f"it{i:02d}_measured_pressure_bar"])
        np.testing.assert_array_equal(s.truth.slip, traces[f"it{i:02d}_true_slip"])
        assert s.engagement == ("feed-forward" if i == 0 else "optimised")
    for i in range(1, 4):
        np.testing.assert_array_equal(mat[f"it{i:02d}"].lp.predicted_slip,
                                      traces[f"it{i:02d}_predicted_slip"])
        assert mat[f"it{i:02d}"].lp_samples > 0


def test_models_json_matches_results_mat_and_the_checkpoint(campaign):
    doc = json.loads((campaign / "models.json").read_text())
    assert doc["kind"] == "clutch-ilc campaign models" and doc["format"] == 1
    assert doc["command_unit"] == "bar" and doc["inverse_gamma_unit"] == "bar"
    mat = _mat(campaign)
    state = load_checkpoint(campaign)
    assert [e["iteration"] for e in doc["iterations"]] == [0, 1, 2, 3]
    for e, rec, row in zip(doc["iterations"], state.models, state.rows, strict=True):
        assert e["gamma"] == row["gamma"] and e["p1_bar"] == row["p1_bar"]
        assert e["inverse_gamma"] == pytest.approx(1.0 / row["gamma"], rel=1e-15)
        for name in MODEL_NAMES:
            d = e["models"][name]
            assert d["model"] == rec["models"][name]
            m = OutputErrorModel.from_dict(d["model"])
            mm = getattr(mat[f"it{e['iteration']:02d}"].models, name)
            np.testing.assert_array_equal(np.atleast_1d(mm.num), m.to_matlab()["num"])
            assert d["fit_pct"] == pytest.approx(mm.fit_pct, rel=1e-12)
            if e["iteration"] < 3:  # the next engagement's fit is the validation fit
                v = getattr(mat[f"it{e['iteration'] + 1:02d}"].validation, name)
                assert d["validation_fit_pct"] == pytest.approx(v.fit_pct, rel=1e-12)
                assert d["validation_segment"] == [int(v.start), int(v.stop)]
            else:
                assert d["validation_fit_pct"] is None
    ra = doc["residual_analysis"]
    assert ra["engagement"] == 3 and ra["models_of_iteration"] == 2
    for name in MODEL_NAMES:
        assert {"white", "independent", "auto_bound", "cross_bound"} <= set(ra[name])


def test_out_of_sample_columns_are_the_previous_models_on_this_engagement(campaign):
    rows = _rows(campaign)
    assert list(rows[0])[: len(COLUMNS)] == COLUMNS
    assert math.isnan(float(rows[0]["pressure_validation_fit_pct"]))
    mat = _mat(campaign)
    for r in rows[1:]:
        v = mat[f"it{int(r['iteration']):02d}"].validation
        assert float(r["slip_validation_fit_pct"]) == pytest.approx(v.slip.fit_pct, rel=1e-12)
        y = np.concatenate([v.filling_pressure.y, v.slip_pressure.y])
        yp = np.concatenate([v.filling_pressure.y_pred, v.slip_pressure.y_pred])
        assert float(r["pressure_validation_fit_pct"]) == pytest.approx(
            float(nrmse_fit(y, yp)), rel=1e-12)
    # for the pressure models the estimator reports the same number as its "fit before"
    doc = json.loads((campaign / "models.json").read_text())
    for e in doc["iterations"][1:]:
        text = e["updates"].get("slip_pressure", "")
        if text.startswith("accepted: fit "):
            before = float(text.split()[2])
            v = mat[f"it{e['iteration']:02d}"].validation
            assert before == pytest.approx(v.slip_pressure.fit_pct, abs=0.051)


def test_summary_json_has_provenance_configuration_and_learned_models(campaign):
    s = json.loads((campaign / "summary.json").read_text())
    for key in ("iterations", "temperature_c", "inertia_kgm2", "jerk_limit",
                "final_engagement_time_s", "final_max_abs_jerk", "converged_iteration"):
        assert key in s
    assert s["clutch_ilc_version"] == importlib.metadata.version("clutch-ilc")
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, check=True).stdout.strip()
        changed = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                 capture_output=True, text=True, cwd=Path(__file__).parent,
                                 check=True).stdout.strip()
        head += "-dirty" if changed else ""
    except (OSError, subprocess.CalledProcessError):
        head = None
    assert s["git_commit"] == head
    rows = _rows(campaign)
    assert s["iterations"] == 3 and s["engagements"] == 4 and s["figures_from"] == "truth"
    assert s["feedforward_engagement_time_s"] == float(rows[0]["engagement_time_s"])
    assert s["first_optimised_engagement_time_s"] == float(rows[1]["engagement_time_s"])
    assert s["first_engagement_time_s"] == s["first_optimised_engagement_time_s"]
    assert s["final_engagement_time_s"] == float(rows[-1]["engagement_time_s"])
    state = load_checkpoint(campaign)
    assert s["configuration"]["controller"] == json.loads(json.dumps(to_dict(
        state.controller.config)))
    bench = s["configuration"]["bench"]
    assert bench["temperature_c"] == 55.0 and bench["inertia_kgm2"] == 12.0
    assert bench["shaft_stiffness_nm_per_rad"] == "inf"  # rigid: JSON has no infinity
    assert s["configuration"]["campaign"]["seed"] == 1
    learned = s["learned"]
    assert learned["gamma"] == state.controller.gamma and learned["after_iteration"] == 3
    assert learned["inverse_gamma_unit"] == "bar"
    assert learned["models"] == state.models[-1]["models"]
    assert s["final_inverse_gamma"] == pytest.approx(1.0 / s["final_gamma"], rel=1e-12)
    assert "convergence_rule" in s["definitions"]
    assert set(MODEL_NAMES) <= set(s["model_validation"])
    plat = s["platform"]
    assert plat["python"] == platform.python_version() and plat["machine"] == platform.machine()
    assert plat["packages"]["numpy"] == np.__version__
    assert plat["packages"]["highspy"] == importlib.metadata.version("highspy")
    assert isinstance(plat["cpu"], str) and isinstance(plat["simd"], list)


def test_config_toml_reruns_to_the_same_iterations_csv(campaign, tmp_path):
    cfg = campaign / "config.toml"
    assert campaign_table(cfg) == {"iterations": 3, "seed": 1, "inner_loop": "compound"}
    bench, ctl = load_config(cfg, "pressure")
    assert ctl == load_checkpoint(campaign).controller.config
    assert bench["temperature_c"] == 55.0 and bench["inertia_kgm2"] == 12.0
    again = tmp_path / "again"
    assert main(["campaign", "--config", str(cfg), "--out", str(again), "--quiet",
                 "--no-plots"]) == 0
    a, b = _rows(campaign), _rows(again)
    assert len(a) == len(b) == 4
    for ra, rb in zip(a, b, strict=True):
        for key in ra:
            if key not in WALL_CLOCK:
                assert ra[key] == rb[key], (ra["iteration"], key, ra[key], rb[key])
    # explicit options override the file
    fewer = tmp_path / "fewer"
    assert main(["campaign", "--config", str(cfg), "--iterations", "1", "--out", str(fewer),
                 "--quiet", "--no-plots"]) == 0
    assert [r["iteration"] for r in _rows(fewer)] == ["0", "1"]
    for key in a[1]:
        if key not in WALL_CLOCK:
            assert a[1][key] == _rows(fewer)[1][key], key


def test_the_bench_table_names_its_preset_and_reads_back_to_the_bit():
    """config.toml's [bench]: the nearest preset and the fields that differ from it. Read
    back it is the campaign's bench exactly (random plants of both kinds), and
    --bench-preset on the command line then applies over the file's preset with the file's
    differences (every field written out overrode the option's preset: it did nothing)."""
    import argparse
    import tomllib

    from experiments.campaign import CampaignState
    from experiments.config import bench_from_args
    from experiments.export import config_toml
    from plant import BenchConfig, bench_preset, random_config

    def table(cfg):
        state = CampaignState(controller=LearningController(presets.default()), iterations=1,
                              meta={"bench_config": cfg, "seed": 0, "inner_loop": "compound"})
        return tomllib.loads(config_toml(state))["bench"]

    def read(values, preset=None):
        args = argparse.Namespace(config=None, bench_preset=preset, temperature=None,
                                  inertia=None)
        return bench_from_args(args, values)

    for cfg in (BenchConfig(), bench_preset("transmission", inertia_kgm2=28.6),
                *(random_config(seed) for seed in range(6))):
        t = table(cfg)
        assert read(t) == cfg, t
    default = table(BenchConfig(temperature_c=70.0))
    assert default == {"preset": "default", "temperature_c": 70.0, "inertia_kgm2": 8.4}
    assert table(bench_preset("transmission"))["preset"] == "transmission"
    assert read(default, "transmission") == bench_preset("transmission", temperature_c=70.0)


def test_a_bad_campaign_table_is_refused_in_one_line(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[campaign]\niterations = 0\n")
    assert main(["campaign", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "[campaign] iterations" in err and err.count("\n") == 1
    cfg.write_text("[campaign]\nspeed = 3\n")
    assert main(["campaign", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "speed" in capsys.readouterr().err


def test_current_command_campaign_reruns_from_its_config(tmp_path):
    """The inner loop (and with it the command kind) comes along in [campaign]."""
    first = tmp_path / "a"
    assert main(["campaign", "--iterations", "1", "--inner-loop", "none", "--seed", "2",
                 "--out", str(first), "--quiet", "--no-plots"]) == 0
    doc = json.loads((first / "models.json").read_text())
    # the models' input is the plan in bar; the valve received its current through the map
    assert doc["command_unit"] == "bar" and doc["command_sent"] == "current"
    comp = doc["valve_compensator"]
    assert comp["name"] == "ff" and 0.0 < comp["characterisation"]["dead_zone_current_a"] < 0.5
    mat = _mat(first)
    assert mat["info"].command_unit == "bar" and mat["info"].command_sent_unit == "A"
    assert 0.0 < mat["it01"].command.max() <= 1.2           # the current sent, A
    again = tmp_path / "b"
    assert main(["campaign", "--config", str(first / "config.toml"), "--out", str(again),
                 "--quiet", "--no-plots"]) == 0
    for ra, rb in zip(_rows(first), _rows(again), strict=True):
        assert {k: v for k, v in ra.items() if k not in WALL_CLOCK} == \
            {k: v for k, v in rb.items() if k not in WALL_CLOCK}


def test_to_control_of_an_exported_model_simulates_like_the_model(campaign):
    control = pytest.importorskip("control")
    doc = json.loads((campaign / "models.json").read_text())
    m = OutputErrorModel.from_dict(doc["iterations"][-1]["models"]["slip_pressure"]["model"])
    u = np.linspace(0.0, 8.0, 60)
    _, dy = control.forced_response(m.to_control(), timepts=np.arange(u.size) *
                                    m.sample_time_s, inputs=u - m.u_offset)
    np.testing.assert_allclose(dy + m.y_offset, m.simulate(u), rtol=1e-9, atol=1e-9)


# ---- a bench without truth ----------------------------------------------------------------
class NoTruthBench:
    """The simulated bench behind the bare protocol, its engagements without truth."""

    def __init__(self) -> None:
        self._bench = make_bench(seed=5)
        self.sample_time = self._bench.sample_time

    def engage(self, command, command_sample_time, *, kind):
        return replace(self._bench.engage(command, command_sample_time, kind=kind), truth=None)


def test_a_bench_without_truth_gets_figures_and_summary_from_the_sensors(tmp_path):
    state = run_campaign(NoTruthBench(), LearningController(presets.default("current")),
                         iterations=2, out=tmp_path)
    for png in ("engagements.png", "learning.png", "predictions.png", "performance.png",
                "validation.png"):
        assert (tmp_path / png).stat().st_size > 10_000, png
    s = json.loads((tmp_path / "summary.json").read_text())
    last = state.rows[-1]
    assert s["figures_from"] == "sensors"
    assert s["final_engagement_time_s"] == pytest.approx(last["engagement_time_measured_s"])
    assert s["final_max_abs_jerk"] == pytest.approx(last["max_abs_jerk_measured"])
    assert s["converged_iteration"] == s["converged_iteration_measured"]
    by_sensors = [{**r, "engagement_time_s": r["engagement_time_measured_s"],
                   "max_abs_jerk": r["max_abs_jerk_measured"]}
                  for r in state.rows if r["iteration"] >= 1]
    assert s["converged_iteration"] == converged_iteration(by_sensors)
    assert math.isnan(last["engagement_time_s"])  # no truth: no true figures invented
    # the shipped controller's piston model is driven by the pressure: 1/gamma in bar
    assert state.controller.config.lp.piston_input == "pressure"
    assert s["inverse_gamma_unit"] == "bar" and s["configuration"]["bench"] is None
    assert (tmp_path / "models.json").exists() and (tmp_path / "results.mat").exists()
    text = format_summary(state, tmp_path)
    assert "this bench has no truth" in text and "nan" not in text.lower()


def test_inverse_gamma_unit_follows_the_piston_model_input():
    assert inverse_gamma_unit(presets.paper("current")) == "A"
    assert inverse_gamma_unit(presets.paper("pressure")) == "bar"
    assert inverse_gamma_unit(presets.default("current")) == "bar"  # pressure-driven piston
    assert command_unit(presets.default("current")) == "A"


# ---- files and the terminal ---------------------------------------------------------------
def test_csv_floats_have_no_binary_noise(tmp_path):
    values = [0.8240000000000001, 1.5499999999999998, 2.0, 1e-17, 123456.789, math.nan,
              math.inf, 1.0 / 3.0]
    save_csv(tmp_path / "t.csv", [{"x": v} for v in values], ["x"])
    text = [r["x"] for r in csv.DictReader(open(tmp_path / "t.csv"))]
    assert text[:5] == ["0.824", "1.55", "2", "1e-17", "123456.789"]
    assert text[5] == text[6] == "nan"
    assert float(text[7]) == pytest.approx(1.0 / 3.0, rel=1e-15)


def test_terminal_summary_has_units_a_legend_and_no_nan(campaign):
    state = load_checkpoint(campaign)
    text = format_summary(state, campaign)
    lines = text.splitlines()
    assert "iteration 0 is the feed-forward engagement" in lines[1]
    assert "4 engagements" in lines[1]
    assert "[s]" in lines[3] and "[samples]" in lines[3] and "[bar]" in lines[3]
    assert lines[4].lstrip().startswith("0 ff") and "nan" not in text.lower()
    assert "1/gamma" in text and "p_val" in text
    assert "out-of-sample" in text
    conv = summary(state)["converged_iteration"]
    assert ("not converged within 3 iterations" in text) == (conv is None)
    assert "iteration none" not in text


def test_version_option_prints_the_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == \
        f"clutch-ilc {importlib.metadata.version('clutch-ilc')}"


def test_the_model_records_survive_a_resume(tmp_path):
    """The checkpoint keeps the per-engagement model records: a resumed campaign's
    models.json equals an uninterrupted one's."""
    args = ["--inner-loop", "none", "--seed", "4", "--quiet", "--no-plots"]
    assert main(["campaign", "--iterations", "2", "--out", str(tmp_path / "full"), *args]) == 0
    part = tmp_path / "part"
    assert main(["campaign", "--iterations", "1", "--out", str(part), *args]) == 0
    state = load_checkpoint(part)
    assert [r["iteration"] for r in state.models] == [0, 1]
    state.iterations = 2
    from experiments.campaign import save_checkpoint

    save_checkpoint(state, part)
    assert main(["campaign", "--resume", str(part), "--quiet", "--no-plots"]) == 0
    full = json.loads((tmp_path / "full" / "models.json").read_text())
    resumed = json.loads((part / "models.json").read_text())
    # the LP's warm-start caches are rebuilt on a resume: its answers, and so the
    # estimates, agree to rounding (the estimator's pass counts in "updates" may differ)
    for a, b in zip(full["iterations"], resumed["iterations"], strict=True):
        _close({k: v for k, v in a.items() if k != "updates"},
               {k: v for k, v in b.items() if k != "updates"})
    _close(full["residual_analysis"], resumed["residual_analysis"])


def _close(a, b, path=""):
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and not isinstance(a, bool):
        assert a == pytest.approx(b, rel=1e-7, abs=1e-9), path
    else:
        assert a == b, path


def test_files_of_a_campaign_whose_checkpoint_has_no_model_records(tmp_path):
    """A schema-1 checkpoint written before the records existed still gives every file."""
    assert main(["campaign", "--iterations", "1", "--inner-loop", "none", "--out",
                 str(tmp_path), "--quiet", "--no-plots"]) == 0
    state = load_checkpoint(tmp_path)
    state.models = []
    from experiments.campaign import write_results

    write_results(state, tmp_path, plots=True)
    doc = json.loads((tmp_path / "models.json").read_text())
    assert doc["iterations"] == []
    assert all(math.isnan(float(r["slip_validation_fit_pct"])) for r in _rows(tmp_path))
    assert "it01" in _mat(tmp_path)
