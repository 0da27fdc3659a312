"""Measured metrics: the engagement time and jerk from the sensors against the true ones."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from experiments import metrics
from experiments.campaign import COLUMNS, _truth_columns
from experiments.metrics import (
    MEASURED_COLUMNS,
    MEASURED_ERROR,
    engagement_time_measured_s,
    max_abs_jerk_measured,
    measured_metrics,
    measured_vs_true,
    reconstruct_speed,
)
from ilc import LearningController, presets
from plant import BenchConfig, make_bench

CONTRACT = ["iteration", "engagement_time_s", "max_abs_jerk", "jerk_limit", "gamma", "p1_bar",
            "t_start_s", "t_start_predicted_s", "s1", "k1", "solve_time_s", "pressure_fit_pct",
            "slip_fit_pct"]


def _commands() -> dict[str, np.ndarray]:
    """Two current commands (A at 10 ms): the shipped feed-forward and a fill-ramp-clamp."""
    ff = LearningController(presets.default("current")).feedforward_plan().command
    ramp = np.concatenate([np.full(10, 0.9), np.full(10, 0.3), np.linspace(0.35, 0.8, 80),
                           np.full(60, 0.9)])
    return {"feedforward": ff, "ramp": ramp}


@pytest.fixture(scope="module")
def engagements():
    out = {}
    for name, cfg in (("40C 8.4", BenchConfig()),
                      ("70C 28.6", BenchConfig(temperature_c=70.0, inertia_kgm2=28.6)),
                      ("tooth 40C 8.4", BenchConfig(speed_sensor="tooth_wheel"))):
        bench = make_bench(cfg, seed=1)
        for cname, cmd in _commands().items():
            out[f"{name} {cname}"] = (cfg, bench.engage(cmd, 0.01, kind="current"))
    return out


def test_columns_appended_after_the_contract():
    from experiments.validation import VALIDATION_COLUMNS

    assert COLUMNS[:len(CONTRACT)] == CONTRACT
    n = len(VALIDATION_COLUMNS)  # the out-of-sample fits come last (issue 15)
    assert COLUMNS[-len(MEASURED_COLUMNS) - n:-n] == list(MEASURED_COLUMNS)
    assert COLUMNS[-n:] == list(VALIDATION_COLUMNS)


def test_measured_agree_with_true_within_the_stated_error(engagements):
    """Rigid driveline: engagement time within 10 ms; jerk 0.89-1.1 times the true one with
    encoders and 0.35-1.8 times with 60-tooth wheels (MEASURED_ERROR, the spread over 572
    engagements). These six, independently of that table: within 10 ms and 10 %."""
    for name, (cfg, e) in engagements.items():
        r = measured_vs_true(e)
        assert math.isfinite(r["engagement_time_s"]), name  # these synchronise
        key = "rigid, encoders" if cfg.speed_sensor == "encoder" else "rigid, 60-tooth wheels"
        bound = MEASURED_ERROR[key]
        assert abs(r["engagement_time_error_s"]) <= bound["engagement_time_s"], (name, r)
        lo, hi = bound["max_abs_jerk_ratio"]
        assert lo <= r["max_abs_jerk_ratio"] <= hi, (name, r)
        assert abs(r["engagement_time_error_s"]) <= 0.010, (name, r)
        assert 0.9 <= r["max_abs_jerk_ratio"] <= 1.1, (name, r)


def test_without_truth_true_columns_nan_and_measured_filled(engagements):
    _, e = engagements["40C 8.4 feedforward"]
    real = dataclasses.replace(e, truth=None)
    cols = _truth_columns(real)
    for k in ("engagement_time_s", "max_abs_jerk", "t_contact_true_s", "t_lockup_true_s",
              "time_to_contact_s"):
        assert math.isnan(cols[k]), k
    for k in MEASURED_COLUMNS:
        assert math.isfinite(cols[k]), k
    assert cols["engagement_time_measured_s"] == measured_metrics(e)[
        "engagement_time_measured_s"]  # the sensors alone: the same with truth or without


def test_measured_engagement_time_is_nan_without_synchronisation(engagements):
    _, e = engagements["40C 8.4 ramp"]
    m = e.measurement
    cut = m.t < 0.5  # before lock-up
    short = dataclasses.replace(
        e, command=e.command[:50], truth=None,
        measurement=dataclasses.replace(m, **{f.name: getattr(m, f.name)[cut]
                                              for f in dataclasses.fields(m)}))
    assert math.isnan(engagement_time_measured_s(short))
    assert math.isfinite(max_abs_jerk_measured(short))


def test_nan_samples_are_bridged(engagements):
    _, e = engagements["40C 8.4 feedforward"]
    m = e.measurement
    w = m.speed_out_rad_s.copy()
    w[400:403] = np.nan
    bad = dataclasses.replace(e, measurement=dataclasses.replace(m, speed_out_rad_s=w))
    a, b = measured_metrics(e), measured_metrics(bad)
    assert b["engagement_time_measured_s"] == pytest.approx(a["engagement_time_measured_s"],
                                                            abs=0.002)
    assert b["max_abs_jerk_measured"] == pytest.approx(a["max_abs_jerk_measured"], rel=0.05)


def _tooth_wheel(t: np.ndarray, angle: np.ndarray, teeth: int = 60) -> np.ndarray:
    """Period timing of a wheel: pitch / time between the last two edges, 0 before two."""
    pitch = 2 * np.pi / teeth
    edges = np.interp(np.arange(pitch, angle[-1], pitch), angle, t)
    out = np.zeros_like(t)
    for k, tk in enumerate(t):
        n = np.searchsorted(edges, tk, side="right")
        if n >= 2:
            out[k] = pitch / (edges[n - 1] - edges[n - 2])
    return out


def test_reconstruction_of_a_tooth_wheel_from_rest():
    """A shaft at rest until 0.1 s, then 40 rad/s^2: the wheel reads 0 until two edges have
    passed and holds each reading; the reconstruction starts from rest near the true start
    and follows the speed within a fraction of the period's speed change."""
    t = np.arange(0.0, 1.0, 0.001)
    speed = 40.0 * np.clip(t - 0.1, 0.0, None)
    angle = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * 0.001)])
    raw = _tooth_wheel(t, angle)
    rec = reconstruct_speed(t, raw)
    first = np.flatnonzero(raw > 0)[0]
    assert t[first] > 0.15  # the wheel's first reading comes late
    moving = np.flatnonzero(rec > 0)[0]
    assert 0.05 <= t[moving] <= 0.13
    late = t > 0.3
    assert np.max(np.abs(rec[late] - speed[late])) < 0.3
    assert np.max(np.abs(raw[late] - speed[late])) > 0.5  # the held readings lag


