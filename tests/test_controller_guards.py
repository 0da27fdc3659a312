"""The controller's last guards: command range, planning budget, an LP that cannot synchronise,
no models, and the plausibility of a detected contact."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from experiments.valve import make_pressure_loop
from ilc import LearningController, presets
from ilc.config import LockupTail
from ilc.lowlevel import LowLevelOptimizer, SolverOptions
from ilc.lowlevel.reference import REFERENCE_GAMMA, REFERENCE_P1_BAR, reference_models
from ilc.lowlevel.reference import reference_spec as spec
from plant import make_bench


@pytest.fixture(scope="module")
def initialised():
    """A default pressure-command controller after its feed-forward engagement, and its bench."""
    bench = make_bench(pressure_loop=make_pressure_loop("compound"), seed=3)
    ctl = LearningController(presets.default())
    plan = ctl.feedforward_plan()
    ctl.initialise(plan, bench.engage(plan.command, 0.01, kind="pressure").measurement)
    return ctl, bench


def test_an_lp_that_cannot_synchronise_is_infeasible():
    """With a slip acceleration of 1e-9 /s^2 the slip cannot fall: the horizon cannot end
    synchronised, so no K1 is feasible (before, a 1.5 s 'optimal' plan that never locked)."""
    res = LowLevelOptimizer(spec(sddot_max_per_s2=1e-9)).solve(
        reference_models(), REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.status == "infeasible_bracket" and res.command is None
    ok = LowLevelOptimizer(spec()).solve(reference_models(), REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert ok.ok and ok.slip[-1] <= spec().s_end_max + 1e-9


def test_a_spent_planning_budget_keeps_the_last_feasible_plan(initialised, caplog):
    ctl, _ = initialised
    first = ctl.plan()
    assert first.result.ok and not first.fallback
    cfg = ctl.config
    ctl.config = cfg.replace(solver=cfg.solver.replace(plan_budget_s=1e-9))
    ctl.optimizer.options = ctl.config.solver
    try:
        with caplog.at_level(logging.WARNING, logger="ilc"):
            again = ctl.plan()
    finally:
        ctl.config = cfg
        ctl.optimizer.options = cfg.solver
    assert again.fallback and again.used is first.used
    assert again.result.status == "time_limit" and "budget" in again.result.message
    assert any("planning budget" in r.getMessage() for r in caplog.records)
    np.testing.assert_array_equal(again.command, first.command)


def test_the_command_never_leaves_the_benchs_range(initialised, caplog):
    ctl, _ = initialised
    with pytest.raises(ValueError, match="lp.u_ub = 16 is outside the bench's command range"):
        ctl.set_command_range(0.0, 10.0)
    with pytest.raises(ValueError, match="low < high"):
        ctl.set_command_range(5.0, 5.0)
    ctl.set_command_range(0.0, 20.0)
    plan = ctl.plan()
    assert plan.command.min() >= 0.0 and plan.command.max() <= 16.0
    # a command that would leave the range (here: NaN and 30 bar) is clipped, and logged
    bad = type(plan)(result=plan.result, used=plan.used,
                     command=np.array([1.0, math.nan, 30.0, 4.0]))
    with caplog.at_level(logging.WARNING, logger="ilc"):
        safe = ctl._guard(bad).command
    np.testing.assert_array_equal(safe, [1.0, 0.0, 16.0, 4.0])
    assert any("clipped" in r.getMessage() for r in caplog.records)
    ctl.command_range = None
    cfg = presets.default()  # its feed-forward reaches 12 bar
    narrow = cfg.replace(lp=cfg.lp.replace(u_ub=11.0), tail=LockupTail(rate_per_s=25.0))
    with pytest.raises(ValueError, match="feed-forward profile's highest level = 12"):
        LearningController(narrow).set_command_range(0.0, 11.0)


def test_without_models_the_feed_forward_is_repeated(caplog):
    ctl = LearningController(presets.default())
    with caplog.at_level(logging.WARNING, logger="ilc"):
        plan = ctl.plan()  # no feed-forward engagement yet: no models
    assert plan.fallback and plan.used is None
    np.testing.assert_array_equal(plan.command, ctl.feedforward_plan().command)
    assert any("repeating the feed-forward" in r.getMessage() for r in caplog.records)


def test_a_contact_before_the_fill_can_have_happened_is_not_used(caplog):
    ctl = LearningController(presets.default())
    ff = ctl.feedforward_plan()
    assert math.isnan(ctl._plausible_contact(0.005, ff))  # within 20 ms of the command
    assert ctl._plausible_contact(0.11, ff) == 0.11  # the feed-forward's: sets the window
    plan = type(ff)(result=None, used=object(), command=ff.command)
    with caplog.at_level(logging.WARNING, logger="ilc"):
        assert math.isnan(ctl._plausible_contact(0.05, plan))  # before half of 0.11 s
    assert ctl._plausible_contact(0.06, plan) == 0.06
    assert any("earliest plausible" in r.getMessage() for r in caplog.records)


def test_solver_options_refuse_a_bad_budget():
    with pytest.raises(ValueError, match="plan_budget_s"):
        SolverOptions(plan_budget_s=0.0)
    assert SolverOptions(plan_budget_s=None).plan_budget_s is None


def test_the_update_gate_refuses_a_model_that_explains_nothing(initialised, caplog):
    """A batch whose slip is noise: fitted to it, the slip model explains it worse than its
    mean; the gate keeps the previous model and counts the refusal."""
    from ilc.controller import model_data

    ctl, bench = initialised
    bank = ctl.bank
    plan = ctl.plan()
    e = bench.engage(plan.command, 0.01, kind="pressure")
    u, p, s = model_data(e.measurement, plan.command, ctl.sample_time_s)
    noise = np.clip(0.5 + 0.3 * np.random.default_rng(1).standard_normal(s.size), 0, 1)
    before = bank.slip.model
    n0 = bank.refused["slip"]
    with caplog.at_level(logging.WARNING, logger="ilc"):
        out = bank.update(u, p, noise, plan.used.k1)
    assert out["slip"].startswith("refused: fit") and bank.slip.model == before
    assert bank.refused["slip"] == n0 + 1
    assert any("below the gate" in r.getMessage() for r in caplog.records)
    # a clean batch passes the gate
    out = bank.update(u, p, s, plan.used.k1)
    assert out["slip"].startswith(("accepted", "kept"))


def test_a_slip_locked_at_the_switch_is_refused_not_raised(initialised):
    """A slip that is at lock-up within two samples of the switch leaves no slip phase to fit
    (found on a random plant with a short ramp): the bank refuses the batch and keeps its
    models instead of raising from the segmenter."""
    from ilc.controller import model_data

    ctl, bench = initialised
    plan = ctl.plan()
    e = bench.engage(plan.command, 0.01, kind="pressure")
    u, p, s = model_data(e.measurement, plan.command, ctl.sample_time_s)
    k1 = plan.used.k1
    locked = s.copy()
    locked[k1 + 1:] = 0.0  # synchronised one sample after the switch
    bank = ctl.bank
    before = (bank.filling_pressure.model, bank.slip_pressure.model, bank.slip.model)
    out = bank.update(u, p, locked, k1)
    assert out["all"].startswith("refused: no slip phase")
    assert (bank.filling_pressure.model, bank.slip_pressure.model, bank.slip.model) == before


def test_an_lp_infeasible_for_an_impossible_kiss_point_says_so(caplog):
    """Tuning plant 1029 (compliant, tooth wheels): the slip model fitted to the feed-forward
    engagement explains the ringing hub's slip by a tiny gain times an offset of about -88
    bar, so no K1 is feasible; the warning names that kiss point instead of only repeating
    the feed-forward engagement."""
    from experiments.campaign import new_campaign
    from plant import random_config

    cfg = random_config(1029)
    bench, state = new_campaign(iterations=1, temperature_c=40.0, inertia_kgm2=8.4, seed=1029,
                                bench_config=cfg)
    ctl = state.controller
    ff = ctl.feedforward_plan()
    ctl.initialise(ff, bench.engage(ff.command, ctl.sample_time_s, kind="pressure").measurement)
    assert not -1.0 < ctl.kiss_point_bar() < 20.0
    with caplog.at_level(logging.WARNING, logger="ilc"):
        plan = ctl.plan()
    assert plan.fallback and plan.used is None
    msg = [r.getMessage() for r in caplog.records if "repeating the feed-forward" in r.getMessage()]
    assert msg and "outside the pressure bounds [0, 20] bar" in msg[-1], msg


def test_a_stalling_lp_does_not_end_the_learning():
    """70 C / 28.6 kg m2, campaign seed 7: HiGHS stalled on the first plan's LP at K1=100
    (Devex pricing with presolve) until its 5 s limit, and its accumulating clock then
    answered every later LP of the campaign with "time limit": the feed-forward engagement
    was repeated twelve times. Retried without presolve, the first plan is the LP's."""
    from experiments.campaign import new_campaign

    bench, state = new_campaign(iterations=1, temperature_c=70.0, inertia_kgm2=28.6, seed=7)
    ctl = state.controller
    plan = ctl.feedforward_plan()
    ctl.initialise(plan, bench.engage(plan.command, ctl.sample_time_s, kind="pressure")
                   .measurement)
    first = ctl.plan()
    assert not first.fallback and first.result.status == "optimal"


