"""Figures of engagements and campaigns (matplotlib, Agg backend, PNG files)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from plant.interface import Engagement  # noqa: E402


def plot_engagement(e: Engagement, path: str | Path, title: str = "") -> Path:
    """Current, pressure, speeds and torque of one engagement, as a 4-panel PNG."""
    m, tr = e.measurement, e.truth
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    ax[0].plot(m.t, m.current_a, lw=1)
    ax[0].set_ylabel("current [A]")
    ax[1].plot(m.t, m.pressure_bar, lw=0.8, label="measured")
    if tr is not None:
        ax[1].plot(tr.t, tr.chamber_pressure_bar, lw=1, label="chamber (true)")
    if e.kind == "pressure":
        tc = np.arange(len(e.command)) * e.command_sample_time_s
        ax[1].step(tc, e.command, where="post", lw=1, label="target")
    ax[1].set_ylabel("pressure [bar]")
    ax[1].legend(fontsize=8)
    ax[2].plot(m.t, m.speed_in_rad_s, lw=1, label="input")
    ax[2].plot(m.t, m.speed_out_rad_s, lw=1, label="output")
    ax[2].set_ylabel("speed [rad/s]")
    ax[2].legend(fontsize=8)
    if tr is not None:
        ax[3].plot(tr.t, tr.torque_nm, lw=1)
        for a in ax:
            if np.isfinite(tr.contact_time_s):
                a.axvline(tr.contact_time_s, color="k", ls=":", lw=0.8)
    ax[3].set_ylabel("torque [N m]")
    ax[3].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_iterations(engagements: Sequence[tuple[str, Engagement]], path: str | Path,
                    title: str = "") -> Path:
    """Pressure, slip and torque of several engagements side by side (core paper Fig. 5)."""
    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    for label, e in engagements:
        tr = e.truth
        ax[0].plot(e.measurement.t, e.measurement.pressure_bar, lw=1, label=label)
        ax[1].plot(tr.t, tr.slip, lw=1, label=label)
        ax[2].plot(tr.t, tr.torque_nm, lw=1, label=label)
    for a, yl in zip(ax, ("pressure [bar]", "slip [-]", "torque [N m]"), strict=True):
        a.set_xlabel("time [s]")
        a.set_ylabel(yl)
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
