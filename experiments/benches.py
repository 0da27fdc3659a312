"""A user's own bench: ``clutch-ilc campaign --bench MODULE:FACTORY [--bench-arg KEY=VALUE]``.

The bench is whatever ``FACTORY(**kwargs)`` returns, checked to be a
:class:`plant.interface.Bench` (a positive ``sample_time`` and a callable ``engage``).

* ``MODULE`` is a path to a ``.py`` file (it ends in ``.py`` or names a file: loaded from
  that file, which needs not be on ``sys.path``; stored as its absolute path) or else a
  dotted module name importable from ``sys.path`` (e.g. ``mylab.rig``). ``FACTORY`` is a
  callable attribute of it; the last ``:`` splits the two, so ``C:\\x.py:make`` works.
* ``KEY`` is a Python identifier, given once; ``VALUE`` is read as a JSON-like literal and
  never evaluated: ``true``/``false`` (any case), ``null``/``none``, an integer, a float
  (``1.5``, ``1e-3``, ``inf``), a double-quoted JSON string (``"40"`` stays text), and
  anything else as plain text (``port=/dev/ttyUSB0``).
* What a bench may declare, all optional (a bench written against today's protocol runs
  unchanged): ``command_kind`` (``"current"`` or ``"pressure"``; default ``"pressure"``,
  the command of the shipped controller), ``temperature_c`` and ``inertia_kgm2`` for the
  result files (also as ``bench.config.<name>``; else the mean measured oil temperature of
  the feed-forward engagement, and None), ``input_speed_rad_s`` for the jerk limit,
  ``command_range`` = ``(low, high)`` in command units, or a dict of them per kind
  (:func:`plant.interface.declared_command_range`; the controller checks its
  configuration against it and clips every command to it:
  :meth:`ilc.LearningController.set_command_range`), ``get_state()`` / ``set_state(dict)``
  for an exact resume.

A campaign's checkpoint records the module, the factory, the arguments and the SHA-256 of
the module's file; ``--resume DIR --bench MODULE:FACTORY`` (the same bench given again: a
checkpoint is data and never chooses the code that runs) imports the factory again with
the recorded arguments (warning when the file has changed) and restores ``get_state()``
where the bench has it. Without it
the campaign continues with the checkpointed controller on the bench as the factory makes
it, with a warning: the controller's state is exact, the bench's own (its noise generator;
a real bench has none to restore) is not, so the numbers differ from an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import json
import logging
import math
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from plant.interface import (
    COMMAND_KINDS,
    Bench,
    Engagement,
    Measurement,
    Truth,
    declared_command_range,
)

log = logging.getLogger("clutch_ilc")

DEFAULT_COMMAND_KIND = "pressure"
"""Command of a bench that declares no ``command_kind``: a pressure target in bar (the
shipped controller's); a bench driven by a valve current declares ``command_kind =
"current"``."""



class BenchError(ValueError):
    """A user's bench failed in an engagement, or returned what the protocol does not allow.

    Raised by :class:`UserBench` with the bench named and the bench's own message on one
    line; the engagements before it are in the campaign's checkpoint (the command line
    says how to continue with ``--resume``).
    """


_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_INT = re.compile(r"[+-]?\d+\Z")


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def parse_bench_value(text: str) -> Any:
    """A ``--bench-arg`` value as a JSON-like literal (module notes); never evaluated.

    Returns bool, None, int, float or str.
    """
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("null", "none"):
        return None
    t = text.strip()
    if _INT.match(t):
        return int(t)
    try:
        return float(t)
    except ValueError:
        pass
    if t.startswith('"'):
        try:
            v = json.loads(t)
        except json.JSONDecodeError:
            v = None
        if not isinstance(v, str):
            raise ValueError(f"bad quoted string {text!r} (a JSON string: \"text\")")
        return v
    return text


def parse_bench_arg(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of ``--bench-arg`` as ``(key, value)``; ``ValueError`` naming it."""
    key, eq, value = text.partition("=")
    key = key.strip()
    if not eq:
        raise ValueError(f"--bench-arg must be KEY=VALUE, got {text!r}")
    if not _KEY.match(key):
        raise ValueError(f"--bench-arg key must be a Python identifier, got {key!r} in "
                         f"{text!r}")
    try:
        return key, parse_bench_value(value)
    except ValueError as exc:
        raise ValueError(f"--bench-arg {key}: {exc}") from None


