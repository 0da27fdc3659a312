"""Campaign checkpoints without pickle: the state as JSON, the traces as NPZ, checksums.

``checkpoint.json`` holds everything but the signals: the schema version, the campaign's
rows and progress, its description, the bench's noise state (``Bench.get_state()``) and the
controller's learned state (:meth:`ilc.LearningController.state_dict`), with the SHA-256 of
that content and of every trace file (read with ``allow_pickle=False``). A checkpoint that
fails a checksum, has another schema, or comes from the pickle format of version 0.1 is
refused with a message; nothing in a checkpoint is ever executed.

Schema 3 (this version writes it; schemas 1 and 2 are still read) keeps the traces of each
engagement (the signals named ``itNN_...``) in a file of their own,
``checkpoint.traces/itNN.<sha256 prefix>.npz``, packed as one flat array per dtype with an
index of ``[name, dtype, shape, offset]`` per signal in the JSON. The checkpoint is
rewritten after every engagement; the traces of the engagements before it are already on
disk, so a save writes one engagement's traces and the JSON, whatever the campaign's length
(schema 2 rewrote every trace each time: quadratic in the iterations). Schema 2 had one
``checkpoint.npz``; schema 1 one NPZ member per signal.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from experiments.results import _atomic_write, load_arrays
from ilc import LearningController
from plant import BenchConfig

SCHEMA = 3
READS = (1, 2, 3)
"""Schemas :func:`load` reads (1: one NPZ member per signal; 2: one packed NPZ)."""
JSON_NAME = "checkpoint.json"
TRACES_DIR = "checkpoint.traces"
"""Folder of the schema-3 trace files, one per engagement."""
NPZ_NAME = "checkpoint.npz"
NEXT_NPZ_NAME = "checkpoint.next.npz"
"""The trace files of schemas 1 and 2 (read; removed once a schema-3 checkpoint stands)."""
OLD_PICKLE = "checkpoint.pkl"
KIND = "clutch-ilc campaign checkpoint"


@dataclass
class CampaignState:
    """Everything needed to continue a campaign exactly where it stopped.

    Attributes
    ----------
    controller : LearningController
        The controller with its models, gamma and p1.
    iterations : int
        Optimised engagements to run after the feed-forward one.
    meta : dict
        What the result files say about the campaign: ``temperature_c``, ``inertia_kgm2``,
        ``seed``, ``inner_loop``, ``bench`` (None where unknown).
    bench_state : dict or None
        The bench's ``get_state()`` after the last engagement (None: it has none).
    rows : list of dict
        One row of ``iterations.csv`` per engagement so far.
    traces : dict of ndarray
        Signals of every engagement so far (``traces.npz``).
    done : int
        Optimised engagements completed.
    feedforward_done : bool
        Whether the feed-forward engagement (iteration 0) has run.
    jerk_limit : float
        The comfort limit as output jerk, rad/s^3.
    models : list of dict
        One record per engagement so far, JSON-safe: the models, gamma and p1 after it
        (:func:`experiments.export.iteration_record`; ``models.json``, ``results.mat``).
        Optional in a schema-1 checkpoint (empty in one written before it existed).
    """

    controller: LearningController
    iterations: int
    meta: dict[str, Any] = field(default_factory=dict)
    bench_state: dict | None = None
    rows: list[dict] = field(default_factory=list)
    traces: dict[str, np.ndarray] = field(default_factory=dict)
    done: int = 0
    feedforward_done: bool = False
    jerk_limit: float = math.nan
    models: list[dict] = field(default_factory=list)
    _blocks: dict[str, tuple] = field(default_factory=dict, repr=False, compare=False)
    """The trace files this state's traces are on disk in, per group: ``(names, the arrays,
    entry of the JSON)``; :func:`save` writes a group again when its names or array objects
    change (a trace, once saved, is not changed in place: the campaign only adds traces).
    Not part of the campaign's state."""
    _validated: tuple | None = field(default=None, repr=False, compare=False)
    """``(rows, models, (done, len(rows), len(models)), validation)``: the last
    :func:`experiments.validation.validate_campaign` of this state, reused while its rows and
    model records are the same lists of the same lengths
    (:func:`experiments.campaign.validation_of`). Not part of the campaign's state."""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _canonical(doc: dict) -> bytes:
    return json.dumps(doc, sort_keys=True, allow_nan=True, separators=(",", ":")).encode()


