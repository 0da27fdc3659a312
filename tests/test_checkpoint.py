"""The campaign checkpoint: packed traces (schema 2), the schema-1 files it still reads."""

from __future__ import annotations

import hashlib
import io
import json

import numpy as np
import pytest

from experiments import checkpoint
from experiments.campaign import load_checkpoint, new_campaign, run_campaign
from experiments.checkpoint import pack_traces, unpack_traces


def _traces() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    return {
        "it00_command": rng.normal(size=166),
        "it00_k1": np.array(41),  # 0-d int64
        "it00_t": np.arange(5, dtype=np.float32),
        "it01_empty": np.zeros(0),
        "it01_matrix": rng.normal(size=(3, 4)),
        "it01_big_endian": np.arange(6, dtype=">f8"),
        "it01_flags": np.array([True, False, True]),
        "it01_nan": np.array([np.nan, np.inf, -0.0, 5e-324]),
    }


def test_packed_traces_come_back_bit_for_bit_in_order():
    tr = _traces()
    packed, index = pack_traces(tr)
    assert len(packed) == 4  # float64, int64, float32, bool: one array each
    back = unpack_traces(packed, json.loads(json.dumps(index)))
    assert list(back) == list(tr)
    for k, a in tr.items():
        b = back[k]
        assert b.shape == a.shape and b.dtype == a.dtype.newbyteorder("="), k
        assert a.astype(b.dtype).tobytes() == b.tobytes(), k
        assert b.base is None or not np.shares_memory(b, packed[b.dtype.name]), k


def test_a_signal_that_is_not_numeric_is_not_packed():
    with pytest.raises(TypeError, match="'it00_note'.*not a numeric signal"):
        pack_traces({"it00_note": np.array([{"a": 1}], dtype=object)})


@pytest.mark.parametrize("entry, why", [
    (["x", "float64", [10], 5], "outside the packed float64"),
    (["x", "float64", [-1], 0], "bad traces_index"),
    (["x", "complex128", [1], 0], "bad traces_index"),
    (["x", "float64", [1.5], 0], "bad traces_index"),
    (["x", "float64", [1], True], "bad traces_index"),
    ("x", "bad traces_index"),
])
def test_a_crafted_index_is_refused(entry, why):
    packed = {"float64": np.zeros(12)}
    with pytest.raises(ValueError, match=why):
        unpack_traces(packed, [entry])


def _save_schema_1(state, out) -> None:
    """The checkpoint as version 0.3 wrote it: one NPZ member per signal, indented JSON."""
    buf = io.BytesIO()
    np.savez(buf, **state.traces)
    blob = buf.getvalue()
    (out / checkpoint.NPZ_NAME).write_bytes(blob)
    body = {
        "kind": checkpoint.KIND, "schema": 1, "iterations": state.iterations,
        "done": state.done, "feedforward_done": state.feedforward_done,
        "jerk_limit": state.jerk_limit, "meta": checkpoint._meta_out(state.meta),
        "bench_state": state.bench_state, "rows": checkpoint._rows_out(state.rows),
        "controller": state.controller.state_dict(), "models": state.models,
        "traces_sha256": hashlib.sha256(blob).hexdigest(),
    }
    canon = json.dumps(body, sort_keys=True, allow_nan=True, separators=(",", ":")).encode()
    doc = {"sha256": hashlib.sha256(canon).hexdigest(), "checkpoint": body}
    (out / checkpoint.JSON_NAME).write_text(json.dumps(doc, allow_nan=True, indent=1))


def test_a_schema_1_checkpoint_loads_to_the_same_state(tmp_path):
    bench, state = new_campaign(iterations=1, temperature_c=40.0, inertia_kgm2=8.4, seed=5)
    run_campaign(bench, state=state, out=tmp_path, plots=False)
    body = json.loads((tmp_path / checkpoint.JSON_NAME).read_text())["checkpoint"]
    assert body["schema"] == 2 and len(body["traces_index"]) == len(state.traces)
    new = load_checkpoint(tmp_path)
    old_dir = tmp_path / "old"
    old_dir.mkdir()
    _save_schema_1(new, old_dir)
    old = load_checkpoint(old_dir)
    assert list(old.traces) == list(new.traces) == list(state.traces)
    for k, a in state.traces.items():
        assert np.asarray(a).tobytes() == old.traces[k].tobytes() == new.traces[k].tobytes(), k
    assert old.rows == new.rows
    assert json.dumps(old.controller.state_dict(), sort_keys=True) == json.dumps(
        new.controller.state_dict(), sort_keys=True)
    assert (old.done, old.iterations, old.models) == (new.done, new.iterations, new.models)