def bench_args(items: list[tuple[str, Any]] | None) -> dict[str, Any]:
    """The keyword arguments of the factory from parsed ``--bench-arg`` items (no key twice)."""
    out: dict[str, Any] = {}
    for key, value in items or []:
        if key in out:
            raise ValueError(f"--bench-arg {key} is given twice")
        out[key] = value
    return out


def split_spec(spec: str) -> tuple[str, str]:
    """``MODULE:FACTORY`` as ``(module, factory)``; ``ValueError`` naming what is missing."""
    module, sep, factory = spec.rpartition(":")
    if not sep or not module or not factory:
        raise ValueError(f"--bench must be MODULE:FACTORY (a module name or a .py file, "
                         f"then the factory), got {spec!r}")
    if not factory.isidentifier():
        raise ValueError(f"--bench factory must be a Python name, got {factory!r} in {spec!r}")
    return module, factory


def bench_location(spec: str) -> tuple[str, str]:
    """``(module, factory)`` of ``spec`` as a checkpoint records them: a ``.py`` file as its
    absolute path, a dotted module name as it is (nothing is imported)."""
    module, factory = split_spec(spec)
    where = str(Path(module).expanduser().resolve()) if _is_path(module) else module
    return where, factory


def _is_path(module: str) -> bool:
    return module.endswith(".py") or "/" in module or "\\" in module or Path(module).is_file()


def import_module(module: str):
    """The module named ``module``: a ``.py`` file (by path) or a dotted importable name."""
    if _is_path(module):
        path = Path(module).expanduser().resolve()
        if not path.is_file():
            raise ValueError(f"--bench: no such file {module!r}")
        name = "clutch_ilc_user_bench_" + hashlib.sha256(str(path).encode()).hexdigest()[:12]
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            raise ValueError(f"--bench: cannot load {module!r} as a Python module")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod  # dataclasses and pickling look the module up by name
        try:
            spec.loader.exec_module(mod)
        except Exception as exc:  # noqa: BLE001 - any failure of user code is reported
            sys.modules.pop(name, None)
            raise ValueError(f"--bench: importing {module!r} failed: "
                             f"{type(exc).__name__}: {_one_line(exc)}") from None
        return mod
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise ValueError(f"--bench: cannot import module {module!r} ({_one_line(exc)}); "
                         "give a dotted module name on sys.path or a path to a .py file"
                         ) from None
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f"--bench: importing {module!r} failed: "
                         f"{type(exc).__name__}: {_one_line(exc)}") from None


def _source_sha256(mod) -> str | None:
    path = getattr(mod, "__file__", None)
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None
    except OSError:
        return None


def _channels(m: Measurement, who: str) -> dict[str, np.ndarray]:
    """The measurement's channels as float arrays of their own (a bench may hand out views of
    buffers it reuses for the next record); ``BenchError`` for what is not 1-D real numbers
    of one length. A masked sample (a DAQ's invalid one) becomes NaN, never its value."""
    out = {}
    for f in dataclasses.fields(m):
        raw = getattr(m, f.name)
        a = np.asarray(raw)
        if a.dtype.kind in "biuf" and np.ma.isMaskedArray(raw):
            a = np.ma.filled(np.ma.asarray(raw, dtype=float), np.nan)
        if a.dtype.kind not in "biuf":
            raise BenchError(f"{who}: the measurement's {f.name} must be real numbers, got "
                             f"{a.dtype}")
        if a.ndim != 1:
            raise BenchError(f"{who}: the measurement's {f.name} must be 1-D, got shape "
                             f"{a.shape}")
        out[f.name] = np.array(a, dtype=float)
    sizes = {k: v.size for k, v in out.items()}
    if len(set(sizes.values())) != 1:
        raise BenchError(f"{who}: the measurement's channels differ in length: {sizes}")
    return out


