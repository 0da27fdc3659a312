"""High-level learning laws (core paper eqs. 2, 3; ilc.laws) and what they read from the
measured speeds (ilc.contact)."""

import math

import numpy as np
import pytest

from ilc.contact import (
    crossing_time,
    detect_contact,
    piston_stop_time,
    slip_at,
    slip_rate_per_s,
)
from ilc.laws import (
    LearningLaws,
    P1StepScaling,
    contact_timing_error,
    saturated,
    secant_step_bar,
    update_inverse_gamma,
    update_p1,
)
from plant import kernel


def test_saturated_has_dead_band_linear_part_and_saturation():
    x = np.array([-3.0, -1.0, -0.6, -0.1, 0.0, 0.05, 0.1, 0.55, 1.0, 2.0])
    c = saturated(x, dead_band=0.1)
    np.testing.assert_allclose(c, [-1, -1, -5 / 9, 0, 0, 0, 0, 0.5, 1, 1])
    # odd, bounded, continuous at the dead band edge
    grid = np.linspace(-3, 3, 601)
    np.testing.assert_allclose(saturated(grid, 0.2), -saturated(-grid, 0.2))
    assert np.max(np.abs(saturated(grid, 0.2))) == 1.0
    assert saturated(0.2 + 1e-9, 0.2) == pytest.approx(0.0, abs=1e-8)
    assert isinstance(saturated(0.5), float)


@pytest.mark.parametrize("bad", [-0.1, 1.0])
def test_saturated_rejects_bad_dead_band(bad):
    with pytest.raises(ValueError, match="dead_band"):
        saturated(0.5, bad)


def test_saturated_rejects_nan():
    with pytest.raises(ValueError, match="NaN"):
        saturated(np.array([0.1, np.nan]))


def test_gamma_law_sign_dead_band_saturation_and_units():
    laws = LearningLaws(rho=-0.4, sigma_s=0.05, dead_band=0.2)
    inv = 5.0  # bar: the holding pressure of the piston model
    # contact 40 ms earlier than predicted: the piston is faster than the model, so the
    # model's gain must grow (1/gamma falls) by rho C(0.8) = 0.4 * 0.75 bar
    assert update_inverse_gamma(inv, 0.16, 0.12, laws) == pytest.approx(5.0 - 0.3)
    assert contact_timing_error(0.16, 0.12, laws) == pytest.approx(0.75)
    # later than predicted: 1/gamma rises
    assert update_inverse_gamma(inv, 0.12, 0.16, laws) == pytest.approx(5.0 + 0.3)
    # inside the dead band (|error| <= 10 ms): unchanged
    assert update_inverse_gamma(inv, 0.12, 0.129, laws) == inv
    # a wider dead band (the settled bands) passed per call: 40 ms inside 0.8 sigma
    assert update_inverse_gamma(inv, 0.16, 0.12, laws, dead_band=0.8) == inv
    assert update_inverse_gamma(inv, 0.16, 0.12, laws, dead_band=0.0) == pytest.approx(
        5.0 - 0.4 * 0.8)
    # a huge error saturates: never more than |rho| per engagement
    assert update_inverse_gamma(inv, 0.9, 0.1, laws) == pytest.approx(5.0 - 0.4)
    # no contact detected (NaN): no learning from this engagement
    assert update_inverse_gamma(inv, 0.12, math.nan, laws) == inv
    assert math.isnan(contact_timing_error(0.12, math.nan, laws))
    # clipped to the safety bounds, both ways
    tight = LearningLaws(rho=-0.4, inverse_gamma_bounds=(4.9, 5.1))
    assert update_inverse_gamma(inv, 0.9, 0.1, tight) == pytest.approx(4.9)
    assert update_inverse_gamma(inv, 0.1, 0.9, tight) == pytest.approx(5.1)


