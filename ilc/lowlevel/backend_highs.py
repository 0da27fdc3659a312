"""HiGHS back end: the standard-form LP passed to highspy, cold or warm-started.

:class:`HighsBackend` keeps one persistent HiGHS model per LP structure (one per K1) and
re-solves it from the basis it ended with last time (``warm=True``): between engagements the
models, p1 and gamma change a little, so the dual simplex restarts close to the answer and
HiGHS skips presolve. The first solve of a structure starts from the basis of the nearest K1
already solved, mapped sample by sample (an alien basis HiGHS completes: a few iterations
instead of ~600 from scratch). A structure that was infeasible last time (K1* - 1 of the
search, in every engagement once K1* has settled) is first tried against its last Farkas
certificate (one product with A), then re-proved by a presolve-free probe from its own
last basis (HiGHS keeps no basis after an infeasible solve with presolve on); feasible
answers always come from the structure's own model. ``warm=False`` solves every LP from
scratch (presolve on, dual simplex), the floor of the comparison. Both price with Devex
(:func:`_options`; docs/design-notes.md, "Devex pricing").
"""

from __future__ import annotations

import logging
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from ilc.lowlevel.lp import (
    INFEASIBLE,
    OPTIMAL,
    SOLVER_ERROR,
    TIME_LIMIT,
    LPInstance,
    LPOutcome,
    LPStructure,
)

_STATUS: dict[str, str] = {
    "kOptimal": OPTIMAL,
    "kInfeasible": INFEASIBLE,
    # the cost is bounded below by 0 (s >= 0, d >= 0), so this can only be infeasible
    "kUnboundedOrInfeasible": INFEASIBLE,
    "kTimeLimit": TIME_LIMIT,
}

_BANNER_SHOWN = False

log = logging.getLogger("ilc")


def new_highs():
    """A ``highspy.Highs`` instance, without the banner HiGHS prints on stdout.

    HiGHS writes its copyright line from C++ the first time an instance is created in a
    process, before any option can switch logging off; it would corrupt the CLI's output,
    so the first construction runs with stdout's file descriptor on ``/dev/null``.
    """
    import highspy

    global _BANNER_SHOWN
    if _BANNER_SHOWN:
        return highspy.Highs()
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            h = highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    _BANNER_SHOWN = True
    return h


def _options(h, presolve: bool) -> None:
    """The options of every instance; the time limit is set per run (:func:`_run`)."""
    h.setOptionValue("output_flag", False)
    h.setOptionValue("solver", "simplex")
    h.setOptionValue("simplex_strategy", 1)  # dual simplex
    # Devex pricing: HiGHS's default (steepest edge) computes the exact edge weights of a
    # basis that is set, one backward solve per row, ~2 ms of the ~4 ms a warm solve
    # took here; HiGHS has no unit-weight "quick start" (ERGO-Code/HiGHS discussion #1177)
    h.setOptionValue("simplex_dual_edge_weight_strategy", 1)
    h.setOptionValue("presolve", "on" if presolve else "off")


def _pass(inst: LPInstance, h) -> None:
    """Load ``inst`` into ``h`` (replaces its model and drops its basis).

    The array overload of ``passModel``: setting the fields of a ``HighsLp`` one by one
    converts element-wise and costs about 10x more at this size.
    """
    st = inst.structure
    status = h.passModel(st.n_col, st.n_row, st.nnz, 1, 1, 0.0,  # column-wise, minimise
                         st.cost, inst.col_lower, inst.col_upper, inst.row_lower,
                         inst.row_upper, st.indptr, st.indices, inst.values, st.integrality)
    if status.name == "kError":
        raise RuntimeError("HiGHS refused the LP (passModel returned kError)")


def _outcome(h, t0: float) -> LPOutcome:
    name = h.getModelStatus().name
    info = h.getInfo()
    status = _STATUS.get(name, SOLVER_ERROR)
    out = LPOutcome(status=status, iterations=int(info.simplex_iteration_count))
    if status == OPTIMAL:
        out.x = np.asarray(h.getSolution().col_value, dtype=float)
        out.objective = float(info.objective_function_value)
    elif status == SOLVER_ERROR:
        out.message = f"HiGHS model status {name}"
    out.time_s = time.perf_counter() - t0
    return out


def _dual_ray(h, n_row: int) -> np.ndarray | None:
    """The Farkas certificate HiGHS holds after an infeasible simplex solve (None: none)."""
    try:
        _, has_ray, ray = h.getDualRay()
    except Exception:  # noqa: BLE001 - an older highspy without the array return
        return None
    ray = np.asarray(ray, dtype=float) if has_ray else None
    return ray if ray is not None and ray.shape == (n_row,) else None


STALL_S = 1.0
"""Time limit of a first attempt with presolve, s: about seven times the slowest whole plan
(every LP of a bisection, cold) in the held-out sweep's campaigns (0.15 s). HiGHS can
stall on an infeasible LP of these with Devex pricing and presolve (5 s without an answer
on one LP at 70 C / 28.6 kg m2, campaign seed 7) where presolve off answers in 15 ms."""


