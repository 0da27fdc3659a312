"""Tests of the low-level optimizer: the LP (1a-1l) and its extensions, the K1 search, back ends.

The returned predictions are checked against every row of the LP by simulating the models'
difference equations here, independently of the LP code (:func:`check_prediction`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from identification import OutputErrorModel
from ilc.lowlevel import (
    FillCap,
    Landing,
    LowLevelOptimizer,
    LPSpec,
    ModelSet,
    PressureDrivenPiston,
    PressureRamp,
    Refused,
    SolverOptions,
    SwitchJerk,
    make_lp_data,
)
from ilc.lowlevel.reference import (
    REFERENCE_GAMMA,
    REFERENCE_P1_BAR,
    campaign_sequence,
    reference_models,
    reference_spec,
)


@dataclass
class RawModel:
    """A bare model with the attributes the low level reads (can hold NaN, unlike
    :class:`identification.OutputErrorModel`)."""

    b: np.ndarray
    f: np.ndarray
    nk: int = 1
    u_offset: float = 0.0
    y_offset: float = 0.0


@pytest.fixture(scope="module")
def ref_models() -> ModelSet:
    return reference_models()


@pytest.fixture(scope="module")
def ref_result(ref_models):
    opt = LowLevelOptimizer(reference_spec(), SolverOptions(path="direct"))
    res = opt.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.ok, res.message
    return res


def synchronisation_index(res) -> int | None:
    """First sample from which the predicted slip stays below 1e-6 (None if never)."""
    above = np.flatnonzero(~(np.nan_to_num(res.slip, nan=1.0) <= 1e-6))
    if above.size == 0:
        return 0
    last = int(above[-1]) + 1
    return last if last < res.slip.size else None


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


def check_prediction(res, models, gamma, p1, spec: LPSpec, s_init=0.9, tol=1e-6,
                     p_contact_max_bar=math.inf, u_past=None, p_past=None):
    """Every constraint (1b)-(1l) and of the spec's extensions on the returned command and
    predictions, and the objective (1a). ``u_past``, ``p_past``: chronological values before
    k = 0 (older ones repeat the first), default at rest at the filling model's offsets."""
    fill, slip_p, slip_m = models

    def before(values, default):
        arr = np.atleast_1d(np.asarray(default if values is None else values, dtype=float))
        return lambda m: arr[max(arr.size + m, 0)]

    past_u, past_p = before(u_past, fill.u_offset), before(p_past, fill.y_offset)
    u, k1, n_k = res.command, res.k1, res.horizon
    ts = spec.sample_time_s
    m_c = k1 - spec.n_contact
    assert n_k == k1 + spec.k2_star
    # (1k) always inside the bounds; with a fill cap, lower before the contact sample
    assert np.all(u >= spec.u_lb) and np.all(u <= spec.u_ub)
    if spec.fill_cap is not None:
        assert np.all(u[:m_c] <= spec.fill_cap.u_max + tol)
    # (1b, 1c, 1g, 1h): one pressure trajectory, the slip-phase model continuing on the
    # same past pressures and commands (the state carried across the switch)
    p = np.zeros(n_k)
    simulate(fill, u, 0, k1, p, past_p, past_u)
    simulate(slip_p, u, k1, n_k, p, lambda m: p[m] if m >= 0 else past_p(m), past_u)
    np.testing.assert_allclose(res.pressure_bar, p, atol=1e-5)
    s = np.full(n_k, np.nan)
    # past slips: the line from 1 at contact (K1 - N) to s_init at K1
    n_c = spec.n_contact
    simulate(slip_m, u, k1, n_k, s, lambda m: s_init + (1 - s_init) * min(k1 - m, n_c) / n_c,
             past_u)
    np.testing.assert_allclose(res.slip[k1:], s[k1:], atol=1e-6)
    assert np.all(np.isnan(res.slip[:k1]))
    # (1f), and the pressure builds up to p1 between contact and the switch
    assert res.pressure_bar[k1] == pytest.approx(p1, abs=1e-6)
    if spec.pressure_ramp is not None:
        assert np.all(res.pressure_bar[m_c:k1] <= p1 + tol)
        ramp = np.linspace(res.pressure_bar[m_c], p1, k1 - m_c + 1)
        np.testing.assert_allclose(res.pressure_bar[m_c : k1 + 1], ramp, atol=1e-5)
    assert res.pressure_bar[m_c] <= p_contact_max_bar + tol
    # (1l) pressure bounds for k >= nk
    assert np.all(p[fill.nk :] >= spec.p_lb_bar - tol) and np.all(p <= spec.p_ub_bar + tol)
    # (1j) and (1i)
    sl = res.slip[k1:]
    assert np.all(sl >= -tol) and np.all(sl <= 1 + tol)
    assert np.max(np.abs(np.diff(sl))) <= spec.sdot_max_per_s * ts + tol
    assert np.max(np.abs(np.diff(sl, 2))) <= spec.sddot_max_per_s2 * ts**2 + tol
    slack = 0.0
    if spec.switch_jerk is not None:
        # across the switch (slip before K1 on the line from 1 at contact to s_init) the
        # limit is elastic: its violation is priced in (1a) and stays small
        before = s_init + (1 - s_init) / spec.n_contact
        limit = spec.sddot_max_per_s2 * ts**2
        slack = max(abs(sl[1] - 2 * sl[0] + before) - limit, 0.0)
        assert slack <= limit
    if spec.landing is not None:  # exponential landing: s(k) >= (1 - c Ts) s(k-1)
        c = spec.landing.rate_per_s
        assert np.all(sl[1:] >= (1 - c * ts) * sl[:-1] - tol)
    # piston: z(k+1) = a z(k) + (1 - a) gamma v(k), z(0) = 0, (1d), (1e), (1l) for z, driven
    # by the predicted pressure (extension) or the command (the paper)
    v = p if spec.pressure_piston is not None else u
    a = math.exp(-2 * math.pi * spec.piston_pole_hz * ts)
    z = np.zeros(m_c + 1)
    for k in range(m_c):
        z[k + 1] = a * z[k] + (1 - a) * gamma * v[k]
    np.testing.assert_allclose(res.position[: m_c + 1], z, atol=1e-6)
    assert np.all(np.isnan(res.position[m_c + 1 :]))
    assert z[m_c] == pytest.approx(spec.z_final, abs=1e-6)
    assert np.all(z >= -tol) and np.all(z <= spec.z_final + tol)
    w = 2 * math.pi * spec.piston_pole_hz
    zdot = w * (gamma * v[m_c] - z[m_c])
    assert zdot <= spec.epsilon_per_s + 1e-5
    if spec.pressure_piston is not None:  # the approach samples before contact, too
        lo = max(m_c - spec.pressure_piston.approach_samples, fill.nk)
        hold = (spec.z_final + spec.epsilon_per_s / w) / gamma
        assert np.all(v[lo:m_c] <= hold + 1e-5)
    assert res.t_start_pred_s == pytest.approx(m_c * ts)
    # (1a) the reported objective is the cost of the returned trajectories
    weight = 0.0 if spec.switch_jerk is None else spec.switch_jerk.weight
    cost = np.sum(sl) + spec.beta * np.sum(np.abs(np.diff(u))) + weight * slack
    assert res.objective == pytest.approx(cost, rel=1e-6, abs=1e-8)