def test_p1_law_sign_dead_band_and_saturation():
    laws = LearningLaws(tau_bar=-0.5, varsigma=0.04, dead_band=0.2, s1_target=0.9)
    # the slip fell further than wanted (too much torque at K1*): lower p1
    assert update_p1(5.0, 0.85, laws) == pytest.approx(4.5)  # |error| 1.25 varsigma: saturated
    assert update_p1(5.0, 0.88, laws) == pytest.approx(5.0 - 0.5 * (0.5 - 0.2) / 0.8)
    # not enough torque: raise p1, at most |tau| per engagement
    assert update_p1(5.0, 0.99, laws) == pytest.approx(5.5)
    assert update_p1(5.0, 0.905, laws) == 5.0  # dead band: 0.005 slip
    assert update_p1(5.0, 0.905, laws, dead_band=0.0) == pytest.approx(5.0 + 0.5 * 0.125)
    assert update_p1(5.0, math.nan, laws) == 5.0
    # clipped to the safety bounds
    assert update_p1(5.0, 0.99, LearningLaws(p1_bounds_bar=(1.0, 5.2))) == pytest.approx(5.2)
    assert update_p1(1.2, 0.5, LearningLaws(p1_bounds_bar=(1.0, 5.2))) == pytest.approx(1.0)


def test_p1_law_without_scaling_is_the_papers_eq_3():
    """Without the extension the timing and the slip model's sensitivity are ignored."""
    laws = LearningLaws(tau_bar=-0.5, varsigma=0.04, dead_band=0.2)
    plain = update_p1(5.0, 0.85, laws)
    assert plain == pytest.approx(4.5)
    for timing in (0.5, -1.0, math.nan):
        for sens in (None, 0.01, 0.16):
            assert update_p1(5.0, 0.85, laws, timing=timing, sensitivity_per_bar=sens) == plain


def test_p1_step_scaled_by_timing_trust_and_load():
    laws = LearningLaws(tau_bar=-0.5, varsigma=0.04, dead_band=0.2)
    scaling = P1StepScaling(gate_by_timing=True, reference_sensitivity_per_bar=0.04)
    # the step (-0.5 bar saturated) times 1 - |C_t| of the same engagement's timing
    assert update_p1(5.0, 0.85, laws, scaling=scaling) == pytest.approx(4.5)
    assert update_p1(5.0, 0.85, laws, timing=0.5, scaling=scaling) == pytest.approx(4.75)
    assert update_p1(5.0, 0.85, laws, timing=-0.5, scaling=scaling) == pytest.approx(4.75)
    assert update_p1(5.0, 0.85, laws, timing=1.0, scaling=scaling) == 5.0  # saturated timing
    assert update_p1(5.0, 0.85, laws, timing=math.nan, scaling=scaling) == 5.0  # no contact
    # by reference / model sensitivity, clipped to 0.25-4: a heavy load (slip barely moves
    # per bar) gets a larger step, a light one a smaller step
    ungated = P1StepScaling(gate_by_timing=False, reference_sensitivity_per_bar=0.04)
    assert update_p1(5.0, 0.85, laws, timing=0.5, scaling=ungated) == pytest.approx(4.5)
    assert update_p1(5.0, 0.85, laws, sensitivity_per_bar=0.02,
                     scaling=ungated) == pytest.approx(4.0)
    assert update_p1(5.0, 0.85, laws, sensitivity_per_bar=0.08,
                     scaling=ungated) == pytest.approx(4.75)
    assert update_p1(10.0, 0.85, laws, sensitivity_per_bar=1e-4,
                     scaling=ungated) == pytest.approx(10.0 - 0.5 * 4)
    assert update_p1(5.0, 0.85, laws, sensitivity_per_bar=10.0,
                     scaling=ungated) == pytest.approx(5.0 - 0.5 * 0.25)
    # no usable sensitivity, or the load part switched off: unscaled
    for sens in (None, 0.0, -0.02, math.nan):
        assert update_p1(5.0, 0.85, laws, sensitivity_per_bar=sens,
                         scaling=ungated) == pytest.approx(4.5)
    off = P1StepScaling(gate_by_timing=False, reference_sensitivity_per_bar=0.0)
    assert update_p1(5.0, 0.85, laws, sensitivity_per_bar=0.02, scaling=off) == pytest.approx(4.5)
    # both parts multiply
    assert update_p1(5.0, 0.85, laws, timing=0.5, sensitivity_per_bar=0.02,
                     scaling=scaling) == pytest.approx(5.0 - 0.5 * 0.5 * 2)


