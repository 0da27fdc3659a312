"""The ``clutch-ilc`` command line: engage, campaign, sweep, valve, bench, report."""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

log = logging.getLogger("clutch_ilc")


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line naming the bad value."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"clutch-ilc: error: {message}\n")


TEMPERATURE_RANGE_C = (0.0, 150.0)
"""Oil temperatures of the simulated bench, deg C (``plant.config.TEMPERATURE_RANGE_C``;
repeated here so that parsing imports no plant: a test checks that they agree)."""
INERTIA_RANGE_KGM2 = (1.0, 1000.0)
"""Load inertias of the simulated bench, kg m2 (``plant.config.INERTIA_RANGE_KGM2``)."""
_BENCH_RANGE = "the simulated bench's range"
MAX_ITERATIONS = 1000
"""Most optimised engagements of one campaign (``experiments.config.MAX_ITERATIONS``,
repeated so that parsing imports no plant: a test checks that they agree)."""
_ITERATIONS_WHY = "engagements of one campaign"


def _finite(name: str, lo: float | None = None, hi: float | None = None, strict=False,
            why: str | None = None):
    """A finite number, within ``lo`` (exclusive if ``strict``) and ``hi`` if given; the
    error names the option, the value and (``why``) where the bounds come from."""
    because = f" ({why})" if why else ""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {text!r}")
        if lo is not None and hi is not None and not strict and not lo <= v <= hi:
            raise argparse.ArgumentTypeError(
                f"{name} must be within {lo:g}..{hi:g}{because}, got {text!r}")
        if lo is not None and (v <= lo if strict else v < lo):
            raise argparse.ArgumentTypeError(
                f"{name} must be {'>' if strict else '>='} {lo}{because}, got {text!r}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"{name} must be <= {hi}{because}, got {text!r}")
        return v
    return parse


def _path(name: str, what: str = "folder"):
    """A path; the empty string (which ``Path`` reads as the working directory) is refused."""
    def parse(text: str) -> Path:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"{name} must name a {what}, got {text!r}")
        if "\x00" in text:
            raise argparse.ArgumentTypeError(f"{name} must not contain a NUL character")
        return Path(text)
    return parse


def _int(name: str, lo: int | None = None, hi: int | None = None, why: str = ""):
    """An integer, at least ``lo`` and at most ``hi`` if given; the error names the option
    and the value (and ``why`` there is an upper bound)."""
    need = {None: "an integer", 0: "an integer >= 0", 1: "a positive integer"}.get(
        lo, f"an integer >= {lo}")

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {need}, got {text!r}") from None
        if lo is not None and v < lo:
            raise argparse.ArgumentTypeError(f"{name} must be {need}, got {text!r}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"{name} must be at most {hi}, got {text!r}"
                                             + (f" ({why})" if why else ""))
        return v
    return parse


def _float_list(name: str, lo: float | None = None, hi: float | None = None, strict=False,
                why: str | None = None):
    """Comma-separated numbers, e.g. ``40,70``; the error names the bad item."""
    one = _finite(name, lo, hi, strict, why)

    def parse(text: str) -> list[float]:
        items = [t.strip() for t in text.split(",")]
        if not text.strip() or any(not t for t in items):
            raise argparse.ArgumentTypeError(
                f"{name} must be comma-separated numbers, got {text!r}")
        out = []
        for t in items:
            try:
                v = one(t)
            except argparse.ArgumentTypeError as exc:
                raise argparse.ArgumentTypeError(f"{exc} in {text!r}") from None
            if v in out:
                raise argparse.ArgumentTypeError(f"{name}: {t!r} is given twice in {text!r}")
            out.append(v)
        return out
    return parse


def _add_plant_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--temperature", type=_finite("--temperature", *TEMPERATURE_RANGE_C,
                                                 why=_BENCH_RANGE), default=None,
                   help="oil temperature, deg C (default: the config file's, else 40)")
    p.add_argument("--inertia", type=_finite("--inertia", *INERTIA_RANGE_KGM2,
                                             why=_BENCH_RANGE), default=None,
                   help="output inertia, kg m2 (default: the config file's, else 8.4)")
    p.add_argument("--seed", type=_int("--seed", 0), default=None,
                   help="random seed (default: the config file's [campaign] seed, else 0)")
    p.add_argument("--config", type=_path("--config", "file"), default=None,
                   help="TOML configuration file")
    _add_bench_preset(p, "; a config file's [bench] table and --temperature, --inertia "
                         "change it (default: the file's preset key, else default)")


