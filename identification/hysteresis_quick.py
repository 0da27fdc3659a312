"""The quick valve characterisation: the full one's tables from a tenth of the bench time.

:func:`characterise_valve_quick` gives the same :class:`~identification.hysteresis.
ValveCharacterisation` as :func:`identification.hysteresis.characterise_valve` (main-loop
fits, factor tables, landing table) from one slow traversal of each main loop with short
excursions off it (:func:`excursion_command`), instead of the paper's two experiments of
full triangles. Units: A, bar, s. It reads only what the bench's sensors report.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from identification.hysteresis import (
    EXPERIMENT_1_PEAKS_A,
    EXPERIMENT_2_MINIMA_A,
    HysteresisExperiment,
    Sweep,
    ValveCharacterisation,
    _band_rms,
    _factor_rows,
    _kiss_pressure,
    _main_loop_keep,
    _measure,
    _sweep_data,
    _widths,
    fit_main_loop,
    log,
    run_experiment_3,
)
from plant.interface import Bench

QUICK_EXCURSION_A = 0.04
"""Depth of the excursions of :func:`run_quick_experiment` from the main loops, A."""

QUICK_EXCURSION_RATE_A_PER_S = 0.1
"""Slew rate of the excursions, A/s."""

QUICK_REJOIN_A = 0.02
"""The excursions return at their own rate to this far short of where they left the main
loop, and the slow sweep then takes over, A."""

QUICK_EXCURSION_SPAN_BAR = 0.05
"""The excursions' samples enter the Factor tables up to this pressure distance from their
extremum, bar; the other main loop's slow samples beyond (the excursion has joined it by
then, and at its own rate the loop lies ~0.02 bar off the slow one)."""

QUICK_LANDING_MAX_STEPS = 12
"""Steps per direction and size of the quick characterisation's experiment 3."""


def excursion_command(peaks_a: tuple[float, ...], minima_a: tuple[float, ...], top_a: float,
                      rate_a_per_s: float, sample_time_s: float, *,
                      excursion_a: float = QUICK_EXCURSION_A,
                      excursion_rate_a_per_s: float = QUICK_EXCURSION_RATE_A_PER_S,
                      rejoin_a: float = QUICK_REJOIN_A, dwell_s: float = 0.5
                      ) -> tuple[np.ndarray, tuple[Sweep, ...]]:
    """The current of :func:`run_quick_experiment`: 0 -> top -> 0 A with excursions.

    The current rises at ``rate_a_per_s`` from 0 A to ``top_a`` and falls back to 0 A. On
    the way up, at every peak below the top, it falls by ``excursion_a`` and rises back to
    ``rejoin_a`` short of the peak at ``excursion_rate_a_per_s`` (a *dip*: an inner
    descending curve from a maximum on the ascending main loop), then goes on at the slow
    rate; on the way down it does the same upwards at every minimum above 0 A (a *bump*:
    an inner ascending curve from a minimum on the descending main loop).

    Parameters
    ----------
    peaks_a, minima_a : tuple of float
        Where the dips and the bumps start, A (the top and 0 A are skipped: they are the
        main loops' own reversals).
    top_a : float
        The top of the main loops, A.
    rate_a_per_s : float
        Slew rate of the main loops, A/s.
    sample_time_s : float
        Sample time of the command, s.
    excursion_a, excursion_rate_a_per_s, rejoin_a : float
        Depth (A), slew rate (A/s) and return point (A short of the start) of the
        excursions; ``0 < rejoin_a < excursion_a``.
    dwell_s : float
        Time at 0 A before the rise, s.

    Returns
    -------
    command : ndarray
        The current, A, one value per sample.
    sweeps : tuple of Sweep
        Every monotone piece in time order, with its ``role``.
    """
    if not 0.0 < rejoin_a < excursion_a:
        raise ValueError(f"need 0 < rejoin_a < excursion_a, got {rejoin_a!r} and "
                         f"{excursion_a!r}")
    for name, v in (("rate_a_per_s", rate_a_per_s),
                    ("excursion_rate_a_per_s", excursion_rate_a_per_s)):
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"{name} must be a positive number, got {v!r}")
    top = float(top_a)
    ups = sorted(float(p) for p in peaks_a if excursion_a < p < top - 1e-9)
    downs = sorted((float(m) for m in minima_a if 1e-9 < m < top - excursion_a), reverse=True)
    legs: list[tuple[float, float, str]] = []  # (to, rate, role)
    for p in ups:
        legs += [(p, rate_a_per_s, "up"), (p - excursion_a, excursion_rate_a_per_s, "dip"),
                 (p - rejoin_a, excursion_rate_a_per_s, "dip_back")]
    legs.append((top, rate_a_per_s, "up"))
    for m in downs:
        legs += [(m, rate_a_per_s, "down"), (m + excursion_a, excursion_rate_a_per_s, "bump"),
                 (m + rejoin_a, excursion_rate_a_per_s, "bump_back")]
    legs.append((0.0, rate_a_per_s, "down"))
    parts = [np.zeros(max(int(round(dwell_s / sample_time_s)), 1))]
    sweeps = []
    pos, here = parts[0].size, 0.0
    for to, rate, role in legs:
        n = max(int(round(abs(to - here) / rate / sample_time_s)), 2)
        parts.append(np.linspace(here, to, n + 1)[1:])
        sweeps.append(Sweep(pos, pos + n, 1 if to > here else -1, here, to, role))
        pos, here = pos + n, to
    return np.concatenate(parts), tuple(sweeps)


