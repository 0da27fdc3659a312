"""Inner pressure loops (ilc.pressure): memory, feed-forward, PID, fuzzy PID, safety, factory."""

import dataclasses
import logging
import math

import numpy as np
import pytest

from experiments.valve import (
    CONTROLLERS,
    default_pressure_loop,
    make_pressure_loop,
    make_test,
    run_valve_test,
    valve_characterisation,
)
from identification.hysteresis import LandingTable
from ilc.pressure import (
    CURRENT_MAX_A,
    FUZZY_RULES,
    FUZZY_SETS,
    LOOP_NAMES,
    PID,
    PID_ONLY_GAINS,
    RELEASE_BAR,
    CompoundConfig,
    CompoundLoop,
    ExtremumMemory,
    FuzzyPIDConfig,
    FuzzyPIDLoop,
    HysteresisFeedforward,
    PIDGains,
    PIDLoop,
    StaticInverseLoop,
    fuzzy_surface,
    make_loop,
    membership,
)
from ilc.pressure.base import _SafeLoop
from plant import make_bench
from plant.interface import PressureLoop

DT = 0.001


@pytest.fixture(scope="module")
def char():
    """The characterisation of the nominal simulated valve (cached across test files)."""
    return valve_characterisation()


# --------------------------------------------------------------------------------------
# extremum memory and erasing
# --------------------------------------------------------------------------------------
def feed(mem, seq):
    return [mem.update(p) for p in seq]


def test_memory_detects_maxima_and_minima():
    mem = ExtremumMemory(deadband_bar=0.0)
    assert mem.trend == 1 and mem.stack == [0.0]           # initialisation: p_x = p_y = 0
    feed(mem, [1.0, 3.0, 5.0])
    assert mem.trend == 1 and mem.extremum_bar == 0.0
    feed(mem, [4.0])                                       # falls: 5 was a maximum
    assert mem.trend == -1 and mem.stack == [0.0, 5.0]
    assert mem.maximum_bar == 5.0 and mem.minimum_bar == 0.0
    feed(mem, [3.0, 2.0, 2.5])                             # rises: 2 was a minimum
    assert mem.trend == 1 and mem.stack == [0.0, 5.0, 2.0]
    assert mem.maximum_bar == 5.0 and mem.minimum_bar == 2.0
    feed(mem, [4.0, 3.5])                                  # a nested inner loop
    assert mem.stack == [0.0, 5.0, 2.0, 4.0] and mem.trend == -1


def test_memory_erases_extrema_an_excursion_passes():
    mem = ExtremumMemory(deadband_bar=0.0)
    feed(mem, [5.0, 2.0, 4.0, 3.0, 3.5])                   # [0, 5, 2, 4, 3], rising
    assert mem.stack == [0.0, 5.0, 2.0, 4.0, 3.0]
    feed(mem, [4.2])                                       # passes the max 4: loop 4-3 closed
    assert mem.stack == [0.0, 5.0, 2.0]
    feed(mem, [6.0])                                       # passes 5: loop 5-2 closed too
    assert mem.stack == [0.0] and mem.extremum_bar == 0.0  # back on the outer curve
    feed(mem, [1.0, 1.5])                                  # reversal at 6, then at 1
    assert mem.stack == [0.0, 6.0, 1.0]
    feed(mem, [0.5])                                       # falls below the min 1: erased
    assert mem.stack == [0.0, 6.0] and mem.trend == -1


def test_memory_dead_band_ignores_wiggles_and_reset_initialises():
    mem = ExtremumMemory(deadband_bar=0.05)
    feed(mem, [2.0, 1.97, 2.01, 1.96, 2.5])                # wiggles within 0.05: no reversal
    assert mem.stack == [0.0] and mem.trend == 1
    feed(mem, [2.4])                                       # 0.1 below the running max
    assert mem.stack == [0.0, 2.5]
    mem.reset()
    assert mem.stack == [0.0] and mem.trend == 1


def test_memory_is_bounded():
    mem = ExtremumMemory(deadband_bar=0.0, size=6)
    seq = [10.0]
    for k in range(20):                                    # ever narrower inner loops
        seq += [1.0 + 0.2 * k, 9.0 - 0.2 * k]
    feed(mem, seq)
    assert len(mem.stack) <= 6
    assert mem.stack[0] == 0.0                             # the outermost extremum is kept
    with pytest.raises(ValueError):
        ExtremumMemory(size=1)


# --------------------------------------------------------------------------------------
# feed-forward
# --------------------------------------------------------------------------------------
def test_feedforward_follows_the_branch_of_the_target_trend(char):
    ff = HysteresisFeedforward(char, step_threshold_bar=None)
    ff.reset()
    up = [ff.step(p, 0.0, DT) for p in np.linspace(0.1, 8.0, 800)]
    # rising from 0: the ascending main loop
    assert up[-1] == pytest.approx(float(char.ascending.current(8.0)), abs=1e-3)
    down = [ff.step(p, 0.0, DT) for p in np.linspace(8.0, 6.0, 400)[1:]]
    # falling from a maximum 2 bar away: the descending main loop (lower current)
    assert down[-1] == pytest.approx(float(char.descending.current(6.0)), abs=2e-3)
    assert float(char.descending.current(6.0)) < float(char.ascending.current(6.0)) - 0.01
    # right after the reversal the current leaves the ascending loop within ~0.1 bar
    assert abs(down[10] - float(char.descending.current(7.98))) < 0.01
    assert ff.step(0.0, 0.0, DT) == 0.0                    # target 0: the valve drains


