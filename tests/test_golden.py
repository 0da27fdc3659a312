"""Golden campaigns: the paper's 2 x 2 grid, 12 iterations, seed 0, against recorded numbers.

Each folder of ``tests/golden/`` is one recorded set: the ``iterations.csv`` of
``clutch-ilc campaign --iterations 12 --temperature T --inertia J --seed 0`` (compound inner
loop; ``_current``: ``--inner-loop none``, the current command) for the five
:data:`CAMPAIGNS`, and ``platform.json``, the platform it was recorded on
(:func:`fingerprint`). Every numeric column except the wall-clock ones must agree to 1e-9
relative with a set of this platform. When a change is meant to move the numbers,
re-record in the same commit (``python tests/test_golden.py record NAME``) and say in its
message which columns moved and why (``docs/design-notes.md`` keeps the record).

One set per platform: the closed loop amplifies the last bits of the floating point, which
differ between CPUs (numpy's SIMD paths, the BLAS kernels) and package versions, so a set
is only a reference on the platform it was recorded on. On a platform with no set the
test is skipped and says how to record one (``tests/golden/README.md``); the behaviour
tests of the other modules (convergence, jerk, the fault table) run everywhere.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

from experiments.cli import main
from experiments.export import platform_info

GOLDEN = Path(__file__).parent / "golden"
CAMPAIGNS = ((40, 8.4, "compound"), (40, 28.6, "compound"), (70, 8.4, "compound"),
             (70, 28.6, "compound"), (40, 8.4, "none"))
"""(temperature deg C, inertia kg m2, inner loop) of the golden campaigns."""
PLATFORM_JSON = "platform.json"
WALL_CLOCK = {"solve_time_s", "estimation_time_s", "solve_fraction", "estimation_fraction",
              "plan_wall_s"}
"""Columns that measure wall time, not behaviour."""


def fingerprint() -> dict:
    """What a golden set's numbers depend on: the CPU (model, numpy's SIMD extensions), the
    machine type and the numerical packages' versions (cvxpy is not on the default path)."""
    info = platform_info()
    pk = info["packages"]
    return {"machine": info["machine"], "cpu": info["cpu"], "simd": list(info["simd"]),
            **{k: pk.get(k) for k in ("numpy", "scipy", "highspy", "numba")}}


def recorded_sets() -> list[Path]:
    """The folders of ``tests/golden/`` that hold a set (a ``platform.json``)."""
    return sorted(d for d in GOLDEN.iterdir() if (d / PLATFORM_JSON).is_file())


def sets_of_this_platform() -> list[Path]:
    here = fingerprint()
    return [d for d in recorded_sets()
            if json.loads((d / PLATFORM_JSON).read_text()).get("fingerprint") == here]


def _name(temperature: float, inertia: float, inner_loop: str) -> str:
    return f"campaign_T{temperature}_J{inertia}{'_current' if inner_loop == 'none' else ''}.csv"


def _campaign(out: Path, temperature: float, inertia: float, inner_loop: str) -> Path:
    assert main(["campaign", "--iterations", "12", "--temperature", str(temperature),
                 "--inertia", str(inertia), "--seed", "0", "--out", str(out), "--no-plots",
                 "--quiet", "--inner-loop", inner_loop]) == 0
    return out / "iterations.csv"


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


def test_every_golden_set_has_every_campaign_and_its_platform():
    sets = recorded_sets()
    assert sets, "no golden set in tests/golden"
    names = sorted(_name(*c) for c in CAMPAIGNS)
    keys = set(fingerprint())
    for d in sets:
        assert sorted(p.name for p in d.glob("campaign_*.csv")) == names, d
        doc = json.loads((d / PLATFORM_JSON).read_text())
        assert set(doc["fingerprint"]) == keys, d


@pytest.mark.parametrize("temperature, inertia, inner_loop", CAMPAIGNS)
def test_grid_campaign_matches_golden(tmp_path, temperature, inertia, inner_loop):
    sets = sets_of_this_platform()
    if not sets:
        pytest.skip(f"no golden set recorded for this platform ({fingerprint()}); "
                    "record one: tests/golden/README.md")
    rows = _rows(_campaign(tmp_path / "c", temperature, inertia, inner_loop))
    report = []
    for d in sets:
        diffs = _diffs(_rows(d / _name(temperature, inertia, inner_loop)), rows)
        if not diffs:
            return
        report.append(f"{d.name}: " + "; ".join(diffs[:10]))
    raise AssertionError("matches no set of this platform:\n" + "\n".join(report))


def record(name: str) -> Path:
    """Run the five campaigns and write them, with this platform, to ``tests/golden/name``
    (the commit that adds or changes the folder is the code they were recorded with)."""
    out = GOLDEN / name
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for i, c in enumerate(CAMPAIGNS):
            shutil.copy(_campaign(Path(tmp) / str(i), *c), out / _name(*c))
    doc = {"fingerprint": fingerprint(), "recorded_with": "python tests/test_golden.py record"}
    (out / PLATFORM_JSON).write_text(json.dumps(doc, indent=1) + "\n")
    return out


if __name__ == "__main__":  # python tests/test_golden.py record NAME
    if len(sys.argv) != 3 or sys.argv[1] != "record":
        sys.exit("usage: python tests/test_golden.py record NAME")
    print(record(sys.argv[2]))