def _inertia_step_campaign(gate):
    """Tuning campaign seed 1000 at 40 C: the load inertia steps from 8.4 to 28.6 kg m2 at
    engagement 4; 8 optimised engagements."""
    from dataclasses import replace

    from experiments.campaign import new_campaign, run_campaign
    from experiments.faults import FaultyBench, PlantStep

    cfg = replace(presets.default(), update_gate=gate)
    bench, state = new_campaign(iterations=8, temperature_c=40.0, inertia_kgm2=8.4, seed=1000,
                                controller_config=cfg)
    fb = FaultyBench(bench, {}, plant_steps=[PlantStep(4, {"inertia_kgm2": 28.6})])
    state = run_campaign(fb, state=state, plots=False)
    return state.rows, state.controller


def test_a_model_the_plant_has_left_is_reidentified(caplog):
    """After the inertia step the slip model fits the new engagements far below zero and
    so do its updates, which its memory holds near the old load: refused for good, the
    plans stay those of the light load and the clutch no longer locks within the record.
    Refused twice in a row with the current model below the floor too, the slip model is
    re-identified from the last engagement alone; the clutch locks again from the next
    engagement on, and the new model predicts the engagements it plans well."""
    from ilc.config import UpdateGate

    with caplog.at_level(logging.WARNING, logger="ilc"):
        rows, ctl = _inertia_step_campaign(UpdateGate())
    bank = ctl.bank
    assert bank.reidentified == {"filling_pressure": 0, "slip_pressure": 0, "slip": 1}
    msgs = [r.getMessage() for r in caplog.records if "re-identified from this" in r.getMessage()]
    assert len(msgs) == 1 and msgs[0].startswith("slip model")
    t = [float(r["engagement_time_s"]) for r in rows]
    assert all(math.isfinite(x) for x in t[6:]), t  # re-identified after engagement 5
    assert all(float(r["slip_fit_pct"]) > 70.0 for r in rows[7:]), \
        [r["slip_fit_pct"] for r in rows]
    assert float(rows[-1]["max_abs_jerk"]) <= float(rows[-1]["jerk_limit"])
    # the counts survive a checkpoint
    again = type(bank)(bank.config)
    again.load_state_dict(bank.state_dict())
    assert again.reidentified == bank.reidentified and again.mismatch == bank.mismatch

    # without the restart: refused for good, and never synchronised again
    rows0, ctl0 = _inertia_step_campaign(UpdateGate(restart_after=None))
    assert ctl0.bank.reidentified["slip"] == 0 and ctl0.bank.refused["slip"] >= 4
    assert not any(math.isfinite(float(r["engagement_time_s"])) for r in rows0[4:])


