"""Open-loop command profiles: the plain fill pulse + ramp a calibration engineer starts from."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ilc.config import FeedforwardProfile


def fill_ramp_profile(*, fill_level: float = 1.2, fill_s: float = 0.08,
                      hold_level: float = 0.36, hold_s: float = 0.15,
                      ramp_to: float = 0.8, ramp_s: float = 1.0,
                      end_level: float = 1.2, end_s: float = 0.4,
                      sample_time_s: float = 0.01) -> np.ndarray:
    """Fill pulse, hold just above the kiss point, linear ramp, then full command.

    The default (in A) suits the default bench: 80 ms at full current fills most of the
    3 mm stroke, the piston creeps onto the plates at 0.36 A (~3.6 bar, kiss point 3 bar),
    the ramp synchronises an 8.4 kg m2 load in about 0.6 s.

    Levels are in command units (A for a current command, bar for a pressure command);
    durations in s. Returns one value per ``sample_time_s``.
    """
    return FeedforwardProfile(segments=(
        (fill_level, fill_level, fill_s), (hold_level, hold_level, hold_s),
        (hold_level, ramp_to, ramp_s), (end_level, end_level, end_s))).command(sample_time_s)


def step_profile(*, level: float = 0.6, duration_s: float = 2.0,
                 sample_time_s: float = 0.01) -> np.ndarray:
    """A constant command from t = 0 (a current or pressure step)."""
    return np.full(int(round(duration_s / sample_time_s)), level)


def load_profile(path: str | Path, key: str | None = None) -> np.ndarray:
    """Read a command from ``.npy``, an array ``key`` of ``.npz``, or a text/CSV file with
    one value per line.

    Raises ``ValueError`` naming the file if it is missing, damaged, not a column of real
    numbers (complex, text, structured or object arrays are refused, never cast), larger
    than :data:`experiments.results.MAX_ARRAY_ELEMENTS`, or an ``.npz`` without ``key``.
    """
    from experiments.results import load_arrays

    path = Path(path)
    if not path.exists():
        raise ValueError(f"profile file not found: {path}")
    if path.suffix.lower() == ".npz":
        arrays = load_arrays(path)  # headers checked: no pickle, complex or giant arrays
        names = list(arrays)
        values = arrays.get(key) if key is not None else None
        if values is None:
            hint = ", ".join(k for k in names if k.endswith("_command")) or ", ".join(names[:5])
            raise ValueError(f"{path} is an .npz: name its array with --key (got {key!r}; "
                             f"it has {hint})")
    elif path.suffix.lower() == ".npy":
        if key is not None:
            raise ValueError(f"{path} is an .npy, a single array: --key {key} names an array "
                             "of an .npz")
        values = load_arrays(path)[""]
    else:
        try:
            with warnings.catch_warnings():  # an empty file: said below, in one line
                warnings.simplefilter("ignore", UserWarning)
                values = np.loadtxt(path, delimiter="," if path.suffix == ".csv" else None,
                                    ndmin=1)
        except (ValueError, OSError) as exc:
            raise ValueError(f"profile file {path} is not a column of numbers: {exc}") \
                from exc
    values = np.asarray(values, dtype=float)
    if values.ndim != 1 or values.size == 0:
        raise ValueError(f"profile file {path} must hold one column of numbers")
    return values