def test_feedforward_step_landing(char):
    land = LandingTable(sizes_bar=np.array([0.5, 4.0]), f_up=np.array([0.0, 0.0]),
                        f_down=np.array([1.0, 1.0]), f_up_std=np.zeros(2),
                        f_down_std=np.zeros(2))
    c = dataclasses.replace(char, landing=land)
    ff = HysteresisFeedforward(c)
    ff.reset()
    for _ in range(50):
        u4 = ff.step(4.0, 4.0, DT)                         # 0 -> 4 bar is a step: landing f 0
    assert ff.f == 0.0 and u4 == pytest.approx(float(char.descending.current(4.0)), abs=1e-3)
    ff.step(8.0, 4.0, DT)
    assert ff.stepped and ff.f == 0.0                      # a fast rise ends on the falling loop
    ff.step(6.0, 4.0, DT)
    assert ff.f == 1.0                                     # a fast fall ends on the rising loop
    ff.step(6.001, 4.0, DT)                                # within the dead band: still landed
    assert ff.f == 1.0 and not ff.stepped


def test_feedforward_inverts_the_main_loops_on_a_slow_ramp(char):
    """Slow ramp 4 -> 10 -> 4 bar at 1 bar/s on the bench, noise on, true pressure."""
    x = char.experiment_1
    res = []
    for sw, fit in ((x.sweeps[0], char.ascending), (x.sweeps[1], char.descending)):
        c = x.current_smooth_a[sw.start:sw.stop]
        p = x.pressure_smooth_bar[sw.start:sw.stop]
        band = (p > 4.0) & (p < 10.0)
        res.append(p[band] - fit.pressure(c[band]))
    fit_rms = max(float(np.sqrt(np.mean(r ** 2))) for r in res)
    fit_max = max(float(np.abs(r).max()) for r in res)
    up = np.linspace(4.0, 10.0, 6000)
    target = np.concatenate([np.full(1500, 4.0), up, up[::-1]])
    errs = {}
    for name in ("ff", "static"):
        e = make_bench(pressure_loop=make_pressure_loop(name), seed=2).engage(
            target, DT, kind="pressure")
        err = target - e.truth.pressure_bar
        errs[name] = [err[2100:7500], err[8100:13500]]    # the ramps, past their first 10 %
    for branch in errs["ff"]:
        assert np.abs(branch).mean() < 1.5 * fit_rms
        assert np.abs(branch).max() < fit_max + 0.03      # + the stick-slip ripple
    for ff_b, static_b in zip(errs["ff"], errs["static"], strict=True):
        assert np.abs(static_b).mean() > 8 * np.abs(ff_b).mean()


# --------------------------------------------------------------------------------------
# PID
# --------------------------------------------------------------------------------------
def test_pid_anti_windup_on_saturation():
    pid = PID(PID_ONLY_GAINS)
    for _ in range(2000):                                  # 2 s that the plant cannot follow
        u = pid.update(10.0, 0.0, DT)
    assert u == 1.2
    # conditional integration: the integral stopped (within one step) where the output
    # saturated, instead of the 2 s x 5 A/(bar s) x 10 bar = 100 A of a plain integrator
    step = PID_ONLY_GAINS.ki_a_per_bar_s * 10.0 * DT
    assert pid.integral <= 1.2 - PID_ONLY_GAINS.kp_a_per_bar * 10.0 + 1.5 * step
    n = 0
    while pid.update(10.0, 10.5, DT) >= 1.2:               # the pressure now overshoots
        n += 1
        assert n < 20, "the output stays saturated: the integral wound up"


def test_pid_integration_band_leaks_and_bounds():
    g = PIDGains(kp_a_per_bar=0.0, ki_a_per_bar_s=10.0, integral_min_a=-0.05,
                 integral_max_a=0.05, integration_band_bar=0.5, leak_s=0.05)
    pid = PID(g)
    for _ in range(1000):
        pid.update(5.0, 4.8, DT)                           # small error: integrates
    assert pid.integral == pytest.approx(0.05)             # ... up to its bound
    for _ in range(300):
        pid.update(5.0, 2.0, DT)                           # a filling clutch: 3 bar error
    assert abs(pid.integral) < 0.05 * math.exp(-5)         # leaked away, not wound up
    with pytest.raises(ValueError):
        PIDGains(kp_a_per_bar=-1.0)


def test_pid_derivative_is_filtered_and_on_the_measurement():
    pid = PID(PIDGains(kp_a_per_bar=0.0, ki_a_per_bar_s=0.0, kd_a_s_per_bar=0.01,
                       derivative_filter_s=0.005))
    u0 = pid.update(5.0, 5.0, DT, offset=0.5)
    u1 = pid.update(9.0, 5.0, DT, offset=0.5)              # a target step: no kick
    assert u0 == u1 == 0.5
    u2 = pid.update(9.0, 5.1, DT, offset=0.5)              # measurement jumps 0.1 bar
    assert 0.5 - 0.01 * 100 < u2 < 0.5                     # damped by the filter