def test_secant_bounds_the_step_to_the_measured_line_and_keeps_its_sign():
    """A plant whose s1 falls 0.14 per bar (three times the reference) under a 0.5 bar step:
    from s1 = 0.86 (target 0.9) the measured line reaches the target 0.29 bar up, so the
    law's +0.5 bar becomes +0.29; a step smaller than the secant one is left alone."""
    prev = (4.35 - 0.5, 0.86 + 0.07, 4.4)  # p1 0.5 bar lower gave s1 0.07 higher
    assert secant_step_bar(-0.5, 4.35, 0.86, prev, 4.4, 0.9) == pytest.approx(-0.04 / 0.14)
    assert secant_step_bar(+0.5, 4.35, 0.86, prev, 4.4, 0.9) == pytest.approx(+0.04 / 0.14)
    assert secant_step_bar(-0.1, 4.35, 0.86, prev, 4.4, 0.9) == -0.1
    # the 2-cycle it ends: alternating +-0.5 bar steps on that plant shrink to the root
    p1, s_of = 4.35, (lambda p: 0.9 - 0.14 * (p - 4.6))
    prev = None
    for _ in range(6):
        s1 = s_of(p1)
        step = -0.5 if s1 < 0.9 else 0.5
        p1, prev = p1 + secant_step_bar(step, p1, s1, prev, 4.4, 0.9), (p1, s1, 4.4)
    assert p1 == pytest.approx(4.6, abs=1e-9)


@pytest.mark.parametrize("prev, inv", [
    (None, 4.4),                        # no previous engagement
    ((4.30, 0.87, 4.4), 4.4),           # p1 moved by less than SECANT_MIN_DP_BAR
    ((3.85, 0.83, 4.4), 4.4),           # s1 rose with p1: not a usable slope
    ((3.85, 0.93, 4.0), 4.4),           # 1/gamma moved 10 %: the contact moved too
    ((3.85, float("nan"), 4.4), 4.4),
])
def test_secant_leaves_the_step_where_the_slope_is_not_measured(prev, inv):
    assert secant_step_bar(-0.5, 4.35, 0.86, prev, inv, 0.9) == -0.5


def test_update_p1_options_are_keyword_only():
    with pytest.raises(TypeError):
        update_p1(5.0, 0.85, LearningLaws(), 0.5)


def test_default_gains_have_the_papers_signs():
    laws = LearningLaws()
    assert laws.rho == -0.06 and laws.tau_bar < 0
    assert laws.s1_target == 0.9


@pytest.mark.parametrize(
    ("field", "value"), [("sigma_s", 0.0), ("varsigma", -1.0), ("dead_band", 1.0),
                         ("s1_target", 1.2), ("rho", math.nan), ("tau_bar", math.inf),
                         ("rho", 0.0), ("rho", 0.4), ("tau_bar", 0.0), ("tau_bar", 0.5),
                         ("rho", True),
                         ("p1_bounds_bar", (5.0, 1.0)), ("p1_bounds_bar", (0.0, 5.0)),
                         ("p1_bounds_bar", (5.0,)), ("p1_bounds_bar", (1.0, 2.0, 3.0)),
                         ("p1_bounds_bar", 5.0), ("p1_bounds_bar", None),
                         ("p1_bounds_bar", ("low", "high")),
                         ("p1_bounds_bar", (1.0, math.inf)),
                         ("inverse_gamma_bounds", (math.nan, 1.0)),
                         ("inverse_gamma_bounds", (2.0, 2.0)),
                         ("inverse_gamma_bounds", (-1.0, 2.0)),
                         ("inverse_gamma_bounds", [1.0]),
                         ("inverse_gamma_bounds", "ab")])
