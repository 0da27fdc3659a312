"""Tests of the low-level optimizer (issue 4): LP (1a-1l), bisection over K1, solver paths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.solver import REFERENCE_GAMMA, REFERENCE_P1_BAR, campaign_sequence
from benchmarks.solver import ExampleModel as Model
from benchmarks.solver import reference_models as _reference_models
from ilc.optimizer import LowLevelConfig, LowLevelOptimizer, ModelSet


@pytest.fixture(scope="module")
def ref_models() -> ModelSet:
    return _reference_models()


@pytest.fixture(scope="module")
def ref_result(ref_models):
    opt = LowLevelOptimizer(LowLevelConfig(path="direct"))
    res = opt.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.ok, res.message
    return res


def simulate(model, u: np.ndarray, k_lo: int, k_hi: int, y: np.ndarray, past_y, past_u):
    """Fill y[k_lo:k_hi] by the model's difference equation, independently of the LP code.

    ``past_y(m)`` / ``past_u(m)`` give values at times not in the arrays' valid range.
    """
    b, f = np.asarray(model.b, float), np.asarray(model.f, float)
    for k in range(k_lo, k_hi):
        acc = model.y_offset
        for j, bj in enumerate(b):
            m = k - model.nk - j
            acc += bj * ((u[m] if m >= 0 else past_u(m)) - model.u_offset)
        for i, fi in enumerate(f):
            m = k - 1 - i
            acc -= fi * ((y[m] if m >= k_lo or (m >= 0 and k_lo == 0) else past_y(m))
                         - model.y_offset)
        y[k] = acc


def check_prediction(res, models, gamma, p1, cfg: LowLevelConfig, s_init=0.9, tol=1e-6,
                     v0=0.0):
    """Every constraint (1b)-(1l) on the returned command and predictions."""
    fill, slip_p, slip_m = models
    u, k1, n_k = res.command, res.k1, res.horizon
    ts = cfg.sample_time_s
    m_c = k1 - cfg.n_contact
    assert n_k == k1 + cfg.k2_star
    # (1k) always inside the bounds
    assert np.all(u >= cfg.u_lb) and np.all(u <= cfg.u_ub)
    # (1b, 1c, 1g, 1h): one pressure trajectory, the slip-phase model continuing on the
    # same past pressures and commands (the state carried across the switch)
    p = np.zeros(n_k)
    simulate(fill, u, 0, k1, p, lambda m: fill.y_offset, lambda m: fill.u_offset)
    simulate(slip_p, u, k1, n_k, p, lambda m: p[m], lambda m: fill.u_offset)
    np.testing.assert_allclose(res.pressure_bar, p, atol=1e-5)
    s = np.full(n_k, np.nan)
    # past slips: the line from 1 at contact (K1 - N) to s_init at K1
    n_c = cfg.n_contact
    simulate(slip_m, u, k1, n_k, s, lambda m: s_init + (1 - s_init) * min(k1 - m, n_c) / n_c,
             lambda m: fill.u_offset)
    np.testing.assert_allclose(res.slip[k1:], s[k1:], atol=1e-6)
    assert np.all(np.isnan(res.slip[:k1]))
    # (1f), and the pressure builds up to p1 between contact and the switch
    assert res.pressure_bar[k1] == pytest.approx(p1, abs=1e-6)
    if cfg.cap_pressure_before_switch:
        assert np.all(res.pressure_bar[m_c:k1] <= p1 + tol)
        ramp = np.linspace(res.pressure_bar[m_c], p1, k1 - m_c + 1)
        np.testing.assert_allclose(res.pressure_bar[m_c : k1 + 1], ramp, atol=1e-5)
    # (1l) pressure bounds for k >= nk
    assert np.all(p[fill.nk :] >= cfg.p_lb_bar - tol) and np.all(p <= cfg.p_ub_bar + tol)
    # (1j) and (1i)
    sl = res.slip[k1:]
    assert np.all(sl >= -tol) and np.all(sl <= 1 + tol)
    assert np.max(np.abs(np.diff(sl))) <= cfg.sdot_max_per_s * ts + tol
    assert np.max(np.abs(np.diff(sl, 2))) <= cfg.sddot_max_per_s2 * ts**2 + tol
    slack = 0.0
    if cfg.slip_limits_from_switch:
        # across the switch (slip before K1 on the line from 1 at contact to s_init) the
        # limit is elastic: its violation is priced in (1a) and stays small
        before = s_init + (1 - s_init) / cfg.n_contact
        limit = cfg.sddot_max_per_s2 * ts**2
        slack = max(abs(sl[1] - 2 * sl[0] + before) - limit, 0.0)
        assert slack <= limit
    # piston: z(k+1) = a z(k) + (1 - a) gamma v(k), z(0) = 0, (1d), (1e), (1l) for z, driven
    # by the predicted pressure (default) or the command
    v = p if cfg.piston_input == "pressure" else u
    a = math.exp(-2 * math.pi * cfg.piston_pole_hz * ts)
    z = np.zeros(m_c + 1)
    for k in range(m_c):
        z[k + 1] = a * z[k] + (1 - a) * gamma * (v[k] - v0)
    np.testing.assert_allclose(res.position[: m_c + 1], z, atol=1e-6)
    assert np.all(np.isnan(res.position[m_c + 1 :]))
    assert z[m_c] == pytest.approx(cfg.z_final, abs=1e-6)
    z_low = -cfg.z_final if cfg.piston_offset_allowed else 0.0
    assert np.all(z >= z_low - tol) and np.all(z <= cfg.z_final + tol)
    w = 2 * math.pi * cfg.piston_pole_hz
    zdot = w * (gamma * (v[m_c] - v0) - z[m_c])
    assert zdot <= cfg.epsilon_per_s + 1e-5
    if cfg.piston_input == "pressure":  # the approach samples before contact, too
        lo = max(m_c - cfg.approach_samples, fill.nk)
        hold = v0 + (cfg.z_final + cfg.epsilon_per_s / w) / gamma
        assert np.all(v[lo:m_c] <= hold + 1e-5)
    assert res.t_start_pred_s == pytest.approx(m_c * ts)
    # (1a) the reported objective is the cost of the returned trajectories
    cost = np.sum(sl) + cfg.beta * np.sum(np.abs(np.diff(u))) + cfg.switch_jerk_weight * slack
    assert res.objective == pytest.approx(cost, rel=1e-6, abs=1e-8)


# -------------------------------------------------------------------------------------------
# a toy case with a known optimum
# -------------------------------------------------------------------------------------------


def toy_case():
    """p(k) = u(k-1); s(k) = 0.5 - 0.5 u(k-1); beta = 0, slip rate <= 0.05 per sample.

    p(K1) = p1 = 0.2 fixes s(K1) = 0.4; the fastest descent is 0.4, 0.35, ..., 0.05, 0, ...
    so the optimum is 0.05 (8 + 7 + ... + 1) = 1.8. The piston (gamma = 1, u <= 2) needs the
    smallest M with 2 (1 - a^M) >= 1 samples to arrive, so K1* = N + M.
    """
    press = Model(b=np.array([1.0]), f=np.array([]))
    slip = Model(b=np.array([-0.5]), f=np.array([]), y_offset=0.5)
    cfg = LowLevelConfig(k2_star=30, n_contact=3, k1_min=4, k1_max=40, beta=0.0,
                         piston_input="command", cap_pressure_before_switch=False,
                         slip_limits_from_switch=False,
                         sdot_max_per_s=5.0, sddot_max_per_s2=1e4, epsilon_per_s=100.0,
                         u_lb=0.0, u_ub=2.0)
    a = math.exp(-2 * math.pi * cfg.sample_time_s)
    m_star = math.ceil(math.log(0.5) / math.log(a))
    return ModelSet(press, press, slip), cfg, cfg.n_contact + m_star, 1.8


@pytest.mark.parametrize("path,solver", [("warm", "HIGHS"), ("direct", "HIGHS"),
                                         ("cvxpy", "CLARABEL")])
def test_toy_case_known_optimum(path, solver):
    models, cfg, k1_star, objective = toy_case()
    res = LowLevelOptimizer(cfg.replace(path=path, solver=solver)).solve(models, 1.0, 0.2)
    assert res.ok, res.message
    assert res.k1 == k1_star
    assert res.objective == pytest.approx(objective, abs=1e-6)
    expected = np.maximum(0.4 - 0.05 * np.arange(cfg.k2_star), 0.0)
    np.testing.assert_allclose(res.slip[res.k1 :], expected, atol=1e-6)
    check_prediction(res, models, 1.0, 0.2, cfg)


# -------------------------------------------------------------------------------------------
# the reference (realistic) case
# -------------------------------------------------------------------------------------------


def test_constraints_hold_on_returned_predictions(ref_models, ref_result):
    cfg = LowLevelConfig()
    check_prediction(ref_result, ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, cfg)
    # K1* strictly inside the default bracket, so the bisection is really exercised
    assert cfg.k1_min < ref_result.k1 < cfg.k1_max
    assert ref_result.n_lps <= 1 + math.ceil(math.log2(cfg.k1_max - cfg.k1_min + 1))
    assert ref_result.solve_time_s > 0 and len(ref_result.candidates) == ref_result.n_lps


@pytest.mark.parametrize("path,solver", [("direct", "HIGHS"), ("warm", "HIGHS"),
                                         ("cvxpy", "CLARABEL")])
def test_preloaded_piston_model(ref_models, ref_result, path, solver):
    """With an input offset v0 the piston model strokes only on the pressure above v0: the
    constraints hold with the offset, a positive v0 (a preload) needs a longer fill, and
    every path gives the same answer."""
    cfg = LowLevelConfig(piston_offset_allowed=True, path=path, solver=solver)
    v0 = 0.1 * REFERENCE_P1_BAR
    res = LowLevelOptimizer(cfg).solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR,
                                       piston_offset=v0)
    assert res.ok, res.message
    check_prediction(res, ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, cfg, v0=v0)
    assert res.k1 > ref_result.k1  # the preload costs filling time
    direct = LowLevelOptimizer(cfg.replace(path="direct", solver="HIGHS")).solve(
        ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, piston_offset=v0)
    assert res.k1 == direct.k1
    assert res.objective == pytest.approx(direct.objective, rel=1e-6)
    # the paper's model: v0 = 0 gives the default answer
    zero = LowLevelOptimizer(cfg).solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert zero.k1 == ref_result.k1
    assert zero.objective == pytest.approx(ref_result.objective, rel=1e-6)


@pytest.mark.parametrize("path,solver", [("direct", "HIGHS"), ("warm", "HIGHS"),
                                         ("cvxpy", "CLARABEL")])
def test_contact_pressure_bound(ref_models, ref_result, path, solver):
    """A bound on the pressure at the contact sample K1-N holds there only: the approach
    before it still reaches 1/gamma (the piston model must arrive), the ramp to p1 starts
    from the bound, and every path gives the same answer."""
    cfg = LowLevelConfig(path=path, solver=solver)
    m_c0 = ref_result.k1 - cfg.n_contact
    cap = ref_result.pressure_bar[m_c0] - 0.5
    res = LowLevelOptimizer(cfg).solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR,
                                       p_contact_max_bar=cap)
    assert res.ok, res.message
    check_prediction(res, ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, cfg)
    m_c = res.k1 - cfg.n_contact
    assert res.pressure_bar[m_c] <= cap + 1e-6
    assert res.pressure_bar[m_c - 1] >= 1.0 / REFERENCE_GAMMA - 1e-6
    direct = LowLevelOptimizer(cfg.replace(path="direct", solver="HIGHS")).solve(
        ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, p_contact_max_bar=cap)
    assert res.k1 == direct.k1
    assert res.objective == pytest.approx(direct.objective, rel=1e-6)
    bad = LowLevelOptimizer(cfg).solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR,
                                       p_contact_max_bar=-1.0)
    assert bad.status == "invalid_input" and "p_contact_max_bar" in bad.message


def test_piston_offset_refused_unless_allowed(ref_models):
    opt = LowLevelOptimizer(LowLevelConfig(path="direct"))
    res = opt.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, piston_offset=0.5)
    assert res.status == "invalid_input" and "piston_offset_allowed" in res.message
    res = LowLevelOptimizer(LowLevelConfig(path="direct", piston_offset_allowed=True)).solve(
        ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, piston_offset=math.nan)
    assert res.status == "invalid_input" and "piston_offset" in res.message


def test_landing_with_a_least_slip_rate_reaches_zero(ref_models):
    """The exponential landing never reaches zero; with a least rate r it does, at a slip
    rate of at most c s + r per second (c the landing rate)."""
    c, r = 15.0, 0.3
    base = LowLevelConfig(path="direct", landing_rate_per_s=c)
    exp_only = LowLevelOptimizer(base).solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert exp_only.ok and exp_only.synchronisation_index is None
    cfg = base.replace(landing_min_rate_per_s=r)
    res = LowLevelOptimizer(cfg).solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.ok and res.synchronisation_index is not None
    check_prediction(res, ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, cfg)
    sl = res.slip[res.k1:]
    ts = cfg.sample_time_s
    fall = sl[:-1] - sl[1:]
    assert np.all(fall <= (c * sl[:-1] + r) * ts + 1e-7)
    k = res.synchronisation_index - res.k1
    assert fall[k - 1] <= (c * sl[k - 1] + r) * ts + 1e-7 and sl[k - 1] < 0.05
    cl = LowLevelOptimizer(cfg.replace(path="cvxpy", solver="CLARABEL")).solve(
        ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert cl.k1 == res.k1 and cl.objective == pytest.approx(res.objective, rel=1e-6)


def test_slip_reaches_zero_inside_horizon(ref_result):
    k_sync = ref_result.synchronisation_index
    assert k_sync is not None and ref_result.k1 < k_sync < ref_result.horizon - 5
    assert np.all(np.abs(ref_result.slip[k_sync:]) < 1e-6)


def test_tighter_jerk_bound_gives_longer_synchronisation(ref_models):
    syncs = []
    for sddot in (12.0, 6.0):
        res = LowLevelOptimizer(LowLevelConfig(sddot_max_per_s2=sddot)).solve(
            ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
        assert res.ok
        syncs.append(res.synchronisation_index - res.k1)
    assert syncs[1] > syncs[0]


@pytest.mark.parametrize("gamma", [REFERENCE_GAMMA, 1.5])
def test_bisection_matches_linear_scan_and_k1_minus_one_infeasible(ref_models, gamma):
    opt = LowLevelOptimizer(LowLevelConfig(path="direct", search="bisection"))
    bis = opt.solve(ref_models, gamma, REFERENCE_P1_BAR)
    lin = opt.solve(ref_models, gamma, REFERENCE_P1_BAR, search="linear")
    assert bis.ok and lin.ok
    assert bis.k1 == lin.k1
    assert lin.n_lps == lin.k1 - opt.config.k1_min + 1  # the scan stopped at the first feasible
    assert bis.objective == pytest.approx(lin.objective, rel=1e-9)
    below = opt.solve_k1(ref_models, gamma, REFERENCE_P1_BAR, bis.k1 - 1)
    assert below.status == "infeasible" and not below.ok and below.command is None
    assert opt.solve_k1(ref_models, gamma, REFERENCE_P1_BAR, bis.k1).ok


def test_virtual_bracket_end_gives_same_k1(ref_models, ref_result):
    cfg = LowLevelConfig(path="direct", check_k1_max_first=False)
    res = LowLevelOptimizer(cfg).solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.k1 == ref_result.k1
    assert all(c.k1 != cfg.k1_max for c in res.candidates)


def test_clarabel_and_highs_agree(ref_models, ref_result):
    res = {}
    for solver in ("CLARABEL", "HIGHS"):
        res[solver] = LowLevelOptimizer(LowLevelConfig(solver=solver, path="cvxpy")).solve(
            ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
        assert res[solver].ok, res[solver].message
        assert res[solver].k1 == ref_result.k1
    c, h = res["CLARABEL"], res["HIGHS"]
    assert c.objective == pytest.approx(h.objective, rel=1e-6)
    assert h.objective == pytest.approx(ref_result.objective, rel=1e-7)
    # every candidate both solved to optimality agrees too
    hc = {x.k1: x.objective for x in h.candidates if x.status == "optimal"}
    for x in c.candidates:
        if x.status == "optimal":
            assert x.objective == pytest.approx(hc[x.k1], rel=1e-6)
    check_prediction(c, ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, LowLevelConfig(),
                     tol=1e-6)


def test_dpp_problem_compiled_once_and_reused(ref_models):
    """The cached cvxpy problem, re-solved with new parameter values, matches the floor."""
    opt = LowLevelOptimizer(LowLevelConfig(solver="HIGHS", path="cvxpy"))
    direct = LowLevelOptimizer(LowLevelConfig(path="direct"))
    seq = campaign_sequence(2, seed=3)
    first = opt.solve(*seq[0])
    compiled = dict(opt._cvxpy)
    second = opt.solve(*seq[1])
    assert first.ok and second.ok
    assert all(opt._cvxpy[k] is v for k, v in compiled.items())
    ref = direct.solve(*seq[1])
    assert second.k1 == ref.k1
    assert second.objective == pytest.approx(ref.objective, rel=1e-7)


def test_warm_path_matches_cold_over_a_campaign():
    warm = LowLevelOptimizer(LowLevelConfig(search="bisection"))  # HIGHS, path auto: warm
    cold = LowLevelOptimizer(LowLevelConfig(path="direct", search="bisection"))
    assert warm.config.resolved_path == "warm"
    iterations = []
    for models, gamma, p1 in campaign_sequence(4, seed=2):
        w, c = warm.solve(models, gamma, p1), cold.solve(models, gamma, p1)
        assert w.ok and c.ok
        assert w.k1 == c.k1
        assert w.objective == pytest.approx(c.objective, rel=1e-6)
        iterations.append(sum(x.iterations for x in w.candidates))
        check_prediction(w, models, gamma, p1, warm.config)
    # restarted from the previous bases: far fewer simplex iterations than the cold start
    assert max(iterations[1:]) < 0.5 * iterations[0]


def test_search_from_previous_k1_gives_the_bisection_answer(ref_models):
    """The default search starts at the previous K1* and gallops; K1* moving down and up."""
    default = LowLevelOptimizer()  # search="from_previous", warm HiGHS
    bisect = LowLevelOptimizer(LowLevelConfig(search="bisection"))
    assert default.config.search == "from_previous"
    n_lps = []
    for gamma in (REFERENCE_GAMMA, REFERENCE_GAMMA, 1.5, 5.0, 1.2, REFERENCE_GAMMA):
        d = default.solve(ref_models, gamma, REFERENCE_P1_BAR)
        b = bisect.solve(ref_models, gamma, REFERENCE_P1_BAR)
        assert d.ok and b.ok
        assert d.k1 == b.k1
        assert d.objective == pytest.approx(b.objective, rel=1e-7)
        n_lps.append(d.n_lps)
    assert n_lps[0] == bisect.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR).n_lps
    assert n_lps[1] == 2  # K1* unchanged: K1* feasible, K1* - 1 infeasible
    # a hint outside the bracket, and a bracket with no feasible K1
    k1_ref = bisect.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR).k1
    for hint in (500, 0):
        res = default.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, k1_hint=hint)
        assert res.ok and res.k1 == k1_ref
    tight = LowLevelOptimizer(LowLevelConfig(k1_max=24))
    assert tight.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR,
                       k1_hint=22).status == "infeasible_bracket"


def test_osqp_refused_where_its_answer_would_be_wrong(ref_models, ref_result):
    cfg = LowLevelConfig(solver="OSQP", osqp_eps=1e-3, osqp_max_iter=4000)
    res = LowLevelOptimizer(cfg).solve_k1(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR,
                                          ref_result.k1)
    assert res.status == "inaccurate" and not res.ok and res.command is None
    assert "refused" in res.message and "OSQP" in res.message


# -------------------------------------------------------------------------------------------
# robustness and bad input
# -------------------------------------------------------------------------------------------


def test_nan_and_unstable_models_refused_before_solving(ref_models):
    opt = LowLevelOptimizer()
    fill, slip_p, slip = ref_models
    nan_model = Model(b=np.array([np.nan, 1.0]), f=np.asarray(fill.f), u_offset=0.13)
    res = opt.solve(ModelSet(nan_model, slip_p, slip), 3.0, 5.0)
    assert res.status == "model_invalid" and not res.ok and res.n_lps == 0
    assert "filling" in res.message
    unstable = Model(b=np.asarray(slip.b), f=np.poly([1.001, 0.6, 0.3])[1:], u_offset=0.25)
    res = opt.solve(ModelSet(fill, slip_p, unstable), 3.0, 5.0)
    assert res.status == "model_unstable" and res.n_lps == 0 and "slip model" in res.message
    integrator = Model(b=np.asarray(slip.b), f=np.poly([1.0, 0.6, 0.3])[1:])
    assert opt.solve(ModelSet(fill, slip_p, integrator), 3.0, 5.0).status == "model_unstable"
    with pytest.raises(ValueError, match="unstable") as err:
        opt.prepare(ModelSet(fill, slip_p, unstable), 3.0, 5.0)
    assert err.value.status == "model_unstable"
    assert opt.last_feasible is None


def test_bad_gamma_and_p1_give_clear_status(ref_models):
    opt = LowLevelOptimizer()
    assert opt.solve(ref_models, -1.0, 5.0).status == "invalid_input"
    assert opt.solve(ref_models, float("nan"), 5.0).status == "invalid_input"
    res = opt.solve(ref_models, 3.0, 25.0)
    assert res.status == "invalid_input" and "p1_bar" in res.message


def test_bracket_without_feasible_k1(ref_models, ref_result):
    opt = LowLevelOptimizer(LowLevelConfig(k1_max=ref_result.k1 - 1))
    res = opt.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.status == "infeasible_bracket" and not res.ok
    assert res.command is None and res.k1 is None and res.n_lps == 1
    assert "no feasible K1" in res.message


def test_time_limit_gives_clear_status_and_last_feasible_command_kept(ref_models):
    opt = LowLevelOptimizer(LowLevelConfig(path="direct"))
    good = opt.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert good.ok and opt.last_feasible is good
    slow = LowLevelOptimizer(LowLevelConfig(path="direct", time_limit_per_lp_s=1e-7))
    slow.last_feasible = good
    res = slow.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.status == "time_limit" and res.command is None
    assert "time limit" in res.message
    assert slow.last_feasible is good


@pytest.mark.parametrize(
    "changes,field",
    [
        (dict(u_lb=1.0, u_ub=0.5), "u_ub"),
        (dict(p_lb_bar=5.0, p_ub_bar=1.0), "p_ub_bar"),
        (dict(n_contact=20, k1_min=20), "k1_min"),
        (dict(k1_min=50, k1_max=40), "k1_max"),
        (dict(sample_time_s=float("nan")), "sample_time_s"),
        (dict(sdot_max_per_s=0.0), "sdot_max_per_s"),
        (dict(beta=-0.1), "beta"),
        (dict(solver="MOSEK"), "solver"),
        (dict(solver="CLARABEL", path="warm"), "path"),
    ],
)
def test_bad_config_raises_value_error_naming_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        LowLevelConfig(**changes)


def test_solver_names_case_insensitive_and_auto_path():
    assert LowLevelConfig(solver="clarabel").solver_name == "CLARABEL"
    assert LowLevelConfig(solver="clarabel").resolved_path == "cvxpy"
    assert LowLevelConfig().resolved_path == "warm"


def test_predictions_match_output_error_model_simulation(ref_models, ref_result):
    """Cross-check with identification.OutputErrorModel: the slip-phase models continue from
    the filling phase's past pressures and commands (the state carried across the switch)."""
    oe = pytest.importorskip("identification.oe_model")
    fill, slip_p, slip = (
        oe.OutputErrorModel(m.b, m.f, m.nk, sample_time_s=0.01, u_offset=m.u_offset,
                            y_offset=m.y_offset)
        for m in ref_models
    )
    res = LowLevelOptimizer().solve(ModelSet(fill, slip_p, slip), REFERENCE_GAMMA,
                                    REFERENCE_P1_BAR)
    assert res.ok and res.k1 == ref_result.k1
    u, p, k1 = res.command, res.pressure_bar, res.k1
    np.testing.assert_allclose(p[:k1], fill.simulate(u[:k1]), atol=1e-6)
    n_u = slip_p.b.size + slip_p.nk - 1
    p2 = slip_p.simulate(u[k1:], y_past=p[k1 - slip_p.f.size : k1], u_past=u[k1 - n_u : k1])
    np.testing.assert_allclose(p[k1:], p2, atol=1e-6)
    n_u = slip.b.size + slip.nk - 1
    n_c = LowLevelConfig().n_contact
    s_line = 0.9 + 0.1 * np.arange(slip.f.size, 0, -1) / n_c  # from 1 at contact to 0.9 at K1
    s2 = slip.simulate(u[k1:], y_past=s_line, u_past=u[k1 - n_u : k1])
    np.testing.assert_allclose(res.slip[k1:], s2, atol=1e-6)


def test_solver_failure_gives_clear_status(ref_models, monkeypatch):
    opt = LowLevelOptimizer()

    def broken(inst):
        raise RuntimeError("simulated HiGHS crash")

    monkeypatch.setattr(opt._warm, "solve", broken)
    res = opt.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.status == "solver_error" and not res.ok and res.command is None
    assert "simulated HiGHS crash" in res.message and res.n_lps == 1


def test_zero_coefficients_and_pure_delay_models(ref_models):
    """A leading zero in b (an extra delay written as a coefficient) is the same model as nk+1."""
    fill, slip_p, slip = ref_models
    delayed = Model(b=np.concatenate([[0.0], fill.b]), f=np.asarray(fill.f), nk=0,
                    u_offset=fill.u_offset)
    a = LowLevelOptimizer(LowLevelConfig(path="direct")).solve(
        ModelSet(delayed, slip_p, slip), REFERENCE_GAMMA, REFERENCE_P1_BAR)
    b = LowLevelOptimizer(LowLevelConfig(path="direct")).solve(
        ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert a.ok and b.ok and a.k1 == b.k1
    assert a.objective == pytest.approx(b.objective, rel=1e-7)
