"""The current command through the valve's static map (``ilc.valve_map``).

The map must give, sample for sample, the current of the static-inverse loop it is the
command-rate version of, refuse what it cannot map, and make the paper's current command
(``--inner-loop none``) learn: with the static characteristic as the pressure model's
input nonlinearity the pressure fit is that of a pressure command, not the 20-45 % of a
model linear in the current.
"""

from __future__ import annotations

import numpy as np
import pytest

from experiments.campaign import converged_iteration, new_campaign, run_campaign, simulated_bench
from experiments.valve import valve_characterisation
from ilc.presets import default
from ilc.pressure import StaticInverseLoop
from ilc.valve_map import CurrentCommandBench, StaticValveMap
from plant import BenchConfig, make_bench


@pytest.fixture(scope="module")
def char():
    return valve_characterisation(BenchConfig())


def test_map_is_the_static_loop_sample_for_sample(char):
    vmap = StaticValveMap(char)
    loop = StaticInverseLoop(char)
    rng = np.random.default_rng(3)
    p = np.concatenate([[0.0, 0.05, 0.0500001, 1e-9, char.pressure_max_bar,
                         char.pressure_max_bar + 5.0, 40.0],
                        rng.uniform(0.0, 18.0, 2000)])
    ref = np.array([loop.step(float(x), 0.0, 1e-3) for x in p])
    assert np.array_equal(vmap.current_a(p), ref)          # bit for bit
    i = vmap.current_a(np.linspace(0.06, char.pressure_max_bar, 400))
    assert np.all(np.diff(i) >= 0.0)                       # a monotone characteristic
    assert 0.0 < i[0] < 0.5 and i[-1] <= 1.2               # past the dead zone, in range
    assert vmap.current_a(np.array([0.0, 0.05]))[0] == 0.0  # clutch open: no current


def test_map_refuses_nan_and_bad_range(char):
    with pytest.raises(ValueError, match="NaN"):
        StaticValveMap(char).current_a(np.array([1.0, np.nan]))
    with pytest.raises(ValueError, match="current_max_a"):
        StaticValveMap(char, current_max_a=-1.0)


def test_bench_sends_the_mapped_current(char):
    """The wrapped current-commanded bench measures exactly what the bench with the
    1 kHz static loop measures for the same plan (same seed: same noise draws)."""
    plan = np.concatenate([np.full(10, 8.0), np.linspace(3.0, 9.0, 60), np.full(80, 12.0)])
    wrapped = CurrentCommandBench(make_bench(BenchConfig(), seed=5), StaticValveMap(char))
    looped = make_bench(BenchConfig(), seed=5, pressure_loop=StaticInverseLoop(char))
    a = wrapped.engage(plan, 0.01, kind="pressure")
    b = looped.engage(plan, 0.01, kind="pressure")
    assert a.kind == "current" and a.command.max() <= 1.2
    for name in ("pressure_bar", "speed_in_rad_s", "speed_out_rad_s", "current_a"):
        assert np.array_equal(getattr(a.measurement, name), getattr(b.measurement, name)), name
    assert wrapped.sample_time == looped.sample_time       # the rest is the bench's
    with pytest.raises(ValueError, match="pressure plan"):
        wrapped.engage(plan, 0.01, kind="current")


def test_campaign_wiring():
    cfg = BenchConfig()
    assert isinstance(simulated_bench(cfg, inner_loop="none"), CurrentCommandBench)
    literal = simulated_bench(cfg, inner_loop="none", command_kind="current")
    assert not isinstance(literal, CurrentCommandBench)    # the paper's model, linear in A
    bench, state = new_campaign(iterations=1, temperature_c=40.0, inertia_kgm2=8.4, seed=0,
                                inner_loop="none", controller_config=default("current"))
    assert state.controller.config.command_kind == "current"
    assert not isinstance(bench, CurrentCommandBench)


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
