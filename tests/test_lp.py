"""The LP's standard form (ilc.lowlevel.lp): named row blocks, and the check of every answer."""

from __future__ import annotations

import itertools
import logging
import time

import numpy as np
import pytest

from ilc.lowlevel import (
    OPTIMAL,
    Landing,
    LowLevelOptimizer,
    LPOutcome,
    LPSpec,
    LPStructure,
    PressureDrivenPiston,
    PressureRamp,
    SolverOptions,
    SwitchJerk,
    make_lp_data,
)
from ilc.lowlevel.backend_highs import HighsBackend
from ilc.lowlevel.reference import (
    REFERENCE_GAMMA,
    REFERENCE_P1_BAR,
    reference_models,
    reference_spec,
)

# -------------------------------------------------------------------------------------------
# named row blocks
# -------------------------------------------------------------------------------------------

ORDERS = [((3, 3, 1),) * 3, ((4, 3, 0), (2, 2, 1), (2, 3, 1))]


def expected_sizes(spec: LPSpec, k1: int) -> dict[str, int]:
    """Row counts of the blocks from the LP's definition (module docstring of ilc.lowlevel.lp)."""
    k2, n = spec.k2_star, spec.n_contact
    sizes = {"P1": k1, "P2": k2, "S": k2, "Z": k1 - n, "ZD": 1, "DU": k1 + k2 - 1,
             "SD": k2 - 1, "SDD": k2 - 1 if spec.switch_jerk is not None else k2 - 2}
    if spec.pressure_ramp is not None:
        sizes["PB"] = n - 1
    if spec.switch_jerk is not None:
        sizes["SW"] = 1
    if spec.landing is not None:
        sizes["LAND"] = k2 - 1
    return sizes


@pytest.mark.parametrize("orders", ORDERS)
@pytest.mark.parametrize("ramp,jerk,landing", list(itertools.product([False, True], repeat=3)))
def test_row_blocks_are_contiguous_cover_every_row_once_and_follow_the_extensions(
        orders, ramp, jerk, landing):
    for piston in (None, PressureDrivenPiston()):
        spec = LPSpec(k2_star=40, pressure_piston=piston,
                      pressure_ramp=PressureRamp() if ramp else None,
                      switch_jerk=SwitchJerk() if jerk else None,
                      landing=Landing() if landing else None)
        for k1 in (spec.k1_min, 35, spec.k1_max):
            st = LPStructure.build(k1, spec, orders)
            blocks = st.blocks
            # present exactly when their extension is on
            assert ("PB" in blocks) == ramp
            assert ("SW" in blocks) == jerk
            assert ("LAND" in blocks) == landing
            assert {n: hi - lo for n, (lo, hi) in blocks.items()} == expected_sizes(spec, k1)
            # contiguous, in order, from row 0 to the last row: every row in exactly one block
            spans = sorted(blocks.values())
            assert spans[0][0] == 0 and spans[-1][1] == st.n_row
            assert all(a[1] == b[0] for a, b in zip(spans, spans[1:], strict=False))
            owner = np.zeros(st.n_row, dtype=int)
            for lo, hi in blocks.values():
                owner[lo:hi] += 1
            assert np.all(owner == 1)
            # no empty row: every row has an entry in A
            assert np.all(np.bincount(st.indices, minlength=st.n_row) > 0)
            assert st.indices.max() < st.n_row and st.indptr[-1] == st.nnz
            # the slack of the elastic switch row is a column of its own
            assert st.n_col == 2 * (k1 + 40) + 40 + (k1 - spec.n_contact + 1) \
                + 2 * (k1 + 40 - 1) + (1 if jerk else 0)


def test_pressure_ramp_block_needs_at_least_two_contact_samples():
    """With N = 1 the ramp from contact to the switch has no intermediate sample: PB empty."""
    spec = LPSpec(n_contact=1, k1_min=5, pressure_ramp=PressureRamp())
    st = LPStructure.build(10, spec, ORDERS[0])
    lo, hi = st.blocks["PB"]
    assert lo == hi