def _meta_out(meta: dict) -> dict:
    out = dict(meta)
    cfg = out.get("bench_config")
    if isinstance(cfg, BenchConfig):
        out["bench_config"] = {"BenchConfig": cfg.to_dict()}
    return out


def _meta_in(meta: dict) -> dict:
    out = dict(meta)
    cfg = out.get("bench_config")
    if isinstance(cfg, dict) and set(cfg) == {"BenchConfig"}:
        out["bench_config"] = BenchConfig.from_dict(cfg["BenchConfig"])
    return out


def _rows_out(rows: list[dict]) -> list[dict]:
    def plain(v: Any) -> Any:
        if isinstance(v, np.integer):
            return int(v)
        if isinstance(v, np.floating):
            return float(v)
        return v
    return [{k: plain(v) for k, v in r.items()} for r in rows]


def _group(name: str) -> str:
    """The trace file a signal goes to: its engagement (``itNN``), else ``other``."""
    head = name.split("_", 1)[0]
    return head if head.startswith("it") and head[2:].isdigit() else "other"


def save(state: CampaignState, out: Path) -> None:
    """Write ``state`` to ``out``, so that a kill at any moment leaves a checkpoint to resume.

    The traces of each engagement go to a file named by its checksum in
    ``checkpoint.traces/``, written only when that engagement's arrays are not on disk yet
    (the campaign adds the traces of one engagement per save); then the JSON that names the
    files and their checksums replaces ``checkpoint.json``; last, trace files no JSON names
    any more are removed. Each step is atomic: killed before the JSON, the previous
    checkpoint stands with its files; killed after it, the new one does.
    """
    out = Path(out)
    tdir = out / TRACES_DIR
    groups: dict[str, dict[str, np.ndarray]] = {}
    for name, value in state.traces.items():
        groups.setdefault(_group(name), {})[name] = value
    entries = []
    for g, traces in groups.items():
        names, arrays = tuple(traces), tuple(traces.values())
        known = state._blocks.get(g)
        if (known is not None and known[0] == names
                and all(a is b for a, b in zip(known[1], arrays, strict=True))
                and (out / known[2]["file"]).exists()):
            entries.append(known[2])
            continue
        packed, index = pack_traces(traces)
        buf = io.BytesIO()
        np.savez(buf, **packed)
        blob = buf.getvalue()
        digest = _sha256(blob)
        rel = f"{TRACES_DIR}/{g}.{digest[:16]}.npz"
        _atomic_write(out / rel, lambda tmp, blob=blob: tmp.write_bytes(blob))
        entry = {"group": g, "file": rel, "sha256": digest, "index": index}
        state._blocks[g] = (names, arrays, entry)
        entries.append(entry)
    body = {
        "kind": KIND, "schema": SCHEMA, "iterations": state.iterations, "done": state.done,
        "feedforward_done": state.feedforward_done, "jerk_limit": state.jerk_limit,
        "meta": _meta_out(state.meta), "bench_state": state.bench_state,
        "rows": _rows_out(state.rows), "controller": state.controller.state_dict(),
        "models": state.models, "traces": entries,
    }
    canon = _canonical(body)
    text = '{"sha256": "' + _sha256(canon) + '", "checkpoint": ' + canon.decode() + "}\n"
    _atomic_write(out / JSON_NAME, lambda tmp: tmp.write_text(text))
    keep = {e["file"].split("/", 1)[1] for e in entries}
    if tdir.is_dir():  # and the temporary file of a write that a kill interrupted
        for f in [*tdir.glob("*.npz"), *tdir.glob(".*.tmp")]:
            if f.name not in keep:
                f.unlink(missing_ok=True)
    for old in (NPZ_NAME, NEXT_NPZ_NAME):  # a schema-2 campaign resumed by this version
        (out / old).unlink(missing_ok=True)