def _truth_problem(truth: Any) -> str | None:
    """What makes ``truth`` not a usable :class:`~plant.interface.Truth`, or None."""
    if not isinstance(truth, Truth):
        return f"a {type(truth).__name__}, not a plant.interface.Truth"
    n = None
    for f in dataclasses.fields(truth):
        v = getattr(truth, f.name)
        if f.name in ("contact_time_s", "lockup_time_s"):
            if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
                return f"{f.name} is {v!r}, not a number (NaN where there is none)"
            continue
        if v is None and f.default is None:
            continue
        a = np.asarray(v)
        if a.dtype.kind not in "biuf" or a.ndim != 1:
            return f"{f.name} is not a 1-D array of numbers"
        if n is None:
            n = a.size
        elif a.size != n:
            return f"{f.name} has {a.size} samples, t has {n}"
    return None


def check_bench(obj: Any, where: str) -> Bench:
    """``obj`` if it is a :class:`~plant.interface.Bench`, else ``ValueError`` naming ``where``.

    A bench has a positive finite ``sample_time`` (s) and a callable ``engage``; an optional
    ``command_kind`` must be one of :data:`plant.interface.COMMAND_KINDS`.
    """
    what = type(obj).__name__
    if not hasattr(obj, "sample_time"):
        raise ValueError(f"{where} returned a {what}, not a plant.interface.Bench: it has no "
                         "sample_time")
    if not callable(getattr(obj, "engage", None)):
        raise ValueError(f"{where} returned a {what}, not a plant.interface.Bench: it has no "
                         "engage() method")
    ts = obj.sample_time
    if (isinstance(ts, bool) or not isinstance(ts, int | float | np.floating)
            or not math.isfinite(ts) or ts <= 0):
        raise ValueError(f"{where} returned a bench whose sample_time is {ts!r}: it must be a "
                         "positive number of seconds")
    kind = getattr(obj, "command_kind", None)
    if kind is not None and kind not in COMMAND_KINDS:
        raise ValueError(f"{where} returned a bench whose command_kind is {kind!r}: it must be "
                         f"one of {', '.join(COMMAND_KINDS)}")
    return obj


def load_bench(spec: str, kwargs: dict[str, Any] | None = None) -> tuple[Bench, dict[str, Any]]:
    """The bench ``FACTORY(**kwargs)`` of ``spec`` = ``MODULE:FACTORY``, and its description.

    Returns
    -------
    bench : Bench
        What the factory returned, checked by :func:`check_bench`.
    meta : dict
        ``bench`` ("user"), ``bench_spec`` (as given), ``bench_module`` (absolute path of a
        file, or the module name), ``bench_factory``, ``bench_args``,
        ``bench_source_sha256`` (of the module's file; None without one).

    Raises
    ------
    ValueError
        One line naming the bad module, factory, argument or return value.
    """
    module, factory = split_spec(spec)
    kwargs = dict(kwargs or {})
    mod = import_module(module)
    fn = getattr(mod, factory, None)
    if fn is None:
        raise ValueError(f"--bench: module {module!r} has no factory {factory!r}")
    if not callable(fn):
        raise ValueError(f"--bench: {module}:{factory} is a {type(fn).__name__}, not callable")
    call = f"{factory}({', '.join(f'{k}={v!r}' for k, v in kwargs.items())})"
    try:
        bench = fn(**kwargs)
    except Exception as exc:  # noqa: BLE001 - any failure of user code is reported
        raise ValueError(f"--bench: {call} raised {type(exc).__name__}: {_one_line(exc)}"
                         ) from None
    check_bench(bench, f"--bench: {call}")
    where = str(Path(module).expanduser().resolve()) if _is_path(module) else module
    meta = {"bench": "user", "bench_spec": spec, "bench_module": where,
            "bench_factory": factory, "bench_args": kwargs,
            "bench_source_sha256": _source_sha256(mod)}
    return bench, meta


def command_kind(bench: Bench) -> str:
    """The command a bench takes: its ``command_kind``, else :data:`DEFAULT_COMMAND_KIND`."""
    kind = getattr(bench, "command_kind", None)
    return DEFAULT_COMMAND_KIND if kind is None else str(kind)


def declared(bench: Bench, name: str) -> float | None:
    """A finite number the bench declares as ``name`` (or ``config.name``), else None."""
    for obj in (bench, getattr(bench, "config", None)):
        v = getattr(obj, name, None)
        if (isinstance(v, int | float | np.floating) and not isinstance(v, bool)
                and math.isfinite(v)):
            return float(v)
    return None


