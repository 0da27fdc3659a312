"""Learning campaigns: result files, reproducibility, resume, learning direction, bad input."""

import csv
import json
import math

import numpy as np
import pytest

from experiments.campaign import (
    COLUMNS,
    converged_iteration,
    load_checkpoint,
    new_campaign,
    resume,
    run_campaign,
)
from experiments.cli import main
from experiments.valve import make_pressure_loop
from ilc import LearningController, presets
from ilc.config import ContactShaping, LockupTail, ModelDeadBand, SettledBands
from plant import make_bench

SUMMARY_KEYS = ["iterations", "temperature_c", "inertia_kgm2", "jerk_limit",
                "final_engagement_time_s", "final_max_abs_jerk", "converged_iteration"]


def _rows(state):
    return [{k: r[k] for k in ("engagement_time_s", "max_abs_jerk", "gamma", "p1_bar", "k1",
                               "t_start_s", "s1")} for r in state.rows]


def _same(a, b):
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        for k in ra:
            va, vb = float(ra[k]), float(rb[k])
            assert (math.isnan(va) and math.isnan(vb)) or va == vb, (k, va, vb)


@pytest.fixture(scope="module")
def short_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign")
    assert main(["campaign", "--iterations", "3", "--seed", "4", "--out", str(out),
                 "--quiet"]) == 0
    return out


def test_result_files_follow_the_contract(short_campaign):
    with open(short_campaign / "iterations.csv") as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames[: len(COLUMNS)] == COLUMNS
        rows = list(reader)
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2, 3]
    for r in rows:
        assert float(r["solve_time_s"]) >= 0
        assert float(r["jerk_limit"]) == pytest.approx(600.0)
    summary = json.loads((short_campaign / "summary.json").read_text())
    assert all(k in summary for k in SUMMARY_KEYS)
    assert summary["iterations"] == 3
    traces = np.load(short_campaign / "traces.npz")
    for i in range(4):
        assert f"it{i:02d}_measured_pressure_bar" in traces.files
        assert f"it{i:02d}_true_slip" in traces.files
    assert "it03_predicted_slip" in traces.files
    for png in ("engagements.png", "learning.png", "predictions.png", "performance.png"):
        assert (short_campaign / png).stat().st_size > 10_000


def test_learning_moves_gamma_and_p1_the_right_way():
    """From the poor start (1/gamma and p1 too high at 8.4 kg m2) both must fall."""
    bench, state = new_campaign(iterations=4, temperature_c=40.0, inertia_kgm2=8.4, seed=2)
    run_campaign(bench, state=state, plots=False)
    first, last = state.rows[0], state.rows[-1]
    assert 1.0 / last["gamma"] < 1.0 / first["gamma"] - 0.5
    assert last["p1_bar"] < first["p1_bar"]
    # the piston is predicted to touch earlier and the slip at K1* moves towards 0.9
    assert state.rows[-1]["t_start_predicted_s"] < state.rows[1]["t_start_predicted_s"]
    assert abs(state.rows[-1]["s1"] - 0.9) < abs(state.rows[1]["s1"] - 0.9)


def test_same_seed_same_numbers_and_resume_equals_uninterrupted(tmp_path):
    def campaign(n):
        return new_campaign(iterations=n, temperature_c=40.0, inertia_kgm2=8.4, seed=11)

    bench, full = campaign(3)
    run_campaign(bench, state=full, plots=False)
    bench, again = campaign(3)
    run_campaign(bench, state=again, plots=False)
    _same(_rows(full), _rows(again))
    # a campaign killed after its first optimized engagement, resumed from its checkpoint
    bench, part = campaign(1)
    run_campaign(bench, state=part, out=tmp_path, plots=False)
    bench, resumed = resume(tmp_path)
    resumed.iterations = 3
    run_campaign(bench, state=resumed, out=tmp_path, plots=False)
    _same(_rows(full), _rows(resumed))