_PACKABLE = "biufc"
"""dtype kinds a packed trace may have: bool, integers, floats, complex (never objects)."""


def pack_traces(traces: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], list[list]]:
    """The traces as one flat array per dtype and an index of ``[name, dtype, shape,
    offset]`` (in the order of ``traces``); :func:`unpack_traces` inverts it exactly.

    Raises
    ------
    TypeError
        For a trace that is not numeric (an object array would need pickle).
    """
    parts: dict[str, list[np.ndarray]] = {}
    sizes: dict[str, int] = {}
    index: list[list] = []
    names: dict[np.dtype, str] = {}  # dtype.name is slow Python; a few dtypes, many signals
    for name, value in traces.items():
        a = np.asarray(value)
        if a.dtype.kind not in _PACKABLE:
            raise TypeError(f"trace {name!r} has dtype {a.dtype}: not a numeric signal")
        if not a.dtype.isnative:
            a = a.astype(a.dtype.newbyteorder("="))
        key = names.get(a.dtype)
        if key is None:
            key = names[a.dtype] = a.dtype.name
        off = sizes.get(key, 0)
        index.append([str(name), key, [int(n) for n in a.shape], off])
        parts.setdefault(key, []).append(a.reshape(-1))
        sizes[key] = off + a.size
    return {k: np.concatenate(v) for k, v in parts.items()}, index


def unpack_traces(packed: dict[str, np.ndarray], index: Any) -> dict[str, np.ndarray]:
    """The traces of :func:`pack_traces`' ``packed`` arrays and ``index``.

    Raises
    ------
    ValueError
        For an index that does not describe the arrays (a damaged or crafted checkpoint).
    """
    if not isinstance(index, list):
        raise ValueError("traces_index is not a list")
    out: dict[str, np.ndarray] = {}
    for entry in index:
        if not (isinstance(entry, list) and len(entry) == 4 and isinstance(entry[0], str)
                and entry[1] in packed and isinstance(entry[2], list)
                and all(type(n) is int and n >= 0 for n in entry[2])
                and type(entry[3]) is int and entry[3] >= 0):
            raise ValueError(f"bad traces_index entry {entry!r}")
        name, key, shape, off = entry
        flat = packed[key]
        size = math.prod(shape)
        if flat.ndim != 1 or off + size > flat.size:
            raise ValueError(f"traces_index entry {name!r} lies outside the packed {key} data")
        out[name] = flat[off:off + size].reshape(shape).copy()
    return out


def exists(out: Path) -> bool:
    """Whether ``out`` holds a checkpoint (of this format or the old one)."""
    return (Path(out) / JSON_NAME).exists() or (Path(out) / OLD_PICKLE).exists()


def load(out: Path) -> CampaignState:
    """The :class:`CampaignState` checkpointed in ``out``.

    Raises
    ------
    ValueError
        No checkpoint, an old (pickle) or foreign one, a failed checksum, or content this
        version cannot use; the message names the file.
    """
    out = Path(out)
    path = out / JSON_NAME
    if not path.exists():
        if (out / OLD_PICKLE).exists():
            raise ValueError(f"{out / OLD_PICKLE} is a checkpoint of clutch-ilc 0.1 (pickle, "
                             "which can run code): it is not read; start afresh with --force")
        raise ValueError(f"no campaign to resume in {out} ({JSON_NAME} not found)")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from None
    except RecursionError:
        raise ValueError(f"{path} nests its arrays or objects too deeply to be a "
                         "checkpoint") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("checkpoint"), dict):
        raise ValueError(f"{path} is not a clutch-ilc campaign checkpoint")
    body = doc["checkpoint"]
    if body.get("kind") != KIND:
        raise ValueError(f"{path} is not a clutch-ilc campaign checkpoint")
    schema = body.get("schema")
    if isinstance(schema, bool) or schema not in READS:
        raise ValueError(f"{path} has checkpoint schema {schema!r}; this version reads "
                         f"schema {', '.join(map(str, READS[:-1]))} and {READS[-1]}")
    if doc.get("sha256") != _sha256(_canonical(body)):
        raise ValueError(f"{path} fails its checksum: the file was changed or damaged")
    if schema == 3:
        traces, blocks = _load_blocks(out, path, body.get("traces"))
    else:
        traces, blocks = _load_npz(out, body, schema), {}
    try:
        controller = LearningController.from_state_dict(body["controller"])
        state = CampaignState(
            controller=controller, iterations=int(body["iterations"]),
            meta=_meta_in(body["meta"]), bench_state=body["bench_state"],
            rows=[dict(r) for r in body["rows"]], traces=traces, done=int(body["done"]),
            feedforward_done=bool(body["feedforward_done"]),
            jerk_limit=float(body["jerk_limit"]) if body["jerk_limit"] is not None
            else math.nan, models=[dict(r) for r in body.get("models", [])], _blocks=blocks)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError) as exc:
        raise ValueError(f"{path}: unusable checkpoint ({exc})") from None
    expected_rows = state.done + int(state.feedforward_done)
    if not (state.iterations >= 1 and 0 <= state.done <= state.iterations
            and (state.feedforward_done or state.done == 0)
            and len(state.rows) == expected_rows):
        raise ValueError(f"{path}: unusable checkpoint ({state.done} of {state.iterations} "
                         f"iterations done, feed-forward "
                         f"{'done' if state.feedforward_done else 'not done'}, and "
                         f"{len(state.rows)} engagement rows: these do not agree)")
    return state


