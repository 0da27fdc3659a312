"""The fault table as tests: one faulty engagement, or a plant step, in a 12-iteration campaign.

The cases and the verdicts are those of ``experiments/examples/fault_table.py`` (the README's
fault table): within 3 clean engagements after a sensor fault the jerk is back within its
limit and the engagement time within 2 % of the engagement before the fault (for a fault in
the feed-forward engagement: of the clean campaign's final engagement, by 3 engagements
after the clean campaign converged); after a plant step the campaign converges again within
5 engagements.
"""

from __future__ import annotations

import numpy as np
import pytest

from experiments.campaign import converged_iteration
from experiments.examples.fault_table import (
    FAULTS,
    RECOVERY,
    STEP_AT,
    STEP_RECOVERY,
    STEPS,
    back_at,
    run_case,
)
from experiments.faults import PlantStep
from ilc import presets

N = 12


@pytest.fixture(scope="module")
def clean():
    rows, _, _ = run_case(N)
    c0 = converged_iteration([r for r in rows if r["iteration"] >= 1])
    assert c0 is not None and c0 + 1 + RECOVERY <= N, "the clean campaign must converge"
    return rows, c0


@pytest.mark.parametrize("where", ["mid", "ff"])
@pytest.mark.parametrize("name", list(FAULTS))
def test_back_after_one_faulty_engagement(clean, name, where):
    rows0, c0 = clean
    k = c0 + 1 if where == "mid" else 0
    rows, reports, seen = run_case(N, {k: FAULTS[name]})
    if k:
        t_ref, limit = float(rows[k - 1]["engagement_time_s"]), k + RECOVERY
    else:
        t_ref, limit = float(rows0[-1]["engagement_time_s"]), c0 + RECOVERY
    back = back_at(rows, k, t_ref)
    assert back is not None and back <= limit, (name, where, back, limit)
    # every command of the campaign stayed in range and nothing raised
    assert all(r["lp_status"] in ("optimal", "feedforward") or r["fallback"] for r in rows)
    lp = presets.default("pressure").lp
    assert len(seen) == N + 1
    assert all(np.all((e.command >= lp.u_lb) & (e.command <= lp.u_ub)) for e in seen)


@pytest.mark.parametrize("name", [
    "step 40->70 C",
    pytest.param("step 8.4->28.6 kg m2", marks=pytest.mark.xfail(
        strict=True, reason="measured: converged again 7 engagements after the step; p1 "
                            "has to rise from about 4.5 to 9.6 bar")),
])
def test_converged_again_after_a_plant_step(name):
    rows, _, _ = run_case(N, steps=[PlantStep(STEP_AT, STEPS[name])])
    conv = converged_iteration([r for r in rows if r["iteration"] >= STEP_AT])
    assert conv is not None and conv - STEP_AT <= STEP_RECOVERY, conv


def test_the_wider_plant_step_table_runs_its_steps():
    """``--step-seeds``: one step of the wider table on one campaign seed, as the README's
    plant-step line is made (a longer piston stroke: the controller re-learns the fill)."""
    from experiments.examples.fault_table import (
        WIDE_STEPS,
        main,
        wide_step_counts,
        wide_step_row,
    )

    assert set(WIDE_STEPS) >= {"inertia 8.4 -> 28.6 kg m2", "oil 40 -> 70 C"}
    r = wide_step_row("piston stroke + 20 %", 8, range(1))
    assert len(r["conv"]) == len(r["jerk_ratio"]) == len(r["unsynchronised"]) == 1
    assert r["unsynchronised"] == [0] and r["conv"][0] is not None
    assert 0.0 < r["jerk_ratio"][0] < 5.0
    with pytest.raises(SystemExit):
        main(["--iterations", "3"])
    assert wide_step_counts(r, 8) == (1, int(r["jerk_ratio"][0] <= 1.0), 0)
    # the counts: back within 5 of the last change, within the limit, never locked again
    made_up = {"last_change": 4, "conv": [9, 10, None], "jerk_ratio": [0.9, 1.2, 3.0],
               "unsynchronised": [0, 2, 9]}
    assert wide_step_counts(made_up, 12) == (1, 1, 1)