def test_learning_laws_validate(field, value):
    with pytest.raises(ValueError, match=field):
        LearningLaws(**{field: value})


def test_learning_law_bounds_normalised_to_float_pairs():
    laws = LearningLaws(p1_bounds_bar=[1, 6], inverse_gamma_bounds=np.array([0.5, 8.0]))
    assert laws.p1_bounds_bar == (1.0, 6.0) and laws.inverse_gamma_bounds == (0.5, 8.0)
    assert all(type(x) is float for x in laws.p1_bounds_bar + laws.inverse_gamma_bounds)


@pytest.mark.parametrize("value", [-0.01, math.nan, math.inf])
def test_p1_step_scaling_validates(value):
    with pytest.raises(ValueError, match="reference_sensitivity_per_bar"):
        P1StepScaling(reference_sensitivity_per_bar=value)


def synthetic_speeds(t_contact, alpha_drag, alpha_peak, rise_s, seed, w_in=50.0, ts=1e-3,
                     duration=0.6):
    """Output speed: drag acceleration, then torque ramping up after contact; measured
    by the bench's M/T encoder model (:func:`encoder_readings`)."""
    t = np.arange(int(duration / ts)) * ts
    alpha = alpha_drag + np.clip((t - t_contact) / rise_s, 0, 1) * (alpha_peak - alpha_drag)
    alpha = np.where(t >= t_contact, alpha, alpha_drag * (1 + t / t_contact))
    return encoder_readings(t, alpha, w_in, seed)


def encoder_readings(t, alpha_out, w_in, seed):
    """(t, measured input speed, measured output speed) of an output accelerating at
    ``alpha_out`` (rad/s^2) from rest and a constant input ``w_in``, read by the bench's
    M/T encoder model (4096 counts, 4 ms, 1 MHz, line errors drawn from ``seed``)."""
    ts = float(t[1] - t[0])
    w_out = np.concatenate([[0.0], np.cumsum(alpha_out[:-1]) * ts])
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (w_out[1:] + w_out[:-1])) * ts])
    rng = np.random.default_rng(seed)
    lines = rng.standard_normal(4096) * 0.05
    dtheta = 2 * np.pi / 4096
    th = np.concatenate([np.zeros(5), theta]) + rng.uniform(0, dtheta)
    w_meas = kernel.encoder_mt(th, 5, ts, dtheta, 4, lines, 1e-6)
    th_in = np.concatenate([w_in * (np.arange(-5, 0) * ts), w_in * t])
    w_in_meas = kernel.encoder_mt(th_in, 5, ts, dtheta, 4, lines[::-1].copy(), 1e-6)
    return t, w_in_meas, w_meas


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize(("alpha_peak", "rise_s", "tol_s"),
                         [(80.0, 0.02, 0.004), (25.0, 0.04, 0.012)])
def test_contact_detected_from_noisy_encoder_speeds(seed, alpha_peak, rise_s, tol_s):
    """Light load (fast torque rise): within 4 ms; heavy load (slow rise): within 12 ms."""
    t_c = 0.1234 + 0.01 * seed
    t, w_in, w_out = synthetic_speeds(t_c, 2.0, alpha_peak, rise_s, seed)
    est = detect_contact(t, w_in, w_out)
    assert est == pytest.approx(t_c, abs=tol_s)


def test_no_contact_detected_when_the_slip_never_drops():
    t, w_in, w_out = synthetic_speeds(10.0, 1.0, 1.0, 0.02, 0, duration=0.3)
    assert math.isnan(detect_contact(t, w_in, w_out))


