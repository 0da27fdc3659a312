"""Sweeps that lose nothing: dead workers, exceptions, bad returns, unreachable schedulers."""

from __future__ import annotations

import csv
import os
import socket
import sys
import time
from pathlib import Path

import pytest

from experiments.cli import main
from experiments.executors import NO_DASK
from experiments.grid import Condition, expand_grid
from experiments.sweep import run_sweep

FAKE = {"iterations": 1, "inner_loop": "none", "plots": False, "baselines": False,
        "progress": False}


def _read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _row(condition: Condition, iterations: int) -> dict:
    return {"name": condition.name, "group": condition.group, "status": "ok", "error": "",
            "wall_s": 0.0, "iterations": iterations, "temperature_c": condition.temperature_c,
            "inertia_kgm2": condition.inertia_kgm2}


# ---- fake runners (top level: the spawned workers import them) ------------------------
def dying_runner(condition, iterations, out_root, inner_loop, *, plots=True):
    """``T70_J8.4`` kills its worker process every time; the others take a second."""
    if condition.name == "T70_J8.4":
        time.sleep(0.3)  # the healthy condition is running by now
        os._exit(3)
    time.sleep(1.0)
    return _row(condition, iterations)


def exiting_runner(condition, iterations, out_root, inner_loop, *, plots=True):
    """``T70_J8.4`` calls sys.exit, as a library might."""
    if condition.name == "T70_J8.4":
        sys.exit("leaving early")
    return _row(condition, iterations)


BAD_RETURNS = {"T70_J8.4": None, "T80_J8.4": ["not", "a", "row"], "T90_J8.4": {"name": "x"}}


def bad_return_runner(condition, iterations, out_root, inner_loop, *, plots=True):
    """None, a list, a dict without a status for three conditions; a row for the rest."""
    if condition.name in BAD_RETURNS:
        return BAD_RETURNS[condition.name]
    return _row(condition, iterations)


def interrupted_runner(condition, iterations, out_root, inner_loop, *, plots=True):
    raise KeyboardInterrupt


# ---- a dying worker --------------------------------------------------------------------
def test_a_dying_worker_fails_only_its_own_condition(tmp_path):
    """Pool of two: T40 runs beside T70, which kills its worker; T100 waits in the queue.

    The broken pool fails every pending future; T40 and T100 must still end ``ok``, T70
    ``failed`` naming the worker's death, and sweep.csv keep all three rows.
    """
    conds = expand_grid([40, 70, 100], [8.4])
    res = run_sweep(conds, out=tmp_path, workers=2, runner=dying_runner, **FAKE)
    status = {r["name"]: r["status"] for r in res.rows}
    assert status == {"T40_J8.4": "ok", "T70_J8.4": "failed", "T100_J8.4": "ok"}
    bad = res.rows[1]
    assert bad["error"].startswith("WorkerDied: the worker process died twice")
    assert "exit code 3" in bad["error"]
    rows = _read(tmp_path / "sweep.csv")
    assert [(r["name"], r["status"]) for r in rows] == [
        ("T40_J8.4", "ok"), ("T70_J8.4", "failed"), ("T100_J8.4", "ok")]
    assert "WorkerDied" in rows[1]["error"]


# ---- exceptions and bad returns ----------------------------------------------------------
@pytest.mark.parametrize("workers", [0, 2])
def test_system_exit_is_a_failed_row(tmp_path, workers):
    conds = expand_grid([40, 70], [8.4])
    res = run_sweep(conds, out=tmp_path, workers=workers, runner=exiting_runner, **FAKE)
    assert [r["status"] for r in res.rows] == ["ok", "failed"]
    assert res.rows[1]["error"] == "SystemExit: leaving early"
    assert "SystemExit" in (tmp_path / "T70_J8.4" / "error.txt").read_text()
    assert [r["status"] for r in _read(tmp_path / "sweep.csv")] == ["ok", "failed"]


def test_bad_returns_are_failed_rows(tmp_path):
    conds = expand_grid([40, 70, 80, 90], [8.4])
    res = run_sweep(conds, out=tmp_path, workers=0, runner=bad_return_runner, **FAKE)
    assert [r["status"] for r in res.rows] == ["ok", "failed", "failed", "failed"]
    errors = [r["error"] for r in res.rows[1:]]
    assert "returned NoneType (None)" in errors[0]
    assert "returned list" in errors[1]
    assert "status None" in errors[2]
    assert all(e.startswith("bad return:") for e in errors)
    rows = _read(tmp_path / "sweep.csv")
    assert [r["name"] for r in rows] == [c.name for c in conds]
    assert [r["error"] for r in rows[1:]] == errors
    assert "bad return" in (tmp_path / "T70_J8.4" / "error.txt").read_text()