def run_quick_experiment(bench: Bench, *, peaks_a: tuple[float, ...] = EXPERIMENT_1_PEAKS_A,
                         minima_a: tuple[float, ...] = EXPERIMENT_2_MINIMA_A,
                         top_a: float = 1.2, rate_a_per_s: float = 0.02,
                         smoothing_s: float = 0.1, **excursions: float
                         ) -> HysteresisExperiment:
    """One engagement of :func:`excursion_command` (``excursions``: its keyword options).

    Returns the raw data with every piece of the command in ``sweeps`` (time order).
    """
    if not (top_a > 0 and math.isfinite(top_a)):
        raise ValueError(f"top_a must be a positive number, got {top_a!r}")
    ts = float(bench.sample_time)
    cmd, sweeps = excursion_command(peaks_a, minima_a, top_a, rate_a_per_s, ts, **excursions)
    return _measure(bench, "quick experiment", cmd, sweeps, rate_a_per_s, smoothing_s)


def _main_loop(x: HysteresisExperiment, role: str) -> HysteresisExperiment:
    """The slow pieces of one main loop of a quick experiment, excursions cut out.

    After an excursion the loop resumes where it was left (the slow sweep re-approaches
    that current first), so the pieces join into one monotone sweep. The arrays are the
    spliced samples (``t`` jumps where an excursion was cut out); ``sweeps`` holds the one
    sweep.
    """
    direction = 1 if role == "up" else -1
    idx: list[np.ndarray] = []
    resume = -math.inf if direction > 0 else math.inf
    first = last = None
    for sw in x.sweeps:
        if sw.role != role:
            continue
        c = x.current_smooth_a[sw.start:sw.stop]
        keep = np.flatnonzero(c >= resume if direction > 0 else c <= resume)
        idx.append(sw.start + keep)
        resume = sw.to_current_a
        first = sw if first is None else first
        last = sw
    if first is None or last is None:
        raise ValueError(f"{x.name}: no {role!r} pieces")
    k = np.concatenate(idx)
    sweep = Sweep(0, k.size, direction, first.from_current_a, last.to_current_a, role)
    return HysteresisExperiment(
        name=f"{x.name}: main loop {role}", t=x.t[k], command_a=x.command_a[k],
        current_a=x.current_a[k], pressure_bar=x.pressure_bar[k],
        current_smooth_a=x.current_smooth_a[k], pressure_smooth_bar=x.pressure_smooth_bar[k],
        sweeps=(sweep,), rate_a_per_s=x.rate_a_per_s)


def triangle_weights(current_a: np.ndarray, direction: int, peaks_a: tuple[float, ...],
                     minima_a: tuple[float, ...], top_a: float) -> np.ndarray:
    """How many main-loop traversals of experiments 1 and 2 pass each current.

    Rising (``direction > 0``): the rises 0 -> peak of experiment 1, the first rise of
    experiment 2 and its rise from a minimum at 0 A. Falling: the fall from the top of
    experiment 1 (where its first peak is the top), the falls top -> minimum of experiment
    2 and its final fall to 0 A. Weighting one traversal's samples by these counts gives
    the fit the triangles give, up to noise. A measured current beyond the triangles'
    range (0 .. ``top_a``: sensor noise at the top or at 0 A) counts as at its end, so no
    sample weighs zero.
    """
    c = np.clip(np.asarray(current_a, dtype=float), 0.0, top_a)
    if direction > 0:
        ends = [float(p) for p in peaks_a] + [top_a]
        ends += [top_a for m in minima_a if m <= 1e-9]
        return np.sum([c <= e + 1e-9 for e in ends], axis=0).astype(float)
    ends = [0.0] if any(abs(p - top_a) <= 1e-9 for p in peaks_a) else []
    ends += [float(m) for m in minima_a] + [0.0]
    return np.sum([c >= e - 1e-9 for e in ends], axis=0).astype(float)


