"""The low-level LP (eqs. 1a-1l) in sparse standard form, and HiGHS called on it directly.

One candidate filling duration ``K1`` gives one linear program

    minimise  c' x   subject to   row_lower <= A x <= row_upper,  col_lower <= x <= col_upper

with the columns ``x = [u(0..K-1), p(0..K-1), s(K1..K-1), z(0..K1-N), d+(1..K-1),
d-(1..K-1)]`` (command, pressure, slip, piston position, positive and negative parts of the
command increments) and the rows, in this order:

=========  ==================  ======================================================
block      rows                meaning
=========  ==================  ======================================================
``P1``     k = 0..K1-1         filling pressure model, I/O (difference-equation) form
``P2``     k = K1..K-1         slip-phase pressure model; its past p and u are the same
                               variables as phase 1 (the state carried across the switch)
``S``      k = K1..K-1         slip model; past slips before K1 on the line from 1 at
                               contact (K1-N) to ``s_init`` at K1 (:func:`pre_switch_slip`)
``Z``      k = 0..K1-N-1       piston: z(k+1) - a z(k) - (1 - a) gamma v(k) = 0
``ZD``     1 row               (1d) 2 pi f_z (gamma v(K1-N) - z(K1-N)) <= epsilon; with a
                               pressure-driven piston model also over the approach: the
                               ``approach_samples`` before K1-N bound p by
                               (z_final + epsilon / 2 pi f_z) / gamma (column bounds)
``DU``     k = 1..K-1          u(k) - u(k-1) - d+(k) + d-(k) = 0
``SD``     k = K1+1..K-1       (1i) |s(k) - s(k-1)| <= sdot_max Ts
``LAND``   k = K1+1..K-1       s(k) - (1 - c Ts) s(k-1) >= -r Ts (exponential landing, with
                               ``landing_rate_per_s`` c > 0; at the least slip rate r,
                               ``landing_min_rate_per_s``, near zero)
``SDD``    k = K1+1..K-1       (1i) |s(k) - 2 s(k-1) + s(k-2)| <= sddot_max Ts^2, the
                               slip before K1 on the line from 1 at contact to s_init at K1
                               (with ``slip_limits_from_switch=False`` from K1+2, LP slips
                               only)
=========  ==================  ======================================================

where v is the predicted pressure p (``LowLevelConfig.piston_input = "pressure"``, the
default) or the command u (``"command"``). With ``LowLevelConfig.cap_pressure_before_switch``
(default) the pressures from the contact sample K1-N up to K1 are also bounded by p1 (a
time-varying (1l)) and ramp linearly from the contact sample up to p1 (rows ``PB``:
p(k) - (1 - lam) p(K1-N) = lam p1): after contact the pressure builds up to p1. The column
bounds carry (1e) z(K1-N) = z_final, (1f) p(K1) = p1, (1j) 0 <= s <= 1, (1k) the command
bounds and (1l) the pressure and position bounds. The cost is (1a): 1 on every slip, beta
on every d+ and d-, and ``switch_jerk_weight`` on the slack of the elastic acceleration row
at K1+1.

The matrix pattern depends only on ``K1``, the configuration and the model orders; its
values are an affine function of the parameter vector ``theta = [1, f1, b1, f2, b2, fs,
bs, gamma]`` (every entry is ``mult * theta[src]``), so a new engagement only recomputes
``values = mult * theta[src]`` and the right-hand sides. :class:`LPStructure` holds the
pattern, :class:`LPInstance` one set of numbers, :func:`solve_highs_cold` is the floor
(a fresh HiGHS solve, presolve on, dual simplex) and :class:`WarmHighsPool` keeps one HiGHS
model per ``K1`` that is re-solved from its previous basis.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

if TYPE_CHECKING:  # pragma: no cover
    from ilc.optimizer import LowLevelConfig

INF = math.inf

#: Candidate statuses shared by every path.
OPTIMAL = "optimal"
INFEASIBLE = "infeasible"
TIME_LIMIT = "time_limit"
SOLVER_ERROR = "solver_error"
INACCURATE = "inaccurate"


@dataclass(frozen=True)
class PhaseModel:
    """A validated discrete-time output-error model, plain numbers.

    ``F(q) (y(k) - y_offset) = B(q) (u(k - nk) - u_offset)`` with
    ``B = b[0] + b[1] q^-1 + ...`` and ``F = 1 + f[0] q^-1 + ... + f[nf-1] q^-nf``.
    """

    b: np.ndarray
    f: np.ndarray
    nk: int
    u_offset: float
    y_offset: float

    @property
    def orders(self) -> tuple[int, int, int]:
        """``(nb, nf, nk)``."""
        return (self.b.size, self.f.size, self.nk)


@dataclass(frozen=True)
class LPData:
    """The numbers of one low-level problem (everything that changes between engagements).

    Attributes
    ----------
    filling, slip_pressure, slip : PhaseModel
        Filling-phase pressure model (command -> bar), slip-phase pressure model
        (command -> bar) and slip model (command -> normalised slip).
    gamma : float
        Piston model gain, normalised travel per command unit.
    p1_bar : float
        Pressure required at the phase switch, bar (1f).
    s_init : float
        Slip held for the fictitious slips before ``K1`` (dimensionless).
    u_past, p_past : ndarray
        Commands and pressures before k = 0, chronological (last element is k = -1);
        older samples than given repeat the first element.
    piston_offset : float
        Offset v0 of the piston model's input, in its units (bar for the pressure-driven
        model): ``z(k+1) = a z(k) + (1 - a) gamma (v(k) - v0)``. 0 is the paper's model.
    p_contact_max_bar : float
        Upper bound of the predicted pressure at the contact sample K1-N, bar (``inf``:
        none); the ramp to p1 starts there.
    """

    filling: PhaseModel
    slip_pressure: PhaseModel
    slip: PhaseModel
    gamma: float
    p1_bar: float
    s_init: float
    u_past: np.ndarray
    p_past: np.ndarray
    piston_offset: float = 0.0
    p_contact_max_bar: float = math.inf

    @property
    def orders(self) -> tuple[tuple[int, int, int], ...]:
        """Orders of the three models; part of the key of every compiled problem."""
        return (self.filling.orders, self.slip_pressure.orders, self.slip.orders)

    def theta(self) -> np.ndarray:
        """The parameter vector ``[1, f1, b1, f2, b2, fs, bs, gamma]``."""
        parts = [np.ones(1)]
        for m in (self.filling, self.slip_pressure, self.slip):
            parts += [m.f, m.b]
        parts.append(np.array([self.gamma]))
        return np.concatenate(parts)


def pre_switch_slip(s_init: float, n_contact: int, samples_before: int = 1) -> float:
    """Slip assumed ``samples_before`` samples before the switch K1.

    The slip is not optimized before K1; from contact (K1 - N, slip 1) to the switch (slip
    ``s_init``, the s1* of the learning law) it is taken as a straight line, so the slip
    rate entering the slip phase is ``(1 - s_init) / (N Ts)``. These are the slip model's
    past outputs (the estimator sees the measured slips before the switch, the same
    convention) and the slip before K1 in the acceleration row of (1i) at K1 + 1,
    ``|s(K1+1) - 2 s(K1) + s(K1-1)| <= sddot_max Ts^2``, which limits the jerk across the
    switch. (A row on s(K1) itself would pin the model's own prediction at the switch, which
    the command can no longer change, and make the LP infeasible for small model errors.)
    """
    j = min(max(int(samples_before), 0), max(int(n_contact), 1))
    return s_init + (1.0 - s_init) * j / max(int(n_contact), 1)


def _past(values: np.ndarray, m: int) -> float:
    """Value at time ``m < 0`` of a chronological past array (padded with its first value)."""
    n = values.size
    return float(values[max(n + m, 0)])


@dataclass
class LPStructure:
    """Sparsity pattern, index maps and constant bounds of the LP for one ``K1``.

    Build with :meth:`build`; numbers for an engagement come from :meth:`instance`.
    """

    k1: int
    k2: int
    n_contact: int
    orders: tuple[tuple[int, int, int], ...]
    n_col: int
    n_row: int
    indptr: np.ndarray
    indices: np.ndarray
    val_src: np.ndarray
    val_mult: np.ndarray
    cost: np.ndarray
    col_lower: np.ndarray
    col_upper: np.ndarray
    row_lower_const: np.ndarray
    row_upper_const: np.ndarray
    offsets: dict[str, int]
    blocks: dict[str, tuple[int, int]]
    p1_col: int
    theta_size: int
    slip_limits_from_switch: bool = False
    """The acceleration row of (1i) at K1 + 1 uses :func:`pre_switch_slip`."""
    approach_cols: tuple[int, int] = (0, 0)
    """Pressure columns ``[lo, hi)`` of the approach before contact: (1d) extended, the
    piston model's speed at most epsilon there, i.e. p <= hold_factor / gamma."""
    hold_factor: float = 1.0
    contact_col: int = -1
    """Pressure column of the contact sample K1-N."""
    piston_a: float = 0.0
    """Discrete pole of the piston model."""
    piston_w: float = 0.0
    """Pole of the piston model, rad/s."""
    p_cap_cols: tuple[int, int] = (0, 0)
    """Columns ``[lo, hi)`` of the pressures capped at p1 before the switch (empty: none)."""
    _integrality: np.ndarray | None = field(default=None, repr=False)

    @property
    def integrality(self) -> np.ndarray:
        """All columns continuous (HiGHS's ``kContinuous`` = 0)."""
        if self._integrality is None or self._integrality.size != self.n_col:
            self._integrality = np.zeros(self.n_col, dtype=np.int32)
        return self._integrality

    @property
    def horizon(self) -> int:
        """Number of samples ``K = K1 + K2*``."""
        return self.k1 + self.k2

    @property
    def nnz(self) -> int:
        """Number of structural non-zeros of ``A``."""
        return int(self.indices.size)

    @classmethod
    def build(
        cls, k1: int, cfg: LowLevelConfig, orders: tuple[tuple[int, int, int], ...]
    ) -> LPStructure:
        """Assemble the pattern for filling duration ``k1`` (samples)."""
        k2 = int(cfg.k2_star)
        n_k = k1 + k2
        m_c = k1 - int(cfg.n_contact)  # sample of (1d, 1e)
        if m_c < 1:
            raise ValueError(f"k1={k1} leaves no samples before contact (n_contact)")
        (nb1, nf1, nk1), (nb2, nf2, nk2), (nbs, nfs, nks) = orders
        # theta layout
        t_f1 = 1
        t_b1 = t_f1 + nf1
        t_f2 = t_b1 + nb1
        t_b2 = t_f2 + nf2
        t_fs = t_b2 + nb2
        t_bs = t_fs + nfs
        t_g = t_bs + nbs
        theta_size = t_g + 1
        # column layout
        cu = 0
        cp = n_k
        cs = 2 * n_k
        cz = cs + k2
        cdp = cz + m_c + 1
        cdm = cdp + n_k - 1
        csw = cdm + n_k - 1  # slack of the jerk limit across the switch (one column)
        soft_switch = bool(cfg.slip_limits_from_switch)
        n_col = csw + (1 if soft_switch else 0)

        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        srcs: list[np.ndarray] = []
        mults: list[np.ndarray] = []

        def add(r, c, src, mult) -> None:
            r = np.asarray(r, dtype=np.int64)
            rows.append(r)
            cols.append(np.broadcast_to(np.asarray(c, dtype=np.int64), r.shape))
            srcs.append(np.broadcast_to(np.asarray(src, dtype=np.int64), r.shape))
            mults.append(np.broadcast_to(np.asarray(mult, dtype=float), r.shape))

        blocks: dict[str, tuple[int, int]] = {}
        row0 = 0

        def model_block(name, k_lo, k_hi, out_col, out_first, nb, nf, nk, t_f, t_b) -> None:
            """Rows k_lo..k_hi-1 of F(q) y = B(q) u; outputs before out_first are constants."""
            nonlocal row0
            ks = np.arange(k_lo, k_hi)
            r = row0 + ks - k_lo
            add(r, out_col + ks - out_first, 0, 1.0)
            for i in range(nf):
                sel = ks - 1 - i >= out_first
                add(r[sel], out_col + ks[sel] - 1 - i - out_first, t_f + i, 1.0)
            for j in range(nb):
                sel = ks - nk - j >= 0
                add(r[sel], cu + ks[sel] - nk - j, t_b + j, -1.0)
            blocks[name] = (row0, row0 + ks.size)
            row0 += ks.size

        model_block("P1", 0, k1, cp, 0, nb1, nf1, nk1, t_f1, t_b1)
        model_block("P2", k1, n_k, cp, 0, nb2, nf2, nk2, t_f2, t_b2)
        model_block("S", k1, n_k, cs, k1, nbs, nfs, nks, t_fs, t_bs)

        a = math.exp(-2.0 * math.pi * cfg.piston_pole_hz * cfg.sample_time_s)
        w = 2.0 * math.pi * cfg.piston_pole_hz
        c_drive = cp if cfg.piston_input == "pressure" else cu  # what moves the piston model
        ms = np.arange(m_c)
        r = row0 + ms
        add(r, cz + ms + 1, 0, 1.0)
        add(r, cz + ms, 0, -a)
        add(r, c_drive + ms, t_g, -(1.0 - a))
        blocks["Z"] = (row0, row0 + m_c)
        row0 += m_c
        add([row0], c_drive + m_c, t_g, w)
        add([row0], cz + m_c, 0, -w)
        blocks["ZD"] = (row0, row0 + 1)
        row0 += 1

        ks = np.arange(1, n_k)
        r = row0 + ks - 1
        add(r, cu + ks, 0, 1.0)
        add(r, cu + ks - 1, 0, -1.0)
        add(r, cdp + ks - 1, 0, -1.0)
        add(r, cdm + ks - 1, 0, 1.0)
        blocks["DU"] = (row0, row0 + ks.size)
        row0 += ks.size

        if cfg.cap_pressure_before_switch:
            # from contact to the switch the pressure ramps linearly up to p1:
            # p(k) - (1 - lam_k) p(K1-N) = lam_k p1, lam_k = (k - (K1-N)) / N (see instance())
            ks = np.arange(m_c + 1, k1)
            lam = (ks - m_c) / float(k1 - m_c)
            r = row0 + ks - (m_c + 1)
            add(r, cp + ks, 0, 1.0)
            add(r, np.full(ks.size, cp + m_c), 0, -(1.0 - lam))
            blocks["PB"] = (row0, row0 + ks.size)
            row0 += ks.size

        # (1i): from K1 + 1 (K1 + 2) on only LP slips appear; with slip_limits_from_switch
        # the acceleration row at K1 + 1 uses the constant slip before K1 (see instance())
        first = k1 + 1
        ks = np.arange(first, n_k)
        r = row0 + ks - first
        add(r, cs + ks - k1, 0, 1.0)
        sel = ks - 1 >= k1
        add(r[sel], cs + ks[sel] - 1 - k1, 0, -1.0)
        blocks["SD"] = (row0, row0 + ks.size)
        row0 += ks.size

        first = k1 + 1 if cfg.slip_limits_from_switch else k1 + 2
        ks = np.arange(first, n_k)
        r = row0 + ks - first
        add(r, cs + ks - k1, 0, 1.0)
        sel = ks - 1 >= k1
        add(r[sel], cs + ks[sel] - 1 - k1, 0, -2.0)
        sel = ks - 2 >= k1
        add(r[sel], cs + ks[sel] - 2 - k1, 0, 1.0)
        blocks["SDD"] = (row0, row0 + ks.size)
        sdd_rows = ks.size
        if soft_switch:
            # the first acceleration row (K1+1, across the switch) is elastic:
            #   s(K1+1) - 2 s(K1) + c1 - sigma <= a   (this row)   and
            #   s(K1+1) - 2 s(K1) + c1 + sigma >= -a  (row "SW"), sigma >= 0 priced in (1a)
            add([row0], csw, 0, -1.0)
            add([row0 + ks.size], cs + 1, 0, 1.0)
            add([row0 + ks.size], cs, 0, -2.0)
            add([row0 + ks.size], csw, 0, 1.0)
            blocks["SW"] = (row0 + ks.size, row0 + ks.size + 1)
            row0 += 1
        row0 += sdd_rows
        if cfg.landing_rate_per_s > 0:
            # exponential landing: the slip falls at most landing_rate * s per second,
            # s(k) - (1 - c Ts) s(k-1) >= 0, so a slip error near zero leaves a small slip rate
            ks = np.arange(k1 + 1, n_k)
            r = row0 + ks - (k1 + 1)
            add(r, cs + ks - k1, 0, 1.0)
            add(r, cs + ks - 1 - k1, 0, -(1.0 - cfg.landing_rate_per_s * cfg.sample_time_s))
            blocks["LAND"] = (row0, row0 + ks.size)
            row0 += ks.size
        n_row = row0

        row = np.concatenate(rows)
        col = np.concatenate(cols)
        src = np.concatenate(srcs)
        mult = np.concatenate(mults)
        order = np.lexsort((row, col))  # column-major: CSC order
        row, col, src, mult = row[order], col[order], src[order], mult[order]
        key = col * n_row + row
        if np.any(np.diff(key) == 0):  # pragma: no cover - a construction bug
            raise RuntimeError("duplicate matrix entry in the LP pattern")
        indptr = np.zeros(n_col + 1, dtype=np.int32)
        np.add.at(indptr, col + 1, 1)
        indptr = np.cumsum(indptr).astype(np.int32)

        cost = np.zeros(n_col)
        cost[cs : cs + k2] = 1.0
        cost[cdp:csw] = cfg.beta
        if soft_switch:
            cost[csw] = cfg.switch_jerk_weight

        col_lower = np.full(n_col, -INF)
        col_upper = np.full(n_col, INF)
        col_lower[cu : cu + n_k] = cfg.u_lb
        col_upper[cu : cu + n_k] = cfg.u_ub
        if cfg.u_fill_max is not None:  # the fill pulse's own bound, before contact
            col_upper[cu : cu + m_c] = min(cfg.u_fill_max, cfg.u_ub)
        col_lower[cp + nk1 : cp + n_k] = cfg.p_lb_bar
        col_upper[cp + nk1 : cp + n_k] = cfg.p_ub_bar
        col_lower[cs : cs + k2] = 0.0
        col_upper[cs : cs + k2] = 1.0
        col_lower[cz] = col_upper[cz] = 0.0
        # (1l) on the position; with an input offset the model may dip below 0 while the
        # pressure is below it (the real piston rests on its stop): bounded at -z_final
        col_lower[cz + 1 : cz + m_c] = -cfg.z_final if cfg.piston_offset_allowed else 0.0
        col_upper[cz + 1 : cz + m_c] = cfg.z_final
        col_lower[cz + m_c] = col_upper[cz + m_c] = cfg.z_final
        col_lower[cdp:n_col] = 0.0  # d+, d- and the switch slack are >= 0

        row_lower = np.zeros(n_row)
        row_upper = np.zeros(n_row)
        lo, hi = blocks["ZD"]
        row_lower[lo:hi] = -INF
        row_upper[lo:hi] = cfg.epsilon_per_s
        lo, hi = blocks["SD"]
        row_lower[lo:hi] = -cfg.sdot_max_per_s * cfg.sample_time_s
        row_upper[lo:hi] = cfg.sdot_max_per_s * cfg.sample_time_s
        lo, hi = blocks["SDD"]
        row_lower[lo:hi] = -cfg.sddot_max_per_s2 * cfg.sample_time_s**2
        row_upper[lo:hi] = cfg.sddot_max_per_s2 * cfg.sample_time_s**2
        if "LAND" in blocks:
            lo2, hi2 = blocks["LAND"]
            row_lower[lo2:hi2] = -cfg.landing_min_rate_per_s * cfg.sample_time_s
            row_upper[lo2:hi2] = INF
        if soft_switch:
            row_lower[lo] = -INF
            lo, hi = blocks["SW"]
            row_lower[lo:hi] = -cfg.sddot_max_per_s2 * cfg.sample_time_s**2
            row_upper[lo:hi] = INF

        return cls(
            k1=k1,
            k2=k2,
            n_contact=int(cfg.n_contact),
            orders=orders,
            n_col=n_col,
            n_row=n_row,
            indptr=indptr,
            indices=row.astype(np.int32),
            val_src=src,
            val_mult=mult,
            cost=cost,
            col_lower=col_lower,
            col_upper=col_upper,
            row_lower_const=row_lower,
            row_upper_const=row_upper,
            offsets={"u": cu, "p": cp, "s": cs, "z": cz, "dp": cdp, "dm": cdm, "sw": csw},
            blocks=blocks,
            p1_col=cp + k1,
            approach_cols=((cp + max(m_c - int(cfg.approach_samples), nk1), cp + m_c)
                           if cfg.piston_input == "pressure" else (0, 0)),
            hold_factor=cfg.z_final + cfg.epsilon_per_s / w,
            piston_a=a,
            piston_w=w,
            contact_col=cp + m_c,
            slip_limits_from_switch=bool(cfg.slip_limits_from_switch),
            p_cap_cols=(cp + m_c, cp + k1) if cfg.cap_pressure_before_switch else (0, 0),
            theta_size=theta_size,
        )

    def model_rhs(self, data: LPData) -> dict[str, np.ndarray]:
        """Right-hand sides of the three model blocks: offsets and the known past."""
        k1, n_k = self.k1, self.horizon
        out: dict[str, np.ndarray] = {}
        specs = (
            ("P1", data.filling, 0, k1, 0, "p"),
            ("P2", data.slip_pressure, k1, n_k, 0, "p"),
            ("S", data.slip, k1, n_k, k1, "s"),
        )
        for name, m, k_lo, k_hi, out_first, kind in specs:
            ks = np.arange(k_lo, k_hi)
            rhs = np.full(ks.size, m.y_offset * (1.0 + m.f.sum()) - m.u_offset * m.b.sum())
            for i, fi in enumerate(m.f):
                lag = ks - 1 - i
                for idx in np.flatnonzero(lag < out_first):
                    if kind == "s":
                        past = pre_switch_slip(data.s_init, self.n_contact, k1 - int(lag[idx]))
                    else:
                        past = _past(data.p_past, int(lag[idx]))
                    rhs[idx] -= fi * past
            for j, bj in enumerate(m.b):
                lag = ks - m.nk - j
                for idx in np.flatnonzero(lag < 0):
                    rhs[idx] += bj * _past(data.u_past, int(lag[idx]))
            out[name] = rhs
        return out

    def instance(self, data: LPData) -> LPInstance:
        """The LP's numbers for one engagement's models, gamma, p1 and past."""
        if data.orders != self.orders:
            raise ValueError(f"model orders {data.orders} do not match the structure's")
        theta = data.theta()
        values = self.val_mult * theta[self.val_src]
        row_lower = self.row_lower_const.copy()
        row_upper = self.row_upper_const.copy()
        for name, rhs in self.model_rhs(data).items():
            lo, hi = self.blocks[name]
            row_lower[lo:hi] = rhs
            row_upper[lo:hi] = rhs
        if self.slip_limits_from_switch:
            # slips before K1: the straight line from 1 at contact (K1 - N) to s_init at K1
            c1 = pre_switch_slip(data.s_init, self.n_contact)
            lo, _ = self.blocks["SDD"]
            row_upper[lo] -= c1
            lo, _ = self.blocks["SW"]
            row_lower[lo] -= c1
        v0 = float(data.piston_offset)
        if v0 != 0.0:  # the piston model's input offset: z(k+1) - a z(k) - g v(k) = -g v0
            lo, hi = self.blocks["Z"]
            row_lower[lo:hi] = row_upper[lo:hi] = -(1.0 - self.piston_a) * data.gamma * v0
            lo, _ = self.blocks["ZD"]
            row_upper[lo] += self.piston_w * data.gamma * v0
        col_lower = self.col_lower.copy()
        col_upper = self.col_upper.copy()
        col_lower[self.p1_col] = col_upper[self.p1_col] = data.p1_bar
        lo, hi = self.approach_cols
        if hi > lo:  # approach: 2 pi f (gamma (p - v0) - z) <= eps with z <= z_final
            col_upper[lo:hi] = np.minimum(col_upper[lo:hi],
                                          self.hold_factor / data.gamma + v0)
        if math.isfinite(data.p_contact_max_bar):  # the pressure the plates are met with
            c = self.contact_col
            col_upper[c] = min(col_upper[c], data.p_contact_max_bar)
        lo, hi = self.p_cap_cols
        if hi > lo:  # from contact to the switch the pressure builds up to p1, not beyond
            col_upper[lo:hi] = np.minimum(col_upper[lo:hi], data.p1_bar)
            lo, hi = self.blocks["PB"]
            lam = np.arange(1, hi - lo + 1) / float(self.n_contact)
            row_lower[lo:hi] = row_upper[lo:hi] = lam * data.p1_bar
        return LPInstance(self, values, row_lower, row_upper, col_lower, col_upper)


