"""Bad input through the Python API of ilc and identification: a clear ValueError naming the
argument, never an obscure exception, a hang, or a state that poisons later plans.

Each case was found by a round of adversarial snippets against the public API (the layers a
user calls when writing the loop by hand); the test fails on the code before the fix.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from identification import BatchRecursiveOE, OutputErrorModel
from ilc import FeedforwardProfile
from ilc.controller import LearningController
from ilc.lowlevel import LPSpec
from ilc.plausibility import check_measurement
from plant.interface import Measurement


@pytest.fixture(scope="module")
def started():
    """A controller after its feed-forward engagement and its first plan, and that
    engagement."""
    from experiments.campaign import simulated_bench
    from plant import BenchConfig

    ctl = LearningController()
    plan = ctl.feedforward_plan()
    bench = simulated_bench(BenchConfig(), seed=0)
    e = bench.engage(plan.command, ctl.sample_time_s, kind="pressure")
    ctl.initialise(plan, e.measurement)
    assert not ctl.plan().fallback and ctl.last_feasible is not None
    return ctl, plan, e


def test_learn_needs_the_plan(started):
    ctl, _, e = started
    for bad in (None, np.zeros(10)):
        with pytest.raises(ValueError, match="learn\\(\\) needs the Plan"):
            ctl.learn(bad, e.measurement)  # type: ignore[arg-type]


@pytest.mark.parametrize(("change", "match"), [
    (lambda s: s.update(ramp_samples=-5), "n_contact"),
    (lambda s: s.update(ramp_samples=10**6), "k1_min"),
    (lambda s: s.update(feasible_params=[float("nan"), float("nan")]), "feasible_params"),
    (lambda s: s.update(inactive=[1, 2]), "incomplete"),
    (lambda s: s["last_feasible"].update(
        command=[float("nan")] * len(s["last_feasible"]["command"])), "not finite"),
])
def test_a_state_that_would_poison_later_plans_is_refused(started, change, match):
    ctl, _, _ = started
    state = copy.deepcopy(ctl.state_dict())
    change(state)
    with pytest.raises(ValueError, match=match):
        LearningController.from_state_dict(state)


@pytest.mark.parametrize(("key", "value"), [
    ("gamma", "text"), ("k1_previous", [1, 2]), ("ramp_samples", None),
    ("lp_sddot_max_per_s2", {"a": 1}), ("gamma_signs", None), ("inactive", [1, 2]),
    ("feasible_models", {"version": {"a": 1}, "state": {}}), ("p1_secant", "x"),
])
def test_a_state_of_the_wrong_type_names_its_key(started, key, value):
    # these were "could not convert string to float: 'text'" or a TypeError's repr, with
    # no word of which of the state's 19 keys held it
    ctl, _, _ = started
    state = copy.deepcopy(ctl.state_dict())
    state[key] = value
    with pytest.raises(ValueError, match=f"learning-controller state at '{key}'"):
        LearningController.from_state_dict(state)


def test_the_optimizer_solves_only_k1_in_its_bracket(started):
    ctl, _, _ = started
    spec = ctl.optimizer.spec
    for k1 in (spec.k1_max + 1, 10**6, "x", True):
        with pytest.raises(ValueError, match="k1 must be an integer in"):
            ctl.optimizer.solve(ctl.bank.models, ctl.gamma, ctl.p1_bar, k1=k1)


def test_feedforward_and_lp_sample_times_are_bounded():
    with pytest.raises(ValueError, match="lasts 0 s"):
        FeedforwardProfile(segments=((1.0, 1.0, 0.0),))
    with pytest.raises(ValueError, match="at most 60 s"):
        FeedforwardProfile(segments=((1.0, 1.0, 1e9),))
    with pytest.raises(ValueError, match="shorter than one sample"):
        FeedforwardProfile(segments=((1.0, 1.0, 0.01),)).command(1.0)
    for ts in (1e-9, 10.0):
        with pytest.raises(ValueError, match="sample_time_s"):
            LPSpec(sample_time_s=ts)


def _record(n: int = 300, **over) -> Measurement:
    base = dict(t=np.arange(n) * 0.001, current_a=np.zeros(n), pressure_bar=np.zeros(n),
                speed_in_rad_s=np.full(n, 100.0), speed_out_rad_s=np.zeros(n),
                temperature_c=np.full(n, 40.0))
    return Measurement(**{**base, **over})


def test_a_dead_harness_and_a_record_of_another_command_are_not_learnt_from():
    dead = _record(speed_in_rad_s=np.zeros(300))
    report = check_measurement(dead, command=np.full(30, 0.6), command_sample_time_s=0.01,
                               command_kind="current")
    assert report.refused and "dead sensor" in report.summary()
    with pytest.raises(ValueError, match="the record spans 0.3 s, the command 3 s"):
        check_measurement(_record(), command=np.full(300, 0.6), command_sample_time_s=0.01)
    assert check_measurement(_record(), command=np.full(30, 0.6),
                             command_sample_time_s=0.01).verdict == "ok"


def test_a_record_on_another_time_origin_is_not_one():
    """Contact and lock-up are read from t: a record whose clock started 0.5 s before the
    command would put the contact 0.5 s late and step 1/gamma the wrong way."""
    late = _record()
    late = dataclasses.replace(late, t=late.t + 0.5)
    with pytest.raises(ValueError, match="start at 0.5 s; they must start at 0"):
        check_measurement(late, command=np.full(30, 0.6), command_sample_time_s=0.01)
    half = dataclasses.replace(_record(), t=_record().t + 0.0004)  # within half a sample
    assert check_measurement(half, command=np.full(30, 0.6),
                             command_sample_time_s=0.01).verdict == "ok"


def test_learn_takes_each_plan_once_and_only_its_own():
    """A plan learnt from twice would step gamma and p1 twice; an earlier plan or another
    controller's carries another K1* and other predictions."""
    from experiments.campaign import simulated_bench
    from plant import BenchConfig

    ctl, other = LearningController(), LearningController()
    bench = simulated_bench(BenchConfig(), seed=0)
    for c in (ctl, other):
        ff = c.feedforward_plan()
        c.initialise(ff, bench.engage(ff.command, c.sample_time_s, kind="pressure").measurement)
    plan, foreign = ctl.plan(), other.plan()
    m = bench.engage(plan.command, ctl.sample_time_s, kind="pressure").measurement
    with pytest.raises(ValueError, match="another controller's"):
        ctl.learn(foreign, m)
    with pytest.raises(ValueError, match="start at"):  # a bad record does not spend the plan
        ctl.learn(plan, dataclasses.replace(m, t=m.t + 1.0))
    gamma = ctl.gamma
    ctl.learn(plan, m)
    assert ctl.gamma != gamma
    gamma, p1 = ctl.gamma, ctl.p1_bar
    with pytest.raises(ValueError, match="learnt from already"):
        ctl.learn(plan, m)
    assert (ctl.gamma, ctl.p1_bar) == (gamma, p1)
    first, second = ctl.plan(), ctl.plan()
    with pytest.raises(ValueError, match="an earlier"):
        ctl.learn(first, m)
    ctl.learn(second, bench.engage(second.command, ctl.sample_time_s,
                                   kind="pressure").measurement)


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(b=[[0.1, 0.2], [0.3, 0.4]], f=[-0.5]), "b must be 1-D"),
    (dict(b=["x"], f=[-0.5]), "b must be real numbers"),
    (dict(b=["0.5"], f=[-0.5]), "b must be real numbers"),  # text was parsed
    (dict(b=b"1", f=[-0.5]), "b must be real numbers"),
    (dict(b=[0.5], f="-0.5"), "f must be real numbers"),
    (dict(b=[0.1], f=[-0.5], nk=10**9), "nk must be an integer in \\[0, 10000\\]"),
    (dict(b=[0.1], f=[-0.5], nk="x"), "nk must be an integer"),
    (dict(b=[0.1], f=[-0.5], nk=None), "nk must be an integer"),
    (dict(b=[0.1], f=[0.0] * 1001), "f has 1001 coefficients"),
    (dict(b=[0.1], f=[-0.5], sample_time_s="x"), "sample_time_s must be a finite number"),
    (dict(b=[0.1], f=[-0.5], u_offset=None), "u_offset must be a finite number"),
])
def test_a_model_names_what_is_wrong(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OutputErrorModel(**kwargs)


@pytest.mark.parametrize(("n", "amplitude", "match"), [
    (10**12, 1.0, "n must be an integer in \\[1, 10000000\\]"),
    (0, 1.0, "n must be an integer"),
    (2.5, 1.0, "n must be an integer"),
    (True, 1.0, "n must be an integer"),
    (10, float("nan"), "amplitude must be a finite number"),
])
def test_a_step_response_names_what_is_wrong(n, amplitude, match):
    # 10**12 samples asked numpy for 7 TiB (a MemoryError); a NaN step gave NaN samples
    m = OutputErrorModel([0.1, 0.05], [-0.9], 1)
    with pytest.raises(ValueError, match=match):
        m.step_response(n, amplitude)
    assert m.step_response(3.0).tolist() == pytest.approx([0.0, 0.1, 0.24])


def test_initial_state_checks_what_its_kernel_would_read_past():
    # the compiled kernel indexes den and the past values by num's length: a short den
    # returned [0.35, 0.15, 0.05] read from beyond the array (the state is [1, -0.1, 0])
    from identification.oe_model import filter_coefficients, initial_state

    num, den = filter_coefficients(np.array([0.1, 0.05]), np.array([-0.9, 0.1]), 1)
    good = initial_state(num, den, [1.0, 1.0], [1.0, 1.0])
    # at rest at 1 before k = 0: x1 = (0.9 + 0.1) + (-0.1 + 0.05), x2 = -0.1 + 0.05
    assert good.tolist() == pytest.approx([0.95, -0.05])
    m = OutputErrorModel([0.1, 0.05], [-0.9, 0.1], 1)
    np.testing.assert_array_equal(good, m.state_from_past([1.0, 1.0], [1.0, 1.0]))
    for args, match in [
        ((num, den[:1], [1.0, 1.0], [1.0, 1.0]), "same length"),
        (([], [], [], []), "same length"),
        ((num, den, [np.nan, 1.0], [1.0, 1.0]), "y_past_dev contains NaN"),
        ((num, den, [1.0] * 5, [1.0, 1.0]), "at most len\\(num\\) - 1 = 2"),
        ((num, den, [[1.0, 1.0]], [1.0, 1.0]), "y_past_dev must be a 1-D array"),
        ((num, den, [1.0, 1.0], "ab"), "u_past_dev must be real numbers"),
    ]:
        with pytest.raises(ValueError, match=match):
            initial_state(*args)


def test_signals_must_be_real_numbers():
    # text was parsed ("1" -> 1.0), a complex signal lost its imaginary part with only a
    # ComplexWarning, "abc" said "could not convert string to float" without a name, and
    # an x0 of shape (1, 2) was reshaped
    m = OutputErrorModel([0.1, 0.05], [-0.9], 1)
    est = BatchRecursiveOE(nb=2, nf=1, nk=1)
    ok = np.ones(50)
    for call, match in [
        (lambda: m.simulate(["1", "2"]), "u must be real numbers"),
        (lambda: m.simulate(ok + 1j), "u must be real numbers"),
        (lambda: m.simulate(ok, x0="abc"), "x0 must be real numbers"),
        (lambda: m.simulate(ok, x0=np.zeros((1, 2))), "x0 must be 2 finite values"),
        (lambda: m.simulate(ok, y_past=["1"]), "y_past must be real numbers"),
        (lambda: est.update("abc", ok), "u must be real numbers"),
        (lambda: est.update(ok, ok + 0j), "y must be real numbers"),
    ]:
        with pytest.raises(ValueError, match=match):
            call()
    # numbers held as objects, booleans and integers are still numbers
    np.testing.assert_array_equal(m.simulate(np.array([1.0, 2.0], dtype=object)),
                                  m.simulate([1.0, 2.0]))
    np.testing.assert_array_equal(m.simulate([True, False]), m.simulate([1, 0]))


def test_a_model_keeps_its_own_copy_and_a_scalar_numerator():
    b = np.array([0.1, 0.2])
    m = OutputErrorModel(b, [-0.5], 1)
    b[0] = 9.0
    assert m.b[0] == 0.1
    assert OutputErrorModel(0.5, [], 0).b.tolist() == [0.5]


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(nb=10**6, nf=3, nk=1), "nb must be an integer in \\[1, 1000\\]"),
    (dict(nb=3, nf=3, nk=1, forgetting="x"), "forgetting must be a finite number"),
    (dict(nb=3, nf=3, nk=1, sample_time_s=None), "sample_time_s must be a finite number"),
    (dict(nb=None, nf=3, nk=1), "nb must be an integer"),
    (dict(nb=3, nf=3, nk=1, min_samples="x"), "min_samples must be an integer"),
])
def test_an_estimator_names_what_is_wrong(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BatchRecursiveOE(**kwargs)


def test_a_valid_state_still_loads_with_the_same_numbers(started):
    ctl, _, _ = started
    fresh = LearningController.from_state_dict(copy.deepcopy(ctl.state_dict()))
    assert dataclasses.asdict(fresh.config) == dataclasses.asdict(ctl.config)
    assert fresh.gamma == ctl.gamma and fresh.p1_bar == ctl.p1_bar


def test_small_objects_check_their_arguments():
    from ilc.lowlevel import LowLevelOptimizer

    ctl = LearningController()
    for lo, hi in (("a", 3.0), (None, 3.0), (True, 3.0)):
        with pytest.raises(ValueError, match="command range must be"):
            ctl.set_command_range(lo, hi)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="spec must be an LPSpec"):
        LowLevelOptimizer({})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="options must be SolverOptions"):
        LowLevelOptimizer(None, "HIGHS")  # type: ignore[arg-type]
    m = _record()
    with pytest.raises(ValueError, match="real numbers; not: pressure_bar"):
        check_measurement(dataclasses.replace(m, pressure_bar=m.pressure_bar + 0.1j))
    with pytest.raises(ValueError, match="limits must be PlausibilityLimits"):
        check_measurement(m, limits=None)  # type: ignore[arg-type]


