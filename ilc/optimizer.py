"""The low level of the controller: bisection over K1 with one LP per candidate (eqs. 1a-1l).

For a candidate filling duration ``K1`` (samples) the horizon is ``K = K1 + K2*`` and the LP

    minimise   sum_{k=K1}^{K-1} s(k) + beta sum_{k=1}^{K-1} |u(k) - u(k-1)|             (1a)

subject to the filling-phase pressure model for k < K1 (1b, 1c), the slip-phase pressure and
slip models for k >= K1 whose past values are the same LP variables (the state carried across
the switch; 1g, 1h), the piston model z(k+1) = a z(k) + (1 - a) gamma u(k) with a slow
arrival zdot(K1-N) <= epsilon (1d) at z(K1-N) = z_final (1e), p(K1) = p1 (1f), slip-rate and
slip-acceleration limits (1i), 0 <= s <= 1 (1j), command bounds (1k) and pressure and position
bounds (1l). :mod:`ilc.lp_direct` documents the rows exactly. ``K1*`` is the smallest
feasible ``K1`` in the configured bracket (feasibility is assumed monotone in ``K1``): the
first call bisects the bracket; later calls of the same optimizer start from the previous
``K1*`` and gallop outward before bisecting (``LowLevelConfig.search``), 2 LPs when ``K1*``
has not moved. The optimal solution at ``K1*`` is returned. Keep one
:class:`LowLevelOptimizer` for a whole campaign: it caches the LP patterns, the compiled
cvxpy problems and the persistent HiGHS models with their bases.

Paths (``LowLevelConfig.path``):

``"warm"``
    HiGHS (highspy) on the sparse standard form, one persistent model per ``K1`` restarted
    from its previous basis across engagements (the default for HIGHS, see ``path="auto"``).
``"direct"``
    HiGHS on the same standard form, cold: presolve on, dual simplex, no basis.
``"cvxpy"``
    cvxpy with parameters (DPP), one compiled problem per ``K1`` kept in a cache and
    re-solved by changing parameter values; CLARABEL, HIGHS or OSQP.
``"cvxpy_rebuild"``
    A new cvxpy problem for every LP (the benchmark's reference).

Every solution a solver calls optimal is checked against the LP's rows and bounds
(:meth:`ilc.lp_direct.LPInstance.max_violation`); an answer violating them by more than
``feas_tol`` is refused (status ``"inaccurate"``). This is what stops OSQP's
first-order answers, which can call an infeasible LP optimal, from being used.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp

from ilc.lp_direct import (
    INACCURATE,
    INFEASIBLE,
    OPTIMAL,
    SOLVER_ERROR,
    TIME_LIMIT,
    LPData,
    LPInstance,
    LPOutcome,
    LPStructure,
    PhaseModel,
    WarmHighsPool,
    new_highs,
    solve_highs_cold,
)

SOLVERS = ("CLARABEL", "HIGHS", "OSQP")
PATHS = ("auto", "warm", "direct", "cvxpy", "cvxpy_rebuild")
SEARCHES = ("from_previous", "bisection", "linear")

#: Result statuses besides the candidate statuses of :mod:`ilc.lp_direct`.
INFEASIBLE_BRACKET = "infeasible_bracket"
MODEL_INVALID = "model_invalid"
MODEL_UNSTABLE = "model_unstable"
INVALID_INPUT = "invalid_input"


@runtime_checkable
class IOModel(Protocol):
    """What the optimizer needs of a model (``identification.OutputErrorModel`` has it).

    ``F(q) (y(k) - y_offset) = B(q) (u(k - nk) - u_offset)`` with
    ``B = b[0] + b[1] q^-1 + ...`` and ``F = 1 + f[0] q^-1 + ... + f[nf-1] q^-nf``.
    """

    b: np.ndarray
    f: np.ndarray
    nk: int
    u_offset: float
    y_offset: float


class ModelSet(NamedTuple):
    """The three models of the low level."""

    filling_pressure: IOModel
    """Filling phase, command -> pressure (bar)."""
    slip_pressure: IOModel
    """Slip phase, command -> pressure (bar)."""
    slip: IOModel
    """Slip phase, command -> normalised slip."""


@dataclass(frozen=True)
class LowLevelConfig:
    """Configuration of the low-level optimizer (what does not change between engagements).

    Attributes
    ----------
    sample_time_s : float
        Sample time Ts of the command and the models, s.
    k2_star : int
        Slip-phase horizon K2*, samples.
    k1_min, k1_max : int
        Bisection bracket of the filling duration K1, samples.
    n_contact : int
        N: the piston must arrive (1d, 1e) N samples before the phase switch.
    epsilon_per_s : float
        Largest piston speed at arrival (1d), normalised travel per s.
    z_final : float
        Piston position at arrival (1e), normalised travel.
    piston_pole_hz : float
        Pole of the first-order piston model, Hz.
    piston_input : {"pressure", "command"}
        What drives the piston model ``z = gamma LP(.)``: the predicted clutch pressure
        (default) or the command itself. The pressure is what moves the piston, so with
        ``"pressure"`` 1/gamma is a holding pressure in bar near the kiss point, the same
        whether the command is a current or a pressure target; with ``"command"`` it is in
        command units, as a literal reading of the paper.
    slip_limits_from_switch : bool
        Limit the slip acceleration (the output jerk) across the switch: the row of (1i)
        at K1+1 takes the slip at K1-1 on the straight line from 1 at contact (K1-N) to
        s_init at K1. The model's slip at K1 is set by the past alone, so this row is
        elastic: its violation costs ``switch_jerk_weight`` per unit in (1a) and the LP stays
        feasible. With False, the acceleration rows start at K1+2, where only LP slips
        appear.
    landing_rate_per_s : float
        With c > 0 the slip may fall at most c s per second (rows ``LAND``): near zero it
        lands exponentially instead of at the slip-acceleration bound, so a prediction
        error of the slip, ds, leaves a slip rate of about c ds at lock-up instead of
        sqrt(2 sddot_max ds) (and the lock-up jerk is bounded accordingly). The predicted
        slip then never reaches zero: the controller ends the plan at a small slip and
        clamps the clutch with a rate-limited ramp. 0 turns it off (the paper's LP).
    landing_min_rate_per_s : float
        With the landing rows, the slip may always fall at r per second more: the rows
        read ``s(k) - (1 - c Ts) s(k-1) >= -r Ts``. The landing is then exponential far from
        zero and linear near it, and the predicted slip reaches zero in finite time at the
        slip rate r: the clutch locks up with a defined torque surplus (``J w_in r``)
        instead of creeping in at the kiss point, where the last percent of slip would take
        a time that hangs on a few mbar. The lock-up jerk grows with r (about
        ``w_in r`` of output acceleration lost at once). 0: the exponential landing alone.
    switch_jerk_weight : float
        Price of a violation of the slip-acceleration limit across the switch, per unit of
        slip per sample^2 (1e4: violating by the whole limit 0.0012 costs as much as 12
        samples of unit slip).
    approach_samples : int
        The piston is slowed before contact (1d) over this many samples before K1-N, not
        only at K1-N: the model's piston speed stays below epsilon there, so the fill
        pulse ends before the predicted contact and the piston creeps into the plates at
        the holding pressure (pressure-driven piston model only; 0: the paper's single
        sample).
    piston_offset_allowed : bool
        The piston model may take an input offset v0 (``solve(..., piston_offset=v0)``):
        ``z(k+1) = a z(k) + (1 - a) gamma (v(k) - v0)``, a return-spring preload below which
        the piston does not move. The position bound (1l) is then relaxed to
        ``-z_final <= z`` (the model dips below its stop while the pressure is below v0).
        False: the paper's model (v0 must be 0).
    cap_pressure_before_switch : bool
        From the contact sample K1-N up to the switch K1 the predicted pressure ramps
        linearly from its value at contact to p1 (and stays below p1): after contact the
        torque builds up gently and the piston completes its stroke, rather than the
        pressure jumping (any monotone path costs the same in (1a), so the LP would pick
        an arbitrary vertex), and the torque in the N samples before K1 is governed by p1,
        the quantity the learning law (3) adjusts.
    beta : float
        Weight of sum |du| in (1a), per command unit.
    sdot_max_per_s : float
        Largest |ds/dt| (1i), 1/s.
    sddot_max_per_s2 : float
        Largest |d2s/dt2| (1i), 1/s^2.
    u_lb, u_ub : float
        Command bounds (1k), command units (A or bar).
    u_fill_max : float or None
        A lower upper bound for the fill, before the predicted contact K1-N (None: u_ub).
        It limits the pressure the piston can carry into the plates when it arrives early.
    p_lb_bar, p_ub_bar : float
        Pressure bounds (1l), bar.
    solver : str
        ``"HIGHS"``, ``"CLARABEL"`` or ``"OSQP"`` (case-insensitive).
    path : str
        ``"auto"`` (HIGHS: ``"warm"``; others: ``"cvxpy"``), ``"warm"``, ``"direct"``,
        ``"cvxpy"`` or ``"cvxpy_rebuild"``. ``warm`` and ``direct`` need HIGHS.
    time_limit_per_lp_s : float
        Solver time limit per LP, s.
    feas_tol : float
        Largest accepted violation of a row or bound by a solver's optimal answer (row
        units: bar, slip, normalised travel). ``math.inf`` turns the check off.
    check_k1_max_first : bool
        Solve ``k1_max`` first (and stop with ``"infeasible_bracket"`` if infeasible).
        Otherwise ``k1_max + 1`` is a virtual feasible end of the bracket: one LP fewer
        per bisection and ``k1_max`` is only solved when needed; same ``K1*``.
    search : str
        ``"from_previous"`` (default): start from the optimizer's previous K1* and gallop
        outward to a bracket, then bisect; the first call (no previous K1*) bisects the
        configured bracket. ``"bisection"``: always bisect the configured bracket.
        ``"linear"``: scan upward from ``k1_min`` (tests). All return the smallest feasible
        K1 when feasibility is monotone in K1.
    osqp_eps : float
        OSQP absolute and relative tolerance.
    osqp_max_iter : int
        OSQP iteration limit.
    """

    sample_time_s: float = 0.01
    k2_star: int = 120
    k1_min: int = 21
    k1_max: int = 100
    n_contact: int = 20
    epsilon_per_s: float = 0.5
    z_final: float = 1.0
    piston_pole_hz: float = 1.0
    piston_input: str = "pressure"
    approach_samples: int = 1
    piston_offset_allowed: bool = False
    cap_pressure_before_switch: bool = True
    slip_limits_from_switch: bool = True
    landing_rate_per_s: float = 0.0
    landing_min_rate_per_s: float = 0.0
    switch_jerk_weight: float = 1.0e4
    beta: float = 0.05
    sdot_max_per_s: float = 1.5
    sddot_max_per_s2: float = 12.0
    u_lb: float = 0.0
    u_ub: float = 1.2
    u_fill_max: float | None = None
    p_lb_bar: float = 0.0
    p_ub_bar: float = 20.0
    solver: str = "HIGHS"
    path: str = "auto"
    time_limit_per_lp_s: float = 5.0
    feas_tol: float = 1e-6
    check_k1_max_first: bool = True
    search: str = "from_previous"
    osqp_eps: float = 1e-5
    osqp_max_iter: int = 20_000

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "feas_tol" and v == math.inf:
                continue  # no check of solver answers (benchmarks of naive use only)
            if isinstance(v, float | int) and not isinstance(v, bool) and not math.isfinite(v):
                raise ValueError(f"LowLevelConfig.{f.name} must be finite, got {v!r}")
        positive = ("sample_time_s", "z_final", "switch_jerk_weight", "piston_pole_hz",
                    "sdot_max_per_s",
                    "sddot_max_per_s2", "time_limit_per_lp_s", "feas_tol", "osqp_eps")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"LowLevelConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("epsilon_per_s", "beta", "landing_rate_per_s", "landing_min_rate_per_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"LowLevelConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("k2_star", "k1_min", "k1_max", "n_contact", "osqp_max_iter",
                     "approach_samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v:
                raise ValueError(f"LowLevelConfig.{name} must be an integer, got {v!r}")
        if self.k2_star < 3:
            raise ValueError(f"LowLevelConfig.k2_star must be >= 3, got {self.k2_star}")
        if self.n_contact < 1:
            raise ValueError(f"LowLevelConfig.n_contact must be >= 1, got {self.n_contact}")
        if self.k1_min <= self.n_contact:
            raise ValueError(
                f"LowLevelConfig.k1_min ({self.k1_min}) must exceed n_contact "
                f"({self.n_contact}): the piston needs samples before contact"
            )
        if self.k1_max < self.k1_min:
            raise ValueError(
                f"LowLevelConfig.k1_max ({self.k1_max}) must be >= k1_min ({self.k1_min})"
            )
        if self.u_ub < self.u_lb:
            raise ValueError(
                f"LowLevelConfig.u_ub ({self.u_ub}) < u_lb ({self.u_lb}): negative bounds width"
            )
        if self.p_ub_bar < self.p_lb_bar:
            raise ValueError(
                f"LowLevelConfig.p_ub_bar ({self.p_ub_bar}) < p_lb_bar ({self.p_lb_bar}): "
                "negative bounds width"
            )
        if self.piston_input not in ("pressure", "command"):
            raise ValueError("LowLevelConfig.piston_input must be 'pressure' or 'command', "
                             f"got {self.piston_input!r}")
        if self.solver.upper() not in SOLVERS:
            raise ValueError(f"LowLevelConfig.solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.search not in SEARCHES:
            raise ValueError(f"LowLevelConfig.search must be one of {SEARCHES}, got "
                             f"{self.search!r}")
        if self.path not in PATHS:
            raise ValueError(f"LowLevelConfig.path must be one of {PATHS}, got {self.path!r}")
        if self.path in ("warm", "direct") and self.solver.upper() != "HIGHS":
            raise ValueError(
                f"LowLevelConfig.path={self.path!r} needs solver='HIGHS', got {self.solver!r}"
            )

    @property
    def solver_name(self) -> str:
        """Upper-case solver name."""
        return self.solver.upper()

    @property
    def resolved_path(self) -> str:
        """The path actually used (``"auto"`` resolved)."""
        if self.path != "auto":
            return self.path
        return "warm" if self.solver_name == "HIGHS" else "cvxpy"

    def replace(self, **changes) -> LowLevelConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class CandidateLog:
    """One LP of the search: candidate ``k1`` (samples), its status, time (s), objective."""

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
        ``"optimal"``; ``"infeasible_bracket"`` (no feasible K1 in the bracket);
        ``"time_limit"``, ``"solver_error"``, ``"inaccurate"`` (a solver's answer refused);
        ``"model_invalid"``, ``"model_unstable"``, ``"invalid_input"`` (refused before
        solving). Only ``"optimal"`` carries a command; otherwise the caller keeps its last
        feasible command (also kept as :attr:`LowLevelOptimizer.last_feasible`).
    message : str
        Human-readable detail.
    solver, path : str
        Solver name and path used.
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
        Every LP of the search in order.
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

    @property
    def synchronisation_index(self) -> int | None:
        """First sample from which the predicted slip stays below 1e-6 (None if never)."""
        if self.slip is None:
            return None
        above = np.flatnonzero(~(np.nan_to_num(self.slip, nan=1.0) <= 1e-6))
        if above.size == 0:
            return 0
        last = int(above[-1]) + 1
        return last if last < self.slip.size else None


class _Refused(Exception):
    def __init__(self, status: str, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def phase_model(model: IOModel, name: str = "model") -> PhaseModel:
    """Validate an :class:`IOModel` and return its numbers.

    Raises
    ------
    _Refused
        ``model_invalid`` (missing attributes, NaN/inf, bad ``nk``) or ``model_unstable``
        (a root of ``z^nf + f[0] z^(nf-1) + ... + f[nf-1]`` with modulus >= 1).
    """
    try:
        b = np.atleast_1d(np.asarray(model.b, dtype=float)).ravel()
        f = np.atleast_1d(np.asarray(model.f, dtype=float)).ravel()
        nk_raw = model.nk
        u_off = float(getattr(model, "u_offset", 0.0))
        y_off = float(getattr(model, "y_offset", 0.0))
    except (AttributeError, TypeError, ValueError) as exc:
        raise _Refused(MODEL_INVALID, f"{name}: not a usable model ({exc})") from exc
    if b.size == 0:
        raise _Refused(MODEL_INVALID, f"{name}: empty numerator b")
    if not (np.all(np.isfinite(b)) and np.all(np.isfinite(f))):
        raise _Refused(MODEL_INVALID, f"{name}: non-finite coefficients b={b}, f={f}")
    if not (math.isfinite(u_off) and math.isfinite(y_off)):
        raise _Refused(MODEL_INVALID, f"{name}: non-finite offsets {u_off}, {y_off}")
    if isinstance(nk_raw, bool) or int(nk_raw) != nk_raw or int(nk_raw) < 0:
        raise _Refused(MODEL_INVALID, f"{name}: delay nk must be an integer >= 0, got {nk_raw}")
    if f.size:
        radius = float(np.max(np.abs(np.roots(np.concatenate([[1.0], f])))))
        if not radius < 1.0:
            raise _Refused(
                MODEL_UNSTABLE, f"{name}: unstable F (largest pole modulus {radius:.6g} >= 1)"
            )
    return PhaseModel(b=b, f=f, nk=int(nk_raw), u_offset=u_off, y_offset=y_off)


def _past_array(value, default: float, name: str) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(default if value is None else value, dtype=float)).ravel()
    if arr.size == 0 or not np.all(np.isfinite(arr)):
        raise _Refused(INVALID_INPUT, f"{name} must be finite and non-empty, got {value!r}")
    return arr


# ---------------------------------------------------------------------------------------------
# cvxpy path
# ---------------------------------------------------------------------------------------------


def _shift(n_rows: int, n_cols: int, rows: np.ndarray, cols: np.ndarray) -> sp.csr_matrix:
    return sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n_rows, n_cols))


class CvxpyLP:
    """The LP of one ``K1`` written in cvxpy with parameters (DPP), compiled once.

    Parameters are the model coefficients, the model right-hand sides (offsets and the known
    past, precomputed so that no two parameters multiply), ``(1 - a) gamma``,
    ``2 pi f_z gamma`` and ``p1``. Re-solving only sets parameter values.

    With ``constants=(data, structure)`` the same LP is written with these numbers as
    constants instead (no parameters): the "rebuilt for every LP" reference.
    """

    def __init__(
        self,
        k1: int,
        cfg: LowLevelConfig,
        orders: tuple,
        constants: tuple[LPData, LPStructure] | None = None,
    ) -> None:
        import cvxpy as cp

        self.k1 = k1
        self.a = math.exp(-2.0 * math.pi * cfg.piston_pole_hz * cfg.sample_time_s)
        self.w = 2.0 * math.pi * cfg.piston_pole_hz
        self.p_ub_bar = float(cfg.p_ub_bar)
        self.constant = constants is not None
        self.params: dict[str, cp.Parameter] = {}
        values: dict[str, object] = {}
        if constants is not None:
            values = self._values(*constants)

        def param(name: str, shape: tuple[int, ...] | tuple = ()):
            if constants is not None:
                return values[name]
            par = cp.Parameter(shape, name=name)
            self.params[name] = par
            return par

        k2 = cfg.k2_star
        n_k = k1 + k2
        m_c = k1 - cfg.n_contact
        self.m_c = m_c
        (nb1, nf1, nk1), (nb2, nf2, nk2), (nbs, nfs, nks) = orders
        u = cp.Variable(n_k, name="u")
        p = cp.Variable(n_k, name="p")
        s = cp.Variable(k2, name="s")
        z = cp.Variable(m_c + 1, name="z")
        self.u, self.p, self.s, self.z = u, p, s, z
        cons = []

        def model_rows(tag, y, out_first, k_lo, k_hi, nb, nf, nk):
            ks = np.arange(k_lo, k_hi)
            n = ks.size
            expr = y[k_lo - out_first : k_hi - out_first]
            if nf:
                fpar = param(f"f_{tag}", (nf,))
                for i in range(nf):
                    sel = ks - 1 - i >= out_first
                    if sel.any():
                        sh = _shift(n, y.size, np.flatnonzero(sel), ks[sel] - 1 - i - out_first)
                        expr = expr + fpar[i] * (sh @ y)
            bpar = param(f"b_{tag}", (nb,))
            for j in range(nb):
                sel = ks - nk - j >= 0
                if sel.any():
                    sh = _shift(n, n_k, np.flatnonzero(sel), ks[sel] - nk - j)
                    expr = expr - bpar[j] * (sh @ u)
            cons.append(expr == param(f"r_{tag}", (n,)))

        model_rows("P1", p, 0, 0, k1, nb1, nf1, nk1)
        model_rows("P2", p, 0, k1, n_k, nb2, nf2, nk2)
        model_rows("S", s, k1, k1, n_k, nbs, nfs, nks)

        a, w = self.a, self.w
        gz, gd, p1 = param("gz"), param("gd"), param("p1")
        zoff, doff = param("zoff"), param("doff")  # gz v0, gd v0 (piston input offset)
        drive = p if cfg.piston_input == "pressure" else u
        lam = np.arange(1, k1 - m_c) / float(k1 - m_c)  # the ramp from contact to the switch
        ts = cfg.sample_time_s
        cons += [
            u >= cfg.u_lb,
            u <= cfg.u_ub,
            *([u[:m_c] <= min(cfg.u_fill_max, cfg.u_ub)] if cfg.u_fill_max is not None else []),
            p[nk1:] >= cfg.p_lb_bar,
            p[nk1:] <= cfg.p_ub_bar,
            p[k1] == p1,
            *([p[m_c:k1] <= p1,
               p[m_c + 1:k1] == cp.multiply(1.0 - lam, p[m_c]) + lam * p1]
              if cfg.cap_pressure_before_switch and k1 - m_c > 1 else []),
            s >= 0,
            s <= 1,
            z[0] == 0,
            z[m_c] == cfg.z_final,
            p[m_c] <= param("p_contact"),
            z[1:] == a * z[:-1] + gz * drive[:m_c] - zoff,
            gd * drive[m_c] - w * z[m_c] <= cfg.epsilon_per_s + doff,
            *([gd * p[max(m_c - cfg.approach_samples, nk1):m_c]
               <= w * cfg.z_final + cfg.epsilon_per_s + doff]
              if cfg.piston_input == "pressure" and m_c > max(m_c - cfg.approach_samples, nk1)
              else []),
            cp.abs(cp.diff(s)) <= cfg.sdot_max_per_s * ts,
            cp.abs(s[2:] - 2 * s[1:-1] + s[:-2]) <= cfg.sddot_max_per_s2 * ts**2,
        ]
        if m_c > 1:
            z_low = -cfg.z_final if cfg.piston_offset_allowed else 0.0
            cons += [z[1:m_c] >= z_low, z[1:m_c] <= cfg.z_final]
        if cfg.landing_rate_per_s > 0:
            cons += [s[1:] - (1.0 - cfg.landing_rate_per_s * ts) * s[:-1]
                     >= -cfg.landing_min_rate_per_s * ts]
        if cfg.slip_limits_from_switch:
            # pre-switch slip s(K1-1) (ilc.lp_direct.pre_switch_slip), affine in s_init;
            # the limit across the switch is elastic (slack priced by switch_jerk_weight)
            step = 1.0 / cfg.n_contact
            c1 = param("s_init") * (1.0 - step) + step
            self.sigma = cp.Variable(nonneg=True, name="sigma_switch")
            cons += [cp.abs(s[1] - 2 * s[0] + c1) <= cfg.sddot_max_per_s2 * ts**2 + self.sigma]
        else:
            self.sigma = None
        cost = cp.sum(s)
        if cfg.beta > 0:
            cost = cost + cfg.beta * cp.norm1(cp.diff(u))
        if self.sigma is not None:
            cost = cost + cfg.switch_jerk_weight * self.sigma
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        if not self.constant and not self.problem.is_dcp(dpp=True):  # pragma: no cover
            raise RuntimeError("low-level LP is not DPP")

    def _values(self, data: LPData, structure: LPStructure) -> dict[str, object]:
        """Parameter values of one engagement, by parameter name."""
        vals: dict[str, object] = {}
        rhs = structure.model_rhs(data)
        for tag, m in (("P1", data.filling), ("P2", data.slip_pressure), ("S", data.slip)):
            if m.f.size:
                vals[f"f_{tag}"] = m.f
            vals[f"b_{tag}"] = m.b
            vals[f"r_{tag}"] = rhs[tag]
        vals["gz"] = (1.0 - self.a) * data.gamma
        vals["gd"] = self.w * data.gamma
        vals["p_contact"] = min(data.p_contact_max_bar, self.p_ub_bar)
        vals["zoff"] = (1.0 - self.a) * data.gamma * data.piston_offset
        vals["doff"] = self.w * data.gamma * data.piston_offset
        vals["p1"] = data.p1_bar
        vals["s_init"] = data.s_init
        return vals

    def set_parameters(self, data: LPData, structure: LPStructure) -> None:
        """Write one engagement's numbers into the parameters (no-op for constants)."""
        if self.constant:
            return
        for name, v in self._values(data, structure).items():
            if name in self.params:
                self.params[name].value = v

    def solve(self, inst: LPInstance, solver: str, cfg: LowLevelConfig) -> LPOutcome:
        """Solve with the current parameter values; check the answer on ``inst``."""
        import cvxpy as cp

        t0 = time.perf_counter()
        opts: dict = {}
        if solver == "HIGHS":
            new_highs()  # consume HiGHS's once-per-process banner silently
            opts = dict(time_limit=cfg.time_limit_per_lp_s, warm_start=False,
                        highs_options={"presolve": "on", "solver": "simplex",
                                       "simplex_strategy": 1})
        elif solver == "CLARABEL":
            opts = dict(time_limit=cfg.time_limit_per_lp_s)
        elif solver == "OSQP":
            opts = dict(eps_abs=cfg.osqp_eps, eps_rel=cfg.osqp_eps, max_iter=cfg.osqp_max_iter,
                        polishing=True, time_limit=cfg.time_limit_per_lp_s, warm_start=False)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # inaccuracy is judged below, not warned
                self.problem.solve(solver=solver, **opts)
        except cp.error.SolverError as exc:
            return LPOutcome(SOLVER_ERROR, time_s=time.perf_counter() - t0,
                             message=f"{solver}: {exc}")
        elapsed = time.perf_counter() - t0
        st = self.problem.status
        if st in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            # Only an accurate certificate counts: an inaccurate one could bias K1* upward.
            if st == cp.INFEASIBLE:
                return LPOutcome(INFEASIBLE, time_s=elapsed)
            return LPOutcome(INACCURATE, time_s=elapsed,
                             message=f"{solver} reported infeasible_inaccurate at K1={self.k1}")
        if st == cp.USER_LIMIT:
            if elapsed >= 0.9 * cfg.time_limit_per_lp_s:
                return LPOutcome(TIME_LIMIT, time_s=elapsed, message=(
                    f"{solver} hit the time limit of {cfg.time_limit_per_lp_s:g} s per LP "
                    f"at K1={self.k1}"))
            return LPOutcome(INACCURATE, time_s=elapsed, message=(
                f"{solver} hit its iteration limit at K1={self.k1} without a verified answer; "
                "refused (HIGHS or CLARABEL solve this LP exactly)"))
        if st not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self.u.value is None:
            return LPOutcome(SOLVER_ERROR, time_s=elapsed,
                             message=f"{solver} status {st} at K1={self.k1}")
        sig = None if self.sigma is None else float(self.sigma.value)
        x = inst.standard_x(self.u.value, self.p.value, self.s.value, self.z.value, sig)
        viol = inst.max_violation(x)
        if not viol <= cfg.feas_tol:
            return LPOutcome(
                INACCURATE, time_s=elapsed,
                message=(f"{solver} called K1={self.k1} {st} but its answer violates the LP's "
                         f"rows/bounds by {viol:.3g} > feas_tol={cfg.feas_tol:g}; refused "
                         "(HIGHS or CLARABEL solve this LP exactly)"),
            )
        return LPOutcome(OPTIMAL, x=x, objective=float(self.problem.value), time_s=elapsed)


