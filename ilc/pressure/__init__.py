"""The inner pressure loops: valve current from a pressure target, below the bench interface.

On a transmission these run on the TCU at 1 kHz; every loop implements
:class:`plant.interface.PressureLoop` (``reset()``, ``step(target_bar, measured_bar, dt_s)
-> current_a``) with the safety contract of :mod:`ilc.pressure.base`. One module each:

* :mod:`~ilc.pressure.tables` -- scalar lookup tables and the extremum memory;
* :mod:`~ilc.pressure.feedforward` -- the hysteresis feed-forward of the pressure-hysteresis
  paper (*Pressure control method of an electro-hydraulic actuated clutch considering
  hysteresis*) and the uncompensated static inverse;
* :mod:`~ilc.pressure.pid` -- PID with anti-windup, and the PID-alone loop;
* :mod:`~ilc.pressure.compound` -- feed-forward + gain-scheduled PID (its step compiled in
  :mod:`~ilc.pressure.compound_kernel`);
* :mod:`~ilc.pressure.fuzzy` -- the fuzzy PID of the free-fall-hook paper (Gao et al.,
  *Research on flexible braking control of a crawler crane during the free-fall hook
  process*, Processes 12 (2024) 250).

:func:`make_loop` builds one by name (:data:`LOOP_NAMES`); ``"none"`` is no loop at all
(the controller commands the valve current), the one meaning the campaigns give it too.

Units: pressure in bar, current in A, time in s.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from ilc.pressure.base import CURRENT_MAX_A, RELEASE_BAR
from ilc.pressure.compound import CompoundConfig, CompoundLoop
from ilc.pressure.feedforward import HysteresisFeedforward, StaticInverseLoop
from ilc.pressure.fuzzy import (
    FUZZY_RULES,
    FUZZY_SETS,
    FuzzyPIDConfig,
    FuzzyPIDLoop,
    fuzzy_surface,
    membership,
)
from ilc.pressure.pid import PID, PID_ONLY_GAINS, PIDGains, PIDLoop
from ilc.pressure.tables import EOLTable, ExtremumMemory

if TYPE_CHECKING:  # pragma: no cover - typing only
    from identification.hysteresis import ValveCharacterisation
    from plant.interface import PressureLoop

LOOP_NAMES = ("none", "static", "ff", "pid", "compound", "fuzzy-pid")
"""Names accepted by :func:`make_loop`."""

_NEED_CHARACTERISATION = frozenset({"static", "ff", "compound", "fuzzy-pid"})


def loop_needs_characterisation(name: str) -> bool:
    """Whether the loop ``name`` is built from a valve characterisation.

    Parameters
    ----------
    name : str
        One of :data:`LOOP_NAMES`.

    Returns
    -------
    bool
        True for ``static``, ``ff``, ``compound`` and ``fuzzy-pid``; False for ``none`` and
        ``pid``.

    Raises
    ------
    ValueError
        For a name not in :data:`LOOP_NAMES`.
    """
    if name not in LOOP_NAMES:
        raise ValueError(f"unknown pressure loop {name!r}; expected one of "
                         f"{', '.join(LOOP_NAMES)}")
    return name in _NEED_CHARACTERISATION


def make_loop(name: str, characterisation: ValveCharacterisation | None = None, *,
              current_max_a: float = CURRENT_MAX_A) -> PressureLoop | None:
    """A fresh inner pressure loop, by name, with its default settings.

    Parameters
    ----------
    name : {"none", "static", "ff", "pid", "compound", "fuzzy-pid"}
        ``none``: no loop (returns None; the controller commands the valve current);
        ``static``: the mean of the two main-loop inverses, open loop, no hysteresis
        compensation; ``ff``: the hysteresis feed-forward alone; ``pid``: PID alone;
        ``compound``: feed-forward + PID; ``fuzzy-pid``: the fuzzy PID with dead-zone
        compensation (its dead-zone current from the characterisation).
    characterisation : ValveCharacterisation, optional
        The valve's measured hysteresis; needed by every loop but ``none`` and ``pid``.
    current_max_a : float
        Upper end of the valve-current range, A.

    Returns
    -------
    PressureLoop or None
        A reset loop, or None for ``none``.

    Raises
    ------
    ValueError
        For an unknown name, or a name that needs a characterisation without one.
    """
    if loop_needs_characterisation(name) and characterisation is None:
        raise ValueError(f"pressure loop {name!r} needs a valve characterisation "
                         f"(identification.hysteresis.characterise_valve)")
    if name == "none":
        return None
    if name == "pid":
        return PIDLoop(current_max_a=current_max_a)
    char = characterisation
    if name == "static":
        return StaticInverseLoop(char, current_max_a=current_max_a)
    if name == "ff":
        return HysteresisFeedforward(char, current_max_a=current_max_a)
    if name == "compound":
        return CompoundLoop(char, current_max_a=current_max_a)
    cfg = dataclasses.replace(FuzzyPIDConfig(), dead_zone_current_a=char.dead_zone_current_a)
    return FuzzyPIDLoop(cfg, current_max_a=current_max_a)


__all__ = [
    "CURRENT_MAX_A",
    "FUZZY_RULES",
    "FUZZY_SETS",
    "LOOP_NAMES",
    "PID",
    "PID_ONLY_GAINS",
    "RELEASE_BAR",
    "CompoundConfig",
    "CompoundLoop",
    "EOLTable",
    "ExtremumMemory",
    "FuzzyPIDConfig",
    "FuzzyPIDLoop",
    "HysteresisFeedforward",
    "PIDGains",
    "PIDLoop",
    "StaticInverseLoop",
    "fuzzy_surface",
    "loop_needs_characterisation",
    "make_loop",
    "membership",
]