def test_keyboard_interrupt_stops_the_sweep(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        run_sweep(expand_grid([40], [8.4]), out=tmp_path, workers=0,
                  runner=interrupted_runner, **FAKE)


def test_ctrl_c_on_a_sweep_is_one_line_and_the_workers_finish_their_campaigns(tmp_path):
    """Ctrl-C in a terminal signals the whole process group: each pool worker printed a
    KeyboardInterrupt traceback and dropped its campaign. Now the workers ignore it, the
    sweep stops with exit 130 and one line saying how to continue, and the campaigns that
    were running end with their result files."""
    import signal
    import subprocess

    out = tmp_path / "sw"
    p = subprocess.Popen([sys.executable, "-m", "experiments.cli", "sweep", "--temperatures",
                          "40", "--inertias", "8.4", "--variations", "3", "--iterations", "12",
                          "--workers", "2", "--no-baselines", "--no-plots", "--quiet",
                          "--out", str(out)], cwd=Path(__file__).resolve().parents[1],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         start_new_session=True)
    deadline = time.monotonic() + 240
    while not any(out.glob("*/checkpoint.json")) and time.monotonic() < deadline:
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGINT)  # as a terminal's Ctrl-C does
    rc = p.wait(timeout=240)
    err = p.stderr.read().decode()
    assert rc == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines()[-1] == \
        "clutch-ilc: interrupted (run the same command again to continue the sweep)"
    started = [d for d in out.iterdir() if (d / "checkpoint.json").exists()]
    assert started and all((d / "summary.json").exists() for d in started)


# ---- schedulers -----------------------------------------------------------------------
def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_scheduler_fails_fast_and_writes_nothing(tmp_path, capsys):
    address = f"tcp://127.0.0.1:{_closed_port()}"
    out = tmp_path / "sw"
    t0 = time.perf_counter()
    rc = main(["sweep", "--scheduler", address, "--iterations", "1", "--no-baselines",
               "--no-plots", "--quiet", "--out", str(out)])
    assert time.perf_counter() - t0 < 15.0
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and address in err and "Dask scheduler" in err
    assert not (out / "sweep.json").exists() and not out.exists()


def test_a_port_that_answers_but_is_no_scheduler_fails_too(tmp_path, capsys):
    """The dashboard's port given for the scheduler's: the connection is accepted and no
    Dask handshake comes back. It hung for ever (Dask's timeout covers the connection
    only); now exit 2 within the timeout and 5 s, nothing written."""
    import threading

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    held: list[socket.socket] = []

    def serve() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            held.append(conn)  # kept open and silent, as a web server waiting for its
            # request line (Dask's first frame is none) keeps it

    threading.Thread(target=serve, daemon=True).start()
    address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
    out = tmp_path / "sw"
    t0 = time.perf_counter()
    try:
        rc = main(["sweep", "--scheduler", address, "--iterations", "1", "--no-baselines",
                   "--no-plots", "--quiet", "--out", str(out)])
    finally:
        server.close()
        for conn in held:
            conn.close()
    assert time.perf_counter() - t0 < 25.0
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and address in err and "no Dask handshake" in err, err
    assert not out.exists()


def test_scheduler_without_dask_is_a_clear_error(tmp_path, monkeypatch, capsys):
    for name in ("dask.distributed", "distributed"):
        monkeypatch.setitem(sys.modules, name, None)  # import fails as if not installed
    with pytest.raises(ValueError, match=r"needs Dask: pip install clutch-ilc\[dask\]"):
        run_sweep(expand_grid([40], [8.4]), out=tmp_path / "api", scheduler="local", **FAKE)
    assert not (tmp_path / "api").exists()
    rc = main(["sweep", "--scheduler", "local", "--no-baselines", "--quiet",
               "--out", str(tmp_path / "cli")])
    assert rc == 2
    assert capsys.readouterr().err.strip() == f"clutch-ilc: error: {NO_DASK}"


def test_cli_refuses_a_negative_seed(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:  # the parser refuses it: exit 2
        main(["sweep", "--seed", "-1", "--out", str(tmp_path / "sw"), "--quiet"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "seed" in err and "-1" in err
    assert not (tmp_path / "sw").exists()
