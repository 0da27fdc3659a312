"""Valve hysteresis characterisation (identification.hysteresis): experiments and fits."""

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from identification import (
    ValveCharacterisation,
    characterise_valve,
    run_experiment_1,
    run_experiment_2,
)
from identification.hysteresis import EXPERIMENT_1_PEAKS_A, triangle_command
from plant import make_bench
from plant.interface import Engagement, Measurement

FAST = {"rate_a_per_s": 0.05, "peaks_a": (1.2, 0.9, 0.6), "minima_a": (0.0, 0.3, 0.6)}


# --------------------------------------------------------------------------------------
# a synthetic bench: an ideal play (backlash) valve with a dead zone, known parameters
# --------------------------------------------------------------------------------------
class PlayBench:
    """Any object with the Bench protocol will do: here a play hysteresis in current.

    ``p = gain * (y - dead_zone)`` for ``y > dead_zone`` (else 0), where ``y`` follows the
    current through a play of total width ``play_a``. Measured pressure with noise.
    """

    sample_time = 0.001

    def __init__(self, gain=16.0, dead_zone=0.15, play_a=0.025, noise=0.01, seed=0):
        self.gain, self.dead_zone, self.play = gain, dead_zone, play_a
        self.noise = noise
        self.rng = np.random.default_rng(seed)

    def engage(self, command, command_sample_time, *, kind="current"):
        assert kind == "current"
        c = np.asarray(command, dtype=float)
        y = np.empty_like(c)
        state = 0.0
        half = self.play / 2
        for k, ck in enumerate(c):
            state = min(max(state, ck - half), ck + half)
            y[k] = state
        p = np.maximum(self.gain * (y - self.dead_zone), 0.0)
        t = np.arange(c.size) * self.sample_time
        zeros = np.zeros(c.size)
        m = Measurement(t=t, current_a=c.copy(),
                        pressure_bar=p + self.rng.standard_normal(c.size) * self.noise,
                        speed_in_rad_s=zeros + 50.0, speed_out_rad_s=zeros,
                        temperature_c=zeros + 40.0)
        return Engagement(command=c, command_sample_time_s=command_sample_time, kind=kind,
                          measurement=m)


@pytest.fixture(scope="module")
def play_char() -> ValveCharacterisation:
    return characterise_valve(PlayBench(), **FAST)


def test_play_bench_width_dead_zone_and_fits_are_recovered(play_char):
    # the play shifts the rising branch right by play/2: pressure width = gain * play
    assert play_char.hysteresis_width_bar == pytest.approx(16.0 * 0.025, rel=0.05)
    # pressure leaves zero when y = c - play/2 exceeds the dead zone; the estimate marks
    # where it crosses the 0.1 bar threshold (0.1 / 16 A further)
    assert play_char.dead_zone_current_a == pytest.approx(0.15 + 0.0125 + 0.1 / 16, abs=0.002)
    # a straight line is fitted exactly by the 4th-order polynomials
    assert play_char.ascending.rms_error_bar < 0.01
    assert play_char.descending.rms_error_bar < 0.01
    c = np.linspace(0.4, 1.0, 7)
    np.testing.assert_allclose(play_char.ascending.pressure(c), 16 * (c - 0.1625), atol=0.02)
    np.testing.assert_allclose(play_char.descending.pressure(c), 16 * (c - 0.1375), atol=0.02)
    # inverses invert
    p = np.array([2.0, 6.0, 10.0])
    np.testing.assert_allclose(play_char.ascending.pressure(play_char.ascending.current(p)), p,
                               atol=1e-3)
    # no pressure jump on a rising branch: no kiss point on this "valve"
    assert math.isnan(play_char.kiss_pressure_bar)


def test_play_bench_factor_tables_are_those_of_a_play(play_char):
    fmax, fmin = play_char.factor_maxima, play_char.factor_minima
    for ext in fmax.extremum_bar:
        assert fmax(ext, ext) == pytest.approx(1.0)  # the curve starts on the rising loop
        assert abs(fmax(ext - 1.0, ext)) < 0.1        # ... and soon runs on the falling one
    for ext in fmin.extremum_bar[fmin.extremum_bar > 1.0]:
        assert fmin(ext, ext) == pytest.approx(0.0)
        assert fmin(ext + 1.0, ext) == pytest.approx(1.0, abs=0.1)


def test_play_bench_steps_land_where_a_play_lands(play_char):
    # a play without dynamics does not overshoot: a step up ends on the rising loop
    land = play_char.landing
    assert land is not None
    assert land(1.0) == pytest.approx(1.0, abs=0.1)
    assert land(-1.0) == pytest.approx(0.0, abs=0.1)


