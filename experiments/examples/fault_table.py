"""The fault table: what the controller does with a faulty sensor or a plant step.

Campaigns of 12 optimised engagements on the default simulated bench (40 C, 8.4 kg m2,
seed 0, compound pressure loop), with :class:`experiments.faults.FaultyBench` around it:

* each fault in ONE engagement (a) after the clean campaign has converged (the engagement
  after the clean campaign's convergence iteration, so that "the one before the fault" is a
  converged engagement; the middle of the campaign) and (b) in the feed-forward engagement
  (index 0);
* a temperature step (40 -> 70 C) and an inertia step (8.4 -> 28.6 kg m2) at engagement 4;
* with ``--step-seeds N``, a wider table of plant changes (:data:`WIDE_STEPS`: steps at
  engagement 4 of the load inertia up and down, the oil temperature up and down, the
  friction worn or grabbier, a longer piston stroke, and the oil warming from 40 to 70 C
  over engagements 2-6) over campaign seeds 0..N-1, one summary line each.

Per case it prints what the controller did in the faulty engagement and the next ones
(``lp_status``, ``fallback``, gamma, p1, engagement time, jerk, the model updates of its
learn report) and what :func:`ilc.plausibility.check_measurement` says of the faulty record.
The verdict:

* (a) back: the first engagement from which every later one has the jerk within its limit
  and the engagement time within 2 % of the engagement before the fault; PASS if within 3
  clean engagements after the fault.
* (b) there is no engagement before the fault: the reference is the clean campaign's final
  engagement time, and PASS if back no later than 3 engagements after the clean campaign
  converged (it is back there itself).
* plant steps: :func:`experiments.campaign.converged_iteration` on the rows from the step
  on; PASS if converged within 5 engagements of the step.

The controller is :class:`ilc.LearningController` with its plausibility layer
(:mod:`ilc.plausibility`) in front of ``learn()``.

Run:  python -m experiments.examples.fault_table [--iterations 12] [--step-seeds N]
"""

from __future__ import annotations

import argparse
import logging
import math
import time

from experiments.campaign import converged_iteration, new_campaign, run_campaign
from experiments.faults import Fault, FaultyBench, PlantStep
from ilc.controller import LearningController, LearnReport, Plan
from ilc.plausibility import check_measurement
from plant.interface import Engagement, Measurement

log = logging.getLogger("clutch_ilc")

FAULTS: dict[str, Fault] = {
    "nan 3 ms p": Fault("nan", "pressure_bar", start_s=0.3, duration_s=0.003),
    "nan 20 ms p": Fault("nan", "pressure_bar", start_s=0.3, duration_s=0.02),
    "dropout 50 ms w_out": Fault("dropout", "speed_out_rad_s", start_s=0.6, duration_s=0.05),
    "spike x3 w_out": Fault("spike", "speed_out_rad_s", start_s=0.3, duration_s=0.6, seed=1),
    "stuck+noise p": Fault("stuck", "pressure_bar", start_s=0.1, noise=0.02, seed=2),
    "frozen p": Fault("frozen", "pressure_bar", start_s=0.2),
    "offset +0.8 bar p": Fault("offset", "pressure_bar", start_s=0.0, amplitude=0.8),
}
"""The faults of the table: the issue's cases (output speed at 0 for 50 ms, speed spikes,
a stuck pressure sensor with noise, NaN) and the other kinds."""

STEPS = {"step 40->70 C": {"temperature_c": 70.0}, "step 8.4->28.6 kg m2": {"inertia_kgm2": 28.6}}
STEP_AT = 4
WIDE_STEPS: dict[str, tuple[float, float, tuple[tuple[int, dict], ...]]] = {
    "inertia 8.4 -> 28.6 kg m2": (40.0, 8.4, ((STEP_AT, {"inertia_kgm2": 28.6}),)),
    "inertia 28.6 -> 8.4 kg m2": (40.0, 28.6, ((STEP_AT, {"inertia_kgm2": 8.4}),)),
    "inertia 8.4 -> 14 kg m2": (40.0, 8.4, ((STEP_AT, {"inertia_kgm2": 14.0}),)),
    "oil 40 -> 70 C": (40.0, 8.4, ((STEP_AT, {"temperature_c": 70.0}),)),
    "oil 70 -> 40 C": (70.0, 8.4, ((STEP_AT, {"temperature_c": 40.0}),)),
    "oil warming 40 -> 70 C": (40.0, 8.4, tuple((k, {"temperature_c": 40.0 + 6.0 * (k - 1)})
                                               for k in range(2, 7))),
    "friction x 0.8 (worn)": (40.0, 8.4, ((STEP_AT, {"friction_mu_scale": 0.8}),)),
    "friction x 1.2": (40.0, 8.4, ((STEP_AT, {"friction_mu_scale": 1.2}),)),
    "piston stroke + 20 %": (40.0, 8.4, ((STEP_AT, {"piston_gap_m": 1.2}),)),
}
"""The wider plant-step table (``--step-seeds``): start temperature (C), start inertia
(kg m2) and the plant changes, each ``(engagement, changes)`` (``piston_gap_m`` as a factor
on the start bench's). The warming oil goes up by 6 C an engagement from engagement 2 to 6
(46 -> 70 C), a transmission's warm-up compressed into five engagements."""
RECOVERY = 3
"""Clean engagements allowed after a fault to be back (jerk and engagement time)."""
STEP_RECOVERY = 5
TIME_TOL = 0.02