# -------------------------------------------------------------------------------------------
# the specification: the paper's LP and the reference case's extensions
# -------------------------------------------------------------------------------------------


def test_default_spec_is_the_papers_lp_and_reference_spec_adds_the_contact_shaping():
    assert LPSpec().extensions() == {} and LPSpec().piston_input == "command"
    ref = reference_spec()
    assert set(ref.extensions()) == {"pressure_piston", "pressure_ramp", "switch_jerk"}
    assert ref.piston_input == "pressure"
    assert ref.pressure_piston.approach_samples == 1 and ref.switch_jerk.weight == 1e4
    # the paper's numbers are untouched by the extensions
    assert ref.replace(pressure_piston=None, pressure_ramp=None, switch_jerk=None) == LPSpec()
    assert ref.fill_u_max == ref.u_ub
    assert reference_spec(fill_cap=FillCap(u_max=0.5)).fill_u_max == 0.5
    assert reference_spec(fill_cap=FillCap(u_max=5.0)).fill_u_max == ref.u_ub


# -------------------------------------------------------------------------------------------
# a toy case with a known optimum
# -------------------------------------------------------------------------------------------


def toy_case():
    """p(k) = u(k-1); s(k) = 0.5 - 0.5 u(k-1); beta = 0, slip rate <= 0.05 per sample.

    p(K1) = p1 = 0.2 fixes s(K1) = 0.4; the fastest descent is 0.4, 0.35, ..., 0.05, 0, ...
    so the optimum is 0.05 (8 + 7 + ... + 1) = 1.8. The piston (gamma = 1, u <= 2) needs the
    smallest M with 2 (1 - a^M) >= 1 samples to arrive, so K1* = N + M.
    """
    press = OutputErrorModel([1.0], [], 1)
    slip = OutputErrorModel([-0.5], [], 1, y_offset=0.5)
    spec = LPSpec(k2_star=30, n_contact=3, k1_min=4, k1_max=40, beta=0.0,
                  sdot_max_per_s=5.0, sddot_max_per_s2=1e4, epsilon_per_s=100.0,
                  u_lb=0.0, u_ub=2.0)
    a = math.exp(-2 * math.pi * spec.sample_time_s)
    m_star = math.ceil(math.log(0.5) / math.log(a))
    return ModelSet(press, press, slip), spec, spec.n_contact + m_star, 1.8