def test_compound_does_not_wind_up_while_the_clutch_fills(char):
    """Empty clutch, constant 8 bar target: no windup overshoot, no hunting afterwards."""
    e = make_bench(pressure_loop=make_pressure_loop("compound"), seed=5).engage(
        np.full(200, 8.0), 0.01, kind="pressure")
    p = e.truth.pressure_bar
    k = int(np.searchsorted(e.truth.t, e.truth.contact_time_s))
    assert np.isfinite(e.truth.contact_time_s)
    assert p[k:].max() < 8.3                               # after the fill
    assert np.abs(8.0 - p[1000:]).mean() < 0.02            # settled, seconds later
    assert p[1000:].max() - p[1000:].min() < 0.08          # no limit cycle


# --------------------------------------------------------------------------------------
# fuzzy PID
# --------------------------------------------------------------------------------------
def test_fuzzy_rules_and_surface_are_symmetric_and_zero_at_zero_error():
    z = FUZZY_SETS.index("Z")
    for name, table in FUZZY_RULES.items():
        assert len(table) == 7 and all(len(r) == 7 for r in table), name
        for i in range(7):
            for j in range(7):
                assert table[i][j] == table[6 - i][6 - j], (name, i, j)
        assert table[z][z] == z
    s = fuzzy_surface()
    g = s["grid"]
    mid = g.size // 2
    assert g[mid] == 0.0
    for name in FUZZY_RULES:
        surf = s[name]
        np.testing.assert_allclose(surf, surf[::-1, ::-1], atol=1e-9)   # S(-e,-ec) = S(e,ec)
        assert surf[mid, mid] == pytest.approx(0.0, abs=1e-12)
        small = np.abs(g) <= 2.0
        np.testing.assert_allclose(surf[mid, small], 0.0, atol=1e-9)    # e = 0, |ec| small
        assert np.all(np.abs(surf) <= 6.0)
    # |e| large: raise kp whatever ec does, ki towards zero (section 3.2.3)
    assert np.all(s["dkp"][-1, :] > 1.0) and np.all(s["dkp"][0, :] > 1.0)
    assert np.all(s["dki"][-1, :] < -4.0)


def test_hybrid_membership_functions():
    x = np.linspace(-6, 6, 121)
    mu = membership(x)
    assert mu.shape == (121, 7)
    assert mu[0, 0] == 1.0 and mu[-1, -1] == 1.0           # Z-shape NB at -6, S-shape PB at 6
    assert np.all((mu >= 0) & (mu <= 1))
    centres = [-4.0, -2.0, 0.0, 2.0, 4.0]                  # triangles NM..PM
    for k, c in enumerate(centres, start=1):
        assert membership(np.array([c]))[0, k] == 1.0
        assert membership(np.array([c + 1.0]))[0, k] == pytest.approx(0.5)
    assert np.all(mu.sum(axis=1) > 0.49)                   # the domain is covered
    assert membership(np.array([50.0]))[0, -1] == 1.0      # inputs beyond +-6 saturate


def test_fuzzy_pid_gains_follow_the_surface(char):
    loop = FuzzyPIDLoop(dataclasses.replace(FuzzyPIDConfig(),
                                            dead_zone_current_a=char.dead_zone_current_a))
    loop.reset()
    loop.step(5.0, 5.0, DT)
    base = loop.config.base
    assert loop.gains == pytest.approx((base.kp_a_per_bar, base.ki_a_per_bar_s,
                                        base.kd_a_s_per_bar))
    loop.reset()
    for _ in range(50):
        loop.step(10.0, 4.0, DT)                           # a large, steady error
    kp, ki, _ = loop.gains
    assert kp > base.kp_a_per_bar and ki < 0.2 * base.ki_a_per_bar_s
    loop.reset()
    assert loop.step(4.0, 4.0, DT) == pytest.approx(char.dead_zone_current_a, abs=1e-6)


# --------------------------------------------------------------------------------------
# safety: current range, NaN
# --------------------------------------------------------------------------------------
def all_loops(char):
    return [StaticInverseLoop(char), HysteresisFeedforward(char), PIDLoop(),
            CompoundLoop(char), FuzzyPIDLoop()]


def test_loops_never_leave_the_current_range(char):
    rng = np.random.default_rng(0)
    for loop in all_loops(char):
        assert isinstance(loop, PressureLoop)
        loop.reset()
        targets = np.concatenate([rng.uniform(-5, 30, 3000), np.full(1500, 20.0),
                                  np.full(1500, 0.0)])
        meas = np.concatenate([rng.uniform(-5, 30, 3000), np.zeros(1500), np.full(1500, 25.0)])
        dts = np.where(rng.random(targets.size) < 0.01, rng.uniform(1e-6, 0.1), DT)
        out = np.array([loop.step(t, m, d) for t, m, d in zip(targets, meas, dts, strict=True)])
        assert np.all(np.isfinite(out)), type(loop).__name__
        assert out.min() >= 0.0 and out.max() <= 1.2, type(loop).__name__


