"""ilc.speeds: period-timed tooth-wheel readings re-timed; encoders pass unchanged."""

from __future__ import annotations

import numpy as np

from ilc.speeds import condition_measurement, is_period_timed, retime_period_speed
from plant import make_bench
from plant.interface import Measurement


def period_sensor(t: np.ndarray, angle: np.ndarray, teeth: int, min_speed: float = 2.0):
    """An ideal period-timed tooth wheel: at each edge the mean speed over the last tooth
    interval, held; zero until two edges and after a timeout of one pitch at min_speed."""
    pitch = 2 * np.pi / teeth
    edges_k = np.flatnonzero(np.diff(np.floor(angle / pitch)) > 0) + 1
    # edge times by linear interpolation of the angle
    te = []
    for k in edges_k:
        target = np.floor(angle[k] / pitch) * pitch
        frac = (target - angle[k - 1]) / (angle[k] - angle[k - 1])
        te.append(t[k - 1] + frac * (t[k] - t[k - 1]))
    te = np.array(te)
    out = np.zeros_like(t)
    for i in range(1, te.size):
        k = np.searchsorted(t, te[i])
        stop = np.searchsorted(t, te[i + 1]) if i + 1 < te.size else t.size
        hold_until = np.searchsorted(t, te[i] + pitch / min_speed)
        out[k:min(stop, hold_until)] = pitch / (te[i] - te[i - 1])
    return out


def test_constant_acceleration_from_rest_is_re_timed_to_the_true_speed():
    t = np.arange(0.0, 1.0, 1e-3)
    tc, alpha = 0.2, 40.0  # rad/s^2: a slow start, as after a gentle contact
    speed = np.where(t > tc, alpha * (t - tc), 0.0)
    angle = np.cumsum(speed) * 1e-3
    held = period_sensor(t, angle, teeth=60)
    assert is_period_timed(held)
    retimed = retime_period_speed(t, held)
    late = t > 0.5  # once the wheel reads: within 2 % of the true speed (held: ~half a
    err_held = np.max(np.abs(held[late] - speed[late]))  # tooth interval late)
    err_new = np.max(np.abs(retimed[late] - speed[late]))
    assert err_new < 0.02 * speed[late].max() and err_new < 0.5 * err_held
    # the first reading comes after two edges: re-timed, the speed starts before it
    first = np.flatnonzero(held > 0)[0]
    assert np.flatnonzero(retimed > 0)[0] < first


def test_a_fine_wheel_at_speed_is_told_from_an_encoder_by_its_slow_samples():
    """120 teeth driven up to 50 rad/s: at speed a new reading nearly every sample, so the
    whole record looks like an encoder's; below half the speed it holds its readings."""
    t = np.arange(0.0, 1.5, 1e-3)
    speed = np.where(t > 0.1, np.minimum(80.0 * (t - 0.1), 50.0), 0.0)
    held = period_sensor(t, np.cumsum(speed) * 1e-3, teeth=120)
    assert not is_period_timed(held)
    assert is_period_timed(held, max_speed_rad_s=25.0)
    e = make_bench(seed=1).engage(np.full(100, 0.6), 0.01, kind="current")
    assert not is_period_timed(e.measurement.speed_out_rad_s, max_speed_rad_s=25.0)


def test_encoders_pass_unchanged():
    e = make_bench(seed=1).engage(np.full(100, 0.6), 0.01, kind="current")
    m = e.measurement
    assert not is_period_timed(m.speed_out_rad_s) and not is_period_timed(m.speed_in_rad_s)
    assert condition_measurement(m) is m


def test_tooth_wheels_of_the_simulator_are_re_timed():
    e = make_bench(seed=1, speed_sensor="tooth_wheel").engage(np.full(150, 0.7), 0.01,
                                                               kind="current")
    m = e.measurement
    assert is_period_timed(m.speed_out_rad_s)
    c = condition_measurement(m)
    assert isinstance(c, Measurement) and c is not m
    moving = e.truth.t > 1.0
    true_hub = e.truth.speed_hub_rad_s if e.truth.speed_hub_rad_s is not None \
        else e.truth.speed_out_rad_s
    err_raw = np.median(np.abs(m.speed_out_rad_s[moving] - true_hub[moving]))
    err_new = np.median(np.abs(c.speed_out_rad_s[moving] - true_hub[moving]))
    assert err_new < err_raw  # closer to the truth than the held readings
    # and while the clutch slips, where the speed changes and the lag of held readings
    # matters (0.70 rad/s held, 0.10 re-timed)
    t = e.truth.t
    slipping = (t > e.truth.contact_time_s) & (t < e.truth.lockup_time_s)
    err_raw_s = np.median(np.abs(m.speed_out_rad_s[slipping] - true_hub[slipping]))
    err_new_s = np.median(np.abs(c.speed_out_rad_s[slipping] - true_hub[slipping]))
    assert slipping.sum() > 100 and err_new_s < 0.5 * err_raw_s
    np.testing.assert_array_equal(c.pressure_bar, m.pressure_bar)


def test_a_fine_wheel_or_a_2_ms_logger_is_re_timed_by_its_slow_samples():
    """The same 120-tooth record as above through condition_measurement, and a 60-tooth
    record logged every 2 ms (every other sample of the simulator's): neither looks
    period-timed over the whole record, both are re-timed."""
    t = np.arange(0.0, 1.5, 1e-3)
    speed = np.where(t > 0.1, np.minimum(80.0 * (t - 0.1), 50.0), 0.0)
    held = period_sensor(t, np.cumsum(speed) * 1e-3, teeth=120)
    n = t.size
    m = Measurement(t=t, current_a=np.zeros(n), pressure_bar=np.zeros(n),
                    speed_in_rad_s=np.full(n, 50.0), speed_out_rad_s=held,
                    temperature_c=np.full(n, 40.0))
    assert not is_period_timed(held)
    c = condition_measurement(m)
    assert c.speed_out_rad_s is not held
    slipping = (t > 0.2) & (t < 0.6)
    assert (np.median(np.abs(c.speed_out_rad_s[slipping] - speed[slipping]))
            < 0.5 * np.median(np.abs(held[slipping] - speed[slipping])))
    e = make_bench(seed=1, speed_sensor="tooth_wheel").engage(np.full(150, 0.7), 0.01,
                                                               kind="current")
    m2 = Measurement(**{f: getattr(e.measurement, f)[::2] for f in (
        "t", "current_a", "pressure_bar", "speed_in_rad_s", "speed_out_rad_s",
        "temperature_c")})
    assert not is_period_timed(m2.speed_out_rad_s)
    assert condition_measurement(m2).speed_out_rad_s is not m2.speed_out_rad_s