class RecordingController(LearningController):
    """The controller as it is, keeping every learn report (``model_updates`` are not in
    the campaign rows)."""

    def __init__(self, config=None) -> None:
        super().__init__(config)
        self.reports: list[LearnReport] = []

    def learn(self, plan: Plan, measurement: Measurement) -> LearnReport:
        report = super().learn(plan, measurement)
        self.reports.append(report)
        return report


def run_case(iterations: int, faults=None, steps=(), *, temperature_c: float = 40.0,
             inertia_kgm2: float = 8.4, seed: int = 0
             ) -> tuple[list[dict], list, list[Engagement]]:
    """One campaign; returns its rows, the learn reports and the engagements (as the
    controller saw them)."""
    bench, state = new_campaign(iterations=iterations, temperature_c=temperature_c,
                                inertia_kgm2=inertia_kgm2, seed=seed)
    state.controller = RecordingController(state.controller.config)
    seen: list[Engagement] = []
    fb = FaultyBench(bench, faults or {}, plant_steps=steps)
    engage = fb.engage

    def recording_engage(command, command_sample_time, *, kind):
        e = engage(command, command_sample_time, kind=kind)
        seen.append(e)
        return e

    fb.engage = recording_engage
    state = run_campaign(fb, state=state, plots=False)
    return state.rows, state.controller.reports, seen


def _updates(report: LearnReport) -> str:
    u = report.model_updates
    text = "; ".join(f"{k}: {v}" for k, v in u.items())
    return text if len(text) <= 110 else text[:107] + "..."


def _row(r: dict) -> str:
    return (f"{r['lp_status']:>11} fb={r['fallback']} gamma={r['gamma']:.3f} "
            f"p1={r['p1_bar']:.2f} t={r['engagement_time_s']:.3f} s "
            f"jerk={r['max_abs_jerk']:.0f}")


def back_at(rows: list[dict], after: int, t_ref: float) -> int | None:
    """First iteration > ``after`` from which every row has the jerk within its limit and
    the engagement time within TIME_TOL of ``t_ref``."""
    first = None
    for r in reversed(rows):
        if r["iteration"] <= after:
            break
        t, j = float(r["engagement_time_s"]), float(r["max_abs_jerk"])
        if not (math.isfinite(t) and abs(t - t_ref) <= TIME_TOL * t_ref
                and j <= float(r["jerk_limit"])):
            break
        first = int(r["iteration"])
    return first


def wide_step_row(name: str, iterations: int, seeds: range) -> dict:
    """One :data:`WIDE_STEPS` case over campaign ``seeds`` (the README's plant-step line).

    Parameters
    ----------
    name : str
        A key of :data:`WIDE_STEPS`.
    iterations : int
        Optimised engagements per campaign.
    seeds : range
        Campaign seeds (sensor noise) of the default simulated bench.

    Returns
    -------
    dict
        Per seed (lists): ``conv``, the convergence iteration on the rows from the last
        change on (None: none); ``jerk_ratio``, the final engagement's jerk over its limit;
        ``unsynchronised``, the engagements from the last change on that did not lock.
        ``last_change``: the engagement of the last change.
    """
    from plant import BenchConfig

    temperature, inertia, changes = WIDE_STEPS[name]
    steps = []
    for at, ch in changes:
        ch = dict(ch)
        if "piston_gap_m" in ch:
            ch["piston_gap_m"] *= BenchConfig().piston_gap_m
        steps.append(PlantStep(at, ch))
    last = max(st.at for st in steps)
    out = {"conv": [], "jerk_ratio": [], "unsynchronised": [], "last_change": last}
    for seed in seeds:
        rows, _, _ = run_case(iterations, steps=steps, temperature_c=temperature,
                              inertia_kgm2=inertia, seed=seed)
        out["conv"].append(converged_iteration([r for r in rows if r["iteration"] >= last]))
        out["jerk_ratio"].append(float(rows[-1]["max_abs_jerk"]) / float(rows[-1]["jerk_limit"]))
        out["unsynchronised"].append(sum(not math.isfinite(float(r["engagement_time_s"]))
                                         for r in rows[last:]))
    return out