def _load_blocks(out: Path, path: Path, entries: Any
                 ) -> tuple[dict[str, np.ndarray], dict[str, tuple]]:
    """The traces of a schema-3 checkpoint and the :attr:`CampaignState._blocks` they
    came from; ValueError naming the file for a missing, damaged or crafted one."""
    if not isinstance(entries, list):
        raise ValueError(f"{path}: unusable checkpoint (traces is not a list)")
    traces: dict[str, np.ndarray] = {}
    blocks: dict[str, tuple] = {}
    for e in entries:
        if not (isinstance(e, dict) and isinstance(e.get("group"), str)
                and isinstance(e.get("file"), str) and isinstance(e.get("sha256"), str)
                and e["file"].startswith(TRACES_DIR + "/")
                and "/" not in e["file"][len(TRACES_DIR) + 1:]
                and e["file"].endswith(".npz") and e["group"] not in blocks):
            raise ValueError(f"{path}: unusable checkpoint (bad traces entry "
                             f"{str(e)[:80]!r})")
        f = out / e["file"]
        try:
            blob = f.read_bytes()
        except FileNotFoundError:
            raise ValueError(f"cannot read {f}: no such file") from None
        except OSError as exc:
            raise ValueError(f"cannot read {f}: {exc}") from None
        if _sha256(blob) != e["sha256"]:
            raise ValueError(f"{f} fails its checksum: the file was changed or damaged")
        try:
            block = unpack_traces(load_arrays(blob, name=str(f)), e.get("index"))
        except ValueError as exc:
            raise ValueError(f"{path}: unusable checkpoint ({exc})") from None
        traces.update(block)
        blocks[e["group"]] = (tuple(block), tuple(block.values()), e)
    return traces, blocks


def _load_npz(out: Path, body: dict, schema: int) -> dict[str, np.ndarray]:
    """The traces of a schema-1 or -2 checkpoint (one ``checkpoint.npz``)."""
    path = out / JSON_NAME
    npz = out / NPZ_NAME
    blob = None
    for candidate in (npz, out / NEXT_NPZ_NAME):  # the second: killed within save()
        try:
            data = candidate.read_bytes()
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise ValueError(f"cannot read {candidate}: {exc}") from None
        if _sha256(data) == body.get("traces_sha256"):
            blob = data
            break
    if blob is None:
        if not npz.exists():
            raise ValueError(f"cannot read {npz}: no such file")
        raise ValueError(f"{npz} fails its checksum: the file was changed or damaged")
    try:
        arrays = load_arrays(blob, name=str(npz))
        return arrays if schema == 1 else unpack_traces(arrays, body.get("traces_index"))
    except ValueError as exc:
        raise ValueError(f"{path}: unusable checkpoint ({exc})") from None
