"""A user's bench through the front door: ``clutch-ilc campaign --bench MODULE:FACTORY``."""

from __future__ import annotations

import ast
import csv
import json
import logging
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

from experiments.benches import parse_bench_arg, parse_bench_value
from experiments.cli import main
from experiments.metrics import MEASURED_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "experiments" / "examples" / "user_bench.py"

FACTORIES = textwrap.dedent('''
    """Tiny factories for the tests: the example bench, with and without truth, and bad ones."""
    import dataclasses

    import numpy as np

    from experiments.examples.user_bench import make_bench


    def good(**kwargs):
        return make_bench(**kwargs)


    class _Real:
        """The example bench as a real one: no truth, no get_state, a current command."""

        command_kind = "current"

        def __init__(self, **kwargs):
            self._b = make_bench(command_kind="current", **kwargs)
            self.sample_time = self._b.sample_time

        def engage(self, command, command_sample_time, *, kind):
            e = self._b.engage(command, command_sample_time, kind=kind)
            return dataclasses.replace(e, truth=None)


    def real(**kwargs):
        return _Real(**kwargs)


    def boom(**kwargs):
        raise RuntimeError("no rig\\nconnected")


    def number(**kwargs):
        return 42


    class _NoEngage:
        sample_time = 0.001


    def no_engage(**kwargs):
        return _NoEngage()


    class _BadTime:
        sample_time = -1.0

        def engage(self, command, command_sample_time, *, kind):
            raise AssertionError


    def bad_time(**kwargs):
        return _BadTime()


    def narrow(**kwargs):
        b = make_bench(**kwargs)
        b.command_range = (0.0, 10.0)
        return b


    not_callable = 3


    class _Faulty:
        """The example bench with one fault, chosen by ``mode``, from engagement ``at`` on."""

        def __init__(self, mode, at=0, sample_time=None, **kwargs):
            self._b = make_bench(**kwargs)
            self.mode, self.at, self.calls = mode, at, 0
            self.sample_time = self._b.sample_time if sample_time is None else sample_time
            self.commands = []

        def get_state(self):
            if self.mode == "state_raises":
                raise RuntimeError("EEPROM read failed")
            if self.mode == "state_array":
                return {"x": self.commands[-1] if self.commands else 0.0}
            return None

        @property
        def command_range(self):
            if self.mode == "range_raises":
                raise RuntimeError("range EEPROM not readable")
            if self.mode == "range_bug":
                return self._no_such_attribute
            return None

        def engage(self, command, command_sample_time, *, kind):
            self.calls += 1
            self.commands.append(command)
            if self.mode == "raises" and self.calls > self.at:
                raise RuntimeError("hardware tripped:\\nover-temperature")
            e = self._b.engage(command, command_sample_time, kind=kind)
            m = e.measurement
            if self.mode == "lists":
                m = dataclasses.replace(m, **{f.name: getattr(m, f.name).tolist()
                                              for f in dataclasses.fields(m)})
            elif self.mode == "half":
                m = dataclasses.replace(m, **{f.name: getattr(m, f.name)[:m.t.size // 2]
                                              for f in dataclasses.fields(m)})
            elif self.mode == "long":  # 50 ms more after the command
                k = 50
                dt = m.t[1] - m.t[0]
                m = dataclasses.replace(m, **{f.name: np.concatenate(
                    [getattr(m, f.name), getattr(m, f.name)[-1] + np.zeros(k)])
                    for f in dataclasses.fields(m)})
                m = dataclasses.replace(m, t=np.arange(m.t.size) * dt)
            elif self.mode == "ms":
                m = dataclasses.replace(m, t=m.t * 1000.0)
            elif self.mode == "late":
                m = dataclasses.replace(m, t=m.t + 5.0)
            elif self.mode == "reuse":  # views of buffers the next engagement overwrites
                if not hasattr(self, "_buf"):
                    self._buf = {f.name: np.zeros(100_000) for f in dataclasses.fields(m)}
                n = m.t.size
                for f in dataclasses.fields(m):
                    self._buf[f.name][:n] = getattr(m, f.name)
                m = dataclasses.replace(m, **{k: v[:n] for k, v in self._buf.items()})
            return dataclasses.replace(e, measurement=m)


    def faulty(**kwargs):
        return _Faulty(**kwargs)
''')