def _run(inst: LPInstance, h, t0: float, limit_s: float) -> LPOutcome:
    """Run ``h`` on the loaded ``inst`` for at most ``limit_s`` seconds.

    HiGHS 1.x measures ``time_limit`` on a clock that accumulates over an instance's runs
    (ERGO-Code/HiGHS#1331, #1477): an instance that once ran long would answer every later
    LP with "time limit" at once. The limit is therefore set from the clock's reading
    before each run.
    """
    try:
        h.setOptionValue("time_limit", float(h.getRunTime()) + float(limit_s))
        h.run()
    except Exception as exc:  # noqa: BLE001 - any solver failure becomes a status
        return LPOutcome(SOLVER_ERROR, time_s=time.perf_counter() - t0, message=str(exc))
    return _outcome(h, t0)


@dataclass
class _Slot:
    """The persistent state of one LP structure: its model and basis, and the probe.

    ``infeasible``: the last answer for this structure was "infeasible". HiGHS keeps no
    valid basis after an infeasible solve with presolve on, so every later solve of the
    structure would start cold (~500 dual simplex iterations); the *probe* (a second model
    with presolve off, whose basis stays valid) re-proves infeasibility from its last basis
    in a few iterations instead. ``replay``: the last LP the probe answered for the model,
    run on it before it solves again (see :meth:`HighsBackend.solve`). ``ray``: the probe's
    last Farkas certificate (row multipliers), tried first on the next LP of the structure
    (:meth:`~ilc.lowlevel.lp.LPInstance.proves_infeasible`).
    ``solved``: the structure's model has run at least once (before that, its first solve
    starts from the basis of the nearest solved K1, mapped by
    :meth:`~ilc.lowlevel.lp.LPStructure.map_from`). ``tainted``: the model's basis
    descends from such a start; its feasibility answers are facts, but a degenerate LP may
    end on another optimal vertex than a cold start would, so the command of K1* is taken
    from an untainted model (:meth:`HighsBackend.is_tainted`, :meth:`HighsBackend.solve_fresh`).
    """

    highs: object
    structure: LPStructure | None = None
    basis: object | None = None
    infeasible: bool = False
    probe: object | None = None
    probe_basis: object | None = None
    replay: LPInstance | None = None
    ray: np.ndarray | None = None
    solved: bool = False
    tainted: bool = False


