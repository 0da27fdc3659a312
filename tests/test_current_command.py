"""The paper's current command, its valve hysteresis compensated open loop
(``ilc.current_command``).

The wrapped bench must give, sample for sample, the engagement of a bench whose 1 kHz
inner loop is the same open-loop compensator, refuse what it cannot send, and make the
paper's current command (``--inner-loop none``) learn: with the valve's measured
hysteresis ahead of the linear models the pressure fit is that of a pressure command, not
the 20-45 % of a model linear in the current.
"""

from __future__ import annotations

import numpy as np
import pytest

from experiments.campaign import converged_iteration, new_campaign, run_campaign, simulated_bench
from experiments.valve import valve_characterisation
from ilc.current_command import CurrentCommandBench
from ilc.presets import default
from ilc.pressure import HysteresisFeedforward, StaticInverseLoop
from plant import BenchConfig, make_bench


@pytest.fixture(scope="module")
def char():
    return valve_characterisation(BenchConfig())


# a fill pulse, a drop to a holding level, a ramp with small reversals, the clamp, a release
PLAN = np.concatenate([np.full(10, 8.0), np.full(8, 2.6), np.linspace(2.6, 9.0, 40),
                       9.0 + 0.3 * np.sin(np.arange(30) / 2.0), np.full(60, 12.0),
                       np.zeros(5)])


@pytest.mark.parametrize("loop", [HysteresisFeedforward, StaticInverseLoop])
def test_command_rate_compensation_is_the_1khz_loop(char, loop):
    """Stepped once per 10 ms plan sample, an open-loop compensator gives the engagement a
    bench with it as its 1 kHz inner loop gives (same seed: same noise draws)."""
    wrapped = CurrentCommandBench(make_bench(BenchConfig(), seed=5), loop(char))
    looped = make_bench(BenchConfig(), seed=5, pressure_loop=loop(char))
    a = wrapped.engage(PLAN, 0.01, kind="pressure")
    b = looped.engage(PLAN, 0.01, kind="pressure")
    assert a.kind == "current" and 0.0 <= a.command.min() and a.command.max() <= 1.2
    assert a.command[-1] == 0.0 and a.command[0] > 0.0     # released: 0 A; filling: current
    for name in ("pressure_bar", "speed_in_rad_s", "speed_out_rad_s", "current_a"):
        assert np.array_equal(getattr(a.measurement, name), getattr(b.measurement, name)), name
    assert wrapped.sample_time == looped.sample_time       # the rest is the bench's


def test_bench_refuses_what_it_cannot_send(char):
    wrapped = CurrentCommandBench(make_bench(BenchConfig(), seed=5), HysteresisFeedforward(char))
    with pytest.raises(ValueError, match="pressure plan"):
        wrapped.engage(PLAN, 0.01, kind="current")
    with pytest.raises(ValueError, match="NaN"):
        wrapped.engage(np.array([1.0, np.nan]), 0.01, kind="pressure")
    with pytest.raises(ValueError, match="leaves"):
        wrapped.engage(np.array([1.0, 25.0]), 0.01, kind="pressure")
    with pytest.raises(ValueError, match="pressure_max_bar"):
        CurrentCommandBench(wrapped.bench, wrapped.compensator, pressure_max_bar=-1.0)


def test_campaign_wiring():
    cfg = BenchConfig()
    bench = simulated_bench(cfg, inner_loop="none")
    assert isinstance(bench, CurrentCommandBench) and bench.compensator.name == "ff"
    literal = simulated_bench(cfg, inner_loop="none", command_kind="current")
    assert not isinstance(literal, CurrentCommandBench)    # the paper's model, linear in A
    bench, state = new_campaign(iterations=1, temperature_c=40.0, inertia_kgm2=8.4, seed=0,
                                inner_loop="none", controller_config=default("current"))
    assert state.controller.config.command_kind == "current"
    assert not isinstance(bench, CurrentCommandBench) and "command_sent" not in state.meta
    from experiments.export import command_sent, compensated
    assert command_sent(state) == "current" and not compensated(state)  # A, planned as A