RESULT_FILES = ("iterations.csv", "summary.json", "traces.npz", "checkpoint.json",
                "engagements.png", "learning.png", "predictions.png", "performance.png")


@pytest.fixture(scope="module")
def factories(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("factories") / "my_rig.py"
    path.write_text(FACTORIES)
    return path


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path / "iterations.csv") as fh:
        return list(csv.DictReader(fh))


def test_value_parsing_is_literal_never_evaluated():
    assert parse_bench_value("true") is True and parse_bench_value("False") is False
    assert parse_bench_value("null") is None
    assert parse_bench_value("3") == 3 and isinstance(parse_bench_value("3"), int)
    assert parse_bench_value("1.5") == 1.5 and parse_bench_value("1e-3") == 1e-3
    assert parse_bench_value("inf") == math.inf
    assert parse_bench_value('"40"') == "40"
    assert parse_bench_value("/dev/ttyUSB0") == "/dev/ttyUSB0"
    assert parse_bench_value("__import__('os')") == "__import__('os')"
    assert parse_bench_arg("temperature_c=70") == ("temperature_c", 70)
    assert parse_bench_arg("name=a=b") == ("name", "a=b")


def test_campaign_on_the_example_bench_writes_every_result_file(tmp_path):
    out = tmp_path / "c"
    assert main(["campaign", "--bench", f"{EXAMPLE}:make_bench", "--bench-arg",
                 "temperature_c=70", "--bench-arg", "seed=3", "--iterations", "2", "--out",
                 str(out), "--quiet"]) == 0
    for name in RESULT_FILES:
        assert (out / name).stat().st_size > 0, name
    rows = _rows(out)
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    for r in rows:  # the example bench has truth: both kinds of figures
        assert math.isfinite(float(r["max_abs_jerk"]))
        for k in MEASURED_COLUMNS:
            assert math.isfinite(float(r[k])), k
    s = json.loads((out / "summary.json").read_text())
    assert s["temperature_c"] == 70.0 and s["inertia_kgm2"] == 8.4  # declared by the bench
    assert s["command_kind"] == "pressure"
    # the driveline check sees the bench's shaft from its sensors (the bench's own physics)
    from experiments.examples.user_bench import Parameters
    f_hz, zeta = Parameters().shaft_mode()
    assert abs(s["driveline_mode_hz"] / f_hz - 1.0) < 0.05
    assert 0.0 < s["driveline_damping_ratio"] < 0.3
    meta = json.loads((out / "checkpoint.json").read_text())["checkpoint"]["meta"]
    assert meta["bench_module"] == str(EXAMPLE) and meta["bench_factory"] == "make_bench"
    assert meta["bench_args"] == {"temperature_c": 70, "seed": 3}


