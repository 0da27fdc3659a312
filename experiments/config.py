"""Campaign configuration files (TOML): a controller preset with overrides, and the bench.

Layout::

    [bench]                      # any plant.BenchConfig field
    temperature_c = 55.0
    [controller]
    preset = "default"           # "default" (shipped) or "paper"; default "default"
    gamma0 = 0.2                 # any ilc.config.ControllerConfig field
    settled = "none"             # "none" switches an extension block off (TOML has no null)
    [controller.lp]              # ilc.lowlevel.LPSpec fields
    beta = 0.1
    [controller.lp.landing]      # an extension block: its fields (created if it was off)
    rate_per_s = 12.0
    [controller.laws]            # ilc.laws.LearningLaws
    rho = -0.5

Every value is validated by the dataclass it belongs to; an unknown key or a bad value is a
``ValueError`` naming the table and the key. Precedence, lowest first: the dataclass
literal, the preset, this file, explicit command-line options.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any

from ilc.config import ControllerConfig
from ilc.presets import PRESETS, preset
from plant import BENCH_PRESETS, BenchConfig
from plant.config import read_toml

MOVED = {
    "low_level": "[controller.lp] (and [controller.solver] for solver settings)",
    "model_dead_band_s": "[controller.model_dead_band] band_s",
    "settled_band_factor": "[controller.settled] factor",
    "contact_pressure_margin_bar": "[controller.contact] kiss_margin_bar",
    "contact_below_p1_bar": "[controller.contact] below_p1_bar",
    "tail_rate_per_s": "[controller.tail] rate_per_s",
    "tail_level": "[controller.tail] level",
    "use_measured_s1": "[controller.measured_s1]",
    "kiss_margin_bar": "[controller.kiss_floor] margin_bar",
    "nb": "[controller.estimation] nb", "nf": "[controller.estimation] nf",
    "forgetting": "[controller.estimation] forgetting",
}
"""Keys of the configuration format before version 0.2, and where they went."""


def _optional_block(tp: Any) -> tuple[type | None, bool]:
    """``(dataclass type or None, None allowed)`` of a field's type."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        allowed = len(inner) < len(args)
        tp = inner[0] if len(inner) == 1 else tp
        return (tp if dataclasses.is_dataclass(tp) else None), allowed
    return (tp if dataclasses.is_dataclass(tp) else None), False