def fill_pressure(t_stop=0.15, jump_bar=1.0, current_rises=False, seed=0, ts=1e-3):
    """Line pressure of a fill at a constant command: the valve's step at the start, the
    stroke's slow rise, the piston's stop (a jump over 5 ms), sensor noise 0.02 bar; and
    the loop's current, flat unless ``current_rises`` (a loop that drives the jump)."""
    t = np.arange(int(0.4 / ts)) * ts
    p = np.where(t < 0.005, 0.0, 5.0 + 2.0 * (t - 0.005))  # stroking: 2 bar/s
    p = p + jump_bar * np.clip((t - t_stop) / 0.005, 0.0, 1.0)
    p = p + 0.02 * np.random.default_rng(seed).standard_normal(t.size)
    cur = np.where(t < 0.003, 0.0, 0.55) + 1e-4 * np.sin(40 * t)
    if current_rises:
        cur = cur + 0.05 * np.clip((t - t_stop + 0.01) / 0.01, 0.0, 1.0)
    return t, p, cur


@pytest.mark.parametrize("seed", range(3))
def test_the_piston_stop_is_read_from_a_pressure_jump_the_valve_did_not_cause(seed):
    t, p, cur = fill_pressure(t_stop=0.1523, seed=seed)
    assert piston_stop_time(t, p, cur, after_s=0.02) == pytest.approx(0.1523, abs=0.0015)


def test_no_piston_stop_where_the_valve_drove_the_rise_or_the_rise_is_small():
    t, p, cur = fill_pressure(current_rises=True)
    assert math.isnan(piston_stop_time(t, p, cur, after_s=0.02))  # the loop pushed it
    t, p, cur = fill_pressure(jump_bar=0.15)
    assert math.isnan(piston_stop_time(t, p, cur, after_s=0.02))  # below 0.3 bar
    t, p, cur = fill_pressure()
    assert math.isnan(piston_stop_time(t, p, cur, after_s=0.02, before_s=0.14))  # outside
    assert math.isnan(piston_stop_time(t, p, np.zeros_like(cur), after_s=0.02))  # no current
    # the valve's own step at the start and the stroke's slow rise are no stop
    t, p, cur = fill_pressure(jump_bar=0.0)
    assert math.isnan(piston_stop_time(t, p, cur, after_s=0.0))
    # NaN samples are bridged, a record of NaN has no stop
    t, p, cur = fill_pressure(t_stop=0.2)
    p[100:110] = np.nan
    assert piston_stop_time(t, p, cur, after_s=0.02) == pytest.approx(0.2, abs=0.0015)
    assert math.isnan(piston_stop_time(t, np.full_like(p, np.nan), cur, after_s=0.02))


def held_fill(temperature_c, inertia_kgm2, bench_config=None):
    """A fill pulse held into the plates (8 bar for 0.4 s, 4 bar, a ramp to 12 bar) on a
    fresh simulated bench, learnt from as the first engagement: (bench, controller,
    engagement, the learn report, the speeds' contact of the conditioned record)."""
    from experiments.campaign import new_campaign
    from ilc.controller import Plan
    from ilc.speeds import condition_measurement

    bench, state = new_campaign(iterations=1, temperature_c=temperature_c,
                                inertia_kgm2=inertia_kgm2, seed=1, bench_config=bench_config)
    ctl = state.controller
    cmd = np.concatenate([np.full(40, 8.0), np.full(30, 4.0), np.linspace(4.0, 12.0, 60),
                          np.full(80, 12.0)])
    e = bench.engage(cmd, 0.01, kind="pressure")
    report = ctl.initialise(Plan(result=None, used=None, command=cmd), e.measurement)
    m = condition_measurement(e.measurement)
    return bench, ctl, e, report, detect_contact(m.t, m.speed_in_rad_s, m.speed_out_rad_s)


