"""The low level: the K1 search with one LP per candidate, any back end, every answer checked.

For a candidate filling duration K1 the LP of :mod:`ilc.lowlevel.lp` (eqs. 1a-1l and the
extensions of the :class:`~ilc.lowlevel.spec.LPSpec`) is built, solved by the configured back
end and its answer checked against the rows and bounds (:meth:`LPInstance.max_violation`): an
answer violating them by more than ``feas_tol`` is refused (status ``"inaccurate"``),
whichever solver gave it. K1* is the smallest feasible K1 in the bracket
(:mod:`ilc.lowlevel.search`); the optimal solution at K1* is returned. Keep one
:class:`LowLevelOptimizer` for a campaign: it caches the LP patterns, the compiled cvxpy
problems and the persistent HiGHS models with their bases.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ilc.lowlevel import search as k1_search
from ilc.lowlevel.backend_cvxpy import CvxpyBackend
from ilc.lowlevel.backend_highs import HighsBackend
from ilc.lowlevel.inputs import IOModel, LPData, Refused, make_lp_data
from ilc.lowlevel.lp import (
    INACCURATE,
    INFEASIBLE,
    OPTIMAL,
    SOLVER_ERROR,
    TIME_LIMIT,
    LPOutcome,
    LPStructure,
)
from ilc.lowlevel.spec import PATHS, SEARCHES, SOLVERS, LPSpec, SolverOptions

_log = logging.getLogger("ilc")

INFEASIBLE_BRACKET = "infeasible_bracket"
"""Result status: no feasible K1 in the bracket."""


class ModelSet(NamedTuple):
    """The three models of the low level."""

    filling_pressure: IOModel
    """Filling phase, command -> pressure (bar)."""
    slip_pressure: IOModel
    """Slip phase, command -> pressure (bar)."""
    slip: IOModel
    """Slip phase, command -> normalised slip."""


@dataclass(frozen=True)
class CandidateLog:
    """One LP of the search: candidate ``k1`` (samples), status, time (s), objective."""

    k1: int
    status: str
    time_s: float
    objective: float
    iterations: int = -1


@dataclass
class LowLevelResult:
    """What the low level returns for one engagement.

    Attributes
    ----------
    status : str
        ``"optimal"``; ``"infeasible_bracket"``; ``"time_limit"``, ``"solver_error"``,
        ``"inaccurate"`` (an answer refused); ``"model_invalid"``, ``"model_unstable"``,
        ``"invalid_input"`` (refused before solving). Only ``"optimal"`` carries a command.
    message : str
        Human-readable detail.
    solver, path : str
        Solver and path used.
    k1 : int or None
        K1*, samples.
    command : ndarray or None
        Command u(0..K-1), command units, inside [u_lb, u_ub].
    pressure_bar : ndarray or None
        Predicted pressure p(0..K-1), bar.
    slip : ndarray or None
        Predicted slip, NaN before K1.
    position : ndarray or None
        Predicted piston position (normalised travel), NaN after K1 - N.
    t_start_pred_s : float
        Predicted contact time (K1* - N) Ts, s.
    objective : float
        Optimal value of (1a) at K1*.
    solve_time_s : float
        Wall time of the whole search, s.
    n_lps : int
        Number of LPs solved.
    candidates : list of CandidateLog
        Every LP of the search, in order.
    sample_time_s : float
        Ts of the signals, s.
    """

    status: str
    message: str = ""
    solver: str = ""
    path: str = ""
    k1: int | None = None
    command: np.ndarray | None = None
    pressure_bar: np.ndarray | None = None
    slip: np.ndarray | None = None
    position: np.ndarray | None = None
    t_start_pred_s: float = math.nan
    objective: float = math.nan
    solve_time_s: float = 0.0
    n_lps: int = 0
    candidates: list[CandidateLog] = field(default_factory=list)
    sample_time_s: float = math.nan

    @property
    def ok(self) -> bool:
        """True when a command was found."""
        return self.status == OPTIMAL

    @property
    def horizon(self) -> int:
        """K = K1* + K2*, samples (0 without a command)."""
        return 0 if self.command is None else int(self.command.size)

    @property
    def time_s(self) -> np.ndarray:
        """Sample times of the signals, s."""
        return np.arange(self.horizon) * self.sample_time_s

    _ARRAYS = ("command", "pressure_bar", "slip", "position")

    def to_dict(self) -> dict:
        """JSON-safe dict (arrays as lists, NaN as None); :meth:`from_dict` inverts it."""
        def num(v):
            return None if isinstance(v, float) and math.isnan(v) else v
        out = {k: num(getattr(self, k)) for k in ("status", "message", "solver", "path", "k1",
                                                  "t_start_pred_s", "objective",
                                                  "solve_time_s", "n_lps", "sample_time_s")}
        for k in self._ARRAYS:
            a = getattr(self, k)
            out[k] = None if a is None else [num(float(x)) for x in a]
        out["candidates"] = [[c.k1, c.status, c.time_s, num(c.objective), c.iterations]
                             for c in self.candidates]
        return out

    @classmethod
    def from_dict(cls, d: dict) -> LowLevelResult:
        """A result from :meth:`to_dict`'s dict."""
        def num(v):
            return math.nan if v is None else float(v)
        kw = {k: d[k] for k in ("status", "message", "solver", "path", "k1", "n_lps")}
        kw.update({k: num(d[k]) for k in ("t_start_pred_s", "objective", "solve_time_s",
                                          "sample_time_s")})
        for k in cls._ARRAYS:
            v = d[k]
            kw[k] = None if v is None else np.array([num(x) for x in v], dtype=float)
        kw["candidates"] = [CandidateLog(int(c[0]), str(c[1]), float(c[2]), num(c[3]),
                                         int(c[4])) for c in d["candidates"]]
        return cls(**kw)