# --------------------------------------------------------------------------------------
# experiments on the simulated bench (measured data only)
# --------------------------------------------------------------------------------------
def test_triangle_command_and_experiment_layout():
    cmd, sweeps = triangle_command([0.0, 1.2, 0.0, 1.1, 0.0], 0.1, 0.001, dwell_s=0.1)
    assert cmd.max() == pytest.approx(1.2) and cmd.min() == 0.0
    assert [s.direction for s in sweeps] == [1, -1, 1, -1]
    assert sweeps[0].stop - sweeps[0].start == 12000  # 1.2 A at 0.1 A/s, 1 kHz
    assert np.all(np.abs(np.diff(cmd)) <= 0.1 * 0.001 + 1e-12)
    with pytest.raises(ValueError, match="rate"):
        triangle_command([0.0, 1.0], 0.0, 0.001)
    assert EXPERIMENT_1_PEAKS_A == (1.2, 1.1, 1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4)


def test_experiments_1_and_2_peaks_and_minima():
    bench = PlayBench()
    x1 = run_experiment_1(bench, peaks_a=(1.2, 0.8), rate_a_per_s=0.2)
    assert [round(s.to_current_a, 3) for s in x1.sweeps] == [1.2, 0.0, 0.8, 0.0]
    x2 = run_experiment_2(bench, minima_a=(0.0, 0.5), rate_a_per_s=0.2)
    assert [round(s.to_current_a, 3) for s in x2.sweeps] == [1.2, 0.0, 1.2, 0.5, 1.2, 0.0]
    with pytest.raises(ValueError, match="below peak_a"):
        run_experiment_2(bench, minima_a=(1.3,))


@pytest.fixture(scope="module")
def sim_char() -> ValveCharacterisation:
    return characterise_valve(make_bench(seed=3), **FAST)


def test_simulated_valve_characterisation_figures(sim_char):
    # plant/config.py: hysteresis 0.4 bar nominal (flow forces narrow it), dead zone
    # ~0.13-0.15 A, ~16.5 bar/A, ~18.5 bar at 1.2 A, kiss point ~3 bar
    assert 0.3 < sim_char.hysteresis_width_bar < 0.45
    assert 0.12 < sim_char.dead_zone_current_a < 0.16
    assert 17.5 < sim_char.pressure_max_bar < 19.5
    assert 3.0 < sim_char.kiss_pressure_bar < 4.5
    asc, des = sim_char.ascending, sim_char.descending
    c = np.linspace(0.4, 1.0, 13)
    assert np.all(des.pressure(c) > asc.pressure(c))       # falling loop above rising one
    slope = np.diff(asc.pressure([0.5, 0.7]))[0] / 0.2
    assert 14.0 < slope < 19.0
    # the landing after fast steps: the other friction edge
    assert sim_char.landing(1.0) < 0.2 and sim_char.landing(-1.0) > 0.8


def test_eol_fits_are_accurate_above_the_kiss_point(sim_char):
    """Residuals of the 4th-order fits on the measured main loops between 4 and 16 bar."""
    x = sim_char.experiment_1
    sw = x.sweeps[0]  # the first rise, 0 -> 1.2 A: the ascending main loop
    c = x.current_smooth_a[sw.start:sw.stop]
    p = x.pressure_smooth_bar[sw.start:sw.stop]
    band = (p > 4.0) & (p < 16.0)
    res = p[band] - sim_char.ascending.pressure(c[band])
    assert np.sqrt(np.mean(res ** 2)) < 0.03


def test_width_follows_the_configured_friction():
    narrow = characterise_valve(make_bench(valve_hysteresis_width_bar=0.3, seed=1),
                                landing=False, **FAST)
    wide = characterise_valve(make_bench(valve_hysteresis_width_bar=0.5, seed=1),
                              landing=False, **FAST)
    assert wide.hysteresis_width_bar / narrow.hysteresis_width_bar == pytest.approx(
        0.5 / 0.3, rel=0.2)
    assert narrow.landing is None


def test_bench_returning_nan_is_an_error():
    class NanBench(PlayBench):
        def engage(self, command, command_sample_time, *, kind="current"):
            e = super().engage(command, command_sample_time, kind=kind)
            e.measurement.pressure_bar[10] = np.nan
            return e

    with pytest.raises(ValueError, match="non-finite"):
        run_experiment_1(NanBench(), peaks_a=(0.5,), rate_a_per_s=0.5)


def test_identification_never_imports_the_simulator():
    src = Path(__file__).resolve().parents[1] / "identification" / "hysteresis.py"
    tree = ast.parse(src.read_text())
    mods = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    mods |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    plant_mods = {m for m in mods if m and m.startswith("plant")}
    assert plant_mods == {"plant.interface"}