@pytest.mark.parametrize("path,solver", [("warm", "HIGHS"), ("direct", "HIGHS"),
                                         ("cvxpy", "CLARABEL")])
def test_toy_case_known_optimum(path, solver):
    models, spec, k1_star, objective = toy_case()
    res = LowLevelOptimizer(spec, SolverOptions(path=path, solver=solver)).solve(
        models, 1.0, 0.2)
    assert res.ok, res.message
    assert res.k1 == k1_star
    assert res.objective == pytest.approx(objective, abs=1e-6)
    expected = np.maximum(0.4 - 0.05 * np.arange(spec.k2_star), 0.0)
    np.testing.assert_allclose(res.slip[res.k1 :], expected, atol=1e-6)
    check_prediction(res, models, 1.0, 0.2, spec)


# -------------------------------------------------------------------------------------------
# the reference (realistic) case
# -------------------------------------------------------------------------------------------


def test_constraints_hold_on_returned_predictions(ref_models, ref_result):
    spec = reference_spec()
    check_prediction(ref_result, ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, spec)
    # K1* strictly inside the default bracket, so the bisection is really exercised
    assert spec.k1_min < ref_result.k1 < spec.k1_max
    assert ref_result.n_lps <= 1 + math.ceil(math.log2(spec.k1_max - spec.k1_min + 1))
    assert ref_result.solve_time_s > 0 and len(ref_result.candidates) == ref_result.n_lps


def test_papers_lp_with_a_command_driven_piston(ref_models):
    """The plain LP of the paper (1/gamma in command units: 0.4 A holds the piston)."""
    spec = LPSpec()
    gamma = 2.5
    res = LowLevelOptimizer(spec, SolverOptions(path="direct")).solve(
        ref_models, gamma, REFERENCE_P1_BAR)
    assert res.ok, res.message
    assert spec.k1_min < res.k1 < spec.k1_max
    check_prediction(res, ref_models, gamma, REFERENCE_P1_BAR, spec)
    # a slower piston model (smaller gain) needs a longer fill
    slow = LowLevelOptimizer(spec, SolverOptions(path="direct")).solve(
        ref_models, 1.0, REFERENCE_P1_BAR)
    assert slow.ok and slow.k1 > res.k1


@pytest.mark.parametrize("path,solver", [("direct", "HIGHS"), ("warm", "HIGHS"),
                                         ("cvxpy", "CLARABEL")])
