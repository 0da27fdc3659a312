"""Golden campaigns: the paper's 2 x 2 grid, 12 iterations, seed 0, against recorded numbers.

The CSV files in ``tests/golden/`` are the ``iterations.csv`` of
``clutch-ilc campaign --iterations 12 --temperature T --inertia J --seed 0`` (compound inner
loop; ``_current``: ``--inner-loop none``, the current command) recorded before
a change that must not move the numbers (the restructuring of ``ilc/`` and
``experiments/``). Every numeric column except the wall-clock ones must agree to 1e-9
relative. When a change is meant to move them, re-record the files in the same commit and
say in its message which columns moved and why (``docs/design-notes.md`` keeps the record).

One set per platform: the closed loop amplifies the last bits of the floating point, which
differ between CPUs (numpy's SIMD paths, the compiled kernels). The first set
(``tests/golden/*.csv``) was recorded on the machines of the earlier sessions;
``tests/golden/machine_b/`` on an AMD EPYC with AVX2 and no AVX-512, where the 40 C rows
agree with the first set to 2e-6 and the 70 C campaigns leave it from iteration 5 (8.4 kg m2)
and 8 (28.6 kg m2) on. A run must match one of the sets in every row and column; a
re-recording re-records every set on its machine (or drops the sets it cannot).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

from experiments.cli import main

GOLDEN = Path(__file__).parent / "golden"
SETS = (GOLDEN, GOLDEN / "machine_b")
"""The recorded sets, one per platform (module docstring)."""
WALL_CLOCK = {"solve_time_s", "estimation_time_s", "solve_fraction", "estimation_fraction",
              "plan_wall_s"}
"""Columns that measure wall time, not behaviour."""


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def _same(a: str, b: str) -> bool:
    try:
        x, y = float(a), float(b)
    except ValueError:
        return a == b
    if math.isnan(x) or math.isnan(y):
        return math.isnan(x) and math.isnan(y)
    return math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12)


def _diffs(golden: list[dict[str, str]], rows: list[dict[str, str]]) -> list[str]:
    if len(rows) != len(golden):
        return [f"{len(rows)} rows, golden {len(golden)}"]
    diffs = []
    for g, r in zip(golden, rows, strict=True):
        for key, value in g.items():
            if key in WALL_CLOCK:
                continue
            assert key in r, f"column {key} disappeared"
            if not _same(value, r[key]):
                diffs.append(f"iteration {g['iteration']} {key}: golden {value}, now {r[key]}")
    return diffs


def test_every_golden_set_has_every_campaign():
    names = sorted(p.name for p in SETS[0].glob("campaign_*.csv"))
    assert len(names) == 5
    for d in SETS[1:]:
        assert sorted(p.name for p in d.glob("campaign_*.csv")) == names, d


@pytest.mark.parametrize("temperature, inertia, inner_loop", [
    (40, 8.4, "compound"), (40, 28.6, "compound"), (70, 8.4, "compound"), (70, 28.6, "compound"),
    (40, 8.4, "none")])
def test_grid_campaign_matches_golden(tmp_path, temperature, inertia, inner_loop):
    suffix = "_current" if inner_loop == "none" else ""
    name = f"campaign_T{temperature}_J{inertia}{suffix}.csv"
    out = tmp_path / "c"
    assert main(["campaign", "--iterations", "12", "--temperature", str(temperature),
                 "--inertia", str(inertia), "--seed", "0", "--out", str(out), "--no-plots",
                 "--quiet", "--inner-loop", inner_loop]) == 0
    rows = _rows(out / "iterations.csv")
    report = []
    for d in SETS:
        diffs = _diffs(_rows(d / name), rows)
        if not diffs:
            return
        report.append(f"{d.name}: " + "; ".join(diffs[:10]))
    raise AssertionError("matches no recorded set (on a new platform: record one, "
                         "tests/golden/machine_b/README.md says how):\n" + "\n".join(report))
