"""Cutting an engagement batch into the segments the three models are estimated from.

The high level holds three models (core paper, section IV): the filling-phase pressure, the
slip-phase pressure and the slip. "Each of the three estimation algorithms uses only a part of
the measured data, corresponding to the conditions under which they will be used to predict
the outputs in the optimization problem." With ``switch_index`` the first sample of the slip
phase (the contact sample, ``K1`` in the optimiser):

* filling pressure: ``u[0:switch]``, ``pressure[0:switch]``, starting at rest (default past
  values: at rest at the model's offsets);
* slip-phase pressure: ``u[switch:end]``, ``pressure[switch:end]``, with the measured
  pressures ``pressure[switch-nf:switch]`` and inputs ``u[switch-(nb+nk-1):switch]`` before
  the switch as past values;
* slip: ``u[switch:end]``, ``slip[switch:end]``, with the measured slips before the switch
  as past values (``slip_past="measured"``; ``"held"`` holds the slip at the switch) and the
  actual inputs before the switch as ``u_past``.

Every :class:`Segment` goes straight into the estimator::

    seg = split_engagement(u, p, s, switch_index=k1)
    est_fill.update(seg.filling_pressure.u, seg.filling_pressure.y,
                    y_past=seg.filling_pressure.y_past, u_past=seg.filling_pressure.u_past)

The models run at 10 ms while the bench samples at 1 kHz: :func:`block_average` decimates
the sensor signals first.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "EngagementSegments",
    "Segment",
    "block_average",
    "contact_index_from_time",
    "lockup_index",
    "split_engagement",
]

#: slip below which the clutch counts as locked up (DESIGN.md: engagement ends when the slip
#: stays below 0.01)
LOCKUP_SLIP = 0.01


def block_average(x: Any, factor: int) -> np.ndarray:
    """Decimate by averaging consecutive blocks of ``factor`` samples (along axis 0).

    Output sample ``k`` is the mean of ``x[k*factor:(k+1)*factor]``: for a command held over
    ``factor`` sensor samples (zero-order hold at the model's sample time) it is the mean
    response over the command sample's interval. A trailing incomplete block is dropped.

    Parameters
    ----------
    x : array_like, shape (N,) or (N, m)
        Signal(s), e.g. 1 kHz sensor data.
    factor : int
        Block length (e.g. 10 for 1 kHz -> 10 ms).

    Returns
    -------
    ndarray, shape (N // factor,) or (N // factor, m)

    Raises
    ------
    ValueError
        If ``factor`` is not a positive integer, ``x`` is not 1-D/2-D or shorter than
        ``factor``.
    """
    if isinstance(factor, bool) or not isinstance(factor, int | np.integer) or factor < 1:
        raise ValueError(f"factor must be a positive integer, got {factor!r}")
    arr = np.asarray(x, dtype=float)
    if arr.ndim not in (1, 2):
        raise ValueError(f"x must be a 1-D or 2-D array, got shape {arr.shape}")
    n_blocks = arr.shape[0] // int(factor)
    if n_blocks == 0:
        raise ValueError(f"x has {arr.shape[0]} samples, fewer than factor={factor}")
    trimmed = arr[:n_blocks * int(factor)]
    return trimmed.reshape(n_blocks, int(factor), *arr.shape[1:]).mean(axis=1)


def contact_index_from_time(
    t_contact_s: float, sample_time_s: float, *, t0_s: float = 0.0
) -> int:
    """Index of the first sample at or after the contact time.

    ``ceil((t_contact_s - t0_s) / sample_time_s)`` (with a 1e-9 relative tolerance so that a
    contact exactly on a sample gives that sample). Use it as ``switch_index``.

    Parameters
    ----------
    t_contact_s : float
        Detected contact time (``t_start``), s.
    sample_time_s : float
        Sample time of the (decimated) data, s.
    t0_s : float, default 0
        Time of sample 0, s.

    Raises
    ------
    ValueError
        For a non-finite or earlier-than-``t0_s`` contact time or a non-positive sample time.
    """
    if not np.isfinite(t_contact_s):
        raise ValueError(f"t_contact_s must be finite, got {t_contact_s!r}")
    if not (np.isfinite(sample_time_s) and sample_time_s > 0):
        raise ValueError(f"sample_time_s must be positive and finite, got {sample_time_s!r}")
    if not np.isfinite(t0_s):
        raise ValueError(f"t0_s must be finite, got {t0_s!r}")
    k = (t_contact_s - t0_s) / sample_time_s
    if k < -1e-9:
        raise ValueError(f"t_contact_s={t_contact_s!r} is before t0_s={t0_s!r}")
    return max(int(np.ceil(k - 1e-9 * max(1.0, abs(k)))), 0)


@dataclass(frozen=True)
class Segment:
    """One estimation segment: arguments for ``est.update(u, y, y_past=..., u_past=...)``.

    Attributes
    ----------
    name : str
        ``"filling_pressure"``, ``"slip_pressure"`` or ``"slip"``.
    u, y : ndarray
        Input and output of the segment.
    y_past, u_past : float, ndarray or None
        Past values before the segment (see :meth:`OutputErrorModel.simulate`); None: at rest
        at the model's offsets.
    start, stop : int
        The segment is ``[start, stop)`` of the engagement's samples.
    """

    name: str
    u: np.ndarray
    y: np.ndarray
    y_past: float | np.ndarray | None
    u_past: float | np.ndarray | None
    start: int
    stop: int

    def update_kwargs(self) -> dict[str, Any]:
        """``{"y_past": ..., "u_past": ...}`` for ``est.update(seg.u, seg.y, **kwargs)``."""
        return {"y_past": self.y_past, "u_past": self.u_past}


@dataclass(frozen=True)
class EngagementSegments:
    """The three segments of one engagement.

    Attributes
    ----------
    filling_pressure, slip_pressure, slip : Segment
        Data for the three models.
    switch_index : int
        First sample of the slip phase.
    end_index : int
        End (exclusive) of the slip-phase segments.
    """

    filling_pressure: Segment
    slip_pressure: Segment
    slip: Segment
    switch_index: int
    end_index: int


def _signal(x: Any, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {arr.shape}")
    return arr


def _index(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return int(value)


def _check_finite(x: np.ndarray, name: str, start: int, stop: int) -> None:
    bad = ~np.isfinite(x[start:stop])
    if np.any(bad):
        first = start + int(np.argmax(bad))
        raise ValueError(f"{name} has NaN or inf at index {first} (used range [{start}, {stop}))")


def lockup_index(slip: Any, start: int = 0, *, threshold: float = LOCKUP_SLIP) -> int | None:
    """First index ``>= start`` from which the slip stays below ``threshold``, or None."""
    s = _signal(slip, "slip")
    above = ~(s[start:] < threshold)  # NaN counts as not locked
    if not np.any(above):
        return start
    last_above = start + int(np.nonzero(above)[0][-1])
    return last_above + 1 if last_above + 1 < s.size else None


def split_engagement(
    u: Any,
    pressure: Any,
    slip: Any,
    *,
    switch_index: int,
    end_index: int | None = None,
    nb: int = 3,
    nf: int = 3,
    nk: int = 1,
    lockup_margin: int = 5,
    slip_past: str = "measured",
) -> EngagementSegments:
    """Cut one engagement into the filling-pressure, slip-pressure and slip segments.

    Parameters
    ----------
    u : array_like, shape (N,)
        Command (valve current, A, or pressure command), on the models' time base.
    pressure : array_like, shape (N,)
        Measured pressure, bar.
    slip : array_like, shape (N,)
        Measured normalised slip (1 at rest, 0 synchronised).
    switch_index : int
        First sample of the slip phase (contact; see :func:`contact_index_from_time`).
        Must leave at least ``max(nf, nb + nk - 1)`` filling samples for the past values.
    end_index : int, optional
        End (exclusive) of the slip-phase segments. Default: the first index from which the
        slip stays below 0.01, plus ``lockup_margin`` samples (capped at ``N``), or ``N`` if
        the clutch never locks up.
    nb, nf, nk : int, default 3, 3, 1
        Structure of the models (sets how many past values are passed).
    lockup_margin : int, default 5
        Samples kept after lock-up.
    slip_past : {"measured", "held"}, default "measured"
        Past values of the slip segment: the measured slips just before the switch (the
        slip is already falling there; the optimiser assumes the line from 1 at contact to
        s1* at K1), or the slip at the switch held constant.

    Returns
    -------
    EngagementSegments

    Raises
    ------
    ValueError
        Naming the argument: lengths that differ, indices out of range, NaN/inf in the used
        part of a signal.
    """
    u_arr = _signal(u, "u")
    p_arr = _signal(pressure, "pressure")
    s_arr = _signal(slip, "slip")
    n = u_arr.size
    if p_arr.size != n or s_arr.size != n:
        raise ValueError(f"u, pressure and slip must have the same length, got {n}, "
                         f"{p_arr.size} and {s_arr.size}")
    if slip_past not in ("measured", "held"):
        raise ValueError(f"slip_past must be 'measured' or 'held', got {slip_past!r}")
    for name, val, low in (("nb", nb, 1), ("nf", nf, 0), ("nk", nk, 0),
                           ("lockup_margin", lockup_margin, 0)):
        if _index(val, name) < low:
            raise ValueError(f"{name} must be >= {low}, got {val!r}")
    k1 = _index(switch_index, "switch_index")
    n_past = max(nf, nb + nk - 1)
    if not (max(n_past, 1) <= k1 < n - 1):
        raise ValueError(f"switch_index must be in [{max(n_past, 1)}, {n - 2}] for {n} samples "
                         f"and {n_past} past values, got {switch_index!r}")
    _check_finite(s_arr, "slip", k1, k1 + 1)
    if end_index is None:
        lock = lockup_index(s_arr, k1)
        k_end = n if lock is None else min(lock + int(lockup_margin), n)
    else:
        k_end = _index(end_index, "end_index")
    if not (k1 + 2 <= k_end <= n):
        raise ValueError(f"end_index must be in [{k1 + 2}, {n}], got {k_end!r}")
    _check_finite(u_arr, "u", 0, k_end)
    _check_finite(p_arr, "pressure", 0, k_end)
    _check_finite(s_arr, "slip", k1, k_end)

    m_u = nb + nk - 1
    u_before = u_arr[k1 - m_u:k1].copy()
    filling = Segment("filling_pressure", u_arr[:k1].copy(), p_arr[:k1].copy(), None, None,
                      0, k1)
    slip_pressure = Segment("slip_pressure", u_arr[k1:k_end].copy(), p_arr[k1:k_end].copy(),
                            p_arr[k1 - nf:k1].copy(), u_before, k1, k_end)
    if slip_past == "measured":
        _check_finite(s_arr, "slip", k1 - nf, k1)
        s_past: float | np.ndarray = s_arr[k1 - nf:k1].copy()
    else:
        s_past = float(s_arr[k1])
    slip_seg = Segment("slip", u_arr[k1:k_end].copy(), s_arr[k1:k_end].copy(),
                       s_past, u_before.copy(), k1, k_end)
    return EngagementSegments(filling, slip_pressure, slip_seg, k1, k_end)