def test_contact_pressure_bound(ref_models, ref_result, path, solver):
    """A bound on the pressure at the contact sample K1-N holds there only: the approach
    before it still reaches 1/gamma (the piston model must arrive), the ramp to p1 starts
    from the bound, and every path gives the same answer."""
    spec = reference_spec()
    m_c0 = ref_result.k1 - spec.n_contact
    cap = ref_result.pressure_bar[m_c0] - 0.5
    res = LowLevelOptimizer(spec, SolverOptions(path=path, solver=solver)).solve(
        ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, p_contact_max_bar=cap)
    assert res.ok, res.message
    check_prediction(res, ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, spec,
                     p_contact_max_bar=cap)
    m_c = res.k1 - spec.n_contact
    assert res.pressure_bar[m_c] <= cap + 1e-6
    assert res.pressure_bar[m_c - 1] >= 1.0 / REFERENCE_GAMMA - 1e-6
    direct = LowLevelOptimizer(spec, SolverOptions(path="direct")).solve(
        ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, p_contact_max_bar=cap)
    assert res.k1 == direct.k1
    assert res.objective == pytest.approx(direct.objective, rel=1e-6)
    bad = LowLevelOptimizer(spec).solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR,
                                        p_contact_max_bar=-1.0)
    assert bad.status == "invalid_input" and "p_contact_max_bar" in bad.message


def test_past_commands_pressures_and_s_init_enter_the_models(ref_models, ref_result):
    """The previous engagement's tail (commands and pressures before k = 0) is the models'
    past; s_init sets the slip wanted at K1 and the line of slips before it."""
    spec = reference_spec()
    u_past, p_past = [0.13, 0.2, 0.3], [0.0, 0.4, 1.5]
    opt = LowLevelOptimizer(spec, SolverOptions(path="direct"))
    res = opt.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, u_past=u_past,
                    p_past=p_past)
    assert res.ok, res.message
    check_prediction(res, ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, spec,
                     u_past=u_past, p_past=p_past)
    assert res.pressure_bar[0] != pytest.approx(ref_result.pressure_bar[0], abs=0.1)
    res = opt.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, s_init=0.95)
    assert res.ok, res.message
    check_prediction(res, ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, spec, s_init=0.95)
    assert res.slip[res.k1] == pytest.approx(0.95, abs=2e-3)


