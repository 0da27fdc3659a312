"""What the low-level LP is: the paper's parameters (eqs. 1a-1l) and typed extension blocks.

:class:`LPSpec` holds the numbers of the core paper's LP; ``LPSpec()`` is that LP and nothing
more. Each extension beyond the paper is one small frozen dataclass in a field of its own,
``None`` when switched off, so that reading a specification shows what is the paper and what
is added. How the solver is run (which back end, time limits, answer checks) is not part of
the problem: :class:`SolverOptions`.

Units: samples for horizons and durations, s for times, 1/s and 1/s^2 for slip rate and
acceleration, bar for pressures, command units (A for a current command, bar for a
pressure command) for the command and its bounds, normalised travel (0 at rest, z_final
at the plates) for the piston model.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

SOLVERS = ("HIGHS", "CLARABEL", "OSQP")
"""Solvers the low level can use (HIGHS through highspy, the others through cvxpy)."""
PATHS = ("auto", "warm", "direct", "cvxpy", "cvxpy_rebuild")
"""How a solver is called: see :class:`SolverOptions`."""
SEARCHES = ("from_previous", "bisection", "linear")
"""K1 searches of :mod:`ilc.lowlevel.search`."""


def _check(obj: object, name: str, ok: bool, need: str) -> None:
    if not ok:
        raise ValueError(f"{type(obj).__name__}.{name} must be {need}, "
                         f"got {getattr(obj, name)!r}")


def _number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _integer(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


# ---------------------------------------------------------------------------------------------
# extension blocks (None: off, the paper's LP)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PressureDrivenPiston:
    """The piston model is driven by the predicted pressure instead of the command.

    The pressure is what moves the piston, so 1/gamma becomes a holding pressure in bar near
    the kiss point, the same for a current and a pressure command. Its speed (1d) is also
    bounded over the ``approach_samples`` before contact (0: only at K1-N, as in the paper).
    """

    approach_samples: int = 1

    def __post_init__(self) -> None:
        _check(self, "approach_samples",
               _integer(self.approach_samples) and self.approach_samples >= 0,
               "an integer >= 0")


@dataclass(frozen=True)
class PressureRamp:
    """From the contact sample K1-N to K1 the pressure ramps linearly up to p1 (not beyond).

    Every monotone path costs the same in (1a), so without it the LP picks an arbitrary
    vertex; with it the torque builds up gently after contact and is governed by p1.
    """


@dataclass(frozen=True)
class SwitchJerk:
    """The slip-acceleration row of (1i) at K1+1, across the phase switch, made elastic.

    The slip before K1 is taken on the line from 1 at contact to s_init at K1; violating
    the row costs ``weight`` per unit of slip per sample^2 in (1a), so the LP stays feasible.
    """

    weight: float = 1.0e4

    def __post_init__(self) -> None:
        _check(self, "weight", _number(self.weight) and self.weight > 0, "a number > 0")


@dataclass(frozen=True)
class Landing:
    """Exponential landing of the slip near zero.

    Rows ``s(k) >= (1 - c Ts) s(k-1)`` with ``c = rate_per_s``: a slip error ds near zero
    then leaves a slip rate of about c ds at lock-up instead of sqrt(2 sddot_max ds). The
    predicted slip never reaches zero; the controller's lock-up tail clamps the clutch.
    """

    rate_per_s: float = 15.0

    def __post_init__(self) -> None:
        _check(self, "rate_per_s", _number(self.rate_per_s) and self.rate_per_s > 0,
               "a number > 0")


@dataclass(frozen=True)
class FillCap:
    """An upper command bound (at most ``u_ub``) before the predicted contact K1-N, command
    units.

    It limits the pressure a piston that arrives early can carry into the plates.
    """

    u_max: float = 8.0

    def __post_init__(self) -> None:
        _check(self, "u_max", _number(self.u_max), "a finite number")


# ---------------------------------------------------------------------------------------------
# the LP
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LPSpec:
    """The low-level LP: the core paper's eqs. (1a)-(1l) and the extension blocks.

    Attributes
    ----------
    sample_time_s : float
        Sample time Ts of the command and the models, s.
    k2_star : int
        Slip-phase horizon K2*, samples.
    k1_min, k1_max : int
        Bracket of the filling duration K1, samples.
    n_contact : int
        N: the piston arrives (1d, 1e) N samples before the phase switch K1.
    epsilon_per_s : float
        Largest piston speed at arrival (1d), normalised travel per s.
    z_final : float
        Piston position at arrival (1e), normalised travel.
    piston_pole_hz : float
        Pole of the first-order piston model, Hz (the paper: 1 Hz).
    beta : float
        Weight of sum |du| in (1a), per command unit.
    sdot_max_per_s, sddot_max_per_s2 : float
        Largest slip rate and slip acceleration (1i), 1/s and 1/s^2.
    u_lb, u_ub : float
        Command bounds (1k), command units.
    p_lb_bar, p_ub_bar : float
        Pressure bounds (1l), bar. The position bounds of (1l) are 0 <= z <= z_final.
    s_end_max : float
        Largest slip at the end of the horizon: K2* must be long enough to synchronise
        (the paper's choice of K2*, written as a bound), so an LP that cannot synchronise
        within its horizon is infeasible rather than optimal at a slip that never closes.
    pressure_piston, pressure_ramp, switch_jerk, landing, fill_cap
        Extension blocks (see their classes); None: off.
    """

    sample_time_s: float = 0.01
    k2_star: int = 120
    k1_min: int = 21
    k1_max: int = 100
    n_contact: int = 20
    epsilon_per_s: float = 0.5
    z_final: float = 1.0
    piston_pole_hz: float = 1.0
    beta: float = 0.05
    sdot_max_per_s: float = 1.5
    sddot_max_per_s2: float = 12.0
    u_lb: float = 0.0
    u_ub: float = 1.2
    p_lb_bar: float = 0.0
    p_ub_bar: float = 20.0
    s_end_max: float = 0.02
    pressure_piston: PressureDrivenPiston | None = None
    pressure_ramp: PressureRamp | None = None
    switch_jerk: SwitchJerk | None = None
    landing: Landing | None = None
    fill_cap: FillCap | None = None

    def __post_init__(self) -> None:
        for name in ("sample_time_s", "z_final", "piston_pole_hz", "sdot_max_per_s",
                     "sddot_max_per_s2"):
            _check(self, name, _number(getattr(self, name)) and getattr(self, name) > 0,
                   "a number > 0")
        _check(self, "sample_time_s", 1e-4 <= self.sample_time_s <= 1.0,
               "in [0.0001, 1] s (the command's and the models' sample time)")
        for name in ("epsilon_per_s", "beta"):
            _check(self, name, _number(getattr(self, name)) and getattr(self, name) >= 0,
                   "a number >= 0")
        for name in ("u_lb", "u_ub", "p_lb_bar", "p_ub_bar"):
            _check(self, name, _number(getattr(self, name)), "a finite number")
        _check(self, "s_end_max", _number(self.s_end_max) and 0 <= self.s_end_max <= 1,
               "in [0, 1]")
        for name in ("k2_star", "k1_min", "k1_max", "n_contact"):
            _check(self, name, _integer(getattr(self, name)), "an integer")
        _check(self, "k2_star", 3 <= self.k2_star <= 1000,
               "in [3, 1000] (1000 samples: 10 s of slip phase at 10 ms)")
        _check(self, "k1_max", self.k1_max <= 1000, "<= 1000")
        _check(self, "n_contact", self.n_contact >= 1, ">= 1")
        if self.k1_min <= self.n_contact:
            raise ValueError(f"LPSpec.k1_min ({self.k1_min}) must exceed n_contact "
                             f"({self.n_contact}): the piston needs samples before contact")
        if self.k1_max < self.k1_min:
            raise ValueError(f"LPSpec.k1_max ({self.k1_max}) must be >= k1_min ({self.k1_min})")
        if self.u_ub <= self.u_lb:
            raise ValueError(f"LPSpec.u_ub ({self.u_ub}) must exceed u_lb ({self.u_lb})")
        if self.p_ub_bar <= self.p_lb_bar:
            raise ValueError(f"LPSpec.p_ub_bar ({self.p_ub_bar}) must exceed p_lb_bar "
                             f"({self.p_lb_bar})")
        for name, cls in _BLOCKS.items():
            v = getattr(self, name)
            if v is not None and not isinstance(v, cls):
                raise ValueError(f"LPSpec.{name} must be a {cls.__name__} or None, got {v!r}")
        if self.fill_cap is not None and not self.u_lb < self.fill_cap.u_max:
            raise ValueError(f"FillCap.u_max ({self.fill_cap.u_max}) must exceed u_lb "
                             f"({self.u_lb}): the fill needs a command above its lower bound")

    @property
    def piston_input(self) -> str:
        """What drives the piston model: ``"pressure"`` (extension) or ``"command"``."""
        return "pressure" if self.pressure_piston is not None else "command"

    @property
    def piston_a(self) -> float:
        """Discrete pole of the piston model, ``exp(-2 pi f Ts)``."""
        return math.exp(-2.0 * math.pi * self.piston_pole_hz * self.sample_time_s)

    @property
    def piston_w_rad_s(self) -> float:
        """Pole of the piston model, rad/s."""
        return 2.0 * math.pi * self.piston_pole_hz

    @property
    def holding_factor(self) -> float:
        """``z_final + epsilon / (2 pi f)``: (1d) with (1e) let the piston model arrive with
        its input at most this over gamma (the approach bound and the kiss floor use it)."""
        return self.z_final + self.epsilon_per_s / self.piston_w_rad_s

    @property
    def fill_u_max(self) -> float:
        """Upper command bound before the predicted contact, command units."""
        return self.u_ub if self.fill_cap is None else min(self.fill_cap.u_max, self.u_ub)

    def extensions(self) -> dict[str, object]:
        """The extension blocks that are on, by field name."""
        return {n: getattr(self, n) for n in _BLOCKS if getattr(self, n) is not None}

    def replace(self, **changes) -> LPSpec:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)


_BLOCKS = {"pressure_piston": PressureDrivenPiston, "pressure_ramp": PressureRamp,
           "switch_jerk": SwitchJerk, "landing": Landing, "fill_cap": FillCap}


def ramp_samples(sddot_per_s2: float, s1_target: float, sample_time_s: float) -> int:
    """Samples N of a torque ramp from contact that takes the slip from 1 to ``s1_target``
    with the slip acceleration ``sddot_per_s2`` (1/s^2): ``ceil(sqrt(2 (1 - s1*) / a) /
    Ts)``, at least 2. A torque that rises linearly from zero gives the slip a constant
    second derivative, so this is the ramp that spends the slip phase's jerk budget."""
    if not (sddot_per_s2 > 0 and 0.0 < s1_target < 1.0 and sample_time_s > 0):
        raise ValueError("ramp_samples needs a > 0, 0 < s1* < 1 and Ts > 0, got "
                         f"{sddot_per_s2!r}, {s1_target!r}, {sample_time_s!r}")
    return max(int(math.ceil(math.sqrt(2.0 * (1.0 - s1_target) / sddot_per_s2)
                             / sample_time_s - 1e-9)), 2)


# ---------------------------------------------------------------------------------------------
# how it is solved
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SolverOptions:
    """How the LPs are solved; nothing here changes the problem.

    Attributes
    ----------
    solver : {"HIGHS", "CLARABEL", "OSQP"}
        Case-insensitive. OSQP is a first-order method: on these ill-conditioned LPs its
        answers often violate the rows beyond ``feas_tol`` and are refused.
    path : {"auto", "warm", "direct", "cvxpy", "cvxpy_rebuild"}
        ``warm``: HiGHS, one persistent model per K1 restarted from its last basis (the
        default for HIGHS); ``direct``: HiGHS cold (presolve, dual simplex); ``cvxpy``: one
        compiled cvxpy problem per K1 whose parameters change (the default for the others);
        ``cvxpy_rebuild``: a new cvxpy problem per LP (benchmark reference).
    time_limit_per_lp_s : float
        Solver time limit per LP, s.
    plan_budget_s : float or None
        Wall-clock budget of one engagement's planning (every LP and fallback of
        :meth:`ilc.LearningController.plan`), s; past it the last feasible plan is used
        and the fact logged. None: no budget.
    feas_tol : float
        Largest accepted violation of a row or bound by an answer called optimal (row
        units: bar, slip, normalised travel); ``math.inf`` switches the check off.
    check_k1_max_first : bool
        Solve k1_max first in a bisection (stop if infeasible); otherwise k1_max + 1 is a
        virtual feasible end (one LP fewer, same K1*).
    search : {"from_previous", "bisection", "linear"}
        K1 search (:mod:`ilc.lowlevel.search`).
    osqp_eps : float
        OSQP absolute and relative tolerance.
    osqp_max_iter : int
        OSQP iteration limit.
    """

    solver: str = "HIGHS"
    path: str = "auto"
    time_limit_per_lp_s: float = 5.0
    plan_budget_s: float | None = 10.0
    feas_tol: float = 1e-6
    check_k1_max_first: bool = True
    search: str = "from_previous"
    osqp_eps: float = 1e-5
    osqp_max_iter: int = 20_000

    def __post_init__(self) -> None:
        object.__setattr__(self, "solver", str(self.solver).upper())
        _check(self, "solver", self.solver in SOLVERS, f"one of {SOLVERS}")
        _check(self, "path", self.path in PATHS, f"one of {PATHS}")
        _check(self, "search", self.search in SEARCHES, f"one of {SEARCHES}")
        if self.path in ("warm", "direct") and self.solver != "HIGHS":
            raise ValueError(f"SolverOptions.path={self.path!r} needs solver HIGHS, "
                             f"got {self.solver!r}")
        _check(self, "time_limit_per_lp_s",
               _number(self.time_limit_per_lp_s) and self.time_limit_per_lp_s > 0,
               "a number > 0")
        _check(self, "plan_budget_s", self.plan_budget_s is None
               or (_number(self.plan_budget_s) and self.plan_budget_s > 0), "a number > 0 or None")
        _check(self, "feas_tol", self.feas_tol == math.inf
               or (_number(self.feas_tol) and self.feas_tol > 0), "a number > 0 or inf")
        _check(self, "osqp_eps", _number(self.osqp_eps) and self.osqp_eps > 0, "a number > 0")
        _check(self, "osqp_max_iter", _integer(self.osqp_max_iter) and self.osqp_max_iter > 0,
               "a positive integer")

    @property
    def resolved_path(self) -> str:
        """The path used (``"auto"`` resolved: ``warm`` for HIGHS, ``cvxpy`` otherwise)."""
        if self.path != "auto":
            return self.path
        return "warm" if self.solver == "HIGHS" else "cvxpy"

    def replace(self, **changes) -> SolverOptions:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)
