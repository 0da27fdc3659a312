"""The ramp from contact: N from the jerk budget, lengthened where the measured jerk is high
(the opt-in extension of docs/design-notes.md, "The ramp from contact")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ilc import LearningController, presets
from ilc.config import ControllerConfig, RampGuard
from ilc.lowlevel import LowLevelResult, ramp_samples
from ilc.speeds import output_jerk_rad_s3
from plant.interface import Measurement

TS = 0.001
W_IN = 50.0  # rad/s; the comfort limit is 12 /s^2 x 50 rad/s = 600 rad/s^3


def _measurement(t_contact_s: float, jerk_rad_s3: float, ramp_s: float) -> Measurement:
    """Output speed of a clutch whose acceleration rises at ``jerk_rad_s3`` from contact for
    ``ramp_s``, then stays (a rigid driveline read by an encoder)."""
    t = np.arange(0.0, 1.0, TS)
    tau = np.clip(t - t_contact_s, 0.0, ramp_s)
    accel = jerk_rad_s3 * tau
    w_out = np.cumsum(accel) * TS
    n = t.size
    return Measurement(t=t, current_a=np.zeros(n), pressure_bar=np.full(n, 3.0),
                       speed_in_rad_s=np.full(n, W_IN), speed_out_rad_s=w_out,
                       temperature_c=np.full(n, 40.0))


def _used(k1: int, n: int, p_contact_bar: float) -> LowLevelResult:
    p = np.full(k1 + 120, 5.0)
    p[k1 - n] = p_contact_bar
    return LowLevelResult(status="optimal", k1=k1, pressure_bar=p, sample_time_s=0.01)


def test_output_jerk_of_a_constant_jerk_ramp():
    m = _measurement(0.2, 300.0, 0.3)
    j = output_jerk_rad_s3(m.t, m.speed_out_rad_s)
    mid = (m.t > 0.3) & (m.t < 0.4)  # well inside the ramp: the 10 Hz filter has settled
    assert np.allclose(j[mid], 300.0, rtol=0.02)
    assert np.all(np.isnan(output_jerk_rad_s3(m.t, np.full(m.t.size, np.nan))))


def test_measured_jerk_ratios_split_at_the_switch():
    ctl = LearningController()
    m = _measurement(0.2, 300.0, 0.3)  # 300 rad/s^3 = 0.5 of the limit, until 0.5 s
    r_ramp, r_slip = ctl.measured_jerk_ratios(m, k1=40, t_start_s=0.2)  # K1* at 0.4 s
    assert r_ramp == pytest.approx(0.5, rel=0.05)
    assert r_slip == pytest.approx(0.5, rel=0.05)
    assert all(math.isnan(r) for r in ctl.measured_jerk_ratios(m, 40, math.nan))


def _budget_ramp() -> ControllerConfig:
    """The default with the ramp that spends its budget and the guard (the extension)."""
    cfg = presets.default()
    n = ramp_samples(cfg.lp.sddot_max_per_s2, cfg.laws.s1_target, cfg.lp.sample_time_s)
    return cfg.replace(lp=cfg.lp.replace(n_contact=n), ramp_guard=RampGuard())


def test_budget_ramp_spends_the_budget_and_the_guard_lengthens_it():
    ctl = LearningController(_budget_ramp())
    assert ctl.ramp_samples == ctl.config.lp.n_contact == 16
    ctl.p1_bar = 5.0
    # a ramp that jerks at 1.1 x the limit: one sample more, p1 rescaled down so that the
    # slip at K1* stays (the sum of the pressure above the kiss point over the ramp)
    hard = _measurement(0.2, 660.0, 0.16)
    kiss = 2.5
    ctl.kiss_point_bar = lambda: kiss  # the slip model's kiss point (no models here)
    ctl._guard_ramp(_used(36, 16, 3.5), hard, t_start=0.2)
    assert ctl.ramp_samples == 17
    expected = 2 * kiss - 3.5 + 16 / 17 * (3.5 + 5.0 - 2 * kiss)
    assert ctl.p1_bar == pytest.approx(expected)
    assert 17 * ((3.5 + ctl.p1_bar) / 2 - kiss) == pytest.approx(16 * ((3.5 + 5.0) / 2 - kiss))
    assert ctl.lp_spec().n_contact == 17 and ctl.lp_spec().sddot_max_per_s2 == 8.0
    # within the limit: nothing changes
    soft = _measurement(0.2, 450.0, 0.16)
    ctl._guard_ramp(_used(36, 17, 3.5), soft, t_start=0.2)
    assert ctl.ramp_samples == 17
    # never beyond n_max (k1_min - 1 = 20), never with period-timed speeds
    for _ in range(10):
        ctl._guard_ramp(_used(40, ctl.ramp_samples, 3.5), hard, t_start=0.2)
    assert ctl.ramp_samples == 20
    rest = LearningController(_budget_ramp())
    rest.period_timed_speeds = True
    rest._guard_ramp(_used(36, 16, 3.5), hard, t_start=0.2)
    assert rest.ramp_samples == 16


def test_ramp_guard_survives_a_state_round_trip():
    ctl = LearningController(_budget_ramp())
    ctl.ramp_samples = 18
    again = LearningController.from_state_dict(ctl.state_dict())
    assert again.ramp_samples == 18 and again.lp_spec().n_contact == 18
    old = ctl.state_dict()
    del old["ramp_samples"]  # a state written before the guard existed
    assert LearningController.from_state_dict(old).ramp_samples == 16


@pytest.mark.parametrize("kw", [dict(jerk_fraction=0.0), dict(jerk_fraction=1.5),
                                dict(jerk_fraction=math.nan), dict(n_max=0),
                                dict(n_max=True), dict(n_max=2.5)])
def test_ramp_guard_refuses_bad_settings(kw):
    with pytest.raises(ValueError, match="RampGuard"):
        RampGuard(**kw)


def test_presets_have_no_guard_and_keep_n20():
    for cfg in (presets.paper(), presets.default(), presets.default("current")):
        assert cfg.ramp_guard is None and cfg.lp.n_contact == 20
        assert LearningController(cfg).lp_spec() is cfg.lp
