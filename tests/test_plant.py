"""Physics of the simulated bench, checked against hand calculations."""

import dataclasses

import numpy as np
import pytest

from plant import BenchConfig, make_bench, random_config
from plant.interface import Bench, Measurement
from plant.physics import dynamic_viscosity_pa_s, kinematic_viscosity_mm2_s, mean_friction_radius_m

TS = 0.001
QUIET = {"pressure_noise_bar": 0.0, "pressure_resolution_bar": 0.0}


def fill_then(seq_a, fill_a=0.5, fill_s=1.0):
    """Fill the clutch (piston on the plates) before applying a current sequence."""
    return np.concatenate([np.full(int(fill_s / TS), fill_a), seq_a])


def ramp_command(dt=0.01):
    """Fill pulse, hold near the kiss point, rising ramp, full current: ~1.8 s."""
    return np.concatenate([np.full(4, 1.2), np.full(16, 0.33), np.linspace(0.33, 0.9, 120),
                           np.full(40, 1.2)])


@pytest.fixture(scope="module")
def ramp_40():
    return make_bench(seed=1).engage(ramp_command(), 0.01, kind="current")


def branch_pressures(width_bar):
    bench = make_bench(valve_hysteresis_width_bar=width_bar, **QUIET)
    up = np.linspace(0.3, 1.2, 20000)
    e = bench.engage(fill_then(np.concatenate([up, up[::-1]])), TS, kind="current")
    p = e.truth.pressure_bar[1000:]
    return up, p[:20000], p[20000:][::-1]


@pytest.mark.parametrize("width", [0.3, 0.5])
def test_quasi_static_map_is_monotone_with_configured_hysteresis(width):
    current, rising, falling = branch_pressures(width)
    inner = (current > 0.35) & (current < 1.15)
    # both branches rise with current (a slow 9 s ramp: quasi-static)
    assert np.all(np.diff(rising[inner]) > -1e-3)
    assert np.all(np.diff(falling[inner]) > -1e-3)
    # the rising branch lies below the falling one by the configured width
    gap = falling[inner] - rising[inner]
    assert np.median(gap) == pytest.approx(width, rel=0.10)
    assert gap.min() > 0.8 * width and gap.max() < 1.25 * width
    # the pressure span covers the valve range of 0-20 bar
    assert rising[np.argmin(abs(current - 1.15))] > 16.0


def test_current_reversal_inside_the_range_gives_an_inner_loop():
    bench = make_bench(**QUIET)
    seq = np.concatenate([np.linspace(0.3, 0.8, 5000), np.linspace(0.8, 0.6, 2000),
                          np.linspace(0.6, 1.0, 4000)])
    p = bench.engage(fill_then(seq), TS, kind="current").truth.pressure_bar[1000:]
    current, rising, falling = branch_pressures(0.4)
    p_rise = np.interp(seq, current, rising)
    p_fall = np.interp(seq, current, falling)
    down = slice(5000, 7000)
    # after the reversal the pressure leaves the rising branch, stays inside the main loop
    assert np.all(p[down] <= p_fall[down] + 0.03)
    assert np.all(p[down] >= p_rise[down] - 0.03)
    # right after the reversal the spool sticks: the pressure holds while the current falls
    assert abs(p[5200] - p[4999]) < 0.2 and seq[4999] - seq[5200] > 0.015
    # by the end of the inner descent it has reached the falling branch
    assert p[6999] == pytest.approx(p_fall[6999], abs=0.05)
    # rising again it returns onto the rising main branch (wiping out the inner loop)
    assert p[-1] == pytest.approx(p_rise[-1], abs=0.05)


def test_dead_zone_no_pressure_below_130_ma():
    bench = make_bench(**QUIET)
    up = np.linspace(0.0, 0.3, 6000)
    e = bench.engage(up, TS, kind="current")
    p = e.truth.pressure_bar
    assert p[up < 0.13].max() < 0.02
    first = up[np.flatnonzero(p > 0.05)[0]]
    assert 0.13 <= first <= 0.17
    assert p[-1] > 1.0