def describe(bench: Bench, meta: dict[str, Any]) -> dict[str, Any]:
    """``meta`` completed with the bench's declared ``temperature_c`` / ``inertia_kgm2``
    (None where not declared; the temperature is then filled from the first measurement by
    :class:`UserBench`), its command kind, and no seed or inner loop (the bench's own)."""
    out = dict(meta)
    t, j = declared(bench, "temperature_c"), declared(bench, "inertia_kgm2")
    out.update(temperature_c=t, inertia_kgm2=j, seed=None, inner_loop=None,
               command_kind=command_kind(bench),
               temperature_source="bench" if t is not None else None)
    return out


class UserBench:
    """A user's bench as a campaign runs it: every attribute forwarded, ``engage`` checked.

    Each engagement must be an :class:`~plant.interface.Engagement` whose
    :class:`~plant.interface.Measurement` holds arrays of numbers on the protocol's grid:
    ``round(len(command) x command_sample_time / sample_time)`` samples (one fewer is
    accepted: a bench's rounding; more, with a warning: the models use the command's
    span), time stamps from 0 in steps of ``sample_time``.
    Anything else, and any exception of the bench's ``engage`` or ``get_state``, is a
    :class:`BenchError` naming the bench: a bench error is reported, not a stack trace from
    deep in the controller, and not learnt from. The measurement's channels are handed on
    as float arrays. Where the campaign's ``meta`` has no temperature, the mean measured oil
    temperature of the first engagement is written into it (``temperature_source``
    "measured"), so the result files say what the oil was.
    """

    def __init__(self, bench: Bench, meta: dict[str, Any]):
        self._bench = bench
        self._meta = meta
        self.sample_time = bench.sample_time
        self._state_warned = self._long_warned = self._truth_warned = False  # once each

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in ("_bench", "_meta"):
            raise AttributeError(name)
        return getattr(self._bench, name)

    def engage(self, command: np.ndarray, command_sample_time: float, *, kind: str
               ) -> Engagement:
        """:meth:`plant.interface.Bench.engage` of the user's bench, with its result checked."""
        who = self._meta.get("bench_spec", "the bench")
        sent = np.array(command, dtype=float)  # the bench gets its own copy: it may write
        # into it (a DAQ buffer cleared after the engagement zeroed the controller's plan)
        try:
            e = self._bench.engage(sent.copy(), command_sample_time, kind=kind)
        except Exception as exc:  # noqa: BLE001 - the user's code: report it, on one line
            raise BenchError(f"{who}: engage() raised {type(exc).__name__}: "
                             f"{_one_line(exc)}") from exc
        if not isinstance(e, Engagement):
            raise BenchError(f"{who}: engage() returned a {type(e).__name__}, not a "
                             "plant.interface.Engagement")
        m = e.measurement
        if not isinstance(m, Measurement):
            raise BenchError(f"{who}: engage() returned no Measurement")
        arrays = _channels(m, who)
        self._check_grid(arrays["t"], sent.size * float(command_sample_time), str(who))
        e = dataclasses.replace(e, command=sent, command_sample_time_s=float(command_sample_time),
                                measurement=dataclasses.replace(m, **arrays),
                                truth=self._checked_truth(e.truth, who))
        if self._meta.get("temperature_c") is None:
            temp = np.asarray(m.temperature_c, dtype=float)
            temp = temp[np.isfinite(temp)]
            if temp.size:
                self._meta["temperature_c"] = round(float(temp.mean()), 2)
                self._meta["temperature_source"] = "measured"
        return e

    def _checked_truth(self, truth: Any, who: str) -> Truth | None:
        """``truth`` where it is a :class:`~plant.interface.Truth` of 1-D real arrays as long
        as its ``t`` and real contact and lock-up times; else None, with a warning once (the
        truth only scores, so the campaign goes on with the figures from the sensors)."""
        if truth is None:
            return None
        why = _truth_problem(truth)
        if why is None:
            return truth
        if not self._truth_warned:
            log.warning("%s: engage() returned a truth that is not one (%s); the campaign "
                        "scores such engagements from the sensors", who, why)
            self._truth_warned = True
        return None

    def _check_grid(self, t: np.ndarray, duration_s: float, who: str) -> None:
        """BenchError where the time stamps ``t`` are not the protocol's grid."""
        ts = float(self.sample_time)
        want = int(round(duration_s / ts))
        if t.ndim != 1 or t.size < 10:
            raise BenchError(f"{who}: engage() returned a record of {t.size} samples; "
                             f"the protocol asks for {want}")
        if t.size < want - 1:
            raise BenchError(f"{who}: engage() returned {t.size} samples for a "
                             f"{duration_s:g} s command; the protocol asks for {want} "
                             f"(len(command) x command_sample_time / sample_time)")
        if t.size > want + 1 and not self._long_warned:
            log.warning("%s: engage() returns %d samples for a %g s command, the protocol "
                        "asks for %d: the samples after the command are kept in the "
                        "results but not learnt from", who, t.size, duration_s, want)
            self._long_warned = True
        step = np.diff(t)
        if not (np.all(np.isfinite(t)) and abs(float(t[0])) <= 0.5 * ts
                and np.all(np.abs(step - ts) <= 0.01 * ts)):
            raise BenchError(f"{who}: the record's time stamps run {float(t[0]):g} .. "
                             f"{float(t[-1]):g} s; the protocol asks for k x sample_time "
                             f"= k x {ts:g} s from 0 (seconds)")

    def get_state(self) -> dict | None:
        """The bench's ``get_state()`` checked to be JSON data, or None (with a warning, once)
        where it has none, raises or returns something else: the campaign then goes on, but
        a resume cannot restore the bench exactly."""
        get = getattr(self._bench, "get_state", None)
        if not callable(get):
            return None
        who = self._meta.get("bench_spec", "the bench")
        try:
            state = get()
            json.dumps(state, allow_nan=False, sort_keys=True)  # as the checkpoint writes it
        except Exception as exc:  # noqa: BLE001 - the user's code
            if not self._state_warned:
                log.warning("%s: get_state() failed (%s: %s); the checkpoint holds no bench "
                            "state, so a resumed campaign starts the bench afresh", who,
                            type(exc).__name__, _one_line(exc))
                self._state_warned = True
            return None
        if state is not None and not isinstance(state, dict):
            if not self._state_warned:
                log.warning("%s: get_state() returned a %s, not a dict; the checkpoint holds "
                            "no bench state", who, type(state).__name__)
                self._state_warned = True
            return None
        return state