# ---------------------------------------------------------------------------------------------
# optimizer
# ---------------------------------------------------------------------------------------------


class LowLevelOptimizer:
    """Bisection over K1 with one LP per candidate; caches compiled problems per K1.

    Parameters
    ----------
    config : LowLevelConfig, optional
        Defaults to ``LowLevelConfig()``.

    Attributes
    ----------
    last_feasible : LowLevelResult or None
        The last result with a command (what the caller falls back to).
    """

    def __init__(self, config: LowLevelConfig | None = None) -> None:
        self.config = config if config is not None else LowLevelConfig()
        self._structures: dict[tuple, LPStructure] = {}
        self._cvxpy: dict[tuple, CvxpyLP] = {}
        self._warm = WarmHighsPool(time_limit_s=self.config.time_limit_per_lp_s)
        self._cold_highs = None
        self._k1_previous: int | None = None
        self.last_feasible: LowLevelResult | None = None

    # -- inputs --------------------------------------------------------------------------------

    def prepare(
        self,
        models: ModelSet | Sequence[IOModel],
        gamma: float,
        p1_bar: float,
        *,
        s_init: float = 0.9,
        u_past=None,
        p_past=None,
        piston_offset: float = 0.0,
        p_contact_max_bar: float | None = None,
    ) -> LPData:
        """Validate the inputs and return the LP numbers.

        Raises
        ------
        ValueError
            With a ``status`` attribute (``model_invalid``, ``model_unstable`` or
            ``invalid_input``) when an input is refused.
        """
        try:
            return self._prepare(models, gamma, p1_bar, s_init, u_past, p_past,
                                 piston_offset, p_contact_max_bar)
        except _Refused as exc:
            err = ValueError(exc.message)
            err.status = exc.status  # type: ignore[attr-defined]
            raise err from None

    def _prepare(self, models, gamma, p1_bar, s_init, u_past, p_past,
                 piston_offset=0.0, p_contact_max_bar=None) -> LPData:
        cfg = self.config
        try:
            m1, m2, ms = models
        except (TypeError, ValueError) as exc:
            raise _Refused(MODEL_INVALID, f"models must be three models ({exc})") from exc
        fill = phase_model(m1, "filling pressure model")
        slipp = phase_model(m2, "slip-phase pressure model")
        slip = phase_model(ms, "slip model")
        for name, v in (("gamma", gamma), ("p1_bar", p1_bar), ("s_init", s_init)):
            if not isinstance(v, int | float | np.floating | np.integer) or not math.isfinite(v):
                raise _Refused(INVALID_INPUT, f"{name} must be a finite number, got {v!r}")
        if not gamma > 0:
            raise _Refused(INVALID_INPUT, f"gamma must be > 0, got {gamma}")
        if not cfg.p_lb_bar <= p1_bar <= cfg.p_ub_bar:
            raise _Refused(INVALID_INPUT, f"p1_bar={p1_bar} outside the pressure bounds "
                           f"[{cfg.p_lb_bar}, {cfg.p_ub_bar}]")
        if not 0.0 <= s_init <= 1.0:
            raise _Refused(INVALID_INPUT, f"s_init must be in [0, 1], got {s_init}")
        if not isinstance(piston_offset, int | float | np.floating | np.integer) \
                or not math.isfinite(piston_offset):
            raise _Refused(INVALID_INPUT, f"piston_offset must be a finite number, "
                           f"got {piston_offset!r}")
        if piston_offset != 0.0 and not cfg.piston_offset_allowed:
            raise _Refused(INVALID_INPUT, "piston_offset needs "
                           "LowLevelConfig.piston_offset_allowed=True")
        p_contact = math.inf if p_contact_max_bar is None else p_contact_max_bar
        if not isinstance(p_contact, int | float | np.floating | np.integer) \
                or math.isnan(p_contact) or not p_contact > cfg.p_lb_bar:
            raise _Refused(INVALID_INPUT, f"p_contact_max_bar must be a number above "
                           f"p_lb_bar={cfg.p_lb_bar} (or None), got {p_contact_max_bar!r}")
        return LPData(
            filling=fill, slip_pressure=slipp, slip=slip,
            gamma=float(gamma), p1_bar=float(p1_bar), s_init=float(s_init),
            u_past=_past_array(u_past, fill.u_offset, "u_past"),
            p_past=_past_array(p_past, fill.y_offset, "p_past"),
            piston_offset=float(piston_offset),
            p_contact_max_bar=float(p_contact),
        )

    # -- building blocks ------------------------------------------------------------------------

    def structure(self, k1: int, orders: tuple) -> LPStructure:
        """The (cached) standard-form pattern for ``k1``."""
        key = (k1, orders)
        st = self._structures.get(key)
        if st is None:
            st = LPStructure.build(k1, self.config, orders)
            self._structures[key] = st
        return st

    def problem_size(self, k1: int, orders: tuple = ((3, 3, 1),) * 3) -> dict[str, int]:
        """Columns, rows and non-zeros of the standard-form LP for ``k1``."""
        st = self.structure(k1, orders)
        return {"n_variables": st.n_col, "n_constraints": st.n_row, "nnz": st.nnz,
                "horizon": st.horizon}

    def clear_cache(self) -> None:
        """Forget compiled problems, persistent HiGHS models and bases."""
        self._structures.clear()
        self._cvxpy.clear()
        self._warm.clear()

    def _lp_solver(self, data: LPData, path: str, solver: str) -> Callable[[int], LPOutcome]:
        cfg = self.config

        def run(k1: int) -> LPOutcome:
            st = self.structure(k1, data.orders)
            inst = st.instance(data)
            if path == "warm":
                return self._warm.solve(inst)
            if path == "direct":
                if self._cold_highs is None:
                    self._cold_highs = new_highs()
                return solve_highs_cold(inst, cfg.time_limit_per_lp_s, self._cold_highs)
            if path == "cvxpy":
                key = (k1, data.orders)
                prob = self._cvxpy.get(key)
                if prob is None:
                    prob = CvxpyLP(k1, cfg, data.orders)
                    self._cvxpy[key] = prob
            else:  # cvxpy_rebuild: a new problem, the numbers as constants
                prob = CvxpyLP(k1, cfg, data.orders, constants=(data, st))
            prob.set_parameters(data, st)
            return prob.solve(inst, solver, cfg)

        return run

    # -- public API -----------------------------------------------------------------------------

    def solve(
        self,
        models: ModelSet | Sequence[IOModel],
        gamma: float,
        p1_bar: float,
        *,
        s_init: float = 0.9,
        u_past=None,
        p_past=None,
        search: str | None = None,
        k1_hint: int | None = None,
        solver: str | None = None,
        path: str | None = None,
        piston_offset: float = 0.0,
        p_contact_max_bar: float | None = None,
    ) -> LowLevelResult:
        """Find K1* and the optimal command.

        Parameters
        ----------
        models : ModelSet or sequence of three IOModel
            Filling-phase pressure, slip-phase pressure and slip models.
        gamma : float
            Piston model gain, normalised travel per command unit.
        p1_bar : float
            Pressure at the phase switch (1f), bar.
        s_init : float
            Slip held before K1 for the slip model (the slip wanted at K1).
        u_past, p_past : float or array_like, optional
            Commands and pressures before k = 0 (chronological). Default: the filling
            model's offsets (at rest).
        search : {"from_previous", "bisection", "linear"}, optional
            Override ``config.search``. ``"linear"`` scans upward from ``k1_min`` (tests).
        k1_hint : int, optional
            Start of the ``"from_previous"`` search; default: this optimizer's last K1*.
        solver, path : str, optional
            Override the configured solver and path for this call.
        piston_offset : float
            Input offset v0 of the piston model (``LowLevelConfig.piston_offset_allowed``),
            in the units of its input (bar for the pressure-driven model). 0: the paper's
            model.
        p_contact_max_bar : float, optional
            Upper bound of the predicted pressure at the contact sample K1-N, bar (None:
            none; an extension of the paper). The piston model needs at least 1/gamma at
            K1-N-1 to arrive, but the pressure the plates meet can be lower: the ramp to p1
            (``cap_pressure_before_switch``) then starts there.

        Returns
        -------
        LowLevelResult
            Never raises for refused inputs or solver failures: see ``status``.
        """
        cfg = self.config
        t0 = time.perf_counter()
        solver_name = (solver or cfg.solver).upper()
        if solver_name not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if path is None:
            use_path = cfg.resolved_path if solver is None else (
                cfg.path if cfg.path != "auto" else ("warm" if solver_name == "HIGHS"
                                                     else "cvxpy"))
        else:
            use_path = path
        if use_path not in PATHS[1:]:
            raise ValueError(f"path must be one of {PATHS}, got {path!r}")
        if use_path in ("warm", "direct") and solver_name != "HIGHS":
            raise ValueError(f"path={use_path!r} needs solver HIGHS, got {solver_name}")
        search = cfg.search if search is None else search
        if search not in SEARCHES:
            raise ValueError(f"search must be one of {SEARCHES}, got {search!r}")
        hint = self._k1_previous if k1_hint is None else int(k1_hint)
        base = dict(solver=solver_name, path=use_path, sample_time_s=cfg.sample_time_s)
        try:
            data = self._prepare(models, gamma, p1_bar, s_init, u_past, p_past,
                                 piston_offset, p_contact_max_bar)
        except _Refused as exc:
            return LowLevelResult(status=exc.status, message=exc.message,
                                  solve_time_s=time.perf_counter() - t0, **base)
        run = self._lp_solver(data, use_path, solver_name)
        log: list[CandidateLog] = []
        outcomes: dict[int, LPOutcome] = {}

        def feasible(k1: int) -> bool | None:
            t_lp = time.perf_counter()
            try:
                out = run(k1)
            except Exception as exc:  # noqa: BLE001 - any solver failure becomes a status
                out = LPOutcome(SOLVER_ERROR, time_s=time.perf_counter() - t_lp,
                                message=f"{solver_name} failed at K1={k1}: "
                                        f"{type(exc).__name__}: {exc}")
            outcomes[k1] = out
            log.append(CandidateLog(k1, out.status, out.time_s, out.objective, out.iterations))
            if out.status == OPTIMAL:
                return True
            if out.status == INFEASIBLE:
                return False
            return None

        k1_star, failure = self._search(feasible, search, hint)
        elapsed = time.perf_counter() - t0
        base.update(solve_time_s=elapsed, n_lps=len(log), candidates=log)
        if failure is not None:
            out = outcomes[failure]
            msg = out.message or f"{out.status} at K1={failure}"
            if out.status == TIME_LIMIT and not out.message:
                msg = (f"{solver_name} hit the time limit of {cfg.time_limit_per_lp_s:g} s per "
                       f"LP at K1={failure}")
            return LowLevelResult(status=out.status, message=msg, **base)
        if k1_star is None:
            return LowLevelResult(
                status=INFEASIBLE_BRACKET,
                message=f"no feasible K1 in [{cfg.k1_min}, {cfg.k1_max}]", **base,
            )
        result = self._result(k1_star, outcomes[k1_star], data, base)
        self.last_feasible = result
        self._k1_previous = k1_star
        return result

    def solve_k1(
        self,
        models: ModelSet | Sequence[IOModel],
        gamma: float,
        p1_bar: float,
        k1: int,
        *,
        s_init: float = 0.9,
        u_past=None,
        p_past=None,
        solver: str | None = None,
        path: str | None = None,
        piston_offset: float = 0.0,
        p_contact_max_bar: float | None = None,
    ) -> LowLevelResult:
        """Solve the single LP of a given ``k1`` (status ``"infeasible"`` if it has none)."""
        cfg = self.config
        if not k1 > cfg.n_contact:
            raise ValueError(f"k1 ({k1}) must exceed n_contact ({cfg.n_contact})")
        sub = LowLevelOptimizer(cfg.replace(k1_min=k1, k1_max=k1, check_k1_max_first=True,
                                            search="bisection"))
        sub._structures, sub._cvxpy, sub._warm = self._structures, self._cvxpy, self._warm
        res = sub.solve(models, gamma, p1_bar, s_init=s_init, u_past=u_past, p_past=p_past,
                        solver=solver, path=path, piston_offset=piston_offset,
                        p_contact_max_bar=p_contact_max_bar)
        if res.status == INFEASIBLE_BRACKET:
            res.status = INFEASIBLE
            res.message = f"K1={k1} is infeasible"
        return res

    # -- internals ------------------------------------------------------------------------------

    def _search(self, feasible: Callable[[int], bool | None], search: str,
                hint: int | None = None):
        """Returns ``(k1_star or None, failed_k1 or None)``.

        ``feasible(k1)`` is True, False, or None (the LP failed: the search stops).
        """
        cfg = self.config
        if search == "linear":
            for k1 in range(cfg.k1_min, cfg.k1_max + 1):
                ok = feasible(k1)
                if ok is None:
                    return None, k1
                if ok:
                    return k1, None
            return None, None
        if search == "from_previous" and hint is not None:
            return self._search_from(feasible, min(max(hint, cfg.k1_min), cfg.k1_max))
        lo, hi = cfg.k1_min - 1, cfg.k1_max + 1  # lo infeasible, hi feasible (virtual)
        return self._bisect(feasible, lo, hi, check_hi=cfg.check_k1_max_first)

    def _search_from(self, feasible: Callable[[int], bool | None], start: int):
        """Galloping search from ``start`` for a bracket (infeasible, feasible) of width 1.

        With K1* unchanged since the last engagement this is 2 LPs (``start`` feasible,
        ``start - 1`` infeasible). Otherwise the step doubles away from ``start`` until the
        feasibility changes, then bisection closes the bracket. Under the monotonicity the
        bisection assumes, the result is the same K1*.
        """
        cfg = self.config
        ok = feasible(start)
        if ok is None:
            return None, start
        step = 1
        if ok:
            hi = start
            while True:
                cand = hi - step
                if cand < cfg.k1_min:
                    lo = cfg.k1_min - 1  # virtual infeasible end
                    break
                ok = feasible(cand)
                if ok is None:
                    return None, cand
                if not ok:
                    lo = cand
                    break
                hi, step = cand, 2 * step
        else:
            lo = start
            while True:
                cand = min(lo + step, cfg.k1_max)
                if cand == lo:  # k1_max itself is infeasible
                    return None, None
                ok = feasible(cand)
                if ok is None:
                    return None, cand
                if ok:
                    hi = cand
                    break
                lo, step = cand, 2 * step
        return self._bisect(feasible, lo, hi, check_hi=False)

    def _bisect(self, feasible: Callable[[int], bool | None], lo: int, hi: int,
                check_hi: bool):
        """Bisection between ``lo`` (infeasible) and ``hi`` (feasible; tested if check_hi)."""
        cfg = self.config
        if check_hi:
            ok = feasible(cfg.k1_max)
            if ok is None:
                return None, cfg.k1_max
            if not ok:
                return None, None
            hi = cfg.k1_max
        while hi - lo > 1:
            mid = (lo + hi) // 2
            ok = feasible(mid)
            if ok is None:
                return None, mid
            if ok:
                hi = mid
            else:
                lo = mid
        if hi > cfg.k1_max:
            return None, None
        return hi, None

    def _result(self, k1: int, out: LPOutcome, data: LPData, base: dict) -> LowLevelResult:
        cfg = self.config
        st = self.structure(k1, data.orders)
        x = out.x
        n_k, k2, m_c = st.horizon, st.k2, k1 - cfg.n_contact
        off = st.offsets
        u = np.clip(x[off["u"] : off["u"] + n_k], cfg.u_lb, cfg.u_ub)
        if not (np.all(u >= cfg.u_lb) and np.all(u <= cfg.u_ub)):  # pragma: no cover
            raise AssertionError("command outside its bounds after clipping")
        p = x[off["p"] : off["p"] + n_k].copy()
        slip = np.full(n_k, np.nan)
        slip[k1:] = x[off["s"] : off["s"] + k2]
        pos = np.full(n_k, np.nan)
        pos[: m_c + 1] = x[off["z"] : off["z"] + m_c + 1]
        return LowLevelResult(
            status=OPTIMAL,
            message=f"K1*={k1} after {base['n_lps']} LPs",
            k1=k1,
            command=u,
            pressure_bar=p,
            slip=slip,
            position=pos,
            t_start_pred_s=m_c * cfg.sample_time_s,
            objective=out.objective,
            **base,
        )


def solve_low_level(
    models: ModelSet | Sequence[IOModel],
    gamma: float,
    p1_bar: float,
    config: LowLevelConfig | None = None,
    **kwargs,
) -> LowLevelResult:
    """One-shot convenience: ``LowLevelOptimizer(config).solve(models, gamma, p1_bar, ...)``."""
    return LowLevelOptimizer(config).solve(models, gamma, p1_bar, **kwargs)