def test_only_drag_before_contact_and_n_mu_r_f_after(ramp_40):
    cfg = BenchConfig()
    tr = ramp_40.truth
    before = tr.t < tr.contact_time_s
    assert np.all(tr.normal_force_n[before] == 0.0)
    # drag: Newtonian shear of the oil films, small against the slip torque
    mu_oil = dynamic_viscosity_pa_s(cfg)
    dw = cfg.input_speed_rad_s * tr.slip
    film = (cfg.piston_gap_m - tr.piston_position_m) / cfg.friction_surfaces + cfg.drag_film_min_m
    ro, ri = cfg.friction_radius_outer_m, cfg.friction_radius_inner_m
    drag = cfg.friction_surfaces * np.pi * mu_oil * (ro**4 - ri**4) / 2 * dw / film
    # (the kernel evaluates the torque at the start of its last 0.1 ms sub-step: rtol 2e-4)
    np.testing.assert_allclose(tr.torque_nm[before][1:], drag[before][1:], rtol=2e-4)
    assert tr.torque_nm[before].max() < 0.1 * tr.torque_nm.max()
    # after contact, while slipping: T = n mu(slip speed) R_m F_n, by hand
    slipping = (tr.t > tr.contact_time_s + 0.01) & (tr.t < tr.lockup_time_s - 0.01)
    mu = np.interp(dw[slipping], cfg.friction_mu_slip_speed_rad_s, cfg.friction_mu)
    r_m = mean_friction_radius_m(ro, ri)
    expected = cfg.friction_surfaces * mu * r_m * tr.normal_force_n[slipping]
    np.testing.assert_allclose(tr.torque_nm[slipping], expected, rtol=1e-3)
    assert expected.max() > 500.0


def test_lock_up_is_reached_and_held_without_chattering(ramp_40):
    tr = ramp_40.truth
    assert 0.5 < tr.lockup_time_s < 1.5
    after = tr.t > tr.lockup_time_s
    assert np.all(tr.slip[after] == 0.0)
    assert np.all(tr.accel_out_rad_s2[after] == 0.0)
    cfg = BenchConfig()
    hold = cfg.load_torque_nm + cfg.load_damping_nms_per_rad * cfg.input_speed_rad_s
    np.testing.assert_allclose(tr.torque_nm[after], hold)


def test_momentum_balance_of_the_output_shaft(ramp_40):
    """J w_out(t) equals the integral of the net torque (the integrator conserves momentum)."""
    cfg = BenchConfig()
    tr = ramp_40.truth
    k = np.searchsorted(tr.t, tr.lockup_time_s) - 5
    net = tr.torque_nm - cfg.load_torque_nm - cfg.load_damping_nms_per_rad * tr.speed_out_rad_s
    impulse = np.sum(0.5 * (net[1:k] + net[:k - 1])) * TS
    assert cfg.inertia_kgm2 * tr.speed_out_rad_s[k - 1] == pytest.approx(impulse, rel=5e-3)


def test_filling_is_slower_in_cold_oil():
    """A 0.5 A (~6 bar) fill: the laminar feed passage is ~3x more resistive at 40 C (the
    turbulent rotary feed and the valve's own flow limit do not depend on viscosity)."""
    cmd = np.full(100, 0.5)
    t40 = make_bench(temperature_c=40.0).engage(cmd, 0.01, kind="current").truth.contact_time_s
    t70 = make_bench(temperature_c=70.0).engage(cmd, 0.01, kind="current").truth.contact_time_s
    assert t40 > 1.2 * t70
    # Walther: the oil is about three times thinner at 70 C than at 40 C
    nu40 = kinematic_viscosity_mm2_s(40.0, 46.0, 6.8)
    nu70 = kinematic_viscosity_mm2_s(70.0, 46.0, 6.8)
    assert nu40 == pytest.approx(46.0, rel=1e-9)
    assert 2.5 < nu40 / nu70 < 3.5


def test_heavier_inertia_synchronises_later():
    cmd = ramp_command()
    light = make_bench(inertia_kgm2=8.4).engage(cmd, 0.01, kind="current").truth
    heavy = make_bench(inertia_kgm2=28.6).engage(cmd, 0.01, kind="current").truth
    assert light.contact_time_s == pytest.approx(heavy.contact_time_s, abs=1e-3)
    assert heavy.lockup_time_s > light.lockup_time_s + 0.3


def test_events_are_located_within_the_step():
    tr = make_bench(**QUIET).engage(ramp_command(), 0.01, kind="current").truth
    h = TS / BenchConfig().substeps_per_sample
    # contact and lock-up are not quantised to sub-steps
    assert abs(tr.contact_time_s / h - round(tr.contact_time_s / h)) > 1e-6
    assert abs(tr.lockup_time_s / h - round(tr.lockup_time_s / h)) > 1e-6