class HighsBackend:
    """Solve :class:`~ilc.lowlevel.lp.LPInstance` objects with HiGHS.

    Parameters
    ----------
    time_limit_s : float
        HiGHS time limit per LP, s.
    warm : bool
        Keep one model per structure and restart from its last basis (True), or solve
        every LP cold on one reused instance (False).
    """

    name = "HIGHS"

    def __init__(self, time_limit_s: float = 5.0, warm: bool = True) -> None:
        self.time_limit_s = float(time_limit_s)
        self.warm = bool(warm)
        self._slots: dict[int, _Slot] = {}
        self._cold = None

    def _first_limit(self) -> float:
        """Time limit of a run with presolve, after which it is retried without, s."""
        return min(self.time_limit_s, STALL_S)

    def clear(self) -> None:
        """Forget every model and basis."""
        self._slots.clear()
        self._cold = None

    def solve(self, inst: LPInstance) -> LPOutcome:
        """Solve one LP; the answer is checked by the caller."""
        t0 = time.perf_counter()
        if not self.warm:
            if self._cold is None:
                self._cold = new_highs()
            out = LPOutcome(SOLVER_ERROR)
            for presolve in (True, False):  # presolve off if it fails or stalls (below)
                _options(self._cold, presolve=presolve)
                _pass(inst, self._cold)
                out = _run(inst, self._cold, t0, self._first_limit() if presolve
                           else self.time_limit_s)
                if out.status not in (SOLVER_ERROR, TIME_LIMIT) or not presolve:
                    break
                log.info("HiGHS: %s with presolve at K1=%d; solving with presolve off",
                         out.status, inst.structure.k1)
            return out
        key = id(inst.structure)
        slot = self._slots.get(key)
        if slot is None:
            slot = _Slot(new_highs(), structure=inst.structure)
            _options(slot.highs, presolve=True)
            self._slots[key] = slot
        if slot.infeasible and slot.ray is not None and inst.proves_infeasible(slot.ray):
            if slot.basis is None:
                slot.replay = inst  # as after the probe: the structure's model replays it
            return LPOutcome(INFEASIBLE, time_s=time.perf_counter() - t0, iterations=0,
                             message="infeasible: the last Farkas certificate holds")
        if slot.infeasible and slot.basis is None:
            out = self._probe(slot, inst, t0)
            if out is not None:
                return out
        h = slot.highs
        if slot.replay is not None:
            # bring the structure's model where solving the probed LPs would have left it:
            # its next solve depends on its previous run (cold solves, which these were, on
            # the last one only), and the answer must be the one without the probe, bit for
            # bit
            _pass(slot.replay, h)
            _run(slot.replay, h, t0, self.time_limit_s)
            slot.replay = None
        _pass(inst, h)
        warm = slot.basis is not None
        if warm:
            h.setBasis(slot.basis)
        elif not slot.solved:
            warm = slot.tainted = self._start_from_neighbour(slot, inst, h)
        slot.solved = True
        out = _run(inst, h, t0, self._first_limit())
        if out.status in (SOLVER_ERROR, TIME_LIMIT):
            # HiGHS can fail on these ill-conditioned LPs (near-integrating slip models): a
            # restart from an old basis, or presolve followed by a postsolve that leaves the
            # original LP infeasible, ends with the model status kNotset; with Devex pricing
            # and presolve it can also stall (STALL_S). Solve again from scratch on a fresh
            # instance with presolve off.
            log.info("HiGHS: %s at K1=%d; solving again from scratch with presolve off",
                     out.status, inst.structure.k1)
            slot.highs = h = new_highs()
            _options(h, presolve=False)
            _pass(inst, h)
            out = _run(inst, h, t0, self.time_limit_s)
        basis = h.getBasis()
        slot.basis = basis if (basis.valid and out.status in (OPTIMAL, INFEASIBLE)) else None
        slot.infeasible = out.status == INFEASIBLE
        if slot.infeasible and warm:  # a warm simplex run holds its certificate
            slot.ray = _dual_ray(h, inst.structure.n_row)
        out.time_s = time.perf_counter() - t0
        return out

    def is_tainted(self, structure: LPStructure) -> bool:
        """Whether the model of ``structure`` descends from a neighbour's basis."""
        slot = self._slots.get(id(structure))
        return bool(slot is not None and slot.tainted)

    def solve_fresh(self, inst: LPInstance) -> LPOutcome:
        """Solve ``inst`` on a new model of its structure, from scratch (presolve, dual
        simplex), as the structure's first solve did before neighbour starts existed; the
        structure keeps this model. The answer a campaign applies comes from here or from
        a model that did, so it does not depend on which neighbours were solved before (a
        resumed campaign, whose caches start empty, gives the same numbers)."""
        self._slots.pop(id(inst.structure), None)
        slot = _Slot(new_highs(), structure=inst.structure, solved=True)
        _options(slot.highs, presolve=True)
        self._slots[id(inst.structure)] = slot
        return self.solve(inst)

    def _start_from_neighbour(self, slot: _Slot, inst: LPInstance, h) -> bool:
        """A structure's first solve, warm: the basis of the nearest K1 that has one, mapped
        column by column and row by row (an "alien" basis, which HiGHS completes and
        repairs). A few simplex iterations instead of ~600 from scratch; the answer is
        checked like any other. Nothing is set where no neighbour has a basis (False)."""
        import highspy

        st = inst.structure
        donors = [o for o in self._slots.values() if o is not slot and o.basis is not None
                  and o.structure is not None and o.structure.spec == st.spec
                  and o.structure.orders == st.orders]
        if not donors:
            return False
        donor = min(donors, key=lambda o: (abs(o.structure.k1 - st.k1), o.structure.k1))
        col, row = st.map_from(donor.structure)
        status = highspy.HighsBasisStatus
        old_col, old_row = donor.basis.col_status, donor.basis.row_status
        lower, upper = np.isfinite(inst.col_lower), np.isfinite(inst.col_upper)
        cols = [old_col[c] if c >= 0 else status.kLower if lower[j] else
                status.kUpper if upper[j] else status.kZero for j, c in enumerate(col)]
        rows = [old_row[r] if r >= 0 else status.kBasic for r in row]
        basis = highspy.HighsBasis()
        basis.col_status, basis.row_status = cols, rows
        basis.alien, basis.valid = True, True
        if h.setBasis(basis).name == "kError":  # pragma: no cover - HiGHS refused it
            _pass(inst, h)  # drops whatever was set: a cold solve as before
            return False
        return True

    def _probe(self, slot: _Slot, inst: LPInstance, t0: float) -> LPOutcome | None:
        """Infeasibility of a structure that was infeasible last time, re-proved warm.

        Only where the structure's own model has no basis left (its last, infeasible solve
        ran cold with presolve). The probe model (presolve off) restarts from its own last
        basis; where it finds the LP infeasible that is the answer (what the structure's
        own model, starting cold, finds too, in ~500 dual simplex iterations instead of a
        few). Any other outcome returns None and the caller solves as before, after
        replaying the last probed LP on the structure's model (a cold solve depends on the
        model's previous run only), so every answer is bit for bit the one without the
        probe, and a feasible one never comes from it.
        """
        if slot.probe is None:
            slot.probe = new_highs()
            _options(slot.probe, presolve=False)
        h = slot.probe
        _pass(inst, h)
        if slot.probe_basis is not None:
            h.setBasis(slot.probe_basis)
        out = _run(inst, h, t0, self.time_limit_s)
        basis = h.getBasis()
        slot.probe_basis = basis if basis.valid and out.status == INFEASIBLE else None
        if out.status != INFEASIBLE:
            slot.ray = None
            return None
        slot.ray = _dual_ray(h, inst.structure.n_row)
        slot.basis = None  # as the structure's own model leaves it after an infeasible LP
        slot.replay = inst
        out.time_s = time.perf_counter() - t0
        return out
