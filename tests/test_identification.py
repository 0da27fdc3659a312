"""Tests of the identification library: OE models, batch recursive OE, segmentation."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from scipy import signal
from scipy.optimize import least_squares

from identification import (
    BatchRecursiveOE,
    OutputErrorModel,
    block_average,
    contact_index_from_time,
    nrmse_fit,
    split_engagement,
)
from identification.segments import lockup_index

#: poles 0.9 and 0.7 +- 0.2j, DC gain 6.92, one sample of delay
TRUE = OutputErrorModel([0.05, 0.03, 0.01], [-2.3, 1.79, -0.477], 1)
THETA_TRUE = np.r_[TRUE.b, TRUE.f]


def excitation(rng: np.random.Generator, n: int, lo: float = -1.0, hi: float = 1.0) -> np.ndarray:
    """Random levels held for 2..9 samples."""
    return np.repeat(rng.uniform(lo, hi, n), rng.integers(2, 10, n))[:n]


def noisy(rng: np.random.Generator, y0: np.ndarray, level: float = 0.05) -> np.ndarray:
    return y0 + level * np.std(y0) * rng.standard_normal(y0.size)


def theta(model: OutputErrorModel) -> np.ndarray:
    return np.r_[model.b, model.f]


def rel_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def oe_least_squares(batches, x0, nb=3, nf=3, nk=1):
    """Batch nonlinear least-squares OE fit over all batches (each starting at rest)."""

    def residuals(x):
        m = OutputErrorModel(x[:nb], x[nb:nb + nf], nk)
        return np.concatenate([y - m.simulate(u) for u, y in batches])

    res = least_squares(residuals, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15,
                        x_scale="jac", max_nfev=2000)
    return res.x, 2.0 * res.cost


# ---------------------------------------------------------------------------- the model
def manual_simulation(m: OutputErrorModel, u, y_past, u_past):
    """Direct evaluation of F(q)(y - y0) = B(q)(u(k-nk) - u0) with explicit past values."""
    nf, m_u = m.nf, m.nb + m.nk - 1
    du = list(np.asarray(u_past, float) - m.u_offset) + list(np.asarray(u) - m.u_offset)
    dy = list(np.asarray(y_past, float) - m.y_offset)
    for k in range(len(u)):
        val = 0.0
        for j, bj in enumerate(m.b):
            val += bj * du[m_u + k - m.nk - j]
        for i, fi in enumerate(m.f, start=1):
            val -= fi * dy[nf + k - i]
        dy.append(val)
    return np.array(dy[nf:]) + m.y_offset


def test_simulate_matches_the_difference_equation_with_offsets_and_past_values():
    rng = np.random.default_rng(0)
    m = OutputErrorModel([0.2, -0.1, 0.05], [-1.2, 0.5, -0.06], 2, u_offset=0.13, y_offset=1.5)
    u = rng.uniform(0, 1, 60)
    y_past, u_past = [1.0, 2.0, 3.0], [0.4, 0.3, 0.2, 0.1]
    np.testing.assert_allclose(m.simulate(u, y_past=y_past, u_past=u_past),
                               manual_simulation(m, u, y_past, u_past), rtol=0, atol=1e-12)
    # scalar past values are held constant
    np.testing.assert_allclose(m.simulate(u, y_past=2.0, u_past=0.5),
                               manual_simulation(m, u, [2.0] * 3, [0.5] * 4), atol=1e-12)


def test_default_initial_conditions_are_rest_at_the_offsets():
    m = OutputErrorModel([0.2, 0.1], [-0.5], 1, u_offset=0.13, y_offset=2.0)
    np.testing.assert_allclose(m.simulate(np.full(20, 0.13)), 2.0, atol=1e-15)
    # with zero offsets: DESIGN.md's "zero initial conditions", y = B/F u(k - nk)
    m0 = OutputErrorModel([0.2, 0.1], [-0.5], 1)
    u = np.arange(10.0)
    np.testing.assert_allclose(m0.simulate(u), signal.lfilter([0, 0.2, 0.1], [1, -0.5], u),
                               atol=1e-12)


@pytest.mark.parametrize(("b", "f", "nk"), [
    ([0.05, 0.03, 0.01], [-2.3, 1.79, -0.477], 1),
    ([0.3, 0.2], [-1.1, 0.3, -0.02], 3),
    ([1.0, -0.4, 0.2, 0.1], [-0.5], 0),
])
def test_simulating_with_past_values_continues_a_longer_simulation(b, f, nk):
    rng = np.random.default_rng(1)
    m = OutputErrorModel(b, f, nk, u_offset=0.2, y_offset=-0.3)
    u = rng.uniform(-1, 1, 200)
    y = m.simulate(u)
    k0 = 77
    y_cont = m.simulate(u[k0:], y_past=y[k0 - m.nf:k0], u_past=u[k0 - m.n_u_past:k0])
    np.testing.assert_allclose(y_cont, y[k0:], rtol=0, atol=1e-12)


def test_state_from_past_agrees_with_past_values_and_with_dlsim():
    rng = np.random.default_rng(2)
    m = OutputErrorModel([0.05, 0.03, 0.01], [-2.3, 1.79, -0.477], 2, u_offset=0.1,
                         y_offset=0.5)
    u = rng.uniform(-1, 1, 150)
    y_past, u_past = [0.9, 1.1, 1.3], [0.2, -0.3, 0.4, 0.1]
    x0 = m.state_from_past(y_past, u_past)
    y_past_form = m.simulate(u, y_past=y_past, u_past=u_past)
    np.testing.assert_allclose(m.simulate(u, x0=x0), y_past_form, rtol=0, atol=1e-12)
    a, b, c, d = m.to_ss()
    _, y_ss, _ = signal.dlsim((a, b, c, d, 1.0), u - m.u_offset, x0=x0)
    np.testing.assert_allclose(y_ss[:, 0] + m.y_offset, y_past_form, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="x0"):
        m.simulate(u, x0=x0, y_past=y_past)


@pytest.mark.parametrize(("b", "f", "nk"), [
    ([0.05, 0.03, 0.01], [-2.3, 1.79, -0.477], 1),   # the paper's third order
    ([0.3, 0.2, 0.1, 0.05], [-0.9, 0.2], 2),          # nb + nk - 1 > nf
    ([1.0, 0.5], [-0.5, 0.2, 0.1], 0),                # direct feed-through
    ([-0.002, -0.001, 0.0005], list(np.poly([0.998, 0.7, 0.5])[1:]), 1),  # slip-like
])
def test_state_space_and_dlti_round_trips_reproduce_the_model(b, f, nk):
    m = OutputErrorModel(b, f, nk, sample_time_s=0.01, u_offset=0.3, y_offset=1.0)
    a_m, b_m, c_m, d_m = m.to_ss()
    assert a_m.shape == (m.order, m.order) and m.order == max(len(f), len(b) + nk - 1)
    back = OutputErrorModel.from_ss(a_m, b_m, c_m, d_m, sample_time_s=0.01, u_offset=0.3,
                                    y_offset=1.0)
    assert (back.nb, back.nf, back.nk) == (m.nb, m.nf, m.nk)
    np.testing.assert_allclose(back.b, m.b, rtol=0, atol=1e-10)
    np.testing.assert_allclose(back.f, m.f, rtol=0, atol=1e-10)
    sys = m.to_dlti()
    assert isinstance(sys, signal.dlti) and sys.dt == 0.01
    back2 = OutputErrorModel.from_dlti(sys, nb=m.nb, nf=m.nf, nk=m.nk)
    np.testing.assert_allclose(theta(back2), theta(m), rtol=0, atol=1e-10)
    assert back2.sample_time_s == 0.01
    # the dlti's step response is the model's deviation step response
    _, (y_step,) = signal.dstep(sys, n=40)
    np.testing.assert_allclose(m.step_response(40), y_step[:, 0], atol=1e-12)


def test_from_ss_refuses_a_structure_the_system_does_not_have():
    a, b, c, d = TRUE.to_ss()
    with pytest.raises(ValueError, match="structure"):
        OutputErrorModel.from_ss(a, b, c, d, nb=3, nf=2, nk=1)


def test_poles_stability_dc_gain_and_step_response():
    np.testing.assert_allclose(np.sort_complex(TRUE.poles),
                               np.sort_complex([0.9, 0.7 + 0.2j, 0.7 - 0.2j]), atol=1e-12)
    assert TRUE.is_stable()
    assert not OutputErrorModel([1.0], [-1.0], 1).is_stable()   # integrator: pole on the circle
    assert TRUE.dc_gain == pytest.approx(0.09 / 0.013)
    step = TRUE.step_response(2000)
    assert step[0] == 0.0  # one sample of delay
    assert step[-1] == pytest.approx(TRUE.dc_gain, rel=1e-9)
    assert OutputErrorModel([1.0], [-1.0], 1).dc_gain == np.inf


def test_stabilized_reflects_and_pulls_poles_inside():
    unstable = OutputErrorModel([1.0], list(np.poly([1.25, 0.5])[1:]), 1)
    stab = unstable.stabilized(0.99)
    np.testing.assert_allclose(np.sort(np.abs(stab.poles)), [0.5, 0.8], atol=1e-12)
    near = OutputErrorModel([1.0], list(np.poly([0.9995, 0.5])[1:]), 1).stabilized(0.99)
    assert np.max(np.abs(near.poles)) <= 0.99
    assert TRUE.stabilized(0.99) is TRUE


def test_one_step_prediction_uses_measured_outputs():
    rng = np.random.default_rng(3)
    u = excitation(rng, 300)
    y = TRUE.simulate(u)
    np.testing.assert_allclose(TRUE.predict_one_step(u, y), y, atol=1e-12)
    y_noisy = noisy(rng, y)
    pred = TRUE.predict_one_step(u, y_noisy)
    manual = (0.05 * np.r_[0, u[:-1]] + 0.03 * np.r_[0, 0, u[:-2]] + 0.01 * np.r_[0, 0, 0, u[:-3]]
              + 2.3 * np.r_[0, y_noisy[:-1]] - 1.79 * np.r_[0, 0, y_noisy[:-2]]
              + 0.477 * np.r_[0, 0, 0, y_noisy[:-3]])
    np.testing.assert_allclose(pred, manual, atol=1e-12)


def test_nrmse_fit():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert nrmse_fit(y, y) == 100.0
    assert nrmse_fit(y, np.full(4, y.mean())) == pytest.approx(0.0)
    yhat = y + np.array([0.1, -0.1, 0.1, -0.1])
    assert nrmse_fit(y, yhat) == pytest.approx(100 * (1 - 0.2 / np.sqrt(5.0)))
    assert np.isnan(nrmse_fit(np.ones(3), np.ones(3)))
    cols = nrmse_fit(np.c_[y, y], np.c_[y, np.full(4, y.mean())])
    np.testing.assert_allclose(cols, [100.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError):
        nrmse_fit(y, y[:3])
    with pytest.raises(ValueError):
        nrmse_fit(np.r_[y, np.nan], np.r_[y, 1.0])


def test_model_rejects_bad_arguments():
    with pytest.raises(ValueError, match="b"):
        OutputErrorModel([np.nan], [0.5], 1)
    with pytest.raises(ValueError, match="nk"):
        OutputErrorModel([1.0], [0.5], -1)
    with pytest.raises(ValueError, match="sample_time_s"):
        OutputErrorModel([1.0], [0.5], 1, sample_time_s=0.0)
    with pytest.raises(ValueError, match="y_past"):
        TRUE.simulate(np.ones(5), y_past=[1.0, 2.0])
    with pytest.raises(ValueError, match="u_past"):
        TRUE.simulate(np.ones(5), u_past=[1.0, 2.0])
    with pytest.raises(ValueError, match="u"):
        TRUE.simulate(np.array([1.0, np.inf]))


# ---------------------------------------------------------------------------- the estimator
def test_noise_free_data_is_recovered_exactly():
    rng = np.random.default_rng(10)
    u = excitation(rng, 1000)
    y = TRUE.simulate(u)
    est = BatchRecursiveOE(nb=3, nf=3, nk=1)
    m = est.update(u, y)
    assert np.max(np.abs(theta(m) - THETA_TRUE)) < 1e-6
    rep = est.last_report
    assert rep.accepted and rep.fit_after_pct > 99.9999 and np.isnan(rep.fit_before_pct)
    assert est.history == [rep] and est.model is m


def test_noise_free_recovery_from_a_wrong_initial_model():
    rng = np.random.default_rng(11)
    wrong = OutputErrorModel([0.1, 0.0, 0.0], [-1.5, 0.6, -0.05], 1)
    u = excitation(rng, 1000)
    y = TRUE.simulate(u)
    # weak prior: one batch is enough
    est = BatchRecursiveOE(3, 3, 1, initial_model=wrong, initial_covariance=1e10)
    m = est.update(u, y)
    assert np.max(np.abs(theta(m) - THETA_TRUE)) < 1e-6
    assert est.last_report.fit_before_pct < 50 < est.last_report.fit_after_pct


def test_noise_free_estimate_improves_from_batch_to_batch():
    # three passes per batch from a poor model: every batch must bring it closer
    rng = np.random.default_rng(12)
    wrong = OutputErrorModel([0.06, 0.02, 0.01], [-2.2, 1.65, -0.42], 1)
    est = BatchRecursiveOE(3, 3, 1, initial_model=wrong, passes=3, forgetting=0.5)
    u_val = excitation(rng, 1000)
    y_val = TRUE.simulate(u_val)
    errors, fits = [], []
    for _ in range(6):
        u = excitation(rng, 500)
        m = est.update(u, TRUE.simulate(u))
        rep = est.last_report
        assert rep.accepted and rep.fit_after_pct >= rep.fit_before_pct
        errors.append(rel_diff(theta(m), THETA_TRUE))
        fits.append(nrmse_fit(y_val, m.simulate(u_val)))
    assert all(e1 < e0 for e0, e1 in zip(errors, errors[1:], strict=False)), errors
    assert all(f1 > f0 for f0, f1 in zip(fits, fits[1:], strict=False)), fits
    assert errors[-1] < 0.02 * errors[0]


def test_noisy_batches_validation_fit_and_agreement_with_least_squares():
    """5 % white output noise: fit on fresh data >= 95 %, estimate ~ batch least squares."""
    rng = np.random.default_rng(13)
    u_val = excitation(rng, 1000)
    y_val0 = TRUE.simulate(u_val)
    y_val = noisy(rng, y_val0)
    est = BatchRecursiveOE(3, 3, 1, forgetting=1.0)
    batches, fits, traces = [], [], []
    for j in range(4):
        u = excitation(rng, 1000)
        y = noisy(rng, TRUE.simulate(u))
        batches.append((u, y))
        m = est.update(u, y)
        if j == 0:
            # one batch: the estimate is the batch nonlinear least-squares OE fit
            x_ls, sse_ls = oe_least_squares(batches, THETA_TRUE)
            sse_est = float(np.sum((y - m.simulate(u)) ** 2))
            assert rel_diff(theta(m), x_ls) < 1e-3
            assert sse_est <= sse_ls * (1 + 1e-6)
        fits.append(nrmse_fit(y_val0, m.simulate(u_val)))
        traces.append(np.trace(est.covariance))
        assert est.last_report.fit_after_pct >= est.last_report.fit_before_pct - 1e-9 or j == 0
    # validation on fresh data: against the noise-free output ...
    assert min(fits) >= 95.0 and fits[-1] >= 99.0, fits
    # ... and against noisy fresh data the model is as good as the true system (noise floor)
    assert nrmse_fit(y_val, m.simulate(u_val)) > nrmse_fit(y_val, y_val0) - 0.2
    # four batches, covariance carried (forgetting 1): close to least squares on all the data
    x_ls, _ = oe_least_squares(batches, THETA_TRUE)
    assert rel_diff(theta(m), x_ls) < 1e-2
    assert rel_diff(theta(m), THETA_TRUE) < 2e-2
    # the covariance shrinks as the batches accumulate
    assert all(t1 < t0 for t0, t1 in zip(traces, traces[1:], strict=False)), traces
    assert est.noise_variance == pytest.approx((0.05 * np.std(y_val0)) ** 2, rel=0.3)


def test_covariance_weights_the_estimate_toward_the_previous_model():
    rng = np.random.default_rng(14)
    other = OutputErrorModel([0.08, 0.03, 0.01], [-2.3, 1.79, -0.477], 1)  # higher gain
    remembering = BatchRecursiveOE(3, 3, 1, forgetting=1.0)
    forgetting = BatchRecursiveOE(3, 3, 1, forgetting=0.3)
    for _ in range(5):
        u = excitation(rng, 400)
        y = TRUE.simulate(u)
        remembering.update(u, y)
        forgetting.update(u, y)
    u = excitation(rng, 400)
    y = other.simulate(u)
    fresh = BatchRecursiveOE(3, 3, 1).update(u, y)
    m_rem = remembering.update(u, y)
    m_forg = forgetting.update(u, y)
    # the fresh estimator fits the new system; the memory of 5 batches of the old system pulls
    # the others toward it, the more so the less they forget
    assert rel_diff(theta(fresh), theta(other)) < 1e-6
    u_val = excitation(rng, 1000)
    fit_old = [nrmse_fit(TRUE.simulate(u_val), mm.simulate(u_val)) for mm in (m_rem, m_forg)]
    fit_new = [nrmse_fit(other.simulate(u_val), mm.simulate(u_val)) for mm in (m_rem, m_forg)]
    assert fit_old[0] > fit_old[1] and fit_new[0] < fit_new[1] < 99.0


def test_the_estimator_never_returns_an_unstable_model(caplog):
    """Nearly integrating (and slightly unstable) systems: poles stay within the radius."""
    rng = np.random.default_rng(15)
    radius = 0.99
    for poles in ([0.9995, 0.7, 0.5], [1.003, 0.6, 0.3]):
        plant = OutputErrorModel([0.01, 0.005, 0.0], list(np.poly(poles)[1:]), 1)
        est = BatchRecursiveOE(3, 3, 1, stability_radius=radius)
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="identification"):
            for _ in range(3):
                u = excitation(rng, 300)
                m = est.update(u, noisy(rng, plant.simulate(u), 0.02))
                assert np.max(np.abs(m.poles)) <= radius
                assert est.last_report.accepted
        assert any(r.projected for r in est.history)
        assert "projected" in caplog.text or "radius" in caplog.text


def test_an_unstable_initial_model_is_projected_and_logged(caplog):
    bad = OutputErrorModel([0.05, 0.03, 0.01], list(np.poly([1.1, 0.7, 0.5])[1:]), 1)
    with caplog.at_level(logging.WARNING, logger="identification"):
        est = BatchRecursiveOE(3, 3, 1, initial_model=bad)
    assert est.model.is_stable(0.999)
    assert "outside the stability radius" in caplog.text


def test_freezing_adaptation_keeps_the_model_and_reports_the_fit():
    rng = np.random.default_rng(16)
    start = OutputErrorModel([0.06, 0.02, 0.01], [-2.2, 1.65, -0.42], 1)
    est = BatchRecursiveOE(3, 3, 1, initial_model=start, enable_adaptation=False)
    u = excitation(rng, 400)
    y = TRUE.simulate(u)
    m = est.update(u, y)
    rep = est.last_report
    assert m is est.model and theta(m) == pytest.approx(theta(start))
    assert not rep.accepted and not rep.adaptation_enabled and "frozen" in rep.reason
    assert rep.fit_before_pct == rep.fit_after_pct == pytest.approx(nrmse_fit(y, start.simulate(u)))
    cov = est.covariance
    est.enable_adaptation = True
    m2 = est.update(u, y)
    assert est.last_report.accepted and np.max(np.abs(theta(m2) - THETA_TRUE)) < 1e-3
    assert len(est.history) == 2 and est.models == [m, m2]
    assert np.trace(est.covariance) < np.trace(cov)
    with pytest.raises(ValueError, match="adaptation is disabled"):
        BatchRecursiveOE(3, 3, 1, enable_adaptation=False).update(u, y)


# ---------------------------------------------------------------------------- offsets
def dead_zone_pressure_model() -> OutputErrorModel:
    """p = 20 bar/A (u - 0.13 A) through third-order dynamics, at 10 ms."""
    f = np.poly([0.8, 0.6 + 0.2j, 0.6 - 0.2j]).real
    b = np.array([1.0, 0.5, 0.25])
    b *= 20.0 * f.sum() / b.sum()
    return OutputErrorModel(b, f[1:], 1, sample_time_s=0.01, u_offset=0.13)


def test_input_offset_of_a_dead_zone_pressure_map_is_recovered():
    rng = np.random.default_rng(20)
    plant = dead_zone_pressure_model()
    est = BatchRecursiveOE(3, 3, 1, sample_time_s=0.01, offset="input")
    u = excitation(rng, 300, 0.2, 0.6)     # above the dead zone, starting at rest
    m = est.update(u, plant.simulate(u))
    assert m.u_offset == pytest.approx(0.13, abs=1e-6)
    assert m.y_offset == 0.0
    assert np.max(np.abs(theta(m) - theta(plant))) < 1e-6
    assert m.dc_gain == pytest.approx(20.0, rel=1e-6)
    # with noise, the offset is still found to within a milliampere
    est = BatchRecursiveOE(3, 3, 1, sample_time_s=0.01, offset="input")
    for _ in range(3):
        u = excitation(rng, 300, 0.2, 0.6)
        m = est.update(u, noisy(rng, plant.simulate(u)))
    assert m.u_offset == pytest.approx(0.13, abs=1e-3)


def test_input_offset_of_a_nearly_integrating_slip_model_is_recovered():
    """Slip: pole near 1, kiss-point offset, segment starting at the measured slip."""
    rng = np.random.default_rng(21)
    plant = OutputErrorModel([-0.002, -0.001, 0.0005], list(np.poly([0.998, 0.7, 0.5])[1:]), 1,
                             sample_time_s=0.01, u_offset=0.3)
    u_past = np.array([0.35, 0.36, 0.37])
    u = excitation(rng, 200, 0.3, 0.8)
    y = plant.simulate(u, y_past=1.0, u_past=u_past)
    assert y[0] == pytest.approx(1.0, abs=1e-3) and y[-1] < 0.9
    est = BatchRecursiveOE(3, 3, 1, sample_time_s=0.01, offset="input")
    m = est.update(u, y, y_past=1.0, u_past=u_past)
    assert m.u_offset == pytest.approx(0.3, abs=1e-6)
    assert np.max(np.abs(theta(m) - theta(plant))) < 1e-6


def test_output_offset_is_recovered():
    rng = np.random.default_rng(22)
    plant = TRUE.replace(y_offset=2.5)
    est = BatchRecursiveOE(3, 3, 1, offset="output")
    u = excitation(rng, 500)
    m = est.update(u, plant.simulate(u))
    assert m.y_offset == pytest.approx(2.5, abs=1e-6) and m.u_offset == 0.0
    assert np.max(np.abs(theta(m) - THETA_TRUE)) < 1e-6


def test_fixed_offsets_are_used_as_given():
    rng = np.random.default_rng(23)
    plant = dead_zone_pressure_model()
    est = BatchRecursiveOE(3, 3, 1, sample_time_s=0.01, u_offset=0.13)
    u = excitation(rng, 300, 0.2, 0.6)
    m = est.update(u, plant.simulate(u))
    assert m.u_offset == 0.13 and np.max(np.abs(theta(m) - theta(plant))) < 1e-6
    with pytest.raises(ValueError, match="conflicts"):
        BatchRecursiveOE(3, 3, 1, initial_model=plant, u_offset=0.2)


# ---------------------------------------------------------------------------- bad input
def test_user_mistakes_raise_value_errors():
    rng = np.random.default_rng(30)
    est = BatchRecursiveOE(3, 3, 1)
    u = excitation(rng, 100)
    y = TRUE.simulate(u)
    bad = y.copy()
    bad[10] = np.nan
    with pytest.raises(ValueError, match="y contains NaN"):
        est.update(u, bad)
    bad[10] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        est.update(u, bad)
    with pytest.raises(ValueError, match="same length"):
        est.update(u, y[:-1])
    with pytest.raises(ValueError, match="too short"):
        est.update(u[:8], y[:8])          # 6 parameters need at least 12 samples
    with pytest.raises(ValueError, match="1-D"):
        est.update(np.c_[u, u], np.c_[y, y])
    with pytest.raises(ValueError, match="y_past"):
        est.update(u, y, y_past=[0.0, 0.0])
    with pytest.raises(ValueError, match="u_past"):
        est.update(u, y, u_past=[0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="structure"):
        BatchRecursiveOE(3, 3, 1, initial_model=OutputErrorModel([1.0], [0.5], 1))
    for kwargs in ({"forgetting": 0.0}, {"stability_radius": 1.0}, {"offset": "both"},
                   {"passes": 0}, {"initial_covariance": -1.0}):
        with pytest.raises(ValueError):
            BatchRecursiveOE(3, 3, 1, **kwargs)
    assert est.history == [] and est.model is None   # nothing was half-done


def test_a_constant_input_is_refused_and_logged(caplog):
    rng = np.random.default_rng(31)
    est = BatchRecursiveOE(3, 3, 1)
    u = excitation(rng, 300)
    m = est.update(u, TRUE.simulate(u))
    with caplog.at_level(logging.WARNING, logger="identification"):
        m2 = est.update(np.full(300, 0.4), noisy(rng, np.full(300, 0.4 * TRUE.dc_gain)))
    rep = est.last_report
    assert m2 is m and not rep.accepted and "constant" in rep.reason
    assert "refused" in caplog.text and "constant" in caplog.text
    # a constant output (e.g. below the valve's dead zone) is refused as well
    m3 = est.update(u, np.zeros(300))
    assert m3 is m and not est.last_report.accepted and "output is constant" in \
        est.last_report.reason
    # with nothing to fall back on, it is an error
    with pytest.raises(ValueError, match="constant"):
        BatchRecursiveOE(3, 3, 1).update(np.ones(100), np.linspace(0, 1, 100))


def test_a_candidate_that_fits_worse_never_replaces_the_model(caplog, monkeypatch):
    rng = np.random.default_rng(32)
    est = BatchRecursiveOE(3, 3, 1)
    u = excitation(rng, 300)
    good = est.update(u, TRUE.simulate(u))
    info = est._info.copy()
    real_passes = est._passes

    def diverging(theta_prior, sqrt_info, data):
        out = real_passes(theta_prior, sqrt_info, data)
        worse = theta_prior.copy()
        worse[:3] *= 3.0
        out.update(theta=worse, yhat=est._simulate(worse, data))
        return out

    monkeypatch.setattr(est, "_passes", diverging)
    with caplog.at_level(logging.WARNING, logger="identification"):
        m = est.update(u, noisy(rng, TRUE.simulate(u)))
    rep = est.last_report
    assert m is good and not rep.accepted and "worse" in rep.reason
    assert rep.candidate_fit_pct < rep.fit_before_pct
    np.testing.assert_array_equal(est._info, info)     # the covariance is not touched
    assert "refused" in caplog.text


# ---------------------------------------------------------------------------- segmentation
def test_block_average():
    x = np.arange(25.0)
    np.testing.assert_allclose(block_average(x, 10), [4.5, 14.5])   # trailing 5 dropped
    x2 = np.c_[x, 2 * x]
    np.testing.assert_allclose(block_average(x2, 5)[:, 1], 2 * block_average(x, 5))
    assert block_average(x, 1).shape == (25,)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="factor"):
            block_average(x, bad)
    with pytest.raises(ValueError, match="fewer than factor"):
        block_average(x[:3], 10)


def test_contact_index_from_time():
    assert contact_index_from_time(0.30, 0.01) == 30
    assert contact_index_from_time(0.301, 0.01) == 31
    assert contact_index_from_time(0.35, 0.01, t0_s=0.05) == 30
    with pytest.raises(ValueError, match="t_contact_s"):
        contact_index_from_time(float("nan"), 0.01)
    with pytest.raises(ValueError, match="sample_time_s"):
        contact_index_from_time(0.3, 0.0)


def synthetic_engagement(rng):
    """Command, pressure from one model over the whole engagement, slip falling to 0."""
    plant = dead_zone_pressure_model()
    n, k1 = 120, 40
    u = np.r_[np.full(10, 0.8), excitation(rng, 30, 0.2, 0.5), excitation(rng, n - 40, 0.3, 0.7)]
    p = plant.simulate(u)
    slip = np.ones(n)
    slip[k1:] = np.clip(1.0 - np.cumsum(np.full(n - k1, 0.02)), 0.0, None)
    return plant, u, p, slip, k1


def test_split_engagement_gives_segments_ready_for_the_estimator():
    rng = np.random.default_rng(40)
    plant, u, p, slip, k1 = synthetic_engagement(rng)
    seg = split_engagement(u, p, slip, switch_index=k1)
    lock = k1 + 49   # slip = 1 - 0.02 (k - k1 + 1) reaches 0 (< 0.01) at k = k1 + 49
    assert lockup_index(slip, k1) == lock
    assert seg.switch_index == k1 and seg.end_index == lock + 5
    fp, sp, sl = seg.filling_pressure, seg.slip_pressure, seg.slip
    assert (fp.start, fp.stop, sp.start, sp.stop) == (0, k1, k1, lock + 5)
    assert fp.y_past is None and fp.u_past is None
    np.testing.assert_array_equal(sp.y_past, p[k1 - 3:k1])
    np.testing.assert_array_equal(sp.u_past, u[k1 - 3:k1])
    np.testing.assert_array_equal(sl.y_past, slip[k1 - 3:k1])  # measured slips before
    assert np.array_equal(sl.u_past, u[k1 - 3:k1])
    held = split_engagement(u, p, slip, switch_index=k1, slip_past="held").slip
    assert held.y_past == slip[k1]
    np.testing.assert_array_equal(sl.y, slip[k1:lock + 5])
    # the past values make the slip-phase segment an exact continuation: noise-free data
    # from the plant are recovered from that segment alone
    est = BatchRecursiveOE(3, 3, 1, sample_time_s=0.01, u_offset=0.13)
    m = est.update(sp.u, sp.y, **sp.update_kwargs())
    assert np.max(np.abs(theta(m) - theta(plant))) < 1e-6
    est_fill = BatchRecursiveOE(3, 3, 1, sample_time_s=0.01, u_offset=0.13)
    m_fill = est_fill.update(fp.u, fp.y, y_past=fp.y_past, u_past=fp.u_past)
    assert np.max(np.abs(theta(m_fill) - theta(plant))) < 1e-6


def test_split_engagement_end_index_and_validation():
    rng = np.random.default_rng(41)
    _, u, p, slip, k1 = synthetic_engagement(rng)
    never = np.maximum(slip, 0.5)
    assert split_engagement(u, p, never, switch_index=k1).end_index == u.size
    assert split_engagement(u, p, slip, switch_index=k1, end_index=70).end_index == 70
    with pytest.raises(ValueError, match="same length"):
        split_engagement(u, p[:-1], slip, switch_index=k1)
    with pytest.raises(ValueError, match="switch_index"):
        split_engagement(u, p, slip, switch_index=2)
    with pytest.raises(ValueError, match="switch_index"):
        split_engagement(u, p, slip, switch_index=1.5)
    with pytest.raises(ValueError, match="end_index"):
        split_engagement(u, p, slip, switch_index=k1, end_index=k1)
    bad = p.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match="pressure has NaN or inf at index 5"):
        split_engagement(u, bad, slip, switch_index=k1)
    bad_slip = slip.copy()
    bad_slip[5] = np.nan   # before the switch: not used, fine
    split_engagement(u, p, bad_slip, switch_index=k1)


# ---------------------------------------------------------------------------- benchmark
def test_estimator_benchmark_reports_its_figures():
    from benchmarks.estimator import run_estimator_benchmark

    out = run_estimator_benchmark(repeats=2)
    for key in ("oe_update_ms", "oe_update_fraction_of_batch", "oe_update_passes"):
        assert out[key] > 0
    assert out["oe_update_fraction_of_batch"] == pytest.approx(out["oe_update_ms"] / 1000.0)


# ---------------------------------------------------------------------------- package layout
def _identification_sources():
    import pathlib

    return sorted((pathlib.Path(__file__).resolve().parents[1] / "identification").glob("*.py"))


def test_sources_cite_papers_by_title_not_by_path():
    for path in _identification_sources():
        assert "../shared" not in path.read_text(), path.name


def test_poles_within_agrees_with_the_roots():
    """The Schur-Cohn test gives np.roots' verdict on 6000 random polynomials of orders
    1-5 whose largest pole is not within 1e-9 of the radius, at three radii."""
    from identification.oe_model import poles_within

    rng = np.random.default_rng(7)
    checked = {True: 0, False: 0}
    for _ in range(2000):
        n = int(rng.integers(1, 6))
        # poles around the unit circle: real pairs and complex pairs, then the polynomial
        mags = rng.uniform(0.2, 1.3, n)
        angs = rng.uniform(0, np.pi, n)
        roots = []
        while len(roots) < n:
            i = len(roots)
            if n - len(roots) >= 2 and rng.random() < 0.5:
                z = mags[i] * np.exp(1j * angs[i])
                roots += [z, np.conj(z)]
            else:
                roots.append(mags[i] * (1 if rng.random() < 0.5 else -1))
        f = np.real(np.poly(roots))[1:]
        top = np.max(np.abs(np.roots(np.concatenate([[1.0], f]))))
        for radius in (0.999, 0.9, 1.0):
            if abs(top - radius) < 1e-9:
                continue
            want = bool(top < radius)
            assert poles_within(f, radius) is want, (roots, radius)
            checked[want] += 1
    assert min(checked.values()) > 1500  # both verdicts well represented
    assert poles_within([], 0.5) and not poles_within([np.nan], 1.0)
    assert not poles_within([-1.0], 1.0)  # a pole on the circle is not inside
    for bad in (0.0, -0.5, np.nan):
        with pytest.raises(ValueError, match="radius"):
            poles_within([0.5], bad)


@pytest.mark.parametrize("offset", ["fixed", "input", "output"])
@pytest.mark.parametrize("past", [False, True])
def test_the_estimators_prediction_is_the_models_simulation_bit_for_bit(offset, past):
    """The LM passes predict a candidate without building a model; the numbers must be those
    of :meth:`OutputErrorModel.simulate` from the same past values, to the last bit."""
    from identification.estimator import _Batch

    rng = np.random.default_rng(3)
    est = BatchRecursiveOE(nb=3, nf=3, nk=1, offset=offset)
    u = rng.uniform(2.0, 9.0, 300)
    up = rng.uniform(2.0, 9.0, 3) if past else None
    yp = rng.uniform(0.2, 0.9, 3) if past else None
    data = _Batch(u=u, y=np.zeros_like(u), y_past=yp, u_past=up)
    for _ in range(5):
        theta = np.concatenate([rng.normal(0.0, 0.01, 3), [-2.6, 2.25, -0.64],
                                rng.uniform(1.0, 3.0, 1 if offset != "fixed" else 0)])
        m = est._model_of(theta)
        want = m.simulate(u, y_past=yp, u_past=up)
        assert est._simulate(theta, data).tobytes() == np.asarray(want).tobytes()
    with pytest.raises(ValueError, match="NaN"):
        est._simulate(np.full(theta.size, np.nan), data)


# ---------------------------------------------------------------------------- compiled kernels
def _same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def test_the_compiled_lfilter_is_scipys_bit_for_bit():
    """:func:`identification._kernels.lfilter` against ``scipy.signal.lfilter`` on random
    filters (``a[0] != 1`` too, numerators shorter and longer than the denominator), inputs
    and initial states, zero states included."""
    from identification import _kernels

    rng = np.random.default_rng(11)
    for trial in range(400):
        nb, na = int(rng.integers(1, 6)), int(rng.integers(2, 6))
        b = rng.standard_normal(nb)
        a = np.r_[rng.choice([1.0, rng.uniform(0.5, 2.0)]), 0.3 * rng.standard_normal(na - 1)]
        x = rng.standard_normal(int(rng.integers(1, 300))) * 10.0 ** rng.integers(-3, 4)
        zi = rng.standard_normal(max(na, nb) - 1) if trial % 4 else np.zeros(max(na, nb) - 1)
        y_want, zf_want = signal.lfilter(b, a, x, zi=zi)
        y, zf = _kernels.lfilter(b, a, x, zi)
        assert np.array_equal(y, y_want) and _same_bits(y, y_want), trial
        assert _same_bits(zf, zf_want), trial


def _initial_state_reference(num, den, yp, up):
    """The lfilter state of past values in Python floats, the sum as written:
    ``x_i(0) = sum_{j>=i} (-den_j dy(i-1-j) + num_j du(i-1-j))``."""
    yp, up, dl, nl = (np.asarray(v, dtype=float).tolist() for v in (yp, up, den, num))
    nf, n_up, n = len(yp), len(up), len(nl) - 1
    x0 = np.zeros(n)
    for i in range(1, n + 1):
        acc = 0.0
        for j in range(i, n + 1):
            m = j - i + 1
            if m <= nf:
                acc -= dl[j] * yp[nf - m]
            if m <= n_up:
                acc += nl[j] * up[n_up - m]
        x0[i - 1] = acc
    return x0


def test_the_compiled_initial_state_and_simulation_are_the_models_bit_for_bit():
    """The state from past values (:func:`identification.oe_model.initial_state`) and the
    whole free-run simulation (``OutputErrorModel.simulate``), compiled, to the last bit."""
    from identification import _kernels
    from identification.oe_model import filter_coefficients, initial_state

    rng = np.random.default_rng(12)
    for trial in range(300):
        nb, nf, nk = int(rng.integers(1, 4)), int(rng.integers(0, 4)), int(rng.integers(0, 3))
        b, f = rng.normal(0.0, 0.1, nb), rng.normal(0.0, 0.3, nf)
        num, den = filter_coefficients(b, f, nk)
        yp, up = rng.standard_normal(nf), rng.standard_normal(nb + nk - 1)
        assert _same_bits(_kernels.initial_state(num, den, yp, up),
                          _initial_state_reference(num, den, yp, up)), trial
        assert _same_bits(initial_state(num, den, list(yp), list(up)),
                          _initial_state_reference(num, den, yp, up)), trial
        m = OutputErrorModel(b, f, nk, u_offset=float(rng.uniform(0, 1)),
                             y_offset=float(rng.uniform(-1, 1)))
        u = rng.uniform(0.0, 2.0, int(rng.integers(1, 200)))
        past = trial % 2 == 1
        y_past = m.y_offset + yp if past else None
        u_past = m.u_offset + up if past else None
        want = m.simulate(u, y_past=y_past, u_past=u_past)
        theta = np.r_[b, f]
        got = _kernels.simulate(theta, nb, nf, nk, _kernels.OFFSET_FIXED, m.u_offset,
                                m.y_offset, u, y_past if past else np.zeros(0), past,
                                u_past if past else np.zeros(0), past)
        assert _same_bits(got, want), trial


@pytest.mark.parametrize("offset", ["fixed", "input", "output"])
@pytest.mark.parametrize("past", [False, True])
def test_the_compiled_jacobian_is_the_filtered_regressors_bit_for_bit(offset, past):
    """``d yhat / d theta`` of the estimator against its numpy construction: regressors
    from the deviations, rows filtered by ``lfilter([1], [1, f], phi, axis=1)``, the offset
    column as a difference of two simulations."""
    from identification.estimator import _Batch

    rng = np.random.default_rng(13)
    for nb, nf, nk in ((3, 3, 1), (1, 2, 1), (2, 0, 2), (1, 1, 0)):
        est = BatchRecursiveOE(nb=nb, nf=nf, nk=nk, offset=offset)
        n = 120
        u = rng.uniform(2.0, 9.0, n)
        up = rng.uniform(2.0, 9.0, nb + nk - 1) if past else None
        yp = rng.uniform(0.2, 0.9, nf) if past else None
        data = _Batch(u=u, y=np.zeros_like(u), y_past=yp, u_past=up)
        theta = np.concatenate([rng.normal(0.0, 0.01, nb),
                                np.real(np.poly(rng.uniform(0.5, 0.95, nf)))[1:] if nf
                                else np.zeros(0),
                                rng.uniform(1.0, 3.0, 1 if offset != "fixed" else 0)])
        yhat = est._simulate(theta, data)
        b, f, u0, y0 = est._unpack(theta)
        m_u = nb + nk - 1
        du = np.concatenate([np.zeros(m_u) if up is None else up - u0, u - u0])
        dy = np.concatenate([np.zeros(nf) if yp is None else yp - y0, yhat - y0])
        phi = np.empty((nb + nf, n))
        for j in range(nb):
            phi[j] = du[m_u - nk - j:m_u - nk - j + n]
        for i in range(1, nf + 1):
            phi[nb + i - 1] = -dy[nf - i:nf - i + n]
        if nf:
            phi = signal.lfilter([1.0], np.concatenate([[1.0], f]), phi, axis=1)
        want = np.empty((n, est.n_params))
        want[:, :nb + nf] = phi.T
        if offset != "fixed":
            theta_1 = theta.copy()
            theta_1[-1] += 1.0
            want[:, -1] = est._simulate(theta_1, data) - yhat
        assert _same_bits(est._jacobian(theta, yhat, data), want), (nb, nf, nk)


def test_the_compiled_step_arithmetic_is_numpys_bit_for_bit():
    """Column scaling (``np.linalg.norm(axis=0)``, zero norms as 1), the damped weights and
    predicted decrease of a Levenberg-Marquardt try, and the Schur-Cohn stability test."""
    from identification import _kernels
    from identification.oe_model import poles_within

    rng = np.random.default_rng(14)
    for trial in range(500):
        p = int(rng.integers(2, 8))
        a = rng.standard_normal((int(rng.integers(p, 400)), p)) * 10.0 ** rng.integers(-4, 5, p)
        if trial % 5 == 0:
            a[:, int(rng.integers(p))] = 0.0
        scale = np.linalg.norm(a, axis=0)
        scale[scale == 0.0] = 1.0
        scaled, got_scale = _kernels.scaled_columns(a)
        assert _same_bits(got_scale, scale) and _same_bits(scaled, a / scale), trial
        sv, c = np.sort(rng.uniform(0.0, 3.0, p))[::-1].copy(), rng.standard_normal(p)
        mu = float(10.0 ** rng.uniform(-8, 3))
        w, predicted = _kernels.lm_weights(sv, c, mu)
        assert _same_bits(w, sv / (sv**2 + mu) * c), trial
        assert predicted == float(np.sum(c**2 * (1.0 - (mu / (sv**2 + mu)) ** 2))), trial
        f = np.real(np.poly(rng.uniform(-1.1, 1.1, int(rng.integers(1, 5)))))[1:]
        if trial % 7 == 0:
            f = np.zeros(0)
        radius = float(rng.uniform(0.8, 1.0))
        assert _kernels.poles_within(f, radius) is poles_within(f, radius), trial


def test_stabilized_f_is_the_roots_and_poly_arithmetic_bit_for_bit():
    """The direct path of :func:`identification.oe_model.stabilized_f` (the companion
    matrix's eigenvalues, the same convolutions) against ``np.roots`` / ``np.poly``."""
    from identification.oe_model import stabilized_f

    def reference(f, radius):
        p = np.roots(np.concatenate([[1.0], f])).astype(complex)
        mag = np.abs(p)
        q = np.where(mag > 1.0, 1.0 / np.conj(p), p)
        mag_q = np.abs(q)
        target = radius * (1.0 - 1e-9)
        q = np.where(mag_q > target, q * (target / np.maximum(mag_q, 1e-300)), q)
        return np.real(np.poly(q))[1:]

    rng = np.random.default_rng(15)
    for trial in range(1500):
        nf = int(rng.integers(1, 5))
        roots: list = []
        while len(roots) < nf:
            if nf - len(roots) >= 2 and rng.random() < 0.5:
                z = rng.uniform(0.5, 1.3) * np.exp(1j * rng.uniform(0.0, np.pi))
                roots += [z, np.conj(z)]
            else:
                roots.append(rng.uniform(-1.3, 1.3))
        f = np.real(np.poly(roots))[1:] * (1.0 + 1e-6 * rng.standard_normal(nf))
        radius = float(rng.uniform(0.9, 1.0))
        assert _same_bits(stabilized_f(f, radius), reference(f, radius)), trial