def user_bench(spec: str, kwargs: dict[str, Any] | None = None
               ) -> tuple[UserBench, dict[str, Any]]:
    """The bench of ``--bench spec`` wrapped for a campaign, and the campaign's ``meta``
    (:func:`load_bench`, :func:`describe`); the wrapper writes into that same dict."""
    bench, meta = load_bench(spec, kwargs)
    meta = describe(bench, meta)
    return UserBench(bench, meta), meta


def resume_user_bench(state, out: Path) -> UserBench:
    """The bench of a checkpointed ``--bench`` campaign, made again from its ``meta``.

    The factory is imported again (a warning if its file changed since the campaign
    started) and called with the recorded arguments; ``set_state`` restores the checkpointed
    ``get_state()``. A checkpoint with a bench state and a bench without ``set_state`` is
    refused; a bench without ``get_state`` continues with a warning (module notes).
    """
    m = state.meta
    module, factory = m.get("bench_module"), m.get("bench_factory")
    if not isinstance(module, str) or not isinstance(factory, str):
        raise ValueError(f"{out}: the checkpoint does not say which bench it ran on")
    args = m.get("bench_args") or {}
    if not isinstance(args, dict):
        raise ValueError(f"{out}: the checkpoint's bench_args are not a table")
    bench, fresh = load_bench(f"{module}:{factory}", args)
    if m.get("bench_source_sha256") and fresh["bench_source_sha256"] != m["bench_source_sha256"]:
        log.warning("%s has changed since the campaign started: the resumed campaign runs "
                    "on the bench as it is now", module)
    kind = command_kind(bench)
    if kind != state.controller.config.command_kind:
        raise ValueError(f"{module}:{factory} now takes a {kind} command; the checkpointed "
                         f"controller sends {state.controller.config.command_kind}")
    if state.bench_state is not None:
        restore = getattr(bench, "set_state", None)
        if not callable(restore):
            raise ValueError(f"{out}: the checkpoint holds the bench's state but "
                             f"{module}:{factory} has no set_state() to restore it")
        try:
            restore(state.bench_state)
        except Exception as exc:  # noqa: BLE001
            raise ValueError(f"{module}:{factory}: set_state() refused the checkpointed "
                             f"state: {type(exc).__name__}: {_one_line(exc)}") from None
    else:
        log.warning("%s:%s has no get_state()/set_state(): the campaign continues from the "
                    "checkpointed controller, but the bench starts afresh (its noise is not "
                    "the uninterrupted run's)", module, factory)
    apply_command_range(bench, state.controller, f"{module}:{factory}")
    return UserBench(bench, m)