# --------------------------------------------------------------------------------------
# the quick characterisation (one slow traversal per main loop, excursions)
# --------------------------------------------------------------------------------------
def test_excursion_command_layout():
    from identification.hysteresis_quick import excursion_command

    cmd, sweeps = excursion_command((1.2, 0.8, 0.5), (0.0, 0.3), 1.2, 0.1, 0.001,
                                    excursion_a=0.04, excursion_rate_a_per_s=0.2, rejoin_a=0.02)
    roles = [s.role for s in sweeps]
    assert roles == ["up", "dip", "dip_back", "up", "dip", "dip_back", "up",
                     "down", "bump", "bump_back", "down"]
    assert [round(s.to_current_a, 3) for s in sweeps] == [0.5, 0.46, 0.48, 0.8, 0.76, 0.78,
                                                          1.2, 0.3, 0.34, 0.32, 0.0]
    assert cmd[0] == 0.0 and cmd[-1] == 0.0 and cmd.max() == pytest.approx(1.2)
    steps = np.abs(np.diff(cmd))
    assert steps.max() <= 0.2 * 0.001 + 1e-12                    # the excursions' rate
    for s in sweeps:                                              # the pieces tile the command
        assert np.all(np.diff(cmd[s.start - 1:s.stop]) * s.direction > 0)
    assert sweeps[-1].stop == cmd.size
    with pytest.raises(ValueError, match="rejoin"):
        excursion_command((1.2,), (0.0,), 1.2, 0.1, 0.001, excursion_a=0.02, rejoin_a=0.03)


def test_triangle_weights_count_the_traversals():
    from identification.hysteresis_quick import triangle_weights

    c = np.array([0.3, 0.55, 0.85, 1.15])
    peaks, minima = (1.2, 0.9, 0.6), (0.0, 0.3, 0.6)
    # rises 0 -> 1.2, 0.9, 0.6 (experiment 1), 0 -> 1.2 twice (experiment 2, from 0 A)
    np.testing.assert_array_equal(triangle_weights(c, 1, peaks, minima, 1.2), [5, 5, 4, 3])
    # falls 1.2 -> 0 (experiment 1), 1.2 -> 0, 0.3, 0.6 and the final 1.2 -> 0 (experiment 2)
    np.testing.assert_array_equal(triangle_weights(c, -1, peaks, minima, 1.2), [4, 4, 5, 5])


def test_a_noisy_current_feedback_beyond_the_triangles_still_weighs():
    # a current sensor with 10 mA of noise reads above the top peak and below 0 A: those
    # samples weighed zero and the fit refused them ("weights must be positive"), so a
    # campaign on BenchConfig(current_noise_a=0.01) ended in a traceback
    from identification.hysteresis_quick import characterise_valve_quick, triangle_weights
    from plant import BenchConfig

    peaks, minima = (1.2, 0.9, 0.6), (0.0, 0.3, 0.6)
    c = np.array([-0.004, 0.3, 1.15, 1.204])
    assert np.all(triangle_weights(c, 1, peaks, minima, 1.2) >= 1)
    assert np.all(triangle_weights(c, -1, peaks, minima, 1.2) >= 1)
    np.testing.assert_array_equal(triangle_weights(c, 1, peaks, minima, 1.2)[1:3], [5, 3])
    quiet = characterise_valve_quick(make_bench(seed=3))
    noisy = characterise_valve_quick(make_bench(BenchConfig(current_noise_a=0.01), seed=3))
    assert noisy.kiss_pressure_bar == pytest.approx(quiet.kiss_pressure_bar, abs=0.1)
    c = np.linspace(0.4, 1.1, 50)
    assert np.abs(noisy.ascending.pressure(c) - quiet.ascending.pressure(c)).max() < 0.2


@pytest.fixture(scope="module")
def play_quick() -> ValveCharacterisation:
    from identification.hysteresis_quick import characterise_valve_quick

    return characterise_valve_quick(PlayBench(), **FAST)