@pytest.mark.parametrize(("preset", "stop"), [("transmission", True), ("default", False)])
def test_the_controller_takes_the_piston_stop_where_the_output_wheel_reads_zero(preset, stop):
    """A fill pulse held into the plates: with tooth wheels (zero until two edges) the
    contact is the piston's stop in the line pressure, within 2 ms of the true contact;
    with encoders (which read the creeping hub) the speeds' estimate, unchanged."""
    from plant import bench_preset

    _, _, e, report, speeds = held_fill(40.0, 8.4, bench_preset(preset))
    if stop:
        assert report.t_start_s == pytest.approx(e.truth.contact_time_s, abs=0.002)
        assert report.t_start_s != speeds
    else:
        assert report.t_start_s == speeds


def test_slip_rate_is_the_rate_of_fall():
    t = np.arange(200) * 0.001
    # an 11-sample fit (10 ms at 1 ms), the ends padded with the end values
    r = slip_rate_per_s(t, 1.0 - 2.0 * t)
    np.testing.assert_allclose(r[5:-5], 2.0, rtol=1e-9)
    assert r[0] < 2.0 and r[-1] < 2.0
    r = slip_rate_per_s(t, 1.0 - 5.0 * t**2, window_s=0.01)  # -ds/dt = 10 t, exact inside
    np.testing.assert_allclose(r[10:-10], 10.0 * t[10:-10], atol=1e-9)


def test_slip_at_averages_around_the_time_and_is_nan_outside():
    t = np.arange(100) * 0.001
    s = 1.0 - t
    assert slip_at(t, s, 0.05) == pytest.approx(0.95, abs=1e-3)
    assert math.isnan(slip_at(t, s, 2.0))


def test_crossing_time_interpolates_the_last_downward_crossing():
    tau = 0.1
    exact = tau * math.log(1 / 0.03)  # exp(-t / tau) = 0.03 at 0.3507 s
    for ts in (0.001, 0.01):
        t = np.arange(0, 1.0, ts)
        s = np.exp(-t / tau)
        # linear interpolation of a convex curve: within a few per cent of the step
        assert crossing_time(t, s, 0.03) == pytest.approx(exact, abs=0.05 * ts + 1e-4)
    t = np.arange(0, 1.0, 0.001)
    s = np.exp(-t / tau)
    bumped = np.where((t > 0.5) & (t < 0.52), 0.05, s)  # back above the level for a while
    assert crossing_time(t, bumped, 0.03) == pytest.approx(0.52, abs=1e-3)
    assert math.isnan(crossing_time(t, s + 0.05, 0.03))  # never gets below
    assert math.isnan(crossing_time(t, s, 0.03, after_s=0.6))  # already below from there
    assert math.isnan(crossing_time(t, s, 0.03, after_s=2.0))  # nothing after
    with_nan = s.copy()
    with_nan[700] = np.nan  # an undefined sample counts as above the level
    assert crossing_time(t, with_nan, 0.03) == pytest.approx(0.701, abs=1e-9)


def test_secant_switch_from_a_config_table():
    """``[controller.p1_step] secant = false`` turns the bound off; a non-bool is refused
    with the field's name (the config loader turns that into exit 2)."""
    from experiments.config import controller_config
    assert controller_config({}).p1_step.secant is True
    assert controller_config({"p1_step": {"secant": False}}).p1_step.secant is False
    with pytest.raises(ValueError, match="secant"):
        controller_config({"p1_step": {"secant": "yes"}})


