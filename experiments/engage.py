"""``clutch-ilc engage``: one open-loop engagement, its traces and a figure."""

from __future__ import annotations

import argparse

from experiments.metrics import engagement_time_s, max_abs_jerk
from experiments.plots import plot_engagement
from experiments.profiles import fill_ramp_profile, load_profile, step_profile
from experiments.results import engagement_arrays, save_json, save_npz
from plant import BenchConfig, make_bench


def bench_config(args: argparse.Namespace) -> BenchConfig:
    """The bench configuration of the CLI options (TOML file, then temperature/inertia)."""
    base = BenchConfig.from_toml(args.config) if args.config else BenchConfig()
    return base.replace(temperature_c=args.temperature, inertia_kgm2=args.inertia)


def run_engage(args: argparse.Namespace) -> int:
    """Run one engagement and write ``traces.npz``, ``engagement.png``, ``summary.json``."""
    cfg = bench_config(args)
    ts = args.command_sample_time
    kind = "current"
    loop = None
    if args.profile == "ramp":
        command = fill_ramp_profile(sample_time_s=ts)
    elif args.profile == "step":
        command = step_profile(sample_time_s=ts)
    else:
        if args.file is None:
            raise ValueError("--profile file needs --file PATH")
        command = load_profile(args.file)
        kind = args.kind
        if kind == "pressure":
            from experiments.valve import default_pressure_loop
            loop = default_pressure_loop(cfg)
    bench = make_bench(cfg, seed=args.seed, pressure_loop=loop)
    e = bench.engage(command, ts, kind=kind)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    save_npz(out / "traces.npz", engagement_arrays(e))
    plot_engagement(e, out / "engagement.png",
                    title=f"{args.profile} profile, {cfg.temperature_c:g} C, "
                          f"{cfg.inertia_kgm2:g} kg m2")
    summary = {"profile": args.profile, "temperature_c": cfg.temperature_c,
               "inertia_kgm2": cfg.inertia_kgm2, "contact_time_s": e.truth.contact_time_s,
               "lockup_time_s": e.truth.lockup_time_s,
               "engagement_time_s": engagement_time_s(e), "max_abs_jerk": max_abs_jerk(e)}
    save_json(out / "summary.json", summary)
    print(f"contact {summary['contact_time_s']:.3f} s, lock-up {summary['lockup_time_s']:.3f} s, "
          f"engagement {summary['engagement_time_s']:.3f} s -> {out}")
    return 0
