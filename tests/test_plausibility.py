"""The sensor plausibility layer (ilc.plausibility) on real simulated engagements.

* Every fault kind of experiments.faults, injected into an engagement of the default bench
  (encoders) and of the transmission preset (60-tooth wheels, compliant shaft, governed
  input), is found in its channel, over its samples, and repaired or refused as documented.
* A repaired measurement is close to the clean twin (same bench seed, same noise): at most
  0.2 bar, 0.01 A, 2 rad/s (a tooth-wheel staircase step) anywhere.
* Clean engagements give no finding at all: the default and transmission benches at 40/70 C
  and 8.4/28.6 kg m2 with both sensors, and the random plants of seeds 0-49 (held out from
  tuning, which used seeds >= 1000) with both sensors, under pressure and current commands.
* Bad input raises ValueError.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from experiments.campaign import simulated_bench
from experiments.faults import Fault, FaultyBench
from ilc import presets
from ilc.plausibility import PlausibilityLimits, PlausibilityReport, check_measurement
from plant import BenchConfig, bench_preset, random_config
from plant.interface import Measurement

TS = 0.01
TOLERANCE = {"pressure_bar": 0.2, "current_a": 0.01, "speed_in_rad_s": 2.0,
             "speed_out_rad_s": 2.0, "temperature_c": 0.0}
"""Largest difference of a repaired measurement from its clean twin, channel units."""


def _ramp(points: list[tuple[float, float]]) -> np.ndarray:
    """A piecewise-linear command through (time s, value) points, at TS."""
    t = np.arange(int(round(points[-1][0] / TS))) * TS
    return np.interp(t, *zip(*points, strict=True))


LP_LIKE = {  # shaped like the optimiser's commands: fill, hold, ramp, release, dwell, clamp
    "pressure": _ramp([(0, 8.0), (0.149, 8.0), (0.15, 4.2), (0.37, 4.3), (0.6, 9.0), (0.66, 9.0),
                       (0.95, 3.8), (1.04, 3.8), (1.37, 12.0), (1.55, 12.0)]),
    "current": _ramp([(0, 1.19), (0.109, 1.19), (0.11, 0.35), (0.45, 0.5), (0.46, 0.48),
                      (0.88, 0.49), (1.02, 0.33), (1.12, 0.33), (1.6, 1.2), (1.89, 1.2)]),
}


def _commands(kind: str) -> list[np.ndarray]:
    ff = presets.default(kind).feedforward.command(TS)
    return [ff, LP_LIKE[kind]]


def _bench(cfg: BenchConfig, kind: str, seed: int = 0):
    return simulated_bench(cfg, seed=seed, inner_loop="compound" if kind == "pressure" else "none",
                           command_kind=kind)


def _check(e, previous=None, **kw) -> PlausibilityReport:
    return check_measurement(e.measurement, command=e.command,
                             command_sample_time_s=e.command_sample_time_s, command_kind=e.kind,
                             previous=previous, **kw)


# --- faults ----------------------------------------------------------------------------------
SENSOR_BENCHES = {"encoder": BenchConfig(), "tooth_wheel": bench_preset("transmission")}

# (fault, expected kind, expected action); "slip" and "pressure" stand for 50 ms after the
# output passes 10 rad/s and after the pressure passes 3 bar in the clean engagement
CASES = [
    (dict(kind="nan", channel="pressure_bar", start_s=0.3, duration_s=0.003), "nan", "repaired"),
    (dict(kind="nan", channel="pressure_bar", start_s=0.3, duration_s=0.02), "nan", "refused"),
    (dict(kind="nan", channel="speed_out_rad_s", start_s="slip", duration_s=0.004), "nan",
     "repaired"),
    (dict(kind="nan", channel="speed_in_rad_s", start_s=0.0, duration_s=0.004), "nan",
     "repaired"),
    (dict(kind="nan", channel="current_a", start_s=0.5, duration_s=0.1), "nan", "refused"),
    (dict(kind="dropout", channel="speed_out_rad_s", start_s="slip", duration_s=0.003),
     "dropout", "repaired"),
    (dict(kind="dropout", channel="speed_out_rad_s", start_s="slip", duration_s=0.05),
     "dropout", "refused"),
    (dict(kind="dropout", channel="speed_in_rad_s", start_s=0.2, duration_s=0.05), "dropout",
     "refused"),
    (dict(kind="dropout", channel="speed_in_rad_s", start_s=0.0, duration_s=0.05), "dropout",
     "refused"),
    (dict(kind="dropout", channel="pressure_bar", start_s="pressure", duration_s=0.003),
     "dropout", "repaired"),
    (dict(kind="dropout", channel="pressure_bar", start_s="pressure", duration_s=0.05),
     "dropout", "refused"),
    (dict(kind="spike", channel="pressure_bar", start_s=0.2, duration_s=0.6), "spike",
     "repaired"),
    (dict(kind="spike", channel="speed_out_rad_s", start_s=0.1, duration_s=0.8), "spike",
     "repaired"),
    (dict(kind="spike", channel="speed_out_rad_s", start_s=0.1, duration_s=0.8, width=3),
     "spike", "repaired"),
    (dict(kind="spike", channel="speed_in_rad_s", start_s=0.1, duration_s=0.8), "spike",
     "repaired"),
    (dict(kind="spike", channel="current_a", start_s=0.1, duration_s=0.8), "spike", "repaired"),
    (dict(kind="spike", channel="speed_out_rad_s", start_s=0.2, duration_s=0.9, count=20),
     "spike", "refused"),
    (dict(kind="spike", channel="speed_out_rad_s", start_s="slip", duration_s=0.3, width=5,
          amplitude=30.0, sign=1), "rate", "repaired"),
    (dict(kind="spike", channel="speed_out_rad_s", start_s="slip", duration_s=0.4, width=5,
          count=5, amplitude=30.0, sign=1), "rate", "refused"),
    (dict(kind="offset", channel="speed_out_rad_s", start_s="slip", amplitude=30.0), "rate",
     "refused"),
    (dict(kind="stuck", channel="pressure_bar", start_s="pressure"), "stuck", "refused"),
    (dict(kind="stuck", channel="pressure_bar", start_s="pressure", noise=0.02), "stuck",
     "refused"),
    (dict(kind="stuck", channel="speed_out_rad_s", start_s="slip"), "stuck", "refused"),
    (dict(kind="stuck", channel="speed_in_rad_s", start_s=0.2), "stuck", "refused"),
    (dict(kind="stuck", channel="current_a", start_s=0.2), "stuck", "refused"),
    (dict(kind="frozen", channel="pressure_bar", start_s=0.2), "frozen", "refused"),
    (dict(kind="frozen", channel="current_a", start_s=0.2), "frozen", "refused"),
    (dict(kind="frozen", channel="speed_out_rad_s", start_s=0.2), "frozen", "refused"),
    (dict(kind="offset", channel="pressure_bar", start_s=0.0, amplitude=0.8), "offset",
     "repaired"),
    (dict(kind="offset", channel="pressure_bar", start_s=0.0, amplitude=3.0), "offset",
     "refused"),
    (dict(kind="offset", channel="current_a", start_s=0.0, amplitude=0.05), "offset",
     "repaired"),
]


@pytest.fixture(scope="module", params=list(SENSOR_BENCHES))
def twin(request):
    """A clean and a faulty run of the same bench (seed 3): the previous engagement, the
    clean one, and a function giving that engagement with a fault injected."""
    cfg = SENSOR_BENCHES[request.param]
    command = LP_LIKE["pressure"]
    clean_bench = _bench(cfg, "pressure", seed=3)
    previous = clean_bench.engage(command, TS, kind="pressure")
    state = clean_bench.get_state()
    clean = clean_bench.engage(command, TS, kind="pressure")

    def faulty(fault: Fault, with_previous: bool = True):
        bench = _bench(cfg, "pressure", seed=3)
        if with_previous:  # the previous engagement runs clean, then the faulty one
            fb = FaultyBench(bench, {1: fault})
            fb.engage(command, TS, kind="pressure")
        else:  # the faulty engagement is the bench's first: no previous record to replay
            bench.set_state(state)
            fb = FaultyBench(bench, {0: fault})
        return fb.engage(command, TS, kind="pressure")

    return request.param, previous, clean, faulty


def _start(value, clean) -> float:
    m = clean.measurement
    if value == "slip":
        return float(m.t[np.flatnonzero(m.speed_out_rad_s >= 10.0)[0]]) + 0.05
    if value == "pressure":
        return float(m.t[np.flatnonzero(m.pressure_bar >= 3.0)[0]]) + 0.05
    return value


@pytest.mark.parametrize(("spec", "kind", "action"), CASES,
                         ids=[f"{c[0]['kind']}-{c[0]['channel']}-{i}" for i, c in
                              enumerate(CASES)])
def test_each_fault_is_found_and_handled(twin, spec, kind, action, request):
    sensor, previous, clean, faulty = twin
    if kind == "rate" and sensor == "tooth_wheel":
        # measured: the single 5-sample glitch is refused (not repaired), the five glitches
        # and the lasting 30 rad/s offset are not found at all; strict, so that a better
        # rate test shows up here
        request.applymarker(pytest.mark.xfail(strict=True, reason=(
            "a held tooth-wheel reading is judged over the time since it last changed: "
            "a 30 rad/s glitch or offset mostly stays within 20000 rad/s^2 there")))
    fault = Fault(**{**spec, "start_s": _start(spec["start_s"], clean)})
    e = faulty(fault)
    np.testing.assert_array_equal(e.truth.pressure_bar, clean.truth.pressure_bar)
    report = _check(e, previous.measurement)
    mine = [f for f in report.findings if f.kind == kind and f.channel == fault.channel]
    assert mine, report.summary()
    assert all(f.action == action for f in mine), report.summary()
    assert report.verdict == ("refused" if action == "refused" else "repaired"), report.summary()
    # the findings are where the fault is, and only in its channel
    k0 = int(round(fault.start_s / 0.001))
    k_end = (e.measurement.t.size if fault.duration_s is None
             else int(round((fault.start_s + fault.duration_s) / 0.001)))
    assert any(f.stop > k0 - 2 for f in mine), report.summary()
    assert all(f.start <= k_end + 2 for f in mine), report.summary()
    assert {f.channel for f in report.findings} == {fault.channel}, report.summary()
    if action == "refused":
        assert report.measurement is e.measurement
        return
    for ch, tol in TOLERANCE.items():
        err = np.max(np.abs(getattr(report.measurement, ch) - getattr(clean.measurement, ch)))
        assert err <= tol, f"{sensor} {ch}: repaired {err:.3g} from clean (> {tol})"


@pytest.mark.parametrize("channel", ["pressure_bar", "current_a"])
def test_frozen_without_a_previous_record_is_found_as_a_replay(twin, channel):
    _, _, clean, faulty = twin
    e = faulty(Fault("frozen", channel, start_s=0.3), with_previous=False)
    report = _check(e)
    assert report.refused
    assert any(f.kind == "frozen" and f.channel == channel for f in report.findings)


def test_summary_is_one_line_and_verdicts_are_consistent(twin):
    _, previous, clean, faulty = twin
    ok = _check(clean, previous.measurement)
    assert ok.verdict == "ok" and ok.measurement is clean.measurement
    assert ok.summary() == "ok: no findings"
    bad = _check(faulty(Fault("spike", "pressure_bar", start_s=0.2, duration_s=0.6)))
    line = bad.summary()
    assert line.startswith("repaired: pressure_bar spike") and "\n" not in line
    assert bad.measurement is not clean.measurement


# --- false alarms ----------------------------------------------------------------------------
def _no_findings(cfg: BenchConfig, label: str) -> list[str]:
    bad = []
    for kind in ("pressure", "current"):
        bench = _bench(cfg, kind)
        previous = None
        for u in _commands(kind):
            e = bench.engage(u, TS, kind=kind)
            for report in (_check(e, previous), check_measurement(e.measurement)):
                if report.findings:
                    bad.append(f"{label} {kind}: {report.summary()}")
            previous = e.measurement
    return bad


def test_no_findings_on_the_paper_grid_of_both_benches():
    bad = []
    for name, temp, inertia, sensor in itertools.product(
            ("default", "transmission"), (40.0, 70.0), (8.4, 28.6), ("encoder", "tooth_wheel")):
        cfg = bench_preset(name, temperature_c=temp, inertia_kgm2=inertia, speed_sensor=sensor)
        bad += _no_findings(cfg, f"{name} {temp:g} C {inertia} kg m2 {sensor}")
    assert not bad, "\n".join(bad)


def test_no_false_alarms_on_held_out_plants_0_to_49_with_both_sensors():
    bad = []
    for seed in range(50):
        for sensor in ("encoder", "tooth_wheel"):
            cfg = random_config(seed).replace(speed_sensor=sensor)
            bad += _no_findings(cfg, f"seed {seed} {sensor}")
    assert not bad, "\n".join(bad)


def test_tooth_wheel_zeros_and_staircase_are_legitimate():
    cfg = bench_preset("transmission", tooth_wheel_teeth=30)
    e = _bench(cfg, "pressure").engage(LP_LIKE["pressure"], TS, kind="pressure")
    w = e.measurement.speed_out_rad_s
    assert w[0] == 0.0 and np.any(np.diff(w[:400]) == 0)  # at rest, then a staircase
    assert _check(e).verdict == "ok"


# --- bad input -------------------------------------------------------------------------------
def _measurement(n: int = 100, **over) -> Measurement:
    base = dict(t=np.arange(n) * 0.001, current_a=np.zeros(n), pressure_bar=np.zeros(n),
                speed_in_rad_s=np.full(n, 50.0), speed_out_rad_s=np.zeros(n),
                temperature_c=np.full(n, 40.0))
    return Measurement(**{**base, **over})


@pytest.mark.parametrize(("make", "match"), [
    (lambda: _measurement(pressure_bar=np.zeros(99)), "differ in length"),
    (lambda: _measurement(5), "at least"),
    (lambda: _measurement(current_a=np.zeros((100, 1))), "1-D"),
    (lambda: _measurement(t=np.arange(100)[::-1] * 0.001), "increase"),
    (lambda: _measurement(t=np.full(100, np.nan)), "NaN"),
])
def test_bad_measurements_raise(make, match):
    with pytest.raises(ValueError, match=match):
        check_measurement(make())


def test_bad_arguments_raise():
    m = _measurement()
    with pytest.raises(ValueError, match="Measurement"):
        check_measurement(dataclasses.asdict(m))
    with pytest.raises(ValueError, match="command_sample_time_s"):
        check_measurement(m, command=np.zeros(10))
    with pytest.raises(ValueError, match="finite"):
        check_measurement(m, command=np.full(10, np.nan), command_sample_time_s=0.01)
    with pytest.raises(ValueError, match="command_kind"):
        check_measurement(m, command_kind="voltage")
    with pytest.raises(ValueError, match="previous"):
        check_measurement(m, previous=np.zeros(3))
    assert check_measurement(m, limits=PlausibilityLimits()).verdict == "ok"


# --- what a user's bench may send ---------------------------------------------------------
def test_lists_and_integer_arrays_are_measurements_too():
    clean = _bench(BenchConfig(), "pressure").engage(LP_LIKE["pressure"], TS, kind="pressure")
    m = clean.measurement
    as_lists = dataclasses.replace(m, **{f.name: getattr(m, f.name).tolist()
                                         for f in dataclasses.fields(m)})
    report = check_measurement(as_lists, command=clean.command, command_sample_time_s=TS)
    assert report.verdict == _check(clean).verdict
    assert isinstance(report.measurement.pressure_bar, np.ndarray)
    np.testing.assert_array_equal(report.measurement.pressure_bar, m.pressure_bar)


def test_a_fast_fill_is_not_an_offset():
    # an orifice-fed piston raises the line within a millisecond of the fill command: only
    # the sample taken before the command acts is at rest (the window used to be 3 samples)
    n = 200
    p = np.zeros(n)
    p[1:] = np.minimum(0.4 * np.arange(1, n), 6.0)
    m = _measurement(n, pressure_bar=p)
    report = check_measurement(m, command=np.full(20, 12.0), command_sample_time_s=0.01)
    assert report.verdict == "ok", report.summary()
    shifted = dataclasses.replace(m, pressure_bar=p + 0.5)
    report = check_measurement(shifted, command=np.full(20, 12.0), command_sample_time_s=0.01)
    assert [f.kind for f in report.findings] == ["offset"]
    np.testing.assert_allclose(report.measurement.pressure_bar, p)


@pytest.mark.parametrize(("channel", "factor"), [("speed_out_rad_s", 60.0 / (2.0 * np.pi)),
                                                 ("speed_out_rad_s", -1.0),
                                                 ("speed_in_rad_s", -1.0)])
def test_a_speed_in_the_wrong_unit_or_sign_is_refused(channel, factor):
    clean = _bench(BenchConfig(), "pressure").engage(LP_LIKE["pressure"], TS, kind="pressure")
    m = clean.measurement
    wrong = dataclasses.replace(m, **{channel: getattr(m, channel) * factor})
    report = check_measurement(wrong, command=clean.command, command_sample_time_s=TS)
    assert report.refused
    assert [(f.channel, f.kind) for f in report.findings if f.kind == "scale"] == [
        (channel, "scale")], report.summary()
    assert ("rpm" in report.summary()) == (factor > 0)


QUIET_COARSE = BenchConfig(pressure_noise_bar=0.005, pressure_resolution_bar=0.05)
"""A quiet pressure sensor read in 0.05 bar steps (an 8-bit channel): its noise is a tenth
of a step."""


def test_a_quiet_sensor_read_in_coarse_steps_is_neither_stuck_nor_frozen():
    # the loop holds 6.5 bar for 0.6 s while the clutch slips: the reading stays exactly
    # 6.50 (it was refused as stuck, "the slip moves by 0.83"); and an engagement repeats
    # the one before it exactly wherever the plant does (it was refused as frozen, 35-71
    # samples equal to the previous record). A campaign on this sensor (campaign seed 4)
    # had 13 engagements refused and ended at 2027 rad/s3; it converges at 8 now.
    plateau = _ramp([(0, 8.0), (0.1, 8.0), (0.101, 4.2), (0.3, 4.3), (0.301, 6.5), (0.9, 6.5),
                     (1.2, 12.0), (1.5, 12.0)])
    e = _bench(QUIET_COARSE, "pressure").engage(plateau, TS, kind="pressure")
    assert np.ptp(e.measurement.pressure_bar[400:900]) == 0.0  # exactly constant ...
    assert e.truth.slip[400] - e.truth.slip[899] > 0.5        # ... while the slip moves
    assert _check(e).verdict == "ok", _check(e).summary()
    ramps = _ramp([(0, 8.0), (0.1, 8.0), (0.101, 4.2), (0.3, 4.3), (0.45, 6.5), (0.8, 6.5),
                   (1.1, 12.0), (1.5, 12.0)])
    for seed in (0, 2):
        bench = _bench(QUIET_COARSE, "pressure", seed=seed)
        first = bench.engage(ramps, TS, kind="pressure")
        second = bench.engage(ramps, TS, kind="pressure")
        assert _check(second, previous=first.measurement).verdict == "ok"
        # the same sensor replaying the previous record, or stuck through the ramps, is not
        replay = dataclasses.replace(second.measurement,
                                     pressure_bar=first.measurement.pressure_bar.copy())
        report = check_measurement(replay, command=second.command, command_sample_time_s=TS,
                                   command_kind="pressure", previous=first.measurement)
        assert ("pressure_bar", "frozen") in [(f.channel, f.kind) for f in report.findings]
        stuck_p = second.measurement.pressure_bar.copy()
        stuck_p[300:] = stuck_p[300]
        stuck = dataclasses.replace(second.measurement, pressure_bar=stuck_p)
        report = check_measurement(stuck, command=second.command, command_sample_time_s=TS,
                                   command_kind="pressure")
        assert ("pressure_bar", "stuck") in [(f.channel, f.kind) for f in report.findings]


NOISE_FREE = BenchConfig(pressure_noise_bar=0.0, pressure_resolution_bar=0.0)
"""A simulated bench without pressure noise or quantisation: deterministic to the bit."""


def test_a_deterministic_bench_repeating_itself_is_not_frozen():
    # under a command equal to the previous one up to 0.6 s, a noise-free bench repeats its
    # record to the bit up to there (and with the campaign's commands, which share a long
    # start, 6 of 13 engagements were refused as frozen, 1380-1550 samples)
    a = _ramp([(0, 8.0), (0.1, 8.0), (0.101, 4.2), (0.3, 4.3), (0.45, 6.5), (0.6, 6.5),
               (1.1, 12.0), (1.5, 12.0)])
    b = a.copy()
    b[60:] = np.minimum(b[60:] + 0.5, 12.0)
    bench = _bench(NOISE_FREE, "pressure")
    first = bench.engage(a, TS, kind="pressure")
    for cmd in (a, b):
        e = bench.engage(cmd, TS, kind="pressure")
        kw = dict(command=cmd, command_sample_time_s=TS, command_kind="pressure",
                  previous=first.measurement)
        assert check_measurement(e.measurement, **kw, previous_command=a).verdict == "ok"
        if cmd is a:  # without the previous command the repeat looked frozen
            assert "frozen" in [f.kind for f in check_measurement(e.measurement, **kw).findings]
    # the previous record replayed under the second command is still refused
    replay = check_measurement(first.measurement, command=b, command_sample_time_s=TS,
                               command_kind="pressure", previous=first.measurement,
                               previous_command=a)
    assert ("pressure_bar", "frozen") in [(f.channel, f.kind) for f in replay.findings]


def test_a_campaign_on_a_noise_free_bench_refuses_nothing():
    from experiments.campaign import new_campaign, run_campaign

    bench, state = new_campaign(iterations=12, temperature_c=40.0, inertia_kgm2=8.4,
                                bench_config=NOISE_FREE, seed=1)
    state = run_campaign(bench, state=state, plots=False)
    assert state.controller.refused_measurements == 0


def test_a_command_step_at_the_end_of_a_quiet_window_is_not_a_stuck_pressure():
    # held-out plant 005's plans release to 0 bar, then fill again at 0.34 s: the line
    # answers a few ms later, so the window 250-350 ms is quiet while the command in it
    # spans 8 bar. A window is judged by the command given in it up to 20 ms before its end
    # (stuck_command_lag_s), which its samples must answer: 9 engagements were refused
    n = 600
    rng = np.random.default_rng(1000)
    p = 0.2 + 0.02 * rng.standard_normal(n)
    p[346:] += np.minimum(0.5 * np.arange(1, n - 345), 5.0)  # 6 ms after the step
    cur = 0.001 * rng.standard_normal(n)
    cur[341:] += 0.55
    cmd = np.zeros(60)
    cmd[34:] = 8.0
    m = _measurement(n, pressure_bar=p, current_a=cur)
    report = check_measurement(m, command=cmd, command_sample_time_s=0.01,
                               command_kind="pressure")
    assert report.verdict == "ok", report.summary()
    # the same sensor stuck at 0.2 bar through the fill is refused
    stuck = dataclasses.replace(m, pressure_bar=0.2 + 0.02 * rng.standard_normal(n))
    report = check_measurement(stuck, command=cmd, command_sample_time_s=0.01,
                               command_kind="pressure")
    assert ("pressure_bar", "stuck") in [(f.channel, f.kind) for f in report.findings]


def test_a_compliant_hub_swinging_past_the_drum_is_not_a_scale_error():
    # tuning plant 1048 (a soft shaft, a 0.5 kg m2 hub behind a tooth wheel): after lock-up
    # the load's momentum drives the hub up to 1.45 times the drum's speed for 75-80 ms
    # while the clutch slips backwards, a command of its campaign; it was refused as "rpm for
    # rad/s" (held-out plants 065, 081 and 098 lost every engagement's learning to it)
    cmd = _ramp([(0, 7.92), (0.229, 7.92), (0.23, 6.03), (0.44, 5.69), (0.45, 4.17),
                 (0.46, 3.78), (0.66, 10.55), (0.74, 10.55), (0.75, 9.63), (0.77, 9.63),
                 (0.99, 2.34), (1.08, 2.34), (1.41, 12.0), (1.68, 12.0)])
    e = _bench(random_config(1048), "pressure").engage(cmd, TS, kind="pressure")
    m = e.measurement
    lim = PlausibilityLimits()
    over = (m.speed_in_rad_s >= lim.dropout_far_rad_s) & (
        m.speed_out_rad_s > (1.0 + lim.overspeed_max_fraction) * m.speed_in_rad_s)
    swing = np.flatnonzero(over)
    assert swing.size * 1e-3 > lim.scale_max_s  # the swing is longer than the old limit
    assert swing[-1] < m.t.size - 100  # ... and it ends: the hub locks again
    assert _check(e).verdict == "ok", _check(e).summary()
    # the same record from an output wheel with the wrong tooth count (1.3 times) is refused
    wrong = dataclasses.replace(m, speed_out_rad_s=m.speed_out_rad_s * 1.3)
    report = check_measurement(wrong, command=e.command, command_sample_time_s=TS,
                               command_kind="pressure")
    assert [(f.channel, f.kind) for f in report.findings] == [("speed_out_rad_s", "scale")]


# --- the replay search's candidate lags ------------------------------------------------------
def _replay_by_every_lag(x: np.ndarray, need: int, min_lag: int, min_distinct: int):
    """The replay search as specified: every lag, every run of equal samples."""
    from ilc.plausibility import _runs

    for lag in range(min_lag, x.size - need + 1):
        for a, b in _runs(x[lag:] == x[:-lag]):
            if b - a >= need and np.unique(x[a + lag:b + lag]).size >= min_distinct:
                return a + lag, b + lag, lag
    return None


def test_replay_candidate_lags_find_what_every_lag_finds():
    """The window index (:func:`ilc.plausibility._repeat_lags`) returns the same replay as
    a search over every lag: quantised noise, constant stretches, signed zeros, NaN and
    planted replays of 30-60 samples at lags of 10-900."""
    from ilc.plausibility import _Checker

    rng = np.random.default_rng(7)
    lim = PlausibilityLimits()
    found = 0
    for case in range(60):
        n = 1200
        x = np.round(rng.normal(0.0, 0.4, n).cumsum() * 20) / 20  # a 0.05 bar ADC step
        x[rng.integers(0, n - 200):][:150] = 0.0  # a stretch at rest
        if case % 3 == 0:
            x[:40] = -0.0
        if case % 5 == 0:
            x[rng.integers(0, n)] = np.nan
        if case % 2 == 0:
            lag, length = int(rng.integers(10, 900)), int(rng.integers(30, 60))
            a = int(rng.integers(0, n - lag - length))
            x[a + lag:a + lag + length] = x[a:a + length]
        m = Measurement(t=np.arange(n) * 1e-3, pressure_bar=x, current_a=np.zeros(n),
                        speed_in_rad_s=np.full(n, 100.0), speed_out_rad_s=np.zeros(n),
                        temperature_c=40.0)
        chk = _Checker(m, None, "pressure", None, lim)
        want = _replay_by_every_lag(x, lim.frozen_min_samples, lim.frozen_min_lag,
                                    lim.frozen_min_distinct)
        assert chk._replay(x) == want, case
        found += want is not None
    assert 20 <= found <= 45  # the planted replays are found, the noise alone is not


def test_a_previous_command_that_is_not_one_is_named():
    # a 2-D previous command was flattened and used, text parsed, and a NaN one blamed on
    # "command"; given without the previous record it was ignored
    a = _ramp([(0, 8.0), (0.1, 8.0), (0.101, 4.2), (0.3, 4.3), (0.45, 6.5), (0.6, 6.5),
               (1.1, 12.0), (1.5, 12.0)])
    bench = _bench(NOISE_FREE, "pressure")
    first, e = bench.engage(a, TS, kind="pressure"), bench.engage(a, TS, kind="pressure")
    kw = dict(command=a, command_sample_time_s=TS, command_kind="pressure",
              previous=first.measurement)
    for bad, match in [(np.stack([a, a]), "previous_command must be a 1-D array of real"),
                       (a.astype(str), "previous_command must be a 1-D array of real"),
                       (a + 0j, "previous_command must be a 1-D array of real"),
                       (np.full(a.size, np.nan), "previous_command must be non-empty"),
                       (np.zeros(0), "previous_command must be non-empty")]:
        with pytest.raises(ValueError, match=match):
            check_measurement(e.measurement, **kw, previous_command=bad)
    with pytest.raises(ValueError, match="needs previous and command"):
        check_measurement(e.measurement, command=a, command_sample_time_s=TS,
                          previous_command=a)
    with pytest.raises(ValueError, match="command must be a 1-D array of real"):
        check_measurement(e.measurement, **{**kw, "command": np.stack([a, a])})
    # a shorter previous command holds its last value: the same as the whole one here
    assert check_measurement(e.measurement, **kw, previous_command=a[:-5]).verdict == "ok"



def test_a_rig_without_an_oil_thermometer_is_learnt_from():
    """Temperature NaN throughout: every record was refused, though nothing the controller
    learns from reads the temperature. Now noted as not measured; a NaN pressure of the
    same length is still refused."""
    from experiments.campaign import run_campaign
    from ilc import LearningController

    ctl = LearningController()
    plan = ctl.feedforward_plan()
    m = simulated_bench(BenchConfig(), seed=0).engage(plan.command, TS, kind="pressure").measurement
    n = m.t.size
    blind = dataclasses.replace(m, temperature_c=np.full(n, np.nan))
    report = check_measurement(blind, command=plan.command, command_sample_time_s=TS)
    assert not report.refused and "not measured" in report.summary()
    nan_p = dataclasses.replace(m, pressure_bar=np.full(n, np.nan))
    assert check_measurement(nan_p, command=plan.command, command_sample_time_s=TS).refused

    class NoThermometer:
        def __init__(self):
            self._b = simulated_bench(BenchConfig(), seed=0)
            self.sample_time = self._b.sample_time

        def engage(self, command, command_sample_time, *, kind):
            e = self._b.engage(command, command_sample_time, kind=kind)
            m = e.measurement
            return dataclasses.replace(e, measurement=dataclasses.replace(
                m, temperature_c=np.full(m.t.size, np.nan)))

    state = run_campaign(NoThermometer(), iterations=2, plots=False)
    assert state.controller.refused_measurements == 0
    assert state.rows[-1]["lp_status"] == "optimal"