def test_nan_measurement_gives_a_logged_hold(char, caplog):
    for loop in all_loops(char):
        loop.reset()
        for _ in range(200):
            u = loop.step(6.0, 5.9, DT)
        with caplog.at_level(logging.WARNING, logger="ilc.pressure"):
            caplog.clear()
            held = [loop.step(6.0, math.nan, DT) for _ in range(50)]
            held.append(loop.step(float("inf"), 5.9, DT))
            held.append(loop.step(6.0, 5.9, math.nan))
        assert held == [u] * len(held), type(loop).__name__
        assert any("holding" in r.message for r in caplog.records)
        assert loop.faults == 52
        after = loop.step(6.0, 5.9, DT)                    # recovers, state not poisoned
        assert math.isfinite(after) and abs(after - u) < 0.05
        with caplog.at_level(logging.WARNING, logger="ilc.pressure"):
            loop.reset()                                   # the count is reported
        assert loop.faults == 0


def test_sensor_dropout_on_the_bench_holds_the_pressure(char):
    class Dropout:
        def __init__(self, loop):
            self.loop, self.k = loop, 0

        def reset(self):
            self.loop.reset()
            self.k = 0

        def step(self, target_bar, measured_bar, dt_s):
            self.k += 1
            bad = 1600 <= self.k < 1700                    # 100 ms without a sensor
            return self.loop.step(target_bar, math.nan if bad else measured_bar, dt_s)

    target = np.full(250, 6.0)
    e = make_bench(pressure_loop=Dropout(CompoundLoop(char)), seed=1).engage(
        target, 0.01, kind="pressure")
    assert np.all(np.isfinite(e.measurement.current_a))
    assert np.abs(e.truth.pressure_bar[1600:1700] - 6.0).max() < 0.1


# --------------------------------------------------------------------------------------
# the loops the campaign uses, and the valve figures
# --------------------------------------------------------------------------------------
def test_make_loop_names(char):
    assert LOOP_NAMES == ("none", "static", "ff", "pid", "compound", "fuzzy-pid")
    assert make_loop("none") is None and make_loop("none", char) is None   # no loop at all
    loops = {n: make_loop(n, char) for n in LOOP_NAMES[1:]}
    assert {n: type(x).__name__ for n, x in loops.items()} == {
        "static": "StaticInverseLoop", "ff": "HysteresisFeedforward", "pid": "PIDLoop",
        "compound": "CompoundLoop", "fuzzy-pid": "FuzzyPIDLoop"}
    for n, loop in loops.items():
        assert isinstance(loop, PressureLoop), n
        assert math.isfinite(loop.step(6.0, 5.9, DT)), n
    assert loops["fuzzy-pid"].config.dead_zone_current_a == char.dead_zone_current_a
    assert make_loop("pid").current_max_a == 1.2                          # no table needed
    assert make_loop("compound", char, current_max_a=0.9).current_max_a == 0.9
    assert make_loop("compound", char) is not make_loop("compound", char)
    for n in ("static", "ff", "compound", "fuzzy-pid"):
        with pytest.raises(ValueError, match=f"'{n}' needs a valve characterisation"):
            make_loop(n)
    with pytest.raises(ValueError, match="unknown pressure loop 'bang-bang'; expected one of "
                                         "none, static, ff, pid, compound, fuzzy-pid"):
        make_loop("bang-bang", char)


def test_make_pressure_loop(char):
    assert CONTROLLERS == ("static", "ff", "pid", "compound", "fuzzy-pid")
    loops = [make_pressure_loop(n) for n in CONTROLLERS]
    assert [type(x).__name__ for x in loops] == [
        "StaticInverseLoop", "HysteresisFeedforward", "PIDLoop", "CompoundLoop",
        "FuzzyPIDLoop"]
    assert make_pressure_loop("none") is None              # the campaigns' meaning too
    assert make_pressure_loop("compound") is not make_pressure_loop("compound")
    assert valve_characterisation() is char                 # cached per configuration
    assert isinstance(default_pressure_loop(None), CompoundLoop)
    with pytest.raises(ValueError, match="unknown pressure loop"):
        make_pressure_loop("bang-bang")
    with pytest.raises(ValueError, match="unknown valve-test controller 'none'"):
        run_valve_test("step", "none")                     # a valve test needs a loop


def test_compound_meets_the_valve_targets():
    """Done-when figures on the nominal valve (seed 0): steady, dynamic, ordering."""
    res = {t: {c: run_valve_test(t, c)[0]["mean_abs_error_bar"] for c in CONTROLLERS}
           for t in ("steady", "dynamic")}
    assert res["steady"]["compound"] <= 0.005
    assert res["dynamic"]["compound"] <= 0.02
    for t, r in res.items():
        assert r["compound"] < r["ff"] < r["static"], t
        assert r["compound"] < r["pid"] < r["static"], t


def test_compound_cuts_the_triangle_hysteresis():
    spec = make_test("triangle")
    assert spec.target_bar.max() == pytest.approx(18.0)
    bare = run_valve_test("triangle", "static")[0]["hysteresis_pct"]
    comp = run_valve_test("triangle", "compound")[0]["hysteresis_pct"]
    assert comp <= 0.2 * bare


