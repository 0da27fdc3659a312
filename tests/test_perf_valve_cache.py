"""The valve characterisation's caches (experiments.valve): what they key on, what they keep.

In the process: one characterisation per valve (the driveline, speed-sensor and
temperature-noise fields do not count). On disk (``CLUTCH_ILC_VALVE_CACHE``): the tables as
an NPZ file, read without pickle; a damaged, foreign or booby-trapped file is ignored and
replaced, never executed.
"""

import dataclasses
import os

import numpy as np
import pytest

from experiments import valve
from identification.hysteresis import (
    characterisation_from_arrays,
    characterisation_to_arrays,
    triangle_command,
)
from plant import BenchConfig, make_bench

OTHER_VALUES = {
    "inertia_kgm2": 28.6, "input_speed_rad_s": 40.0, "load_torque_nm": 12.0,
    "load_damping_nms_per_rad": 0.1, "hub_inertia_kgm2": 1.0,
    "shaft_stiffness_nm_per_rad": 4000.0, "shaft_damping_nms_per_rad": 8.0,
    "input_inertia_kgm2": 3.0, "governor_torque_max_nm": 2500.0,
    "governor_bandwidth_hz": 6.0, "governor_damping_ratio": 0.7, "friction_surfaces": 10,
    "friction_radius_outer_m": 0.13, "friction_radius_inner_m": 0.08,
    "friction_mu_slip_speed_rad_s": (0.0, 3.0, 12.0, 40.0, 100.0),
    "friction_mu": (0.1, 0.105, 0.11, 0.12, 0.125), "friction_mu_scale": 0.9,
    "static_friction_peak": 1.3, "drag_film_min_m": 2.0e-4, "encoder_counts_per_rev": 2048,
    "speed_window_s": 0.006, "encoder_timer_hz": 2.0e6, "encoder_line_error_counts": 0.1,
    "speed_sensor": "tooth_wheel", "tooth_wheel_teeth": 90,
    "tooth_wheel_edge_error_pitches": 0.005, "tooth_wheel_timer_hz": 2.0e6,
    "tooth_wheel_min_speed_rad_s": 3.0, "temperature_noise_c": 0.5,
}


def _measured(cfg: BenchConfig) -> tuple[np.ndarray, np.ndarray]:
    cmd, _ = triangle_command([0.0, 0.6, 0.3, 0.5], 1.0, 0.001)
    m = make_bench(cfg, seed=5).engage(cmd, 0.001, kind="current").measurement
    return m.current_a, m.pressure_bar


def test_not_valve_fields_change_nothing_a_characterisation_reads():
    assert set(OTHER_VALUES) == set(valve.NOT_VALVE_FIELDS)
    base = BenchConfig()
    ref = _measured(base)
    every = base.replace(**OTHER_VALUES)
    assert valve.valve_config(every) == base
    for cfg in [every] + [base.replace(**{k: v}) for k, v in OTHER_VALUES.items()
                          if k != "shaft_stiffness_nm_per_rad"]:
        cur, p = _measured(cfg)
        np.testing.assert_array_equal(cur, ref[0])
        np.testing.assert_array_equal(p, ref[1])
    # ... and a valve field does change them
    assert not np.array_equal(_measured(base.replace(valve_hysteresis_width_bar=0.5))[1], ref[1])


def test_plants_with_one_valve_share_one_characterisation():
    cfg = BenchConfig().replace(temperature_c=70.0)
    a = valve.valve_characterisation(cfg)
    b = valve.valve_characterisation(cfg.replace(**OTHER_VALUES))
    assert a is b
    assert valve.valve_characterisation(cfg, method="full") is not a
    with pytest.raises(ValueError, match="method"):
        valve.valve_characterisation(cfg, method="slow")


def _same_tables(a, b) -> None:
    assert a.ascending == b.ascending and a.descending == b.descending
    for name in ("factor_maxima", "factor_minima"):
        ta, tb = getattr(a, name), getattr(b, name)
        assert ta.kind == tb.kind
        for field in ("extremum_bar", "distance_bar", "f"):
            np.testing.assert_array_equal(getattr(ta, field), getattr(tb, field))
    for field in dataclasses.fields(a.landing):
        np.testing.assert_array_equal(getattr(a.landing, field.name),
                                      getattr(b.landing, field.name))
    for k in ("dead_zone_current_a", "hysteresis_width_bar", "hysteresis_max_bar",
              "kiss_pressure_bar", "current_max_a", "pressure_max_bar", "fit_rms_4_16_bar"):
        assert getattr(a, k) == getattr(b, k), k