def test_integrator_converges_with_smaller_steps():
    """Backward Euler is first order: the default 0.1 ms step is within ~1 % of the limit."""
    cmd = ramp_command()
    runs = {n: make_bench(substeps_per_sample=n, **QUIET).engage(cmd, 0.01, kind="current").truth
            for n in (10, 20, 200)}
    ref = runs[200]
    err10 = abs(runs[10].contact_time_s - ref.contact_time_s)
    err20 = abs(runs[20].contact_time_s - ref.contact_time_s)
    assert err10 < 0.015 * ref.contact_time_s
    assert err20 < 0.6 * err10  # the error shrinks with the step (first order: ~1/2)
    assert runs[10].lockup_time_s == pytest.approx(ref.lockup_time_s, rel=5e-3)
    assert np.mean(np.abs(runs[10].slip - ref.slip)) < 3e-3


def test_sensors_show_no_piston_and_realistic_noise(ramp_40):
    names = {f.name for f in dataclasses.fields(Measurement)}
    assert not any("piston" in n or "torque" in n for n in names)
    m, tr = ramp_40.measurement, ramp_40.truth
    assert np.allclose(np.diff(m.t), TS)
    noise = m.pressure_bar[-300:] - tr.pressure_bar[-300:]
    assert 0.01 < np.std(noise) < 0.03
    # M/T encoders: the speed is the mean over the counting window (4 ms), from edge times;
    # line errors of 0.05 count and the 1 MHz timer leave a few hundredths of a rad/s
    cfg = BenchConfig()
    w = int(round(cfg.speed_window_s / TS))
    win_mean = np.convolve(tr.speed_out_rad_s, np.ones(w) / w)[: tr.t.size]
    moving = (tr.speed_out_rad_s > 5.0) & (tr.t < tr.lockup_time_s - 0.02)
    err = m.speed_out_rad_s[moving] - win_mean[moving]
    assert np.std(err) < 0.1 and abs(np.mean(err)) < 0.05
    assert abs(np.mean(m.speed_in_rad_s) - cfg.input_speed_rad_s) < 0.01
    assert 0.0 < np.std(m.speed_in_rad_s) < 0.1
    assert np.all(m.speed_out_rad_s[:5] == 0.0)  # a standing shaft gives no edges


def test_same_seed_same_traces_new_seed_new_noise():
    cmd = ramp_command()
    a = make_bench(seed=7).engage(cmd, 0.01, kind="current").measurement
    b = make_bench(seed=7).engage(cmd, 0.01, kind="current").measurement
    c = make_bench(seed=8).engage(cmd, 0.01, kind="current").measurement
    for f in dataclasses.fields(Measurement):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))
    assert not np.array_equal(a.pressure_bar, c.pressure_bar)


def test_bench_satisfies_the_protocol():
    assert isinstance(make_bench(), Bench)


@pytest.mark.parametrize(
    ("overrides", "field"),
    [({"inertia_kgm2": -1.0}, "inertia_kgm2"), ({"temperature_c": float("nan")}, "temperature_c"),
     ({"piston_gap_m": 0.0}, "piston_gap_m"), ({"no_such_field": 1.0}, "no_such_field"),
     ({"friction_surfaces": 2.5}, "friction_surfaces")])
def test_bad_config_names_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        make_bench(**overrides)


@pytest.mark.parametrize(
    ("command", "kind", "match"),
    [([0.5, float("nan")], "current", "NaN"), ([0.5, 1.5], "current", "out of range"),
     ([-0.1], "current", "out of range"), ([0.5], "torque", "kind"),
     ([5.0], "pressure", "pressure_loop")])
def test_bad_command_raises(command, kind, match):
    with pytest.raises(ValueError, match=match):
        make_bench().engage(np.array(command), 0.01, kind=kind)


