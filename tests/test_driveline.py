"""Compliant driveline, governed input, tooth-wheel sensors, presets, random family, state."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

import plant
from plant import BenchConfig, bench_preset, make_bench, random_config
from plant import kernel as K
from plant.config import BENCH_PRESETS, driveline_mode, shaft_for_mode
from plant.interface import Bench, Engagement, Measurement, Truth
from plant.physics import kernel_parameters, mean_friction_radius_m
from plant.variation import VARIATION_SPREADS, DrivelineSpreads, random_overrides

TS = 0.001
QUIET = {"pressure_noise_bar": 0.0, "pressure_resolution_bar": 0.0}
FLAT_MU = {"friction_mu": (0.12,), "friction_mu_slip_speed_rad_s": (0.0,)}


def ramp_command(hold_s: float = 0.4) -> np.ndarray:
    """Fill pulse, hold near the kiss point, rising ramp, full current (10 ms samples)."""
    return np.concatenate([np.full(4, 1.2), np.full(16, 0.33), np.linspace(0.33, 0.9, 120),
                           np.full(int(round(hold_s / 0.01)), 1.2)])


def compliant(f_hz: float = 11.0, zeta: float = 0.1, hub: float = 1.0, load: float = 8.4,
              **overrides) -> BenchConfig:
    k, d = shaft_for_mode(f_hz, zeta, hub, load)
    return BenchConfig(inertia_kgm2=load, hub_inertia_kgm2=hub, shaft_stiffness_nm_per_rad=k,
                       shaft_damping_nms_per_rad=d, **overrides)


def damped_oscillation(t: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """Natural frequency (Hz) and damping ratio of a decaying oscillation about zero, from
    its zero crossings (damped period) and the logarithmic decrement of its extrema."""
    crossings = t[:-1][np.sign(x[:-1]) != np.sign(x[1:])]
    half_periods = np.diff(crossings)
    w_d = math.pi / np.mean(half_periods[:8])
    ext = [np.max(np.abs(x[(t >= a) & (t < b)])) for a, b in zip(crossings, crossings[1:],
                                                                 strict=False)][:8]
    delta = 2.0 * np.mean(np.log(np.array(ext[:-1]) / np.array(ext[1:])))  # per period
    zeta = delta / math.sqrt(4.0 * math.pi**2 + delta**2)
    return w_d / math.sqrt(1.0 - zeta**2) / (2.0 * math.pi), zeta


# ---- the torsional mode ----------------------------------------------------------------
@pytest.mark.parametrize("load", [8.4, 28.6])
def test_free_torsional_oscillation_after_a_torque_step_has_the_designed_mode(load):
    """Hub on a shaft to the load, held drum, a 200 N m clutch-torque step on the hub (the
    clutch slips throughout): the twist oscillates about its static value with
    f = sqrt(k (1/J_h + 1/J_L)) / 2 pi and zeta = d / (2 sqrt(k J_r))."""
    cfg = bench_preset("transmission", inertia_kgm2=load, input_inertia_kgm2=math.inf,
                       load_damping_nms_per_rad=0.0, **FLAT_MU)
    f_design, zeta_design = driveline_mode(cfg)
    p = kernel_parameters(cfg)
    s = K.initial_state(p)
    mux, muy = np.array(cfg.friction_mu_slip_speed_rad_s), np.array(cfg.friction_mu)
    torque = 200.0
    fn = torque / (cfg.friction_mu[0] * p[K.P_NRM])
    h = p[K.P_H]
    n = 6000
    twist = np.empty(n)
    for i in range(n):
        K._driveline(s, p, mux, muy, fn, cfg.piston_gap_m, h)
        twist[i] = s[K.S_PHI]
    assert s[K.S_STUCK] == 0.0 and s[K.S_WHUB] < cfg.input_speed_rad_s  # still slipping
    jh, jl, k = cfg.hub_inertia_kgm2, cfg.inertia_kgm2, cfg.shaft_stiffness_nm_per_rad
    static = torque / jh / (k * (1.0 / jh + 1.0 / jl))  # twist that accelerates the load
    f_hz, zeta = damped_oscillation((np.arange(n) + 1) * h, twist - static)
    assert f_hz == pytest.approx(f_design, rel=0.01)
    assert zeta == pytest.approx(zeta_design, rel=0.02)
    # the trapezoidal rule conserves momentum: J_h w_h + J_L w_L = T t
    assert jh * s[K.S_WHUB] + jl * s[K.S_WOUT] == pytest.approx(torque * n * h, rel=1e-9)


def test_transmission_preset_mode_at_both_inertias():
    f8, z8 = driveline_mode(bench_preset("transmission"))
    f28, z28 = driveline_mode(bench_preset("transmission", inertia_kgm2=28.6))
    assert f8 == pytest.approx(11.0, rel=1e-3) and z8 == pytest.approx(0.10, rel=1e-3)
    assert 10.0 < f28 < 11.0 and 0.09 < z28 < 0.10
    assert driveline_mode(BenchConfig()) == (math.inf, 0.0)


def test_shaft_design_formulas_by_hand():
    k, d = shaft_for_mode(11.0, 0.1, 1.0, 8.4)
    j_r = 8.4 / 9.4
    assert k == pytest.approx((2 * math.pi * 11.0) ** 2 * j_r)
    assert math.sqrt(k * (1 / 1.0 + 1 / 8.4)) / (2 * math.pi) == pytest.approx(11.0)
    assert d / (2 * math.sqrt(k * j_r)) == pytest.approx(0.1)


def test_after_lock_up_the_load_swings_against_the_held_hub_and_settles_at_input_speed():
    """Input held, no load torque or loss: after lock-up the hub is held with the drum and
    the load oscillates on the shaft at sqrt(k / J_L) until it turns at the input speed."""
    cfg = compliant(zeta=0.2, load_damping_nms_per_rad=0.0, load_torque_nm=0.0, **QUIET)
    tr = make_bench(cfg).engage(ramp_command(hold_s=3.0), 0.01, kind="current").truth
    after = tr.t > tr.lockup_time_s
    w_in = cfg.input_speed_rad_s
    assert np.all(tr.speed_hub_rad_s[after] == w_in) and np.all(tr.slip[after] == 0.0)
    t, x = tr.t[after], tr.speed_out_rad_s[after] - w_in
    f_hz, zeta = damped_oscillation(t, x)
    k, d, jl = cfg.shaft_stiffness_nm_per_rad, cfg.shaft_damping_nms_per_rad, cfg.inertia_kgm2
    assert f_hz == pytest.approx(math.sqrt(k / jl) / (2 * math.pi), rel=0.01)
    assert zeta == pytest.approx(d / (2 * math.sqrt(k * jl)), rel=0.05)
    swing = np.abs(x[t < t[0] + 0.3]).max()
    assert swing > 1.0  # the shaft's twist is released at lock-up ...
    assert np.abs(x[t > t[-1] - 0.3]).max() < 0.02 * swing  # ... and the load settles


def test_compliant_path_tends_to_the_rigid_one_as_the_shaft_stiffens():
    cmd = ramp_command()
    rigid = make_bench(hub_inertia_kgm2=0.5, **QUIET).engage(cmd, 0.01, kind="current").truth
    errors = []
    for f_hz in (300.0, 1000.0):
        k, d = shaft_for_mode(f_hz, 0.7, 0.5, 8.4)
        tr = make_bench(hub_inertia_kgm2=0.5, shaft_stiffness_nm_per_rad=k,
                        shaft_damping_nms_per_rad=d, **QUIET).engage(cmd, 0.01,
                                                                     kind="current").truth
        errors.append(np.abs(tr.speed_out_rad_s - rigid.speed_out_rad_s).max())
        assert tr.lockup_time_s == pytest.approx(rigid.lockup_time_s, abs=1e-4)
        assert np.abs(tr.slip - rigid.slip).max() < 1e-3
    assert errors[1] < 0.1 and errors[1] < 0.5 * errors[0]


def test_rigid_shaft_with_a_hub_lumps_hub_and_load():
    cmd = ramp_command()
    a = make_bench(hub_inertia_kgm2=1.0, inertia_kgm2=7.4).engage(cmd, 0.01, kind="current")
    b = make_bench(inertia_kgm2=8.4).engage(cmd, 0.01, kind="current")
    np.testing.assert_allclose(a.truth.speed_out_rad_s, b.truth.speed_out_rad_s, atol=1e-9)
    np.testing.assert_array_equal(a.truth.speed_hub_rad_s, a.truth.speed_out_rad_s)
    # the shaft carries what accelerates the load alone (7.4 of 8.4 kg m2) while slipping
    slipping = (a.truth.t > a.truth.contact_time_s) & (a.truth.t < a.truth.lockup_time_s)
    ratio = a.truth.shaft_torque_nm[slipping] / a.truth.torque_nm[slipping]
    np.testing.assert_allclose(ratio, 7.4 / 8.4, rtol=2e-3)


def test_huge_governed_input_inertia_behaves_like_a_held_input():
    cmd = ramp_command()
    held = make_bench(**QUIET).engage(cmd, 0.01, kind="current").truth
    gov = make_bench(input_inertia_kgm2=1e6, **QUIET).engage(cmd, 0.01, kind="current").truth
    assert np.abs(gov.speed_in_rad_s - 50.0).max() < 1e-4
    assert np.abs(gov.speed_out_rad_s - held.speed_out_rad_s).max() < 1e-3
    assert gov.lockup_time_s == pytest.approx(held.lockup_time_s, abs=1e-6)


# ---- governed input --------------------------------------------------------------------
def test_governed_input_droops_when_the_clutch_grabs_and_recovers():
    cfg = bench_preset("transmission", inertia_kgm2=28.6, governor_torque_max_nm=1500.0)
    tr = make_bench(cfg).engage(ramp_command(hold_s=2.0), 0.01, kind="current").truth
    w_in, w_ref = tr.speed_in_rad_s, cfg.input_speed_rad_s
    slipping = (tr.t > tr.contact_time_s) & (tr.t < tr.lockup_time_s)
    assert w_in[tr.t < tr.contact_time_s].min() > w_ref - 0.05  # at rest on the drag
    assert w_in[slipping].min() < 0.9 * w_ref  # the clutch pulls the engine down ...
    assert abs(w_in[-1] - w_ref) < 0.01 * w_ref  # ... and the governor brings it back
    # it delivers at most its limit, and hits it here (28.6 kg m2 takes ~1.7 kN m)
    assert np.abs(tr.input_torque_nm).max() <= cfg.governor_torque_max_nm + 1e-9
    assert np.abs(tr.input_torque_nm).max() == pytest.approx(cfg.governor_torque_max_nm)
    # stuck: drum and hub turn together; the shaft then drives the load
    after = tr.t > tr.lockup_time_s
    np.testing.assert_array_equal(tr.speed_in_rad_s[after], tr.speed_hub_rad_s[after])
    assert np.all(tr.slip[after] == 0.0)


def test_momentum_balance_of_the_governed_compliant_driveline():
    """d/dt (J_in w_in + J_h w_h + J_L w_L) = T_input - T_load - c_L w_L, all engagement."""
    cfg = bench_preset("transmission", load_torque_nm=30.0, **QUIET)
    tr = make_bench(cfg).engage(ramp_command(), 0.01, kind="current").truth
    momentum = (cfg.input_inertia_kgm2 * tr.speed_in_rad_s
                + cfg.hub_inertia_kgm2 * tr.speed_hub_rad_s + cfg.inertia_kgm2 * tr.speed_out_rad_s)
    net = (tr.input_torque_nm - cfg.load_torque_nm
           - cfg.load_damping_nms_per_rad * tr.speed_out_rad_s)
    impulse = np.concatenate([[0.0], np.cumsum(0.5 * (net[1:] + net[:-1])) * TS])
    scale = cfg.inertia_kgm2 * cfg.input_speed_rad_s
    assert np.abs(momentum - momentum[0] - impulse).max() < 1e-3 * scale


def test_clutch_stays_stuck_while_the_torque_is_within_capacity():
    """Lock-up with a compliant shaft: the clutch carries the oscillating shaft torque
    without slipping, since it stays below the static capacity."""
    cfg = bench_preset("transmission", **QUIET)
    tr = make_bench(cfg).engage(ramp_command(hold_s=1.0), 0.01, kind="current").truth
    after = tr.t > tr.lockup_time_s + 0.001
    r_m = mean_friction_radius_m(cfg.friction_radius_outer_m, cfg.friction_radius_inner_m)
    cap = (cfg.static_friction_peak * cfg.friction_mu[0] * cfg.friction_surfaces * r_m
           * tr.normal_force_n)
    assert np.all(tr.slip[after] == 0.0)
    assert np.all(np.abs(tr.torque_nm[after]) <= cap[after])
    assert np.ptp(tr.shaft_torque_nm[after]) > 50.0  # the shaft torque does swing


def test_break_away_when_the_pressure_drops_below_what_the_shaft_needs():
    """Lock up, then drop the current: the clutch slips again when the capacity falls under
    the torque it carries (here the load torque)."""
    cfg = compliant(load_torque_nm=200.0, **QUIET)
    ramp = ramp_command(hold_s=0.3)
    cmd = np.concatenate([ramp, np.full(60, 0.16)])
    tr = make_bench(cfg).engage(cmd, 0.01, kind="current").truth
    assert np.isfinite(tr.lockup_time_s)
    held = (tr.t > tr.lockup_time_s + 0.01) & (tr.t < ramp.size * 0.01)
    assert held.sum() > 50 and np.all(tr.slip[held] == 0.0)  # locked before the drop
    late = tr.t > 1.9
    assert np.all(tr.slip[late] > 0.0)


# ---- tooth-wheel sensors -----------------------------------------------------------------
def test_tooth_wheel_reads_zero_until_two_edges_then_the_speed():
    """A 60-tooth wheel accelerating from rest at 50 rad/s^2 (exact edges, no errors)."""
    pitch = 2 * math.pi / 60
    ts, n_before = 1e-3, 3
    t = (np.arange(n_before + 400) - n_before) * ts
    alpha = 50.0
    theta = np.where(t > 0, 0.5 * alpha * t**2, 0.0) + 1e-9
    w = K.tooth_wheel_period(theta, n_before, ts, pitch, np.zeros(60), 1e-9, 1.0)
    t0 = t[n_before:]
    t_edges = np.sqrt(2 * pitch * np.arange(1, 200) / alpha)  # edge c at c pitches
    assert np.all(w[t0 < t_edges[1]] == 0.0)
    assert np.all(w[t0 >= t_edges[1] + 1e-9] > 0.0)
    # then the pitch over the last period: the speed at the middle of that period
    k = np.searchsorted(t0, 0.3)
    last = t_edges[t_edges <= t0[k]][-2:]
    assert w[k] == pytest.approx(pitch / (last[1] - last[0]), rel=1e-4)
    assert w[k] == pytest.approx(alpha * last.mean(), rel=1e-3)


def test_tooth_wheel_holds_the_last_period_then_falls_to_zero():
    pitch = 2 * math.pi / 60
    ts = 1e-3
    t = np.arange(600) * ts
    theta = np.minimum(10.0 * t, 10.0 * 0.2) + 1e-9  # 10 rad/s, stops dead at 0.2 s
    timeout = pitch / 2.0
    w = K.tooth_wheel_period(theta, 0, ts, pitch, np.zeros(60), 1e-6, timeout)
    last_edge = np.floor(2.0 / pitch) * pitch / 10.0
    assert w[int(0.15 / ts)] == pytest.approx(10.0, rel=1e-3)
    hold = (t > last_edge) & (t <= last_edge + timeout - ts)
    np.testing.assert_allclose(w[hold], 10.0, rtol=1e-3)  # held
    assert np.all(w[t > last_edge + timeout + ts] == 0.0)  # below 2 rad/s: zero


def test_tooth_wheel_bench_sensors():
    cfg = BenchConfig(speed_sensor="tooth_wheel", tooth_wheel_teeth=60)
    e = make_bench(cfg, seed=4).engage(ramp_command(), 0.01, kind="current")
    m, tr = e.measurement, e.truth
    sigma = cfg.tooth_wheel_edge_error_pitches
    # the drum turns at 50 rad/s: an edge every 2.09 ms (477 a second; a few successive
    # periods are equal to the timer tick), each reading within the pitch error
    pitch = 2 * math.pi / 60
    assert np.median(pitch / m.speed_in_rad_s) == pytest.approx(2.094e-3, rel=1e-3)
    changes = np.count_nonzero(np.diff(m.speed_in_rad_s[:1000]))
    assert 430 <= changes <= 478
    rel = m.speed_in_rad_s / 50.0 - 1.0
    assert np.all(m.speed_in_rad_s > 0.0)  # the drum turned before t = 0
    assert np.abs(rel).max() < 5 * math.sqrt(2) * sigma + 1e-3
    assert 0.5 * math.sqrt(2) * sigma < np.std(rel) < 1.5 * math.sqrt(2) * sigma
    # the hub starts from rest: zero until two edges have passed
    hub_angle = np.concatenate([[0.0], np.cumsum(0.5 * (tr.speed_hub_rad_s[1:]
                                                        + tr.speed_hub_rad_s[:-1])) * TS])
    first = np.flatnonzero(m.speed_out_rad_s > 0)[0]
    assert hub_angle[first] > 0.9 * pitch
    assert np.all(m.speed_out_rad_s[hub_angle < 0.9 * pitch] == 0.0)
    # moving, the hub reads its speed within the pitch error and the period's lag (the
    # reading is the mean speed over the last period, held up to one period and a sample)
    fast = (tr.speed_hub_rad_s > 10) & (tr.t < tr.lockup_time_s)
    w_hub = tr.speed_hub_rad_s[fast]
    lag = np.abs(tr.accel_out_rad_s2[fast]) * (1.5 * pitch / w_hub + TS)
    err = np.abs(m.speed_out_rad_s[fast] - w_hub)
    assert np.all(err < lag + 4 * math.sqrt(2) * sigma * w_hub + 0.01)
    # no NaN anywhere; the measured slip is defined once the drum reads
    assert np.all(np.isfinite(m.slip))


def test_tooth_wheel_errors_are_fixed_per_bench_and_phase_random_per_engagement():
    cfg = BenchConfig(speed_sensor="tooth_wheel")
    a = make_bench(cfg, seed=2)
    b = make_bench(cfg, seed=2)
    cmd = np.full(50, 0.0)
    ea, eb = a.engage(cmd, 0.01, kind="current"), b.engage(cmd, 0.01, kind="current")
    np.testing.assert_array_equal(ea.measurement.speed_in_rad_s, eb.measurement.speed_in_rad_s)
    # the same wheel: the set of tooth readings repeats, in another order (a new phase)
    again = a.engage(cmd, 0.01, kind="current").measurement.speed_in_rad_s
    assert not np.array_equal(again, ea.measurement.speed_in_rad_s)
    assert np.std(again / 50 - 1) == pytest.approx(np.std(ea.measurement.speed_in_rad_s / 50 - 1),
                                                   rel=0.2)


def test_encoders_stay_the_default():
    e = make_bench().engage(ramp_command(), 0.01, kind="current")
    assert BenchConfig().speed_sensor == "encoder"
    assert np.all(e.measurement.speed_out_rad_s[:5] == 0.0)
    np.testing.assert_array_equal(e.truth.speed_hub_rad_s, e.truth.speed_out_rad_s)
    np.testing.assert_array_equal(e.truth.speed_in_rad_s, 50.0)


# ---- configuration -----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("overrides", "field"),
    [({"hub_inertia_kgm2": -1.0}, "hub_inertia_kgm2"),
     ({"input_inertia_kgm2": -2.0}, "input_inertia_kgm2"),
     ({"input_inertia_kgm2": 0.0}, "input_inertia_kgm2"),
     ({"input_inertia_kgm2": -math.inf}, "input_inertia_kgm2"),
     ({"shaft_stiffness_nm_per_rad": 0.0, "hub_inertia_kgm2": 1.0}, "shaft_stiffness"),
     ({"shaft_stiffness_nm_per_rad": -5.0, "hub_inertia_kgm2": 1.0}, "shaft_stiffness"),
     ({"shaft_stiffness_nm_per_rad": math.nan}, "shaft_stiffness"),
     ({"shaft_stiffness_nm_per_rad": 4000.0}, "hub_inertia_kgm2"),
     ({"shaft_damping_nms_per_rad": -1.0}, "shaft_damping_nms_per_rad"),
     ({"shaft_damping_nms_per_rad": math.inf}, "shaft_damping_nms_per_rad"),
     ({"governor_torque_max_nm": 0.0}, "governor_torque_max_nm"),
     ({"governor_bandwidth_hz": -1.0}, "governor_bandwidth_hz"),
     ({"speed_sensor": "hall"}, "speed_sensor"),
     ({"speed_sensor": 1}, "speed_sensor"),
     ({"tooth_wheel_teeth": 10}, "tooth_wheel_teeth"),
     ({"tooth_wheel_teeth": 500}, "tooth_wheel_teeth"),
     ({"tooth_wheel_teeth": 60.5}, "tooth_wheel_teeth"),
     ({"tooth_wheel_edge_error_pitches": -0.01}, "tooth_wheel_edge_error_pitches"),
     ({"tooth_wheel_edge_error_pitches": 0.5}, "tooth_wheel_edge_error_pitches"),
     ({"tooth_wheel_min_speed_rad_s": 0.0}, "tooth_wheel_min_speed_rad_s")])
def test_bad_driveline_config_names_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        BenchConfig(**overrides)


def test_driveline_fields_are_documented_and_load_from_toml(tmp_path):
    names = ["hub_inertia_kgm2", "shaft_stiffness_nm_per_rad", "shaft_damping_nms_per_rad",
             "input_inertia_kgm2", "governor_torque_max_nm", "governor_bandwidth_hz",
             "governor_damping_ratio", "speed_sensor", "tooth_wheel_teeth",
             "tooth_wheel_edge_error_pitches", "tooth_wheel_timer_hz",
             "tooth_wheel_min_speed_rad_s"]
    fields = {f.name: f for f in dataclasses.fields(BenchConfig)}
    table = plant.parameter_table()
    for name in names:
        meta = fields[name].metadata
        assert meta["unit"] and meta["source"] and meta["doc"], name
        assert f"`{name}`" in table
    path = tmp_path / "bench.toml"
    path.write_text('[bench]\nshaft_stiffness_nm_per_rad = 4000.0\nhub_inertia_kgm2 = 1.0\n'
                    'input_inertia_kgm2 = inf\nspeed_sensor = "tooth_wheel"\n'
                    'tooth_wheel_teeth = 48\n')
    cfg = BenchConfig.from_toml(path)
    assert cfg.input_inertia_kgm2 == math.inf and cfg.tooth_wheel_teeth == 48
    assert cfg.speed_sensor == "tooth_wheel"


def test_presets():
    assert "bench_preset" in plant.__all__ and "BENCH_PRESETS" in plant.__all__
    assert bench_preset("default") == BenchConfig()
    tr = bench_preset("transmission")
    assert tr.speed_sensor == "tooth_wheel" and tr.tooth_wheel_teeth == 60
    assert math.isfinite(tr.input_inertia_kgm2) and math.isfinite(tr.shaft_stiffness_nm_per_rad)
    assert bench_preset("transmission", inertia_kgm2=28.6).inertia_kgm2 == 28.6
    assert set(BENCH_PRESETS) >= {"default", "transmission"}
    with pytest.raises(ValueError, match="default, transmission"):
        bench_preset("truck")
    with pytest.raises(ValueError, match="no_such_field"):
        bench_preset("transmission", no_such_field=1.0)


# ---- the random family -----------------------------------------------------------------
def test_random_family_is_at_least_half_compliant_with_tooth_wheels():
    plants = [random_config(s) for s in range(100)]
    soft = [c for c in plants if math.isfinite(c.shaft_stiffness_nm_per_rad)]
    assert len(soft) >= 50
    assert all(c.speed_sensor == "tooth_wheel" for c in soft)
    assert all(c.speed_sensor == "encoder" for c in plants if c not in soft)
    for c in soft:
        f_hz, zeta = driveline_mode(c)
        assert 5.0 <= f_hz <= 20.0 and 0.05 <= zeta <= 0.2
        assert 30 <= c.tooth_wheel_teeth <= 120 and isinstance(c.tooth_wheel_teeth, int)
        assert 0.5 <= c.hub_inertia_kgm2 <= 2.0
    governed = [c for c in plants if math.isfinite(c.input_inertia_kgm2)]
    assert 30 <= len(governed) <= 70
    assert 0 < len([c for c in governed if c in soft]) < len(soft)  # drawn independently


def test_random_family_is_reproducible_and_keeps_the_base():
    assert random_config(17) == random_config(17)
    assert random_config(17) != random_config(18)
    hot = BenchConfig(temperature_c=70.0, inertia_kgm2=28.6)
    for s in range(10):
        c = random_config(s, base=hot)
        assert (c.temperature_c, c.inertia_kgm2) == (70.0, 28.6)
        if math.isfinite(c.shaft_stiffness_nm_per_rad):
            assert 5.0 <= driveline_mode(c)[0] <= 20.0  # designed at the base's inertia
    # the overrides reproduce the plant; the old dict gives the old, rigid family
    assert BenchConfig().replace(**random_overrides(3)) == random_config(3)
    old = [random_config(s, spreads=VARIATION_SPREADS) for s in range(20)]
    assert all(c.shaft_stiffness_nm_per_rad == math.inf and c.speed_sensor == "encoder"
               for c in old)
    assert set(random_overrides(3, spreads=VARIATION_SPREADS)) == set(VARIATION_SPREADS)
    # a custom driveline spread: all compliant
    spreads = {**VARIATION_SPREADS, "driveline": DrivelineSpreads(compliant_probability=1.0)}
    assert all(random_config(s, spreads=spreads).speed_sensor == "tooth_wheel"
               for s in range(10))
    with pytest.raises(ValueError, match="compliant_probability"):
        DrivelineSpreads(compliant_probability=1.5)
    with pytest.raises(ValueError, match="driveline"):
        random_config(0, spreads={"driveline": {"compliant_probability": 1.0}})


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_plants_engage(seed):
    """Every kind of random plant runs an engagement and locks up."""
    cfg = random_config(seed)
    e = make_bench(cfg, seed=seed).engage(ramp_command(hold_s=1.0), 0.01, kind="current")
    assert np.isfinite(e.truth.lockup_time_s)
    for f in dataclasses.fields(Measurement):
        assert np.all(np.isfinite(getattr(e.measurement, f.name))), f.name


# ---- resume --------------------------------------------------------------------------------
def test_get_state_set_state_resumes_the_noise_exactly():
    cmd = ramp_command()
    for cfg in (BenchConfig(), bench_preset("transmission")):
        straight = make_bench(cfg, seed=9)
        straight.engage(cmd, 0.01, kind="current")
        state = json.loads(json.dumps(straight.get_state()))
        expected = straight.engage(cmd, 0.01, kind="current")
        resumed = make_bench(cfg, seed=9)
        resumed.set_state(state)
        got = resumed.engage(cmd, 0.01, kind="current")
        for f in dataclasses.fields(Measurement):
            np.testing.assert_array_equal(getattr(got.measurement, f.name),
                                          getattr(expected.measurement, f.name))


def test_get_state_is_a_copy_and_set_state_checks_its_input():
    bench = make_bench(seed=1)
    state = bench.get_state()
    state["noise_rng"]["state"]["state"] = 0
    assert bench.get_state()["noise_rng"]["state"]["state"] != 0
    raw = np.random.default_rng(5).bit_generator.state
    bench.set_state(raw)  # a bare bit-generator state is accepted
    assert bench.get_state()["noise_rng"] == raw
    for bad in (None, {}, {"noise_rng": {"bit_generator": "MT19937"}}, {"noise_rng": 3}):
        with pytest.raises(ValueError):
            bench.set_state(bad)


def test_a_bench_without_state_methods_is_still_a_bench():
    class Minimal:
        sample_time = 0.001

        def engage(self, command, command_sample_time, *, kind):
            n = int(round(len(command) * command_sample_time / self.sample_time))
            z = np.zeros(n)
            t = np.arange(n) * self.sample_time
            return Engagement(np.asarray(command), command_sample_time, kind,
                              Measurement(t, z, z, z + 50.0, z, z + 40.0))

    assert isinstance(Minimal(), Bench)
    assert isinstance(make_bench(), Bench)
    e = Minimal().engage(np.zeros(10), 0.01, kind="current")
    assert e.measurement.t.size == 100 and e.truth is None
    # Truth built without the new fields still works (they default to None)
    tr = Truth(*(np.zeros(3) for _ in range(9)), math.nan, math.nan)
    assert tr.speed_hub_rad_s is None and tr.shaft_torque_nm is None