def test_quick_characterisation_of_a_play_agrees_with_the_triangles(play_char, play_quick):
    q, f = play_quick, play_char
    assert q.hysteresis_width_bar == pytest.approx(16.0 * 0.025, rel=0.05)
    assert q.dead_zone_current_a == pytest.approx(f.dead_zone_current_a, abs=0.002)
    c = np.linspace(0.4, 1.0, 7)
    np.testing.assert_allclose(q.ascending.pressure(c), f.ascending.pressure(c), atol=0.01)
    np.testing.assert_allclose(q.descending.pressure(c), f.descending.pressure(c), atol=0.01)
    for ext in q.factor_maxima.extremum_bar:
        assert q.factor_maxima(ext, ext) == pytest.approx(1.0)
        assert abs(q.factor_maxima(ext - 1.0, ext)) < 0.1
    for ext in q.factor_minima.extremum_bar[q.factor_minima.extremum_bar > 1.0]:
        assert q.factor_minima(ext + 1.0, ext) == pytest.approx(1.0, abs=0.1)
    assert q.landing(1.0) == pytest.approx(1.0, abs=0.1)
    # experiment_1: the two main loops, excursions cut out; experiment_2: the raw sweep
    assert [s.direction for s in q.experiment_1.sweeps] == [1, -1]
    assert {s.role for s in q.experiment_2.sweeps} == {"up", "dip", "dip_back", "down", "bump",
                                                       "bump_back"}


def test_quick_characterisation_agrees_with_the_full_one_on_the_simulated_valve():
    """The stated accuracy of the quick characterisation against ``characterise_valve``
    (the defaults of both, the same bench seed); measured: main loops within 0.0012 bar
    between 4 and 12 bar, landings within 0.03, Factor rows within 0.05 on average."""
    from identification.hysteresis_quick import characterise_valve_quick

    full = characterise_valve(make_bench(seed=3))
    quick = characterise_valve_quick(make_bench(seed=3))
    lo, hi = float(full.ascending.current(4.0)), float(full.ascending.current(12.0))
    c = np.linspace(lo, hi, 200)
    for a, b in ((full.ascending, quick.ascending), (full.descending, quick.descending)):
        assert np.abs(a.pressure(c) - b.pressure(c)).max() < 0.003   # bar, 4-12 bar
        c_all = np.linspace(0.15, 1.19, 200)
        assert np.abs(a.pressure(c_all) - b.pressure(c_all)).max() < 0.02
    assert quick.hysteresis_width_bar == pytest.approx(full.hysteresis_width_bar, rel=0.01)
    assert quick.kiss_pressure_bar == pytest.approx(full.kiss_pressure_bar, abs=0.05)
    assert quick.dead_zone_current_a == pytest.approx(full.dead_zone_current_a, abs=0.002)
    assert quick.pressure_max_bar == pytest.approx(full.pressure_max_bar, abs=0.05)
    np.testing.assert_allclose(quick.landing.sizes_bar, full.landing.sizes_bar)
    np.testing.assert_allclose(quick.landing.f_up, full.landing.f_up, atol=0.04)
    np.testing.assert_allclose(quick.landing.f_down, full.landing.f_down, atol=0.04)
    d = np.linspace(0.05, 4.0, 80)
    for tf, tq in ((full.factor_maxima, quick.factor_maxima),
                   (full.factor_minima, quick.factor_minima)):
        np.testing.assert_allclose(tq.extremum_bar, tf.extremum_bar, atol=0.06)
        for rf, rq in zip(tf.f, tq.f, strict=True):
            gap = np.interp(d, tf.distance_bar, rf) - np.interp(d, tq.distance_bar, rq)
            assert np.mean(np.abs(gap)) < 0.07
    # about a tenth of the bench time
    n_quick = quick.experiment_2.t.size + quick.experiment_3.t.size
    n_full = full.experiment_1.t.size + full.experiment_2.t.size + full.experiment_3.t.size
    assert n_quick < 0.12 * n_full


def test_valve_tests_stay_within_the_bench_current_range():
    """A test current beyond the bench's declared range (50 A against 1.2 A), NaN, a
    negative smoothing or a zero sample time is refused before the bench is engaged."""
    from identification.hysteresis import characterise_valve, triangle_command
    from identification.hysteresis_quick import characterise_valve_quick

    class Counting:
        def __init__(self):
            self.b, self.calls = make_bench(), 0
            self.sample_time, self.command_range = self.b.sample_time, self.b.command_range

        def engage(self, command, command_sample_time, *, kind):
            self.calls += 1
            return self.b.engage(command, command_sample_time, kind=kind)

    bench = Counting()
    for kw, match in ((dict(peaks_a=(50.0,)), "leave the bench's current range 0..1.2 A"),
                      (dict(peaks_a=(float("nan"),)), "finite"),
                      (dict(smoothing_s=-1.0), "smoothing_s")):
        with pytest.raises(ValueError, match=match):
            characterise_valve(bench, **kw)
    with pytest.raises(ValueError, match="leave the bench's current range"):
        characterise_valve_quick(bench, peaks_a=(0.8, 5.0))
    assert bench.calls == 0
    with pytest.raises(ValueError, match="sample_time_s"):
        triangle_command([0.0, 1.0], 0.02, 0.0)
    with pytest.raises(ValueError, match="would last"):
        triangle_command([0.0, 1.0], 1e-12, 0.001)