@dataclass
class LPInstance:
    """One LP: a structure plus this engagement's matrix values, row and column bounds."""

    structure: LPStructure
    values: np.ndarray
    row_lower: np.ndarray
    row_upper: np.ndarray
    col_lower: np.ndarray
    col_upper: np.ndarray

    def matrix(self) -> sp.csc_matrix:
        """``A`` as a scipy CSC matrix."""
        st = self.structure
        return sp.csc_matrix(
            (self.values, st.indices, st.indptr), shape=(st.n_row, st.n_col)
        )

    def max_violation(self, x: np.ndarray) -> float:
        """Largest violation of any row or column bound by the point ``x`` (their units)."""
        ax = self.matrix() @ x
        viol = max(
            float(np.max(self.row_lower - ax, initial=0.0)),
            float(np.max(ax - self.row_upper, initial=0.0)),
            float(np.max(self.col_lower - x, initial=0.0)),
            float(np.max(x - self.col_upper, initial=0.0)),
        )
        return viol if np.isfinite(viol) else INF

    def objective(self, x: np.ndarray) -> float:
        """The cost (1a) of the point ``x``."""
        return float(self.structure.cost @ x)

    def pass_to(self, highs) -> None:
        """Load this instance into a ``highspy.Highs`` (replaces its model, drops its basis).

        The array overload of ``passModel`` is used: setting the fields of a ``HighsLp``
        one by one converts element-wise and costs ~10x more at this size.
        """
        st = self.structure
        status = highs.passModel(
            st.n_col, st.n_row, st.nnz, 1, 1, 0.0,  # column-wise matrix, minimise, no offset
            st.cost, self.col_lower, self.col_upper, self.row_lower, self.row_upper,
            st.indptr, st.indices, self.values, st.integrality,
        )
        if status.name == "kError":
            raise RuntimeError("HiGHS refused the LP (passModel returned kError)")

    def standard_x(self, u, p, s, z, sigma: float | None = None) -> np.ndarray:
        """Pack trajectories into this LP's column vector (d+ and d- from the increments;
        the switch slack, if the LP has one, from ``sigma`` or else the smallest feasible)."""
        du = np.diff(np.asarray(u, dtype=float))
        parts = [u, p, s, z, np.maximum(du, 0.0), np.maximum(-du, 0.0)]
        st = self.structure
        if st.slip_limits_from_switch:
            if sigma is None:
                lo, _ = st.blocks["SDD"]
                lo2, _ = st.blocks["SW"]
                s = np.asarray(s, dtype=float)
                x = s[1] - 2.0 * s[0]
                sigma = max(x - self.row_upper[lo], self.row_lower[lo2] - x, 0.0)
            parts.append(np.array([float(sigma)]))
        return np.concatenate(parts).astype(float)