# --------------------------------------------------------------------------------------
# the compiled compound step against the Python it replaced
# --------------------------------------------------------------------------------------
class _PythonCompound(_SafeLoop):
    """The compound loop as pure Python (``CompoundLoop`` before its step was compiled):
    the reference the compiled step must match bit for bit."""

    name = "compound-reference"

    def __init__(self, characterisation, config=None, *, deadband_bar=0.005,
                 step_threshold_bar=0.1, release_bar=RELEASE_BAR, current_max_a=CURRENT_MAX_A):
        super().__init__(current_max_a)
        self.config = config = CompoundConfig() if config is None else config
        self.ff = HysteresisFeedforward(characterisation, deadband_bar=deadband_bar,
                                        step_threshold_bar=step_threshold_bar,
                                        release_bar=release_bar, current_max_a=current_max_a)
        self.pid = PID(config.pid, current_max_a)
        self.release_bar = float(release_bar)
        kiss = float(characterisation.kiss_pressure_bar)
        self.fill_limit_bar = kiss + config.fill_margin_bar if math.isfinite(kiss) else -1.0
        width = float(characterisation.hysteresis_width_bar)
        self.dead_zone_bar = config.dead_zone_fraction * (width if math.isfinite(width) else 0.0)
        self._reset()

    def _reset(self):
        self.ff.reset()
        self.pid.reset()
        self._ref = math.nan
        self._rate = 0.0
        self._prev_target = math.nan
        self._since_step = math.inf
        self._still_s = 0.0
        self._in_fill = False

    def _compute(self, target, measured, dt):
        cfg = self.config
        ff = self.ff.feedforward(target)
        if self._ref != self._ref:
            self._ref = measured
            self._prev_target = target
        a = cfg.reference_time_constant_s / (cfg.reference_time_constant_s + dt)
        self._ref = a * self._ref + (1.0 - a) * target
        if self.ff.stepped:
            self._since_step = 0.0
        else:
            b = cfg.rate_filter_s / (cfg.rate_filter_s + dt)
            self._rate = b * self._rate + (1.0 - b) * (target - self._prev_target) / dt
        self._prev_target = target
        if target <= self.release_bar:
            self.pid.reset()
            return 0.0
        in_fill = target < self.fill_limit_bar
        if self.ff.switched or in_fill != self._in_fill:
            self.pid.integral = 0.0
        self._in_fill = in_fill
        self._since_step += dt
        self._still_s = self._still_s + dt if abs(self._rate) < cfg.hold_rate_bar_s else 0.0
        integrate = self._since_step > cfg.step_guard_s
        dz = self.dead_zone_bar
        if self._still_s >= cfg.hold_delay_s:
            if in_fill:
                return self.pid.update(self._ref, measured, dt, offset=ff,
                                       kp=cfg.fill_kp_a_per_bar, ki=cfg.hold_ki_a_per_bar_s,
                                       dead_zone=dz, p_dead_zone=cfg.fill_hold_dead_zone_bar,
                                       integrate=integrate)
            return self.pid.update(self._ref, measured, dt, offset=ff,
                                   kp=cfg.hold_kp_a_per_bar, ki=cfg.hold_ki_a_per_bar_s,
                                   dead_zone=dz, integrate=integrate)
        if in_fill:
            kp, ki = cfg.fill_kp_a_per_bar, cfg.fill_ki_a_per_bar_s
        else:
            kp, ki = cfg.move_kp_a_per_bar, cfg.move_ki_a_per_bar_s
        return self.pid.update(self._ref, measured, dt, offset=ff, kp=kp, ki=ki,
                               dead_zone=0.0, p_dead_zone=dz, integrate=integrate)


def _target_mix(rng, n):
    """Holds, steps (some on the quarter-bar grid of the landing sizes), ramps, reversals
    within and beyond the dead band, damped oscillations that fill the extremum memory,
    releases, noise; NaN targets, measurements and time steps."""
    t: list[float] = []
    x = 5.0
    while len(t) < n:
        r, k = rng.random(), int(rng.integers(1, 150))
        if r < 0.15:
            x = rng.uniform(0.0, 16.0)                               # a step
        elif r < 0.25:
            x = 0.25 * int(rng.integers(0, 64))                      # a step onto the grid
        elif r < 0.33:
            x = rng.uniform(-1.0, 0.05)                              # a release
        elif r < 0.36:                                               # a damped oscillation:
            lo, hi = rng.uniform(0.5, 3.0), rng.uniform(12.0, 16.0)  # > 32 nested extrema
            for j in range(45):
                t.extend([hi - 0.1 * j, hi - 0.1 * j - 0.05, lo + 0.1 * j, lo + 0.1 * j + 0.05])
            x = t[-1]
            continue
        elif r < 0.6:                                                # a ramp, either way
            y = rng.uniform(0.0, 16.0)
            t.extend(np.linspace(x, y, k).tolist())
            x = y
            continue
        elif r < 0.75:                                               # small reversals
            t.extend((x + rng.normal(0.0, rng.choice([0.002, 0.01, 0.05]), k)).tolist())
            continue
        t.extend([x] * k)
    target = np.array(t[:n])
    meas = target + rng.normal(0.0, 0.3, n) + rng.choice([0.0, -2.0], n, p=[0.9, 0.1])
    meas[rng.random(n) < 0.01] = math.nan
    target[rng.random(n) < 0.003] = math.nan
    dts = np.where(rng.random(n) < 0.02, rng.uniform(1e-5, 0.05, n), DT)
    dts[rng.random(n) < 0.002] = math.nan
    return target, meas, dts