def test_resume_after_several_engagements_equals_uninterrupted_to_the_solvers_last_bits(
        tmp_path):
    """Killed after 3 of 6 optimised engagements: the resumed campaign starts its LPs cold
    where the uninterrupted one warm-starts them from its last answers, so the commands may
    differ in their last bits (about 1e-13 relative, measured) and never by more than 1e-9;
    the learning (gamma, p1, K1) and the measured figures follow them to the same 1e-9."""
    def campaign(n):
        return new_campaign(iterations=n, temperature_c=40.0, inertia_kgm2=8.4, seed=11)

    bench, full = campaign(6)
    run_campaign(bench, state=full, plots=False)
    bench, part = campaign(3)
    run_campaign(bench, state=part, out=tmp_path, plots=False)
    bench, resumed = resume(tmp_path)
    resumed.iterations = 6
    run_campaign(bench, state=resumed, out=tmp_path, plots=False)
    a, b = _rows(full), _rows(resumed)
    assert len(a) == len(b) == 7
    for ra, rb in zip(a, b, strict=True):
        for k in ra:
            va, vb = float(ra[k]), float(rb[k])
            assert (math.isnan(va) and math.isnan(vb)) or va == pytest.approx(vb, rel=1e-9), k
    for i in range(4, 7):
        key = f"it{i:02d}_command"
        np.testing.assert_allclose(resumed.traces[key], full.traces[key], rtol=0,
                                   atol=1e-9 * np.max(np.abs(full.traces[key])), err_msg=key)


def test_a_resumed_campaign_still_sees_a_frozen_record(tmp_path):
    """The controller's state holds no records: the checkpoint's last record is handed back
    at a resume, so a bench that repeats that record to the bit at the next engagement is
    refused as frozen, as it is in an uninterrupted campaign."""
    from dataclasses import fields

    from plant.interface import Measurement

    bench, state = new_campaign(iterations=2, temperature_c=40.0, inertia_kgm2=8.4, seed=3)
    run_campaign(bench, state=state, out=tmp_path, plots=False)
    _, resumed = resume(tmp_path)
    ctl = resumed.controller
    repeat = Measurement(**{f.name: resumed.traces[f"it02_measured_{f.name}"]
                            for f in fields(Measurement)})
    report = ctl.learn(ctl.plan(), repeat)
    assert report.measurement_refused
    assert "frozen" in report.model_updates["all"]
    fresh = LearningController.from_state_dict(ctl.state_dict())  # no record: not seen
    assert not fresh.learn(fresh.plan(), repeat).measurement_refused

def test_cli_resume_continues_a_campaign(tmp_path):
    assert main(["campaign", "--iterations", "1", "--seed", "3", "--out", str(tmp_path),
                 "--quiet", "--no-plots"]) == 0
    state = load_checkpoint(tmp_path)
    assert state.done == 1
    state.iterations = 2
    from experiments.campaign import save_checkpoint
    save_checkpoint(state, tmp_path)
    assert main(["campaign", "--resume", str(tmp_path), "--quiet", "--no-plots"]) == 0
    assert load_checkpoint(tmp_path).done == 2
    assert len(list(csv.DictReader(open(tmp_path / "iterations.csv")))) == 3


def test_converged_iteration_follows_design_definition():
    def row(i, t, g=0.2, p=4.0, j=500.0):
        return {"iteration": i, "engagement_time_s": t, "gamma": g, "p1_bar": p,
                "max_abs_jerk": j, "jerk_limit": 600.0}
    rows = [row(1, 0.8, 0.15, 6.0, 2000), row(2, 0.9, 0.18), row(3, 1.00), row(4, 1.01),
            row(5, 0.995), row(6, 1.00)]
    assert converged_iteration(rows) == 3
    rows[4]["max_abs_jerk"] = 700.0  # jerk above its limit at 5: only 6 counts
    assert converged_iteration(rows) == 6
    rows[-1]["engagement_time_s"] = math.nan
    assert converged_iteration(rows) is None
    assert converged_iteration([]) is None
    # the feed-forward repeated because the LP never answered: nothing learned, whatever
    # the figures (a 1 kg m2 load at 0 C stayed within the limit on it and was "converged
    # at iteration 1"); a fallback to the last feasible plan (K1* known) still counts
    ff = [dict(row(i, 0.9), fallback=1, k1=math.nan) for i in range(1, 6)]
    assert converged_iteration(ff) is None
    assert converged_iteration([*ff[:2], *(dict(r, fallback=0, k1=40) for r in ff[2:])]) == 3
    assert converged_iteration([dict(r, fallback=1, k1=40) for r in ff]) == 1