@dataclass
class LPOutcome:
    """What one LP solve returned.

    Attributes
    ----------
    status : str
        ``"optimal"``, ``"infeasible"``, ``"time_limit"``, ``"solver_error"`` or
        ``"inaccurate"``.
    x : ndarray or None
        The standard-form solution (optimal only).
    objective : float
        Cost (1a) at ``x``, NaN if none.
    time_s : float
        Wall time of the solve, s.
    iterations : int
        Solver iterations (simplex or interior point), -1 if unknown.
    message : str
        Detail for a non-optimal status.
    """

    status: str
    x: np.ndarray | None = None
    objective: float = math.nan
    time_s: float = 0.0
    iterations: int = -1
    message: str = ""


_HIGHS_STATUS: dict[str, str] = {
    "kOptimal": OPTIMAL,
    "kInfeasible": INFEASIBLE,
    # The LP's cost is bounded below by 0 (s >= 0, d >= 0), so this can only be infeasible.
    "kUnboundedOrInfeasible": INFEASIBLE,
    "kTimeLimit": TIME_LIMIT,
}


_BANNER_SHOWN = False


def new_highs():
    """A ``highspy.Highs`` instance, without the banner HiGHS prints on stdout.

    HiGHS writes its copyright line from C++ the first time an instance is created in a
    process, before any option can switch logging off; it would corrupt the CLI's output.
    The first construction therefore runs with the process's stdout file descriptor
    pointed at ``/dev/null``.
    """
    import os
    import sys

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


