"""Presets: paper() is the core paper's controller and nothing more; default() is documented."""

from __future__ import annotations

import dataclasses

import pytest

from ilc import ControllerConfig, LearningController, presets
from ilc.lowlevel import LPSpec, ramp_samples


def test_paper_carries_the_papers_values():
    cfg = presets.paper()
    assert cfg == ControllerConfig()  # the dataclass literals are the paper's controller
    lp = cfg.lp
    assert lp.piston_pole_hz == 1.0  # section V-A: "The pole is fixed at 1 Hz"
    assert cfg.estimation.nb == cfg.estimation.nf == 3 and cfg.estimation.nk == 1  # IV
    assert cfg.laws.s1_target == 0.9  # V-B: "the normalized slip already drops down to 0.9"
    # the numbers the paper leaves open, fixed once here (see docs/design-notes.md)
    assert (lp.k2_star, lp.n_contact, lp.k1_min, lp.k1_max) == (120, 20, 21, 100)
    assert (lp.beta, lp.sdot_max_per_s, lp.sddot_max_per_s2) == (0.05, 1.5, 12.0)
    assert (lp.u_lb, lp.u_ub, lp.p_lb_bar, lp.p_ub_bar) == (0.0, 1.2, 0.0, 20.0)
    assert (lp.epsilon_per_s, lp.z_final, lp.sample_time_s) == (0.5, 1.0, 0.01)
    laws = cfg.laws
    assert (laws.rho, laws.sigma_s, laws.tau_bar, laws.varsigma, laws.dead_band) == (
        -0.06, 0.06, -0.5, 0.04, 0.15)
    # nothing beyond the paper: no extension block is on, the piston is driven by the command
    assert cfg.extensions() == {}
    assert lp.piston_input == "command"
    assert cfg.comfort_sddot_max_per_s2 == 12.0


def test_paper_for_a_pressure_command_changes_only_units():
    cur, prs = presets.paper("current"), presets.paper("pressure")
    assert prs.extensions() == {} and prs.command_kind == "pressure"
    changed = {f.name for f in dataclasses.fields(ControllerConfig)
               if getattr(cur, f.name) != getattr(prs, f.name)}
    assert changed == {"command_kind", "lp", "laws", "feedforward", "gamma0"}
    assert prs.lp == LPSpec(u_ub=16.0)  # bar instead of A
    assert prs.laws.rho == -0.6 and 1.0 / prs.gamma0 == pytest.approx(5.5)  # 1/gamma in bar


@pytest.mark.parametrize("kind", ["current", "pressure"])
def test_default_is_the_paper_plus_named_extensions(kind):
    cfg = presets.default(kind)
    on = set(cfg.extensions())
    expected = {"slip_integrator", "pressure_poles", "tail", "kiss_floor", "measured_s1",
                "p1_step", "update_gate", "driveline_check", "lp.pressure_piston",
                "lp.pressure_ramp", "lp.switch_jerk", "lp.landing"}
    if kind == "current":
        expected |= {"valve_dead_zone"}
    else:
        expected |= {"contact", "model_dead_band", "settled", "lp.fill_cap"}
    assert on == expected
    # the paper's own numbers that the default changes, and nothing else in the LP
    paper_lp = presets.paper(kind).lp
    changed = {f.name for f in dataclasses.fields(LPSpec)
               if getattr(cfg.lp, f.name) != getattr(paper_lp, f.name)
               and f.name not in {n.removeprefix("lp.") for n in on}}
    assert changed == ({"piston_pole_hz", "beta", "sddot_max_per_s2"}
                       | ({"sdot_max_per_s"} if kind == "pressure" else set()))
    assert cfg.lp.piston_pole_hz == 1.5


def test_ramp_samples_is_the_ramp_of_constant_slip_acceleration():
    # a torque rising linearly from contact: s(t) = 1 - a t^2 / 2 reaches s1* at
    # t = sqrt(2 (1 - s1*) / a); at 8 /s^2 and s1* = 0.9 that is 0.158 s -> 16 samples of 10 ms
    assert ramp_samples(8.0, 0.9, 0.01) == 16
    assert ramp_samples(12.0, 0.9, 0.01) == 13  # 0.129 s at the comfort limit itself
    assert ramp_samples(5.0, 0.9, 0.01) == 20  # 0.2 s exactly: the paper preset's N
    # the ramp of N samples keeps the slip acceleration at or below the budget
    for a in (3.0, 5.5, 8.0, 12.0, 30.0):
        n = ramp_samples(a, 0.9, 0.01)
        assert 2.0 * 0.1 / (n * 0.01) ** 2 <= a * (1 + 1e-9)
        assert n == 2 or 2.0 * 0.1 / ((n - 1) * 0.01) ** 2 > a
    for bad in ((0.0, 0.9, 0.01), (8.0, 1.0, 0.01), (8.0, 0.9, -0.01)):
        with pytest.raises(ValueError):
            ramp_samples(*bad)


def test_preset_by_name_and_controller_default():
    assert presets.preset("paper", "pressure") == presets.paper("pressure")
    assert presets.preset("default") == presets.default("pressure")
    with pytest.raises(ValueError, match="unknown preset"):
        presets.preset("fast")
    with pytest.raises(ValueError, match="command_kind"):
        presets.paper("voltage")
    assert LearningController().config == presets.default()


def test_extensions_are_validated_together():
    cfg = presets.default()
    with pytest.raises(ValueError, match="SettledBands needs ModelDeadBand"):
        cfg.replace(model_dead_band=None)
    with pytest.raises(ValueError, match="KissFloor needs a pressure-driven piston"):
        cfg.replace(lp=cfg.lp.replace(pressure_piston=None))
    with pytest.raises(ValueError, match="must be a LockupTail or None"):
        cfg.replace(tail=1.0)
    with pytest.raises(ValueError, match="p1_0_bar"):
        cfg.replace(p1_0_bar=25.0)