def checked_bench(bench: Bench, meta: dict[str, Any]) -> Bench:
    """``bench`` as a campaign runs it: the built-in simulated benches as they are, any other
    through :class:`UserBench` (its records checked and copied to float arrays, its errors
    one :class:`BenchError`), writing into ``meta`` as that does."""
    from ilc.current_command import CurrentCommandBench
    from plant.bench import SimulatedBench

    if isinstance(bench, (SimulatedBench, CurrentCommandBench, UserBench)):
        return bench
    try:
        check_bench(bench, "the bench")
    except ValueError:
        raise
    except Exception as exc:  # noqa: BLE001 - a property of the user's code that raises
        raise BenchError(f"the bench: reading its sample_time or command_kind raised "
                         f"{type(exc).__name__}: {_one_line(exc)}") from exc
    for key, value in describe(bench, {}).items():  # what it declares, where meta is silent
        if value is not None and key in ("temperature_c", "inertia_kgm2",
                                         "temperature_source"):
            meta.setdefault(key, value)
    return UserBench(bench, meta)


def new_user_campaign(spec: str, kwargs: dict[str, Any] | None = None, *, iterations: int = 12,
                      config: str | Path | None = None, solver: str | None = None):
    """A new campaign on the bench of ``spec``: the bench (wrapped) and a fresh state.

    The controller is the ``default`` preset for the bench's command kind, or the
    ``[controller]`` table of the ``config`` file (its ``[bench]`` table configures the
    simulated bench and is refused here), with ``solver`` over both.

    Returns
    -------
    (UserBench, experiments.checkpoint.CampaignState)
    """
    from experiments.checkpoint import CampaignState
    from experiments.config import load_config
    from ilc.controller import LearningController
    from ilc.presets import default

    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    bench, meta = user_bench(spec, kwargs)
    kind = meta["command_kind"]
    ctl_cfg = default(kind)
    if config is not None:
        bench_values, ctl_cfg = load_config(config, kind)
        if bench_values:
            raise ValueError(f"{config}: the [bench] table configures the simulated bench; "
                             "with --bench pass the bench's settings as --bench-arg")
    if solver is not None:
        ctl_cfg = ctl_cfg.replace(solver=ctl_cfg.solver.replace(solver=solver, path="auto"))
    controller = LearningController(ctl_cfg)
    apply_command_range(bench, controller, spec)
    return bench, CampaignState(controller=controller, iterations=iterations, meta=meta)


def check_sample_time(bench: Bench, controller, who: str) -> None:
    """``ValueError`` naming ``who`` where the controller's model sample time is not a whole
    number of the bench's samples (the models average the sensor samples of each command
    sample): refused before the first engagement, not after it."""
    from ilc.controller import samples_per_model_step

    ts, tm = float(bench.sample_time), float(controller.sample_time_s)
    try:
        samples_per_model_step(ts, tm)
    except ValueError:
        raise ValueError(f"{who}: the bench samples every {ts:g} s, and the controller's "
                         f"command and models run every {tm:g} s, which must be a whole "
                         f"number of the bench's samples (1 ms, 2 ms, 5 ms, 10 ms ...)"
                         ) from None


def apply_command_range(bench: Bench, controller, who: str) -> None:
    """Give the controller the bench's declared ``command_range`` for its command kind (if
    any: :func:`plant.interface.declared_command_range`, a ``(low, high)`` pair or a dict
    per kind); ``ValueError`` naming ``who`` where the declaration is malformed or the
    controller's configuration leaves it."""
    inner = bench._bench if isinstance(bench, UserBench) else bench
    try:
        rng = declared_command_range(inner, controller.config.command_kind)
    except ValueError as exc:
        raise ValueError(f"{who}: {exc}") from None
    if rng is None:
        return
    try:
        controller.set_command_range(*rng)
    except ValueError as exc:
        raise ValueError(f"{who}: {exc}") from None