def _highs_options(h, time_limit_s: float, presolve: bool) -> None:
    h.setOptionValue("output_flag", False)
    h.setOptionValue("solver", "simplex")
    h.setOptionValue("simplex_strategy", 1)  # dual simplex
    h.setOptionValue("presolve", "on" if presolve else "off")
    h.setOptionValue("time_limit", float(time_limit_s))


def _highs_outcome(h, inst: LPInstance, t0: float) -> LPOutcome:
    name = h.getModelStatus().name
    info = h.getInfo()
    status = _HIGHS_STATUS.get(name, SOLVER_ERROR)
    out = LPOutcome(status=status, iterations=int(info.simplex_iteration_count))
    if status == OPTIMAL:
        x = np.asarray(h.getSolution().col_value, dtype=float)
        out.x = x
        out.objective = float(info.objective_function_value)
    elif status == SOLVER_ERROR:
        out.message = f"HiGHS model status {name}"
    out.time_s = time.perf_counter() - t0
    return out


def solve_highs_cold(inst: LPInstance, time_limit_s: float = 10.0, highs=None) -> LPOutcome:
    """Solve one LP with HiGHS from scratch: presolve on, dual simplex, no basis.

    Parameters
    ----------
    inst : LPInstance
        The LP.
    time_limit_s : float
        HiGHS time limit, s.
    highs : highspy.Highs, optional
        An instance to reuse (its model and basis are replaced, so the solve is cold).
    """
    t0 = time.perf_counter()
    h = highs if highs is not None else new_highs()
    for presolve in (True, False):  # presolve off if postsolve fails (see WarmHighsPool)
        _highs_options(h, time_limit_s, presolve=presolve)
        inst.pass_to(h)
        try:
            h.run()
        except Exception as exc:  # noqa: BLE001 - report any solver failure as a status
            return LPOutcome(SOLVER_ERROR, time_s=time.perf_counter() - t0, message=str(exc))
        out = _highs_outcome(h, inst, t0)
        if out.status != SOLVER_ERROR:
            break
    return out