def wide_step_counts(row: dict, iterations: int) -> tuple[int, int, int]:
    """Of a :func:`wide_step_row`: the campaigns converged again within
    :data:`STEP_RECOVERY` engagements of the last change, those whose final engagement is
    within the jerk limit, and those in which no engagement from the last change on locked
    (``iterations`` optimised engagements, iteration 0 the feed-forward one)."""
    last = row["last_change"]
    back = sum(c is not None and c - last <= STEP_RECOVERY for c in row["conv"])
    within = sum(x <= 1.0 for x in row["jerk_ratio"])
    lost = sum(u == iterations + 1 - last for u in row["unsynchronised"])
    return back, within, lost


def _wide_table(iterations: int, n_seeds: int) -> None:
    seeds = range(n_seeds)
    print(f"\nplant changes (at engagement {STEP_AT} unless named), campaign seeds "
          f"0-{n_seeds - 1}, {iterations} iterations: converged again within {STEP_RECOVERY} "
          f"engagements of the last change / final engagement within the jerk limit / never "
          f"synchronised again")
    for name in WIDE_STEPS:
        r = wide_step_row(name, iterations, seeds)
        back, within, lost = wide_step_counts(r, iterations)
        print(f"  {name:<26} {back}/{n_seeds}  {within}/{n_seeds}  {lost}/{n_seeds}   "
              f"converged at {r['conv']}, final jerk / limit "
              f"{[round(x, 2) for x in r['jerk_ratio']]}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--step-seeds", type=int, default=0, metavar="N",
                    help="also the wider plant-step table over campaign seeds 0..N-1")
    args = ap.parse_args(argv)
    if args.iterations < STEP_AT + 2 or args.step_seeds < 0:
        ap.error(f"--iterations must be at least {STEP_AT + 2} and --step-seeds >= 0")
    logging.basicConfig(level=logging.ERROR)
    n = args.iterations
    t0 = time.perf_counter()
    print(f"fault table: default bench 40 C 8.4 kg m2 seed 0, {n} iterations")
    clean, _, _ = run_case(n)
    opt = [r for r in clean if r["iteration"] >= 1]
    c0 = converged_iteration(opt)
    t_final = float(clean[-1]["engagement_time_s"])
    mid = c0 + 1 if c0 is not None and c0 + 1 + RECOVERY <= n else n // 2
    print(f"clean: converged at {c0}, final t={t_final:.3f} s jerk="
          f"{clean[-1]['max_abs_jerk']:.0f} (limit {clean[-1]['jerk_limit']:.0f}); "
          f"mid-campaign fault at engagement {mid}")
    passed = total = 0
    for name, fault in FAULTS.items():
        for where, k in (("mid", mid), ("ff", 0)):
            rows, reports, seen = run_case(n, {k: fault})
            e = seen[k]
            layer = check_measurement(e.measurement, command=e.command,
                                      command_sample_time_s=e.command_sample_time_s,
                                      command_kind=e.kind,
                                      previous=seen[k - 1].measurement if k else None)
            if k:
                t_ref, limit_it = float(rows[k - 1]["engagement_time_s"]), k + RECOVERY
            else:
                t_ref, limit_it = t_final, (c0 if c0 is not None else n) + RECOVERY
            b = back_at(rows, k, t_ref)
            ok = b is not None and b <= limit_it
            passed += ok
            total += 1
            print(f"\n[{'PASS' if ok else 'FAIL'}] {name} @ {where} (engagement {k}): back at "
                  f"{b} (needed <= {limit_it}; t_ref {t_ref:.3f} s)")
            print(f"   layer: {layer.summary()[:150]}")
            print(f"   fault: {_row(rows[k])}")
            print(f"          models: {_updates(reports[k])}")
            for r in rows[k + 1:k + 1 + RECOVERY]:
                print(f"   it {r['iteration']:>2}: {_row(r)}")
            print(f"   final: {_row(rows[-1])}")
    for name, changes in STEPS.items():
        rows, reports, _ = run_case(n, steps=[PlantStep(STEP_AT, changes)])
        conv = converged_iteration([r for r in rows if r["iteration"] >= STEP_AT])
        ok = conv is not None and conv - STEP_AT <= STEP_RECOVERY
        passed += ok
        total += 1
        print(f"\n[{'PASS' if ok else 'FAIL'}] {name} @ engagement {STEP_AT}: converged again "
              f"at {conv} (needed <= {STEP_AT + STEP_RECOVERY})")
        for r in rows[STEP_AT:]:
            print(f"   it {r['iteration']:>2}: {_row(r)}")
    print(f"\n{passed} of {total} cases pass ({time.perf_counter() - t0:.0f} s)")
    if args.step_seeds:
        _wide_table(n, args.step_seeds)
        print(f"({time.perf_counter() - t0:.0f} s in all)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