def _landings():
    five = np.array([0.25, 0.5, 1.0, 2.0, 4.0])          # the sizes of experiment 3
    six = np.array([0.25, 0.5, 1.0, 2.0, 3.0, 8.0])       # > 4 points: numpy's binary search
    return [None,
            LandingTable(sizes_bar=five, f_up=np.array([0.1, 0.0, 0.3, 0.2, 0.05]),
                         f_down=np.array([1.0, 0.9, 0.7, 0.8, 1.0]), f_up_std=np.zeros(5),
                         f_down_std=np.zeros(5)),
            LandingTable(sizes_bar=six, f_up=np.array([0.1, 0.0, 0.3, 0.2, 0.05, 0.0]),
                         f_down=np.array([1.0, 0.9, 0.7, 0.8, 1.0, 0.95]),
                         f_up_std=np.zeros(6), f_down_std=np.zeros(6)),
            LandingTable(sizes_bar=np.array([1.0]), f_up=np.array([0.2]),
                         f_down=np.array([0.8]), f_up_std=np.zeros(1), f_down_std=np.zeros(1))]


@pytest.mark.parametrize("variant", range(6))
def test_compiled_compound_step_is_bit_for_bit_the_python_one(char, variant, caplog):
    """6000 steps of a target mix (a reset midway): currents, coefficients, memory and PID
    state equal with ``==``; landings of 1, 5 (the valve's own) and 6 sizes, none."""
    landing = _landings()[variant % 4] if variant < 4 else char.landing
    c = dataclasses.replace(char, landing=landing)
    kw = {}
    if variant == 4:                                       # no step detection, no dead band
        kw = dict(step_threshold_bar=None, deadband_bar=0.0)
    if variant == 5:                                       # other settings
        gains = dataclasses.replace(PIDGains(), kd_a_s_per_bar=0.002, integration_band_bar=0.3)
        kw = dict(config=dataclasses.replace(CompoundConfig(), hold_delay_s=0, pid=gains),
                  current_max_a=0.9, release_bar=0.2)
    ref, new = _PythonCompound(c, **kw), CompoundLoop(c, **kw)
    target, meas, dts = _target_mix(np.random.default_rng(variant), 6000)
    with caplog.at_level(logging.ERROR, logger="ilc.pressure"):
        for loop in (ref, new):
            loop.reset()
        deepest = 0
        for k in range(target.size):
            if k == 4000:                                  # a reset mid-run
                ref.reset()
                new.reset()
            u_ref = ref.step(target[k], meas[k], dts[k])
            u_new = new.step(target[k], meas[k], dts[k])
            assert u_new == u_ref, (k, u_new, u_ref)
            if k % 7 == 0 or k > 5900:                     # the snapshots of the state
                ff, pid = new.ff, new.pid
                assert ff.f == ref.ff.f and ff.stepped == ref.ff.stepped, k
                assert ff.switched == ref.ff.switched, k
                assert ff.memory.stack == ref.ff.memory.stack, k
                assert ff.memory.trend == ref.ff.memory.trend, k
                assert ff.memory.running == ref.ff.memory.running, k
                assert pid.integral == ref.pid.integral and pid.error == ref.pid.error, k
                deepest = max(deepest, len(ff.memory.stack))
    assert new.faults == ref.faults > 0
    assert deepest >= 30                                   # the memory filled up


def test_compiled_landing_is_numpys_interp():
    from ilc.pressure import compound_kernel as K
    rng = np.random.default_rng(1)
    for land in _landings()[1:]:
        t = np.array([0.0] * K.N_HEADER + [float(land.sizes_bar.size),
                                          *land.sizes_bar, *land.f_up, *land.f_down])
        t[K.T_LAND] = K.N_HEADER
        steps = np.concatenate([rng.uniform(-10, 10, 2000), land.sizes_bar, -land.sizes_bar,
                                [0.0, -0.0, 1e-300, 100.0]])
        for x in steps:
            assert K._landing(t, float(x)) == land(float(x)), x


def test_compound_rejects_a_landing_it_cannot_compile(char):
    with pytest.raises(TypeError, match="LandingTable"):
        CompoundLoop(dataclasses.replace(char, landing=lambda step: 0.5))


# the compiled PID-alone step against the Python it replaced
class _PythonPIDLoop(_SafeLoop):
    """``PIDLoop`` before its step was compiled: the reference, bit for bit."""

    name = "pid-reference"

    def __init__(self, gains=PID_ONLY_GAINS, *, release_bar=RELEASE_BAR,
                 current_max_a=CURRENT_MAX_A):
        super().__init__(current_max_a)
        self.pid = PID(gains, current_max_a)
        self.release_bar = float(release_bar)

    def _reset(self):
        self.pid.reset()

    def _compute(self, target, measured, dt):
        if target <= self.release_bar:
            self.pid.reset()
            return 0.0
        return self.pid.update(target, measured, dt)


