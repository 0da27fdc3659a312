"""A folder of results that depend on the plant and the code only, kept between runs.

A robustness sweep is run again and again with another controller option or plant spread;
what does not depend on the controller is the same each time: the valve characterisation
of every plant (:mod:`experiments.valve`), the tuned feed-forward profiles and the
baselines (a)-(d) of the grid conditions, the yardstick's direct search among them
(:mod:`experiments.baselines`). With a cache folder these are computed once and read back
afterwards (``clutch-ilc sweep --cache DIR``, or the :data:`CACHE_ENV` environment
variable, which the sweep's local worker processes inherit; Dask workers elsewhere need it
in their own environment).

Entries are keyed by SHA-256 of what they depend on, the source code of the package
included (:func:`code_hash`): a changed line anywhere in ``plant``, ``identification``,
``ilc`` or ``experiments`` is another key, so a stale entry is never read. Files hold data
only (JSON here; the valve tables in NPZ read with ``allow_pickle=False``), are checked
against their key (a JSON entry also against the checksum of its value) before use, and a
damaged or foreign file is ignored (and logged), never executed.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

__all__ = ["CACHE_ENV", "LEGACY_CACHE_ENV", "cache_folder", "code_hash", "entry_key",
           "load_entry", "save_entry"]

CACHE_ENV = "CLUTCH_ILC_CACHE"
"""Environment variable naming the cache folder (unset or empty: no cache)."""

LEGACY_CACHE_ENV = "CLUTCH_ILC_VALVE_CACHE"
"""The name of version 0.3's valve-table cache variable, still read where
:data:`CACHE_ENV` is unset."""

_PACKAGES = ("plant", "identification", "ilc", "experiments")
SCHEMA = 1
"""Version of the JSON entries' layout (part of every key)."""


def cache_folder() -> Path | None:
    """The cache folder from the environment (:data:`CACHE_ENV`, else
    :data:`LEGACY_CACHE_ENV`); None where neither names one or the code cannot be hashed."""
    for name in (CACHE_ENV, LEGACY_CACHE_ENV):
        folder = os.environ.get(name, "").strip()
        if folder:
            return Path(folder) if code_hash() is not None else None
    return None


@lru_cache(maxsize=4)
def code_hash(packages: tuple[str, ...] = _PACKAGES) -> str | None:
    """SHA-256 of every ``.py`` file of ``packages`` (default the package's four parts;
    paths and bytes, sorted); None where a source cannot be read (then nothing is cached)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    try:
        for pkg in packages:
            for path in sorted((root / pkg).rglob("*.py")):
                h.update(path.relative_to(root).as_posix().encode())
                h.update(path.read_bytes())
    except OSError:
        return None
    return h.hexdigest()


def entry_key(kind: str, spec: Any) -> str:
    """SHA-256 of an entry's kind, its JSON-safe ``spec`` and :func:`code_hash`."""
    doc = {"schema": SCHEMA, "kind": kind, "code": code_hash(), "spec": spec}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, allow_nan=True).encode()).hexdigest()


def _digest(value: Any) -> str:
    """SHA-256 of a JSON value as the file holds it (NaN already ``null``)."""
    text = json.dumps(value, sort_keys=True, allow_nan=False, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _path(folder: Path, kind: str, key: str) -> Path:
    return folder / f"{kind}-{key[:40]}.json"


def load_entry(kind: str, spec: Any, folder: Path | None = None) -> Any | None:
    """The value cached for ``(kind, spec)``, or None (no cache folder, no entry, or a file
    that is not this entry: logged and ignored)."""
    folder = cache_folder() if folder is None else folder
    if folder is None:
        return None
    key = entry_key(kind, spec)
    path = _path(folder, kind, key)
    if not path.exists():
        return None
    try:
        if not path.is_file():  # a folder or a pipe named like an entry: open() would wait
            raise ValueError("it is not a regular file")
        doc = json.loads(path.read_text())
        if not isinstance(doc, dict) or doc.get("key") != key or doc.get("kind") != kind \
                or "value" not in doc:
            raise ValueError("the file is not this entry")
        if doc.get("sha256") != _digest(doc["value"]):
            raise ValueError("its value does not match its checksum")
        return doc["value"]
    except (OSError, ValueError, RecursionError) as exc:  # RecursionError: nested too deep
        log.warning("ignoring the cache file %s: %s", path, exc)
        return None


def save_entry(kind: str, spec: Any, value: Any, folder: Path | None = None) -> Path | None:
    """Keep ``value`` (JSON-safe) for ``(kind, spec)``; the file, or None without a cache
    folder or where it cannot be written (logged: a cache never fails a run)."""
    from experiments.results import _clean, _json_default, save_json

    folder = cache_folder() if folder is None else folder
    if folder is None:
        return None
    key = entry_key(kind, spec)
    path = _path(folder, kind, key)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        clean = json.loads(json.dumps(_clean(value), default=_json_default, allow_nan=False))
        save_json(path, {"kind": kind, "key": key, "sha256": _digest(clean), "value": clean})
    except (OSError, ValueError, TypeError) as exc:
        log.warning("could not write the cache file %s: %s", path, exc)
        return None
    return path