def _plain(v: Any) -> Any:
    """TOML lists as tuples (nested too), ``"none"`` as None."""
    if isinstance(v, list):
        return tuple(_plain(x) for x in v)
    if isinstance(v, str) and v.lower() == "none":
        return None
    return v


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _type_error(tp: Any, v: Any) -> str | None:
    """What is wrong with the (plain) value ``v`` for a field of type ``tp``; None if it fits
    or the type is not one this check knows (the dataclass validates the value itself)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _type_error(inner[0], v) if len(inner) == 1 else None
    if tp is float:
        return None if _is_num(v) else "must be a number"
    if tp is int:
        return None if isinstance(v, int) and not isinstance(v, bool) else "must be an integer"
    if tp is bool:
        return None if isinstance(v, bool) else "must be true or false"
    if tp is str:
        return None if isinstance(v, str) else "must be a string"
    if origin is tuple:
        if not isinstance(v, tuple):
            return "must be a list"
        if len(args) == 2 and args[1] is Ellipsis:
            item_types = [args[0]] * len(v)
        elif len(v) != len(args):
            what = "numbers" if all(a is float for a in args) else "items"
            return f"must be a list of {len(args)} {what}"
        else:
            item_types = list(args)
        for i, (a, x) in enumerate(zip(item_types, v, strict=True)):
            bad = _type_error(a, x)
            if bad is not None:
                return f"item {i + 1} {bad}"
    return None


def _shown(v: Any) -> str:
    """A TOML value as the user wrote it (lists as lists)."""
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_shown(x) for x in v) + "]"
    return repr(v)


def override(base: Any, values: dict[str, Any], where: str) -> Any:
    """A copy of the dataclass ``base`` with the fields in ``values`` replaced (recursively).

    A table for a dataclass field overrides its fields (an extension that was off starts
    from its class defaults); ``"none"`` switches an optional block off. A bad value is a
    ``ValueError`` naming the table, the key and the value (the type checked here first,
    then the dataclass's own validation).
    """
    cls = type(base)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    changes: dict[str, Any] = {}
    for key, v in values.items():
        if key not in names:
            moved = f" (moved to {MOVED[key]})" if key in MOVED else ""
            raise ValueError(f"unknown key {key!r} in [{where}]{moved}")
        block, nullable = _optional_block(hints[key])
        if block is not None:
            if isinstance(v, str) and v.lower() == "none":
                if not nullable:
                    raise ValueError(f"[{where}] {key} cannot be switched off")
                changes[key] = None
                continue
            if not isinstance(v, dict):
                raise ValueError(f"[{where}.{key}] must be a table, got {_shown(v)}")
            current = getattr(base, key)
            start = current if current is not None else block()
            changes[key] = override(start, v, f"{where}.{key}")
        else:
            plain = _plain(v)
            problem = _type_error(hints[key], plain)
            if problem is not None:
                raise ValueError(f"[{where}] {key} {problem}, got {_shown(v)}")
            changes[key] = plain
    try:
        return dataclasses.replace(base, **changes)
    except (TypeError, ValueError) as exc:
        # name the key: the first change that the dataclass refuses on its own
        for key, v in changes.items():
            try:
                dataclasses.replace(base, **{key: v})
            except (TypeError, ValueError) as alone:
                what = (f"[{where}.{key}]" if dataclasses.is_dataclass(v)
                        else f"[{where}] {key} = {_shown(v)}")
                raise ValueError(f"{what}: {_flat(alone)}") from None
        raise ValueError(f"[{where}] {', '.join(changes)}: {_flat(exc)}") from None


def _flat(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def controller_config(values: dict[str, Any], command_kind: str | None = None
                      ) -> ControllerConfig:
    """The controller of a ``[controller]`` table: its preset with its overrides.

    ``command_kind`` (from the inner loop of the campaign) picks the preset's units; a
    ``command_kind`` key in the table that contradicts it is an error.
    """
    values = dict(values)
    name = values.pop("preset", "default")
    if name not in PRESETS:
        raise ValueError(f"[controller] preset must be one of {', '.join(PRESETS)}, "
                         f"got {name!r}")
    kind = values.get("command_kind", command_kind)
    if command_kind is not None and kind != command_kind:
        raise ValueError(f"[controller] command_kind = {kind!r} contradicts the inner loop "
                         f"(which needs {command_kind!r})")
    return override(preset(name, kind), values, "controller")


OPTION_OF = {"temperature_c": "--temperature", "inertia_kgm2": "--inertia"}
"""Bench fields that command-line options set."""


def _config_path(path: str | Path) -> Path:
    """``path`` checked not to be a folder (:func:`plant.config.read_toml` names a missing,
    unreadable or binary file): ``ValueError`` naming it."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"config file {p} is a directory")
    return p


def bench_from_args(args: Any, values: dict[str, Any] | None = None) -> BenchConfig:
    """The bench of a command: its preset (``--bench-preset``, else the table's ``preset``
    key, else ``"default"``), the ``[bench]`` table (``values``, or read from
    ``args.config``) over it, then ``--temperature`` and ``--inertia`` where given.

    Raises
    ------
    ValueError
        Naming the file and the key of a bad ``[bench]`` value, or the option of a bad
        explicit one.
    """
    path = getattr(args, "config", None)
    if values is None:
        values = {}
        if path is not None:
            data = read_toml(_config_path(path))
            if "bench" in data:
                values = data["bench"]
            elif {"controller", "campaign"} & set(data):  # a campaign file without [bench]
                values = {}
            else:  # a flat table of bench keys
                values = data
    if not isinstance(values, dict):
        raise ValueError(f"[bench] in {path} must be a table")
    values = dict(values)
    name = getattr(args, "bench_preset", None) or values.pop("preset", "default")
    values.pop("preset", None)
    if name not in BENCH_PRESETS:
        raise ValueError(f"bench preset {name!r} unknown; valid: {', '.join(BENCH_PRESETS)}")
    values = {**BENCH_PRESETS[name], **values}
    explicit = {k: v for k, v in (("temperature_c", getattr(args, "temperature", None)),
                                  ("inertia_kgm2", getattr(args, "inertia", None)))
                if v is not None}
    for key, v in explicit.items():  # an explicit option is judged on its own
        try:
            BenchConfig().replace(**{key: v})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{OPTION_OF[key]} {v!r}: {_flat(exc)}") from None
    try:
        return BenchConfig.from_dict({**values, **explicit})
    except (TypeError, ValueError) as exc:
        where = f"{path}: [bench]" if path is not None else "[bench]"
        raise ValueError(f"{where} {_flat(exc)}") from None


def bench_only_config(args: Any) -> BenchConfig:
    """The bench of a command that runs no campaign (``engage``, ``valve``):
    :func:`bench_from_args`, with the file's ``[controller]`` and ``[campaign]`` tables
    checked as a campaign checks them, though unused: a mistake there is named, not
    ignored."""
    path = getattr(args, "config", None)
    if path is not None:
        data = read_toml(_config_path(path))
        if "controller" in data:
            load_config(path)
        if "campaign" in data:
            campaign_table(path)
    return bench_from_args(args)


def load_config(path: str | Path, command_kind: str | None = None
                ) -> tuple[dict[str, Any], ControllerConfig]:
    """Read a campaign TOML file: the ``[bench]`` table (raw) and the resolved controller.

    Raises
    ------
    ValueError
        One line naming the file (missing, a folder, binary, bad TOML), the table and the
        key of a bad value.
    """
    path = _config_path(path)
    data = read_toml(path)
    unknown = sorted(set(data) - {"bench", "controller", "campaign"})
    if unknown:
        raise ValueError(f"unknown table(s) in {path}: {', '.join(unknown)} "
                         "(expected [campaign], [bench] and [controller])")
    for table in ("bench", "controller", "campaign"):
        if not isinstance(data.get(table, {}), dict):
            raise ValueError(f"[{table}] in {path} must be a table")
    try:
        ctl = controller_config(data.get("controller", {}), command_kind)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return dict(data.get("bench", {})), ctl


MAX_ITERATIONS = 1000
"""Most optimised engagements of one campaign (``[campaign] iterations``, ``--iterations``:
a 1000-engagement campaign runs about 10 minutes; 10**12 was accepted and started)."""
CAMPAIGN_KEYS = ("iterations", "seed", "inner_loop")
"""Keys of the ``[campaign]`` table: the campaign options a file may set (``config.toml`` of
a result folder sets them; explicit ``--iterations``, ``--seed``, ``--inner-loop`` win)."""
INNER_LOOPS = ("none", "compound", "fuzzy-pid")


def campaign_table(path: str | Path) -> dict[str, Any]:
    """The validated ``[campaign]`` table of a campaign file (empty without one).

    ``iterations`` (int >= 1), ``seed`` (int >= 0), ``inner_loop`` (``"none"``,
    ``"compound"`` or ``"fuzzy-pid"``); anything else is a ``ValueError`` naming it.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"config file {path} is a directory")
    table = read_toml(path).get("campaign", {})
    if not isinstance(table, dict):
        raise ValueError(f"[campaign] in {path} must be a table")
    unknown = sorted(set(table) - set(CAMPAIGN_KEYS))
    if unknown:
        raise ValueError(f"unknown key(s) in [campaign] of {path}: {', '.join(unknown)} "
                         f"(expected {', '.join(CAMPAIGN_KEYS)})")
    for key, low, high in (("iterations", 1, MAX_ITERATIONS), ("seed", 0, None)):
        v = table.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < low):
            raise ValueError(f"[campaign] {key} in {path} must be an integer >= {low}, "
                             f"got {v!r}")
        if v is not None and high is not None and v > high:
            raise ValueError(f"[campaign] {key} in {path} must be at most {high}, got {v!r}")
    loop = table.get("inner_loop")
    if loop is not None and loop not in INNER_LOOPS:
        raise ValueError(f"[campaign] inner_loop in {path} must be one of "
                         f"{', '.join(INNER_LOOPS)}, got {loop!r}")
    return dict(table)


def apply_campaign_table(args: Any) -> Any:
    """``args`` with the ``[campaign]`` table of ``args.config`` filled in where no option
    was given (a copy; unchanged without ``--config``).

    With ``--bench`` only ``iterations`` applies: ``seed`` and ``inner_loop`` belong to the
    simulated bench (a ``ValueError`` names them).
    """
    import copy

    path = getattr(args, "config", None)
    if path is None:
        return args
    table = campaign_table(path)
    if getattr(args, "bench", None) is not None:
        sim = [k for k in ("seed", "inner_loop") if k in table]
        if sim:
            raise ValueError(f"[campaign] {', '.join(sim)} in {path}: settings of the "
                             "simulated bench, not of --bench")
    out = copy.copy(args)
    for key, v in table.items():
        if getattr(out, key, None) is None:
            setattr(out, key, v)
    return out


def to_toml(config: Any, bench: dict[str, Any] | None = None) -> str:
    """A ``ControllerConfig`` (and bench fields) as a campaign TOML file that re-runs them.

    Every field is written (no preset), extensions that are off as ``"none"``.
    """
    lines: list[str] = []
    if bench:
        lines.append("[bench]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in bench.items()]
        lines.append("")
    _table(lines, "controller", config)
    return "\n".join(lines).rstrip() + "\n"


def _table(lines: list[str], name: str, obj: Any) -> None:
    lines.append(f"[{name}]")
    if name == "controller":
        lines.append('preset = "paper"  # every field below overrides it')
    nested = []
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            nested.append((f.name, v))
        else:
            lines.append(f"{f.name} = {_toml_value(v)}")
    lines.append("")
    for key, v in nested:
        _table(lines, f"{name}.{key}", v)


def _toml_value(v: Any) -> str:
    if v is None:
        return '"none"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        r = repr(float(v)) if isinstance(v, float) else str(v)
        return {"inf": "inf", "-inf": "-inf", "nan": "nan"}.get(r, r)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"cannot write {v!r} to TOML")
