"""The jerk guard: the LP's margin removed where the sensors can watch the jerk, each phase
backed off where the measured jerk is too high (docs/design-notes.md, "The ramp from
contact"; an extension, off in both presets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ilc import LearningController, presets
from ilc.config import JerkGuard
from ilc.lowlevel import LowLevelResult, ramp_samples
from ilc.speeds import output_jerk_rad_s3
from plant.interface import Measurement

TS = 0.001
W_IN = 50.0  # rad/s; the comfort limit is 12 /s^2 x 50 rad/s = 600 rad/s^3


def _measurement(t_contact_s: float, jerk_rad_s3: float, ramp_s: float,
                 t_switch_s: float | None = None, slip_jerk_rad_s3: float = 0.0
                 ) -> Measurement:
    """A rigid driveline read by encoders: the output acceleration rises at
    ``jerk_rad_s3`` from contact for ``ramp_s``; from ``t_switch_s`` (if given) it changes
    at ``slip_jerk_rad_s3`` for 0.1 s more (a slip-phase jerk)."""
    t = np.arange(0.0, 1.0, TS)
    accel = jerk_rad_s3 * np.clip(t - t_contact_s, 0.0, ramp_s)
    if t_switch_s is not None:
        accel = accel + slip_jerk_rad_s3 * np.clip(t - t_switch_s, 0.0, 0.1)
    w_out = np.minimum(np.cumsum(accel) * TS, W_IN)
    n = t.size
    return Measurement(t=t, current_a=np.zeros(n), pressure_bar=np.full(n, 3.0),
                       speed_in_rad_s=np.full(n, W_IN), speed_out_rad_s=w_out,
                       temperature_c=np.full(n, 40.0))


def _used(k1: int) -> LowLevelResult:
    """A plan whose contact was predicted at 0.2 s (the measurements' contact)."""
    return LowLevelResult(status="optimal", k1=k1, pressure_bar=np.full(k1 + 120, 5.0),
                          sample_time_s=0.01, t_start_pred_s=0.2)


def _guarded(**kw) -> LearningController:
    return LearningController(presets.default().replace(jerk_guard=JerkGuard(**kw)))


def test_output_jerk_of_a_constant_jerk_ramp():
    m = _measurement(0.2, 300.0, 0.3)
    j = output_jerk_rad_s3(m.t, m.speed_out_rad_s)
    mid = (m.t > 0.3) & (m.t < 0.4)  # well inside the ramp: the 10 Hz filter has settled
    assert np.allclose(j[mid], 300.0, rtol=0.02)
    assert np.all(np.isnan(output_jerk_rad_s3(m.t, np.full(m.t.size, np.nan))))


def test_measured_jerk_ratios_split_at_the_switch():
    ctl = LearningController()
    m = _measurement(0.2, 300.0, 0.1, t_switch_s=0.45, slip_jerk_rad_s3=-480.0)
    r_ramp, r_slip = ctl.measured_jerk_ratios(m, k1=40, t_start_s=0.2)  # K1* at 0.4 s
    # 300 and 480 of 600 rad/s^3; the 2nd-order 10 Hz filter overshoots a 0.1 s jerk pulse
    # by a few per cent
    assert r_ramp == pytest.approx(0.5, rel=0.08)
    assert r_slip == pytest.approx(0.8, rel=0.08)
    assert r_ramp >= 0.5 and r_slip >= 0.8
    assert all(math.isnan(r) for r in ctl.measured_jerk_ratios(m, 40, math.nan))


def test_guard_starts_at_the_budget_only_where_the_jerk_can_be_measured():
    ctl = _guarded()
    lp = ctl.config.lp
    assert (ctl.lp_sddot_max_per_s2, ctl.ramp_samples) == (8.0, 20)  # before the ff
    ctl._start_guard()
    # the comfort limit itself, and the ramp that spends it: 13 samples at 12 /s^2
    assert ctl.lp_sddot_max_per_s2 == 12.0
    assert ctl.ramp_samples == ramp_samples(12.0, 0.9, 0.01) == 13
    assert ctl.lp_spec().sddot_max_per_s2 == 12.0 and ctl.lp_spec().n_contact == 13
    assert lp.sddot_max_per_s2 == 8.0 and lp.n_contact == 20  # the configuration is kept
    blind = _guarded()
    blind.period_timed_speeds = True  # tooth wheels: the LP keeps its margin
    blind._start_guard()
    assert (blind.lp_sddot_max_per_s2, blind.ramp_samples) == (8.0, 20)
    assert blind.lp_spec() is blind.config.lp
    part = _guarded(start_fraction=10 / 12)
    part._start_guard()
    assert part.lp_sddot_max_per_s2 == pytest.approx(10.0) and part.ramp_samples == 15


def test_guard_backs_each_phase_off_never_forward_never_past_the_lp():
    ctl = _guarded()
    ctl._start_guard()
    hard_ramp = _measurement(0.2, 660.0, 0.13)  # ~1.1 x the limit from contact to K1*
    r_ramp, _ = ctl.measured_jerk_ratios(hard_ramp, 36, 0.2)
    assert 1.05 < r_ramp < 1.2
    ctl._guard_jerk(_used(36), hard_ramp, t_start=0.2, s1=0.9)
    # the ramp's jerk falls with 1/N^2: the N that would have given 0.9 of the limit
    assert ctl.ramp_samples == math.ceil(13 * math.sqrt(r_ramp / 0.9)) == 15
    assert ctl.lp_sddot_max_per_s2 == 12.0
    hard_slip = _measurement(0.2, 300.0, 0.1, t_switch_s=0.45, slip_jerk_rad_s3=-660.0)
    _, r_slip = ctl.measured_jerk_ratios(hard_slip, 36, 0.2)
    ctl._guard_jerk(_used(36), hard_slip, t_start=0.2, s1=0.9)
    assert ctl.ramp_samples == 15
    assert ctl.lp_sddot_max_per_s2 == pytest.approx(12.0 * 0.9 / r_slip)
    assert ctl.lp_sddot_max_per_s2 < 10.8
    a = ctl.lp_sddot_max_per_s2
    soft = _measurement(0.2, 300.0, 0.1, t_switch_s=0.45, slip_jerk_rad_s3=-300.0)
    ctl._guard_jerk(_used(36), soft, t_start=0.2, s1=0.9)  # room in both: nothing goes forward
    assert ctl.ramp_samples == 15 and ctl.lp_sddot_max_per_s2 == a
    barely = _measurement(0.2, 300.0, 0.1, t_switch_s=0.45, slip_jerk_rad_s3=-550.0)
    _, r = ctl.measured_jerk_ratios(barely, 36, 0.2)
    assert 0.95 < r < 1.0  # just over the guard's fraction: the step is at least 10 %
    ctl._guard_jerk(_used(36), barely, t_start=0.2, s1=0.9)
    assert ctl.lp_sddot_max_per_s2 == pytest.approx(max(0.9 * a, 8.0))
    for _ in range(20):
        ctl._guard_jerk(_used(40), hard_ramp, t_start=0.2, s1=0.9)
        ctl._guard_jerk(_used(40), hard_slip, t_start=0.2, s1=0.9)
    assert ctl.ramp_samples == 20 and ctl.lp_sddot_max_per_s2 == 8.0  # the LP's own
    # an engagement off plan teaches the guard nothing: the contact 40 ms from its
    # prediction, or the slip at K1* 0.03 below s1* (more torque than planned)
    off = _guarded()
    off._start_guard()
    off._guard_jerk(_used(36), hard_ramp, t_start=0.24, s1=0.9)
    off._guard_jerk(_used(36), hard_ramp, t_start=0.2, s1=0.87)
    assert (off.ramp_samples, off.lp_sddot_max_per_s2) == (13, 12.0)
    off._guard_jerk(_used(36), hard_ramp, t_start=0.2, s1=0.93)  # less torque: judged
    assert off.ramp_samples == 15
    rest = _guarded()
    rest._start_guard()
    rest.period_timed_speeds = True
    rest._guard_jerk(_used(36), hard_ramp, t_start=0.2, s1=0.9)
    assert rest.ramp_samples == 13


def test_jerk_guard_survives_a_state_round_trip():
    ctl = _guarded()
    ctl._start_guard()
    ctl.ramp_samples, ctl.lp_sddot_max_per_s2 = 15, 9.72
    again = LearningController.from_state_dict(ctl.state_dict())
    assert (again.ramp_samples, again.lp_sddot_max_per_s2) == (15, 9.72)
    old = ctl.state_dict()
    del old["ramp_samples"], old["lp_sddot_max_per_s2"]  # written before the guard existed
    again = LearningController.from_state_dict(old)
    assert (again.ramp_samples, again.lp_sddot_max_per_s2) == (20, 8.0)


@pytest.mark.parametrize("kw", [dict(jerk_fraction=0.0), dict(jerk_fraction=1.5),
                                dict(jerk_fraction=math.nan), dict(start_fraction=0.0),
                                dict(start_fraction=1.2), dict(sddot_step=0.0),
                                dict(sddot_step=1.0)])
def test_jerk_guard_refuses_bad_settings(kw):
    with pytest.raises(ValueError, match="JerkGuard"):
        JerkGuard(**kw)


def test_presets_have_no_guard():
    for cfg in (presets.paper(), presets.default(), presets.default("current")):
        assert cfg.jerk_guard is None and cfg.lp.n_contact == 20
        ctl = LearningController(cfg)
        ctl._start_guard()
        assert ctl.lp_spec() is cfg.lp


def test_sign_change_decay_is_kestens_rule():
    from ilc.laws import SignChangeDecay, update_inverse_gamma

    ctl = LearningController(presets.default().replace(gamma_decay=SignChangeDecay()))
    # C of eq. (2) late, early, late, early: the step shrinks as 1 / (1 + sign changes)
    assert [ctl._gamma_step_scale(c) for c in (0.3, -0.2, 0.4, -0.1)] == [
        1.0, 0.5, pytest.approx(1 / 3), 0.25]
    assert ctl._gamma_step_scale(0.0) == 1.0  # within the dead band: no step, no count
    assert ctl._gamma_step_scale(math.nan) == 1.0
    assert ctl._gamma_step_scale(0.2) == pytest.approx(1 / 5)  # a sign change after the nan
    assert ctl._gamma_step_scale(-1.0) == 1.0  # saturated: a real change, full speed again
    assert ctl._gamma_step_scale(-0.3) == 1.0
    again = LearningController.from_state_dict(ctl.state_dict())
    assert again._gamma_signs == ctl._gamma_signs == (-1, 0)
    # the scale multiplies the step of eq. (2)
    laws = ctl.config.laws
    full = update_inverse_gamma(5.0, 0.20, 0.23, laws)  # the contact came 30 ms late
    half = update_inverse_gamma(5.0, 0.20, 0.23, laws, step_scale=0.5)
    assert full > 5.0 and half - 5.0 == pytest.approx(0.5 * (full - 5.0))
    plain = LearningController(presets.default())
    assert [plain._gamma_step_scale(c) for c in (0.3, -0.3, 0.3)] == [1.0, 1.0, 1.0]
