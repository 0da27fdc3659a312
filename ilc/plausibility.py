"""Sensor plausibility: find faulty samples in a measurement, repair or refuse it, say so.

:func:`check_measurement` runs, channel by channel, the tests below on a
:class:`~plant.interface.Measurement` (never ground truth) and returns a
:class:`PlausibilityReport`: the repaired measurement (or the original), the findings, and a
verdict ``"ok"`` (nothing found), ``"repaired"`` (every finding repaired) or ``"refused"``
(at least one fault that cannot be repaired: learn nothing from this engagement). The
thresholds are :class:`PlausibilityLimits` (units in the names); they were set on clean
simulated engagements of plant seeds >= 1000 and both speed sensors, and the false-alarm
rate was checked on seeds 0-49 (see ``tests/test_plausibility.py``).

Tests, in this order (each sees the repairs of the ones before):

1. ``nan``: NaN / inf runs. Up to ``nan_repair_max_s``: linear interpolation (at an end of
   the record: the nearest valid sample); longer: refused, but in the oil temperature,
   which nothing the controller learns from reads (a rig without a thermometer).
2. ``dropout``: a speed (pressure) at 0 between neighbours both far from 0: a shaft with
   inertia cannot stop and restart within milliseconds. Short: interpolated; long: refused.
   Not dropouts: a tooth wheel's zeros before its first two edges (leading zeros of the
   output shaft, which may start at rest, creep or swing back), and its fall to 0 after a
   timeout (the reading before the zeros held for ``timeout_hold_min_s``: no edge came).
   Leading zeros of the INPUT shaft (a spinning drum) are a sensor start-up where they
   last no longer than two edges of the coarsest wheel at the first reading (repaired by
   holding that reading back), a dropout where they last longer.
3. ``spike``: a sample (or up to ``spike_half_window`` in a row) further from the running
   median of ``2 spike_half_window + 1`` samples than ``max(floor, spike_mad_factor *
   local robust scale)``: replaced by that median. More than ``spike_max_count``: refused.
4. ``rate``: a change faster than the channel can physically move, measured over the time
   since the reading last changed (so a tooth wheel's staircase is judged by its steps, not
   by one sample). A jump out and back within ``rate_glitch_max_s`` is a glitch
   (interpolated; more than ``rate_repair_max_count``: refused); a jump that stays is
   refused. Speed steps from or to a reading below ``dropout_far_rad_s`` are not judged: a
   tooth wheel's first reading and its catch-up after a swing back jump by design.
5. ``stuck``: the pressure within ``stuck_pressure_span_bar`` for ``stuck_pressure_min_s``
   while the command moves by ``stuck_command_span_bar`` (a valve follows its command),
   or exactly constant for ``stuck_exact_min_s`` while the slip moves by
   ``stuck_slip_change``; a speed exactly constant for ``stuck_speed_min_s`` while the
   clutch slips and the pressure (torque) moves by ``stuck_speed_pressure_span_bar``; the
   current exactly constant (off its extremes) while the command moves. Refused.
6. ``frozen``: a channel equal, sample for sample, to the ``previous`` record, or to its
   own samples some lag earlier (pressure and current: their noise never repeats; speeds
   only against the previous record and where they change by ``frozen_speed_range_rad_s``,
   since a wheel at constant speed repeats its readings). Refused.
7. ``offset``: the pressure (current) at rest, before the valve can have moved (the
   samples taken before the first non-zero command acts; without a command, the first
   ``offset_rest_s``), away from 0.
   Repaired by subtracting up to ``offset_repair_max_*``, refused above. Why repair: a
   zero shift of the transducer or of the current feedback is constant over an engagement,
   so subtracting it restores the signal to the estimate's noise (under a pressure loop
   it also gives the pressure the clutch really saw, the loop having tracked the shifted
   reading), and a drifted sensor then does not stop all learning. A large one is a broken
   transducer or a clutch not vented: refused. A negative pressure offset is hidden by the
   sensor's clip at 0, and an offset that appears in mid-engagement is not seen.

8. ``scale``: a speed that no clutch gives, where a unit or a sign is wrong: the output
   (hub) speed above the input (drum) speed by more than ``overspeed_max_fraction`` for
   longer than ``scale_max_s`` and until the record ends, or for longer than
   ``scale_transient_max_s`` (a clutch can only drag its hub up to the drum's speed, and a
   compliant shaft's swing of the hub past the drum after lock-up ends within a period of
   its mode; rpm read as rad/s is 9.5 times it for as long as the shaft turns); a speed
   below ``-dropout_far_rad_s`` (a reversed sensor) for longer than ``scale_max_s``; or an
   input speed that never reaches ``dropout_far_rad_s`` (a dead sensor or harness: every
   channel 0). Refused.

Temperature is checked for NaN and spikes only; time stamps must be valid (ValueError).

Not seen (by design, to keep clean engagements free of findings): a speed offset; a frozen
or stuck input speed of a drum held at constant speed (the reading would be right); a
frozen speed without a previous record; on a tooth wheel, a glitch held for a few samples
below ``rate_max_rad_s2`` x the time since the previous step. A bench whose sensors are
noise-free may read exactly constant legitimately: the stuck tests then need the command or
the slip as evidence, but an input drum held exactly constant while the clutch slips is
flagged. A pressure or current sensor that reads with less noise than its resolution
(:meth:`_Checker.below_resolution`: coarse steps, a quiet signal) holds a value exactly
while the signal stays within a step and repeats the previous record wherever the plant
does: there an exactly constant pressure is not judged stuck by the slip alone (the
command must move), and a frozen run must be ``quantised_frozen_factor`` times longer.

Use in the controller: call it first in ``learn()`` with the plan's command, the command
kind and the previous raw measurement; on ``refused`` learn nothing, on ``repaired`` learn
from ``report.measurement``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields, replace

import numpy as np
from scipy.ndimage import median_filter

from plant.interface import COMMAND_KINDS, Measurement, normalized_slip

CHANNELS = ("pressure_bar", "current_a", "speed_in_rad_s", "speed_out_rad_s", "temperature_c")
"""Channels checked (the measurement's fields other than ``t``)."""
SPEEDS = ("speed_in_rad_s", "speed_out_rad_s")


@dataclass(frozen=True)
class PlausibilityLimits:
    """Thresholds of :func:`check_measurement`; units in the names (s, bar, A, rad/s, C).

    The defaults are generous against what a wet clutch and its sensors can do (reasons
    in the comments) and were checked to give no finding on clean simulated engagements.
    """

    min_samples: int = 20
    """Shortest measurement accepted (shorter: ValueError)."""
    nan_repair_max_s: float = 0.005
    """Longest NaN gap interpolated (half a 10 ms model sample), s."""
    # dropouts: the clean corpus never reads 0 next to > 0.6 bar or > 2 rad/s
    dropout_zero_bar: float = 0.05
    dropout_zero_rad_s: float = 0.05
    """A reading at most this far from 0 counts as 0."""
    dropout_far_bar: float = 2.0
    dropout_far_rad_s: float = 5.0
    """Both neighbours of a dropout at least this far from 0."""
    dropout_repair_max_s: float = 0.005
    """Longest dropout interpolated, s."""
    timeout_hold_min_s: float = 0.02
    """A reading held this long before falling to 0 is a tooth-wheel timeout, s."""
    tooth_pitch_max_rad: float = 2.0 * math.pi / 30.0
    """Pitch of the coarsest tooth wheel expected (30 teeth), rad: two edges at speed w
    take at most 2 pitch / w (input start-up zeros)."""
    # spikes: clean residuals to the 7-sample median reach 1.14 bar (hydraulic transients),
    # 0.06 A, 2.0 rad/s (tooth-wheel timeouts), 0.5 C
    spike_half_window: int = 3
    """Half width of the running median, samples (spikes up to this many samples)."""
    spike_mad_factor: float = 8.0
    """Threshold in local robust standard deviations (1.4826 MAD over 101 samples)."""
    spike_floor_bar: float = 2.5
    spike_floor_a: float = 0.15
    spike_floor_rad_s: float = 5.0
    spike_floor_c: float = 3.0
    """Smallest spike flagged, channel units."""
    spike_max_count: int = 10
    """More spike runs than this in one channel: the sensor is broken (refused)."""
    # rates: the fastest clean changes are 5600 bar/s (line fill), 475 A/s (a 2 ms current
    # driver over 1.2 A), 5900 rad/s^2 (a 0.56 kg m2 hub on a compliant shaft)
    rate_max_bar_s: float = 20000.0
    """Pressure rate limit, bar/s: 20 bar within 1 ms, the whole clutch range."""
    rate_max_a_s: float = 3000.0
    """Current rate limit, A/s: 1.2 A in 0.4 ms, five times a 2 ms current driver."""
    rate_max_rad_s2: float = 20000.0
    """Speed rate limit, rad/s^2: ~3x a 0.5 kg m2 hub under the full 3.5 kN m clutch
    torque; 20 rad/s within 1 ms."""
    rate_glitch_max_s: float = 0.005
    """A jump and its return within this time are one glitch, s."""
    rate_repair_max_count: int = 3
    """More glitches than this in one channel: refused."""
    # stuck
    stuck_pressure_min_s: float = 0.1
    stuck_pressure_span_bar: float = 0.3
    """Pressure stuck: 90 % of its samples within this band over ``stuck_pressure_min_s``
    (a noisy stuck sensor too; clean noise spans <= 0.1 bar)."""
    stuck_command_span_bar: float = 3.0
    """... while a pressure command spans this much (10-90 %), bar."""
    stuck_current_command_span_a: float = 0.3
    stuck_current_command_min_a: float = 0.3
    """... or a current command spans 0.3 A while above 0.3 A (clear of a dead zone)."""
    stuck_command_lag_s: float = 0.02
    """The pressure answers the command within this time (valve lag), s: a window of samples
    is judged against the command given in it up to this long before its end."""
    stuck_exact_min_s: float = 0.2
    stuck_slip_change: float = 0.2
    """Pressure exactly constant this long while the slip moves this much: stuck."""
    stuck_speed_min_s: float = 0.25
    """A speed exactly constant this long (longer than a 30-tooth wheel's timeout at
    1 rad/s, 0.2 s) ..."""
    stuck_speed_pressure_span_bar: float = 3.0
    """... at >= ``dropout_far_rad_s`` while slipping and the pressure moves this much."""
    stuck_current_min_s: float = 0.1
    """Current exactly constant this long while the command moves: stuck, s."""
    # frozen: clean records match their predecessor for at most 8 pressure samples
    frozen_min_samples: int = 30
    frozen_min_distinct: int = 10
    """Pressure / current equal to the reference for this many samples with this many
    distinct values: frozen."""
    frozen_min_lag: int = 10
    """Smallest lag of a replay within the record, samples."""
    frozen_speed_min_samples: int = 50
    frozen_speed_range_rad_s: float = 5.0
    """Speed equal to the previous record for this many samples over this range: frozen."""
    # a quiet sensor read in coarse steps (0.05 bar steps, 0.005 bar noise: 69 % of its small
    # steps are exact repeats; the simulator's 0.006 bar steps, 0.02 bar noise: 17 %) holds
    # a value exactly while the pressure stays within a step, and repeats the previous
    # record wherever the plant does: 32-35 samples over 10 steps on a settled campaign
    quantised_repeat_fraction: float = 0.5
    """A pressure or current channel more than this fraction of whose small steps (up to
    three resolution steps, away from its lowest reading) are exact repeats reads below
    its resolution: its exactly constant stretches are not judged stuck, and a frozen
    run must be ``quantised_frozen_factor`` times longer."""
    quantised_frozen_factor: int = 10
    # offsets: clean rest samples read at most 0.084 bar and 0.003 A
    offset_rest_s: float = 0.002
    """Rest window of the pressure where the command is not known, s. With the command
    the window is the samples taken before its first non-zero sample acts (sample k is
    taken before command sample k acts): an orifice-fed piston raises the line by 0.4
    bar within the first millisecond of a fill."""
    offset_max_bar: float = 0.25
    offset_repair_max_bar: float = 1.5
    offset_max_a: float = 0.02
    offset_repair_max_a: float = 0.1
    """Offset flagged above ``*_max_*``, repaired up to ``*_repair_max_*``, else refused."""
    # scale: a compliant shaft can swing a light hub past the drum after lock-up (the load's
    # momentum through the shaft, the clutch slipping backwards): up to 1.5 times the drum's
    # speed for 78 ms on the tuning plants. Such a swing ends; a unit error lasts.
    overspeed_max_fraction: float = 0.25
    """The output above the input speed by more than this fraction of it ..."""
    scale_max_s: float = 0.05
    """... for longer than this (in one run), s, and until the record's end: implausible. A
    negative speed for longer than this too."""
    scale_transient_max_s: float = 0.5
    """... or for longer than this, s, even where the run ends before the record does (the
    input speed falling below ``dropout_far_rad_s``): longer than any swing of a shaft."""


@dataclass(frozen=True)
class Finding:
    """One fault found in one channel.

    Attributes
    ----------
    channel : str
        Measurement field, e.g. ``"pressure_bar"``.
    kind : str
        ``nan``, ``dropout``, ``startup``, ``spike``, ``rate``, ``stuck``, ``frozen``,
        ``offset`` or ``scale``.
    start, stop : int
        Sample range ``[start, stop)``.
    action : str
        ``"repaired"`` or ``"refused"``.
    detail : str
        What was seen and done.
    """

    channel: str
    kind: str
    start: int
    stop: int
    action: str
    detail: str

    def describe(self, sample_time_s: float = 0.001) -> str:
        """One phrase: channel, kind, time range (ms), action and detail."""
        a, b = 1e3 * self.start * sample_time_s, 1e3 * self.stop * sample_time_s
        return f"{self.channel} {self.kind} {a:.0f}-{b:.0f} ms {self.action} ({self.detail})"


@dataclass(frozen=True)
class PlausibilityReport:
    """What :func:`check_measurement` found and did.

    Attributes
    ----------
    measurement : Measurement
        The repaired measurement for ``"repaired"``, else the original.
    findings : tuple of Finding
    verdict : str
        ``"ok"``, ``"repaired"`` or ``"refused"``.
    """

    measurement: Measurement
    findings: tuple[Finding, ...]
    verdict: str

    @property
    def refused(self) -> bool:
        """True when the engagement must not be learned from."""
        return self.verdict == "refused"

    def summary(self) -> str:
        """One line: the verdict and every finding."""
        if not self.findings:
            return "ok: no findings"
        ts = self.measurement.sample_time_s
        return f"{self.verdict}: " + "; ".join(f.describe(ts) for f in self.findings)


# --- helpers ---------------------------------------------------------------------------------
def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of every run of True."""
    m = np.concatenate([[0], np.asarray(mask, dtype=np.int8), [0]])
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(),
                    strict=True))


def _repeat_lags(x: np.ndarray, need: int, min_lag: int) -> list[int]:
    """Lags (>= ``min_lag``, ascending) at which some non-constant window of ``need``
    samples of ``x`` appears again, bit for bit.

    A run of at least ``need`` samples equal to the record ``lag`` samples earlier that holds
    two or more distinct values contains such a window, so only these lags can hold a
    replay: one pass over the windows instead of one comparison of the record per lag.
    """
    xs = np.asarray(x, dtype=float) + 0.0  # -0.0 and 0.0 compare equal: one bit pattern
    nw = xs.size - need + 1
    if nw <= 1:
        return []
    changes = np.concatenate([[0], np.cumsum(xs[1:] != xs[:-1])])
    moving = np.flatnonzero(changes[need - 1:] - changes[:nw] > 0)
    if moving.size < 2:
        return []
    windows = np.ascontiguousarray(np.lib.stride_tricks.sliding_window_view(xs, need)[moving])
    keys = windows.view(np.dtype((np.void, need * xs.itemsize))).ravel()
    _, group, count = np.unique(keys, return_inverse=True, return_counts=True)
    again = np.flatnonzero(count[group] > 1)
    lags: set[int] = set()
    order = again[np.argsort(group[again], kind="stable")]
    for same in np.split(moving[order], np.flatnonzero(np.diff(group[order])) + 1):
        d = same[None, :] - same[:, None]
        lags.update(d[d >= min_lag].tolist())
    return sorted(lags)


def _fill(x: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """``x`` with the ``bad`` samples interpolated linearly (ends: nearest good sample)."""
    good = ~bad
    if not good.any():
        return np.zeros_like(x)
    k = np.arange(x.size)
    out = x.copy()
    out[bad] = np.interp(k[bad], k[good], x[good])
    return out


def _robust_span(x: np.ndarray, lo: float = 10.0, hi: float = 90.0) -> float:
    """Spread of the central part of ``x`` (percentile ``hi`` less ``lo``)."""
    if not x.size:
        return 0.0
    q_lo, q_hi = np.percentile(x, [lo, hi])
    return float(q_hi - q_lo)


def _band(x: np.ndarray) -> float:
    """Width of the band holding 90 % of ``x`` (5th to 95th percentile)."""
    return _robust_span(x, 5.0, 95.0)


class _Checker:
    """One check: the working copies of the channels and the findings so far."""

    def __init__(self, m: Measurement, u: np.ndarray | None, kind: str,
                 previous: Measurement | None, lim: PlausibilityLimits) -> None:
        self.m = m
        self.u = u
        self.kind = kind
        self.previous = previous
        self.lim = lim
        self.ts = float(m.t[1] - m.t[0])
        self.n = m.t.size
        self.x = {ch: np.array(getattr(m, ch), dtype=float) for ch in CHANNELS}
        self.findings: list[Finding] = []
        self.compare_from = 0
        """First sample compared with the previous record (where the commands differ)."""

    def s(self, seconds: float) -> int:
        """A duration in samples (at least 1)."""
        return max(int(round(seconds / self.ts)), 1)

    def below_resolution(self, ch: str) -> bool:
        """Whether channel ``ch`` reads with less noise than one step of its resolution.

        More than ``quantised_repeat_fraction`` of its small steps (at most three times its
        smallest step, the 5th percentile of the non-zero ones; samples at its lowest
        reading, a sensor's clip at rest, left out) are exact repeats. Such a sensor holds
        a value exactly wherever the signal stays within a step, so exactness is no
        evidence of a fault there.
        """
        x = np.asarray(getattr(self.m, ch), dtype=float)
        x = x[np.isfinite(x)]
        if x.size < 3:
            return False
        lo = float(x.min())
        keep = (x[1:] > lo) & (x[:-1] > lo)
        d = np.abs(np.diff(x))[keep]
        pos = d[d > 0.0]
        if pos.size < 10:
            return False  # (nearly) constant: the other tests judge it
        small = d <= 3.0 * float(np.percentile(pos, 5.0))
        return float(np.mean(d[small] == 0.0)) > self.lim.quantised_repeat_fraction

    def add(self, ch: str, kind: str, a: int, b: int, action: str, detail: str) -> None:
        self.findings.append(Finding(ch, kind, int(a), int(b), action, detail))

    # -- 1 -----------------------------------------------------------------------------------
    def nan(self, ch: str) -> None:
        x = self.x[ch]
        bad = ~np.isfinite(x)
        if not bad.any():
            return
        limit = self.s(self.lim.nan_repair_max_s)
        for a, b in _runs(bad):
            if b - a <= limit:
                self.add(ch, "nan", a, b, "repaired", f"{b - a} non-finite samples "
                         "interpolated")
            elif ch == "temperature_c":  # a rig without an oil thermometer: nothing the
                # controller learns from reads it, so the record stays usable
                self.add(ch, "nan", a, b, "repaired", f"{b - a} non-finite samples: not "
                         "measured (the controller does not use the oil temperature)")
            else:
                self.add(ch, "nan", a, b, "refused", f"{b - a} non-finite samples, more "
                         f"than {limit}")
        self.x[ch] = _fill(x, bad)  # for the tests below, also where refused

    # -- 2 -----------------------------------------------------------------------------------
    def dropouts(self, ch: str) -> None:
        lim = self.lim
        x = self.x[ch]
        speed = ch in SPEEDS
        zero_tol = lim.dropout_zero_rad_s if speed else lim.dropout_zero_bar
        far = lim.dropout_far_rad_s if speed else lim.dropout_far_bar
        limit = self.s(lim.dropout_repair_max_s)
        hold_min = self.s(lim.timeout_hold_min_s)
        fix = np.zeros(self.n, dtype=bool)
        for a, b in _runs(np.abs(x) <= zero_tol):
            if a == 0:
                if ch == "speed_in_rad_s" and b < self.n and abs(x[b]) >= far:
                    self._input_startup(x, b, fix, limit)
                continue  # leading zeros of the output shaft or pressure: at rest
            before = x[a - 1]
            if abs(before) < far or (b < self.n and abs(x[b]) < far):
                continue
            if speed:
                j = a - 1
                while j > 0 and x[j - 1] == before:
                    j -= 1
                if a - j >= hold_min:
                    continue  # a tooth wheel's timeout: no edge for the hold
            where = "at the end" if b == self.n else "between"
            if b - a <= limit:
                fix[a:b] = True
                self.add(ch, "dropout", a, b, "repaired", f"{b - a} samples at 0 {where} "
                         f"readings >= {far:g}, interpolated")
            else:
                self.add(ch, "dropout", a, b, "refused", f"{b - a} samples at 0 {where} "
                         f"readings >= {far:g}, more than {limit}")
        if fix.any():
            self.x[ch] = _fill(x, fix)

    def _input_startup(self, x: np.ndarray, b: int, fix: np.ndarray, limit: int) -> None:
        w = abs(x[b])
        allowed = int(math.ceil(2.0 * self.lim.tooth_pitch_max_rad / w / self.ts)) + 1
        ch = "speed_in_rad_s"
        if b <= allowed:
            fix[:b] = True
            self.add(ch, "startup", 0, b, "repaired", f"{b} leading zeros (sensor before two "
                     f"edges of the spinning drum) set to the first reading {w:.1f}")
        elif b <= limit:
            fix[:b] = True
            self.add(ch, "dropout", 0, b, "repaired", f"{b} leading zeros before "
                     f"{w:.1f} rad/s, held back")
        else:
            self.add(ch, "dropout", 0, b, "refused", f"{b} leading zeros before {w:.1f} "
                     f"rad/s: longer than two edges of a {self._teeth()}-tooth wheel")

    def _teeth(self) -> int:
        return int(round(2.0 * math.pi / self.lim.tooth_pitch_max_rad))

    # -- 3 -----------------------------------------------------------------------------------
    def spikes(self, ch: str) -> None:
        lim = self.lim
        floor = {"pressure_bar": lim.spike_floor_bar, "current_a": lim.spike_floor_a,
                 "temperature_c": lim.spike_floor_c}.get(ch, lim.spike_floor_rad_s)
        x = self.x[ch]
        h = lim.spike_half_window
        if self.n < 2 * h + 1:
            return
        med = median_filter(x, size=2 * h + 1, mode="nearest")
        r = x - med
        scale = 1.4826 * median_filter(np.abs(r), size=min(101, self.n), mode="mirror")
        flag = np.abs(r) > np.maximum(floor, lim.spike_mad_factor * scale)
        runs = [(a, b) for a, b in _runs(flag) if b - a <= h]
        if not runs:
            return
        a0, b0 = runs[0][0], runs[-1][1]
        count = sum(b - a for a, b in runs)
        size = max(float(np.max(np.abs(r[a:b]))) for a, b in runs)
        if len(runs) > lim.spike_max_count:
            self.add(ch, "spike", a0, b0, "refused", f"{len(runs)} spikes (up to {size:.3g}), "
                     f"more than {lim.spike_max_count}")
            return
        for a, b in runs:
            x[a:b] = med[a:b]
        self.add(ch, "spike", a0, b0, "repaired", f"{len(runs)} spike(s), {count} samples, "
                 f"up to {size:.3g} off the running median, replaced by it")

    # -- 4 -----------------------------------------------------------------------------------
    def rates(self, ch: str) -> None:
        lim = self.lim
        limit, unit = {"pressure_bar": (lim.rate_max_bar_s, "bar/s"),
                       "current_a": (lim.rate_max_a_s, "A/s")}.get(
                           ch, (lim.rate_max_rad_s2, "rad/s^2"))
        x = self.x[ch]
        k = np.flatnonzero(np.diff(x) != 0) + 1
        if k.size == 0:
            return
        prev = np.concatenate([[0], k[:-1]])
        dx = x[k] - x[k - 1]
        rate = np.abs(dx) / ((k - prev) * self.ts)
        bad = rate > limit
        if ch in SPEEDS:
            far = lim.dropout_far_rad_s
            bad &= (np.abs(x[k]) >= far) & (np.abs(x[k - 1]) >= far)
        if not bad.any():
            return
        viol = k[bad].tolist()
        sign = np.sign(dx[bad]).tolist()
        glitch_max = self.s(lim.rate_glitch_max_s)
        glitches, steps = [], []
        i = 0
        while i < len(viol):
            if (i + 1 < len(viol) and viol[i + 1] - viol[i] <= glitch_max
                    and sign[i + 1] == -sign[i]):
                glitches.append((viol[i], viol[i + 1]))
                i += 2
            else:
                steps.append(viol[i])
                i += 1
        top = float(rate[bad].max())
        for s in steps:
            self.add(ch, "rate", s - 1, s + 1, "refused", f"a step of {x[s] - x[s - 1]:+.3g} "
                     f"that stays (rate {float(rate[k == s][0]):.3g} {unit}, limit "
                     f"{limit:g})")
        if not glitches:
            return
        a0, b0 = glitches[0][0], glitches[-1][1]
        if len(glitches) > lim.rate_repair_max_count:
            self.add(ch, "rate", a0, b0, "refused", f"{len(glitches)} glitches faster than "
                     f"{limit:g} {unit} (up to {top:.3g}): widespread")
            return
        fix = np.zeros(self.n, dtype=bool)
        for a, b in glitches:
            fix[a:b] = True
        self.x[ch] = _fill(x, fix)
        self.add(ch, "rate", a0, b0, "repaired", f"{len(glitches)} glitch(es) faster than "
                 f"{limit:g} {unit} (up to {top:.3g}), interpolated")

    # -- 5 -----------------------------------------------------------------------------------
    def _command_moves(self, a: int, b: int) -> str | None:
        """Why the command says the engagement moved in [a, b) (None: it did not)."""
        if self.u is None:
            return None
        lim = self.lim
        # the command given in [a, b - lag): the samples [a, b) must answer it (not the
        # command of the window's last lag, which the line answers after b)
        seg = self.u[a:max(b - self.s(lim.stuck_command_lag_s), a + 1)]
        need = (lim.stuck_command_span_bar if self.kind == "pressure"
                else lim.stuck_current_command_span_a)
        if not seg.size or float(seg.max() - seg.min()) < 0.999 * need:
            return None  # the 10-90 % span is within the full one: no percentiles needed
        span = _robust_span(seg)
        if self.kind == "pressure" and span >= lim.stuck_command_span_bar:
            return f"the pressure command spans {span:.1f} bar"
        if (self.kind == "current" and span >= lim.stuck_current_command_span_a
                and np.percentile(seg, 10) >= lim.stuck_current_command_min_a):
            return f"the current command spans {span:.2f} A"
        return None

    def stuck_pressure(self) -> None:
        lim = self.lim
        p = self.x["pressure_bar"]
        w = self.s(lim.stuck_pressure_min_s)
        flagged = np.zeros(self.n, dtype=bool)
        why = ""
        if self.u is not None and self.n >= w:
            quiet = np.zeros(self.n, dtype=bool)  # windows where the pressure stays in band
            starts = np.arange(0, self.n - w + 1, max(w // 4, 1))
            win = np.lib.stride_tricks.sliding_window_view(p, w)[starts]
            lo, hi = np.percentile(win, [5.0, 95.0], axis=1)
            for a in starts[hi - lo <= lim.stuck_pressure_span_bar].tolist():
                quiet[a:a + w] = True
                reason = self._command_moves(a, a + w)
                if reason is not None:
                    flagged[a:a + w] = True
                    why = why or reason
            for a, b in _runs(quiet):  # a whole quiet stretch against a slow command
                reason = self._command_moves(a, b)
                if reason is not None and _band(p[a:b]) <= lim.stuck_pressure_span_bar:
                    flagged[a:b] = True
                    why = why or reason
        slip = self._slip()
        exact = [] if self.below_resolution("pressure_bar") else self._constant_runs(
            p, self.s(lim.stuck_exact_min_s))
        for a, b in exact:
            s = slip[a:b]
            s = s[np.isfinite(s)]
            if s.size and s.max() - s.min() >= lim.stuck_slip_change:
                flagged[a:b] = True
                why = why or f"the slip moves by {s.max() - s.min():.2f}"
        for a, b in _runs(flagged):
            self.add("pressure_bar", "stuck", a, b, "refused", f"pressure within "
                     f"{lim.stuck_pressure_span_bar:g} bar of {np.median(p[a:b]):.2f} while "
                     f"{why}")

    def _slip(self) -> np.ndarray:
        return normalized_slip(self.x["speed_in_rad_s"], self.x["speed_out_rad_s"])

    @staticmethod
    def _constant_runs(x: np.ndarray, min_len: int) -> list[tuple[int, int]]:
        """Runs of exactly equal samples, at least ``min_len`` long."""
        same = np.concatenate([[False], np.diff(x) == 0])
        return [(a - 1, b) for a, b in _runs(same) if b - a + 1 >= min_len]

    def stuck_speeds(self) -> None:
        lim = self.lim
        far = lim.dropout_far_rad_s
        p = self.x["pressure_bar"]
        for ch in SPEEDS:
            x = self.x[ch]
            other = self.x["speed_out_rad_s" if ch == "speed_in_rad_s" else "speed_in_rad_s"]
            for a, b in self._constant_runs(x, self.s(lim.stuck_speed_min_s)):
                v = x[a]
                if abs(v) < far:
                    continue
                if ch == "speed_out_rad_s":
                    slipping = np.median(other[a:b]) - v >= far
                    moves = float(np.ptp(p[a:b]))
                    if slipping and moves >= lim.stuck_speed_pressure_span_bar:
                        self.add(ch, "stuck", a, b, "refused", f"output speed held at "
                                 f"{v:.2f} rad/s while slipping and the pressure moves by "
                                 f"{moves:.1f} bar")
                else:
                    moves = float(np.ptp(other[a:b]))
                    if moves >= far and float(np.min(other[a:b])) <= v - far:
                        self.add(ch, "stuck", a, b, "refused", f"input speed held at "
                                 f"{v:.2f} rad/s while the clutch slips and the output moves "
                                 f"by {moves:.1f} rad/s")

    def stuck_current(self) -> None:
        lim = self.lim
        i = self.x["current_a"]
        lo, hi = float(i.min()), float(i.max())
        for a, b in self._constant_runs(i, self.s(lim.stuck_current_min_s)):
            if i[a] in (lo, hi) and lo != hi:
                continue  # saturated at a limit of the driver
            reason = self._command_moves(a, b)
            if reason is not None:
                self.add("current_a", "stuck", a, b, "refused", f"current held at "
                         f"{i[a]:.3f} A while {reason}")

    # -- 6 -----------------------------------------------------------------------------------
    def frozen(self) -> None:
        prev = self.previous
        for ch in ("pressure_bar", "current_a", *SPEEDS):
            x = np.asarray(getattr(self.m, ch), dtype=float)
            speed = ch in SPEEDS
            factor = 1 if speed or not self.below_resolution(ch) else \
                self.lim.quantised_frozen_factor
            hit = None
            k0 = self.compare_from
            if prev is not None and k0 < min(x.size, len(getattr(prev, ch))):
                y = np.asarray(getattr(prev, ch), dtype=float)
                hit = self._equal_run(x[k0:y.size], y[k0:x.size], speed, factor)
                if hit is not None:
                    a, b = hit[0] + k0, hit[1] + k0
                    self.add(ch, "frozen", a, b, "refused", f"{b - a} samples equal to the "
                             "previous record")
                    continue
            if not speed:
                hit = self._replay(x, factor)
                if hit is not None:
                    a, b, lag = hit
                    self.add(ch, "frozen", a, b, "refused", f"{b - a} samples repeat the "
                             f"record {lag} samples earlier")

    def _equal_run(self, x: np.ndarray, y: np.ndarray, speed: bool, factor: int = 1
                   ) -> tuple[int, int] | None:
        lim = self.lim
        for a, b in _runs(x == y):
            seg = x[a:b]
            if speed:
                if b - a >= lim.frozen_speed_min_samples \
                        and np.ptp(seg) >= lim.frozen_speed_range_rad_s:
                    return a, b
            elif b - a >= factor * lim.frozen_min_samples and self._distinct(seg):
                return a, b
        return None

    def _distinct(self, seg: np.ndarray) -> bool:
        return np.unique(seg).size >= self.lim.frozen_min_distinct

    def _replay(self, x: np.ndarray, factor: int = 1) -> tuple[int, int, int] | None:
        lim = self.lim
        need = factor * lim.frozen_min_samples
        lags: Iterable[int] = range(lim.frozen_min_lag, self.n - need + 1)
        if lim.frozen_min_distinct >= 2 and need >= 2:
            lags = _repeat_lags(x, need, lim.frozen_min_lag)
        for lag in lags:
            eq = x[lag:] == x[:-lag]
            if eq.sum() < need:
                continue
            for a, b in _runs(eq):
                if b - a >= need and self._distinct(x[a + lag:b + lag]):
                    return a + lag, b + lag, lag
        return None

    # -- 7 -----------------------------------------------------------------------------------
    def offsets(self) -> None:
        lim = self.lim
        if self.u is not None:  # samples 0..k0 are taken before command sample k0 acts
            nz = np.flatnonzero(self.u != 0)
            rest = {"pressure_bar": int(nz[0]) if nz.size else self.n - 1}
        else:
            rest = {"pressure_bar": int(math.floor(lim.offset_rest_s / self.ts + 1e-9))}
        rest["current_a"] = rest["pressure_bar"] if self.u is not None else 0
        for ch, flag, fix_max, unit in (
                ("pressure_bar", lim.offset_max_bar, lim.offset_repair_max_bar, "bar"),
                ("current_a", lim.offset_max_a, lim.offset_repair_max_a, "A")):
            b = rest[ch] + 1
            est = float(np.median(self.x[ch][:b]))
            if abs(est) <= flag:
                continue
            if abs(est) <= fix_max:
                self.x[ch] = self.x[ch] - est
                self.add(ch, "offset", 0, self.n, "repaired", f"reads {est:+.3f} {unit} at "
                         f"rest (first {b} samples): subtracted")
            else:
                self.add(ch, "offset", 0, self.n, "refused", f"reads {est:+.3f} {unit} at "
                         f"rest (first {b} samples), more than {fix_max:g} {unit}")

    # -- 8 -----------------------------------------------------------------------------------
    def scale(self) -> None:
        lim = self.lim
        w_in, w_out = self.x["speed_in_rad_s"], self.x["speed_out_rad_s"]
        if np.all(np.abs(w_in) < lim.dropout_far_rad_s):
            self.add("speed_in_rad_s", "scale", 0, self.n, "refused",
                     f"below {lim.dropout_far_rad_s:g} rad/s throughout: a clutch engages "
                     "a turning drum (a dead sensor or harness?)")
            return
        longest = self.s(lim.scale_max_s)
        over = (w_in >= lim.dropout_far_rad_s) & (
            w_out > (1.0 + lim.overspeed_max_fraction) * w_in)
        transient = self.s(lim.scale_transient_max_s)
        for a, b in _runs(over):
            if b - a > longest and (b >= self.n - 1 or b - a > transient):
                ratio = float(np.max(w_out[a:b] / w_in[a:b]))
                self.add("speed_out_rad_s", "scale", a, b, "refused",
                         f"up to {ratio:.3g} times the input speed for {b - a} samples: a "
                         "clutch cannot drive its hub faster than its drum (a unit or "
                         "scaling error, rpm for rad/s?)")
                break
        for ch in SPEEDS:
            neg = self.x[ch] < -lim.dropout_far_rad_s
            for a, b in _runs(neg):
                if b - a > longest:
                    self.add(ch, "scale", a, b, "refused",
                             f"reads down to {float(np.min(self.x[ch][a:b])):.3g} rad/s for "
                             f"{b - a} samples: a reversed sensor or sign?")
                    break


def _validate(m: Measurement) -> dict[str, np.ndarray]:
    if not isinstance(m, Measurement):
        raise ValueError(f"expected a plant.interface.Measurement, got {type(m).__name__}")
    raw = {f.name: np.asarray(getattr(m, f.name)) for f in fields(m)}
    odd = [k for k, v in raw.items() if v.dtype.kind not in "biuf"]
    if odd:
        raise ValueError(f"measurement channels must be real numbers; not: {', '.join(odd)}")
    arrays = {k: v.astype(float, copy=False) for k, v in raw.items()}
    bad = [k for k, v in arrays.items() if v.ndim != 1]
    if bad:
        raise ValueError(f"measurement channels must be 1-D; not: {', '.join(bad)}")
    n = arrays["t"].size
    sizes = {k: v.size for k, v in arrays.items()}
    if len(set(sizes.values())) != 1:
        raise ValueError(f"measurement channels differ in length: {sizes}")
    t = arrays["t"]
    if not np.all(np.isfinite(t)):
        raise ValueError("measurement time stamps contain NaN or inf")
    if n >= 2:
        dt = np.diff(t)
        if np.any(dt <= 0) or np.ptp(dt) > 0.05 * float(np.median(dt)):
            raise ValueError("measurement time stamps must increase with a uniform step")
        if abs(float(t[0])) > 0.5 * float(dt[0]):
            # every time the controller learns (contact, lock-up) is read from t: a record
            # on another origin would move them all and drive the laws the wrong way
            raise ValueError(f"measurement time stamps start at {float(t[0]):g} s; they must "
                             "start at 0 when the command starts (plant.interface)")
    return arrays


def _command_on_grid(command, command_sample_time_s, n: int, ts: float,
                     name: str = "command") -> np.ndarray | None:
    """``command`` (one value per ``command_sample_time_s``, held) on the record's grid of
    ``n`` samples of ``ts``; beyond its end it holds its last value. None for None."""
    if command is None:
        return None
    try:
        raw = np.asarray(command)
        cts = float(command_sample_time_s)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers and command_sample_time_s a number "
                         "(required with a command)") from None
    if raw.ndim != 1 or raw.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be a 1-D array of real numbers, got "
                         f"{raw.ndim}-D {raw.dtype}")
    u = raw.astype(float)
    if u.size == 0 or not np.all(np.isfinite(u)):
        raise ValueError(f"{name} must be non-empty and finite")
    if not (math.isfinite(cts) and cts > 0):
        raise ValueError(f"command_sample_time_s must be > 0, got {command_sample_time_s!r}")
    idx = np.minimum((np.arange(n) * ts / cts + 1e-9).astype(int), u.size - 1)
    return u[idx]


def check_measurement(m: Measurement, *, command: np.ndarray | None = None,
                      command_sample_time_s: float | None = None,
                      command_kind: str = "pressure", previous: Measurement | None = None,
                      previous_command: np.ndarray | None = None,
                      limits: PlausibilityLimits = PlausibilityLimits()
                      ) -> PlausibilityReport:
    """Check one engagement's measurement; repair what can be repaired, say what was done.

    Parameters
    ----------
    m : Measurement
        The engagement as the sensors saw it.
    command : array_like, optional
        The command sent (bar for ``command_kind="pressure"``, A for ``"current"``); without
        it the stuck-pressure test relies on the slip and the rest window is the first
        ``offset_rest_s``.
    command_sample_time_s : float, optional
        Sample time of ``command``, s (required with a command).
    command_kind : {"pressure", "current"}
        What the command is.
    previous : Measurement, optional
        The previous engagement's (raw) measurement, for the frozen-record test.
    previous_command : array_like, optional
        The command of ``previous`` (same kind and sample time as ``command``; a shorter
        one holds its last value). With it the two records are compared only from the
        first sample at which the two commands differ: up to there a deterministic,
        noise-free bench (a simulator) repeats its record to the bit, and under the same
        command throughout it is not compared at all (a frozen sensor is then not seen by
        this test). Needs ``previous`` and ``command``.
    limits : PlausibilityLimits
        Thresholds.

    Returns
    -------
    PlausibilityReport

    Raises
    ------
    ValueError
        For a measurement that is not one (channels of different lengths, fewer than
        ``limits.min_samples`` samples, bad time stamps), a bad command, or a record
        shorter than the command (another engagement's, or another time base).
    """
    if not isinstance(limits, PlausibilityLimits):
        raise ValueError(f"limits must be PlausibilityLimits, got {type(limits).__name__}")
    arrays = _validate(m)
    if not all(type(getattr(m, k)) is np.ndarray and getattr(m, k).dtype == np.float64
               for k in arrays):
        m = replace(m, **arrays)  # lists or integer arrays: float arrays from here on
    n = m.t.size
    if n < limits.min_samples:
        raise ValueError(f"measurement has {n} samples; at least {limits.min_samples} needed")
    if command_kind not in COMMAND_KINDS:
        raise ValueError(f"command_kind must be one of {COMMAND_KINDS}, got {command_kind!r}")
    if previous is not None and not isinstance(previous, Measurement):
        raise ValueError("previous must be a Measurement or None")
    ts = float(m.t[1] - m.t[0])
    u = _command_on_grid(command, command_sample_time_s, n, ts)
    if u is not None:
        span = np.asarray(command).size * float(command_sample_time_s)
        if n * ts < span - 1.5 * ts:
            raise ValueError(f"the record spans {n * ts:g} s, the command {span:g} s: the "
                             "measurement is not of this command (or not on its time base)")
    c = _Checker(m, u, command_kind, previous, limits)
    if previous_command is not None and (previous is None or u is None):
        raise ValueError("previous_command is the command of previous: it needs previous "
                         "and command")
    if previous is not None and previous_command is not None and u is not None:
        u_prev = _command_on_grid(previous_command, command_sample_time_s, n, ts,
                                  "previous_command")
        differs = np.flatnonzero(u != u_prev)
        c.compare_from = int(differs[0]) if differs.size else n
    for ch in CHANNELS:
        c.nan(ch)
    for ch in (*SPEEDS, "pressure_bar"):
        c.dropouts(ch)
    for ch in CHANNELS:
        c.spikes(ch)
    for ch in ("pressure_bar", "current_a", *SPEEDS):
        c.rates(ch)
    c.stuck_pressure()
    c.stuck_speeds()
    c.stuck_current()
    c.frozen()
    c.offsets()
    c.scale()
    findings = tuple(c.findings)
    if any(f.action == "refused" for f in findings):
        return PlausibilityReport(m, findings, "refused")
    if findings:
        repaired = replace(m, **{ch: c.x[ch] for ch in CHANNELS})
        return PlausibilityReport(repaired, findings, "repaired")
    return PlausibilityReport(m, (), "ok")