@dataclass
class _WarmSlot:
    highs: object
    basis: object | None = None
    n_solves: int = 0


@dataclass
class WarmHighsPool:
    """One persistent HiGHS model per ``K1``, re-solved from its previous basis.

    Between engagements the models, p1 and gamma change a little: the matrix values, the
    row bounds (right-hand sides) and the column bounds are replaced in place and the dual
    simplex restarts from the basis the same ``K1`` ended with last time (HiGHS skips
    presolve when it has a valid basis). The first solve of a ``K1`` is cold (presolve on).

    Attributes
    ----------
    time_limit_s : float
        HiGHS time limit per LP, s.
    """

    time_limit_s: float = 10.0
    slots: dict[tuple, _WarmSlot] = field(default_factory=dict)

    def clear(self) -> None:
        """Forget every model and basis."""
        self.slots.clear()

    def solve(self, inst: LPInstance) -> LPOutcome:
        """Solve ``inst`` on the persistent model of its ``K1`` (cold the first time)."""
        t0 = time.perf_counter()
        st = inst.structure
        key = (st.k1, st.k2, st.n_contact, st.orders, st.n_col, st.n_row)
        slot = self.slots.get(key)
        if slot is None:
            slot = _WarmSlot(new_highs())
            _highs_options(slot.highs, self.time_limit_s, presolve=True)
            self.slots[key] = slot
        h = slot.highs
        inst.pass_to(h)
        warm = slot.basis is not None
        if warm:
            h.setBasis(slot.basis)
        try:
            h.run()
        except Exception as exc:  # noqa: BLE001
            slot.basis = None
            return LPOutcome(SOLVER_ERROR, time_s=time.perf_counter() - t0, message=str(exc))
        out = _highs_outcome(h, inst, t0)
        if out.status == SOLVER_ERROR:
            # HiGHS can fail on these ill-conditioned LPs (near-integrating slip models): a
            # restart from an old basis, or presolve followed by a postsolve that leaves
            # the original LP infeasible, end with the model status kNotset. Solve the LP
            # again from scratch on a fresh instance with presolve off.
            slot.highs = new_highs()
            _highs_options(slot.highs, self.time_limit_s, presolve=False)
            h = slot.highs
            inst.pass_to(h)
            try:
                h.run()
            except Exception as exc:  # noqa: BLE001
                slot.basis = None
                return LPOutcome(SOLVER_ERROR, time_s=time.perf_counter() - t0,
                                 message=str(exc))
            out = _highs_outcome(h, inst, t0)
        basis = h.getBasis()
        slot.basis = basis if (basis.valid and out.status in (OPTIMAL, INFEASIBLE)) else None
        slot.n_solves += 1
        out.time_s = time.perf_counter() - t0
        return out
