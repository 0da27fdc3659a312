"""Hysteresis characterisation of a proportional pressure-reducing valve on a bench.

The two experiments and the fits of the pressure-hysteresis paper, section 3.3-3.4
(*Pressure control method of an electro-hydraulic actuated clutch considering hysteresis*):

* **Experiment 1** (:func:`run_experiment_1`): triangular currents from 0 A to peaks falling
  in 100 mA steps from 1200 to 400 mA and back to 0 A. Every ascent starts from 0 A and so
  runs on the ascending main loop; the descents from peaks below the top are inner
  *descending* curves that start at a pressure **maximum** ``p_x``.
* **Experiment 2** (:func:`run_experiment_2`): peak held at 1200 mA, the minimum rising in
  100 mA steps from 0 A. Every descent from the top runs on the descending main loop; the
  ascents from the rising minima are inner *ascending* curves that start at a pressure
  **minimum** ``p_y``.
* **EOL table** (:class:`MainLoopFit`): 4th-order polynomials ``p = s(c)`` (ascending) and
  ``p = t(c)`` (descending) of the main loops, current ``c`` in A, pressure in bar, like the
  paper's eqs. (7)-(8), with their monotone inverses.
* **Factor tables** (:class:`FactorTable`): the hysteresis-curve coefficient ``f`` of
  eq. (9), ``h = s f + t (1 - f)``, solved point by point on every inner curve,
  ``f = (p - t(c)) / (s(c) - t(c))``, and tabulated against the extremum the curve started
  from and the pressure distance travelled from it (Figs. 7 and 8 of the paper).

Everything is computed from what the bench's sensors report (``engagement.measurement``:
the current driver's feedback and the pressure transducer) and from the command this
module itself sent; nothing here reads simulator ground truth. Any object with the
:class:`plant.interface.Bench` protocol will do.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from scipy.ndimage import uniform_filter1d

from plant.interface import Bench, Engagement, declared_command_range

log = logging.getLogger("identification")

EXPERIMENT_1_PEAKS_A = tuple(round(1.2 - 0.1 * k, 3) for k in range(9))
"""Peaks of experiment 1: 1200, 1100, ..., 400 mA."""

EXPERIMENT_2_MINIMA_A = tuple(round(0.1 * k, 3) for k in range(9))
"""Minima of experiment 2 (peak held at 1200 mA): 0, 100, ..., 800 mA."""


# --------------------------------------------------------------------------------------
# experiments
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Sweep:
    """One monotone piece of a triangle: sample indices ``[start, stop)`` and its direction.

    Attributes
    ----------
    start, stop : int
        Sample range of the sweep in the engagement.
    direction : int
        +1 for a rising current, -1 for a falling one.
    from_current_a, to_current_a : float
        Commanded current at the start and the end, A.
    role : str
        What the piece is for in the quick characterisation
        (:func:`identification.hysteresis_quick.run_quick_experiment`; ``"up"`` and ``"down"``:
        the main loops; ``"dip"``, ``"bump"`` and their ``"_back"``: the excursions);
        empty for the triangles of experiments 1 and 2.
    """

    start: int
    stop: int
    direction: int
    from_current_a: float
    to_current_a: float
    role: str = ""


@dataclass(frozen=True)
class HysteresisExperiment:
    """The raw data of one experiment: the command, what the sensors saw, the sweeps.

    Attributes
    ----------
    name : str
        ``"experiment 1"`` or ``"experiment 2"``.
    t : ndarray
        Sample times, s.
    command_a : ndarray
        Commanded current, A (one value per sample).
    current_a : ndarray
        Measured current (driver feedback), A.
    pressure_bar : ndarray
        Measured pressure, bar.
    current_smooth_a, pressure_smooth_bar : ndarray
        The same, smoothed by a centred moving average (no phase lag), A and bar.
    sweeps : tuple of Sweep
        The rising and falling pieces, in time order.
    rate_a_per_s : float
        Current slew rate of the triangles, A/s.
    """

    name: str
    t: np.ndarray
    command_a: np.ndarray
    current_a: np.ndarray
    pressure_bar: np.ndarray
    current_smooth_a: np.ndarray
    pressure_smooth_bar: np.ndarray
    sweeps: tuple[Sweep, ...]
    rate_a_per_s: float


def triangle_command(vertices_a: list[float], rate_a_per_s: float, sample_time_s: float,
                     dwell_s: float = 0.5) -> tuple[np.ndarray, tuple[Sweep, ...]]:
    """A piecewise-linear current through ``vertices_a`` at a constant slew rate.

    Parameters
    ----------
    vertices_a : list of float
        Currents to visit in order, A; consecutive vertices must differ.
    rate_a_per_s : float
        Slew rate, A/s (> 0).
    sample_time_s : float
        Sample time of the command, s.
    dwell_s : float
        Time held at the first vertex before the first sweep, s.

    Returns
    -------
    command : ndarray
        The current, A, one value per sample.
    sweeps : tuple of Sweep
        The monotone pieces.
    """
    if not rate_a_per_s > 0 or not math.isfinite(rate_a_per_s):
        raise ValueError(f"rate_a_per_s must be a positive number, got {rate_a_per_s!r}")
    if not (sample_time_s > 0 and math.isfinite(sample_time_s)):
        raise ValueError(f"sample_time_s must be a positive number, got {sample_time_s!r}")
    if not (dwell_s >= 0 and math.isfinite(dwell_s)):
        raise ValueError(f"dwell_s must be a number >= 0, got {dwell_s!r}")
    if len(vertices_a) < 2:
        raise ValueError("a triangle command needs at least two vertices")
    if not all(math.isfinite(v) for v in vertices_a):
        raise ValueError(f"the vertices must be finite currents, got {list(vertices_a)!r}")
    span_s = dwell_s + sum(abs(b - a) for a, b in zip(vertices_a[:-1], vertices_a[1:],
                                                         strict=True)) / rate_a_per_s
    if span_s / sample_time_s > MAX_TEST_SAMPLES:
        raise ValueError(f"the test would last {span_s:g} s ({span_s / sample_time_s:.3g} "
                         f"samples, more than {MAX_TEST_SAMPLES:.0e}): a faster rate_a_per_s?")
    parts = [np.full(max(int(round(dwell_s / sample_time_s)), 1), float(vertices_a[0]))]
    sweeps = []
    pos = parts[0].size
    for a, b in zip(vertices_a[:-1], vertices_a[1:], strict=True):
        if a == b:
            raise ValueError(f"consecutive vertices must differ, got {a} twice")
        n = max(int(round(abs(b - a) / rate_a_per_s / sample_time_s)), 2)
        seg = np.linspace(a, b, n + 1)[1:]
        parts.append(seg)
        sweeps.append(Sweep(pos, pos + n, 1 if b > a else -1, float(a), float(b)))
        pos += n
    return np.concatenate(parts), tuple(sweeps)


MAX_TEST_SAMPLES = 1e7
"""Most samples of one valve test (about 3 h at 1 ms; the slowest default test lasts
minutes)."""


def check_test_currents(bench: Bench, currents_a: Any, name: str = "valve test") -> None:
    """``ValueError`` where a valve test's currents are not finite, are negative, or leave
    the bench's declared current range (:func:`plant.interface.declared_command_range`):
    no test command may leave what the actuator accepts."""
    vals = [float(v) for v in currents_a]
    if not all(math.isfinite(v) and v >= 0 for v in vals):
        raise ValueError(f"{name}: the test currents must be finite and >= 0 A, got {vals!r}")
    rng = declared_command_range(bench, "current")
    if rng is not None and (min(vals) < rng[0] or max(vals) > rng[1]):
        raise ValueError(f"{name}: the test currents {min(vals):g}..{max(vals):g} A leave the "
                         f"bench's current range {rng[0]:g}..{rng[1]:g} A")


def _engage(bench: Bench, command: np.ndarray, sample_time_s: float) -> Engagement:
    """One current-commanded engagement of a valve test; only its measured current and
    pressure are read.

    A bench may offer ``engage_valve(command, command_sample_time)``, an engagement of which
    only the valve side is simulated, with the measured current and pressure of ``engage``
    (:meth:`plant.bench.SimulatedBench.engage_valve`); it is used where there is one.
    """
    fast = getattr(bench, "engage_valve", None)
    if callable(fast):
        return fast(command, sample_time_s)
    return bench.engage(command, sample_time_s, kind="current")


def _measure(bench: Bench, name: str, cmd: np.ndarray, sweeps: tuple[Sweep, ...] | list[Sweep],
             rate_a_per_s: float, smoothing_s: float) -> HysteresisExperiment:
    """Engage ``cmd`` (A) and keep the measured current and pressure, raw and smoothed."""
    if not (smoothing_s >= 0 and math.isfinite(smoothing_s)):
        raise ValueError(f"smoothing_s must be a number >= 0, got {smoothing_s!r}")
    check_test_currents(bench, (float(np.min(cmd)), float(np.max(cmd))), name)
    ts = float(bench.sample_time)
    m = _engage(bench, cmd, ts).measurement
    n = min(m.t.size, cmd.size)
    cur = np.asarray(m.current_a[:n], dtype=float)
    p = np.asarray(m.pressure_bar[:n], dtype=float)
    if not (np.all(np.isfinite(cur)) and np.all(np.isfinite(p))):
        raise ValueError(f"{name}: the bench returned non-finite current or pressure samples")
    w = max(int(round(smoothing_s / ts)) | 1, 1)
    return HysteresisExperiment(
        name=name, t=np.asarray(m.t[:n]), command_a=cmd[:n], current_a=cur, pressure_bar=p,
        current_smooth_a=uniform_filter1d(cur, w, mode="nearest"),
        pressure_smooth_bar=uniform_filter1d(p, w, mode="nearest"),
        sweeps=tuple(s for s in sweeps if s.stop <= n), rate_a_per_s=rate_a_per_s)


def _run(bench: Bench, name: str, vertices: list[float], rate_a_per_s: float,
         smoothing_s: float) -> HysteresisExperiment:
    cmd, sweeps = triangle_command(vertices, rate_a_per_s, float(bench.sample_time))
    return _measure(bench, name, cmd, sweeps, rate_a_per_s, smoothing_s)


def run_experiment_1(bench: Bench, *, peaks_a: tuple[float, ...] = EXPERIMENT_1_PEAKS_A,
                     rate_a_per_s: float = 0.02, smoothing_s: float = 0.1
                     ) -> HysteresisExperiment:
    """Experiment 1: triangles 0 -> peak -> 0 A with the peaks falling (maxima of pressure).

    Parameters
    ----------
    bench : Bench
        Any bench; one ``kind="current"`` engagement is run.
    peaks_a : tuple of float
        Peak currents in order, A (default 1.2, 1.1, ..., 0.4 A).
    rate_a_per_s : float
        Slew rate of the triangles, A/s. Slow enough to be quasi-static: at 0.05 A/s the
        line's lag adds about 0.01 bar to the apparent hysteresis of the simulated valve.
    smoothing_s : float
        Width of the centred moving average applied to the measured signals, s.
    """
    if not peaks_a:
        raise ValueError("peaks_a is empty")
    vertices = [0.0]
    for pk in peaks_a:
        vertices += [float(pk), 0.0]
    return _run(bench, "experiment 1", vertices, rate_a_per_s, smoothing_s)


def run_experiment_2(bench: Bench, *, minima_a: tuple[float, ...] = EXPERIMENT_2_MINIMA_A,
                     peak_a: float = 1.2, rate_a_per_s: float = 0.02,
                     smoothing_s: float = 0.1) -> HysteresisExperiment:
    """Experiment 2: peak held at ``peak_a``, minima rising (minima of pressure).

    The current rises from 0 A to the peak, then alternates falling to each minimum in turn
    and rising back to the peak, and finally falls to 0 A.

    Parameters
    ----------
    bench : Bench
        Any bench; one ``kind="current"`` engagement is run.
    minima_a : tuple of float
        Minimum currents in order, A (default 0, 0.1, ..., 0.8 A), each below ``peak_a``.
    peak_a : float
        The held peak, A.
    rate_a_per_s, smoothing_s : float
        As for :func:`run_experiment_1`.
    """
    if not minima_a:
        raise ValueError("minima_a is empty")
    if any(m >= peak_a for m in minima_a):
        raise ValueError(f"every minimum must lie below peak_a={peak_a}")
    vertices = [0.0, float(peak_a)]
    for mn in minima_a:
        vertices += [float(mn), float(peak_a)]
    vertices.append(0.0)
    return _run(bench, "experiment 2", vertices, rate_a_per_s, smoothing_s)


# --------------------------------------------------------------------------------------
# EOL table: main-loop fits
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MainLoopFit:
    """Polynomial fit ``p = poly(c)`` of one main-loop branch, and its monotone inverse.

    Attributes
    ----------
    branch : str
        ``"ascending"`` (the paper's ``s``) or ``"descending"`` (``t``).
    coefficients : tuple of float
        Polynomial coefficients, highest power first (``numpy.polyval`` order); current in A,
        pressure in bar.
    current_range_a : tuple of float
        Currents the fit was made over, A; outside it the fit is clamped.
    rms_error_bar, max_abs_error_bar : float
        Residuals of the fit on the (smoothed) measured data, bar.
    n_points : int
        Number of samples fitted.
    """

    branch: str
    coefficients: tuple[float, ...]
    current_range_a: tuple[float, float]
    rms_error_bar: float
    max_abs_error_bar: float
    n_points: int

    @cached_property
    def _grid(self) -> tuple[np.ndarray, np.ndarray]:
        """Dense (current, pressure) table of the fit, made monotone for the inverse."""
        c = np.linspace(*self.current_range_a, 2001)
        return c, np.maximum.accumulate(np.polyval(self.coefficients, c))

    @property
    def pressure_range_bar(self) -> tuple[float, float]:
        """Pressures at the ends of the fitted current range, bar."""
        p = self._grid[1]
        return float(p[0]), float(p[-1])

    def pressure(self, current_a: Any) -> np.ndarray:
        """Branch pressure at ``current_a`` (clamped to the fitted range), bar."""
        c = np.clip(np.asarray(current_a, dtype=float), *self.current_range_a)
        return np.interp(c, *self._grid)

    def current(self, pressure_bar: Any) -> np.ndarray:
        """Inverse: current giving ``pressure_bar`` on this branch (clamped), A."""
        c, p = self._grid
        return np.interp(np.asarray(pressure_bar, dtype=float), p, c)


def fit_main_loop(current_a: np.ndarray, pressure_bar: np.ndarray, branch: str,
                  degree: int = 4, weights: np.ndarray | None = None) -> MainLoopFit:
    """Least-squares polynomial ``p = poly(c)`` of degree ``degree`` through the samples.

    ``weights`` (one per sample, > 0; default all 1) counts each sample that many times,
    in the fit and in its RMS error: a sample of weight 3 stands for three traversals of
    the branch at that current.
    """
    c = np.asarray(current_a, dtype=float)
    p = np.asarray(pressure_bar, dtype=float)
    if c.size < degree + 2:
        raise ValueError(f"{branch} main loop: only {c.size} samples to fit")
    w = np.ones_like(c) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != c.shape or not np.all(w > 0) or not np.all(np.isfinite(w)):
        raise ValueError(f"{branch} main loop: weights must be positive, one per sample")
    coef = np.polynomial.polynomial.Polynomial.fit(c, p, degree,
                                                   w=np.sqrt(w)).convert().coef[::-1]
    res = p - np.polyval(coef, c)
    rms = float(np.sqrt(np.average(res ** 2, weights=w)))
    return MainLoopFit(branch=branch, coefficients=tuple(float(x) for x in coef),
                       current_range_a=(float(c.min()), float(c.max())), rms_error_bar=rms,
                       max_abs_error_bar=float(np.max(np.abs(res))), n_points=int(c.size))


# --------------------------------------------------------------------------------------
# Factor tables
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FactorTable:
    """Hysteresis-curve coefficient ``f`` against the extremum and the distance from it.

    ``f(p, p_ext)`` is tabulated on rows of measured extrema ``extremum_bar`` and columns of
    pressure distance ``distance_bar = |p - p_ext|`` (uniform grid from 0); linear
    interpolation in both, clamped at the edges.

    Attributes
    ----------
    kind : str
        ``"maximum"`` (experiment 1: descending curves from a maximum, Fig. 7) or
        ``"minimum"`` (experiment 2: ascending curves from a minimum, Fig. 8).
    extremum_bar : ndarray, shape (m,)
        Measured pressure extrema the inner curves started from, increasing, bar.
    distance_bar : ndarray, shape (n,)
        Uniform grid of pressure distance from the extremum, bar.
    f : ndarray, shape (m, n)
        Coefficient ``f``; 1 on the ascending main loop, 0 on the descending one.
    """

    kind: str
    extremum_bar: np.ndarray
    distance_bar: np.ndarray
    f: np.ndarray

    def __call__(self, pressure_bar: float, extremum_bar: float) -> float:
        """``f`` for target ``pressure_bar`` on the curve from ``extremum_bar``."""
        d = abs(float(pressure_bar) - float(extremum_bar))
        rows = np.array([np.interp(d, self.distance_bar, r) for r in self.f])
        return float(np.interp(float(extremum_bar), self.extremum_bar, rows))


def _factor_rows(sweeps: list[tuple[np.ndarray, np.ndarray]], kind: str, s: MainLoopFit,
                 t: MainLoopFit, distance_step_bar: float, min_width_bar: float
                 ) -> FactorTable:
    """Tabulate ``f`` of eq. (9) along each inner curve (current, pressure samples)."""
    c_lo = max(s.current_range_a[0], t.current_range_a[0])
    c_hi = min(s.current_range_a[1], t.current_range_a[1])
    p_top = max(s.pressure_range_bar[1], t.pressure_range_bar[1])
    dist = np.arange(0.0, p_top + distance_step_bar, distance_step_bar)
    start = 1.0 if kind == "maximum" else 0.0   # the curve leaves the branch it was on
    end = 0.0 if kind == "maximum" else 1.0     # ... and joins the other one
    ext, rows = [], []
    for c, p in sweeps:
        p_ext = float(p[:50].max() if kind == "maximum" else p[:50].min())
        width = t.pressure(c) - s.pressure(c)
        ok = (c >= c_lo) & (c <= c_hi) & (width > min_width_bar)
        if ok.sum() < 10:
            continue
        f_pts = (p[ok] - t.pressure(c[ok])) / (s.pressure(c[ok]) - t.pressure(c[ok]))
        d_pts = np.abs(p[ok] - p_ext)
        # bin means on the distance grid, then fill the empty bins by interpolation
        idx = np.clip(np.rint(d_pts / distance_step_bar).astype(int), 0, dist.size - 1)
        sums = np.bincount(idx, weights=f_pts, minlength=dist.size)
        counts = np.bincount(idx, minlength=dist.size)
        have = counts > 0
        row = np.full(dist.size, np.nan)
        row[have] = sums[have] / counts[have]
        row[0] = start
        have[0] = True
        d_max = float(d_pts.max())
        row = np.interp(dist, dist[have], row[have])
        row[dist > d_max] = end if d_max < distance_step_bar else row[dist <= d_max][-1]
        ext.append(p_ext)
        rows.append(np.clip(row, -0.5, 1.5))
    if not rows:
        raise ValueError(f"no inner curve from a {kind} could be tabulated")
    order = np.argsort(ext)
    return FactorTable(kind=kind, extremum_bar=np.asarray(ext)[order], distance_bar=dist,
                       f=np.asarray(rows)[order])


# --------------------------------------------------------------------------------------
# step landings (an extension: experiment 3)
# --------------------------------------------------------------------------------------
LANDING_STEP_SIZES_BAR = (0.25, 0.5, 1.0, 2.0, 4.0)
"""Step sizes of experiment 3, bar."""


@dataclass(frozen=True)
class LandingTable:
    """Where the valve comes to rest after a fast current step: ``f`` of eq. (9).

    The Factor tables describe quasi-static sweeps. After a *fast* step the spool
    overshoots and comes to rest on the other friction edge, a little beyond or short of
    the main loop; this table holds the measured ``f`` after steps up (``f_up``, near 0:
    the descending loop) and down (``f_down``, near 1), against the step size.

    Attributes
    ----------
    sizes_bar : ndarray
        Step sizes, increasing, bar.
    f_up, f_down : ndarray
        Mean ``f`` after steps up and down of each size.
    f_up_std, f_down_std : ndarray
        Their scatter over the repeats.
    """

    sizes_bar: np.ndarray
    f_up: np.ndarray
    f_down: np.ndarray
    f_up_std: np.ndarray
    f_down_std: np.ndarray

    def __call__(self, step_bar: float) -> float:
        """``f`` after a step of ``step_bar`` (signed: > 0 up), clamped to the sizes."""
        table = self.f_up if step_bar > 0 else self.f_down
        return float(np.interp(abs(step_bar), self.sizes_bar, table))


def run_experiment_3(bench: Bench, ascending: MainLoopFit, descending: MainLoopFit, *,
                     sizes_bar: tuple[float, ...] = LANDING_STEP_SIZES_BAR,
                     low_bar: float = 4.0, high_bar: float = 12.0, hold_s: float = 0.3,
                     window_s: float = 0.1, max_steps: int | None = None
                     ) -> tuple[LandingTable, HysteresisExperiment]:
    """Experiment 3: staircases of fast current steps, up and down, for each step size.

    For each size the current steps (in one sample) through the pressures ``low_bar``,
    ``low_bar + size``, ... up to ``high_bar`` (at most ``max_steps`` steps up, where
    given, and at least 2) and back down, each level held ``hold_s``; the currents are the
    mean of the two main-loop inverses. The landing
    ``f = (p - t(c)) / (s(c) - t(c))`` is taken from the means of the measured current and
    pressure over the last ``window_s`` of every hold (the first step of each staircase
    direction is skipped: the state before it is not known).

    Returns
    -------
    table : LandingTable
    data : HysteresisExperiment
        The raw data (``sweeps`` hold the step holds, direction = step sign).
    """
    ts = float(bench.sample_time)
    n_hold = max(int(round(hold_s / ts)), 2)
    n_win = min(max(int(round(window_s / ts)), 1), n_hold)
    parts = [np.full(int(round(1.0 / ts)), 0.5 * (float(ascending.current(low_bar))
                                                   + float(descending.current(low_bar))))]
    holds: list[tuple[int, int, float]] = []   # (start, direction, size)
    pos = parts[0].size
    for size in sizes_bar:
        n_up = max(int(np.floor((high_bar - low_bar) / size + 1e-9)), 1)
        if max_steps is not None:
            n_up = min(n_up, max(int(max_steps), 2))
        levels = [low_bar + k * size for k in range(n_up + 1)]
        levels = levels + levels[-2::-1]
        for k, lv in enumerate(levels):
            c = 0.5 * (float(ascending.current(lv)) + float(descending.current(lv)))
            parts.append(np.full(n_hold, c))
            if k > 1 and k != n_up + 1:  # skip the first step of each direction
                holds.append((pos, 1 if k <= n_up else -1, float(size)))
            pos += n_hold
    cmd = np.concatenate(parts)
    e = _engage(bench, cmd, ts)
    m = e.measurement
    cur = np.asarray(m.current_a, dtype=float)
    p = np.asarray(m.pressure_bar, dtype=float)
    up: dict[float, list[float]] = {s: [] for s in sizes_bar}
    down: dict[float, list[float]] = {s: [] for s in sizes_bar}
    sweeps = []
    for start, direction, size in holds:
        sl = slice(start + n_hold - n_win, start + n_hold)
        c_m, p_m = float(cur[sl].mean()), float(p[sl].mean())
        width = float(descending.pressure(c_m) - ascending.pressure(c_m))
        if width <= 0:
            continue
        f = float((p_m - descending.pressure(c_m)) / -width)
        (up if direction > 0 else down)[size].append(f)
        sweeps.append(Sweep(start, start + n_hold, direction, c_m, c_m))
    sizes = np.array([s for s in sizes_bar if up[s] and down[s]], dtype=float)
    if sizes.size == 0:
        raise ValueError("experiment 3: no step landing could be measured")
    order = np.argsort(sizes)
    sizes = sizes[order]
    table = LandingTable(
        sizes_bar=sizes, f_up=np.array([np.mean(up[s]) for s in sizes]),
        f_down=np.array([np.mean(down[s]) for s in sizes]),
        f_up_std=np.array([np.std(up[s]) for s in sizes]),
        f_down_std=np.array([np.std(down[s]) for s in sizes]))
    data = HysteresisExperiment(
        name="experiment 3", t=np.asarray(m.t), command_a=cmd[:cur.size], current_a=cur,
        pressure_bar=p, current_smooth_a=cur, pressure_smooth_bar=p, sweeps=tuple(sweeps),
        rate_a_per_s=math.inf)
    return table, data


# --------------------------------------------------------------------------------------
# the characterisation
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ValveCharacterisation:
    """EOL table, Factor tables and the raw data of a valve characterisation.

    Attributes
    ----------
    ascending, descending : MainLoopFit
        Main-loop fits ``s`` and ``t`` (current in A -> pressure in bar) and inverses.
    factor_maxima : FactorTable
        ``f`` on descending curves from pressure maxima (experiment 1).
    factor_minima : FactorTable
        ``f`` on ascending curves from pressure minima (experiment 2).
    dead_zone_current_a : float
        Current at which the pressure first rises above ``dead_zone_threshold_bar`` on the
        ascending main loop, A.
    hysteresis_width_bar : float
        Median of ``t(c) - s(c)`` over the main loops between 4 and 16 bar, bar.
    hysteresis_max_bar : float
        Largest ``t(c) - s(c)`` between 4 and 16 bar, bar.
    fit_rms_4_16_bar : tuple of float
        RMS residuals of the ascending and descending fits on their main-loop samples
        between 4 and 16 bar (above the clutch's fill region), bar.
    kiss_pressure_bar : float
        Pressure just after the jump of the ascending main loop where the clutch piston
        lands on the plates (the fill flow stops), bar; NaN where no such jump is seen.
        Below it the chamber is soft (the piston strokes) and the line pressure droops
        with the flow.
    current_max_a : float
        Largest current used, A.
    pressure_max_bar : float
        Largest measured (smoothed) pressure, bar.
    experiment_1, experiment_2 : HysteresisExperiment or None
        Raw data (None for tables read back by :func:`characterisation_from_arrays`).
    landing : LandingTable or None
        Step landings (experiment 3), when measured.
    experiment_3 : HysteresisExperiment or None
        Its raw data.
    """

    ascending: MainLoopFit
    descending: MainLoopFit
    factor_maxima: FactorTable
    factor_minima: FactorTable
    dead_zone_current_a: float
    hysteresis_width_bar: float
    hysteresis_max_bar: float
    fit_rms_4_16_bar: tuple[float, float]
    kiss_pressure_bar: float
    current_max_a: float
    pressure_max_bar: float
    experiment_1: HysteresisExperiment | None = field(repr=False)
    experiment_2: HysteresisExperiment | None = field(repr=False)
    landing: LandingTable | None = None
    experiment_3: HysteresisExperiment | None = field(default=None, repr=False)

    def mean_current(self, pressure_bar: Any) -> np.ndarray:
        """Nominal static inverse: mean of the two main-loop currents for a pressure, A."""
        return 0.5 * (self.ascending.current(pressure_bar)
                      + self.descending.current(pressure_bar))

    def summary(self) -> dict[str, Any]:
        """The characterisation figures as a JSON-ready dict (units in the keys)."""
        def fit(m: MainLoopFit) -> dict[str, Any]:
            return {"coefficients_bar_per_a_power": list(m.coefficients),
                    "current_range_a": list(m.current_range_a),
                    "rms_error_bar": m.rms_error_bar, "max_abs_error_bar": m.max_abs_error_bar}

        return {"dead_zone_current_a": self.dead_zone_current_a,
                "kiss_pressure_bar": self.kiss_pressure_bar,
                "fit_rms_4_16_bar": {"ascending": self.fit_rms_4_16_bar[0],
                                     "descending": self.fit_rms_4_16_bar[1]},
                "hysteresis_width_bar": self.hysteresis_width_bar,
                "hysteresis_max_bar": self.hysteresis_max_bar,
                "pressure_max_bar": self.pressure_max_bar,
                "ascending_fit": fit(self.ascending), "descending_fit": fit(self.descending),
                "maxima_bar": self.factor_maxima.extremum_bar.tolist(),
                "minima_bar": self.factor_minima.extremum_bar.tolist(),
                "landing": None if self.landing is None else {
                    "sizes_bar": self.landing.sizes_bar.tolist(),
                    "f_up": self.landing.f_up.tolist(), "f_down": self.landing.f_down.tolist()}}


def _sweep_data(x: HysteresisExperiment, sw: Sweep) -> tuple[np.ndarray, np.ndarray]:
    return x.current_smooth_a[sw.start:sw.stop], x.pressure_smooth_bar[sw.start:sw.stop]


def characterise_valve(bench: Bench, *, degree: int = 4, rate_a_per_s: float = 0.02,
                       peaks_a: tuple[float, ...] = EXPERIMENT_1_PEAKS_A,
                       minima_a: tuple[float, ...] = EXPERIMENT_2_MINIMA_A,
                       smoothing_s: float = 0.1, fit_min_pressure_bar: float = 0.3,
                       plateau_bar: float = 0.15, dead_zone_threshold_bar: float = 0.1,
                       distance_step_bar: float = 0.01, landing: bool = True
                       ) -> ValveCharacterisation:
    """Run experiments 1 and 2 on ``bench`` and build the EOL and Factor tables.

    Parameters
    ----------
    bench : Bench
        Any bench (``kind="current"`` engagements; only the measurement is read).
    degree : int
        Degree of the main-loop polynomials (4, as eqs. 7-8).
    rate_a_per_s : float
        Slew rate of the triangles, A/s.
    peaks_a, minima_a : tuple of float
        Peaks of experiment 1 and minima of experiment 2, A.
    smoothing_s : float
        Centred moving-average width applied to the measured signals, s.
    fit_min_pressure_bar : float
        Main-loop samples below this pressure (the dead zone) are not fitted, bar.
    plateau_bar : float
        Samples of a main-loop sweep within this distance of the extremum it starts from
        (the flat start after a reversal, where the spool sticks) are not fitted, bar.
    dead_zone_threshold_bar : float
        Pressure that marks the end of the dead zone, bar.
    distance_step_bar : float
        Resolution of the Factor tables in pressure distance, bar.
    landing : bool
        Also run experiment 3 (step landings, :func:`run_experiment_3`).

    Returns
    -------
    ValveCharacterisation
    """
    if degree < 1 or int(degree) != degree:
        raise ValueError(f"degree must be a positive integer, got {degree!r}")
    top = max(max(peaks_a), 1e-9)
    x1 = run_experiment_1(bench, peaks_a=peaks_a, rate_a_per_s=rate_a_per_s,
                          smoothing_s=smoothing_s)
    x2 = run_experiment_2(bench, minima_a=minima_a, peak_a=top, rate_a_per_s=rate_a_per_s,
                          smoothing_s=smoothing_s)

    asc_c, asc_p, des_c, des_p = [], [], [], []
    inner_desc, inner_asc = [], []
    dead_zone, kiss = [], []
    for x in (x1, x2):
        for sw in x.sweeps:
            c, p = _sweep_data(x, sw)
            main_up = sw.direction > 0 and sw.from_current_a <= 1e-9
            main_down = sw.direction < 0 and sw.from_current_a >= top - 1e-9
            if main_up:
                keep = _main_loop_keep(p, 1, fit_min_pressure_bar, plateau_bar)
                asc_c.append(c[keep])
                asc_p.append(p[keep])
                above = np.flatnonzero(p > dead_zone_threshold_bar)
                if above.size:
                    dead_zone.append(float(c[above[0]]))
                kiss.append(_kiss_pressure(c, p))
            elif sw.direction > 0:
                inner_asc.append((c, p))
            if main_down:
                keep = _main_loop_keep(p, -1, fit_min_pressure_bar, plateau_bar)
                des_c.append(c[keep])
                des_p.append(p[keep])
            elif sw.direction < 0:
                inner_desc.append((c, p))
    if not asc_c or not des_c:
        raise ValueError("the experiments did not cover both main-loop branches")
    s = fit_main_loop(np.concatenate(asc_c), np.concatenate(asc_p), "ascending", degree)
    t = fit_main_loop(np.concatenate(des_c), np.concatenate(des_p), "descending", degree)

    band_rms = [_band_rms(fit, np.concatenate(cs), np.concatenate(ps))
                for fit, cs, ps in ((s, asc_c, asc_p), (t, des_c, des_p))]
    min_width = 0.25 * float(np.median(_widths(s, t)))
    f_max = _factor_rows(inner_desc, "maximum", s, t, distance_step_bar, min_width)
    f_min = _factor_rows(inner_asc, "minimum", s, t, distance_step_bar, min_width)
    widths = _widths(s, t)
    land, x3 = run_experiment_3(bench, s, t) if landing else (None, None)
    char = ValveCharacterisation(
        ascending=s, descending=t, factor_maxima=f_max, factor_minima=f_min,
        dead_zone_current_a=float(np.median(dead_zone)) if dead_zone else math.nan,
        hysteresis_width_bar=float(np.median(widths)), hysteresis_max_bar=float(widths.max()),
        fit_rms_4_16_bar=(band_rms[0], band_rms[1]),
        kiss_pressure_bar=float(np.nanmedian(kiss)) if np.isfinite(kiss).any() else math.nan,
        current_max_a=float(top),
        pressure_max_bar=float(max(x1.pressure_smooth_bar.max(), x2.pressure_smooth_bar.max())),
        experiment_1=x1, experiment_2=x2, landing=land, experiment_3=x3)
    log.info("valve: dead zone %.3f A, hysteresis %.3f bar (max %.3f), fit rms %.3f/%.3f bar",
             char.dead_zone_current_a, char.hysteresis_width_bar, char.hysteresis_max_bar,
             s.rms_error_bar, t.rms_error_bar)
    return char


def _kiss_pressure(c: np.ndarray, p: np.ndarray, dc_a: float = 0.005,
                   ratio: float = 4.0) -> float:
    """Pressure after the largest jump over ``dc_a`` of current on a rising main loop.

    NaN unless the jump is ``ratio`` times the median rise over ``dc_a`` (no kiss seen).
    """
    order = np.argsort(c, kind="stable")
    c, p = c[order], p[order]
    k = np.minimum(np.searchsorted(c, c + dc_a), c.size - 1)
    dp = p[k] - p
    ok = (p > 0.5) & (p < p.max() - 1.0)
    if ok.sum() < 10:
        return math.nan
    j = int(np.argmax(np.where(ok, dp, -np.inf)))
    if not dp[j] > ratio * max(float(np.median(dp[ok])), 1e-6):
        return math.nan
    return float(p[k[j]])


BAND_BAR = (4.0, 16.0)
"""The pressure band of the main loops' widths and of the fits' ``fit_rms_4_16_bar``, bar."""


def _main_loop_keep(p: np.ndarray, direction: int, fit_min_bar: float, plateau_bar: float
                    ) -> np.ndarray:
    """Samples of a main loop (rising: ``direction`` > 0) that enter its fit: above
    ``fit_min_bar`` and off the plateau at its start (the first 50 samples) by
    ``plateau_bar``."""
    if direction > 0:
        return p > max(fit_min_bar, p[:50].min() + plateau_bar)
    return (p < p[:50].max() - plateau_bar) & (p > fit_min_bar)


def _band_rms(fit: MainLoopFit, c: np.ndarray, p: np.ndarray,
              weights: np.ndarray | None = None) -> float:
    """RMS error (bar) of ``fit`` on the samples inside :data:`BAND_BAR` (NaN: none)."""
    lo, hi = BAND_BAR
    band = (p > lo) & (p < hi)
    res = p[band] - fit.pressure(c[band])
    if not res.size:
        return math.nan
    w = None if weights is None else weights[band]
    return float(np.sqrt(np.average(res ** 2, weights=w)))


def _widths(s: MainLoopFit, t: MainLoopFit, lo_bar: float = BAND_BAR[0],
            hi_bar: float = BAND_BAR[1]) -> np.ndarray:
    """``t(c) - s(c)`` on a current grid where the main loops lie between lo and hi bar."""
    c = np.linspace(max(s.current_range_a[0], t.current_range_a[0]),
                    min(s.current_range_a[1], t.current_range_a[1]), 400)
    ps, pt = s.pressure(c), t.pressure(c)
    mid = (ps >= lo_bar) & (pt <= hi_bar)
    return (pt - ps)[mid] if mid.any() else pt - ps


# --------------------------------------------------------------------------------------
# the tables as plain arrays (for a cache file: NPZ, read without pickle)
# --------------------------------------------------------------------------------------
TABLES_SCHEMA = 1
"""Version of the layout of :func:`characterisation_to_arrays`."""

_SCALARS = ("dead_zone_current_a", "hysteresis_width_bar", "hysteresis_max_bar",
            "kiss_pressure_bar", "current_max_a", "pressure_max_bar")


def characterisation_to_arrays(char: ValveCharacterisation) -> dict[str, np.ndarray]:
    """The tables and figures of ``char`` as float arrays, no objects.

    What :func:`characterisation_from_arrays` needs (``numpy.savez`` them and read them
    back with ``allow_pickle=False``); the raw experiments are not kept.
    """
    out: dict[str, np.ndarray] = {"schema": np.array(TABLES_SCHEMA)}
    for name, fit in (("ascending", char.ascending), ("descending", char.descending)):
        out[f"{name}_coefficients"] = np.array(fit.coefficients, dtype=float)
        out[f"{name}_figures"] = np.array([*fit.current_range_a, fit.rms_error_bar,
                                           fit.max_abs_error_bar, fit.n_points], dtype=float)
    for name, tab in (("maxima", char.factor_maxima), ("minima", char.factor_minima)):
        out[f"{name}_extremum_bar"] = np.asarray(tab.extremum_bar, dtype=float)
        out[f"{name}_distance_bar"] = np.asarray(tab.distance_bar, dtype=float)
        out[f"{name}_f"] = np.asarray(tab.f, dtype=float)
    out["scalars"] = np.array([getattr(char, k) for k in _SCALARS], dtype=float)
    out["fit_rms_4_16_bar"] = np.array(char.fit_rms_4_16_bar, dtype=float)
    if char.landing is not None:
        lt = char.landing
        out["landing"] = np.array([lt.sizes_bar, lt.f_up, lt.f_down, lt.f_up_std,
                                   lt.f_down_std], dtype=float)
    return out


def characterisation_from_arrays(arrays: Any) -> ValveCharacterisation:
    """The inverse of :func:`characterisation_to_arrays` (``experiment_*`` are None).

    ``arrays`` is any mapping of names to arrays (a loaded NPZ file). Shapes and values
    are checked: a foreign or damaged file raises ``ValueError`` naming what is wrong.
    """
    def get(name: str, ndim: int) -> np.ndarray:
        try:
            a = np.asarray(arrays[name])
        except KeyError:
            raise ValueError(f"valve tables: no {name!r}") from None
        if a.dtype.kind not in "fiu" or a.ndim != ndim:
            raise ValueError(f"valve tables: {name!r} is not a {ndim}-d numeric array")
        return a.astype(float)

    if int(get("schema", 0)) != TABLES_SCHEMA:
        raise ValueError(f"valve tables: schema {int(get('schema', 0))}, expected "
                         f"{TABLES_SCHEMA}")
    fits = []
    for name in ("ascending", "descending"):
        coef, fig = get(f"{name}_coefficients", 1), get(f"{name}_figures", 1)
        if coef.size < 2 or fig.size != 5 or not (np.all(np.isfinite(coef))
                                                    and np.all(np.isfinite(fig))):
            raise ValueError(f"valve tables: bad {name} main-loop fit")
        if not fig[0] < fig[1]:
            raise ValueError(f"valve tables: empty current range of the {name} fit")
        fits.append(MainLoopFit(branch=name, coefficients=tuple(float(x) for x in coef),
                                current_range_a=(float(fig[0]), float(fig[1])),
                                rms_error_bar=float(fig[2]), max_abs_error_bar=float(fig[3]),
                                n_points=int(fig[4])))
    tables = []
    for name, kind in (("maxima", "maximum"), ("minima", "minimum")):
        ext, dist, f = (get(f"{name}_extremum_bar", 1), get(f"{name}_distance_bar", 1),
                        get(f"{name}_f", 2))
        if f.shape != (ext.size, dist.size) or ext.size == 0 or dist.size < 2 \
                or not (np.all(np.isfinite(f)) and np.all(np.diff(dist) > 0)
                        and np.all(np.diff(ext) >= 0)):
            raise ValueError(f"valve tables: bad Factor table of the {name}")
        tables.append(FactorTable(kind=kind, extremum_bar=ext, distance_bar=dist, f=f))
    sc, rms = get("scalars", 1), get("fit_rms_4_16_bar", 1)
    if sc.size != len(_SCALARS) or rms.size != 2 or not np.all(np.isfinite(sc)):
        raise ValueError("valve tables: bad figures")
    landing = None
    if "landing" in arrays:
        lt = get("landing", 2)
        if lt.shape[0] != 5 or lt.shape[1] == 0 or not np.all(np.isfinite(lt)):
            raise ValueError("valve tables: bad landing table")
        landing = LandingTable(sizes_bar=lt[0], f_up=lt[1], f_down=lt[2], f_up_std=lt[3],
                               f_down_std=lt[4])
    return ValveCharacterisation(
        ascending=fits[0], descending=fits[1], factor_maxima=tables[0],
        factor_minima=tables[1], **{k: float(v) for k, v in zip(_SCALARS, sc, strict=True)},
        fit_rms_4_16_bar=(float(rms[0]), float(rms[1])), experiment_1=None,
        experiment_2=None, landing=landing, experiment_3=None)
