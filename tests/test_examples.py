"""The example scripts run (with a reduced iteration count) and print what they promise."""

import runpy

import pytest


@pytest.mark.parametrize(("module", "header", "rows"), [
    ("experiments.examples.learning_campaign", "t_eng", 2),
    ("experiments.examples.temperature_inertia_sweep", "converged", 3),
    ("experiments.examples.solver_timing", "K1*=", 4),
])
def test_example_runs(module, header, rows, monkeypatch, capsys):
    monkeypatch.setenv("CLUTCH_ILC_EXAMPLE_ITERATIONS", "2")
    runpy.run_module(module, run_name="__main__")
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    assert header in lines[0]
    assert len(lines) == rows + 1  # a header (or first line) and one line per row
    if module.endswith("solver_timing"):
        assert "same K1* = True" in lines[-1]
