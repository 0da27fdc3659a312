"""Files and commands a user can trust (issue 14): the bad-input table, crafted checkpoints,
kill -9 and resume, bounds from the bench, and the planning budget of a campaign.

The table (:data:`BAD`) is ``docs/reliability.md``: every case exits with status 2 and ONE
line on stderr that names the bad value, before any engagement runs and without creating
its output folder; :data:`SAFE` are the cases with a documented behaviour other than that.
``python tests/test_reliability.py`` prints the table's rows with the messages of today.

Covered elsewhere and referenced here: the controller's planning budget per engagement and
the unsynchronisable LP (``tests/test_controller_guards.py``:
``test_a_spent_planning_budget_keeps_the_last_feasible_plan``,
``test_an_lp_that_cannot_synchronise_is_infeasible``), the dying worker of a sweep
(``tests/test_sweep_failures.py``: ``test_a_dying_worker_fails_only_its_own_condition``;
``tests/test_sweep_executors.py``), the unreachable ``--scheduler``
(``tests/test_sweep_failures.py``: ``test_an_unreachable_scheduler_fails_fast_and_writes_nothing``)
and the bad ``--bench`` inputs (``tests/test_user_bench.py``).
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from experiments.cli import main

ROOT = Path(__file__).resolve().parents[1]

# ---- the files of the table ------------------------------------------------------------------
TOML = {
    "forgetting": '[controller.estimation]\nforgetting = "x"\n',
    "beta": '[controller.lp]\nbeta = "abc"\n',
    "p1_bounds": "[controller.laws]\np1_bounds_bar = [1, 2, 3]\n",
    "p1_bounds_text": '[controller.laws]\np1_bounds_bar = ["a", 2]\n',
    "rho": "[controller.laws]\nrho = 0.6\n",
    "nb_huge": "[controller.estimation]\nnb = 100000\n",
    "k2_star_huge": "[controller.lp]\nk2_star = 10000000\n",
    "u_ub": "[controller.lp]\nu_ub = 30\n",
    "u_lb": "[controller.lp]\nu_lb = -5\n",
    "u_ub_p1": "[controller]\np1_0_bar = 19\n[controller.lp]\nu_ub = 30\n",
    "u_ub_low": "[controller.lp]\nu_ub = 5\n",
    "preset": '[controller]\npreset = "fast"\n',
    "command_kind": '[controller]\ncommand_kind = "current"\n',
    "lp_none": '[controller]\nlp = "none"\n',
    "lp_number": "[controller]\nlp = 5\n",
    "gamma_bool": "[controller]\ngamma0 = true\n",
    "nb_float": "[controller.estimation]\nnb = 2.5\n",
    "unknown_key": "[controller]\ncolour = 3\n",
    "moved_key": "[controller]\nforgetting = 0.9\n",
    "plan_budget": "[controller.solver]\nplan_budget_s = 0\n",
    "solver_name": '[controller.solver]\nsolver = "GUROBI"\n',
    "controller_number": "controller = 5\n",
    "unknown_table": "[other]\nx = 1\n",
    "syntax": "[controller\nx = 1\n",
    "deep": "[campaign]\niterations = " + "[" * 3000 + "]" * 3000 + "\n",
    "bench_cold": "[bench]\ntemperature_c = -50\n",
    "bench_text": '[bench]\ntemperature_c = "hot"\n',
    "bench_heavy": "[bench]\ninertia_kgm2 = 1e6\n",
    "bench_light": "[bench]\ninertia_kgm2 = 1e-9\n",
    "bench_unknown": "[bench]\nfoo = 1\n",
    "bench_number": "bench = 5\n",
    "bench_far": "[bench]\nline_diameter_m = 1e6\n",
    "bench_teeth": '[bench]\nspeed_sensor = "tooth_wheel"\ntooth_wheel_teeth = 7\n',
    "time_limit": "[controller.solver]\ntime_limit_per_lp_s = 1e-6\n",
    "iterations_huge": "[campaign]\niterations = 5000\n",
    "bench_narrow_valve": "[bench]\nvalve_current_max_a = 0.5\n",
    "controller_nan": "[controller]\ngamma0 = nan\n",
    "lp_sample_1s": "[controller.lp]\nsample_time_s = 1.0\n",
    "campaign_text": "[campaign]\niterations = \"2\"\n",
    "tail_dwell": "[controller.tail]\ndwell_s = 1e9\n",
    "tail_rate": "[controller.tail]\nrate_per_s = 1e-7\n",
}
"""Configuration files of the table, ``{d}/NAME.toml``."""

BAD: list = [
    # ---- the command line as a whole ----
    pytest.param([], ["required"], id="no-command"),
    pytest.param(["bogus"], ["'bogus'"], id="unknown-command"),
    pytest.param(["campaign", "--bogus", "--out", "{out}"], ["--bogus"], id="unknown-option"),
    # ---- campaign: numbers ----
    pytest.param(["campaign", "--iterations", "0", "--out", "{out}"], ["--iterations", "'0'"],
                 id="campaign-iterations-0"),
    pytest.param(["campaign", "--iterations", "x", "--out", "{out}"], ["--iterations", "'x'"],
                 id="campaign-iterations-text"),
    pytest.param(["campaign", "--iterations", "1.5", "--out", "{out}"],
                 ["--iterations", "'1.5'"], id="campaign-iterations-float"),
    pytest.param(["campaign", "--iterations", "1000000000000", "--out", "{out}"],
                 ["--iterations must be at most 1000", "'1000000000000'"],
                 id="campaign-iterations-huge"),
    pytest.param(["campaign", "--config", "{d}/iterations_huge.toml", "--out", "{out}"],
                 ["[campaign] iterations", "iterations_huge.toml", "at most 1000"],
                 id="config-campaign-iterations-huge"),
    pytest.param(["campaign", "--config", "{d}/bench_narrow_valve.toml", "--out", "{out}"],
                 ["valve_current_max_a = 0.5 A", "below the valve test's 1.2 A"],
                 id="config-bench-valve-range-below-the-test"),
    pytest.param(["campaign", "--config", "{d}/lp_sample_1s.toml", "--out", "{out}"],
                 ["lp_sample_1s.toml: [controller.lp]", "lp.sample_time_s = 1 s",
                  "no sample"], id="config-lp-sample-time-beyond-the-feedforward"),
    pytest.param(["campaign", "--temperature", "x", "--out", "{out}"],
                 ["--temperature", "'x'"], id="campaign-temperature-text"),
    pytest.param(["campaign", "--temperature", "nan", "--out", "{out}"],
                 ["--temperature", "'nan'"], id="campaign-temperature-nan"),
    pytest.param(["campaign", "--temperature", "-30", "--out", "{out}"],
                 ["--temperature", "'-30'", "0..150"], id="campaign-temperature-minus-30"),
    pytest.param(["campaign", "--temperature", "-1", "--out", "{out}"],
                 ["--temperature", "'-1'"], id="campaign-temperature-minus-1"),
    pytest.param(["campaign", "--temperature", "151", "--out", "{out}"],
                 ["--temperature", "'151'"], id="campaign-temperature-151"),
    pytest.param(["campaign", "--inertia", "1e6", "--out", "{out}"],
                 ["--inertia", "'1e6'", "1..1000"], id="campaign-inertia-1e6"),
    pytest.param(["campaign", "--inertia", "1e-9", "--out", "{out}"],
                 ["--inertia", "'1e-9'"], id="campaign-inertia-1e-9"),
    pytest.param(["campaign", "--inertia", "0", "--out", "{out}"], ["--inertia", "'0'"],
                 id="campaign-inertia-0"),
    pytest.param(["campaign", "--inertia", "-8.4", "--out", "{out}"],
                 ["--inertia", "'-8.4'"], id="campaign-inertia-negative"),
    pytest.param(["campaign", "--inertia", "inf", "--out", "{out}"], ["--inertia", "'inf'"],
                 id="campaign-inertia-inf"),
    pytest.param(["campaign", "--seed", "-1", "--out", "{out}"], ["--seed", "'-1'"],
                 id="campaign-seed-negative"),
    pytest.param(["campaign", "--seed", "x", "--out", "{out}"], ["--seed", "'x'"],
                 id="campaign-seed-text"),
    pytest.param(["campaign", "--solver", "gurobi", "--out", "{out}"], ["'GUROBI'"],
                 id="campaign-solver"),
    pytest.param(["campaign", "--inner-loop", "pid", "--out", "{out}"], ["'pid'"],
                 id="campaign-inner-loop"),
    # ---- campaign: the output folder ----
    pytest.param(["campaign"], ["--out DIR is required"], id="campaign-no-out"),
    pytest.param(["campaign", "--out", ""], ["--out", "''"], id="campaign-out-empty"),
    pytest.param(["campaign", "--out", "{d}/afile"], ["--out", "afile", "is a file"],
                 id="campaign-out-a-file"),
    pytest.param(["campaign", "--out", "{d}/afile/sub"], ["afile/sub", "is a file"],
                 id="campaign-out-under-a-file"),
    pytest.param(["campaign", "--out", "/proc/clutch-ilc/x"], ["/proc/clutch-ilc/x",
                                                               "cannot write"],
                 id="campaign-out-under-proc"),
    pytest.param(["campaign", "--out", "{done}"], ["already holds a campaign"],
                 id="campaign-out-holds-a-campaign"),
    pytest.param(["campaign", "--out", "{d}/results_only"],
                 ["results_only holds a campaign's result files (iterations.csv, models.json)",
                  "--force"], id="campaign-out-holds-results-without-a-checkpoint"),
    # ---- campaign: configuration files ----
    pytest.param(["campaign", "--config", "{d}/missing.toml", "--out", "{out}"],
                 ["config file not found", "missing.toml"], id="config-missing"),
    pytest.param(["campaign", "--config", "{d}", "--out", "{out}"], ["is a directory"],
                 id="config-a-folder"),
    pytest.param(["campaign", "--config", "", "--out", "{out}"], ["--config", "''"],
                 id="config-empty"),
    pytest.param(["campaign", "--config", "{d}/binary.toml", "--out", "{out}"],
                 ["binary.toml", "not a TOML text file"], id="config-binary"),
    pytest.param(["campaign", "--config", "{d}/pipe.toml", "--out", "{out}"],
                 ["pipe.toml is a pipe, not a file"], id="config-a-pipe"),
    pytest.param(["campaign", "--config", "{d}/tail_dwell.toml", "--out", "{out}"],
                 ["[controller.tail] dwell_s", "at most 10 s"], id="config-tail-dwell-huge"),
    pytest.param(["campaign", "--config", "{d}/tail_rate.toml", "--out", "{out}"],
                 ["[controller.tail]", "rate_per_s = 1e-07", "at most 10 s"],
                 id="config-tail-rate-tiny"),
    *[pytest.param(["campaign", "--config", f"{{d}}/{name}.toml", "--out", "{out}"], needles,
                   id=f"config-{name}")
      for name, needles in (
          ("syntax", ["syntax.toml", "not valid TOML"]),
          ("deep", ["deep.toml", "too deeply"]),
          ("unknown_table", ["other"]),
          ("unknown_key", ["'colour'", "[controller]"]),
          ("moved_key", ["'forgetting'", "moved to [controller.estimation]"]),
          ("forgetting", ["forgetting", "'x'"]),
          ("beta", ["beta", "'abc'"]),
          ("p1_bounds", ["p1_bounds_bar", "[1, 2, 3]"]),
          ("p1_bounds_text", ["p1_bounds_bar", "'a'"]),
          ("rho", ["rho", "0.6"]),
          ("nb_huge", ["nb", "100000", "[1, 20]"]),
          ("k2_star_huge", ["k2_star", "10000000", "[3, 1000]"]),
          ("u_ub", ["u_ub = 30", "command range [0, 20]"]),
          ("u_lb", ["u_lb = -5", "command range [0, 20]"]),
          ("u_ub_p1", ["u_ub = 30", "command range [0, 20]"]),
          ("u_ub_low", ["u_ub", "5"]),
          ("preset", ["preset", "'fast'"]),
          ("command_kind", ["command_kind = 'current'"]),
          ("lp_none", ["lp cannot be switched off"]),
          ("lp_number", ["[controller.lp]", "5"]),
          ("gamma_bool", ["gamma0", "True"]),
          ("nb_float", ["nb", "2.5"]),
          ("plan_budget", ["plan_budget_s", "0"]),
          ("solver_name", ["solver", "GUROBI"]),
          ("controller_number", ["[controller]", "must be a table"]),
          ("bench_cold", ["temperature_c", "-50", "0..150"]),
          ("bench_text", ["temperature_c", "'hot'"]),
          ("bench_heavy", ["inertia_kgm2", "1000000.0"]),
          ("bench_light", ["inertia_kgm2", "1e-09"]),
          ("bench_unknown", ["foo"]),
          ("bench_number", ["[bench]", "must be a table"]),
          ("bench_far", ["line_diameter_m", "factor of 100"]),
          ("bench_teeth", ["tooth_wheel_teeth", "7"]),
      )],
    # ---- campaign: --resume ----
    pytest.param(["campaign", "--resume", "{d}/nowhere"], ["--resume", "nowhere",
                                                           "no such folder"],
                 id="resume-missing-folder"),
    pytest.param(["campaign", "--resume", "{d}/afile"], ["afile", "is a file"],
                 id="resume-a-file"),
    pytest.param(["campaign", "--resume", "{d}/empty"], ["no campaign to resume", "empty"],
                 id="resume-no-checkpoint"),
    pytest.param(["campaign", "--resume", ""], ["--resume", "''"], id="resume-empty"),
    pytest.param(["campaign", "--resume", "{done}", "--temperature", "50"],
                 ["--temperature cannot change it"], id="resume-temperature"),
    pytest.param(["campaign", "--resume", "{done}", "--inertia", "28.6"],
                 ["--inertia cannot change it"], id="resume-inertia"),
    pytest.param(["campaign", "--resume", "{done}", "--seed", "3"], ["--seed cannot change it"],
                 id="resume-seed"),
    pytest.param(["campaign", "--resume", "{done}", "--solver", "HIGHS"],
                 ["--solver cannot change it"], id="resume-solver"),
    pytest.param(["campaign", "--resume", "{done}", "--config", "{d}/missing.toml"],
                 ["--config cannot change it"], id="resume-config"),
    pytest.param(["campaign", "--resume", "{done}", "--inner-loop", "none"],
                 ["--inner-loop cannot change it"], id="resume-inner-loop"),
    pytest.param(["campaign", "--resume", "{done}", "--iterations", "5"],
                 ["--iterations 5 differs"], id="resume-iterations"),
    pytest.param(["campaign", "--resume", "{done}", "--force"], ["--force", "--resume"],
                 id="resume-force"),
    pytest.param(["campaign", "--resume", "{done}", "--out", "{out}"],
                 ["--out", "its own folder"], id="resume-other-out"),
    pytest.param(["campaign", "--resume", "{done}", "--bench", "x:y"],
                 ["--bench x:y", "simulated bench"], id="resume-bench-of-a-simulated-one"),
    pytest.param(["campaign", "--resume", "{d}/pickled"], ["checkpoint.pkl", "not read"],
                 id="resume-pickle-checkpoint"),
    pytest.param(["campaign", "--resume", "{d}/deep"], ["checkpoint.json", "too deeply"],
                 id="resume-nested-too-deep"),
    pytest.param(["campaign", "--resume", "{d}/tampered"], ["checkpoint.json",
                                                            "fails its checksum"],
                 id="resume-tampered-json"),
    pytest.param(["campaign", "--resume", "{d}/tampered_npz"], ["checkpoint.traces/it00.",
                                                                "fails its checksum"],
                 id="resume-tampered-npz"),
    pytest.param(["campaign", "--resume", "{d}/no_npz"], ["checkpoint.traces/it01.",
                                                          "no such file"],
                 id="resume-missing-npz"),
    pytest.param(["campaign", "--resume", "{d}/schema9"], ["schema 9",
                                                           "reads schema 1, 2 and 3"],
                 id="resume-schema"),
    pytest.param(["campaign", "--resume", "{d}/bad_index"], ["unusable checkpoint",
                                                             "outside the packed"],
                 id="resume-crafted-trace-index"),
    pytest.param(["campaign", "--resume", "{d}/done_negative"], ["unusable checkpoint",
                                                                 "-1 of 1 iterations done"],
                 id="resume-crafted-done-negative"),
    pytest.param(["campaign", "--resume", "{d}/done_beyond"], ["unusable checkpoint",
                                                               "7 of 1 iterations done"],
                 id="resume-crafted-done-beyond"),
    pytest.param(["campaign", "--resume", "{d}/row_text"], ["unusable checkpoint",
                                                            "TypeError"],
                 id="resume-crafted-row-value"),
    pytest.param(["campaign", "--resume", "{d}/model_text"], ["model_text: unusable checkpoint",
                                                              "expected a dict, got str"],
                 id="resume-crafted-model-record"),
    pytest.param(["campaign", "--resume", "{d}/npz_crafted"], ["unusable checkpoint",
                                                               "BadZipFile"],
                 id="resume-crafted-npz"),
    pytest.param(["campaign", "--resume", "{d}/foreign"],
                 ["not a clutch-ilc campaign checkpoint"], id="resume-foreign-json"),
    pytest.param(["campaign", "--resume", "{d}/not_json"], ["cannot read", "checkpoint.json"],
                 id="resume-not-json"),
    pytest.param(["campaign", "--resume", "{d}/os_system"], ["os:system",
                                                             "--bench MODULE:FACTORY"],
                 id="resume-json-naming-code"),
    pytest.param(["campaign", "--resume", "{d}/os_system", "--bench", "json:loads"],
                 ["--bench json:loads is not the bench", "os:system"],
                 id="resume-json-naming-other-code"),
    # ---- engage ----
    pytest.param(["engage"], ["--out"], id="engage-no-out"),
    pytest.param(["engage", "--out", ""], ["--out", "''"], id="engage-out-empty"),
    pytest.param(["engage", "--out", "{d}/afile"], ["afile", "is a file"],
                 id="engage-out-a-file"),
    pytest.param(["engage", "--out", "{d}/afile/sub"], ["afile/sub", "is a file"],
                 id="engage-out-under-a-file"),
    pytest.param(["engage", "--out", "/proc/clutch-ilc/x"], ["/proc/clutch-ilc/x",
                                                             "cannot write"],
                 id="engage-out-under-proc"),
    pytest.param(["engage", "--out", "{done}"], ["holds a campaign or a sweep",
                                                 "another --out"],
                 id="engage-out-holds-a-campaign"),
    pytest.param(["engage", "--config", "{d}", "--out", "{out}"], ["is a directory"],
                 id="engage-config-a-folder"),
    pytest.param(["engage", "--config", "{d}/missing.toml", "--out", "{out}"],
                 ["config file not found"], id="engage-config-missing"),
    pytest.param(["engage", "--config", "{d}/binary.toml", "--out", "{out}"],
                 ["binary.toml"], id="engage-config-binary"),
    pytest.param(["engage", "--config", "{d}/controller_nan.toml", "--out", "{out}"],
                 ["controller_nan.toml: [controller] gamma0 = nan"],
                 id="engage-config-bad-controller-table"),
    pytest.param(["engage", "--config", "{d}/bench_cold.toml", "--out", "{out}"],
                 ["bench_cold.toml", "temperature_c"], id="engage-config-bench-value"),
    pytest.param(["engage", "--temperature", "-30", "--out", "{out}"],
                 ["--temperature", "'-30'"], id="engage-temperature-minus-30"),
    pytest.param(["engage", "--inertia", "1e6", "--out", "{out}"], ["--inertia", "'1e6'"],
                 id="engage-inertia-1e6"),
    pytest.param(["engage", "--seed", "-1", "--out", "{out}"], ["--seed", "'-1'"],
                 id="engage-seed-negative"),
    pytest.param(["engage", "--command-sample-time", "1e9", "--out", "{out}"],
                 ["--command-sample-time 1e+09"], id="engage-command-sample-time-1e9"),
    pytest.param(["engage", "--command-sample-time", "0", "--out", "{out}"],
                 ["--command-sample-time", "'0'"], id="engage-command-sample-time-0"),
    pytest.param(["engage", "--command-sample-time", "-1", "--out", "{out}"],
                 ["--command-sample-time", "'-1'"], id="engage-command-sample-time-negative"),
    pytest.param(["engage", "--command-sample-time", "0.0005", "--out", "{out}"],
                 ["--command-sample-time 0.0005", "sample time 0.001"],
                 id="engage-command-sample-time-below-the-bench"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/long.csv",
                  "--command-sample-time", "1", "--out", "{out}"], ["long.csv", "200 s"],
                 id="engage-engagement-too-long"),
    pytest.param(["engage", "--repeat", "0", "--out", "{out}"], ["--repeat", "'0'"],
                 id="engage-repeat-0"),
    pytest.param(["engage", "--profile", "sine", "--out", "{out}"], ["'sine'"],
                 id="engage-profile"),
    pytest.param(["engage", "--profile", "file", "--out", "{out}"], ["needs --file"],
                 id="engage-file-profile-without-file"),
    pytest.param(["engage", "--file", "{d}/amps.csv", "--out", "{out}"],
                 ["--file", "amps.csv", "needs --profile file"], id="engage-file-without-profile"),
    pytest.param(["engage", "--key", "a", "--out", "{out}"], ["--key a", "--profile file"],
                 id="engage-key-without-file"),
    pytest.param(["engage", "--kind", "pressure", "--out", "{out}"],
                 ["--kind pressure", "--profile file"], id="engage-kind-without-file"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/missing.csv", "--out", "{out}"],
                 ["missing.csv", "no such file"], id="engage-file-missing"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/pipe.npy", "--out", "{out}"],
                 ["pipe.npy is a pipe, not a file"], id="engage-file-a-pipe"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}", "--out", "{out}"],
                 ["is a folder"], id="engage-file-a-folder"),
    pytest.param(["engage", "--profile", "file", "--file", "", "--out", "{out}"],
                 ["--file", "''"], id="engage-file-empty-name"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/garbage.txt", "--out", "{out}"],
                 ["garbage.txt", "not a column of numbers"], id="engage-file-binary"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/empty.txt", "--out", "{out}"],
                 ["empty.txt"], id="engage-file-empty"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/nan.csv", "--out", "{out}"],
                 ["nan.csv", "sample 3", "nan"], id="engage-file-nan"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/amps.csv", "--out", "{out}"],
                 ["amps.csv", "5 A", "0..1.2 A"], id="engage-file-above-the-range"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/negative.csv", "--out", "{out}"],
                 ["negative.csv", "-0.5 A"], id="engage-file-negative"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/bar.csv", "--kind", "pressure",
                  "--out", "{out}"], ["bar.csv", "25 bar", "0..20 bar"],
                 id="engage-file-above-the-pressure-range"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/cmd.npz", "--out", "{out}"],
                 ["cmd.npz", "--key"], id="engage-npz-without-key"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/cmd.npz", "--key", "nope",
                  "--out", "{out}"], ["cmd.npz", "'nope'"], id="engage-npz-bad-key"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/object.npy", "--out", "{out}"],
                 ["object.npy", "pickle"], id="engage-npy-with-pickle"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/two_d.npy", "--out", "{out}"],
                 ["two_d.npy", "one column"], id="engage-npy-2d"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/two_d.npy", "--key", "x",
                  "--out", "{out}"], ["two_d.npy is an .npy", "--key x"],
                 id="engage-npy-with-a-key"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/half.npz", "--key", "a_command",
                  "--out", "{out}"], ["half.npz", "BadZipFile"], id="engage-npz-truncated"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/crc.npz", "--key", "a_command",
                  "--out", "{out}"], ["crc.npz", "Bad CRC-32"], id="engage-npz-damaged"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/giant.npy", "--out", "{out}"],
                 ["giant.npy", "declares 1000000000000 elements"], id="engage-npy-giant-header"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/complex.npy", "--out", "{out}"],
                 ["complex.npy", "complex128", "real numbers"], id="engage-npy-complex"),
    pytest.param(["engage", "--profile", "file", "--file", "{d}/struct.npy", "--out", "{out}"],
                 ["struct.npy", "real numbers"], id="engage-npy-structured"),
    # ---- valve ----
    pytest.param(["valve"], ["--out"], id="valve-no-out"),
    pytest.param(["valve", "--out", ""], ["--out", "''"], id="valve-out-empty"),
    pytest.param(["valve", "--out", "{d}/afile"], ["afile", "is a file"], id="valve-out-a-file"),
    pytest.param(["valve", "--out", "{d}/afile/x"], ["afile/x", "is a file"],
                 id="valve-out-under-a-file"),
    pytest.param(["valve", "--out", "/proc/clutch-ilc/x"], ["cannot write"],
                 id="valve-out-under-proc"),
    pytest.param(["valve", "--config", "{d}", "--out", "{out}"], ["is a directory"],
                 id="valve-config-a-folder"),
    pytest.param(["valve", "--config", "{d}/binary.toml", "--out", "{out}"], ["binary.toml"],
                 id="valve-config-binary"),
    pytest.param(["valve", "--config", "{d}/campaign_text.toml", "--out", "{out}"],
                 ["[campaign] iterations", "campaign_text.toml", "got '2'"],
                 id="valve-config-bad-campaign-table"),
    pytest.param(["valve", "--test", "sine", "--out", "{out}"], ["'sine'"], id="valve-test"),
    pytest.param(["valve", "--controller", "lqr", "--out", "{out}"], ["'lqr'"],
                 id="valve-controller"),
    pytest.param(["valve", "--scale", "0", "--out", "{out}"], ["--scale", "'0'"],
                 id="valve-scale-0"),
    pytest.param(["valve", "--scale", "1.5", "--out", "{out}"], ["--scale", "'1.5'"],
                 id="valve-scale-above-1"),
    pytest.param(["valve", "--scale", "1e-9", "--out", "{out}"], ["--scale 1e-09", "0.01..1"],
                 id="valve-scale-tiny"),
    pytest.param(["valve", "--temperature", "200", "--out", "{out}"],
                 ["--temperature", "'200'"], id="valve-temperature"),
    # ---- sweep ----
    pytest.param(["sweep", "--temperatures", "40.0000001,40.0000002", "--out", "{out}"],
                 ["40.0000001 and 40.0000002 name the same folder"],
                 id="sweep-temperatures-one-folder"),
    pytest.param(["sweep", "--workers", "2147483648", "--out", "{out}"],
                 ["--workers", "at most 1024"], id="sweep-workers-huge"),
    pytest.param(["sweep", "--variations", "1000000000", "--out", "{out}"],
                 ["--variations", "at most 100000", "--seed offsets"],
                 id="sweep-variations-huge"),
    pytest.param(["sweep", "--seed", "-1", "--out", "{out}"], ["--seed", "'-1'"],
                 id="sweep-seed-negative"),
    pytest.param(["sweep", "--temperatures", "", "--out", "{out}"], ["--temperatures", "''"],
                 id="sweep-temperatures-empty"),
    pytest.param(["sweep", "--temperatures", "40,,70", "--out", "{out}"], ["'40,,70'"],
                 id="sweep-temperatures-hole"),
    pytest.param(["sweep", "--temperatures", "40,40", "--out", "{out}"], ["'40'", "twice"],
                 id="sweep-temperatures-twice"),
    pytest.param(["sweep", "--temperatures", "40,hot", "--out", "{out}"], ["'hot'"],
                 id="sweep-temperatures-text"),
    pytest.param(["sweep", "--temperatures", "40,-10", "--out", "{out}"],
                 ["'-10'", "0..150"], id="sweep-temperatures-cold"),
    pytest.param(["sweep", "--inertias", "0", "--out", "{out}"], ["--inertias", "'0'"],
                 id="sweep-inertias-0"),
    pytest.param(["sweep", "--inertias", "8.4,1e6", "--out", "{out}"], ["'1e6'"],
                 id="sweep-inertias-heavy"),
    pytest.param(["sweep", "--iterations", "0", "--out", "{out}"], ["--iterations", "'0'"],
                 id="sweep-iterations-0"),
    pytest.param(["sweep", "--workers", "-1", "--out", "{out}"], ["--workers", "'-1'"],
                 id="sweep-workers-negative"),
    pytest.param(["sweep", "--variations", "-1", "--out", "{out}"], ["--variations", "'-1'"],
                 id="sweep-variations-negative"),
    pytest.param(["sweep", "--yardstick-budget", "0", "--out", "{out}"],
                 ["--yardstick-budget", "'0'"], id="sweep-yardstick-budget-0"),
    pytest.param(["sweep", "--inner-loop", "pid", "--out", "{out}"], ["'pid'"],
                 id="sweep-inner-loop"),
    pytest.param(["sweep"], ["--out"], id="sweep-no-out"),
    pytest.param(["sweep", "--out", ""], ["--out", "''"], id="sweep-out-empty"),
    pytest.param(["sweep", "--out", "{d}/afile"], ["afile", "is a file"], id="sweep-out-a-file"),
    pytest.param(["sweep", "--out", "{d}/afile/s"], ["afile/s", "is a file"],
                 id="sweep-out-under-a-file"),
    pytest.param(["sweep", "--out", "/proc/clutch-ilc/s"], ["cannot write"],
                 id="sweep-out-under-proc"),
    # ---- report ----
    pytest.param(["report"], ["--sweep"], id="report-no-sweep"),
    pytest.param(["report", "--sweep", ""], ["--sweep", "''"], id="report-sweep-empty"),
    pytest.param(["report", "--sweep", "{d}/nowhere"], ["nowhere", "sweep.csv"],
                 id="report-sweep-missing"),
    pytest.param(["report", "--sweep", "{d}/afile"], ["afile", "is a file"],
                 id="report-sweep-a-file"),
    pytest.param(["report", "--sweep", "{d}/empty"], ["no sweep results", "empty"],
                 id="report-sweep-without-results"),
    pytest.param(["report", "--sweep", "/proc"], ["/proc", "cannot write"],
                 id="report-sweep-unwritable"),
    pytest.param(["report", "--sweep", "{d}/rep_binary"], ["sweep.csv", "not a CSV text file"],
                 id="report-sweep-csv-binary"),
    pytest.param(["report", "--sweep", "{d}/rep_columns"], ["sweep.csv", "no column 'group'"],
                 id="report-sweep-csv-columns"),
    pytest.param(["report", "--sweep", "{d}/rep_bcolumns"],
                 ["baselines.csv", "no column 'condition', 'method'"],
                 id="report-baselines-csv-columns"),
    # ---- bench ----
    pytest.param(["bench"], ["--out"], id="bench-no-out"),
    pytest.param(["bench", "--quick", "--repeats", "7", "--out", "{out}"],
                 ["--quick runs 3 repetitions", "--repeats 7"], id="bench-quick-and-repeats"),
    pytest.param(["bench", "--repeats", "1000000000", "--out", "{out}"],
                 ["--repeats", "at most 10000"], id="bench-repeats-huge"),
    pytest.param(["bench", "--out", ""], ["--out", "''"], id="bench-out-empty"),
    pytest.param(["bench", "--out", "{d}/afile"], ["afile", "is a file"], id="bench-out-a-file"),
    pytest.param(["bench", "--out", "{d}/afile/b"], ["afile/b", "is a file"],
                 id="bench-out-under-a-file"),
    pytest.param(["bench", "--out", "/proc/clutch-ilc/b"], ["cannot write"],
                 id="bench-out-under-proc"),
    pytest.param(["bench", "--repeats", "0", "--out", "{out}"], ["--repeats", "'0'"],
                 id="bench-repeats-0"),
    pytest.param(["bench", "--repeats", "x", "--out", "{out}"], ["--repeats", "'x'"],
                 id="bench-repeats-text"),
]
"""The bad-input table: ``(argv, needles)``; each case exits 2 with one line holding every
needle (the value and what is wrong), before any engagement, leaving ``{out}`` uncreated.
``{d}`` is the folder of the table's files, ``{done}`` a finished 1-iteration campaign."""