@pytest.mark.parametrize("variant", range(3))
def test_compiled_pid_loop_is_bit_for_bit_the_python_one(variant, caplog):
    """6000 steps of the target mix (releases, steps, ramps, reversals, NaN inputs, odd
    time steps; a reset midway): currents and PID state equal with ``==``, for the PID-alone
    gains, gains with a leak band, a dead zone and a derivative, and another range."""
    kw = {}
    if variant == 1:
        kw = dict(gains=dataclasses.replace(PIDGains(), kd_a_s_per_bar=0.002,
                                            integration_band_bar=0.3,
                                            error_dead_zone_bar=0.01))
    if variant == 2:
        kw = dict(gains=dataclasses.replace(PID_ONLY_GAINS, integral_max_a=0.7),
                  current_max_a=0.9, release_bar=0.2)
    ref, new = _PythonPIDLoop(**kw), PIDLoop(**kw)
    target, meas, dts = _target_mix(np.random.default_rng(10 + variant), 6000)
    with caplog.at_level(logging.ERROR, logger="ilc.pressure"):
        for loop in (ref, new):
            loop.reset()
        clamped = 0
        for k in range(target.size):
            if k == 4000:
                ref.reset()
                new.reset()
            u_ref = ref.step(target[k], meas[k], dts[k])
            u_new = new.step(target[k], meas[k], dts[k])
            assert u_new == u_ref, (k, u_new, u_ref)
            clamped += u_new in (0.0, new.current_max_a)
            pid = new.pid
            assert pid.integral == ref.pid.integral and pid.error == ref.pid.error, k
    assert new.faults == ref.faults > 0
    assert 0 < clamped < target.size  # both the clamps and the linear range were visited


# --------------------------------------------------------------------------------------
# the compiled engagement (the compiled_step hook): the same engagement as the Python loop
# --------------------------------------------------------------------------------------
class _PythonOnly:
    """Forwards ``reset`` and ``step`` to a loop and hides its ``compiled_step``: the bench
    then calls ``step`` at every sample (the reference)."""

    def __init__(self, loop):
        self.loop = loop

    def reset(self):
        self.loop.reset()

    def step(self, target_bar, measured_bar, dt_s):
        return self.loop.step(target_bar, measured_bar, dt_s)


def _engagements(loop, config, commands, *, python):
    """Engage ``commands`` ((command, sample time) pairs) in turn on one bench (seed 3)."""
    from plant import BenchConfig
    bench = make_bench(config or BenchConfig(), seed=3,
                       pressure_loop=_PythonOnly(loop) if python else loop)
    out = []
    for cmd, ts in commands:
        e = bench.engage(cmd, ts, kind="pressure")
        out.append((e, loop._state.copy(), loop._last, loop.faults))
    return out, bench.get_state()


def _assert_same(a, b):
    (ra, sa), (rb, sb) = a, b
    assert sa == sb                                        # the noise stream
    for (ea, state_a, last_a, faults_a), (eb, state_b, last_b, faults_b) in zip(ra, rb,
                                                                               strict=True):
        for part in ("measurement", "truth"):
            for name, x in vars(getattr(ea, part)).items():
                y = getattr(getattr(eb, part), name)
                x, y = np.asarray(x), np.asarray(y)
                assert np.array_equal(x, y, equal_nan=True), (part, name)
                assert np.array_equal(np.signbit(x), np.signbit(y)), (part, name)
        assert np.array_equal(ea.info["spool_position_m"], eb.info["spool_position_m"])
        assert np.array_equal(state_a, state_b, equal_nan=True)
        assert last_a == last_b and faults_a == faults_b


def _commands():
    from ilc.presets import default
    ctl = default("pressure")
    stair = np.concatenate([np.zeros(10), np.full(15, 9.0), np.full(20, 3.5), np.full(25, 5.0),
                            np.linspace(6.0, 11.0, 40), np.full(30, 13.0), np.full(20, 16.0),
                            np.zeros(10), np.full(10, 7.0)])
    saturating = np.concatenate([np.full(30, 20.0), np.zeros(20), np.full(50, 20.0)])
    return [(ctl.feedforward.command(ctl.sample_time_s), ctl.sample_time_s), (stair, 0.01),
            (saturating, 0.01)]


@pytest.fixture
def kernel_calls(monkeypatch):
    """Counts the calls of the compiled engagement (one per engagement run compiled)."""
    from plant import kernel
    calls = []
    run = kernel.pressure_loop_kernel()

    def counting(*args):
        calls.append(args[19])                             # k0, the first sample
        return run(*args)

    monkeypatch.setattr(kernel, "pressure_loop_kernel", lambda: counting)
    return calls


@pytest.mark.parametrize("plant_seed", [None, 1000])
def test_compiled_engagement_is_bit_for_bit_the_python_loop(char, plant_seed, kernel_calls):
    """The compound loop's compiled engagement against ``step`` at every sample: every array
    of the engagements, the loop's state, held current and fault count, and the noise
    stream equal (signs of zero too), on the nominal bench and a compliant tooth-wheel
    plant; each engagement is one compiled call."""
    from plant import random_config
    config = None if plant_seed is None else random_config(plant_seed)
    if config is not None:
        assert config.speed_sensor == "tooth_wheel"
        assert math.isfinite(config.shaft_stiffness_nm_per_rad)
    loop = CompoundLoop(char)
    assert loop.compiled_step(DT) is not None
    python = _engagements(loop, config, _commands(), python=True)
    assert not kernel_calls
    compiled = _engagements(loop, config, _commands(), python=False)
    assert kernel_calls == [0] * len(_commands())
    _assert_same(compiled, python)