def test_secant_memory_survives_a_checkpoint():
    """The secant needs the previous engagement's (p1, s1, 1/gamma): a resumed campaign must
    have it, and a state written before it existed loads without it (no bound next time)."""
    import json

    from experiments.campaign import new_campaign, run_campaign
    from ilc.controller import LearningController

    bench, st = new_campaign(iterations=3, temperature_c=40.0, inertia_kgm2=8.4, seed=0)
    run_campaign(bench, state=st, plots=False)
    ctl = st.controller
    assert ctl._p1_secant is not None and all(math.isfinite(v) for v in ctl._p1_secant)
    p1_prev, s1_prev, inv_prev = ctl._p1_secant
    assert 1.0 <= p1_prev <= 20.0 and 0.0 < s1_prev < 1.0 and inv_prev > 0.0
    state = json.loads(json.dumps(ctl.state_dict()))
    assert LearningController.from_state_dict(state)._p1_secant == ctl._p1_secant
    del state["p1_secant"]
    assert LearningController.from_state_dict(state)._p1_secant is None


def cold_drag_speeds(t_contact, alpha_drag, alpha_peak, rise_s, seed, w_in=50.0, ts=1e-3,
                     duration=0.8):
    """Output speed in cold oil: the open clutch's drag accelerates the load from the start
    (``alpha_drag`` rad/s^2, doubling as the piston closes the gap), then the friction
    torque ramps up from contact; measured by the bench's M/T encoder model
    (:func:`encoder_readings`)."""
    t = np.arange(int(duration / ts)) * ts
    drag = alpha_drag * (1.0 + np.minimum(t, t_contact) / t_contact)
    alpha = drag + np.clip((t - t_contact) / rise_s, 0.0, 1.0) * alpha_peak
    return encoder_readings(t, alpha, w_in, seed)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize(("alpha_drag", "t_contact", "alpha_peak", "rise_s"),
                         [(4.0, 0.40, 60.0, 0.02), (6.0, 0.55, 60.0, 0.02),
                          (3.0, 0.50, 15.0, 0.08)])
def test_contact_detected_past_the_cold_oil_drag(seed, alpha_drag, t_contact, alpha_peak,
                                                 rise_s):
    """Cold oil: the drag alone brings the slip 0.03 below its start 0.1-0.3 s before the
    plates touch (a first drop the old rule took for the contact); the contact is found
    within 10 ms all the same."""
    t, w_in, w_out = cold_drag_speeds(t_contact, alpha_drag, alpha_peak, rise_s, seed)
    slip = (w_in - w_out) / w_in
    first_drop = t[np.flatnonzero(slip < 0.97)[0]]
    assert first_drop < t_contact - 0.1  # the drag's drop comes first
    assert detect_contact(t, w_in, w_out) == pytest.approx(t_contact, abs=0.010)


def test_contact_on_the_simulated_bench_in_cold_oil():
    """The default bench at 20 C and 10 C (oil 3 and 5.8 times as viscous as at 40 C): the
    drag takes the slip 0.07-0.24 below its start before the feed-forward fill reaches the
    plates; the contact the speeds give is within 15 ms of the true one."""
    from experiments.campaign import new_campaign

    for temperature_c in (20.0, 10.0):
        bench, state = new_campaign(iterations=1, temperature_c=temperature_c,
                                    inertia_kgm2=8.4, seed=1)
        ctl = state.controller
        e = bench.engage(ctl.feedforward_plan().command, ctl.sample_time_s, kind="pressure")
        m = e.measurement
        tc = e.truth.contact_time_s
        k = int(np.searchsorted(e.truth.t, tc))
        assert e.truth.slip[k] < 0.93  # the drag's share of the slip before contact
        assert detect_contact(m.t, m.speed_in_rad_s, m.speed_out_rad_s) == \
            pytest.approx(tc, abs=0.015)


