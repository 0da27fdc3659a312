"""clutch-ilc engage: one engagement, its result files, and the repeatability of a command."""

import csv
import json
import math

import numpy as np
import pytest

from experiments.cli import main
from experiments.metrics import repeatability
from ilc import presets


def test_repeatability_counts_pairs_and_rule_triples_exactly():
    same = repeatability([1.0, 1.0, 1.0])
    assert same["std_s"] == 0.0 and same["pair_out_of_band"] == 0.0
    assert same["rule_pass_rate"] == 1.0
    one_off = repeatability([1.0, 1.0, 1.0, 1.05])
    # 6 of the 12 ordered pairs involve the 1.05 s run and are 5 % apart
    assert one_off["pair_out_of_band"] == pytest.approx(6 / 12)
    # triples (a, b, c): c one of the three 1.0 s runs and a, b the other two: 6 of 24
    assert one_off["rule_pass_rate"] == pytest.approx(6 / 24)
    assert one_off["range_s"] == pytest.approx(0.05)
    edge = repeatability([1.0, 1.015, 0.985])
    # 1.015 and 0.985 are 3 % apart; each is within 2 % of the 1.0 s run
    assert edge["pair_out_of_band"] == pytest.approx(2 / 6)
    assert edge["rule_pass_rate"] == pytest.approx(2 / 6)  # c = the 1.0 s run only
    with_nan = repeatability([1.0, math.nan, 1.0])
    assert with_nan["mean_s"] == 1.0 and with_nan["pair_out_of_band"] == pytest.approx(4 / 6)
    assert math.isnan(repeatability([1.0, 1.0])["rule_pass_rate"])
    with pytest.raises(ValueError, match="tol"):
        repeatability([1.0, 1.0, 1.0], tol=0.0)


def test_engage_writes_traces_figure_and_summary(tmp_path, capsys):
    out = tmp_path / "ramp"
    assert main(["engage", "--profile", "ramp", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert 0.15 < s["contact_time_s"] < 0.25 and 0.7 < s["lockup_time_s"] < 1.0
    assert (out / "traces.npz").exists() and (out / "engagement.png").exists()
    assert not (out / "repeat.csv").exists()
    assert "lock-up" in capsys.readouterr().out


def test_repeat_open_loop_current_is_exactly_repeatable(tmp_path):
    """A current command drives the valve open loop: sensor noise never reaches the plant,
    so every engagement is the same."""
    out = tmp_path / "rep"
    assert main(["engage", "--profile", "ramp", "--repeat", "3", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "repeat.csv")))
    assert [int(r["run"]) for r in rows] == [1, 2, 3]
    assert len({r["engagement_time_s"] for r in rows}) == 1
    rep = json.loads((out / "summary.json").read_text())["repeat"]
    assert rep["std_s"] == 0.0 and rep["rule_pass_rate"] == 1.0


def test_repeat_pressure_command_from_npz_spreads_a_little(tmp_path, capsys):
    """Through the pressure loop the measurement noise reaches the valve: the same pressure
    command gives lock-up instants a fraction of a ms apart, not identical and not far apart."""
    cmd = presets.default().feedforward.command(0.01)
    npz = tmp_path / "traces.npz"
    np.savez(npz, it00_command=cmd)
    out = tmp_path / "p"
    assert main(["engage", "--profile", "file", "--file", str(npz), "--kind", "pressure",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--key" in err and "it00_command" in err
    assert main(["engage", "--profile", "file", "--file", str(npz), "--key", "it00_command",
                 "--kind", "pressure", "--repeat", "4", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "repeat.csv")))
    times = [float(r["engagement_time_s"]) for r in rows]
    assert len(times) == 4 and all(math.isfinite(t) for t in times)
    assert max(times) - min(times) < 0.01  # the engagement time is read on the sample grid
    # the lock-up instant itself is not quantised: noise moves it, by well under a ms
    lockup = [float(r["lockup_time_s"]) for r in rows]
    assert 0.0 < max(lockup) - min(lockup) < 0.002
    assert "std" in capsys.readouterr().out


def test_a_campaign_file_without_a_bench_table_is_the_default_bench(tmp_path, capsys):
    """A campaign configuration (only [controller]) given to engage: the default bench, as
    with no file (it was read as a flat bench table and refused: 'unknown parameter
    controller')."""
    cfg = tmp_path / "campaign.toml"
    cfg.write_text("[controller]\ngamma0 = 0.2\n")
    assert main(["engage", "--profile", "ramp", "--config", str(cfg), "--out",
                 str(tmp_path / "a")]) == 0
    assert main(["engage", "--profile", "ramp", "--out", str(tmp_path / "b")]) == 0
    a = json.loads((tmp_path / "a" / "summary.json").read_text())
    b = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert a["engagement_time_s"] == b["engagement_time_s"]
    capsys.readouterr()