def test_config_from_toml(tmp_path):
    path = tmp_path / "bench.toml"
    path.write_text("[bench]\ntemperature_c = 70.0\nfriction_mu = [0.1, 0.12]\n"
                    "friction_mu_slip_speed_rad_s = [0.0, 50.0]\n")
    cfg = BenchConfig.from_toml(path)
    assert cfg.temperature_c == 70.0 and cfg.friction_mu == (0.1, 0.12)
    path.write_text("inertia_kgm2 = -3.0\n")
    with pytest.raises(ValueError, match="inertia_kgm2"):
        BenchConfig.from_toml(path)
    path.write_text("inertia_kgm2 = [\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        BenchConfig.from_toml(path)


def test_random_plants_are_reproducible_and_within_spread():
    a, b, c = random_config(5), random_config(5), random_config(6)
    assert a == b and a != c
    base = BenchConfig()
    assert 0.85 * base.friction_mu_scale <= a.friction_mu_scale <= 1.15 * base.friction_mu_scale
    assert 0.3 <= a.valve_hysteresis_width_bar <= 0.5
    assert a.temperature_c == base.temperature_c


# sample values of default-bench engagements recorded before the driveline, tooth-wheel and
# governor options existed: the default path (rigid shaft, held drum, encoders) and its
# random-number draw order must not move
_PINNED = {
    (0, 40.0, 8.4): {
        "contact": 0.35430403502908453, "lockup": 0.8963574196225447,
        "m.pressure_bar": [3.204, 5.736, 8.01, 10.506],
        "m.speed_in_rad_s": [49.96680090832714, 50.02947878202054, 50.00847147769732,
                             49.99583669460507],
        "m.speed_out_rad_s": [0.40895248943898677, 3.043612674376293, 27.084102959086138,
                              49.98320829432822],
        "m.current_a": [0.3307898114515394, 0.42048413199746876, 0.5637803634640308,
                        0.7078838203412854],
        "m.temperature_c": [39.89479368849434, 39.9883138052555, 40.00903933850869,
                            40.119706720768086],
        "t.slip": [0.991936531253998, 0.9362888494014351, 0.4543450790200288, 0.0],
        "t.torque_nm": [26.401574030384268, 490.49694721395616, 873.5647697784107, 1.0],
        "t.accel_out_rad_s2": [3.142084590671222, 58.384909055161614, 103.93084700683698, 0.0],
    },
    (3, 70.0, 28.6): {
        "contact": 0.3092198221980643, "lockup": 1.5472367677133192,
        "m.pressure_bar": [2.814, 4.938, 7.362, 9.69],
        "m.speed_out_rad_s": [0.0, 1.086004097618166, 7.044212153985959, 17.490322536140763],
        "m.current_a": [0.33024926498110146, 0.4211569448116933, 0.5640837475589318,
                        0.7104500345803544],
        "t.pressure_bar": [2.811226440037924, 4.964947790159966, 7.363300682414691,
                           9.716478169703828],
        "t.torque_nm": [9.00043117704299, 356.98121629943563, 790.3770119529618,
                        1211.0761239298063],
    },
}


_SEED5_MU_SCALE = 1.091500877123614  # random_config(5).friction_mu_scale before the driveline


@pytest.mark.parametrize("key", list(_PINNED))
def test_default_bench_engagement_is_pinned(key):
    seed, temperature, inertia = key
    e = make_bench(seed=seed, temperature_c=temperature, inertia_kgm2=inertia).engage(
        ramp_command(), 0.01, kind="current")
    pinned = _PINNED[key]
    assert e.truth.contact_time_s == pytest.approx(pinned["contact"], rel=1e-12)
    assert e.truth.lockup_time_s == pytest.approx(pinned["lockup"], rel=1e-12)
    idx = [150, 400, 700, 1000]
    for name, values in pinned.items():
        if "." not in name:
            continue
        part, field = name.split(".")
        arr = getattr(e.measurement if part == "m" else e.truth, field)
        np.testing.assert_allclose(arr[idx], values, rtol=1e-12, atol=1e-12, err_msg=name)


def test_random_plants_keep_their_continuous_draws():
    """The driveline draws come after the old ones: a seed keeps its friction, springs..."""
    from plant.variation import VARIATION_SPREADS

    for seed in (0, 5, 1000):
        new, old = random_config(seed), random_config(seed, spreads=VARIATION_SPREADS)
        for name in VARIATION_SPREADS:
            assert getattr(new, name) == getattr(old, name)
    assert random_config(5).friction_mu_scale == pytest.approx(_SEED5_MU_SCALE, rel=1e-15)


@pytest.mark.parametrize("name, value", [("pressure_noise_bar", 1e308), ("pressure_noise_bar", 2.0),
                                         ("pressure_resolution_bar", 5.0),
                                         ("current_noise_a", 0.5), ("temperature_noise_c", 50.0),
                                         ("encoder_line_error_counts", 3.0)])
def test_sensor_imperfections_beyond_what_a_sensor_measures_are_refused(name, value):
    with pytest.raises(ValueError, match=name):
        BenchConfig().replace(**{name: value})
    BenchConfig().replace(**{name: 1e-6})  # a near-perfect sensor is fine


@pytest.mark.parametrize("name, value", [("line_diameter_m", 1e6),
                                         ("oil_density_15c_kg_m3", 1e-308),
                                         ("discharge_coefficient", 1e308),
                                         ("input_speed_rad_s", 1e6), ("substeps_per_sample", 10**6),
                                         ("solenoid_force_quadratic_n_per_a2", 1e308),
                                         ("seal_leakage_m3", 1.0)])
def test_a_parameter_far_off_any_clutch_is_refused(name, value):
    """Values 10^6-10^300 times off the default divided by zero, overflowed or asked for
    terabytes in the simulation; now a ValueError naming the field."""
    with pytest.raises(ValueError, match=name):
        BenchConfig().replace(**{name: value})


def test_the_bench_family_and_integral_floats_pass_the_range_checks():
    from plant import BENCH_PRESETS

    for name in BENCH_PRESETS:
        BenchConfig.from_dict(BENCH_PRESETS[name])
    for seed in range(300):
        random_config(seed)
    cfg = BenchConfig.from_dict({**BenchConfig().to_dict(), "encoder_counts_per_rev": 4096.0})
    assert cfg.encoder_counts_per_rev == 4096 and isinstance(cfg.encoder_counts_per_rev, int)
    with pytest.raises(ValueError, match="encoder_counts_per_rev"):
        BenchConfig().replace(encoder_counts_per_rev=4096.5)


# --- bad input through the Python API (found by a round of adversarial snippets) ----------
@pytest.mark.parametrize(("command", "cst", "match"), [
    (np.c_[np.full(150, 0.6), np.full(150, 0.6)], 0.01, "one column of real numbers"),
    (np.full(150, 0.6 + 0.1j), 0.01, "one column of real numbers"),
    (["0.6"] * 150, 0.01, "one column of real numbers"),
    (np.full(150, 0.6), "0.01", "command_sample_time must be a number"),
    (np.full(150, 0.6), True, "command_sample_time must be a number"),
    (np.full(10**6, 0.6), 0.001, "lasts 1000 s, more than 600 s"),
])
def test_engage_refuses_what_is_not_a_command(command, cst, match):
    with pytest.raises(ValueError, match=match):
        make_bench().engage(command, cst, kind="current")


def test_a_column_command_is_a_command():
    column = make_bench(seed=3).engage(np.full((150, 1), 0.6), 0.01, kind="current")
    flat = make_bench(seed=3).engage(np.full(150, 0.6), 0.01, kind="current")
    np.testing.assert_array_equal(column.measurement.pressure_bar, flat.measurement.pressure_bar)


def test_a_pressure_loop_that_returns_no_number(caplog):
    class Loop:
        def __init__(self, value):
            self.value = value

        def reset(self):
            pass

        def step(self, target_bar, measured_bar, dt_s):
            return self.value

    with pytest.raises(ValueError, match="Loop.step returned 'abc'"):
        make_bench(pressure_loop=Loop("abc")).engage(np.full(50, 5.0), 0.01, kind="pressure")
    with caplog.at_level("WARNING", logger="plant"):
        e = make_bench(pressure_loop=Loop(float("nan"))).engage(np.full(50, 5.0), 0.01,
                                                                 kind="pressure")
    assert len([r for r in caplog.records if "pressure loop returned" in r.message]) == 1
    assert np.all(np.isfinite(e.measurement.current_a))


@pytest.mark.parametrize("seed", [-1, None, True, 1.5, "3"])
def test_a_seed_is_a_non_negative_integer(seed):
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        random_config(seed)
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        make_bench(seed=seed)


def test_numpy_scalars_and_lists_are_bench_values():
    cfg = BenchConfig(temperature_c=np.int64(40), friction_mu=list(BenchConfig().friction_mu))
    assert cfg == BenchConfig() and type(cfg.temperature_c) is int
    assert random_config(np.int64(7)) == random_config(7)
    for bad in ([1, 2], None, {1: 3}):
        with pytest.raises(ValueError, match="dict of field names"):
            BenchConfig.from_dict(bad)  # type: ignore[arg-type]