class LowLevelOptimizer:
    """K1 search with one LP per candidate; caches patterns and solver state per K1.

    Parameters
    ----------
    spec : LPSpec, optional
        The problem (default: the paper's LP, ``LPSpec()``).
    options : SolverOptions, optional
        How it is solved (default: ``SolverOptions()``, HiGHS warm-started).

    Attributes
    ----------
    last_feasible : LowLevelResult or None
        The last result with a command.
    """

    def __init__(self, spec: LPSpec | None = None, options: SolverOptions | None = None
                 ) -> None:
        self.spec = spec if spec is not None else LPSpec()
        self.options = options if options is not None else SolverOptions()
        if not isinstance(self.spec, LPSpec):
            raise ValueError(f"spec must be an LPSpec, got {type(self.spec).__name__}")
        if not isinstance(self.options, SolverOptions):
            raise ValueError(f"options must be SolverOptions, got {type(self.options).__name__}")
        self._structures: dict[tuple, LPStructure] = {}
        self._backends: dict[tuple[str, str], object] = {}
        self._k1_previous: int | None = None
        self.last_feasible: LowLevelResult | None = None

    # -- building blocks --------------------------------------------------------------------
    def structure(self, k1: int, orders: tuple) -> LPStructure:
        """The (cached) standard-form pattern for ``k1``, the model orders and the current
        ``spec`` (a controller that learns N or a bound sets ``spec`` between plans)."""
        key = (k1, orders, self.spec)
        st = self._structures.get(key)
        if st is None:
            st = self._structures[key] = LPStructure.build(k1, self.spec, orders)
        return st

    def problem_size(self, k1: int, orders: tuple = ((3, 3, 1),) * 3) -> dict[str, int]:
        """Columns, rows and non-zeros of the standard-form LP for ``k1``."""
        st = self.structure(k1, orders)
        return {"n_variables": st.n_col, "n_constraints": st.n_row, "nnz": st.nnz,
                "horizon": st.horizon}

    def clear_cache(self) -> None:
        """Forget patterns, compiled problems, persistent HiGHS models and bases."""
        self._structures.clear()
        self._backends.clear()

    def backend(self, solver: str, path: str):
        """The (cached) back end for a solver and path."""
        key = (solver, path)
        be = self._backends.get(key)
        if be is None:
            limit = self.options.time_limit_per_lp_s
            if path in ("warm", "direct"):
                be = HighsBackend(limit, warm=path == "warm")
            else:
                be = CvxpyBackend(solver, self.options.replace(solver=solver, path="auto"),
                                  rebuild=path == "cvxpy_rebuild")
            self._backends[key] = be
        return be

    def _resolve(self, solver: str | None, path: str | None) -> tuple[str, str]:
        name = (solver or self.options.solver).upper()
        if name not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if path is None:
            path = self.options.path if solver is None else "auto"
        if path == "auto":
            path = "warm" if name == "HIGHS" else "cvxpy"
        if path not in PATHS[1:]:
            raise ValueError(f"path must be one of {PATHS}, got {path!r}")
        if path in ("warm", "direct") and name != "HIGHS":
            raise ValueError(f"path={path!r} needs solver HIGHS, got {name}")
        return name, path

    def solve_lp(self, data: LPData, k1: int, solver: str | None = None,
                 path: str | None = None, *, fresh: bool = False) -> LPOutcome:
        """Solve the LP of one ``k1`` and check its answer (any failure becomes a status).
        ``fresh``: on a new model, from scratch (only asked of a back end whose answer was
        tainted: :meth:`~ilc.lowlevel.backend_highs.HighsBackend.solve_fresh`)."""
        name, path = self._resolve(solver, path)
        t0 = time.perf_counter()
        try:
            inst = self.structure(k1, data.orders).instance(data)
            be = self.backend(name, path)
            out = be.solve_fresh(inst) if fresh else be.solve(inst)
        except Exception as exc:  # noqa: BLE001 - any solver failure becomes a status
            return LPOutcome(SOLVER_ERROR, time_s=time.perf_counter() - t0,
                             message=f"{name} failed at K1={k1}: {type(exc).__name__}: {exc}")
        if out.status == OPTIMAL:
            viol = inst.max_violation(out.x)
            if not viol <= self.options.feas_tol and not fresh and hasattr(be, "solve_fresh"):
                # a warm start can end on a vertex a little outside the rows (seen once,
                # 2.6e-5, docs/design-notes.md): from scratch on a fresh model before refusing
                _log.info("%s: the answer at K1=%d violates the rows by %.3g; solved again "
                          "from scratch", name, k1, viol)
                try:
                    out = be.solve_fresh(inst)
                except Exception as exc:  # noqa: BLE001 - any solver failure becomes a status
                    return LPOutcome(SOLVER_ERROR, time_s=time.perf_counter() - t0, message=(
                        f"{name} failed at K1={k1}: {type(exc).__name__}: {exc}"))
                viol = inst.max_violation(out.x) if out.status == OPTIMAL else 0.0
            if out.status == OPTIMAL and not viol <= self.options.feas_tol:
                return LPOutcome(INACCURATE, time_s=out.time_s, message=(
                    f"{name} called K1={k1} optimal but its answer violates the LP's rows or "
                    f"bounds by {viol:.3g} > feas_tol={self.options.feas_tol:g}; refused"))
        elif out.status == TIME_LIMIT and not out.message:
            out.message = (f"{name} hit the time limit of "
                           f"{self.options.time_limit_per_lp_s:g} s per LP at K1={k1}")
        return out

    # -- public API -------------------------------------------------------------------------
    def solve(self, models: ModelSet | Sequence[IOModel], gamma: float, p1_bar: float, *,
              k1: int | None = None, search: str | None = None, k1_hint: int | None = None,
              solver: str | None = None, path: str | None = None,
              deadline_s: float | None = None, **lp_inputs) -> LowLevelResult:
        """Find K1* and the optimal command (or solve the one LP of a given ``k1``).

        Parameters
        ----------
        models : ModelSet or sequence of three IOModel
            Filling-phase pressure, slip-phase pressure and slip models.
        gamma : float
            Piston model gain.
        p1_bar : float
            Pressure at the phase switch (1f), bar.
        k1 : int, optional
            Solve only this K1 (status ``"infeasible"`` if it has no answer).
        search : {"from_previous", "bisection", "linear"}, optional
            Override ``options.search``.
        k1_hint : int, optional
            Start of the ``"from_previous"`` search; default: this optimizer's last K1*.
        solver, path : str, optional
            Override the configured solver and path for this call.
        deadline_s : float, optional
            A ``time.perf_counter()`` time past which no further LP is started: the search
            stops with status ``"time_limit"`` (a planning budget; one LP may still run to
            its own ``time_limit_per_lp_s``).
        **lp_inputs
            ``s_init``, ``u_past``, ``p_past``, ``p_contact_max_bar``:
            see :func:`ilc.lowlevel.inputs.make_lp_data`.

        Returns
        -------
        LowLevelResult
            Refused inputs and solver failures are a ``status``, not an exception.

        Raises
        ------
        ValueError
            For a call that cannot be meant: an unknown solver, path or search, or a
            ``k1`` at or below N.
        """
        t0 = time.perf_counter()
        name, use_path = self._resolve(solver, path)
        method = self.options.search if search is None else search
        if method not in SEARCHES:
            raise ValueError(f"search must be one of {SEARCHES}, got {search!r}")
        base = dict(solver=name, path=use_path, sample_time_s=self.spec.sample_time_s)
        try:
            data = make_lp_data(self.spec, models, gamma, p1_bar, **lp_inputs)
        except Refused as exc:
            return LowLevelResult(status=exc.status, message=str(exc),
                                  solve_time_s=time.perf_counter() - t0, **base)
        if k1 is not None and (isinstance(k1, bool) or not isinstance(k1, int | np.integer)
                               or not self.spec.n_contact < k1 <= self.spec.k1_max):
            raise ValueError(f"k1 must be an integer in ({self.spec.n_contact}, "
                             f"{self.spec.k1_max}] (n_contact, k1_max], got {k1!r}")
        log: list[CandidateLog] = []
        outcomes: dict[int, LPOutcome] = {}

        def feasible(k: int) -> bool | None:
            if deadline_s is not None and time.perf_counter() > deadline_s:
                out = LPOutcome(TIME_LIMIT, message=(
                    f"the planning budget was spent before the LP of K1={k} "
                    f"({len(log)} LPs solved)"))
            else:
                out = self.solve_lp(data, k, name, use_path)
            outcomes[k] = out
            log.append(CandidateLog(k, out.status, out.time_s, out.objective, out.iterations))
            return True if out.status == OPTIMAL else False if out.status == INFEASIBLE else None

        if k1 is not None:
            ok = feasible(k1)
            k1_star, failed = (k1, None) if ok else (None, None if ok is False else k1)
        else:
            hint = self._k1_previous if k1_hint is None else int(k1_hint)
            k1_star, failed = k1_search.find_k1(
                feasible, self.spec.k1_min, self.spec.k1_max, method=method, hint=hint,
                check_max_first=self.options.check_k1_max_first)
        base.update(solve_time_s=time.perf_counter() - t0, n_lps=len(log), candidates=log)
        if failed is not None:
            out = outcomes[failed]
            return LowLevelResult(status=out.status,
                                  message=out.message or f"{out.status} at K1={failed}", **base)
        if k1_star is None:
            if k1 is not None:
                return LowLevelResult(status=INFEASIBLE, message=f"K1={k1} is infeasible",
                                      **base)
            return LowLevelResult(status=INFEASIBLE_BRACKET, message=(
                f"no feasible K1 in [{self.spec.k1_min}, {self.spec.k1_max}]"), **base)
        # a back end needs only solve(); one whose answers can depend on what it solved
        # before says so by is_tainted (HiGHS's neighbour starts)
        tainted = getattr(self.backend(name, use_path), "is_tainted", None)
        if tainted is not None and tainted(self.structure(k1_star, data.orders)):
            # K1*'s answer from a model that started from a neighbour's basis: solved again
            # from scratch, so the command does not depend on the search's history
            out = self.solve_lp(data, k1_star, name, use_path, fresh=True)
            log.append(CandidateLog(k1_star, out.status, out.time_s, out.objective,
                                    out.iterations))
            base.update(solve_time_s=time.perf_counter() - t0, n_lps=len(log))
            if out.status != OPTIMAL:
                return LowLevelResult(status=out.status, message=out.message or (
                    f"{out.status} at K1*={k1_star} solved from scratch"), **base)
            outcomes[k1_star] = out
        result = self._result(k1_star, outcomes[k1_star], data, base)
        if k1 is None:
            self.last_feasible = result
            self._k1_previous = k1_star
        return result

    def _result(self, k1: int, out: LPOutcome, data: LPData, base: dict) -> LowLevelResult:
        spec = self.spec
        st = self.structure(k1, data.orders)
        x, off = out.x, st.offsets
        n_k, m_c = st.horizon, st.contact_index
        u = np.clip(x[off["u"]:off["u"] + n_k], spec.u_lb, spec.u_ub)
        p = x[off["p"]:off["p"] + n_k].copy()
        slip = np.full(n_k, np.nan)
        slip[k1:] = x[off["s"]:off["s"] + st.k2]
        pos = np.full(n_k, np.nan)
        pos[:m_c + 1] = x[off["z"]:off["z"] + m_c + 1]
        return LowLevelResult(status=OPTIMAL, message=f"K1*={k1} after {base['n_lps']} LPs",
                              k1=k1, command=u, pressure_bar=p, slip=slip, position=pos,
                              t_start_pred_s=m_c * spec.sample_time_s,
                              objective=out.objective, **base)


def solve_low_level(models: ModelSet | Sequence[IOModel], gamma: float, p1_bar: float,
                    spec: LPSpec | None = None, options: SolverOptions | None = None,
                    **kwargs) -> LowLevelResult:
    """One-shot convenience: ``LowLevelOptimizer(spec, options).solve(models, gamma, p1_bar)``."""
    return LowLevelOptimizer(spec, options).solve(models, gamma, p1_bar, **kwargs)