def characterise_valve_quick(bench: Bench, *, degree: int = 4, rate_a_per_s: float = 0.02,
                             peaks_a: tuple[float, ...] = EXPERIMENT_1_PEAKS_A,
                             minima_a: tuple[float, ...] = EXPERIMENT_2_MINIMA_A,
                             smoothing_s: float = 0.1, fit_min_pressure_bar: float = 0.3,
                             plateau_bar: float = 0.15, dead_zone_threshold_bar: float = 0.1,
                             distance_step_bar: float = 0.01, landing: bool = True,
                             landing_max_steps: int | None = QUICK_LANDING_MAX_STEPS,
                             excursion_a: float = QUICK_EXCURSION_A,
                             excursion_rate_a_per_s: float = QUICK_EXCURSION_RATE_A_PER_S,
                             rejoin_a: float = QUICK_REJOIN_A,
                             excursion_span_bar: float = QUICK_EXCURSION_SPAN_BAR
                             ) -> ValveCharacterisation:
    """The tables of :func:`characterise_valve` from about a tenth of the bench time.

    Experiments 1 and 2 traverse the main loops 11 times each at ``rate_a_per_s`` (about
    1560 s of bench time with the defaults); their inner curves carry information only
    where they leave the loop they were on, and then follow the other main loop. Here
    (:func:`run_quick_experiment`, about 146 s) the main loops are traversed once each at
    the same rate, with a short excursion at every peak (on the way up) and every minimum
    (on the way down):

    * **EOL table**: the slow pieces of each main loop, fitted with the weights of
      :func:`triangle_weights` (the samples count as often as the triangles' traversals
      pass their current), so the fit is the triangles' fit up to noise. The rate stays
      that of the triangles: the main loops of the simulated valve move with the sweep
      rate (about -0.015/+0.013 bar at 0.05 A/s against 0.02 A/s), which the loops'
      steady errors feel within their dead zone.
    * **Factor tables**: each inner curve is the measured excursion, continued along the
      other main loop's slow samples beyond it (where the triangles' inner curves go on),
      tabulated as by :func:`characterise_valve`.
    * **Landing** (experiment 3): at most ``landing_max_steps`` steps per direction and
      size (None: all of them, as :func:`characterise_valve`); the 0.25 and 0.5 bar
      staircases are the ones shortened.
    * Dead zone and kiss pressure from the one slow rise.

    Parameters
    ----------
    bench : Bench
        Any bench (``kind="current"`` engagements, or ``engage_valve`` where the bench has
        it; only the measurement is read).
    degree, rate_a_per_s, peaks_a, minima_a, smoothing_s, fit_min_pressure_bar, plateau_bar,
    dead_zone_threshold_bar, distance_step_bar, landing :
        As for :func:`characterise_valve`; the excursions are at ``peaks_a`` and
        ``minima_a``, the top of the main loops is ``max(peaks_a)``.
    landing_max_steps : int or None
        Steps per direction and size of experiment 3 (:func:`run_experiment_3`).
    excursion_a, excursion_rate_a_per_s, rejoin_a : float
        Of :func:`excursion_command`: depth (A), slew rate (A/s), return point (A).
    excursion_span_bar : float
        How far from its extremum an excursion's samples enter the Factor tables, bar
        (:data:`QUICK_EXCURSION_SPAN_BAR`).

    Returns
    -------
    ValveCharacterisation
        ``experiment_1`` holds the two main loops (the slow pieces spliced, excursions cut
        out: ``sweeps`` = rise, fall), ``experiment_2`` the whole quick experiment (every
        piece in ``sweeps``, with its role).
    """
    if degree < 1 or int(degree) != degree:
        raise ValueError(f"degree must be a positive integer, got {degree!r}")
    if not peaks_a:
        raise ValueError("peaks_a is empty")
    top = float(max(peaks_a))
    if any(m >= top for m in minima_a):
        raise ValueError(f"every minimum must lie below the top peak {top}")
    x = run_quick_experiment(bench, peaks_a=peaks_a, minima_a=minima_a, top_a=top,
                             rate_a_per_s=rate_a_per_s, smoothing_s=smoothing_s,
                             excursion_a=excursion_a,
                             excursion_rate_a_per_s=excursion_rate_a_per_s, rejoin_a=rejoin_a)
    up, down = _main_loop(x, "up"), _main_loop(x, "down")
    uc, up_p = up.current_smooth_a, up.pressure_smooth_bar
    dc, dn_p = down.current_smooth_a, down.pressure_smooth_bar
    keep_u = _main_loop_keep(up_p, 1, fit_min_pressure_bar, plateau_bar)
    keep_d = _main_loop_keep(dn_p, -1, fit_min_pressure_bar, plateau_bar)
    if keep_u.sum() < degree + 2 or keep_d.sum() < degree + 2:
        raise ValueError("the quick experiment did not cover both main-loop branches")
    w_u = triangle_weights(uc[keep_u], 1, peaks_a, minima_a, top)
    w_d = triangle_weights(dc[keep_d], -1, peaks_a, minima_a, top)
    s = fit_main_loop(uc[keep_u], up_p[keep_u], "ascending", degree, weights=w_u)
    t = fit_main_loop(dc[keep_d], dn_p[keep_d], "descending", degree, weights=w_d)

    inner_desc, inner_asc = [], []
    for sw in x.sweeps:
        if sw.role not in ("dip", "bump"):
            continue
        c, p = _sweep_data(x, sw)
        # the excursion until it has left its extremum by excursion_span_bar (it has
        # joined the other loop by then), then that loop's slow samples beyond it
        dist = p[:50].max() - p if sw.role == "dip" else p - p[:50].min()
        out = np.flatnonzero(dist > excursion_span_bar)
        k = int(out[0]) + 1 if out.size else c.size
        c, p = c[:k], p[:k]
        if sw.role == "dip":  # ... then on down the descending main loop
            more = dc < c[-1]
            inner_desc.append((np.concatenate([c, dc[more]]), np.concatenate([p, dn_p[more]])))
        else:  # ... then on up the ascending main loop
            more = uc > c[-1]
            inner_asc.append((np.concatenate([c, uc[more]]), np.concatenate([p, up_p[more]])))
    widths = _widths(s, t)
    min_width = 0.25 * float(np.median(widths))
    f_max = _factor_rows(inner_desc, "maximum", s, t, distance_step_bar, min_width)
    f_min = _factor_rows(inner_asc, "minimum", s, t, distance_step_bar, min_width)
    band_rms = [_band_rms(s, uc[keep_u], up_p[keep_u], w_u),
                _band_rms(t, dc[keep_d], dn_p[keep_d], w_d)]
    above = np.flatnonzero(up_p > dead_zone_threshold_bar)
    land, x3 = (run_experiment_3(bench, s, t, max_steps=landing_max_steps) if landing
                else (None, None))
    char = ValveCharacterisation(
        ascending=s, descending=t, factor_maxima=f_max, factor_minima=f_min,
        dead_zone_current_a=float(uc[above[0]]) if above.size else math.nan,
        hysteresis_width_bar=float(np.median(widths)), hysteresis_max_bar=float(widths.max()),
        fit_rms_4_16_bar=(band_rms[0], band_rms[1]), kiss_pressure_bar=_kiss_pressure(uc, up_p),
        current_max_a=top, pressure_max_bar=float(x.pressure_smooth_bar.max()),
        experiment_1=_splice(up, down), experiment_2=x, landing=land, experiment_3=x3)
    log.info("valve (quick): dead zone %.3f A, hysteresis %.3f bar (max %.3f), fit rms "
             "%.3f/%.3f bar", char.dead_zone_current_a, char.hysteresis_width_bar,
             char.hysteresis_max_bar, s.rms_error_bar, t.rms_error_bar)
    return char


def _splice(a: HysteresisExperiment, b: HysteresisExperiment) -> HysteresisExperiment:
    """``a`` then ``b`` as one experiment (``b``'s sweeps shifted after ``a``'s samples)."""
    n = a.t.size
    sweeps = a.sweeps + tuple(dataclasses.replace(s, start=s.start + n, stop=s.stop + n)
                              for s in b.sweeps)
    return HysteresisExperiment(
        name="quick experiment: main loops", t=np.concatenate([a.t, b.t]),
        command_a=np.concatenate([a.command_a, b.command_a]),
        current_a=np.concatenate([a.current_a, b.current_a]),
        pressure_bar=np.concatenate([a.pressure_bar, b.pressure_bar]),
        current_smooth_a=np.concatenate([a.current_smooth_a, b.current_smooth_a]),
        pressure_smooth_bar=np.concatenate([a.pressure_smooth_bar, b.pressure_smooth_bar]),
        sweeps=sweeps, rate_a_per_s=a.rate_a_per_s)
