"""Baselines: profiles, the yardstick search, fixed feed-forward, PID, classical ILC."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from experiments import baselines as bl
from experiments.metrics import TIME_BUDGET_COLUMNS, engagement_time_s, max_abs_jerk, time_budget
from plant import BenchConfig

NOMINAL = BenchConfig()
"""40 C, 8.4 kg m2: the defaults."""

POOR_START = bl.FillRampProfile(
    fill_level=1.2, fill_s=0.12, hold_level=0.3, hold_s=0.1, peak_level=0.9, ramp_s=0.6,
    release_level=0.9, release_s=0.0, clamp_level=1.2)
"""A plain fill + monotone ramp: far over the jerk limit at lock-up."""


def test_profile_command_segments():
    p = bl.FillRampProfile(fill_level=1.0, fill_s=0.1, hold_level=0.3, hold_s=0.05,
                           peak_level=0.7, ramp_s=0.2, release_level=0.4, release_s=0.1,
                           clamp_level=1.2, clamp_ramp_s=0.1, clamp_hold_s=0.2)
    u = p.command(0.01)
    assert u.size == 10 + 5 + 20 + 10 + 10 + 20
    assert np.all(u[:10] == 1.0) and np.all(u[10:15] == 0.3)
    assert u[15] == pytest.approx(0.3) and u[34] == pytest.approx(0.7)
    assert u[35] == pytest.approx(0.7) and u[44] == pytest.approx(0.4)
    assert np.all(u[-20:] == 1.2)
    assert p.window(0.01) == (10, 45)
    assert bl.FillRampProfile.from_dict(p.to_dict()) == p
    assert p.with_vector(p.vector()) == p


@pytest.mark.parametrize("change, match", [
    ({"fill_s": -0.1}, "fill_s"), ({"peak_level": math.nan}, "peak_level"),
    ({"kind": "torque"}, "kind"),
])
def test_profile_rejects_bad_values(change, match):
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(POOR_START, **change)
    with pytest.raises(ValueError, match="unknown"):
        bl.FillRampProfile.from_dict({**POOR_START.to_dict(), "extra": 1})


def test_objective_penalises_jerk_and_no_synchronisation():
    assert bl.objective(0.8, 500.0, 600.0) == 0.8
    assert bl.objective(0.8, 1200.0, 600.0) == pytest.approx(0.8 + 2.0)
    assert bl.objective(math.nan, 100.0, 600.0, final_slip=0.3) == pytest.approx(53.0)
    # never synchronising is worse than any synchronised engagement with a sane jerk
    assert bl.objective(math.nan, 0.0, 600.0, 0.0) > bl.objective(3.0, 6000.0, 600.0)


def test_jerk_limit_is_the_campaigns():
    assert bl.campaign_jerk_limit(NOMINAL, "none") == pytest.approx(600.0)
    assert bl.campaign_jerk_limit(NOMINAL.replace(input_speed_rad_s=25.0), "none") == \
        pytest.approx(300.0)


def test_yardstick_with_a_tiny_budget_improves_on_its_start():
    res = bl.yardstick(NOMINAL, budget=40, start=POOR_START, templates=False, starts=1)
    assert res["evaluations"] <= 40
    assert res["start_objective"] > 1.5  # jerk far over the limit
    assert res["objective"] < res["start_objective"]
    assert res["method"] == "yardstick" and res["jerk_limit"] == pytest.approx(600.0)
    # what it reports is what the profile does on the bench
    e = bl.engage(res["profile"].command(), NOMINAL)
    assert engagement_time_s(e) == res["engagement_time_s"]
    assert max_abs_jerk(e) == res["max_abs_jerk"]
    assert {k: res[k] for k in TIME_BUDGET_COLUMNS} == time_budget(e)
    # deterministic
    again = bl.yardstick(NOMINAL, budget=40, start=POOR_START, templates=False, starts=1)
    assert again["profile"] == res["profile"]


def test_time_budget_splits_the_engagement_time():
    """The five parts are the fill and the slip phase cut at 0.9, 0.5 and 0.1, in order."""
    e = bl.engage(bl.FillRampProfile.from_dict(
        {**POOR_START.to_dict(), "peak_level": 0.7, "release_level": 0.4}).command(), NOMINAL)
    tb = time_budget(e)
    assert list(tb) == list(TIME_BUDGET_COLUMNS)
    assert all(v > 0 for v in tb.values())
    assert sum(tb.values()) == pytest.approx(engagement_time_s(e), abs=1e-9)
    tr = e.truth
    assert tb["time_to_contact_s"] == pytest.approx(tr.contact_time_s)  # command starts at 0
    # each cut is the first true sample below its level
    t90 = tr.contact_time_s + tb["contact_to_s090_s"]
    k = int(np.argmin(np.abs(tr.t - t90)))
    assert tr.slip[k] < 0.9 <= tr.slip[k - 1]
    t10 = t90 + tb["s090_to_s050_s"] + tb["s050_to_s010_s"]
    k = int(np.argmin(np.abs(tr.t - t10)))
    assert tr.slip[k] < 0.1 <= tr.slip[k - 1]
    # a fill pulse alone reaches contact at most: the rest is NaN, never a made-up number
    pulse = np.concatenate([np.full(10, 1.2), np.full(150, 0.2)])
    tp = time_budget(bl.engage(pulse, NOMINAL))
    assert all(math.isnan(tp[k]) for k in TIME_BUDGET_COLUMNS[2:])


def test_yardstick_templates_find_a_feasible_profile():
    res = bl.yardstick(NOMINAL, budget=60)
    assert res["feasible"] and res["jerk_ok"]
    assert res["max_abs_jerk"] <= 600.0
    assert 0.5 < res["engagement_time_s"] < 1.5


def test_yardstick_rejects_bad_arguments():
    with pytest.raises(ValueError, match="budget"):
        bl.yardstick(NOMINAL, budget=0)
    with pytest.raises(ValueError, match="pressure"):
        bl.yardstick(NOMINAL, kind="pressure", start=POOR_START, budget=2)


def test_fixed_feedforward_is_unchanged_across_conditions():
    hot = NOMINAL.replace(temperature_c=70.0)
    a = bl.fixed_feedforward(NOMINAL, POOR_START)
    b = bl.fixed_feedforward(hot, POOR_START)
    again = bl.fixed_feedforward(NOMINAL, POOR_START)
    assert {**again, "wall_s": a["wall_s"]} == a  # deterministic
    assert a["profile"] is POOR_START and b["profile"] is POOR_START
    assert math.isfinite(a["engagement_time_s"]) and math.isfinite(b["engagement_time_s"])
    assert a["engagement_time_s"] != b["engagement_time_s"]  # the plant changed, not the command
    assert not a["jerk_ok"] and a["iterations_to_converge"] is None
    with pytest.raises(ValueError, match="current"):
        bl.fixed_feedforward(NOMINAL, bl.ILC_REFERENCE)


def test_feedforward_pid_tracks_a_pressure_profile():
    res = bl.feedforward_pid(NOMINAL, bl.ILC_REFERENCE)
    assert res["method"] == "ff_pid"
    assert 0.5 < res["engagement_time_s"] < 1.5 and math.isfinite(res["max_abs_jerk"])
    assert res == {**bl.feedforward_pid(NOMINAL, bl.ILC_REFERENCE), "wall_s": res["wall_s"]}


def test_classical_ilc_learns_to_track_the_reference():
    res = bl.classical_ilc(NOMINAL, iterations=2)
    rows = res["rows"]
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    assert rows[2]["rms_error_bar"] < 0.7 * rows[0]["rms_error_bar"]
    assert res["engagement_time_s"] == rows[-1]["engagement_time_s"]
    assert res["evaluations"] == 3


def test_ilc_convergence_criterion():
    def rows(ts, rms, jerks):
        return [{"iteration": i, "engagement_time_s": t, "rms_error_bar": e,
                 "max_abs_jerk": j, "jerk_limit": 600.0}
                for i, (t, e, j) in enumerate(zip(ts, rms, jerks, strict=True))]

    r = rows([1.0, 0.9, 0.85, 0.851, 0.85], [0.5, 0.2, 0.06, 0.061, 0.06], [500] * 5)
    assert bl.ilc_converged_iteration(r) == 2
    r = rows([1.0, 0.9, 0.85, 0.851, 0.85], [0.5, 0.2, 0.06, 0.061, 0.06],
             [500, 500, 500, 700, 500])
    assert bl.ilc_converged_iteration(r) == 4
    assert bl.ilc_converged_iteration(r, require_jerk=False) == 2
    assert bl.ilc_converged_iteration([]) is None


def test_a_failing_baseline_is_reported_and_the_others_run():
    rows = bl.run_baselines(NOMINAL, {"current": POOR_START}, methods=("ff_pid", "fixed_ff"))
    assert [r["method"] for r in rows] == ["ff_pid", "fixed_ff"]
    assert rows[0]["status"] == "failed" and "KeyError" in rows[0]["error"]
    assert rows[1]["status"] == "ok" and math.isfinite(rows[1]["engagement_time_s"])
    with pytest.raises(ValueError, match="unknown baseline"):
        bl.run_baselines(NOMINAL, {}, methods=("magic",))


def test_tuned_feedforward_is_cached():
    bl._TUNED.clear()
    a = bl.tune_feedforward("current", budget=6)
    assert bl.tune_feedforward("current", budget=6) is a
    assert a.kind == "current" and len(bl._TUNED) == 1
