"""``clutch-ilc bench``: the benchmark keys of the solver, simulator and estimator issues."""

import json

from experiments.cli import main


def test_bench_writes_all_keys(tmp_path, capsys):
    assert main(["bench", "--out", str(tmp_path), "--quick"]) == 0
    data = json.loads((tmp_path / "bench.json").read_text())
    for key in ("bisection_ms", "bisection_rebuild_ms", "bisection_direct_ms",
                "bisection_warm_ms", "objective_rel_diff", "sim_realtime_factor",
                "oe_update_ms"):
        assert key in data, key
    for solver in ("CLARABEL", "HIGHS", "OSQP"):
        assert solver in data["bisection_ms"]
    assert data["objective_rel_diff"] < 1e-6
    assert data["sim_realtime_factor"] > 1.0 and data["oe_update_ms"] > 0
    assert "written" in capsys.readouterr().out
    # the campaign-level keys (issue 17): parts of an engagement, characterisation, pool
    for part in ("simulate", "plan", "estimate", "bookkeeping"):
        assert data[f"campaign_{part}_ms"] >= 0.0, part
        assert data[f"campaign_{part}_mean_ms"] >= 0.0, part
    # the mean over the optimised engagements lies between 0 and the slowest plan
    assert data["campaign_plan_max_ms"] >= data["campaign_plan_mean_ms"] > 0
    assert data["campaign_simulate_ms"] > 0 and data["campaign_plan_ms"] > 0
    assert data["campaign_plan_max_ms"] >= data["campaign_plan_ms"]
    assert 0 < data["campaign_characterisation_s"] < 60
    assert data["characterisation_quick_s"] > 0 and data["campaign_lps_per_plan"] >= 1
    assert data["sweep_conditions_per_min"] > 0 and data["sweep_workers"] >= 1