def test_module_name_form_and_a_bench_without_truth(tmp_path, factories, monkeypatch, capsys):
    """A dotted module on sys.path; the bench declares a current command, no temperature
    (taken from the measurement) and returns no truth: true columns NaN, measured filled."""
    monkeypatch.syspath_prepend(str(factories.parent))
    out = tmp_path / "c"
    assert main(["campaign", "--bench", "my_rig:real", "--iterations", "2", "--out",
                 str(out), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    assert "bench my_rig:real" in printed and "(measured)" in printed
    rows = _rows(out)
    for r in rows:
        assert math.isnan(float(r["engagement_time_s"])) and math.isnan(float(r["max_abs_jerk"]))
        assert math.isfinite(float(r["engagement_time_measured_s"]))
        assert math.isfinite(float(r["max_abs_jerk_measured"]))
    s = json.loads((out / "summary.json").read_text())
    assert s["command_kind"] == "current"
    assert s["temperature_c"] == pytest.approx(40.0, abs=0.1)  # mean measured oil temperature
    assert s["inertia_kgm2"] is None


def test_resume_of_a_user_bench_campaign_equals_an_uninterrupted_one(tmp_path, factories):
    """The factory is imported again from the checkpoint and get_state() restored: the same
    numbers as without the interruption."""
    from experiments.benches import new_user_campaign
    from experiments.campaign import run_campaign

    spec = f"{factories}:good"
    full = tmp_path / "full"
    assert main(["campaign", "--bench", spec, "--bench-arg", "seed=2", "--iterations", "3",
                 "--out", str(full), "--quiet", "--no-plots"]) == 0
    part = tmp_path / "part"
    bench, state = new_user_campaign(spec, {"seed": 2}, iterations=3)

    def stop(i, total, row):
        if i == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(bench, state=state, out=part, progress=stop, plots=False)
    assert main(["campaign", "--resume", str(part), "--bench", spec, "--quiet",
                 "--no-plots"]) == 0
    a, b = _rows(full), _rows(part)
    assert len(a) == len(b) == 4
    for ra, rb in zip(a, b, strict=True):  # the resumed LP agrees to ~1e-12, not bit for bit
        for k in ("engagement_time_s", "max_abs_jerk", "gamma", "p1_bar", *MEASURED_COLUMNS):
            assert math.isclose(float(ra[k]), float(rb[k]), rel_tol=1e-9), k


def test_resume_without_get_state_continues_with_a_warning(tmp_path, factories, caplog):
    from experiments.benches import new_user_campaign
    from experiments.campaign import run_campaign

    out = tmp_path / "c"
    bench, state = new_user_campaign(f"{factories}:real", iterations=2)

    def stop(i, total, row):
        if i == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(bench, state=state, out=out, progress=stop, plots=False)
    with caplog.at_level(logging.WARNING, logger="clutch_ilc"):
        assert main(["campaign", "--resume", str(out), "--bench", f"{factories}:real",
                     "--quiet", "--no-plots"]) == 0
    assert "get_state" in caplog.text
    assert len(_rows(out)) == 3


@pytest.mark.parametrize(("args", "needle"), [
    (["--bench", "no_such_module_xyz:make"], "cannot import module 'no_such_module_xyz'"),
    (["--bench", "/no/such/rig.py:make"], "no such file"),
    (["--bench", "{f}:missing"], "has no factory 'missing'"),
    (["--bench", "{f}:not_callable"], "not callable"),
    (["--bench", "{f}:boom"], "boom() raised RuntimeError: no rig connected"),
    (["--bench", "{f}:good", "--bench-arg", "colour=3"], "unknown parameter(s) colour"),
    (["--bench", "{f}:number"], "not a plant.interface.Bench: it has no sample_time"),
    (["--bench", "{f}:no_engage"], "has no engage() method"),
    (["--bench", "{f}:bad_time"], "sample_time is -1.0"),
    (["--bench", "{f}"], "MODULE:FACTORY"),
    (["--bench", "{f}:good", "--bench-arg", "seed=1", "--bench-arg", "seed=2"],
     "seed is given twice"),
    (["--bench", "{f}:good", "--temperature", "40"], "--temperature: an option of the "
                                                     "simulated bench"),
    (["--bench", "{f}:good", "--inner-loop", "none"], "--inner-loop"),
    (["--bench-arg", "seed=1"], "--bench-arg needs --bench"),
    (["--bench", "{f}:narrow"], "outside the bench's command range [0, 10]"),
])
def test_bad_bench_inputs_exit_2_with_one_line(args, needle, factories, tmp_path, capsys):
    args = [a.replace("{f}", str(factories)) for a in args]
    code = main(["campaign", *args, "--iterations", "1", "--out", str(tmp_path / "c"),
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert needle in err, err


@pytest.mark.parametrize(("mode", "needle"), [
    ("range_raises", "reading command_range raised RuntimeError: range EEPROM not readable"),
    ("range_bug", "reading command_range raised AttributeError"),
])
def test_a_failing_command_range_is_one_line_before_any_engagement(mode, needle, factories,
                                                                   tmp_path, capsys):
    code = main(["campaign", "--bench", f"{factories}:faulty", "--bench-arg", f"mode={mode}",
                 "--iterations", "1", "--out", str(tmp_path / "c"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and needle in err, err
    assert not (tmp_path / "c" / "checkpoint.json").exists()


def test_a_bench_sample_time_off_the_model_grid_is_refused_first(factories, tmp_path, capsys):
    code = main(["campaign", "--bench", f"{factories}:faulty", "--bench-arg", "mode=none",
                 "--bench-arg", "sample_time=0.003", "--iterations", "1", "--out",
                 str(tmp_path / "c"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "every 0.003 s" in err and "every 0.01 s" in err, err
    assert not (tmp_path / "c" / "checkpoint.json").exists()


@pytest.mark.parametrize(("mode", "at", "needle", "kept"), [
    ("raises", 0, "engage() raised RuntimeError: hardware tripped: over-temperature", 0),
    ("raises", 2, "engage() raised RuntimeError: hardware tripped: over-temperature", 2),
    ("half", 0, "the protocol asks for", 0),
    ("ms", 0, "time stamps run 0 .. 1549 s", 0),
    ("late", 0, "time stamps run 5 ..", 0),
])
def test_a_bench_failing_mid_campaign_is_one_line_and_resumable(mode, at, needle, kept,
                                                                 factories, tmp_path, capsys):
    """Exit 1, one line naming the bench and its error, nothing learnt from the bad record,
    and the engagements before it kept in the checkpoint with the command to resume."""
    out = tmp_path / "c"
    spec = f"{factories}:faulty"
    code = main(["campaign", "--bench", spec, "--bench-arg", f"mode={mode}", "--bench-arg",
                 f"at={at}", "--iterations", "3", "--out", str(out), "--quiet", "--no-plots"])
    err = capsys.readouterr().err
    assert code == 1, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert needle in err and spec in err, err
    if kept:
        assert f"continue with --resume {out} --bench {spec}" in err, err
        rows = json.loads((out / "checkpoint.json").read_text())["checkpoint"]["rows"]
        assert len(rows) == kept
    else:
        assert "--resume" not in err


def test_list_channels_and_a_failing_get_state_still_run(factories, tmp_path, caplog):
    from experiments.benches import new_user_campaign
    from experiments.campaign import run_campaign

    ref, state = new_user_campaign(f"{factories}:faulty", {"mode": "none"}, iterations=2)
    want = [r["max_abs_jerk_measured"] for r in run_campaign(ref, state=state, plots=False).rows]
    for mode in ("lists", "state_raises", "state_array", "long"):
        bench, state = new_user_campaign(f"{factories}:faulty", {"mode": mode}, iterations=2)
        with caplog.at_level(logging.WARNING, logger="clutch_ilc"):
            caplog.clear()
            state = run_campaign(bench, state=state, out=tmp_path / mode, plots=False)
        if mode != "long":  # 50 ms of a standing record more: the same engagements
            assert [r["max_abs_jerk_measured"] for r in state.rows] == want, mode
        assert state.bench_state is None
        assert caplog.text.count("get_state() failed") == mode.startswith("state"), caplog.text
        assert caplog.text.count("the protocol asks for") == (mode == "long"), caplog.text
    assert [r["lp_status"] for r in state.rows] == ["feedforward", "optimal", "optimal"]


def test_run_campaign_checks_any_bench_and_takes_a_folder_name(factories, tmp_path):
    """Through the Python API (no --bench): a bench returning lists, or views of buffers it
    overwrites at the next engagement, runs as the plain one does; ``out`` may be a str."""
    from experiments.benches import load_bench
    from experiments.campaign import run_campaign

    def campaign(mode):
        bench, _ = load_bench(f"{factories}:faulty", {"mode": mode})
        return run_campaign(bench, iterations=2, out=str(tmp_path / mode), plots=False)

    ref = campaign("none")
    assert (tmp_path / "none" / "iterations.csv").is_file()
    for mode in ("lists", "reuse"):
        state = campaign(mode)
        assert [r["max_abs_jerk_measured"] for r in state.rows] == \
            [r["max_abs_jerk_measured"] for r in ref.rows], mode
        assert state.controller.refused_measurements == 0, mode
        for key in ("it00_measured_pressure_bar", "it01_measured_speed_out_rad_s"):
            np.testing.assert_array_equal(state.traces[key], ref.traces[key], err_msg=mode)
    bad, _ = load_bench(f"{factories}:faulty", {"mode": "late"})
    from experiments.benches import BenchError
    with pytest.raises(BenchError, match="time stamps run 5"):
        run_campaign(bad, iterations=1, plots=False)


@pytest.mark.parametrize(("arg", "needle"), [
    ("novalue", "must be KEY=VALUE, got 'novalue'"), ("=3", "Python identifier, got ''"),
    ("1x=2", "Python identifier, got '1x'"), ('s="open', "bad quoted string")])
def test_bad_bench_arg_syntax_is_a_parser_error(arg, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["campaign", "--bench", "x:y", "--bench-arg", arg, "--out", "o"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and needle in err, err


def test_resume_refuses_a_new_bench(tmp_path, capsys):
    code = main(["campaign", "--resume", str(tmp_path), "--bench", "x:y", "--bench-arg", "a=1"])
    assert code == 2 and "--bench-arg cannot change it" in capsys.readouterr().err


def test_config_bench_table_is_refused_with_a_user_bench(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[bench]\ntemperature_c = 50.0\n[controller]\ngamma0 = 0.2\n")
    code = main(["campaign", "--bench", f"{EXAMPLE}:make_bench", "--config", str(cfg),
                 "--out", str(tmp_path / "c")])
    assert code == 2 and "[bench] table" in capsys.readouterr().err


def test_config_controller_table_applies_to_a_user_bench(tmp_path):
    from argparse import Namespace

    from experiments.campaign import campaign_from_args

    cfg = tmp_path / "c.toml"
    cfg.write_text("[controller]\npreset = \"paper\"\ngamma0 = 0.25\n")
    args = Namespace(resume=None, bench=f"{EXAMPLE}:make_bench", bench_arg=None,
                     out=tmp_path / "c", force=False, config=cfg, solver=None, iterations=2,
                     temperature=None, inertia=None, seed=None, inner_loop=None)
    _, state = campaign_from_args(args)
    assert state.controller.config.gamma0 == 0.25
    assert state.controller.config.command_kind == "pressure"


SIMULATOR = ("plant.bench", "plant.kernel", "plant.config", "plant.physics", "experiments",
             "ilc", "identification")


def test_example_bench_imports_only_the_interface():
    tree = ast.parse(EXAMPLE.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0
            names.add(node.module or "")
    allowed_roots = {"__future__", "math", "dataclasses", "typing", "numpy", "scipy"}
    for n in names:
        assert n == "plant.interface" or n.split(".")[0] in allowed_roots, n
        assert not n.startswith(SIMULATOR), n
    assert "plant" not in names


def test_example_bench_is_physical():
    """Record length, ranges, the kiss point, the shaft mode; current command too."""
    from experiments.examples.user_bench import Parameters, make_bench

    p = Parameters()
    assert p.kiss_bar == pytest.approx(2.5)
    f, zeta = p.shaft_mode()
    assert 10.0 < f < 12.0 and 0.08 < zeta < 0.12
    bench = make_bench()
    cmd = np.concatenate([np.full(10, 8.0), np.full(10, 3.0), np.linspace(3.5, 12.0, 80),
                          np.full(50, 12.0)])
    e = bench.engage(cmd, 0.01, kind="pressure")
    m, tr = e.measurement, e.truth
    assert m.t.size == 1500 and np.all(np.isfinite(m.speed_out_rad_s))
    assert np.all(m.speed_out_rad_s >= 0) and m.speed_out_rad_s[0] == 0.0  # wheel from rest
    assert m.speed_in_rad_s[0] == pytest.approx(50.0, rel=0.02)  # the drum reads at once
    assert 0.05 < tr.contact_time_s < 0.3 and math.isfinite(tr.lockup_time_s)
    assert tr.slip[-1] == 0.0 and abs(tr.speed_out_rad_s[-1] - 50.0) < 5.0
    assert np.max(tr.chamber_pressure_bar) < 20.5 and np.min(tr.piston_position_m) >= 0.0
    e2 = make_bench(command_kind="current").engage(np.full(150, 0.6), 0.01, kind="current")
    assert math.isfinite(e2.truth.contact_time_s)
    with pytest.raises(TypeError, match="unknown parameter"):
        make_bench(tempreature_c=40)
    with pytest.raises(ValueError, match="command_kind"):
        make_bench(command_kind="torque")


class _Wrap:
    """The example bench, handing its records through ``change(engagement, command)``."""

    def __init__(self, change, **attrs):
        from experiments.examples.user_bench import make_bench

        self._b, self._change = make_bench(), change
        self.sample_time = self._b.sample_time
        for k, v in attrs.items():
            setattr(self, k, v)

    def engage(self, command, command_sample_time, *, kind):
        e = self._b.engage(command, command_sample_time, kind=kind)
        return self._change(e, command)


def _zero_the_buffer(e, command):
    command[:] = 0.0  # a DAQ buffer cleared after the engagement
    return e


def _bad_truth(e, command):
    import dataclasses

    return dataclasses.replace(e, truth=dataclasses.replace(e.truth, slip=e.truth.slip[:-7]))


def _masked(e, command):
    import dataclasses

    p = np.ma.masked_array(e.measurement.pressure_bar, mask=np.zeros(e.measurement.t.size))
    p.mask[200:350] = True  # the DAQ's invalid samples
    return dataclasses.replace(e, measurement=dataclasses.replace(e.measurement, pressure_bar=p))


def _column(e, command):
    import dataclasses

    m = e.measurement
    return dataclasses.replace(e, measurement=dataclasses.replace(
        m, pressure_bar=m.pressure_bar[:, None]))


def test_run_campaign_keeps_the_plan_and_checks_truth_and_channels(tmp_path, caplog):
    """Through the Python API: a bench writing into the command it was given left the plan
    zeroed (every record then refused as an offset); a truth of other lengths was an
    IndexError deep in the metrics, now dropped with a warning; masked samples were learnt
    from as values, now NaN (refused); a 2-D channel a BenchError naming its shape."""
    from experiments.benches import BenchError
    from experiments.campaign import run_campaign

    ref = run_campaign(_Wrap(lambda e, c: e), iterations=2, plots=False)
    state = run_campaign(_Wrap(_zero_the_buffer), iterations=2, plots=False)
    assert [r["gamma"] for r in state.rows] == [r["gamma"] for r in ref.rows]
    assert state.controller.refused_measurements == 0
    np.testing.assert_array_equal(state.traces["it01_command"], ref.traces["it01_command"])
    assert state.traces["it01_command"].max() > 5.0
    with caplog.at_level(logging.WARNING, logger="clutch_ilc"):
        state = run_campaign(_Wrap(_bad_truth), iterations=1, plots=False)
    assert "a truth that is not one (slip has" in caplog.text
    assert math.isnan(state.rows[-1]["engagement_time_s"])  # scored from the sensors
    assert math.isfinite(state.rows[-1]["engagement_time_measured_s"])
    state = run_campaign(_Wrap(_masked), iterations=1, plots=False)
    assert np.isnan(state.traces["it00_measured_pressure_bar"][200:350]).all()
    with pytest.raises(BenchError, match="pressure_bar must be 1-D, got shape"):
        run_campaign(_Wrap(_column), iterations=1, plots=False)


def test_run_campaign_checks_what_the_bench_declares(tmp_path):
    """sample_time and command_kind as --bench checks them; a declared current bench gets
    the current preset, and a controller of the other kind is refused; a declared
    temperature and inertia reach the result files."""
    from experiments.benches import BenchError
    from experiments.campaign import run_campaign, summary
    from ilc import LearningController, presets

    for bad, match in ((0, "sample_time is 0"), (None, "sample_time is None"),
                       ("0.001", "sample_time is '0.001'")):
        b = _Wrap(lambda e, c: e)
        b.sample_time = bad
        with pytest.raises(ValueError, match=match):
            run_campaign(b, iterations=1, plots=False)

    class Raises(_Wrap):
        @property
        def command_kind(self):
            raise RuntimeError("EEPROM")

    with pytest.raises(BenchError, match="raised RuntimeError: EEPROM"):
        run_campaign(Raises(lambda e, c: e), iterations=1, plots=False)
    with pytest.raises(ValueError, match="command_kind is 'Current'"):
        run_campaign(_Wrap(lambda e, c: e, command_kind="Current"), iterations=1, plots=False)
    with pytest.raises(ValueError, match="the bench takes a current command"):
        run_campaign(_Wrap(lambda e, c: e, command_kind="current"),
                     LearningController(presets.default("pressure")), iterations=1,
                     plots=False)
    declared = _Wrap(lambda e, c: e, temperature_c=55.0, inertia_kgm2=28.6)
    s = summary(run_campaign(declared, iterations=1, plots=False))
    assert (s["temperature_c"], s["inertia_kgm2"]) == (55.0, 28.6)


def test_remember_record_needs_the_command():
    from ilc import LearningController
    from plant.interface import Measurement

    n = 300
    m = Measurement(t=np.arange(n) * 1e-3, current_a=np.full(n, 0.5),
                    pressure_bar=np.full(n, 3.0), speed_in_rad_s=np.full(n, 100.0),
                    speed_out_rad_s=np.zeros(n), temperature_c=np.full(n, 40.0))
    with pytest.raises(ValueError, match="needs the command"):
        LearningController().remember_record(m, None)


def test_a_complex_channel_and_a_get_state_of_mixed_keys(caplog):
    """A complex channel lost its imaginary part with only a numpy warning; a get_state()
    with int and str keys passed the check and killed the campaign in the checkpoint's
    sorted dump. Now a BenchError naming the channel, and a logged run without bench state."""
    import dataclasses

    from experiments.benches import BenchError
    from experiments.campaign import run_campaign

    def complex_pressure(e, command):
        m = e.measurement
        return dataclasses.replace(e, measurement=dataclasses.replace(
            m, pressure_bar=m.pressure_bar + 1e-3j))

    with pytest.raises(BenchError, match="pressure_bar must be real numbers, got complex"):
        run_campaign(_Wrap(complex_pressure), iterations=1, plots=False)
    b = _Wrap(lambda e, c: e)
    b.get_state = lambda: {1: "a", "x": 2}
    with caplog.at_level(logging.WARNING, logger="clutch_ilc"):
        state = run_campaign(b, iterations=1, plots=False, out=None)
    assert state.bench_state is None and "get_state() failed" in caplog.text