# -------------------------------------------------------------------------------------------
# every answer is checked, whichever back end gave it
# -------------------------------------------------------------------------------------------


class FakeBackend:
    """Returns the exact optimum (from HiGHS) with one pressure moved by ``delta`` bar, and
    calls it optimal."""

    def __init__(self, delta: float, sample: int = 10) -> None:
        self.delta = delta
        self.sample = sample
        self.exact = HighsBackend(warm=False)
        self.calls: list[int] = []

    def solve(self, inst) -> LPOutcome:
        st = inst.structure
        self.calls.append(st.k1)
        out = self.exact.solve(inst)
        if out.status != OPTIMAL:
            return out
        x = out.x.copy()
        col = st.offsets["p"] + self.sample
        # towards the middle of its bounds, so the column bounds stay satisfied
        mid = 0.5 * (st.spec.p_lb_bar + st.spec.p_ub_bar)
        x[col] += self.delta if x[col] < mid else -self.delta
        assert inst.col_lower[col] <= x[col] <= inst.col_upper[col]
        return LPOutcome(OPTIMAL, x=x, objective=inst.objective(x), time_s=out.time_s)


PATHS = [(None, None), ("HIGHS", "warm"), ("HIGHS", "direct"), ("CLARABEL", "cvxpy"),
         ("HIGHS", "cvxpy"), ("OSQP", "cvxpy"), ("CLARABEL", "cvxpy_rebuild")]


def optimizer_with_fake(solver, path, delta, **options):
    """An optimizer whose back end for (solver, path) is a :class:`FakeBackend`."""
    if solver is None:  # the defaults: HiGHS, path auto -> warm
        opt = LowLevelOptimizer(reference_spec(), SolverOptions(**options))
        key = ("HIGHS", "warm")
    else:
        opt = LowLevelOptimizer(reference_spec(),
                                SolverOptions(solver=solver, path=path, **options))
        key = (solver, path)
    fake = FakeBackend(delta)
    opt._backends[key] = fake
    assert opt.backend(*key) is fake
    return opt, fake