@pytest.mark.parametrize(
    ("args", "needle"),
    [(["--iterations", "0"], "--iterations"), (["--inertia", "-1"], "--inertia"),
     (["--temperature", "nan"], "--temperature"), (["--solver", "MOSEK"], "MOSEK"),
     (["--config", "/no/such.toml"], "/no/such.toml"), (["--inner-loop", "bang"], "bang")])
def test_campaign_bad_options_give_one_line_errors(args, needle, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        rc = main(["campaign", "--out", str(tmp_path / "x"), *args])
        raise SystemExit(rc)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


def test_resume_of_nothing_is_a_clear_error(tmp_path, capsys):
    assert main(["campaign", "--resume", str(tmp_path)]) == 2
    assert "no campaign to resume" in capsys.readouterr().err


def test_config_file_is_read_and_validated(tmp_path, capsys):
    good = tmp_path / "c.toml"
    good.write_text("[bench]\noil_viscosity_40c_mm2_s = 40.0\n[controller.laws]\nrho = -0.5\n")
    from experiments.config import load_config
    bench, ctl = load_config(good, "pressure")
    assert bench["oil_viscosity_40c_mm2_s"] == 40.0 and ctl.laws.rho == -0.5
    assert ctl.model_dead_band == ModelDeadBand()  # the preset's value where not given
    off = tmp_path / "off.toml"  # TOML has no null: "none" switches an extension off
    off.write_text('[controller]\nsettled = "none"\nmodel_dead_band = "None"\n'
                   '[controller.contact]\nbelow_p1_bar = "none"\n')
    _, ctl = load_config(off, "pressure")
    assert ctl.model_dead_band is None and ctl.settled is None
    assert ctl.contact == ContactShaping(kiss_margin_bar=1.0, below_p1_bar=None)
    paper = tmp_path / "paper.toml"  # a preset by name, with an extension switched on
    paper.write_text('[controller]\npreset = "paper"\n[controller.lp.landing]\n'
                     'rate_per_s = 12.0\n')
    _, ctl = load_config(paper, "pressure")
    assert ctl.lp.landing.rate_per_s == 12.0 and ctl.model_dead_band is None
    bad_kind = tmp_path / "bad_kind.toml"
    bad_kind.write_text('[controller]\ncommand_kind = "none"\n')
    with pytest.raises(ValueError, match="command_kind"):
        load_config(bad_kind)
    moved = tmp_path / "moved.toml"  # a key of the old format says where it went
    moved.write_text("[controller]\nmodel_dead_band_s = 0.03\n")
    with pytest.raises(ValueError, match=r"model_dead_band\] band_s"):
        load_config(moved, "pressure")
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\nno_such_gain = 1\n")
    assert main(["campaign", "--out", str(tmp_path / "o"), "--config", str(bad)]) == 2
    assert "no_such_gain" in capsys.readouterr().err


def test_nan_measurement_leaves_models_and_laws_unchanged():
    ctl = LearningController(presets.default())
    plan = ctl.feedforward_plan()
    bench = make_bench(pressure_loop=make_pressure_loop("compound"))
    e = bench.engage(plan.command, 0.01, kind="pressure")
    ctl.initialise(plan, e.measurement)
    before = [m.f.copy() for m in ctl.models]
    plan = ctl.plan()
    e = bench.engage(plan.command, 0.01, kind="pressure")
    m = e.measurement
    bad = type(m)(t=m.t, current_a=m.current_a, pressure_bar=np.where(m.t > 0.5, np.nan,
                                                                      m.pressure_bar),
                  speed_in_rad_s=m.speed_in_rad_s, speed_out_rad_s=m.speed_out_rad_s,
                  temperature_c=m.temperature_c)
    g, p1 = ctl.gamma, ctl.p1_bar
    report = ctl.learn(plan, bad)
    assert "refused" in report.model_updates["all"]
    assert (ctl.gamma, ctl.p1_bar) == (g, p1)
    for f0, mdl in zip(before, ctl.models, strict=True):
        np.testing.assert_array_equal(f0, mdl.f)


def test_commands_stay_inside_the_actuator_range():
    ctl = LearningController(presets.default())
    bench = make_bench(pressure_loop=make_pressure_loop("compound"))
    plan = ctl.feedforward_plan()
    ctl.initialise(plan, bench.engage(plan.command, 0.01, kind="pressure").measurement)
    for _ in range(2):
        plan = ctl.plan()
        ll = ctl.config.lp
        assert plan.command.min() >= ll.u_lb and plan.command.max() <= ll.u_ub
        e = bench.engage(plan.command, 0.01, kind="pressure")
        assert e.measurement.current_a.max() <= 1.2 + 5e-3  # sensor noise on top of 1.2 A
        ctl.learn(plan, e.measurement)


def test_clamping_tail_goes_to_its_level_and_never_drops_a_slipping_clutch():
    cfg = presets.default()
    ctl = LearningController(cfg)
    ts = ctl.sample_time_s
    low = ctl.with_tail(np.full(50, 4.0))
    assert low[-1] == cfg.tail.level == 12.0 and low.max() == 12.0
    n_dwell = int(round(cfg.tail.dwell_s / ts))
    np.testing.assert_array_equal(low[50:50 + n_dwell], 4.0)
    ramp = np.diff(low[50 + n_dwell - 1:])
    assert ramp.max() <= cfg.tail.rate_per_s * ts + 1e-12  # rate-limited clamp
    high = ctl.with_tail(np.full(50, 14.0))  # still at 14 bar when the plan ends
    assert high.min() == 14.0 and high.max() <= cfg.lp.u_ub
    with pytest.raises(ValueError, match="LockupTail.level"):
        cfg.replace(tail=LockupTail(level=20.0))
    # without the tail (the paper) the command is the LP's, as planned
    paper = LearningController(presets.paper("pressure"))
    np.testing.assert_array_equal(paper.with_tail(np.full(50, 4.0), 10), np.full(50, 4.0))


def test_contact_pressure_bound_from_the_kiss_point():
    cfg = presets.default().replace(contact=ContactShaping(0.8, None))
    ctl = LearningController(cfg)
    assert ctl.contact_pressure_bar() is None  # no slip model yet
    assert LearningController(presets.default()).contact_pressure_bar() is None
    bench = make_bench(pressure_loop=make_pressure_loop("compound"))
    plan = ctl.feedforward_plan()
    ctl.initialise(plan, bench.engage(plan.command, 0.01, kind="pressure").measurement)
    cap = ctl.contact_pressure_bar()
    assert cap == pytest.approx(ctl.kiss_point_bar() + 0.8)
    res = ctl.plan().result
    assert res.ok, res.message
    assert res.pressure_bar[res.k1 - cfg.lp.n_contact] <= cap + 1e-6
    # a bound the pressure models cannot reach from 1/gamma in one sample: the plan is
    # made without it rather than not at all
    ctl.config = ctl.config.replace(contact=ContactShaping(-2.5, None))
    res = ctl.plan().result
    assert res.ok, res.message
    assert res.pressure_bar[res.k1 - cfg.lp.n_contact] > ctl.contact_pressure_bar()
    with pytest.raises(ValueError, match="kiss_margin_bar"):
        ContactShaping(kiss_margin_bar=math.nan)
    # and at most p1 less below_p1_bar: the ramp to p1 then rises by that much
    ctl.config = ctl.config.replace(contact=ContactShaping(5.0, 0.5))
    assert ctl.contact_pressure_bar() == pytest.approx(ctl.p1_bar - 0.5)
    res = ctl.plan().result
    assert res.ok, res.message
    m_c = res.k1 - cfg.lp.n_contact
    assert res.pressure_bar[m_c] <= ctl.p1_bar - 0.5 + 1e-6
    assert res.pressure_bar[res.k1] - res.pressure_bar[m_c] >= 0.5 - 1e-6
    with pytest.raises(ValueError, match="below_p1_bar"):
        ContactShaping(below_p1_bar=-0.1)


def _initialised(cfg):
    bench = make_bench(pressure_loop=make_pressure_loop("compound"))
    ctl = LearningController(cfg)
    plan = ctl.feedforward_plan()
    ctl.initialise(plan, bench.engage(plan.command, 0.01, kind="pressure").measurement)
    return ctl, bench


def test_model_dead_band_keeps_models_and_repeats_the_plan():
    """An engagement whose slip crossed the dead band's slip level within its band of the
    prediction leaves the three models and the LP's start slip as they were: re-planned
    with the same gamma and p1, the command is the same."""
    for bad in (-0.01, math.nan, 0.0):
        with pytest.raises(ValueError, match="band_s"):
            ModelDeadBand(band_s=bad)
    ctl, bench = _initialised(presets.default().replace(model_dead_band=ModelDeadBand(10.0)))
    plan = ctl.plan()
    models = [m.f.copy() for m in ctl.models] + [m.b.copy() for m in ctl.models]
    gamma, p1 = ctl.gamma, ctl.p1_bar
    report = ctl.learn(plan, bench.engage(plan.command, 0.01, kind="pressure").measurement)
    assert report.model_updates["all"].startswith("kept: slip 0.03 crossed")
    for before, now in zip(models, [m.f for m in ctl.models] + [m.b for m in ctl.models],
                           strict=True):
        np.testing.assert_array_equal(before, now)
    ctl.gamma, ctl.p1_bar = gamma, p1
    np.testing.assert_allclose(ctl.plan().command, plan.command, atol=1e-6)
    # with no dead band the same engagement moves the models
    ctl, bench = _initialised(presets.default().replace(model_dead_band=None, settled=None))
    plan = ctl.plan()
    f0 = [m.f.copy() for m in ctl.models]
    report = ctl.learn(plan, bench.engage(plan.command, 0.01, kind="pressure").measurement)
    assert "kept" not in report.model_updates.get("all", "")
    assert any(not np.array_equal(a, m.f) for a, m in zip(f0, ctl.models, strict=True))


def test_settled_bands_stop_the_creep_and_let_go_on_a_changed_plant():
    """Once settled (the models kept, gamma and p1 within 0.5 %), a contact 10 ms early, just
    outside the gamma law's 9 ms dead band, moves 1/gamma no more (the band is doubled);
    without the settled bands it moves it; a large error (58 ms early: the oil got hot)
    gets through the doubled band at once."""
    for bad in (0.5, math.nan, "2"):
        with pytest.raises(ValueError, match="factor"):
            SettledBands(factor=bad)

    class Used:  # what _apply_laws reads of a plan
        t_start_pred_s = 0.200
        k1 = 40

    def step(widen, t_start):
        ctl = LearningController(presets.default().replace(kiss_floor=None))
        inv = 1.0 / ctl.gamma
        ctl._apply_laws(Used(), t_start, 0.9, widen)
        return 1.0 / ctl.gamma - inv

    assert step(1.0, 0.190) < -1e-3  # normal bands: the creep
    assert step(2.0, 0.190) == 0.0  # settled: no step
    assert step(2.0, 0.142) < -0.1  # a real change: eq. (2) acts at once
    ctl = LearningController(presets.default())
    assert ctl.band_factor() == 1.0
    ctl._settled = True
    assert ctl.band_factor() == 2.0
    ctl._update_settled(kept=False, before=(ctl.gamma, ctl.p1_bar))
    assert ctl.band_factor() == 1.0  # an update ends the settled state
    ctl._update_settled(kept=True, before=(ctl.gamma * 1.001, ctl.p1_bar))
    assert ctl.band_factor() == 2.0  # kept models, gamma within 0.5 %: settled


class _RealBench:
    """A bench that returns no ground truth and has no noise state (as a real one)."""

    def __init__(self, sim):
        self.sample_time = sim.sample_time
        self._sim = sim

    def engage(self, command, command_sample_time, *, kind):
        import dataclasses

        return dataclasses.replace(self._sim.engage(command, command_sample_time, kind=kind),
                                   truth=None)


def test_campaign_runs_on_any_bench_without_truth(tmp_path):
    """run_campaign takes any Bench: without truth the truth-based columns are NaN, the
    controller learns the same as with it (it never reads truth), the files are written."""
    sim, state = new_campaign(iterations=2, temperature_c=40.0, inertia_kgm2=8.4, seed=5)
    run_campaign(sim, state=state, plots=False)
    bench = _RealBench(new_campaign(iterations=2, temperature_c=40.0, inertia_kgm2=8.4,
                                    seed=5)[0])
    ctl = LearningController(presets.default())
    real = run_campaign(bench, ctl, iterations=2, out=tmp_path, plots=False)
    for a, b in zip(state.rows, real.rows, strict=True):
        assert math.isnan(b["engagement_time_s"]) and math.isnan(b["max_abs_jerk"])
        assert math.isnan(b["t_contact_true_s"])
        assert (a["gamma"], a["p1_bar"]) == (b["gamma"], b["p1_bar"])
        assert a["k1"] == b["k1"] or (math.isnan(a["k1"]) and math.isnan(b["k1"]))
    assert real.jerk_limit == pytest.approx(600.0, rel=0.01)  # from the measured input speed
    assert (tmp_path / "iterations.csv").exists() and (tmp_path / "summary.json").exists()
    assert real.bench_state is None  # nothing to save: such a bench resumes approximately


def test_the_bench_preset_is_chosen_by_option_or_file(tmp_path):
    """--bench-preset > the file's [bench] preset > default; the file's fields change it."""
    import argparse

    from experiments.config import bench_from_args
    from experiments.grid import expand_grid

    f = tmp_path / "c.toml"
    f.write_text('[bench]\npreset = "transmission"\ntooth_wheel_teeth = 90\n')
    ns = argparse.Namespace(config=f, temperature=None, inertia=12.0, bench_preset=None)
    cfg = bench_from_args(ns)
    assert (cfg.speed_sensor, cfg.tooth_wheel_teeth, cfg.inertia_kgm2) == ("tooth_wheel", 90,
                                                                          12.0)
    assert cfg.shaft_stiffness_nm_per_rad < math.inf  # the transmission's compliant shaft
    ns.bench_preset = "default"
    assert bench_from_args(ns).shaft_stiffness_nm_per_rad == math.inf
    with pytest.raises(ValueError, match="bench preset 'gearbox' unknown"):
        bench_from_args(argparse.Namespace(config=None, temperature=None, inertia=None,
                                           bench_preset="gearbox"))
    grid = expand_grid([40.0], [8.4, 28.6], 2, 0, base="transmission")
    assert all(c.bench_config().speed_sensor == "tooth_wheel" for c in grid[:2])
    assert {c.base for c in grid} == {"transmission"}


@pytest.mark.parametrize("preset, period_timed", [("transmission", True), ("default", False)])
def test_summary_names_tooth_wheels_where_the_campaign_did_not_converge(preset, period_timed,
                                                                        tmp_path):
    """Tooth wheels are detected from the readings (held, edge-updated); a campaign that did
    not converge on them says so and points to the README; the flag survives a checkpoint."""
    from experiments.campaign import format_summary
    from plant import bench_preset

    bench, st = new_campaign(iterations=2, temperature_c=40.0, inertia_kgm2=8.4, seed=0,
                             bench_config=bench_preset(preset))
    run_campaign(bench, state=st, plots=False)
    assert st.controller.period_timed_speeds is period_timed
    text = format_summary(st, tmp_path)
    assert ("period-timed" in text) is period_timed  # 2 iterations: neither converges
    twin = LearningController.from_state_dict(
        json.loads(json.dumps(st.controller.state_dict())))
    assert twin.period_timed_speeds is period_timed


def test_a_feed_forward_that_cannot_identify_the_slip_says_why(caplog):
    # a 2 kg m2 load locks within the default profile's first hold: the slip phase sees a
    # constant pressure, no slip model can be fitted, and the feed-forward repeats forever;
    # the warning says why and what to change (a gentler profile gives models there)
    import logging

    from experiments.campaign import new_campaign, run_campaign

    bench, state = new_campaign(iterations=2, temperature_c=40.0, inertia_kgm2=2.0, seed=0)
    with caplog.at_level(logging.WARNING, logger="ilc"):
        state = run_campaign(bench, state=state, plots=False)
    assert state.controller.models is None
    said = [r.getMessage() for r in caplog.records if "no models yet" in r.getMessage()]
    assert said and all("did not change while the clutch slipped" in m for m in said)
    assert "[controller.feedforward]" in said[0]


def test_a_new_campaign_does_not_overwrite_another_in_its_folder(tmp_path):
    """Through the API a new campaign into a folder holding one replaced its checkpoint (an
    unfinished one could no longer be resumed) and left its summary beside the new
    checkpoint; the command line refused it already (--force)."""
    bench, state = new_campaign(iterations=1, temperature_c=40.0, inertia_kgm2=8.4, seed=0)
    run_campaign(bench, state=state, out=tmp_path, plots=False)
    before = (tmp_path / "checkpoint.json").read_text()
    with pytest.raises(ValueError, match="holds a campaign: continue it"):
        run_campaign(make_bench(temperature_c=70.0), iterations=1, out=str(tmp_path),
                     plots=False)
    assert (tmp_path / "checkpoint.json").read_text() == before
    again = run_campaign(bench, state=load_checkpoint(tmp_path), out=tmp_path, plots=False)
    assert again.done == 1