def test_fill_cap_limits_the_command_before_contact(ref_models, ref_result):
    """A lower fill cap fills more slowly: K1* grows as the cap falls."""
    k1s = []
    for u_max in (1.0, 0.6):
        spec = reference_spec(fill_cap=FillCap(u_max=u_max))
        res = LowLevelOptimizer(spec, SolverOptions(path="direct")).solve(
            ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
        assert res.ok, res.message
        check_prediction(res, ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, spec)
        m_c = res.k1 - spec.n_contact
        assert np.max(res.command[:m_c]) == pytest.approx(u_max, abs=1e-6)  # cap is active
        k1s.append(res.k1)
    assert ref_result.k1 < k1s[0] < k1s[1]


def test_exponential_landing_never_reaches_zero(ref_models, ref_result):
    """With the landing rows the slip falls at most c s per second: the predicted slip
    never reaches zero (the controller's lock-up tail clamps the clutch)."""
    c = 15.0
    spec = reference_spec(landing=Landing(rate_per_s=c))
    res = LowLevelOptimizer(spec, SolverOptions(path="direct")).solve(
        ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.ok, res.message
    assert synchronisation_index(res) is None
    check_prediction(res, ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, spec)
    sl = res.slip[res.k1 :]
    fall = sl[:-1] - sl[1:]
    assert np.all(fall <= c * sl[:-1] * spec.sample_time_s + 1e-7)
    assert np.all(sl > 0) and sl[-1] < 0.05  # it does land, close to zero
    assert res.objective > ref_result.objective  # a constraint more costs slip
    cl = LowLevelOptimizer(spec, SolverOptions(path="cvxpy", solver="CLARABEL")).solve(
        ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert cl.k1 == res.k1 and cl.objective == pytest.approx(res.objective, rel=1e-6)


def test_slip_reaches_zero_inside_horizon(ref_result):
    k_sync = synchronisation_index(ref_result)
    assert k_sync is not None and ref_result.k1 < k_sync < ref_result.horizon - 5
    assert np.all(np.abs(ref_result.slip[k_sync:]) < 1e-6)


def test_tighter_jerk_bound_gives_longer_synchronisation(ref_models):
    syncs = []
    for sddot in (12.0, 6.0):
        res = LowLevelOptimizer(reference_spec(sddot_max_per_s2=sddot)).solve(
            ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
        assert res.ok
        syncs.append(synchronisation_index(res) - res.k1)
    assert syncs[1] > syncs[0]


@pytest.mark.parametrize("gamma", [REFERENCE_GAMMA, 1.5])
def test_bisection_matches_linear_scan_and_k1_minus_one_infeasible(ref_models, gamma):
    opt = LowLevelOptimizer(reference_spec(), SolverOptions(path="direct", search="bisection"))
    bis = opt.solve(ref_models, gamma, REFERENCE_P1_BAR)
    lin = opt.solve(ref_models, gamma, REFERENCE_P1_BAR, search="linear")
    assert bis.ok and lin.ok
    assert bis.k1 == lin.k1
    assert lin.n_lps == lin.k1 - opt.spec.k1_min + 1  # the scan stopped at the first feasible
    assert bis.objective == pytest.approx(lin.objective, rel=1e-9)
    below = opt.solve(ref_models, gamma, REFERENCE_P1_BAR, k1=bis.k1 - 1)
    assert below.status == "infeasible" and not below.ok and below.command is None
    assert below.n_lps == 1
    at = opt.solve(ref_models, gamma, REFERENCE_P1_BAR, k1=bis.k1)
    assert at.ok and at.k1 == bis.k1 and at.objective == pytest.approx(bis.objective, rel=1e-9)


def test_virtual_bracket_end_gives_same_k1(ref_models, ref_result):
    spec = reference_spec()
    res = LowLevelOptimizer(spec, SolverOptions(path="direct", check_k1_max_first=False)).solve(
        ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.k1 == ref_result.k1
    assert all(c.k1 != spec.k1_max for c in res.candidates)


def test_clarabel_and_highs_agree(ref_models, ref_result):
    res = {}
    for solver in ("CLARABEL", "HIGHS"):
        res[solver] = LowLevelOptimizer(reference_spec(),
                                        SolverOptions(solver=solver, path="cvxpy")).solve(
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
    check_prediction(c, ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, reference_spec(),
                     tol=1e-6)


@pytest.fixture(scope="module")
def campaign():
    """The reference case and 3 engagements of a campaign, with HiGHS-direct's answers."""
    seq = campaign_sequence(4, seed=1)
    direct = LowLevelOptimizer(reference_spec(), SolverOptions(path="direct"))
    return seq, [direct.solve(*case) for case in seq]


@pytest.mark.parametrize("solver,path", [("HIGHS", "warm"), ("CLARABEL", "cvxpy"),
                                         ("CLARABEL", "cvxpy_rebuild")])
def test_back_ends_agree_over_a_campaign(campaign, solver, path):
    """HiGHS warm-started and cvxpy-CLARABEL (compiled once, or rebuilt for every LP) give
    HiGHS-direct's K1* and objectives, engagement after engagement."""
    seq, reference = campaign
    assert len(reference) == 4 and len({r.k1 for r in reference}) >= 2  # K1* moves
    opt = LowLevelOptimizer(reference_spec(), SolverOptions(solver=solver, path=path))
    for (models, gamma, p1), ref in zip(seq, reference, strict=True):
        assert ref.ok, ref.message
        res = opt.solve(models, gamma, p1)
        assert res.ok, res.message
        assert (res.solver, res.path) == (solver, path)
        assert res.k1 == ref.k1
        assert res.objective == pytest.approx(ref.objective, rel=1e-6)
        # every candidate both solved to optimality agrees too
        ref_obj = {c.k1: c.objective for c in ref.candidates if c.status == "optimal"}
        for c in res.candidates:
            if c.status == "optimal" and c.k1 in ref_obj:
                assert c.objective == pytest.approx(ref_obj[c.k1], rel=1e-6)


def test_dpp_problem_compiled_once_and_reused(ref_models):
    """The cached cvxpy problem, re-solved with new parameter values, matches the floor."""
    opt = LowLevelOptimizer(reference_spec(), SolverOptions(solver="HIGHS", path="cvxpy"))
    direct = LowLevelOptimizer(reference_spec(), SolverOptions(path="direct"))
    seq = campaign_sequence(2, seed=3)
    first = opt.solve(*seq[0])
    backend = opt.backend("HIGHS", "cvxpy")
    compiled = dict(backend._problems)
    assert len(compiled) == first.n_lps  # one compiled problem per candidate K1
    second = opt.solve(*seq[1])
    assert first.ok and second.ok
    assert all(backend._problems[k] is v for k, v in compiled.items())
    assert len(backend._problems) < len(compiled) + second.n_lps  # some were re-used
    ref = direct.solve(*seq[1])
    assert second.k1 == ref.k1
    assert second.objective == pytest.approx(ref.objective, rel=1e-7)


def test_warm_path_matches_cold_over_a_campaign():
    warm = LowLevelOptimizer(reference_spec(), SolverOptions(search="bisection"))  # auto: warm
    cold = LowLevelOptimizer(reference_spec(), SolverOptions(path="direct", search="bisection"))
    assert warm.options.resolved_path == "warm"
    iterations = []
    for models, gamma, p1 in campaign_sequence(4, seed=2):
        w, c = warm.solve(models, gamma, p1), cold.solve(models, gamma, p1)
        assert w.ok and c.ok
        assert w.path == "warm" and c.path == "direct"
        assert w.k1 == c.k1
        assert w.objective == pytest.approx(c.objective, rel=1e-6)
        iterations.append(sum(x.iterations for x in w.candidates))
        check_prediction(w, models, gamma, p1, warm.spec)
    # restarted from the previous bases: far fewer simplex iterations than the cold start
    assert max(iterations[1:]) < 0.5 * iterations[0]


def test_search_from_previous_k1_gives_the_bisection_answer(ref_models):
    """The default search starts at the previous K1* and gallops; K1* moving down and up."""
    default = LowLevelOptimizer(reference_spec())  # search="from_previous", warm HiGHS
    bisect = LowLevelOptimizer(reference_spec(), SolverOptions(search="bisection"))
    assert default.options.search == "from_previous"
    n_lps, k1s, b_lps = [], [], []
    for gamma in (REFERENCE_GAMMA, REFERENCE_GAMMA, 1.5, 5.0, 1.2, REFERENCE_GAMMA):
        d = default.solve(ref_models, gamma, REFERENCE_P1_BAR)
        b = bisect.solve(ref_models, gamma, REFERENCE_P1_BAR)
        b_lps.append(b.n_lps)
        assert d.ok and b.ok
        assert d.k1 == b.k1
        assert d.objective == pytest.approx(b.objective, rel=1e-7)
        n_lps.append(d.n_lps)
        k1s.append(d.k1)
    assert len(set(k1s)) >= 3  # K1* really moved
    assert n_lps[0] == b_lps[0]  # no previous K1*: the same bisection (both fresh)
    assert n_lps[1] == 2  # K1* unchanged: K1* feasible, K1* - 1 infeasible
    # a hint outside the bracket, and a bracket with no feasible K1
    k1_ref = bisect.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR).k1
    for hint in (500, 0):
        res = default.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, k1_hint=hint)
        assert res.ok and res.k1 == k1_ref
    tight = LowLevelOptimizer(reference_spec(k1_max=24))
    assert tight.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR,
                       k1_hint=22).status == "infeasible_bracket"


def test_osqp_refused_where_its_answer_would_be_wrong(ref_models, ref_result):
    """OSQP (a first-order method) at a loose tolerance either calls the LP solved with rows
    violated beyond feas_tol or stops at its iteration limit (which one depends on the OSQP
    version); both are refused. At a tighter tolerance it hits its iteration limit: refused."""
    opts = SolverOptions(solver="OSQP", osqp_eps=1e-2)
    res = LowLevelOptimizer(reference_spec(), opts).solve(
        ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR, k1=ref_result.k1)
    assert res.status == "inaccurate" and not res.ok and res.command is None
    assert "refused" in res.message and "OSQP" in res.message
    assert "feas_tol" in res.message or "iteration limit" in res.message
    res = LowLevelOptimizer(reference_spec(), opts.replace(osqp_eps=1e-4, osqp_max_iter=4000)
                            ).solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR,
                                    k1=ref_result.k1)
    assert res.status == "inaccurate" and res.command is None
    assert "OSQP" in res.message and "iteration limit" in res.message


# -------------------------------------------------------------------------------------------
# robustness and bad input
# -------------------------------------------------------------------------------------------


def test_nan_and_unstable_models_refused_before_solving(ref_models):
    opt = LowLevelOptimizer(reference_spec())
    fill, slip_p, slip = ref_models
    nan_model = RawModel(b=np.array([np.nan, 1.0]), f=np.asarray(fill.f), u_offset=0.13)
    res = opt.solve(ModelSet(nan_model, slip_p, slip), 3.0, 5.0)
    assert res.status == "model_invalid" and not res.ok and res.n_lps == 0
    assert "filling" in res.message
    unstable = RawModel(b=np.asarray(slip.b), f=np.poly([1.001, 0.6, 0.3])[1:], u_offset=0.25)
    res = opt.solve(ModelSet(fill, slip_p, unstable), 3.0, 5.0)
    assert res.status == "model_unstable" and res.n_lps == 0 and "slip model" in res.message
    integrator = RawModel(b=np.asarray(slip.b), f=np.poly([1.0, 0.6, 0.3])[1:])
    assert opt.solve(ModelSet(fill, slip_p, integrator), 3.0, 5.0).status == "model_unstable"
    no_delay = RawModel(b=np.asarray(slip.b), f=np.asarray(slip.f), nk=-1)
    assert opt.solve(ModelSet(fill, slip_p, no_delay), 3.0, 5.0).status == "model_invalid"
    assert opt.solve((fill, slip_p), 3.0, 5.0).status == "model_invalid"
    # text was parsed into numbers, and a 2-D b flattened into other coefficients
    text = RawModel(b=np.asarray([str(v) for v in fill.b]), f=np.asarray(fill.f), u_offset=0.13)
    res = opt.solve(ModelSet(text, slip_p, slip), 3.0, 5.0)
    assert res.status == "model_invalid" and "b must be a 1-D array of real numbers" in res.message
    two = RawModel(b=np.vstack([fill.b, fill.b]), f=np.asarray(fill.f), u_offset=0.13)
    assert opt.solve(ModelSet(two, slip_p, slip), 3.0, 5.0).status == "model_invalid"
    with pytest.raises(Refused, match="unstable") as err:
        make_lp_data(opt.spec, ModelSet(fill, slip_p, unstable), 3.0, 5.0)
    assert err.value.status == "model_unstable" and isinstance(err.value, ValueError)
    assert opt.last_feasible is None


def test_bad_gamma_p1_and_s_init_give_clear_status(ref_models):
    opt = LowLevelOptimizer(reference_spec())
    assert opt.solve(ref_models, -1.0, 5.0).status == "invalid_input"
    assert opt.solve(ref_models, float("nan"), 5.0).status == "invalid_input"
    res = opt.solve(ref_models, 3.0, 25.0)
    assert res.status == "invalid_input" and "p1_bar" in res.message
    res = opt.solve(ref_models, 3.0, 5.0, s_init=1.5)
    assert res.status == "invalid_input" and "s_init" in res.message
    with pytest.raises(Refused, match="gamma") as err:
        make_lp_data(opt.spec, ref_models, 0.0, 5.0)
    assert err.value.status == "invalid_input"


def test_bracket_without_feasible_k1(ref_models, ref_result):
    opt = LowLevelOptimizer(reference_spec(k1_max=ref_result.k1 - 1))
    res = opt.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.status == "infeasible_bracket" and not res.ok
    assert res.command is None and res.k1 is None and res.n_lps == 1
    assert "no feasible K1" in res.message


def test_time_limit_gives_clear_status_and_last_feasible_command_kept(ref_models):
    opt = LowLevelOptimizer(reference_spec(), SolverOptions(path="direct"))
    good = opt.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert good.ok and opt.last_feasible is good
    slow = LowLevelOptimizer(reference_spec(),
                             SolverOptions(path="direct", time_limit_per_lp_s=1e-7))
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
        (dict(k2_star=2), "k2_star"),
        (dict(landing=15.0), "landing"),
        (dict(pressure_ramp=True), "pressure_ramp"),
    ],
)
def test_bad_spec_raises_value_error_naming_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        LPSpec(**changes)


