"""Campaign configuration files (TOML): the bench and the controller in one file.

Layout::

    [bench]                  # any plant.BenchConfig field
    temperature_c = 40.0
    [controller]             # ControllerConfig fields (gamma0, p1_0_bar, forgetting, ...)
    gamma0 = 2.0
    [controller.low_level]   # ilc.optimizer.LowLevelConfig fields
    beta = 1.0
    [controller.laws]        # ilc.learning.LearningLaws fields
    rho = -0.2

Unknown keys are errors naming the key. TOML has no null: ``"none"`` stands for ``None``
(an option switched off, e.g. ``model_dead_band_s = "none"`` for the paper's model update
after every engagement).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from ilc.controller import ControllerConfig, FeedforwardProfile
from ilc.learning import LearningLaws
from ilc.optimizer import LowLevelConfig
from plant import BenchConfig
from plant.config import read_toml


def _build(cls, values: dict[str, Any], where: str):
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"unknown key(s) in [{where}]: {', '.join(unknown)}")
    clean = {k: tuple(v) if isinstance(v, list)
             else None if isinstance(v, str) and v.lower() == "none" else v
             for k, v in values.items()}
    try:
        return cls(**clean)
    except TypeError as exc:
        raise ValueError(f"bad value in [{where}]: {exc}") from exc


def controller_config_from_dict(values: dict[str, Any],
                                base: ControllerConfig | None = None) -> ControllerConfig:
    """A :class:`ControllerConfig` from a ``[controller]`` table (nested tables allowed)."""
    base = base or ControllerConfig()
    values = dict(values)
    nested = {}
    for key, cls in (("low_level", LowLevelConfig), ("laws", LearningLaws),
                     ("feedforward", FeedforwardProfile)):
        if key in values:
            sub = values.pop(key)
            if not isinstance(sub, dict):
                raise ValueError(f"[controller.{key}] must be a table")
            merged = {**dataclasses.asdict(getattr(base, key)), **sub}
            nested[key] = _build(cls, merged, f"controller.{key}")
    merged = {**{f.name: getattr(base, f.name) for f in dataclasses.fields(base)}, **values,
              **nested}
    return _build(ControllerConfig, merged, "controller")


def load_config(path: str | Path, controller_base: ControllerConfig | None = None
                ) -> tuple[BenchConfig, ControllerConfig]:
    """Read a campaign TOML file; returns the bench and controller configurations."""
    data = read_toml(path)
    unknown = sorted(set(data) - {"bench", "controller"})
    if unknown:
        raise ValueError(f"unknown table(s) in {path}: {', '.join(unknown)} "
                         "(expected [bench] and [controller])")
    bench = BenchConfig.from_dict(data.get("bench", {}))
    ctl = controller_config_from_dict(data.get("controller", {}), controller_base)
    return bench, ctl