def test_the_update_gate_restart_settings_are_checked():
    from ilc.config import UpdateGate

    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="restart_after"):
            UpdateGate(restart_after=bad)
    for bad in (100.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="restart_fit_pct"):
            UpdateGate(restart_fit_pct=bad)
    assert UpdateGate(restart_after=None).restart_after is None
    # a user's higher floor does not clash with the restart's default
    assert UpdateGate(min_fit_pct=60.0).restart_fit_pct == 50.0


def test_an_lp_infeasible_after_a_slow_fill_names_the_feedforward_profile(caplog):
    """10 C oil: the default feed-forward fill meets the plates only after the profile's
    fill and pressure steps (about 0.76 s against their 0.75 s), the kiss point is not
    identifiable from it and every LP is infeasible; the warning names the profile's
    segments to lengthen, not the speed sensors."""
    from experiments.campaign import new_campaign

    bench, state = new_campaign(iterations=1, temperature_c=10.0, inertia_kgm2=8.4, seed=1)
    ctl = state.controller
    ff = ctl.feedforward_plan()
    ctl.initialise(ff, bench.engage(ff.command, ctl.sample_time_s, kind="pressure").measurement)
    with caplog.at_level(logging.WARNING, logger="ilc"):
        plan = ctl.plan()
    assert plan.fallback and plan.used is None
    msg = [r.getMessage() for r in caplog.records if "repeating the feed-forward" in r.getMessage()]
    assert msg and "[controller.feedforward] segments" in msg[-1], msg
    assert "met the plates at 0.7" in msg[-1] and "speed sensors" not in msg[-1]


def test_feedforward_steps_end():
    from ilc.config import FeedforwardProfile

    p = FeedforwardProfile(segments=((12.0, 12.0, 0.1), (3.6, 3.6, 0.15), (3.6, 9.0, 0.5),
                                     (12.0, 12.0, 0.3)))
    assert p.steps_end_s() == pytest.approx(0.25)
    assert FeedforwardProfile(segments=((0.0, 1.0, 0.2),)).steps_end_s() == 0.0