def test_a_cold_heavy_campaign_converges():
    """10 C, 28.6 kg m2: with the contact found past the drag the campaign converges by
    iteration 10 within the jerk limit (before, every detected contact was 0.4-0.6 s early
    and the final jerk 960-1100 rad/s3)."""
    from experiments.campaign import converged_iteration, new_campaign, run_campaign

    bench, state = new_campaign(iterations=10, temperature_c=10.0, inertia_kgm2=28.6, seed=1)
    state = run_campaign(bench, state=state, plots=False)
    conv = converged_iteration(state.rows)
    assert conv is not None and conv <= 10
    last = state.rows[-1]
    assert float(last["max_abs_jerk"]) <= float(last["jerk_limit"])
    contact_error = [abs(float(r["t_start_s"]) - float(r["t_contact_true_s"]))
                     for r in state.rows]
    assert np.median(contact_error) < 0.02


@pytest.mark.parametrize("load_torque_nm", [50.0, 150.0])
def test_a_load_torque_to_overcome_does_not_delay_the_contact(load_torque_nm):
    """70 C, 28.6 kg m2, a constant load torque: the friction torque has to overcome it
    before the load moves, and the speeds see the contact 32-75 ms late; the piston's stop
    in the line pressure, more than STOP_LEAD_S before it, is taken instead (within 3 ms
    of the true contact)."""
    from ilc.controller import STOP_LEAD_S
    from plant import BenchConfig

    _, _, e, report, speeds = held_fill(70.0, 28.6, BenchConfig(load_torque_nm=load_torque_nm))
    assert speeds - e.truth.contact_time_s > STOP_LEAD_S
    assert report.t_start_s == pytest.approx(e.truth.contact_time_s, abs=0.003)


def test_contact_of_a_load_rolling_back_read_by_a_signed_speed():
    """A load torque at standstill rolls the load back (-6 rad/s^2) until the clutch holds
    it; a sensor that knows the direction (a quadrature encoder) reads negative speeds.
    They are the shaft's motion, not an encoder's blind time to be ramped over: the contact
    at 0.3 s is found within 5 ms (35 ms late when the negative readings were overwritten)."""
    ts, t_contact = 1e-3, 0.3
    t = np.arange(800) * ts
    alpha = np.where(t < t_contact, -6.0,
                     -6.0 + np.clip((t - t_contact) / 0.02, 0.0, 1.0) * 66.0)
    w_out = np.concatenate([[0.0], np.cumsum(alpha[:-1]) * ts])
    w_out += 0.01 * np.random.default_rng(0).standard_normal(w_out.size)
    w_out[:3] = 0.0  # nothing to read before the first edges
    assert detect_contact(t, np.full_like(t, 50.0), w_out) == pytest.approx(t_contact,
                                                                             abs=0.005)


def test_a_piston_stopped_short_of_the_plates_is_no_contact():
    """A pressure stop below the kiss point: the piston stopped short of the plates (or
    went back on its spring) and meets them only when the ramp has raised the pressure;
    the speeds' contact stands, not that stop."""
    from ilc.controller import Plan
    from ilc.speeds import condition_measurement

    bench, ctl, *_ = held_fill(40.0, 8.4)
    kiss = ctl.kiss_point_bar()
    assert 2.0 < kiss < 4.0
    # a fill that ends just short of the plates, a dip to zero (the spring pushes the
    # piston back) and a ramp from 1.2 bar: the pressure rebounds at 1.5-2 bar, a stop
    cmd = np.concatenate([np.full(13, 8.0), [5.4, 0.0], np.linspace(1.24, 12.0, 70),
                          np.full(110, 12.0)])
    e = bench.engage(cmd, 0.01, kind="pressure")
    m = e.measurement
    stop = piston_stop_time(m.t, m.pressure_bar, m.current_a, after_s=0.02)
    assert e.truth.contact_time_s - stop > 0.05  # a stop well before the plates meet
    after = (m.t >= stop + 0.005) & (m.t <= stop + 0.02)
    assert np.median(m.pressure_bar[after]) < kiss - 0.5
    plan = Plan(result=None, used=None, command=cmd)
    t = ctl._contact_time(m, condition_measurement(m), plan)
    assert t == pytest.approx(e.truth.contact_time_s, abs=0.015)