def test_reconstruction_keeps_an_encoder_signal():
    t = np.arange(0.0, 0.5, 0.001)
    w = 10.0 + np.sin(2 * np.pi * 3 * t) + 1e-3 * np.random.default_rng(0).standard_normal(
        t.size)
    rec = reconstruct_speed(t, w)
    assert np.max(np.abs(rec[5:-5] - np.interp(t[5:-5] + 0.0005, t, w))) < 0.01


# the reconstruction once written one reading at a time: the runs of plain readings placed at
# once must give the same numbers, bit for bit
def _reference_reconstruct(t_s: np.ndarray, speed_rad_s: np.ndarray) -> np.ndarray:
    """The loop of version 0.3, one reading at a time: the reference."""
    t = np.asarray(t_s, dtype=float)
    w = metrics._fill_gaps(speed_rad_s)
    if w.size < 3 or not np.isfinite(w).all():
        return w
    dt = float(t[1] - t[0])
    ch = np.flatnonzero(np.diff(w) != 0.0) + 1
    if ch.size == 0:
        return w
    tk, vk = t[ch], w[ch]
    before = np.concatenate([[w[0]], vk[:-1]])  # the reading each new one replaces
    gaps = np.diff(tk)
    use = (gaps >= 4 * dt - 1e-12) & (vk[1:] > 0) & (before[1:] > 0)
    pitch = float(np.median(vk[1:][use] * gaps[use])) if use.sum() >= 3 else math.nan
    xs, ys = [float(t[0])], [float(w[0])]
    last_pos = -1  # index in ch of the last positive reading
    for j in range(ch.size):
        v = float(vk[j])
        tj = float(tk[j])
        if v > 0 and before[j] <= 0:  # the first reading after zeros
            period = pitch / v if math.isfinite(pitch) else dt
            if last_pos >= 0 and tj - period <= float(tk[last_pos + 1]) + dt:
                # the zeros were a timeout, not a stop: this period spans them; drop them
                while len(xs) > 1 and ys[-1] <= 0:
                    xs.pop()
                    ys.pop()
                xs.append(max(tj - 0.5 * period, xs[-1]))
                ys.append(v)
            else:  # from rest (or after a stop): a linear start from 0
                start = max(tj - 2.4 * period, xs[-1])
                xs += [start, max(tj - 0.5 * period, start)]
                ys += [0.0, v]
            last_pos = j
        elif v > 0:
            prev = float(tk[j - 1]) if j else float(t[0])
            xs.append(max(0.5 * (tj + prev), xs[-1]))
            ys.append(v)
            last_pos = j
        else:  # a zero (timed out: below the sensor's minimum speed) or a negative reading
            xs.append(max(tj, xs[-1]))
            ys.append(v)
    # from the last reading's place to the end: its trend over the last 50 ms (a held value
    # would end the record with a drop in acceleration that no torque caused)
    xa, ya = np.asarray(xs), np.asarray(ys)
    tail = xa >= xa[-1] - 0.05
    slope = 0.0
    if tail.sum() >= 3 and np.ptp(xa[tail]) > 0 and (ya[tail] > 0).all():
        slope = float(np.polyfit(xa[tail], ya[tail], 1)[0])
    xs.append(max(float(t[-1]), xs[-1]))
    ys.append(ys[-1] + slope * (xs[-1] - xs[-2]))
    return np.interp(t, np.asarray(xs), np.asarray(ys))


def test_reconstruction_is_the_reading_by_reading_one_bit_for_bit():
    rng = np.random.default_rng(7)
    t = np.arange(800) * 1e-3
    cases = [np.linspace(0.0, 150.0, 800) + rng.normal(0, 0.05, 800)]  # an encoder
    for _ in range(200):  # held readings, zeros (timeouts, stops), negatives, gaps
        w = np.repeat(rng.choice([0.0, 0.0, 5.0, 10.0, 20.0, -3.0], size=80) * rng.random(80), 10)
        w[rng.integers(0, 800, 4)] = np.nan
        cases.append(w)
    for w in cases:
        assert np.array_equal(metrics.reconstruct_speed(t, w), _reference_reconstruct(t, w),
                              equal_nan=True)
