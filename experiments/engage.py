"""``clutch-ilc engage``: one open-loop engagement, its traces and a figure; with
``--repeat N`` the same command N times, and the spread of its engagement time."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from experiments.config import bench_only_config
from experiments.metrics import engagement_time_s, max_abs_jerk, repeatability
from experiments.plots import plot_engagement
from experiments.profiles import fill_ramp_profile, load_profile, step_profile
from experiments.results import engagement_arrays, save_csv, save_json, save_npz
from plant import make_bench
from plant.bench import PRESSURE_COMMAND_MAX_BAR

MAX_ENGAGEMENT_S = 60.0
"""Longest engagement ``clutch-ilc engage`` runs (command samples x ``--command-sample-time``),
s: the bench records 1000 samples a second of it; an engagement is over in about 2 s."""


def _check_command(command: np.ndarray, ts: float, kind: str, cfg, source: str) -> None:
    """The command of ``source`` checked before anything runs: samples, length and range
    (those of :meth:`plant.SimulatedBench.engage`), ``ValueError`` naming the value."""
    if command.size == 0:
        raise ValueError(f"--command-sample-time {ts:g} s leaves {source} without a sample "
                         f"(it is shorter than one command sample)")
    duration = command.size * ts
    if duration > MAX_ENGAGEMENT_S:
        raise ValueError(f"{source}: {command.size} samples of --command-sample-time {ts:g} s "
                         f"make a {duration:g} s engagement, longer than "
                         f"{MAX_ENGAGEMENT_S:g} s")
    bad = np.flatnonzero(~np.isfinite(command))
    if bad.size:
        raise ValueError(f"{source}: sample {int(bad[0])} is {float(command[bad[0]])!r}: a "
                         "command must be finite")
    hi, unit = ((cfg.valve_current_max_a, "A") if kind == "current"
                else (PRESSURE_COMMAND_MAX_BAR, "bar"))
    out = np.flatnonzero((command < 0.0) | (command > hi + 1e-12))
    if out.size:
        raise ValueError(f"{source}: sample {int(out[0])} is {float(command[out[0]]):g} {unit}, "
                         f"outside the bench's {kind} command range 0..{hi:g} {unit}"
                         + (" (is it a pressure command? --kind pressure)"
                            if kind == "current" and float(command.max()) <= 20.0 else ""))


def _refuse_a_campaign_folder(out: Path) -> None:
    """ValueError where ``out`` holds a campaign or a sweep: engage's ``traces.npz`` and
    ``summary.json`` would replace theirs (an engagement replayed from a campaign's
    ``traces.npz`` into its own folder overwrote them without a word)."""
    from experiments import checkpoint
    from experiments.campaign import result_files_in

    found = result_files_in(out)
    if checkpoint.exists(out) or (out / "sweep.json").exists() or \
            any(n in found for n in ("iterations.csv", "models.json", "results.mat")):
        raise ValueError(f"--out {out} holds a campaign or a sweep: engage would overwrite "
                         "its traces.npz and summary.json; give another --out")


def run_engage(args: argparse.Namespace) -> int:
    """Run one engagement and write ``traces.npz``, ``engagement.png``, ``summary.json``.

    Every input is checked before the engagement runs (``ValueError``: exit 2): the output
    folder (:func:`experiments.paths.check_output_dir`), the configuration, the command
    file, and the command itself (finite, within the bench's range, at least one sample of
    ``--command-sample-time`` >= the bench's 1 ms, at most :data:`MAX_ENGAGEMENT_S`).
    """
    from experiments.paths import check_input_file, check_output_dir

    out = check_output_dir(args.out, "--out")
    _refuse_a_campaign_folder(out)
    if args.profile != "file":
        for opt, given in (("--file", args.file), ("--key", getattr(args, "key", None)),
                           ("--kind", "pressure" if args.kind == "pressure" else None)):
            if given is not None:
                raise ValueError(f"{opt} {given} needs --profile file (the {args.profile} "
                                 "profile is a current command)")
    elif args.file is None:
        raise ValueError("--profile file needs --file PATH")
    else:
        check_input_file(args.file, "--file")
    cfg = bench_only_config(args)
    ts = args.command_sample_time
    if not ts >= cfg.sample_time_s * (1 - 1e-9):
        raise ValueError(f"--command-sample-time {ts:g} s is shorter than the bench's sample "
                         f"time {cfg.sample_time_s:g} s")
    kind = "current"
    loop = None
    if args.profile in ("ramp", "step"):
        make = fill_ramp_profile if args.profile == "ramp" else step_profile
        try:
            command = make(sample_time_s=ts)
        except ValueError as exc:  # e.g. a sample time longer than the whole profile
            raise ValueError(f"--command-sample-time {ts:g} s: {exc}") from None
        source = f"the {args.profile} profile"
    else:
        command = load_profile(args.file, getattr(args, "key", None))
        kind = args.kind
        source = f"--file {args.file}"
    _check_command(np.asarray(command, dtype=float), ts, kind, cfg, source)
    if kind == "pressure":
        from experiments.valve import default_pressure_loop
        loop = default_pressure_loop(cfg)
    bench = make_bench(cfg, seed=args.seed or 0, pressure_loop=loop)
    e = bench.engage(command, ts, kind=kind)
    out.mkdir(parents=True, exist_ok=True)
    save_npz(out / "traces.npz", engagement_arrays(e))
    plot_engagement(e, out / "engagement.png",
                    title=f"{args.profile} profile, {cfg.temperature_c:g} C, "
                          f"{cfg.inertia_kgm2:g} kg m2")
    summary = {"profile": args.profile, "temperature_c": cfg.temperature_c,
               "inertia_kgm2": cfg.inertia_kgm2, "contact_time_s": e.truth.contact_time_s,
               "lockup_time_s": e.truth.lockup_time_s,
               "engagement_time_s": engagement_time_s(e), "max_abs_jerk": max_abs_jerk(e)}
    repeat = getattr(args, "repeat", 1)
    if repeat > 1:
        rows = [_repeat_row(1, e)]
        for k in range(2, repeat + 1):  # the bench's noise sequence goes on
            rows.append(_repeat_row(k, bench.engage(command, ts, kind=kind)))
        save_csv(out / "repeat.csv", rows, list(rows[0]))
        rep = repeatability([r["engagement_time_s"] for r in rows])
        summary["repeat"] = rep
        rule = ("" if repeat < 3 else  # the rate needs three distinct runs
                f"; a frozen plan passes the convergence rule's time band "
                f"{100 * rep['rule_pass_rate']:.1f} % of the time")
        print(f"{repeat} engagements of the same command: engagement time "
              f"{rep['mean_s']:.4f} s, std {1e3 * rep['std_s']:.1f} ms, range "
              f"{1e3 * rep['range_s']:.1f} ms; pairs more than 2 % apart "
              f"{100 * rep['pair_out_of_band']:.1f} %{rule}")
    save_json(out / "summary.json", summary)
    print(f"contact {summary['contact_time_s']:.3f} s, lock-up {summary['lockup_time_s']:.3f} s, "
          f"engagement {summary['engagement_time_s']:.3f} s -> {out}")
    return 0


def _repeat_row(k: int, e) -> dict:
    return {"run": k, "engagement_time_s": engagement_time_s(e),
            "max_abs_jerk": max_abs_jerk(e), "contact_time_s": e.truth.contact_time_s,
            "lockup_time_s": e.truth.lockup_time_s}