@pytest.mark.parametrize(
    "make,field",
    [
        (lambda: PressureDrivenPiston(approach_samples=-1), "approach_samples"),
        (lambda: SwitchJerk(weight=0.0), "weight"),
        (lambda: Landing(rate_per_s=-1.0), "rate_per_s"),
        (lambda: FillCap(u_max=math.inf), "u_max"),
        (lambda: SolverOptions(solver="MOSEK"), "solver"),
        (lambda: SolverOptions(solver="CLARABEL", path="warm"), "path"),
        (lambda: SolverOptions(search="golden"), "search"),
        (lambda: SolverOptions(feas_tol=0.0), "feas_tol"),
        (lambda: SolverOptions(time_limit_per_lp_s=0.0), "time_limit_per_lp_s"),
    ],
)
def test_bad_extension_or_solver_options_raise_value_error_naming_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_solver_names_case_insensitive_and_auto_path():
    assert SolverOptions(solver="clarabel").solver == "CLARABEL"
    assert SolverOptions(solver="clarabel").resolved_path == "cvxpy"
    assert SolverOptions().resolved_path == "warm"
    assert SolverOptions(feas_tol=math.inf).feas_tol == math.inf  # the check switched off
    assert PressureRamp() == PressureRamp()


def test_predictions_match_output_error_model_simulation(ref_models, ref_result):
    """Cross-check with identification.OutputErrorModel.simulate: the slip-phase models
    continue from the filling phase's past pressures and commands (the state carried across
    the switch)."""
    fill, slip_p, slip = ref_models
    assert all(isinstance(m, OutputErrorModel) for m in ref_models)
    res = LowLevelOptimizer(reference_spec()).solve(ref_models, REFERENCE_GAMMA,
                                                    REFERENCE_P1_BAR)
    assert res.ok and res.k1 == ref_result.k1
    u, p, k1 = res.command, res.pressure_bar, res.k1
    np.testing.assert_allclose(p[:k1], fill.simulate(u[:k1]), atol=1e-6)
    n_u = slip_p.b.size + slip_p.nk - 1
    p2 = slip_p.simulate(u[k1:], y_past=p[k1 - slip_p.f.size : k1], u_past=u[k1 - n_u : k1])
    np.testing.assert_allclose(p[k1:], p2, atol=1e-6)
    n_u = slip.b.size + slip.nk - 1
    n_c = reference_spec().n_contact
    s_line = 0.9 + 0.1 * np.arange(slip.f.size, 0, -1) / n_c  # from 1 at contact to 0.9 at K1
    s2 = slip.simulate(u[k1:], y_past=s_line, u_past=u[k1 - n_u : k1])
    np.testing.assert_allclose(res.slip[k1:], s2, atol=1e-6)


def test_solver_failure_gives_clear_status(ref_models, monkeypatch):
    opt = LowLevelOptimizer(reference_spec())

    def broken(inst):
        raise RuntimeError("simulated HiGHS crash")

    monkeypatch.setattr(opt.backend("HIGHS", "warm"), "solve", broken)
    res = opt.solve(ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.status == "solver_error" and not res.ok and res.command is None
    assert "simulated HiGHS crash" in res.message and res.n_lps == 1


def test_zero_coefficients_and_pure_delay_models(ref_models):
    """A leading zero in b (an extra delay written as a coefficient) is the same model as nk+1."""
    fill, slip_p, slip = ref_models
    delayed = OutputErrorModel(np.concatenate([[0.0], fill.b]), fill.f, 0,
                               u_offset=fill.u_offset)
    opts = SolverOptions(path="direct")
    a = LowLevelOptimizer(reference_spec(), opts).solve(
        ModelSet(delayed, slip_p, slip), REFERENCE_GAMMA, REFERENCE_P1_BAR)
    b = LowLevelOptimizer(reference_spec(), opts).solve(
        ref_models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert a.ok and b.ok and a.k1 == b.k1
    assert a.objective == pytest.approx(b.objective, rel=1e-7)
