"""The driveline check: a driveline mode seen in the measured slip, and nothing else changed.

The check fits a slip-rate model with a numerator and three poles beside the slip model and
reports its lightly damped pole pair as the driveline's first mode with the clutch slipping.
Benches here are tuning-side configurations (named presets, hand-made shafts, seeds >= 1000).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest

from experiments.campaign import format_summary, new_campaign, run_campaign, summary
from ilc.config import DrivelineCheck, from_dict, to_dict
from ilc.model_bank import ModelBank
from ilc.presets import default, paper
from plant import BenchConfig, bench_preset
from plant.config import driveline_mode, shaft_for_mode


def _campaign(cfg: BenchConfig, iterations: int, controller_config=None, seed: int = 1000):
    bench, state = new_campaign(iterations=iterations, temperature_c=cfg.temperature_c,
                                inertia_kgm2=cfg.inertia_kgm2, seed=seed, bench_config=cfg,
                                controller_config=controller_config)
    return run_campaign(bench, state=state, plots=False)


def _shaft(f_hz: float, zeta: float, hub: float = 1.2, **kw) -> BenchConfig:
    k, d = shaft_for_mode(f_hz, zeta, hub, 8.4)
    return BenchConfig(hub_inertia_kgm2=hub, shaft_stiffness_nm_per_rad=k,
                       shaft_damping_nms_per_rad=d, speed_sensor="tooth_wheel",
                       tooth_wheel_teeth=72, **kw)


@pytest.fixture(scope="module")
def transmission_state():
    return _campaign(bench_preset("transmission"), 2)


def test_transmission_mode_found_from_the_sensors(transmission_state):
    """The transmission preset's shaft (11 Hz, damping ratio 0.10 with the hub slipping):
    the check's frequency within 5 %, its damping ratio below the check's 0.3."""
    cfg = bench_preset("transmission")
    f_true, z_true = driveline_mode(cfg)
    mode = transmission_state.controller.bank.driveline_mode()
    assert mode is not None
    f_hz, zeta = mode
    assert abs(f_hz / f_true - 1.0) < 0.05
    assert 0.0 < zeta < 0.3
    s = summary(transmission_state)
    assert s["driveline_mode_hz"] == pytest.approx(f_hz)
    assert s["driveline_damping_ratio"] == pytest.approx(zeta)
    text = format_summary(transmission_state, Path("out")).replace("\n", " ")
    assert f"driveline mode at {f_hz:.1f} Hz" in text


@pytest.mark.parametrize("f_hz,zeta", [(6.0, 0.08), (14.0, 0.15)])
def test_other_shafts(f_hz, zeta):
    """A soft and a stiffer shaft behind tooth wheels: found within 10 % from the
    feed-forward engagement and one optimised engagement."""
    st = _campaign(_shaft(f_hz, zeta), 1)
    f_true = driveline_mode(_shaft(f_hz, zeta))[0]
    mode = st.controller.bank.driveline_mode()
    assert mode is not None and abs(mode[0] / f_true - 1.0) < 0.10


def test_rigid_bench_shows_no_mode():
    """The default bench (rigid shaft, encoders): the pressure-to-torque path is a well
    damped pair, never a driveline mode; the summary says null."""
    st = _campaign(BenchConfig(), 3)
    assert st.controller.bank.driveline_mode() is None
    drive = st.controller.bank.driveline
    assert drive is not None and drive.model is not None  # it was fitted, and is damped
    s = summary(st)
    assert s["driveline_mode_hz"] is None and s["driveline_damping_ratio"] is None
    assert "driveline mode" not in format_summary(st, Path("out"))


def test_the_check_only_watches(transmission_state):
    """With the check off the campaign's numbers are the same, bit for bit."""
    off = dataclasses.replace(default(), driveline_check=None)
    st = _campaign(bench_preset("transmission"), 2, controller_config=off)
    assert st.controller.bank.driveline_mode() is None
    for a, b in zip(st.rows, transmission_state.rows, strict=True):
        for key in ("engagement_time_s", "max_abs_jerk", "gamma", "p1_bar"):
            assert a[key] == b[key] or (math.isnan(a[key]) and math.isnan(b[key]))


def test_warned_once(caplog):
    with caplog.at_level(logging.WARNING, logger="ilc"):
        _campaign(bench_preset("transmission"), 2)
    said = [r for r in caplog.records if "driveline mode" in r.getMessage()]
    assert len(said) == 1
    assert "Hz" in said[0].getMessage()


def test_state_round_trip(transmission_state):
    """The check's estimator is part of the bank's state; a state without it (written
    before the check existed) loads with a fresh one."""
    bank = transmission_state.controller.bank
    state = json.loads(json.dumps(bank.state_dict()))
    other = ModelBank(default())
    other.load_state_dict(state)
    assert np.array_equal(other.driveline.model.f, bank.driveline.model.f)
    assert other.driveline_mode() == bank.driveline_mode()
    del state["driveline"]
    older = ModelBank(default())
    older.load_state_dict(state)
    assert older.driveline is not None and older.driveline.model is None
    assert older.driveline_mode() is None
    state["driveline"] = {"nonsense": 1}
    with pytest.raises(ValueError, match="estimator state"):
        ModelBank(default()).load_state_dict(state)


def test_config():
    assert paper().driveline_check is None
    assert default().driveline_check == DrivelineCheck()
    assert default("current").driveline_check == DrivelineCheck()
    back = from_dict(type(default()), to_dict(default()))
    assert back.driveline_check == DrivelineCheck()
    assert DrivelineCheck(band_hz=[3, 30]).band_hz == (3.0, 30.0)
    for bad in (dict(max_damping_ratio=1.5), dict(max_damping_ratio=math.nan),
                dict(band_hz=(5.0, 2.0)), dict(band_hz=(0.0, 2.0)), dict(band_hz=(1.0,)),
                dict(nb=0), dict(n_poles=1), dict(nb=2.0)):
        with pytest.raises(ValueError, match="DrivelineCheck"):
            DrivelineCheck(**bad)