def _add_bench_preset(p: argparse.ArgumentParser, more: str = " (default: default)") -> None:
    from plant.config import BENCH_PRESETS

    p.add_argument("--bench-preset", choices=tuple(BENCH_PRESETS), default=None,
                   help="the simulated bench to start from: default (rigid shaft, held "
                        "input, encoders) or transmission (11 Hz shaft, governed input, "
                        "60-tooth wheels)" + more)


DESCRIPTION = ("Reference-free iterative learning control of wet-clutch engagements, on the "
               "built-in simulated test bench or on your own.")
"""The top-level help's description (plain text: argparse shows no markup)."""
EPILOG = ("Each command has its own help: clutch-ilc COMMAND --help. The README (Command "
          "line) lists every option.")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("clutch-ilc")
    except PackageNotFoundError:
        return "unknown (not installed)"


OSQP_CAVEAT = ("OSQP is first-order: its answers are often refused by the LP's row check on "
               "these ill-conditioned LPs (clutch-ilc bench reports it)")
"""Why ``--solver OSQP`` is offered with a caveat."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``clutch-ilc``.

    ``--version`` prints the installed version; ``-v`` / ``--verbose`` is accepted before
    and after the command; every option has a help text (and is in the README:
    ``tests/test_cli_docs.py``).
    """
    parser = _Parser(prog="clutch-ilc", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"clutch-ilc {_version()}",
                        help="print the version and exit")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="log details (INFO messages; also after the command)")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("engage", help="one open-loop engagement on the simulated bench")
    p.add_argument("--profile", choices=("step", "ramp", "file"), default="ramp",
                   help="command profile: a current step, a current ramp, or a command read "
                        "from --file (default ramp)")
    p.add_argument("--file", type=_path("--file", "file"), default=None,
                   help="command file for --profile file")
    p.add_argument("--kind", choices=("current", "pressure"), default="current",
                   help="command kind of --profile file (pressure uses the compound loop)")
    p.add_argument("--command-sample-time", type=_finite("--command-sample-time", 0.0,
                                                         strict=True),
                   default=0.01, help="sample time of the command, s (default 0.01)")
    p.add_argument("--key", default=None,
                   help="array of a .npz --file to use, e.g. it12_command of a campaign's "
                        "traces.npz")
    p.add_argument("--repeat", type=_int("--repeat", 1, 10_000), default=1,
                   help="engage the same command N times with fresh sensor noise and report "
                        "the spread of the engagement time (repeat.csv; default 1)")
    p.add_argument("--out", type=_path("--out"), required=True, help="output folder")
    _add_plant_options(p)

    p = sub.add_parser("campaign", help="a learning campaign on the simulated bench or on "
                                        "your own (--bench)",
                       usage="clutch-ilc campaign --out DIR [options]\n"
                             "       clutch-ilc campaign --resume DIR",
                       description="A learning campaign: the feed-forward engagement "
                                   "(iteration 0), then --iterations N optimised ones "
                                   "(1..N), written to --out DIR.")

    def bench_arg(text: str):
        """``KEY=VALUE`` of ``--bench-arg`` (:func:`experiments.benches.parse_bench_arg`)."""
        from experiments.benches import parse_bench_arg

        try:
            return parse_bench_arg(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    p.add_argument("--bench", default=None, metavar="MODULE:FACTORY",
                   help="run on the plant.interface.Bench that FACTORY(**bench args) returns; "
                        "MODULE is a .py file or an importable module name "
                        "(experiments/benches.py); the simulator options --temperature, "
                        "--inertia, --seed, --inner-loop, --bench-preset do not apply")
    p.add_argument("--bench-arg", type=bench_arg, action="append", default=None,
                   metavar="KEY=VALUE",
                   help="keyword argument of the --bench factory (repeatable); VALUE as a "
                        "literal: true/false, null, 3, 1.5, \"text\", else plain text")
    p.add_argument("--iterations", type=_int("--iterations", 1, MAX_ITERATIONS, _ITERATIONS_WHY),
                   default=None, metavar="N",
                   help="optimised engagements after the feed-forward one (iteration 0): "
                        "N + 1 engagements in all (default: the --config file's [campaign], "
                        "else 12)")
    p.add_argument("--out", type=_path("--out"), default=None, metavar="DIR",
                   help="result folder (required, unless --resume DIR)")
    p.add_argument("--resume", type=_path("--resume"), default=None, metavar="DIR",
                   help="continue the campaign checkpointed in DIR")
    p.add_argument("--inner-loop", choices=("none", "compound", "fuzzy-pid"),
                   default=None,
                   help="inner pressure loop under the learning controller (default compound; "
                        "none: no loop, the plan in bar reaches the valve as a current "
                        "through its open-loop hysteresis compensation)")
    p.add_argument("--solver", choices=("CLARABEL", "HIGHS", "OSQP"), default=None,
                   type=str.upper,
                   help=f"LP solver (default: the configured one, HIGHS in both presets); "
                        f"{OSQP_CAVEAT}")
    p.add_argument("--no-plots", action="store_true", help="do not write figures")
    p.add_argument("--force", action="store_true", help="overwrite a campaign in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    _add_plant_options(p)

    p = sub.add_parser("valve", help="valve tests of the inner pressure loops (paper section 4)")
    p.add_argument("--test", choices=("steady", "dynamic", "step", "triangle", "all"),
                   default="all", help="valve test (default: all)")
    p.add_argument("--controller", choices=("static", "ff", "pid", "compound", "fuzzy-pid", "all"),
                   type=lambda s: "static" if s == "none" else s, default="all",
                   help="inner loop (default: all, with the comparison table); static: the "
                        "uncompensated static inverse, open loop; none: an alias of static")
    p.add_argument("--scale", type=_finite("--scale", 0.0, 1.0, strict=True), default=1.0,
                   help="shorten the tests by this factor, for quick runs (default 1)")
    p.add_argument("--out", type=_path("--out"), required=True,
                   help="output folder (valve.json, PNGs)")
    _add_plant_options(p)

    p = sub.add_parser("sweep", help="robustness sweep: campaigns over a grid and random "
                                     "plants, with baselines")
    p.add_argument("--temperatures", type=_float_list("--temperatures", *TEMPERATURE_RANGE_C,
                                                      why=_BENCH_RANGE),
                   default=[40.0], help="oil temperatures, deg C, comma-separated (default 40)")
    p.add_argument("--inertias", type=_float_list("--inertias", *INERTIA_RANGE_KGM2,
                                                  why=_BENCH_RANGE),
                   default=[8.4], help="load inertias, kg m2, comma-separated (default 8.4)")
    p.add_argument("--iterations", type=_int("--iterations", 1, MAX_ITERATIONS, _ITERATIONS_WHY),
                   default=12,
                   help="optimized engagements per campaign (default 12)")
    p.add_argument("--out", type=_path("--out"), required=True, help="sweep folder")
    p.add_argument("--workers", type=_int("--workers", 0, 1024, "processes on this machine"),
                   default=2,
                   help="local worker processes (default 2; 0: in this process)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address (tcp://host:8786), or 'local' for a "
                        "LocalCluster of --workers processes (default: local process pool)")
    p.add_argument("--variations", type=_int("--variations", 0, 100_000, "split a larger "
                                                   "study into sweeps with --seed offsets"),
                   default=0,
                   help="number of random plants at the nominal point (default 0)")
    p.add_argument("--seed", type=_int("--seed", 0), default=0,
                   help="campaign seed; random plant i is random_config(seed + i) (default 0)")
    p.add_argument("--inner-loop", choices=("none", "compound", "fuzzy-pid"), default=None,
                   help="inner pressure loop of the campaigns (default: the campaign's)")
    _add_bench_preset(p)
    p.add_argument("--baselines", action=argparse.BooleanOptionalAction, default=True,
                   help="run baselines (a)-(d) for the grid conditions and write report.md "
                        "(default on)")
    p.add_argument("--yardstick-budget", type=_int("--yardstick-budget", 1, 100_000),
                   default=None, help="engagements per yardstick search (default 800)")
    p.add_argument("--cache", type=_path("--cache"), default=None, metavar="DIR",
                   help="keep what depends on the plants and the code only (valve tables, "
                        "tuned feed-forwards, baselines) in DIR and reuse it in later sweeps "
                        "(default: $CLUTCH_ILC_CACHE, else none; Dask workers elsewhere read "
                        "their own $CLUTCH_ILC_CACHE)")
    p.add_argument("--no-plots", action="store_true", help="do not write figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")

    p = sub.add_parser("report", help="write DIR/report.md of a sweep")
    p.add_argument("--sweep", type=_path("--sweep"), required=True, metavar="DIR",
                   help="sweep folder")

    p = sub.add_parser("bench", help="benchmarks: solver timing, simulator and estimator speed")
    p.add_argument("--out", type=_path("--out"), required=True, help="output folder (bench.json)")
    p.add_argument("--repeats", type=_int("--repeats", 1, 10_000), default=None,
                   help="timed repetitions of each measurement (default 20; the campaign "
                        "benchmark at most 5)")
    p.add_argument("--quick", action="store_true", help="fewer repeats, for a smoke test")
    for command in sub.choices.values():  # -v after the command too (the top level's value
        command.add_argument("-v", "--verbose", action="store_true",  # stays if not given)
                             default=argparse.SUPPRESS, help="log details (INFO messages)")
    return parser


EXIT_FAILED, EXIT_USAGE = 1, 2
"""Exit statuses of ``clutch-ilc``: 0 done; 1 some sweep conditions failed (in ``sweep.csv``)
or the system refused a file operation during a run (one line, e.g. a full disk), or a
user's bench failed in an engagement (one line naming it, and how to resume); 2 a user
mistake, before anything runs (one line naming the value: ``ValueError``); 3 a campaign in
which every optimised engagement fell back (``summary.json``: ``all_fell_back``); 130
interrupted (a campaign continues with ``--resume DIR``)."""


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (whitespace runs, newlines included, as one space)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def _resume_hint(args: argparse.Namespace) -> str:
    """`` (continue with --resume DIR)`` where a campaign's folder holds a checkpoint, how to
    continue a sweep whose folder holds one, else ``""``."""
    from experiments.checkpoint import JSON_NAME

    folder = getattr(args, "resume", None) or getattr(args, "out", None)
    if args.command == "sweep" and folder is not None and (Path(folder) / "sweep.json").exists():
        return " (run the same command again to continue the sweep)"
    if args.command != "campaign" or folder is None or not (Path(folder) / JSON_NAME).exists():
        return ""
    bench = f" --bench {args.bench}" if getattr(args, "bench", None) else ""
    return f" (continue with --resume {folder}{bench})"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``clutch-ilc`` console script.

    Returns the exit status (:data:`EXIT_USAGE` and one line on stderr for a ``ValueError``:
    every check of the user's input raises one, before any engagement runs).
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.command == "engage":
            from experiments.engage import run_engage
            return run_engage(args)
        if args.command == "campaign":
            from experiments.campaign import cli_campaign
            return cli_campaign(args)
        if args.command == "valve":
            from experiments.valve import cli_valve
            return cli_valve(args)
        if args.command == "sweep":
            from experiments.sweep import cli_sweep
            return cli_sweep(args)
        if args.command == "report":
            from experiments.report import cli_report
            return cli_report(args)
        if args.command == "bench":
            from experiments.paths import check_output_dir

            check_output_dir(args.out, "--out")  # benchmarks do not import experiments
            from benchmarks.run import run_bench
            return run_bench(args)
    except ValueError as exc:
        from experiments.benches import BenchError

        if isinstance(exc, BenchError):  # the bench failed mid-campaign: how to go on
            if args.verbose:
                log.debug("bench failure", exc_info=True)
            print(f"clutch-ilc: error: {_one_line(exc)}{_resume_hint(args)}", file=sys.stderr)
            return EXIT_FAILED
        if args.verbose:
            log.debug("bad input", exc_info=True)
        print(f"clutch-ilc: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        if args.verbose:
            log.exception("file operation refused")
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"clutch-ilc: error: {where}{exc.strerror or _one_line(exc)}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"clutch-ilc: interrupted{_resume_hint(args)}", file=sys.stderr)
        return 130
    parser.error(f"unknown command {args.command!r}")
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
