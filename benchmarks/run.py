"""``clutch-ilc bench``: run the benchmarks, write ``bench.json`` and print a table.

Solver (:mod:`benchmarks.solver`), simulator, estimator and campaign
(:mod:`benchmarks.campaign`: a campaign's time by part, the valve characterisation, sweep
throughput on the local pool).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time


def _clean(v):
    """JSON-safe: NaN and inf as null, numpy scalars as Python numbers."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if hasattr(v, "item"):
        v = v.item()
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _table(results: dict) -> str:
    lines = []
    for key, value in results.items():
        if isinstance(value, dict):
            inner = ", ".join(f"{k}={_fmt(v)}" for k, v in value.items())
            lines.append(f"{key:32s} {inner}")
        else:
            lines.append(f"{key:32s} {_fmt(value)}")
    return "\n".join(lines)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def run_bench(args: argparse.Namespace) -> int:
    """Run the simulator, estimator, solver and campaign benchmarks; write ``DIR/bench.json``."""
    from benchmarks.campaign import run_campaign_benchmark
    from benchmarks.estimator import run_estimator_benchmark
    from benchmarks.simulator import run_simulator_benchmark
    from benchmarks.solver import format_table, run_solver_benchmark

    if args.quick and args.repeats is not None:
        raise ValueError(f"--quick runs 3 repetitions; --repeats {args.repeats} asks for "
                         "another number: give one of them")
    repeats = 3 if args.quick else (20 if args.repeats is None else args.repeats)
    t0 = time.perf_counter()
    results: dict = {"machine": platform.platform(), "python": platform.python_version(),
                     "repeats": repeats}
    results.update(run_simulator_benchmark(repeats=repeats))
    results.update(run_estimator_benchmark(repeats=repeats))
    solver = run_solver_benchmark(repeats=repeats, quick=args.quick)
    results.update(solver)
    results.update(run_campaign_benchmark(repeats=min(repeats, 5), quick=args.quick))
    results["bench_wall_s"] = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench.json").write_text(json.dumps(_clean(results), indent=2) + "\n")
    print(format_table(solver))
    print()
    print(_table({k: v for k, v in results.items() if k not in solver}))
    print(f"\nwritten {args.out / 'bench.json'}")
    return 0
