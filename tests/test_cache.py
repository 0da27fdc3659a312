"""The cache folder of plant-only results (experiments.cache): keys, safety, reuse by sweeps."""

from __future__ import annotations

import json
import math
import os

import pytest

from experiments import cache, grid
from experiments.grid import Condition, run_condition_baselines, save_tuned, tuned_cache


def test_entries_round_trip_and_keys_separate_specs(tmp_path):
    spec = {"a": 1, "b": [1.5, 2.0]}
    assert cache.load_entry("x", spec, tmp_path) is None
    path = cache.save_entry("x", spec, {"rows": [1, 2, math.nan]}, tmp_path)
    assert path is not None and path.exists()
    assert cache.load_entry("x", spec, tmp_path) == {"rows": [1, 2, None]}  # NaN: null
    assert cache.load_entry("x", {"a": 2, "b": [1.5, 2.0]}, tmp_path) is None
    assert cache.load_entry("y", spec, tmp_path) is None  # another kind
    assert cache.entry_key("x", spec) != cache.entry_key("x", {"a": 1})


def test_a_code_change_is_another_key(monkeypatch):
    before = cache.entry_key("baselines", {"a": 1})
    monkeypatch.setattr(cache, "code_hash", lambda: "0" * 64)
    assert cache.entry_key("baselines", {"a": 1}) != before


def test_foreign_or_damaged_files_are_ignored(tmp_path, caplog):
    spec = {"a": 1}
    path = cache.save_entry("x", spec, [1, 2], tmp_path)
    doc = json.loads(path.read_text())
    path.write_text(json.dumps({**doc, "key": "f" * 64}))  # a file of another key
    assert cache.load_entry("x", spec, tmp_path) is None
    path.write_text(json.dumps({**doc, "value": [1, 3]}))  # a value changed after writing
    assert cache.load_entry("x", spec, tmp_path) is None
    path.write_text(json.dumps(doc))
    assert cache.load_entry("x", spec, tmp_path) == [1, 2]
    path.write_text("{ not json")
    assert cache.load_entry("x", spec, tmp_path) is None
    path.write_text("[" * 100_000 + "]" * 100_000)  # nested deeper than the parser goes
    assert cache.load_entry("x", spec, tmp_path) is None
    path.unlink()
    os.mkfifo(path)  # a pipe named like the entry: reading it waited for a writer for ever
    assert cache.load_entry("x", spec, tmp_path) is None
    assert "ignoring the cache file" in caplog.text and "not a regular file" in caplog.text


def test_folder_from_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv(cache.CACHE_ENV, raising=False)
    monkeypatch.delenv(cache.LEGACY_CACHE_ENV, raising=False)
    assert cache.cache_folder() is None
    monkeypatch.setenv(cache.LEGACY_CACHE_ENV, str(tmp_path / "old"))
    assert cache.cache_folder() == tmp_path / "old"
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "new"))
    assert cache.cache_folder() == tmp_path / "new"  # the new name first
    monkeypatch.setenv(cache.CACHE_ENV, "  ")
    assert cache.cache_folder() == tmp_path / "old"


def test_an_unwritable_cache_never_fails_a_run(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert cache.save_entry("x", {"a": 1}, [1], blocker / "sub") is None


def test_a_second_sweep_reads_the_baselines_and_tuned_profiles(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "cache"))
    c = Condition(name="T40_J8.4", group="grid", temperature_c=40.0, inertia_kgm2=8.4, seed=0)
    from experiments.baselines import FillRampProfile

    prof = FillRampProfile(fill_level=1.0, fill_s=0.1, hold_level=0.45, hold_s=0.05,
                           peak_level=0.7, ramp_s=0.3, release_level=0.5, release_s=0.3,
                           clamp_level=1.2, kind="current")
    pprof = FillRampProfile(fill_level=8.0, fill_s=0.1, hold_level=3.5, hold_s=0.05,
                            peak_level=9.0, ramp_s=0.3, release_level=4.0, release_s=0.3,
                            clamp_level=12.0, kind="pressure")
    tuned = {"current": prof.to_dict(), "pressure": pprof.to_dict()}
    save_tuned(tmp_path / "a", 12, 600.0, tuned)
    assert tuned_cache(tmp_path / "b", 12, 600.0) == json.loads(json.dumps(tuned))
    assert (tmp_path / "b" / grid.TUNED_JSON).exists()  # the sweep's own copy
    assert tuned_cache(tmp_path / "c", 13, 600.0) is None  # another budget

    first = run_condition_baselines(c, tmp_path / "a", tuned, budget=12, ilc_iterations=2,
                                    jerk_limit=600.0)
    assert len(first) == 4

    def no_search(*args, **kwargs):
        raise AssertionError("the baselines were computed again")

    import experiments.baselines as bl

    monkeypatch.setattr(bl, "run_baselines", no_search)
    again = run_condition_baselines(c, tmp_path / "b", tuned, budget=12, ilc_iterations=2,
                                    jerk_limit=600.0)
    assert [r["method"] for r in again] == [r["method"] for r in first]
    for r, s in zip(first, again, strict=True):
        for k, v in r.items():
            if isinstance(v, float) and math.isnan(v):
                assert s[k] is None
            else:
                assert s[k] == v, k
    assert (tmp_path / "b" / c.name / grid.BASELINES_JSON).exists()
    with pytest.raises(AssertionError, match="computed again"):  # another budget: computed
        run_condition_baselines(c, tmp_path / "d", tuned, budget=13, ilc_iterations=2,
                                jerk_limit=600.0)


def test_the_sweep_option_sets_the_folder_for_its_workers(tmp_path, monkeypatch):
    from experiments import sweep
    from experiments.cli import build_parser

    monkeypatch.setenv(cache.CACHE_ENV, "")  # restored after the test: the CLI sets it
    seen = {}

    def fake_run_sweep(conditions, **kwargs):
        seen["env"] = os.environ.get(cache.CACHE_ENV)
        raise KeyboardInterrupt  # stop before anything runs

    monkeypatch.setattr(sweep, "run_sweep", fake_run_sweep)
    args = build_parser().parse_args(["sweep", "--out", str(tmp_path / "s"), "--cache",
                                      str(tmp_path / "c"), "--quiet"])
    with pytest.raises(KeyboardInterrupt):
        sweep.cli_sweep(args)
    assert seen["env"] == str((tmp_path / "c").absolute())


def test_sweep_json_names_the_cache_it_read(tmp_path, monkeypatch):
    from experiments import valve
    from experiments.grid import expand_grid
    from experiments.sweep import SWEEP_JSON, run_sweep

    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "c"))
    valve._characterisation.cache_clear()  # this process's copy would hide the file cache
    run_sweep(expand_grid([40.0], [8.4]), iterations=1, out=tmp_path / "s", workers=0,
              plots=False, baselines=False, progress=False)
    meta = json.loads((tmp_path / "s" / SWEEP_JSON).read_text())
    assert meta["cache"] == str(tmp_path / "c")
    assert list((tmp_path / "c").glob("valve-*.npz"))  # the campaign's valve tables went there


def test_a_sweep_folder_file_nested_too_deep_is_unreadable_not_a_crash(tmp_path):
    path = tmp_path / "condition.json"
    path.write_text("[" * 20_000 + "]" * 20_000)
    assert grid.read_json(path) is None
    path.write_text("[1, 2]")  # JSON, but not an object
    assert grid.read_json(path) is None
