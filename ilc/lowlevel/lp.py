"""The low-level LP written once: validated inputs, the sparse standard form, answer checks.

One candidate filling duration ``K1`` gives one linear program

    minimise  c' x   subject to   row_lower <= A x <= row_upper,  col_lower <= x <= col_upper

with the columns ``x = [u(0..K-1), p(0..K-1), s(K1..K-1), z(0..K1-N), d+(1..K-1),
d-(1..K-1) (, sigma)]``: command, pressure, slip, piston position, the positive and negative
parts of the command increments, and the slack of the elastic switch row
(:class:`~ilc.lowlevel.spec.SwitchJerk`). The named row blocks, in order:

=========  ==================  ======================================================
block      rows                meaning
=========  ==================  ======================================================
``P1``     k = 0..K1-1         (1b, 1c) filling-phase pressure model, I/O form
``P2``     k = K1..K-1         (1g, 1h) slip-phase pressure model; its past p and u are
                               the same variables as phase 1 (the state carried over)
``S``      k = K1..K-1         (1h) slip model; slips before K1 on the line from 1 at
                               contact (K1-N) to ``s_init`` at K1 (:func:`pre_switch_slip`)
``Z``      k = 0..K1-N-1       piston model z(k+1) - a z(k) - (1 - a) gamma v(k) = 0
``ZD``     1 row               (1d) 2 pi f_z (gamma v(K1-N) - z(K1-N)) <= epsilon
``DU``     k = 1..K-1          u(k) - u(k-1) - d+(k) + d-(k) = 0
``PB``     k = K1-N+1..K1-1    pressure ramp to p1 (:class:`~ilc.lowlevel.spec.PressureRamp`)
``SD``     k = K1+1..K-1       (1i) |s(k) - s(k-1)| <= sdot_max Ts
``SDD``    k = K1+1..K-1       (1i) |s(k) - 2 s(k-1) + s(k-2)| <= sddot_max Ts^2 (from
                               K1+2 without :class:`~ilc.lowlevel.spec.SwitchJerk`)
``SW``     1 row               lower side of the elastic row at K1+1 (SwitchJerk)
``LAND``   k = K1+1..K-1       s(k) - (1 - c Ts) s(k-1) >= 0 (Landing)
=========  ==================  ======================================================

v is the predicted pressure (:class:`~ilc.lowlevel.spec.PressureDrivenPiston`) or the command.
Column bounds carry (1e) z(K1-N) = z_final, (1f) p(K1) = p1, (1j) 0 <= s <= 1 with the
slip at the end of the horizon at most ``s_end_max`` (K2* synchronises), (1k), (1l),
and the bound of the approach before contact. The cost is (1a): 1 on every slip, beta on
every d+ and d-, the switch weight on sigma.

The inputs are validated first (:func:`ilc.lowlevel.inputs.make_lp_data`). The pattern
depends only on K1, the specification and the model orders; the values are
``mult * theta[src]`` of the parameter vector ``theta = [1, f1, b1, f2, b2, fs, bs, gamma]``,
so a new engagement recomputes values and bounds only (:meth:`LPStructure.instance`). Every
back end solves the same :class:`LPInstance`, and every answer is checked by
:meth:`LPInstance.max_violation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ilc.lowlevel.inputs import LPData
from ilc.lowlevel.spec import LPSpec

INF = math.inf

# statuses of one LP (shared by every back end)
OPTIMAL = "optimal"
INFEASIBLE = "infeasible"
TIME_LIMIT = "time_limit"
SOLVER_ERROR = "solver_error"
INACCURATE = "inaccurate"


def pre_switch_slip(s_init: float, n_contact: int, samples_before: int = 1) -> float:
    """Slip taken ``samples_before`` samples before the switch K1.

    The slip is not optimised before K1: from contact (K1 - N, slip 1) to the switch (slip
    ``s_init``) it is a straight line. These are the slip model's past outputs and the slip
    before K1 in the elastic acceleration row at K1 + 1 (the estimator sees the measured
    slips before the switch, the same convention).
    """
    n = max(int(n_contact), 1)
    j = min(max(int(samples_before), 0), n)
    return s_init + (1.0 - s_init) * j / n


def _past(values: np.ndarray, m: int) -> float:
    """Value at time ``m < 0`` of a chronological past array (padded with its first value)."""
    return float(values[max(values.size + m, 0)])


@dataclass
class LPStructure:
    """Sparsity pattern, index maps and constant bounds of the LP for one ``K1``.

    Build with :meth:`build`; the numbers of an engagement come from :meth:`instance`.
    ``offsets`` gives the first column of each variable block, ``blocks`` the row range of
    each named row block.
    """

    spec: LPSpec
    k1: int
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
    theta_size: int
    approach_cols: tuple[int, int] = (0, 0)
    """Pressure columns ``[lo, hi)`` of the approach before contact (pressure-driven piston)."""
    _integrality: np.ndarray | None = field(default=None, repr=False)
    _entry_cols: np.ndarray | None = field(default=None, repr=False)
    _free_pivots: list[tuple[int, int, int]] | None = field(default=None, repr=False)

    @property
    def k2(self) -> int:
        """Slip-phase horizon K2*, samples."""
        return self.spec.k2_star

    @property
    def n_contact(self) -> int:
        """N, samples."""
        return self.spec.n_contact

    @property
    def horizon(self) -> int:
        """Number of samples ``K = K1 + K2*``."""
        return self.k1 + self.k2

    @property
    def contact_index(self) -> int:
        """The contact sample K1 - N."""
        return self.k1 - self.n_contact

    @property
    def nnz(self) -> int:
        """Number of structural non-zeros of ``A``."""
        return int(self.indices.size)

    @property
    def entry_cols(self) -> np.ndarray:
        """Column of every stored entry of ``A`` (CSC order)."""
        if self._entry_cols is None:
            self._entry_cols = np.repeat(np.arange(self.n_col), np.diff(self.indptr))
        return self._entry_cols

    @property
    def free_pivots(self) -> list[tuple[int, int, int]]:
        """``(column, row, entry)`` for each free column that has a row holding it alone
        (:meth:`LPInstance.proves_infeasible` cancels its multiple through that row)."""
        if self._free_pivots is None:
            row_nnz = np.bincount(self.indices, minlength=self.n_row)
            free = np.flatnonzero(~np.isfinite(self.col_lower) & ~np.isfinite(self.col_upper))
            piv = []
            for j in free:
                for e in range(int(self.indptr[j]), int(self.indptr[j + 1])):
                    r = int(self.indices[e])
                    if row_nnz[r] == 1:
                        piv.append((int(j), r, e))
                        break
            self._free_pivots = piv
        return self._free_pivots

    @property
    def integrality(self) -> np.ndarray:
        """All columns continuous (HiGHS's ``kContinuous`` = 0)."""
        if self._integrality is None or self._integrality.size != self.n_col:
            self._integrality = np.zeros(self.n_col, dtype=np.int32)
        return self._integrality

    @classmethod
    def build(cls, k1: int, spec: LPSpec, orders: tuple[tuple[int, int, int], ...]
              ) -> LPStructure:
        """Assemble the pattern for the filling duration ``k1`` (samples)."""
        k2 = int(spec.k2_star)
        n_k = k1 + k2
        m_c = k1 - int(spec.n_contact)  # sample of (1d, 1e)
        if m_c < 1:
            raise ValueError(f"k1={k1} leaves no samples before contact (n_contact)")
        (nb1, nf1, nk1), (nb2, nf2, nk2), (nbs, nfs, nks) = orders
        # theta layout: [1, f1, b1, f2, b2, fs, bs, gamma]
        t_f1 = 1
        t_b1 = t_f1 + nf1
        t_f2 = t_b1 + nb1
        t_b2 = t_f2 + nf2
        t_fs = t_b2 + nb2
        t_bs = t_fs + nfs
        t_g = t_bs + nbs
        # column layout
        cu, cp, cs = 0, n_k, 2 * n_k
        cz = cs + k2
        cdp = cz + m_c + 1
        cdm = cdp + n_k - 1
        csw = cdm + n_k - 1
        soft_switch = spec.switch_jerk is not None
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

        def block(name: str, n: int) -> int:
            nonlocal row0
            start = row0
            blocks[name] = (start, start + n)
            row0 += n
            return start

        def model_block(name, k_lo, k_hi, out_col, out_first, nb, nf, nk, t_f, t_b) -> None:
            """Rows k_lo..k_hi-1 of F(q) y = B(q) u; outputs before out_first are constants."""
            ks = np.arange(k_lo, k_hi)
            r = block(name, ks.size) + ks - k_lo
            add(r, out_col + ks - out_first, 0, 1.0)
            for i in range(nf):
                sel = ks - 1 - i >= out_first
                add(r[sel], out_col + ks[sel] - 1 - i - out_first, t_f + i, 1.0)
            for j in range(nb):
                sel = ks - nk - j >= 0
                add(r[sel], cu + ks[sel] - nk - j, t_b + j, -1.0)

        model_block("P1", 0, k1, cp, 0, nb1, nf1, nk1, t_f1, t_b1)
        model_block("P2", k1, n_k, cp, 0, nb2, nf2, nk2, t_f2, t_b2)
        model_block("S", k1, n_k, cs, k1, nbs, nfs, nks, t_fs, t_bs)

        a, w = spec.piston_a, spec.piston_w_rad_s
        c_drive = cp if spec.pressure_piston is not None else cu  # what moves the piston
        ms = np.arange(m_c)
        r = block("Z", m_c) + ms
        add(r, cz + ms + 1, 0, 1.0)
        add(r, cz + ms, 0, -a)
        add(r, c_drive + ms, t_g, -(1.0 - a))
        r0 = block("ZD", 1)
        add([r0], c_drive + m_c, t_g, w)
        add([r0], cz + m_c, 0, -w)

        ks = np.arange(1, n_k)
        r = block("DU", ks.size) + ks - 1
        add(r, cu + ks, 0, 1.0)
        add(r, cu + ks - 1, 0, -1.0)
        add(r, cdp + ks - 1, 0, -1.0)
        add(r, cdm + ks - 1, 0, 1.0)

        if spec.pressure_ramp is not None:
            # p(k) - (1 - lam_k) p(K1-N) = lam_k p1, lam_k = (k - (K1-N)) / N
            ks = np.arange(m_c + 1, k1)
            lam = (ks - m_c) / float(k1 - m_c)
            r = block("PB", ks.size) + ks - (m_c + 1)
            add(r, cp + ks, 0, 1.0)
            add(r, np.full(ks.size, cp + m_c), 0, -(1.0 - lam))

        ks = np.arange(k1 + 1, n_k)
        r = block("SD", ks.size) + ks - (k1 + 1)
        add(r, cs + ks - k1, 0, 1.0)
        sel = ks - 1 >= k1
        add(r[sel], cs + ks[sel] - 1 - k1, 0, -1.0)

        first = k1 + 1 if soft_switch else k1 + 2
        ks = np.arange(first, n_k)
        start = row0
        r = start + ks - first
        add(r, cs + ks - k1, 0, 1.0)
        sel = ks - 1 >= k1
        add(r[sel], cs + ks[sel] - 1 - k1, 0, -2.0)
        sel = ks - 2 >= k1
        add(r[sel], cs + ks[sel] - 2 - k1, 0, 1.0)
        blocks["SDD"] = (start, start + ks.size)
        if soft_switch:
            # the first acceleration row (K1+1) is elastic:
            #   s(K1+1) - 2 s(K1) + c1 - sigma <= a   (SDD's first row)   and
            #   s(K1+1) - 2 s(K1) + c1 + sigma >= -a  (row SW), sigma >= 0 priced in (1a)
            sw = start + ks.size
            add([start], csw, 0, -1.0)
            add([sw], cs + 1, 0, 1.0)
            add([sw], cs, 0, -2.0)
            add([sw], csw, 0, 1.0)
            blocks["SW"] = (sw, sw + 1)
            row0 += 1
        row0 += ks.size
        if spec.landing is not None:
            c = spec.landing.rate_per_s * spec.sample_time_s
            ks = np.arange(k1 + 1, n_k)
            r = block("LAND", ks.size) + ks - (k1 + 1)
            add(r, cs + ks - k1, 0, 1.0)
            add(r, cs + ks - 1 - k1, 0, -(1.0 - c))
        n_row = row0

        row = np.concatenate(rows)
        col = np.concatenate(cols)
        src = np.concatenate(srcs)
        mult = np.concatenate(mults)
        order = np.lexsort((row, col))  # column-major: CSC order
        row, col, src, mult = row[order], col[order], src[order], mult[order]
        if np.any(np.diff(col * n_row + row) == 0):  # pragma: no cover - a construction bug
            raise RuntimeError("duplicate matrix entry in the LP pattern")
        indptr = np.zeros(n_col + 1, dtype=np.int32)
        np.add.at(indptr, col + 1, 1)
        indptr = np.cumsum(indptr).astype(np.int32)

        cost = np.zeros(n_col)
        cost[cs:cs + k2] = 1.0
        cost[cdp:csw] = spec.beta
        if soft_switch:
            cost[csw] = spec.switch_jerk.weight

        col_lower = np.full(n_col, -INF)
        col_upper = np.full(n_col, INF)
        col_lower[cu:cu + n_k] = spec.u_lb
        col_upper[cu:cu + n_k] = spec.u_ub
        if spec.fill_cap is not None:
            col_upper[cu:cu + m_c] = spec.fill_u_max
        col_lower[cp + nk1:cp + n_k] = spec.p_lb_bar
        col_upper[cp + nk1:cp + n_k] = spec.p_ub_bar
        col_lower[cs:cs + k2] = 0.0
        col_upper[cs:cs + k2] = 1.0
        col_upper[cs + k2 - 1] = spec.s_end_max  # the horizon synchronises
        col_lower[cz] = col_upper[cz] = 0.0
        col_lower[cz + 1:cz + m_c] = 0.0
        col_upper[cz + 1:cz + m_c] = spec.z_final
        col_lower[cz + m_c] = col_upper[cz + m_c] = spec.z_final
        col_lower[cdp:n_col] = 0.0  # d+, d- and the switch slack are >= 0

        row_lower = np.zeros(n_row)
        row_upper = np.zeros(n_row)
        ts = spec.sample_time_s
        lo, hi = blocks["ZD"]
        row_lower[lo:hi] = -INF
        row_upper[lo:hi] = spec.epsilon_per_s
        lo, hi = blocks["SD"]
        row_lower[lo:hi] = -spec.sdot_max_per_s * ts
        row_upper[lo:hi] = spec.sdot_max_per_s * ts
        lo, hi = blocks["SDD"]
        row_lower[lo:hi] = -spec.sddot_max_per_s2 * ts**2
        row_upper[lo:hi] = spec.sddot_max_per_s2 * ts**2
        if spec.landing is not None:
            lo2, hi2 = blocks["LAND"]
            row_lower[lo2:hi2] = 0.0
            row_upper[lo2:hi2] = INF
        if soft_switch:
            row_lower[lo] = -INF
            lo, hi = blocks["SW"]
            row_lower[lo:hi] = -spec.sddot_max_per_s2 * ts**2
            row_upper[lo:hi] = INF

        approach = (0, 0)
        if spec.pressure_piston is not None:
            approach = (cp + max(m_c - spec.pressure_piston.approach_samples, nk1), cp + m_c)
        return cls(
            spec=spec, k1=k1, orders=orders, n_col=n_col, n_row=n_row, indptr=indptr,
            indices=row.astype(np.int32), val_src=src, val_mult=mult, cost=cost,
            col_lower=col_lower, col_upper=col_upper, row_lower_const=row_lower,
            row_upper_const=row_upper,
            offsets={"u": cu, "p": cp, "s": cs, "z": cz, "dp": cdp, "dm": cdm, "sw": csw},
            blocks=blocks, theta_size=t_g + 1, approach_cols=approach)

    def map_from(self, other: LPStructure) -> tuple[np.ndarray, np.ndarray]:
        """Which column and row of ``other`` (the same LP for another K1) each column and
        row of this structure corresponds to (-1: none), for a warm start across K1.

        The fill is aligned at k = 0 (a longer fill repeats the last fill sample), the rest
        (contact, ramp, slip phase) at the switch: sample k here is sample k - (K1 - K1')
        there from the contact on. Needs the same specification and model orders.
        """
        if other.spec != self.spec or other.orders != self.orders:
            raise ValueError("map_from needs the same LP specification and model orders")
        d = self.k1 - other.k1
        n_c = self.n_contact
        mc_new, mc_old = self.k1 - n_c, other.k1 - n_c
        k = np.arange(self.horizon)
        m = np.where(k >= mc_new, k - d, np.minimum(k, mc_old - 1))
        m = np.where((m >= 0) & (m < other.horizon), m, -1)
        on, oo = self.offsets, other.offsets
        col = np.full(self.n_col, -1, dtype=np.int64)
        ok = m >= 0
        col[on["u"] + k[ok]] = oo["u"] + m[ok]
        col[on["p"] + k[ok]] = oo["p"] + m[ok]
        inc = ok & (k >= 1) & (m >= 1)  # d+(k), d-(k) for k = 1..K-1
        col[on["dp"] + k[inc] - 1] = oo["dp"] + m[inc] - 1
        col[on["dm"] + k[inc] - 1] = oo["dm"] + m[inc] - 1
        col[on["s"]:on["s"] + self.k2] = oo["s"] + np.arange(self.k2)
        kz = np.arange(mc_new + 1)
        col[on["z"] + kz] = oo["z"] + np.where(kz == mc_new, mc_old, np.minimum(kz, mc_old - 1))
        if self.n_col > on["sw"]:
            col[on["sw"]] = oo["sw"]
        row = np.full(self.n_row, -1, dtype=np.int64)
        for name, (lo, hi) in self.blocks.items():
            olo, ohi = other.blocks[name]
            i = np.arange(hi - lo)
            if name == "P1":
                src = np.where(m[i] < other.k1, m[i], -1)
            elif name == "Z":
                src = np.minimum(i, mc_old - 1)
            elif name == "DU":  # rows k = 1..K-1
                src = np.where(m[i + 1] >= 1, m[i + 1] - 1, -1)
            else:  # blocks aligned at the switch or of fixed size
                src = i
            good = (src >= 0) & (src < ohi - olo)
            row[lo + i[good]] = olo + src[good]
        return col, row

    def model_rhs(self, data: LPData) -> dict[str, np.ndarray]:
        """Right-hand sides of the three model blocks: offsets and the known past."""
        k1, n_k = self.k1, self.horizon
        out: dict[str, np.ndarray] = {}
        specs = (("P1", data.filling, 0, k1, 0, "p"), ("P2", data.slip_pressure, k1, n_k, 0, "p"),
                 ("S", data.slip, k1, n_k, k1, "s"))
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
        spec = self.spec
        theta = data.theta()
        values = self.val_mult * theta[self.val_src]
        row_lower = self.row_lower_const.copy()
        row_upper = self.row_upper_const.copy()
        for name, rhs in self.model_rhs(data).items():
            lo, hi = self.blocks[name]
            row_lower[lo:hi] = rhs
            row_upper[lo:hi] = rhs
        if spec.switch_jerk is not None:  # slips before K1 on the line from contact to s_init
            c1 = pre_switch_slip(data.s_init, self.n_contact)
            row_upper[self.blocks["SDD"][0]] -= c1
            row_lower[self.blocks["SW"][0]] -= c1
        col_lower = self.col_lower.copy()
        col_upper = self.col_upper.copy()
        p1_col = self.offsets["p"] + self.k1
        col_lower[p1_col] = col_upper[p1_col] = data.p1_bar
        lo, hi = self.approach_cols
        if hi > lo:  # approach: 2 pi f (gamma p - z) <= eps with z <= z_final
            col_upper[lo:hi] = np.minimum(col_upper[lo:hi], spec.holding_factor / data.gamma)
        if math.isfinite(data.p_contact_max_bar):  # the pressure the plates are met with
            c = self.offsets["p"] + self.contact_index
            col_upper[c] = min(col_upper[c], data.p_contact_max_bar)
        if spec.pressure_ramp is not None:  # contact to switch: up to p1, not beyond
            lo, hi = self.offsets["p"] + self.contact_index, p1_col
            col_upper[lo:hi] = np.minimum(col_upper[lo:hi], data.p1_bar)
            lo, hi = self.blocks["PB"]
            lam = np.arange(1, hi - lo + 1) / float(self.n_contact)
            row_lower[lo:hi] = row_upper[lo:hi] = lam * data.p1_bar
        return LPInstance(self, values, row_lower, row_upper, col_lower, col_upper, theta)


@dataclass
class LPInstance:
    """One LP: a structure plus this engagement's matrix values, row and column bounds.

    ``values = structure.val_mult * theta[structure.val_src]`` (CSC order of the pattern).
    """

    structure: LPStructure
    values: np.ndarray
    row_lower: np.ndarray
    row_upper: np.ndarray
    col_lower: np.ndarray
    col_upper: np.ndarray
    theta: np.ndarray

    def matrix(self) -> sp.csc_matrix:
        """``A`` as a scipy CSC matrix."""
        st = self.structure
        return sp.csc_matrix((self.values, st.indices, st.indptr), shape=(st.n_row, st.n_col))

    def product(self, x: np.ndarray) -> np.ndarray:
        """``A x`` (row units), without building a sparse matrix."""
        st = self.structure
        return np.bincount(st.indices, weights=self.values * x[st.entry_cols],
                           minlength=st.n_row)

    def max_violation(self, x: np.ndarray) -> float:
        """Largest violation of any row or column bound by the point ``x`` (their units)."""
        ax = self.product(np.asarray(x, dtype=float))
        viol = max(float(np.max(self.row_lower - ax, initial=0.0)),
                   float(np.max(ax - self.row_upper, initial=0.0)),
                   float(np.max(self.col_lower - x, initial=0.0)),
                   float(np.max(x - self.col_upper, initial=0.0)))
        return viol if np.isfinite(viol) else INF

    def objective(self, x: np.ndarray) -> float:
        """The cost (1a) of the point ``x``."""
        return float(self.structure.cost @ x)

    def proves_infeasible(self, ray: np.ndarray, rel_tol: float = 1e-6) -> bool:
        """Whether the row multipliers ``ray`` (or their negative) certify that this LP has
        no solution (Farkas' lemma).

        For every x within the column bounds, ``ray' A x`` is at most ``sup = sum_j (c_j >
        0 ? c_j ub_j : c_j lb_j)`` with ``c = A' ray``; every row value within the row
        bounds gives ``ray' r`` at least ``inf = sum_i (ray_i > 0 ? ray_i lo_i : ray_i
        up_i)``. If ``sup < inf`` no x meets both: the LP is infeasible, whatever solver
        would say. The gap must exceed ``rel_tol`` of the terms' size (a borderline LP a
        solver might call feasible within its tolerance is not called infeasible here);
        an infinite bound where its multiplier is not negligible proves nothing. A ray
        from an earlier LP of the same structure often still proves the next one
        infeasible, at the cost of one product with ``A``.
        """
        st = self.structure
        y0 = np.asarray(ray, dtype=float)
        if y0.shape != (st.n_row,) or not np.all(np.isfinite(y0)):
            return False
        for y in (y0.copy(), -y0):
            c = np.bincount(st.entry_cols, weights=self.values * y[st.indices],
                            minlength=st.n_col)
            # a free column (the pressures before the model's delay, fixed by the past
            # through a row of their own) whose multiple moved with the data: take it out
            # through that row, which holds nothing else
            for j, r, e in st.free_pivots:
                y[r] -= c[j] / self.values[e]
                c[j] = 0.0
            scale = max(float(np.max(np.abs(c), initial=0.0)),
                        float(np.max(np.abs(y), initial=0.0)), 1e-300)
            c = np.where(np.abs(c) <= 1e-12 * scale, 0.0, c)
            yy = np.where(np.abs(y) <= 1e-12 * scale, 0.0, y)
            with np.errstate(invalid="ignore"):
                col = np.where(c > 0, c * self.col_upper, np.where(c < 0, c * self.col_lower,
                                                                    0.0))
                row = np.where(yy > 0, yy * self.row_lower,
                               np.where(yy < 0, yy * self.row_upper, 0.0))
            if not (np.all(np.isfinite(col)) and np.all(np.isfinite(row))):
                continue
            sup, inf = float(col.sum()), float(row.sum())
            size = float(np.abs(col).sum() + np.abs(row).sum())
            if inf - sup > rel_tol * max(size, 1.0):
                return True
        return False


@dataclass
class LPOutcome:
    """What one solve of one LP returned (any back end).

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
        Solver iterations, -1 if unknown.
    message : str
        Detail for a non-optimal status.
    """

    status: str
    x: np.ndarray | None = None
    objective: float = math.nan
    time_s: float = 0.0
    iterations: int = -1
    message: str = ""