@pytest.fixture(scope="module")
def exact():
    res = LowLevelOptimizer(reference_spec(), SolverOptions(path="direct")).solve(
        reference_models(), REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.ok, res.message
    return res


@pytest.mark.parametrize("solver,path", PATHS)
def test_an_optimal_answer_violating_a_row_is_refused(exact, solver, path):
    models = reference_models()
    # a pressure 1 mbar off its model row (1b), within its bounds: refused
    opt, fake = optimizer_with_fake(solver, path, 1e-3)
    res = opt.solve(models, REFERENCE_GAMMA, REFERENCE_P1_BAR, k1=exact.k1)
    assert fake.calls == [exact.k1]
    assert res.status == "inaccurate" and not res.ok and res.command is None
    assert "refused" in res.message and "violates" in res.message
    assert opt.last_feasible is None
    # in a search the first refused answer ends it
    opt, fake = optimizer_with_fake(solver, path, 1e-3)
    res = opt.solve(models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.status == "inaccurate" and res.n_lps == 1 and len(fake.calls) == 1
    assert res.k1 is None and res.command is None


class FreshAgainBackend(FakeBackend):
    """A warm back end whose answers violate a row, and whose from-scratch solve (the
    HiGHS back end's ``solve_fresh``) is exact, or as wrong (``fresh_delta``)."""

    def __init__(self, delta: float, fresh_delta: float = 0.0) -> None:
        super().__init__(delta)
        self.fresh_delta = fresh_delta
        self.fresh_calls: list[int] = []

    def solve_fresh(self, inst) -> LPOutcome:
        self.fresh_calls.append(inst.structure.k1)
        delta, self.delta = self.delta, self.fresh_delta
        try:
            return self.solve(inst)
        finally:
            self.delta = delta


def test_a_violating_warm_answer_is_solved_again_from_scratch(exact, caplog):
    """A back end that can solve from scratch gets a second chance before the answer is
    refused: the search then goes on and ends at the exact K1* with the exact answer; where
    the second answer violates the rows too, it is refused as before."""
    models = reference_models()
    opt = LowLevelOptimizer(reference_spec())
    fake = FreshAgainBackend(1e-3)
    opt._backends[("HIGHS", "warm")] = fake
    with caplog.at_level(logging.INFO, logger="ilc"):
        res = opt.solve(models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
    assert res.ok and res.k1 == exact.k1
    assert fake.fresh_calls and set(fake.fresh_calls) <= set(fake.calls)
    np.testing.assert_allclose(res.pressure_bar, exact.pressure_bar, atol=1e-9)
    assert any("solved again from scratch" in r.getMessage() for r in caplog.records)
    opt = LowLevelOptimizer(reference_spec())
    fake = FreshAgainBackend(1e-3, fresh_delta=1e-3)
    opt._backends[("HIGHS", "warm")] = fake
    res = opt.solve(models, REFERENCE_GAMMA, REFERENCE_P1_BAR, k1=exact.k1)
    assert res.status == "inaccurate" and res.command is None and fake.fresh_calls == [exact.k1]


@pytest.mark.parametrize("solver,path", PATHS)
def test_answers_within_feas_tol_are_accepted(exact, solver, path):
    """The same fake, exact or off by less than feas_tol: accepted, and the result is its
    answer; feas_tol = inf switches the check off."""
    models = reference_models()
    for delta, options in [(0.0, {}), (1e-8, {}), (1e-3, {"feas_tol": 1e-2}),
                           (1e-3, {"feas_tol": float("inf")})]:
        opt, fake = optimizer_with_fake(solver, path, delta, **options)
        res = opt.solve(models, REFERENCE_GAMMA, REFERENCE_P1_BAR)
        assert res.ok, (delta, options, res.message)
        assert res.k1 == exact.k1 and len(fake.calls) == res.n_lps
        # the result is the fake's point: one pressure off by delta, the rest exact
        assert abs(res.pressure_bar[10] - exact.pressure_bar[10]) == pytest.approx(delta,
                                                                                   abs=1e-9)
        np.testing.assert_allclose(np.delete(res.pressure_bar, 10),
                                   np.delete(exact.pressure_bar, 10), atol=1e-9)


def test_the_check_uses_the_instance_rows_not_the_solver(exact):
    """LPInstance.max_violation on the exact answer and on the fake's: row units (bar)."""
    spec = reference_spec()
    data = make_lp_data(spec, reference_models(), REFERENCE_GAMMA, REFERENCE_P1_BAR)
    st = LPStructure.build(exact.k1, spec, data.orders)
    inst = st.instance(data)
    out = HighsBackend(warm=False).solve(inst)
    assert out.status == OPTIMAL
    assert inst.max_violation(out.x) <= 1e-7
    delta = 1e-3
    bad = FakeBackend(delta).solve(inst)
    # one pressure p(10) off by 1 mbar violates exactly the rows it appears in: its own row
    # of (1b) (coefficient 1), the next nf rows of (1b) (coefficients f) and the piston row
    # z(11) = a z(10) + (1 - a) gamma p(10), by its coefficient times 1 mbar
    f = np.asarray(data.filling.f)
    a = spec.piston_a
    lo, _ = st.blocks["P1"]
    z_lo, _ = st.blocks["Z"]
    want = np.zeros(st.n_row)
    want[lo + 10] = delta
    want[lo + 11:lo + 11 + f.size] = np.abs(f) * delta
    want[z_lo + 10] = (1 - a) * REFERENCE_GAMMA * delta
    ax = inst.matrix() @ bad.x
    viol = np.maximum(np.maximum(inst.row_lower - ax, ax - inst.row_upper), 0.0)
    np.testing.assert_allclose(viol, want, atol=1e-7)
    assert inst.max_violation(bad.x) == pytest.approx(np.max(want), rel=1e-4)


# -------------------------------------------------------------------------------------------
# Farkas certificates: a ray that proves infeasibility, reused on the next engagement
# -------------------------------------------------------------------------------------------
def _instance(k1: int, p1_bar: float = REFERENCE_P1_BAR):
    spec = reference_spec()
    data = make_lp_data(spec, reference_models(), REFERENCE_GAMMA, p1_bar)
    return LPStructure.build(k1, spec, data.orders).instance(data)


def _ray(inst) -> np.ndarray:
    import highspy

    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("presolve", "off")
    from ilc.lowlevel.backend_highs import _pass

    _pass(inst, h)
    h.run()
    assert h.getModelStatus().name == "kInfeasible"
    _, has, ray = h.getDualRay()
    assert has
    return np.asarray(ray)


def test_a_farkas_ray_proves_its_lp_and_a_nearby_one_infeasible():
    opt = LowLevelOptimizer(reference_spec())
    res = opt.solve(reference_models(), REFERENCE_GAMMA, REFERENCE_P1_BAR)
    k_bad = res.k1 - 1  # K1* - 1 is infeasible by the definition of K1*
    inst = _instance(k_bad)
    ray = _ray(inst)
    assert inst.proves_infeasible(ray)
    # the next engagement's LP: p1 moved by 0.05 bar, the same ray still proves it
    assert _instance(k_bad, REFERENCE_P1_BAR + 0.05).proves_infeasible(ray)
    # it proves nothing about a feasible LP (here: the ray resized to K1*'s rows), nor does
    # a wrong-sized or non-finite ray
    feasible = _instance(res.k1)
    assert not feasible.proves_infeasible(np.resize(ray, feasible.structure.n_row))
    assert not inst.proves_infeasible(ray[:-1])
    bad = ray.copy()
    bad[0] = np.nan
    assert not inst.proves_infeasible(bad)
    assert not inst.proves_infeasible(np.zeros_like(ray))


def test_the_warm_backend_answers_from_the_certificate_as_the_solver_would(monkeypatch):
    """Infeasible K1* - 1 re-proved by the certificate: the same K1* and optimum as a cold
    HiGHS search, engagement after engagement (the answers never come from the ray)."""
    from ilc.lowlevel.lp import LPInstance

    proved = []
    original = LPInstance.proves_infeasible

    def counting(self, ray, rel_tol=1e-6):
        ok = original(self, ray, rel_tol)
        proved.append(ok)
        return ok

    monkeypatch.setattr(LPInstance, "proves_infeasible", counting)
    warm = LowLevelOptimizer(reference_spec())
    cold = LowLevelOptimizer(reference_spec(), SolverOptions(path="direct"))
    # a settled campaign: models kept, p1 and gamma moving by a little (the certificate is
    # for these; after a model update it often fails and the probe answers, as before)
    rng = np.random.default_rng(3)
    for _ in range(10):
        models = reference_models()
        gamma = REFERENCE_GAMMA * (1 + 0.002 * rng.standard_normal())
        p1 = REFERENCE_P1_BAR + 0.02 * rng.standard_normal()
        a = warm.solve(models, gamma, p1)
        b = cold.solve(models, gamma, p1)
        assert a.k1 == b.k1 and a.status == b.status
        if a.status == OPTIMAL:
            assert a.objective == pytest.approx(b.objective, rel=1e-7, abs=1e-9)
    assert sum(proved) >= 3  # settled engagements re-prove K1* - 1 by the certificate


def test_map_from_aligns_the_fill_at_zero_and_the_rest_at_the_switch():
    spec = reference_spec()
    orders = ((3, 3, 1),) * 3
    old, new = LPStructure.build(40, spec, orders), LPStructure.build(41, spec, orders)
    col, row = new.map_from(old)
    on, oo, n = new.offsets, old.offsets, spec.n_contact
    assert col[on["u"] + 0] == oo["u"] + 0  # the fill starts together
    assert col[on["u"] + 41 - n] == oo["u"] + 40 - n  # the contact sample
    assert col[on["p"] + 41] == oo["p"] + 40  # p1 at the switch
    assert list(col[on["s"]:on["s"] + spec.k2_star]) == list(oo["s"] + np.arange(spec.k2_star))
    assert col[on["z"] + 41 - n] == oo["z"] + 40 - n  # the arrival z_final
    lo, hi = new.blocks["SDD"]
    olo, _ = old.blocks["SDD"]
    assert list(row[lo:hi]) == list(olo + np.arange(hi - lo))
    # every column and row has a counterpart (the extra fill sample repeats the last one)
    assert (col >= 0).all() and (row >= 0).all()
    with pytest.raises(ValueError, match="same LP"):
        new.map_from(LPStructure.build(40, spec.replace(n_contact=15), orders))


def test_a_new_k1_starts_from_its_neighbours_basis():
    """The first LP of a structure, warm from the nearest solved K1: the optimum of a cold
    solve in a small fraction of its simplex iterations."""
    spec = reference_spec()
    data = make_lp_data(spec, reference_models(), REFERENCE_GAMMA, REFERENCE_P1_BAR)
    backend = HighsBackend(warm=True)
    first = backend.solve(LPStructure.build(40, spec, data.orders).instance(data))
    assert first.status == OPTIMAL and first.iterations > 200  # nothing to start from
    inst = LPStructure.build(38, spec, data.orders).instance(data)
    warm = backend.solve(inst)
    cold = HighsBackend(warm=False).solve(inst)
    assert warm.status == cold.status == OPTIMAL
    assert warm.objective == pytest.approx(cold.objective, rel=1e-8)
    assert inst.max_violation(warm.x) <= 1e-6
    assert warm.iterations < cold.iterations / 5


# -------------------------------------------------------------------------------------------
# HiGHS's time limit: per LP, and a stalled run retried without presolve
# -------------------------------------------------------------------------------------------
def test_the_time_limit_is_per_lp_not_per_instance():
    """HiGHS 1.x measures ``time_limit`` on a clock that accumulates over an instance's
    runs; the backend limits each LP, so a limit far below the sum of many solves on one
    instance (0.6 s of cold solves on the reused instance against a 0.2 s limit) never
    trips."""
    inst = _instance(40)
    backend = HighsBackend(time_limit_s=0.2, warm=False)
    t0 = time.perf_counter()
    outs = []
    while time.perf_counter() - t0 < 0.6:  # three times the limit in total, one instance
        outs.append(backend.solve(inst))
    assert {o.status for o in outs} == {OPTIMAL}


def test_a_stalled_presolved_lp_is_solved_again_without_presolve(monkeypatch):
    """Where the run with presolve ends without an answer (here it is made to hit the time
    limit), the LP is solved again from scratch with presolve off: the cold optimum."""
    import ilc.lowlevel.backend_highs as bh

    inst = _instance(40)
    want = HighsBackend(warm=False).solve(inst)
    original = bh._run
    calls = []

    def run(inst_, h, t0, limit_s):
        presolve = h.getOptionValue("presolve")[1]  # (status, value)
        calls.append(presolve)
        if presolve == "on":
            return bh.LPOutcome(bh.TIME_LIMIT, message="stalled (made to)")
        return original(inst_, h, t0, limit_s)

    monkeypatch.setattr(bh, "_run", run)
    for warm in (True, False):
        calls.clear()
        out = HighsBackend(warm=warm).solve(inst)
        assert out.status == OPTIMAL and calls == ["on", "off"]
        assert out.objective == pytest.approx(want.objective, rel=1e-8)