def test_current_command_learns():
    """40 C / 8.4 kg m2, the paper's current command: converged by iteration 10 within the
    jerk limit, and the pressure model fits as it does under a pressure command."""
    bench, state = new_campaign(iterations=10, temperature_c=40.0, inertia_kgm2=8.4, seed=0,
                                inner_loop="none")
    state = run_campaign(bench, state=state, plots=False)
    rows = state.rows
    conv = converged_iteration(rows)
    assert conv is not None and conv <= 10
    assert all(r["max_abs_jerk"] <= state.jerk_limit for r in rows[conv:])
    assert 0.8 < rows[-1]["engagement_time_s"] < 1.2
    assert np.median([r["pressure_fit_pct"] for r in rows[4:]]) > 70.0
    # the files and the summary say the plan (bar) reached the valve as a current
    from pathlib import Path

    from experiments.campaign import format_summary, summary
    from experiments.export import command_unit, compensated
    assert compensated(state) and summary(state)["command_sent"] == "current"
    assert command_unit(state.controller.config) == "bar"
    assert "hysteresis compensated open loop" in format_summary(state, Path("out"))
    # the models are validated on the plan they take (bar), not on the current sent (A):
    # on the current the fits were -130 to -655 %
    from experiments.campaign import validation_of
    from experiments.validation import validation_columns
    assert state.traces["it05_planned_command"].max() > 5.0      # bar
    assert state.traces["it05_command"].max() < 1.3              # A
    v = validation_of(state)
    for i in (2, 5, 10):
        cols = validation_columns(v, i)
        assert cols["pressure_validation_fit_pct"] > 50.0, (i, cols)
        assert cols["slip_validation_fit_pct"] > 80.0, (i, cols)


def test_a_current_command_campaign_resumes_with_the_same_numbers(tmp_path):
    """Stopped after engagement 1 and resumed from its checkpoint (the bench, its valve
    test and its compensator rebuilt), the campaign gives the uninterrupted numbers."""
    from experiments.campaign import resume

    class Stop(Exception):
        pass

    def stop_after_1(done, total, row):
        if done == 1:
            raise Stop

    def numbers(rows):
        return [repr((r["engagement_time_s"], r["max_abs_jerk"], r["gamma"], r["p1_bar"],
                      r["k1"])) for r in rows]  # repr: NaN equals NaN, bit for bit

    bench, state = new_campaign(iterations=3, temperature_c=40.0, inertia_kgm2=8.4, seed=0,
                                inner_loop="none")
    full = run_campaign(bench, state=state, plots=False)
    bench, state = new_campaign(iterations=3, temperature_c=40.0, inertia_kgm2=8.4, seed=0,
                                inner_loop="none")
    with pytest.raises(Stop):
        run_campaign(bench, state=state, out=tmp_path, plots=False, progress=stop_after_1)
    bench, state = resume(tmp_path)
    assert isinstance(bench, CurrentCommandBench) and state.done == 1
    again = run_campaign(bench, state=state, out=tmp_path, plots=False)
    assert numbers(again.rows) == numbers(full.rows)
    assert again.meta["command_sent"] == "current"


def test_a_campaign_run_by_hand_on_a_wrapped_bench_says_it_sent_currents(char, tmp_path):
    """The README's recipe for a real valve: run_campaign on a CurrentCommandBench. Its files
    said command_sent "pressure" and labelled the currents of results.mat bar."""
    import json

    import scipy.io

    from ilc import LearningController

    bench = CurrentCommandBench(make_bench(BenchConfig(), seed=0), HysteresisFeedforward(char))
    run_campaign(bench, LearningController(default("pressure")), iterations=1, out=tmp_path,
                 plots=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["command_sent"] == "current"
    doc = json.loads((tmp_path / "models.json").read_text())
    assert doc["command_sent"] == "current" and doc["valve_compensator"]["name"] == "ff"
    mat = scipy.io.loadmat(tmp_path / "results.mat", squeeze_me=True, struct_as_record=False)
    assert mat["info"].command_sent_unit == "A" and mat["info"].command_unit == "bar"
    assert mat["it01"].command.max() < 1.3 < mat["it01"].planned_command.max()