@pytest.fixture(scope="module")
def nominal():
    return valve.valve_characterisation()


def test_tables_round_trip_through_plain_arrays(nominal):
    arrays = characterisation_to_arrays(nominal)
    assert all(isinstance(v, np.ndarray) and v.dtype != object for v in arrays.values())
    back = characterisation_from_arrays(arrays)
    _same_tables(nominal, back)
    assert back.experiment_1 is None and back.experiment_2 is None
    bad = dict(arrays, maxima_f=arrays["maxima_f"][:, :-1])
    with pytest.raises(ValueError, match="Factor table"):
        characterisation_from_arrays(bad)
    with pytest.raises(ValueError, match="schema"):
        characterisation_from_arrays(dict(arrays, schema=np.array(99)))


def test_disk_cache_hit_returns_equal_tables(tmp_path, monkeypatch, nominal):
    monkeypatch.setenv(valve.CACHE_ENV, str(tmp_path))
    compute = valve._characterisation.__wrapped__  # the process cache left out
    cfg = valve.valve_config(None)
    first = compute(cfg, 0, "quick")
    files = list(tmp_path.glob("valve-*.npz"))
    assert len(files) == 1
    _same_tables(first, nominal)  # the same computation
    again = compute(cfg, 0, "quick")
    assert again.experiment_1 is None  # read back from the file
    _same_tables(again, first)
    # another seed, method or valve is another file
    assert valve.cache_key(cfg, 1, "quick") != valve.cache_key(cfg, 0, "quick")
    assert valve.cache_key(cfg, 0, "full") != valve.cache_key(cfg, 0, "quick")
    assert valve.cache_key(cfg.replace(piston_gap_m=3.3e-3), 0, "quick") != \
        valve.cache_key(cfg, 0, "quick")
    assert valve.cache_key(cfg.replace(inertia_kgm2=28.6), 0, "quick") == \
        valve.cache_key(cfg, 0, "quick")


class _Trap:
    """Unpickling this writes a file: what a cache file must never be able to do."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_cache_files_are_never_unpickled_and_bad_ones_are_replaced(tmp_path, monkeypatch,
                                                                   nominal):
    monkeypatch.setenv(valve.CACHE_ENV, str(tmp_path))
    cfg = valve.valve_config(None)
    key = valve.cache_key(cfg, 0, "quick")
    path = valve._cache_path(tmp_path, key)
    marker = tmp_path / "trap-fired"
    arrays = characterisation_to_arrays(nominal)
    # an object array (pickled inside the NPZ) where a table should be
    np.savez(path, key=np.array(key), **dict(arrays, maxima_f=np.array(
        [_Trap(str(marker))], dtype=object)))
    assert valve.load_cached(tmp_path, key) is None
    assert not marker.exists()
    # a truncated file, a file of another key: ignored too
    path.write_bytes(b"PK\x03\x04 not really a zip")
    assert valve.load_cached(tmp_path, key) is None
    valve.save_cached(tmp_path, "0" * 64, nominal)
    os.replace(valve._cache_path(tmp_path, "0" * 64), path)
    assert valve.load_cached(tmp_path, key) is None
    path.unlink()
    os.mkfifo(path)  # a pipe named like the file: reading it waited for a writer for ever
    assert valve.load_cached(tmp_path, key) is None
    path.unlink()
    # the characterisation then recomputes and rewrites a good file
    char = valve._characterisation.__wrapped__(cfg, 0, "quick")
    _same_tables(char, nominal)
    _same_tables(valve.load_cached(tmp_path, key), nominal)
    assert not marker.exists()


def test_cache_file_has_the_mode_of_every_result_file(tmp_path, nominal):
    """Written atomically (no temporary file left) with 0o666 less the umask, not mkstemp's
    0600, so that a shared cache folder is readable by the group as the umask says."""
    import stat

    old = os.umask(0o022)
    try:
        path = valve.save_cached(tmp_path, "1" * 64, nominal)
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == [path.name]
    _same_tables(valve.load_cached(tmp_path, "1" * 64), nominal)