def _hold_region_loop(char):
    """A compound loop whose computed current is NaN for targets in 5.5..7 bar once the
    pressure is up: the compiled run must hand those samples to ``step``."""
    from numba import njit

    from ilc.pressure.base import CompiledStep
    from ilc.pressure.compound_kernel import compound_step

    @njit
    def holey(s, t, target, measured, dt, aux):
        u = compound_step(s, t, target, measured, dt, aux)
        return math.nan if 5.5 < target < 7.0 and measured > 2.0 else u

    class Holey(CompoundLoop):
        def _compute(self, target, measured, dt):
            return holey(self._state, self._tables, target, measured, dt, self._leak_for(dt))

        def compiled_step(self, dt_s):
            return CompiledStep(holey, self._state, self._tables, self._leak_for(dt_s),
                                self.current_max_a, self._held)

    return Holey(char)


def test_compiled_engagement_holds_as_the_python_loop(char, caplog, kernel_calls):
    """Samples with a NaN computed current go through ``step``: the same engagements, held
    steps and warnings as the Python loop; the compiled run resumes after each."""
    logs = []
    runs = []
    for python in (True, False):
        loop = _hold_region_loop(char)
        with caplog.at_level(logging.WARNING, logger="ilc.pressure"):
            caplog.clear()
            runs.append(_engagements(loop, None, _commands()[:2], python=python))
            loop.reset()                                   # reports the held steps
        logs.append([(r.name, r.getMessage()) for r in caplog.records
                     if r.name in ("ilc.pressure", "plant")])
    _assert_same(runs[1], runs[0])
    assert [f for *_, f in runs[0][0]] == [320, 80]
    assert logs[1] == logs[0] and len(logs[0]) == 4
    assert len(kernel_calls) > 2 and kernel_calls[0] == 0  # resumed after held samples


def test_loops_without_a_usable_compiled_step_run_in_python(char, caplog, kernel_calls):
    """A loop without the hook, one whose hook returns None, a subclass or an instance with
    its own arithmetic, and a hook that breaks the contract (logged once) run ``step``."""
    class Proportional:                                    # the bare protocol
        def reset(self):
            pass

        def step(self, target_bar, measured_bar, dt_s):
            return min(max(0.3 + 0.05 * (target_bar - measured_bar), 0.0), 1.2)

    e = make_bench(pressure_loop=Proportional(), seed=1).engage(np.full(80, 6.0), 0.01,
                                                                kind="pressure")
    assert np.all(np.isfinite(e.measurement.pressure_bar)) and e.truth.pressure_bar[-1] > 1.0

    class NoHook(CompoundLoop):
        def compiled_step(self, dt_s):
            return None

    class OwnArithmetic(CompoundLoop):
        def _compute(self, target, measured, dt):
            return 0.5 * super()._compute(target, measured, dt)

    class BadHook(CompoundLoop):
        def compiled_step(self, dt_s):
            return super().compiled_step(dt_s)._replace(function=lambda *a: 0.0)

    def patched(c):                                        # an instance's own step
        loop = CompoundLoop(c)
        step = loop.step
        loop.step = lambda t, m, dt: step(t, m, dt)
        return loop

    assert OwnArithmetic(char).compiled_step(DT) is None and patched(char).compiled_step(DT) is None
    cmds = _commands()[:1]
    for make in (NoHook, OwnArithmetic, BadHook, patched):
        with caplog.at_level(logging.WARNING, logger="plant"):
            caplog.clear()
            got = _engagements(make(char), None, cmds + cmds, python=False)
        warned = [r for r in caplog.records if "compiled step not used" in r.getMessage()]
        assert len(warned) == (1 if make is BadHook else 0), make
        _assert_same(got, _engagements(make(char), None, cmds + cmds, python=True))
    assert not kernel_calls


def test_a_current_of_text_or_bool_is_no_current(char, caplog, kernel_calls):
    """float("0.5") and float(True) made a loop's text or bool a current of 0.5 or 1 A, and a
    hook's text or bool current limit a number; both are refused now."""
    class Text:
        def reset(self):
            pass

        def step(self, target_bar, measured_bar, dt_s):
            return "0.5"

    class Flag(Text):
        def step(self, target_bar, measured_bar, dt_s):
            return True

    for loop in (Text(), Flag()):
        with pytest.raises(ValueError, match="not a current in A"):
            make_bench(pressure_loop=loop, seed=1).engage(np.full(80, 6.0), 0.01,
                                                           kind="pressure")

    class TextLimit(CompoundLoop):
        def compiled_step(self, dt_s):
            return super().compiled_step(dt_s)._replace(current_max_a="1.2")

    cmds = _commands()[:1]
    with caplog.at_level(logging.WARNING, logger="plant"):
        got = _engagements(TextLimit(char), None, cmds, python=False)
    assert any("compiled step not used" in r.getMessage() and "text or bool" in r.getMessage()
               for r in caplog.records)
    _assert_same(got, _engagements(TextLimit(char), None, cmds, python=True))
    assert not kernel_calls

