"""The campaign checkpoint: packed traces (schema 2), the schema-1 files it still reads."""

from __future__ import annotations

import hashlib
import io
import json
import shutil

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


def _old_body(state, schema: int, blob: bytes, **extra) -> dict:
    """The JSON body of a schema-1 or -2 checkpoint, whose traces are ``blob``."""
    return {
        "kind": checkpoint.KIND, "schema": schema, "iterations": state.iterations,
        "done": state.done, "feedforward_done": state.feedforward_done,
        "jerk_limit": state.jerk_limit, "meta": checkpoint._meta_out(state.meta),
        "bench_state": state.bench_state, "rows": checkpoint._rows_out(state.rows),
        "controller": state.controller.state_dict(), "models": state.models,
        "traces_sha256": hashlib.sha256(blob).hexdigest(), **extra,
    }


def _npz(out, arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    blob = buf.getvalue()
    (out / checkpoint.NPZ_NAME).write_bytes(blob)
    return blob


def _save_schema_1(state, out) -> None:
    """The checkpoint as version 0.3 wrote it: one NPZ member per signal, indented JSON."""
    body = _old_body(state, 1, _npz(out, state.traces))
    canon = json.dumps(body, sort_keys=True, allow_nan=True, separators=(",", ":")).encode()
    doc = {"sha256": hashlib.sha256(canon).hexdigest(), "checkpoint": body}
    (out / checkpoint.JSON_NAME).write_text(json.dumps(doc, allow_nan=True, indent=1))


def _save_schema_2(state, out) -> None:
    """The checkpoint as version 0.3 wrote it before schema 3: one packed NPZ, the JSON in
    its canonical form."""
    packed, index = pack_traces(state.traces)
    body = _old_body(state, 2, _npz(out, packed), traces_index=index)
    canon = checkpoint._canonical(body)
    (out / checkpoint.JSON_NAME).write_text(
        '{"sha256": "' + hashlib.sha256(canon).hexdigest() + '", "checkpoint": '
        + canon.decode() + "}\n")


def _same_state(a, b) -> None:
    assert list(a.traces) == list(b.traces)
    for k, x in a.traces.items():
        assert np.asarray(x).tobytes() == np.asarray(b.traces[k]).tobytes(), k
    assert json.dumps(checkpoint._rows_out(a.rows), sort_keys=True) == json.dumps(
        checkpoint._rows_out(b.rows), sort_keys=True)
    assert json.dumps(a.controller.state_dict(), sort_keys=True) == json.dumps(
        b.controller.state_dict(), sort_keys=True)
    assert (a.done, a.iterations, a.models) == (b.done, b.iterations, b.models)


@pytest.fixture(scope="module")
def one_iteration(tmp_path_factory):
    out = tmp_path_factory.mktemp("ck") / "c"
    bench, state = new_campaign(iterations=1, temperature_c=40.0, inertia_kgm2=8.4, seed=5)
    run_campaign(bench, state=state, out=out, plots=False)
    return out, state


@pytest.mark.parametrize("writer", [_save_schema_1, _save_schema_2])
def test_a_schema_1_or_2_checkpoint_loads_to_the_same_state(writer, one_iteration, tmp_path):
    done, state = one_iteration
    body = json.loads((done / checkpoint.JSON_NAME).read_text())["checkpoint"]
    assert body["schema"] == 3
    assert sum(len(e["index"]) for e in body["traces"]) == len(state.traces)
    assert [e["group"] for e in body["traces"]] == ["it00", "it01"]
    new = load_checkpoint(done)
    assert list(new.traces) == list(state.traces)
    for k, a in state.traces.items():
        assert np.asarray(a).tobytes() == new.traces[k].tobytes(), k
    writer(new, tmp_path)
    old = load_checkpoint(tmp_path)
    _same_state(old, new)
    # saved again by this version: schema 3, the old trace file gone
    checkpoint.save(old, tmp_path)
    assert not (tmp_path / checkpoint.NPZ_NAME).exists()
    _same_state(load_checkpoint(tmp_path), new)


def test_a_save_writes_only_the_traces_not_on_disk(one_iteration, tmp_path):
    """Each engagement's traces are written once: a save after one more engagement adds one
    file and leaves the others as they are (their inodes and times unchanged)."""
    done, _ = one_iteration
    shutil.copytree(done, tmp_path / "c")
    out = tmp_path / "c"
    state = load_checkpoint(out)
    tdir = out / checkpoint.TRACES_DIR
    before = {f.name: f.stat() for f in tdir.iterdir()}
    assert len(before) == 2
    checkpoint.save(state, out)  # nothing new: nothing written
    assert {f.name: f.stat().st_mtime_ns for f in tdir.iterdir()} == {
        n: st.st_mtime_ns for n, st in before.items()}
    state.traces["it02_x"] = np.arange(5.0)
    state.traces["it02_y"] = np.arange(3)
    checkpoint.save(state, out)
    after = {f.name: f.stat() for f in tdir.iterdir()}
    assert set(after) - set(before) and len(after) == 3
    for n, st in before.items():
        assert (after[n].st_ino, after[n].st_mtime_ns) == (st.st_ino, st.st_mtime_ns), n
    again = load_checkpoint(out)
    np.testing.assert_array_equal(again.traces["it02_y"], np.arange(3))
    # a trace replaced by another array: its engagement's file is written anew, the old one
    # removed once the JSON names the new one
    state.traces["it02_x"] = np.arange(6.0)
    checkpoint.save(state, out)
    names = {f.name for f in tdir.iterdir()}
    assert len(names) == 3 and names != set(after)
    np.testing.assert_array_equal(load_checkpoint(out).traces["it02_x"], np.arange(6.0))


def test_a_kill_between_the_traces_and_the_json_leaves_the_previous_checkpoint(
        one_iteration, tmp_path, monkeypatch):
    done, state = one_iteration
    shutil.copytree(done, tmp_path / "c")
    out = tmp_path / "c"
    st = load_checkpoint(out)
    st.traces["it02_x"] = np.arange(5.0)
    st.done = 2
    write = checkpoint._atomic_write

    class Killed(BaseException):
        pass

    def killed_at_json(path, fn):
        if path.name == checkpoint.JSON_NAME:
            raise Killed
        write(path, fn)
    monkeypatch.setattr(checkpoint, "_atomic_write", killed_at_json)
    with pytest.raises(Killed):
        checkpoint.save(st, out)
    monkeypatch.undo()
    assert len(list((out / checkpoint.TRACES_DIR).iterdir())) == 3  # the new file, orphaned
    _same_state(load_checkpoint(out), load_checkpoint(done))
    checkpoint.save(load_checkpoint(out), out)  # the next save removes the orphan
    assert len(list((out / checkpoint.TRACES_DIR).iterdir())) == 2


@pytest.mark.parametrize("file", ["../checkpoint.json", "checkpoint.traces/../../x.npz",
                                  "/etc/passwd", "checkpoint.traces/x.txt"])
def test_a_trace_file_outside_the_checkpoint_is_refused(file, one_iteration, tmp_path):
    done, _ = one_iteration
    shutil.copytree(done, tmp_path / "c")
    out = tmp_path / "c"
    doc = json.loads((out / checkpoint.JSON_NAME).read_text())
    body = doc["checkpoint"]
    body["traces"][0]["file"] = file
    canon = checkpoint._canonical(body)
    (out / checkpoint.JSON_NAME).write_text(json.dumps(
        {"sha256": hashlib.sha256(canon).hexdigest(), "checkpoint": body}))
    with pytest.raises(ValueError, match="bad traces entry"):
        load_checkpoint(out)


def _set(body: dict, path: tuple, value) -> None:
    for k in path[:-1]:
        body = body[k]
    body[path[-1]] = value


@pytest.mark.parametrize("path, value", [
    (("controller", "inactive"), None), (("controller", "bank", "mismatch"), None),
    (("meta", "bench_config", "BenchConfig"), None), (("meta", "seed"), None),
    (("rows",), []), (("rows", 0), []), (("rows", 0, "iteration"), None),
    (("models", 0), []), (("models", 0, "gamma"), None), (("models", 0, "switch_index"), []),
    (("bench_state", "noise_rng", "has_uint32"), 1e308),
])
def test_a_crafted_checkpoint_with_a_valid_checksum_is_refused(path, value, one_iteration,
                                                               tmp_path):
    """Values of the wrong kind, checksum recomputed (a file someone crafted): a ValueError
    naming the folder, before anything runs (each of these was a traceback)."""
    from experiments.campaign import resume

    done, _ = one_iteration
    shutil.copytree(done, tmp_path / "c")
    out = tmp_path / "c"
    doc = json.loads((out / checkpoint.JSON_NAME).read_text())
    body = doc["checkpoint"]
    _set(body, path, value)
    canon = checkpoint._canonical(body)
    (out / checkpoint.JSON_NAME).write_text(json.dumps(
        {"sha256": hashlib.sha256(canon).hexdigest(), "checkpoint": body}))
    with pytest.raises(ValueError, match="unusable checkpoint"):
        resume(out)