def _payload_pickle(marker: Path) -> bytes:
    """A pickle that runs ``touch marker`` when loaded."""
    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))
    return pickle.dumps(Payload())


def _rewrite(folder: Path, change) -> None:
    """Change ``folder/checkpoint.json`` with ``change(body)`` and recompute its checksum
    (as someone crafting a checkpoint would: a checksum is not a signature)."""
    path = folder / "checkpoint.json"
    doc = json.loads(path.read_text())
    change(doc["checkpoint"])
    canon = json.dumps(doc["checkpoint"], sort_keys=True, allow_nan=True,
                       separators=(",", ":")).encode()
    doc["sha256"] = hashlib.sha256(canon).hexdigest()
    path.write_text(json.dumps(doc))


@pytest.fixture(scope="module")
def valve_cache(tmp_path_factory):
    """A valve-characterisation cache shared by this module's campaigns (subprocesses too)."""
    path = tmp_path_factory.mktemp("valve_cache")
    old = os.environ.get("CLUTCH_ILC_VALVE_CACHE")
    os.environ["CLUTCH_ILC_VALVE_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("CLUTCH_ILC_VALVE_CACHE", None)
    else:
        os.environ["CLUTCH_ILC_VALVE_CACHE"] = old


def make_done(out: Path) -> Path:
    """A finished campaign in ``out``: the feed-forward and one optimised engagement."""
    assert main(["campaign", "--iterations", "1", "--out", str(out), "--quiet",
                 "--no-plots"]) == 0
    return out


@pytest.fixture(scope="module")
def done(tmp_path_factory, valve_cache) -> Path:
    return make_done(tmp_path_factory.mktemp("done") / "c")


@pytest.fixture(scope="module")
def table(tmp_path_factory, done) -> Path:
    return make_table(tmp_path_factory.mktemp("table"), done)


def make_table(d: Path, done: Path) -> Path:
    """The files of the table in ``d`` (:data:`TOML`, commands, checkpoints good and bad)."""
    (d / "afile").write_text("a file\n")
    (d / "empty").mkdir()
    for name, text in TOML.items():
        (d / f"{name}.toml").write_text(text)
    (d / "binary.toml").write_bytes(bytes(range(256)) * 4)
    (d / "garbage.txt").write_bytes(b"\x00\xff\xfe" * 50)
    (d / "empty.txt").write_text("")
    (d / "nan.csv").write_text("0.5\n0.6\n0.7\nnan\n0.8\n")
    (d / "amps.csv").write_text("0.5\n5.0\n0.5\n")
    (d / "negative.csv").write_text("0.5\n-0.5\n")
    (d / "bar.csv").write_text("5\n25\n5\n")
    (d / "long.csv").write_text("0.5\n" * 200)
    np.savez(d / "cmd.npz", a_command=np.full(100, 0.6), b_command=np.full(100, 0.7))
    np.save(d / "object.npy", np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
    np.save(d / "two_d.npy", np.full((10, 2), 0.5))
    blob = (d / "cmd.npz").read_bytes()
    (d / "half.npz").write_bytes(blob[:len(blob) // 2])
    damaged = bytearray(blob)
    damaged[len(damaged) // 3] ^= 0x01
    (d / "crc.npz").write_bytes(bytes(damaged))
    with open(d / "giant.npy", "wb") as fh:  # a header asking for 8 TB, and no data
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False,
                                                  "shape": (10**12,)})
    np.save(d / "complex.npy", np.full(50, 0.5 + 0.1j))
    np.save(d / "struct.npy", np.zeros(50, dtype=[("a", "<f8"), ("b", "<i4")]))
    # checkpoints: the pickle of version 0.1 (with a payload), damaged and foreign ones
    for name, sweep, base in (("rep_binary", b"\xff\xfe\x00 not text\n", None),
                              ("rep_columns", b"name\nx\n", None),
                              ("rep_bcolumns", b"name,group\nx,grid\n", b"a,b\n1,2\n")):
        (d / name).mkdir()
        (d / name / "sweep.csv").write_bytes(sweep)
        if base is not None:
            (d / name / "baselines.csv").write_bytes(base)
    (d / "deep").mkdir()
    (d / "deep" / "checkpoint.json").write_text("[" * 20_000 + "]" * 20_000)
    for name in ("pipe.toml", "pipe.npy"):  # open() of a pipe without a writer waits
        os.mkfifo(d / name)
    (d / "results_only").mkdir()  # results someone sent: no checkpoint
    for name in ("iterations.csv", "models.json"):
        shutil.copy(done / name, d / "results_only" / name)
    (d / "pickled").mkdir()
    (d / "pickled" / "checkpoint.pkl").write_bytes(_payload_pickle(d / "PWNED_pickle"))
    for name in ("tampered", "tampered_npz", "no_npz", "schema9", "bad_index", "foreign",
                 "not_json", "os_system", "done_negative", "done_beyond", "row_text",
                 "model_text",
                 "npz_crafted"):
        shutil.copytree(done, d / name)
    text = (d / "tampered" / "checkpoint.json").read_text()
    (d / "tampered" / "checkpoint.json").write_text(text.replace('"done":1', '"done":0', 1))
    first = sorted((d / "tampered_npz" / "checkpoint.traces").glob("it00.*.npz"))[0]
    blob = bytearray(first.read_bytes())
    blob[len(blob) // 2] ^= 0x01
    first.write_bytes(bytes(blob))
    sorted((d / "no_npz" / "checkpoint.traces").glob("it01.*.npz"))[0].unlink()
    _rewrite(d / "schema9", lambda b: b.update(schema=9))
    _rewrite(d / "bad_index", lambda b: b["traces"][-1]["index"][-1].__setitem__(3, 10**9))
    _rewrite(d / "foreign", lambda b: b.update(kind="something else"))
    _rewrite(d / "done_negative", lambda b: b.update(done=-1))
    _rewrite(d / "done_beyond", lambda b: b.update(done=7))
    _rewrite(d / "row_text", lambda b: b["rows"][0].update(gamma="abc"))
    _rewrite(d / "model_text", lambda b: b["models"][1].update(slip_rate_model="x"))
    first = sorted((d / "npz_crafted" / "checkpoint.traces").glob("it00.*.npz"))[0]
    cut = first.read_bytes()[:100]  # truncated, with its checksum in the JSON recomputed
    first.write_bytes(cut)
    _rewrite(d / "npz_crafted", lambda b: [e.update(sha256=hashlib.sha256(cut).hexdigest())
                                           for e in b["traces"] if e["file"].endswith(
                                               first.name)])
    (d / "not_json" / "checkpoint.json").write_bytes(b"\x80\x81 not json")
    _rewrite(d / "os_system", lambda b: b["meta"].update(
        bench="user", bench_spec="os:system", bench_module="os", bench_factory="system",
        bench_args={"command": f"touch {d / 'PWNED_json'}"}))
    return d


def _run(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse
        return int(exc.code)


def _argv(case: list[str], d: Path, out: Path, done: Path) -> list[str]:
    return [a.replace("{d}", str(d)).replace("{out}", str(out)).replace("{done}", str(done))
            for a in case]


@pytest.mark.parametrize(("case", "needles"), BAD)
def test_bad_input_exits_2_with_one_line_naming_it(case, needles, table, done, tmp_path,
                                                   capsys):
    out = tmp_path / "out"
    code = _run(_argv(case, table, out, done))
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("clutch-ilc: error: "), err
    for needle in needles:
        assert needle.replace("{d}", str(table)) in lines[0], (needle, lines[0])
    assert not out.exists(), "a refused command created its output folder"
    assert not (table / "PWNED_pickle").exists() and not (table / "PWNED_json").exists()


def test_the_table_is_documented():
    """Every case of :data:`BAD` and :data:`SAFE` has its row in docs/reliability.md."""
    doc = (ROOT / "docs" / "reliability.md").read_text()
    missing = [p.id for p in [*BAD, *SAFE] if f"`{p.id}`" not in doc]
    assert not missing, missing


def test_parser_ranges_are_the_benchs():
    """The CLI repeats the bench's ranges (so that parsing imports no plant): they agree."""
    from experiments import cli
    from experiments.config import MAX_ITERATIONS
    from plant.config import INERTIA_RANGE_KGM2, TEMPERATURE_RANGE_C

    assert cli.TEMPERATURE_RANGE_C == TEMPERATURE_RANGE_C
    assert cli.INERTIA_RANGE_KGM2 == INERTIA_RANGE_KGM2
    assert cli.MAX_ITERATIONS == MAX_ITERATIONS


# ---- crafted checkpoints ----------------------------------------------------------------------
def test_a_pickled_checkpoint_runs_nothing(table, tmp_path, capsys):
    """A checkpoint.pkl that would ``touch`` a file when unpickled: resume refuses it, and a
    sweep over a folder holding one starts that condition afresh; the file never appears."""
    marker = tmp_path / "PWNED"
    folder = tmp_path / "c"
    folder.mkdir()
    (folder / "checkpoint.pkl").write_bytes(_payload_pickle(marker))
    assert _run(["campaign", "--resume", str(folder)]) == 2
    assert "not read" in capsys.readouterr().err
    assert _run(["campaign", "--out", str(folder), "--iterations", "1"]) == 2
    assert "already holds a campaign" in capsys.readouterr().err
    assert not marker.exists()
    # the sweep's resume path: a condition folder with the pickle and its condition.json
    from experiments.grid import CONDITION_JSON, default_inner_loop, expand_grid

    cond = expand_grid([40], [8.4])[0]
    sweep = tmp_path / "sweep"
    (sweep / cond.name).mkdir(parents=True)
    (sweep / "sweep.json").write_text("{}")  # a sweep's folder (another is refused)
    (sweep / cond.name / "checkpoint.pkl").write_bytes(_payload_pickle(marker))
    (sweep / cond.name / CONDITION_JSON).write_text(json.dumps(
        {"condition": cond.to_dict(), "inner_loop": default_inner_loop(), "iterations": 1,
         "complete": False}))
    assert _run(["sweep", "--iterations", "1", "--workers", "0", "--no-baselines",
                 "--no-plots", "--quiet", "--out", str(sweep)]) == 0
    assert not marker.exists()
    assert not list(sweep.rglob("PWNED*"))


def test_a_crafted_json_checkpoint_runs_nothing(done, tmp_path, capsys):
    """A checkpoint.json with a valid checksum (anyone can recompute it) that names
    ``os:system`` as its bench and ``touch FILE`` as the argument: resume refuses to run it
    unless the user names that bench again, and the file never appears."""
    marker = tmp_path / "PWNED"
    folder = tmp_path / "c"
    shutil.copytree(done, folder)
    _rewrite(folder, lambda b: b["meta"].update(
        bench="user", bench_spec="os:system", bench_module="os", bench_factory="system",
        bench_args={"command": f"touch {marker}"}))
    assert _run(["campaign", "--resume", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "never chooses the code" in err and len(err.strip().splitlines()) == 1
    assert not marker.exists()
    # a payload in any other field is data: it is read, never run
    _rewrite(folder, lambda b: b["meta"].update(bench="simulated", note={
        "__reduce__": "os.system", "py/object": "os.system", "args": [f"touch {marker}"]}))
    assert _run(["campaign", "--resume", str(folder), "--quiet", "--no-plots"]) in (0, 3)
    assert not marker.exists()


# ---- kill -9 and resume -----------------------------------------------------------------------
KILLER = """
import json, os, signal, sys
import experiments.campaign as campaign
import experiments.checkpoint as checkpoint

k, where = int(os.environ["KILL_AFTER"]), os.environ["KILL_WHERE"]
save, write = campaign.save_checkpoint, checkpoint._atomic_write

def kill_after_save(state, out):
    save(state, out)
    if state.feedforward_done and state.done == k:
        os.kill(os.getpid(), signal.SIGKILL)

def kill_within_save(path, fn):
    write(path, fn)  # the traces of engagement k are written, the JSON naming them not yet
    if path.parent.name == "checkpoint.traces" and path.name.startswith(f"it{k:02d}."):
        os.kill(os.getpid(), signal.SIGKILL)

if where == "after":
    campaign.save_checkpoint = kill_after_save
elif where == "within":
    checkpoint._atomic_write = kill_within_save
from experiments.cli import main
sys.exit(main(sys.argv[1:]))
"""
ITERATIONS = 3
WALL_CLOCK = {"solve_time_s", "estimation_time_s", "solve_fraction", "estimation_fraction",
              "plan_wall_s"}


def _cli(args: list[str], env: dict | None = None, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", KILLER, *args], cwd=ROOT,
                            env={**os.environ, "KILL_AFTER": "-1", "KILL_WHERE": "none",
                                 **(env or {})},
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, **kw)


def _table_rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in csv.DictReader(fh)]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, valve_cache) -> Path:
    out = tmp_path_factory.mktemp("kill") / "full"
    p = _cli(["campaign", "--iterations", str(ITERATIONS), "--out", str(out), "--quiet",
              "--no-plots"])
    assert p.wait(timeout=300) == 0, p.stderr.read().decode()
    return out


@pytest.mark.parametrize(("k", "where"), [(0, "after"), (2, "within"), (1, "outside")])
def test_kill_9_then_resume_gives_the_uninterrupted_numbers(k, where, uninterrupted, tmp_path):
    """SIGKILL after engagement k (0: the feed-forward; within: between the checkpoint's
    traces of engagement k and the JSON naming them; outside: from another process once
    checkpoint.json says k, wherever the campaign then is), then ``--resume``: iterations.csv
    equals the uninterrupted run's in every column but the wall-clock ones, and so do the
    traces."""
    out = tmp_path / "c"
    args = ["campaign", "--iterations", str(ITERATIONS), "--out", str(out), "--quiet",
            "--no-plots"]
    if where == "outside":
        p = _cli(args)
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and p.poll() is None:
            try:
                body = json.loads((out / "checkpoint.json").read_text())["checkpoint"]
            except (OSError, ValueError, KeyError):
                body = {}
            if body.get("done", -1) >= k:
                p.send_signal(signal.SIGKILL)
                break
            time.sleep(0.005)
        p.wait(timeout=60)
    else:
        p = _cli(args, {"KILL_AFTER": str(k), "KILL_WHERE": where})
        p.wait(timeout=300)
    assert p.returncode == -signal.SIGKILL, p.stderr.read().decode()
    assert not (out / "iterations.csv").exists()
    if where == "within":  # the traces of engagement k on disk, the JSON still k - 1's
        assert list((out / "checkpoint.traces").glob(f"it{k:02d}.*.npz"))
        assert json.loads((out / "checkpoint.json").read_text())["checkpoint"]["done"] == k - 1
    r = _cli(["campaign", "--resume", str(out), "--quiet", "--no-plots"])
    assert r.wait(timeout=300) == 0, r.stderr.read().decode()
    assert _table_rows(out / "iterations.csv") == _table_rows(uninterrupted / "iterations.csv")
    with np.load(out / "traces.npz") as a, np.load(uninterrupted / "traces.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


# ---- bounds from the bench ----------------------------------------------------------------------
_LOOP: dict = {}


class _Rig:
    """A bench written against today's protocol, optionally with a declared range; it
    counts its engagements."""

    def __init__(self, rng=None):
        from experiments.valve import make_pressure_loop
        from plant import make_bench

        if "loop" not in _LOOP:
            _LOOP["loop"] = make_pressure_loop("compound")
        self._b = make_bench(pressure_loop=_LOOP["loop"], seed=0)
        self.sample_time = self._b.sample_time
        self.engagements = 0
        if rng is not None:
            self.command_range = rng

    def engage(self, command, command_sample_time, *, kind):
        self.engagements += 1
        return self._b.engage(command, command_sample_time, kind=kind)


def test_the_simulated_bench_declares_its_command_ranges():
    from plant import make_bench
    from plant.interface import declared_command_range

    b = make_bench(valve_current_max_a=1.1)
    assert declared_command_range(b, "current") == (0.0, 1.1)
    assert declared_command_range(b, "pressure") == (0.0, 20.0)
    assert declared_command_range(object(), "pressure") is None  # nothing declared
    rig = _Rig((0.0, 12.0))  # one pair: the range of the bench's one command kind
    assert declared_command_range(rig, "pressure") == (0.0, 12.0)
    rig.command_range = {"current": (0.0, 1.0)}  # a kind it does not name: none declared
    assert declared_command_range(rig, "pressure") is None
    for bad, needle in (((1.0,), "(low, high)"), ((2.0, 1.0), "low < high"),
                        ({"voltage": (0, 1)}, "voltage"), ("0..20", "(low, high)"),
                        ((0.0, float("nan")), "finite")):
        rig.command_range = bad
        with pytest.raises(ValueError, match=needle):
            declared_command_range(rig, "pressure")


def test_a_campaign_applies_the_benchs_range_at_every_start_and_resume(tmp_path):
    """A configuration outside the declared range is refused before any engagement; a
    resumed campaign gets the range again (it is the bench's, not the checkpoint's); a
    bench that declares none runs with the configured bounds."""
    from experiments.campaign import load_checkpoint, run_campaign
    from ilc import LearningController, presets

    narrow = _Rig((0.0, 15.0))  # the default pressure controller plans up to 16 bar
    with pytest.raises(ValueError, match=r"lp.u_ub = 16 is outside the bench's command range"):
        run_campaign(narrow, LearningController(presets.default()), iterations=1)
    assert narrow.engagements == 0
    bare = _Rig()
    state = run_campaign(bare, LearningController(presets.default()), iterations=1,
                         out=tmp_path, plots=False)
    assert bare.engagements == 2 and state.controller.command_range is None
    resumed = load_checkpoint(tmp_path)
    assert resumed.controller.command_range is None
    state = run_campaign(_Rig((0.0, 20.0)), state=resumed, out=tmp_path, plots=False)
    assert state.controller.command_range == (0.0, 20.0)
    with pytest.raises(ValueError, match="outside the bench's command range"):
        run_campaign(_Rig((0.0, 15.0)), state=load_checkpoint(tmp_path))


def test_the_simulated_campaign_takes_the_benchs_range(done):
    """``clutch-ilc campaign`` on the simulated bench: the controller had 0..20 bar."""
    from experiments.campaign import load_checkpoint, run_campaign
    from experiments.campaign import resume as resume_simulated

    bench, state = resume_simulated(done)
    assert state.controller.command_range is None  # not in the checkpoint: the bench's
    run_campaign(bench, state=state)  # finished already: no engagement, only the range
    assert state.controller.command_range == (0.0, 20.0)
    assert load_checkpoint(done).done == 1


# ---- the planning budget of a campaign ----------------------------------------------------------
def test_a_campaign_in_which_every_engagement_fell_back_exits_3(table, tmp_path, capsys):
    """``time_limit_per_lp_s = 1e-6``: no LP finishes, the feed-forward is repeated every
    engagement; summary.json says so (``all_fell_back``, ``fallbacks``) and the campaign
    exits 3 with one line."""
    out = tmp_path / "c"
    code = main(["campaign", "--iterations", "2", "--config", str(table / "time_limit.toml"),
                 "--out", str(out), "--quiet", "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3
    assert len(err) == 1 and "every optimised engagement (2 of 2) fell back" in err[0], err
    s = json.loads((out / "summary.json").read_text())
    assert s["all_fell_back"] is True and s["fallbacks"] == 2
    assert s["converged_iteration"] is None  # one command repeated is no convergence
    rows = _table_rows(out / "iterations.csv")
    assert [r["lp_status"] for r in rows] == ["feedforward", "time_limit", "time_limit"]


def test_a_campaign_that_planned_says_so(done):
    s = json.loads((done / "summary.json").read_text())
    assert s["all_fell_back"] is False and s["fallbacks"] == 0


# ---- documented safe behaviours ---------------------------------------------------------------
SAFE = [
    pytest.param("command-sample-time-off-grid", id="safe-command-sample-time-off-the-grid"),
    pytest.param("temperature-edges", id="safe-temperature-at-the-range-edges"),
    pytest.param("resume-finished", id="safe-resume-a-finished-campaign"),
    pytest.param("force", id="safe-force-over-a-campaign"),
    pytest.param("in-range-but-unlearnable", id="safe-a-load-the-controller-cannot-learn"),
    pytest.param("interrupt", id="safe-ctrl-c"),
    pytest.param("disk-full", id="safe-a-file-system-error-mid-run"),
    pytest.param("out-dot", id="safe-out-is-an-existing-folder"),
]
"""Cases with a documented behaviour other than exit 2 (docs/reliability.md)."""


@pytest.mark.parametrize("what", SAFE)
def test_documented_safe_behaviour(what, done, table, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    if what == "command-sample-time-off-grid":  # held on the bench's 1 kHz grid
        assert main(["engage", "--command-sample-time", "0.0015", "--out", str(out)]) == 0
        with np.load(out / "traces.npz") as z:
            assert z["measured_t"].size == round(z["command"].size * 1.5)
    elif what == "temperature-edges":  # the range is inclusive
        for t in ("0", "150"):
            assert main(["engage", "--temperature", t, "--out", str(out / t)]) == 0
    elif what == "resume-finished":  # the result files rewritten, no engagement
        folder = tmp_path / "c"
        shutil.copytree(done, folder)
        (folder / "iterations.csv").unlink()
        assert main(["campaign", "--resume", str(folder), "--quiet", "--no-plots"]) == 0
        assert _table_rows(folder / "iterations.csv") == _table_rows(done / "iterations.csv")
    elif what == "force":  # starts afresh over the old campaign: the same numbers
        folder = tmp_path / "c"
        shutil.copytree(done, folder)
        assert main(["campaign", "--iterations", "1", "--out", str(folder), "--force",
                     "--quiet", "--no-plots"]) == 0
        assert _table_rows(folder / "iterations.csv") == _table_rows(done / "iterations.csv")
    elif what == "in-range-but-unlearnable":  # 2 kg m2: exit 3, not a silent success
        assert main(["campaign", "--inertia", "2", "--iterations", "1", "--out", str(out),
                     "--quiet", "--no-plots"]) == 3
        assert json.loads((out / "summary.json").read_text())["all_fell_back"] is True
    elif what == "interrupt":  # exit 130, one line saying how to continue
        import experiments.campaign as campaign

        def interrupted(*args, **kwargs):
            campaign.save_checkpoint(campaign.CampaignState(
                controller=campaign.LearningController(), iterations=1), out)
            raise KeyboardInterrupt

        monkeypatch.setattr(campaign, "run_campaign", interrupted)
        assert main(["campaign", "--iterations", "1", "--out", str(out), "--quiet"]) == 130
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"clutch-ilc: interrupted (continue with --resume {out})"]
    elif what == "disk-full":  # exit 1, one line naming the file
        import errno

        import experiments.campaign as campaign

        def full(state, folder, plots=True):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(folder / "traces.npz"))

        monkeypatch.setattr(campaign, "write_results", full)
        assert main(["campaign", "--iterations", "1", "--out", str(out), "--quiet"]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "traces.npz: No space left on device" in err[0], err
    elif what == "out-dot":  # an existing (empty) folder, e.g. --out .
        out.mkdir()
        monkeypatch.chdir(out)
        assert main(["engage", "--out", "."]) == 0
        assert (out / "summary.json").exists()
    else:
        pytest.fail(f"no check written for the documented safe behaviour {what!r}")


if __name__ == "__main__":  # the rows of docs/reliability.md, with today's messages
    import contextlib
    import io
    import shlex
    import tempfile

    logging.disable(logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        os.environ["CLUTCH_ILC_VALVE_CACHE"] = str(base / "cache")
        (base / "cache").mkdir()
        done_dir = make_done(base / "done")
        d = base / "table"
        d.mkdir()
        make_table(d, done_dir)
        for p in BAD:
            case, needles = p.values
            argv = _argv(case, d, base / "out", done_dir)
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = _run(argv)
            shown = shlex.join(_argv(case, Path("D"), Path("OUT"), Path("DONE")))
            msg = err.getvalue().strip().replace(str(d), "D").replace(str(done_dir), "DONE")
            msg = msg.replace(str(base / "out"), "OUT").replace("|", "\\|")
            print(f"| `{p.id}` | `clutch-ilc {shown}` | {code}: {msg} |")