def test_a_configuration_that_contradicts_itself_is_refused():
    from ilc import presets

    cfg = presets.default("pressure")
    with pytest.raises(ValueError, match="p1_bounds_bar .* within the LP's pressure bounds"):
        cfg.replace(laws=dataclasses.replace(cfg.laws, p1_bounds_bar=(1.0, 50.0)))
    with pytest.raises(ValueError, match="p1_0_bar = 6.0 must lie within"):
        cfg.replace(laws=dataclasses.replace(cfg.laws, p1_bounds_bar=(7.0, 12.0)))
    with pytest.raises(ValueError, match="inverse_gamma_bounds"):
        cfg.replace(gamma0=1e6)
    assert cfg.replace(gamma0=1.0 / 4.0).gamma0 == 0.25


def test_an_lp_bound_above_the_comfort_limit_is_warned_about(caplog):
    """The LP planning beyond the limit the campaign judges by is a mistake a file makes
    easily (sddot_max_per_s2 = 30 against a comfort limit of 12): said once, not refused."""
    import logging

    from ilc import presets

    cfg = presets.default("pressure")
    with caplog.at_level(logging.WARNING, logger="ilc"):
        for kind in ("pressure", "current"):
            presets.default(kind), presets.paper(kind)  # at or below the limit: silent
        assert "comfort limit" not in caplog.text
        cfg.replace(lp=cfg.lp.replace(sddot_max_per_s2=30.0))
    assert caplog.text.count("above the comfort limit") == 1
