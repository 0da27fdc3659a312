"""Result files: traces (npz), tables (csv) and summaries (json), written atomically."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import fields
from pathlib import Path

import numpy as np

from plant.interface import Engagement

MAX_ARRAY_ELEMENTS = 50_000_000
"""Largest array read from a file someone may have sent (400 MB of float64; a campaign's
longest trace has a few thousand samples): :func:`load_arrays` refuses a header that asks
for more before it allocates anything."""

ARRAY_KINDS = "biuf"
"""dtype kinds :func:`load_arrays` accepts by default: bool, integers, real floats (no
complex, strings, structured or object arrays)."""


def _checked_header(fh, name: str, kinds: str, max_elements: int) -> None:
    """Read and check an ``.npy`` header from ``fh`` (left at the data); ValueError."""
    fmt = np.lib.format
    version = fmt.read_magic(fh)
    if version == (1, 0):
        shape, _, dtype = fmt.read_array_header_1_0(fh)
    elif version in ((2, 0), (3, 0)):
        shape, _, dtype = fmt.read_array_header_2_0(fh)
    else:
        raise ValueError(f"{name}: .npy format version {version} is not supported")
    if dtype.hasobject:
        raise ValueError(f"{name} holds Python objects (a pickle, which is never loaded); "
                         "real numbers are expected")
    if dtype.kind not in kinds or dtype.fields is not None or dtype.subdtype is not None:
        raise ValueError(f"{name} holds {dtype} data; real numbers are expected")
    if math.prod(shape) > max_elements:
        raise ValueError(f"{name} declares {math.prod(shape)} elements (shape {shape}), more "
                         f"than the {max_elements} accepted")


def load_arrays(source: str | Path | bytes, *, kinds: str = ARRAY_KINDS,
                name: str | None = None) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` (a path or its bytes), or of an ``.npy`` path as ``{"": a}``,
    read defensively: every header is checked (dtype kind in ``kinds``, at most
    :data:`MAX_ARRAY_ELEMENTS` elements) before its data is read, pickles are never
    loaded, and a damaged, truncated or crafted file is a ``ValueError`` naming it, not a
    traceback or an allocation of terabytes.

    Parameters
    ----------
    source : path or bytes
        The file, or the bytes of an ``.npz``.
    kinds : str
        dtype kinds accepted (:data:`ARRAY_KINDS`; a file holding text adds ``"U"``).
    name : str, optional
        What the messages call the file (default: its path; for bytes, "the data").
    """
    import io
    import zipfile
    import zlib

    if name is None:
        name = "the data" if isinstance(source, bytes) else str(source)
    max_elements = MAX_ARRAY_ELEMENTS
    try:
        if not isinstance(source, bytes) and Path(source).suffix.lower() == ".npy":
            with open(source, "rb") as fh:
                _checked_header(fh, name, kinds, max_elements)
                fh.seek(0)
                return {"": np.load(fh, allow_pickle=False)}
        out: dict[str, np.ndarray] = {}
        with zipfile.ZipFile(io.BytesIO(source) if isinstance(source, bytes) else source) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                key = info.filename[:-4]
                with zf.open(info) as fh:
                    _checked_header(fh, f"{name}[{key}]", kinds, max_elements)
                with zf.open(info) as fh:
                    out[key] = np.lib.format.read_array(fh, allow_pickle=False)
        return out
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, MemoryError,
            NotImplementedError, RuntimeError) as exc:  # RuntimeError: zipfile's encrypted
        raise ValueError(f"cannot read {name}: {type(exc).__name__}: {exc}") from None
    except ValueError as exc:
        if name in str(exc):
            raise
        raise ValueError(f"cannot read {name}: {exc}") from None


def engagement_arrays(e: Engagement, prefix: str = "") -> dict[str, np.ndarray]:
    """Flatten an engagement into named arrays: ``measured_*``, ``true_*`` and the command."""
    out: dict[str, np.ndarray] = {
        f"{prefix}command": np.asarray(e.command, dtype=float),
        f"{prefix}command_sample_time_s": np.asarray(e.command_sample_time_s),
    }
    for f in fields(e.measurement):
        out[f"{prefix}measured_{f.name}"] = np.asarray(getattr(e.measurement, f.name))
    if e.truth is not None:
        for f in fields(e.truth):
            out[f"{prefix}true_{f.name}"] = np.asarray(getattr(e.truth, f.name))
    return out


def _proc_umask() -> int | None:
    """The umask from ``/proc/self/status`` (Linux >= 4.7), read without changing it."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return None


_IMPORT_UMASK = _proc_umask()
if _IMPORT_UMASK is None:  # elsewhere: set and restore it once, at import
    _IMPORT_UMASK = os.umask(0o022)
    os.umask(_IMPORT_UMASK)


def _file_mode() -> int:
    """Mode of a new result file: ``0o666`` less the umask, as ``open()`` would create it.

    The umask is read per write where Linux tells it (never changed, so threads are
    safe), else the one at import.
    """
    umask = _proc_umask()
    return 0o666 & ~(_IMPORT_UMASK if umask is None else umask)


def _atomic_write(path: Path, write) -> None:
    """Write ``path`` through ``write(tmp)`` on a temporary file renamed over it.

    No half-written file after a kill; the file gets the mode ``open()`` would give it
    (``mkstemp`` creates 0600).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with contextlib.suppress(OSError):  # a file system without modes: keep mkstemp's
            os.fchmod(fd, _file_mode())
    finally:
        os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_npz(path: str | Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write arrays to a compressed ``.npz`` atomically (no half-written file on a kill)."""
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    _atomic_write(Path(path), write)


def _json_default(v):
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return None if not math.isfinite(float(v)) else float(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


def save_json(path: str | Path, data: Mapping) -> None:
    """Write JSON atomically; NaN and inf become ``null``."""
    text = json.dumps(_clean(dict(data)), indent=2, default=_json_default, allow_nan=False)
    _atomic_write(Path(path), lambda tmp: tmp.write_text(text + "\n"))


def save_csv(path: str | Path, rows: Iterable[Mapping], columns: list[str]) -> None:
    """Write rows (dicts) as CSV with a header, atomically.

    Floats with 15 significant digits (:data:`CSV_FLOAT_FORMAT`: ``0.824``, not the
    ``0.8240000000000001`` of ``repr``; a float has 15-17, so a value read back is within
    1e-15 relative of the one written); NaN, inf and None are written as ``nan``.
    """
    rows = list(rows)

    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({c: _fmt(r.get(c, math.nan)) for c in columns})
    _atomic_write(Path(path), write)


CSV_FLOAT_FORMAT = ".15g"
"""Format of floats in CSV files: the 15 significant digits every double holds exactly
(the shortest ``repr`` shows binary noise such as ``0.8240000000000001``)."""


def tidy(v: float) -> float:
    """``v`` with 15 significant digits (:data:`CSV_FLOAT_FORMAT`): ``0.824`` for
    ``0.8240000000000001``; non-finite values unchanged. For summaries a reader reads, not
    for data that must round-trip bit for bit (models)."""
    f = float(v)
    return float(format(f, CSV_FLOAT_FORMAT)) if math.isfinite(f) else f


def _fmt(v):
    if isinstance(v, float | np.floating):
        return "nan" if not math.isfinite(float(v)) else format(float(v), CSV_FLOAT_FORMAT)
    if v is None:
        return "nan"
    return v
