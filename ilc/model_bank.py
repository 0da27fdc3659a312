"""The high level's three models: their estimators, and what is derived from them.

A :class:`ModelBank` holds the filling-phase pressure, slip-phase pressure and slip models
(core paper section IV), re-estimates them from one engagement's phase-segmented batch, and
derives what the controller needs: the slip model (from a slip-rate model with the
:class:`~ilc.config.SlipIntegrator` extension), the kiss point and the slip's sensitivity to
p1. All state lives in the instance, so a second clutch is a second bank.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from identification import BatchRecursiveOE, OutputErrorModel
from identification.segments import split_engagement
from ilc.config import ControllerConfig, DrivelineCheck, UpdateGate
from ilc.lowlevel import ModelSet

log = logging.getLogger("ilc")

PHASES = ("filling_pressure", "slip_pressure", "slip")


def integrate_slip_rate(rate: OutputErrorModel, leak: float = 0.9999) -> OutputErrorModel:
    """The slip model of a slip-rate model: ``s(k) = leak s(k-1) + rate(k)``.

    ``rate`` maps the command to the change of slip per sample (``F'(q) ds = B(q)(u - u0)``);
    the slip model is ``F'(q)(1 - leak q^-1)(s - 1) = B(q)(u - u0)``: one order higher, the
    same numerator, delay and input offset (the kiss point). Just below 1 the slip drifts
    towards 1 (no torque) by ``1 - leak`` of the difference per sample.
    """
    if not 0.0 < leak <= 1.0:
        raise ValueError(f"leak must be in (0, 1], got {leak!r}")
    f = np.convolve(np.concatenate([[1.0], rate.f]), [1.0, -leak])[1:]
    return OutputErrorModel(rate.b, f, rate.nk, sample_time_s=rate.sample_time_s,
                            u_offset=rate.u_offset, y_offset=1.0)


class ModelBank:
    """The three models of one clutch and their estimators.

    Parameters
    ----------
    config : ControllerConfig
        Command kind, model orders and the model-structure extensions (``valve_dead_zone``,
        ``slip_integrator``, ``pressure_poles``).

    Attributes
    ----------
    filling_pressure, slip_pressure, slip : BatchRecursiveOE
        The estimators; ``slip`` identifies the slip rate with the slip integrator.
    driveline : BatchRecursiveOE or None
        The slip-rate model of the :class:`~ilc.config.DrivelineCheck` (None: off), fitted
        to the slip model's segments; it only watches (:meth:`driveline_mode`).
    """

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.filling_pressure, self.slip_pressure, self.slip = (
            self.new_estimator(name) for name in PHASES)
        self._cache: tuple[tuple, ModelSet | None] = ((), None)
        self.version = 0
        """Counts updates and restores: equal versions mean equal estimator states."""
        self.refused = dict.fromkeys(PHASES, 0)
        """Updates refused per model (by the estimator or the update gate, or an error)."""
        self.mismatch = dict.fromkeys(PHASES, 0)
        """Engagements in a row in which the update gate refused a model whose current
        model fitted the batch below the gate's floor too (:class:`~ilc.config.UpdateGate`,
        ``restart_after``)."""
        self.reidentified = dict.fromkeys(PHASES, 0)
        """Models re-identified from one engagement alone, per model."""
        check = config.driveline_check
        self.driveline: BatchRecursiveOE | None = (
            None if check is None else self._driveline_estimator(check))

    def _driveline_estimator(self, check: DrivelineCheck) -> BatchRecursiveOE:
        est = self.config.estimation
        return BatchRecursiveOE(check.nb, check.n_poles, est.nk, offset="input",
                                stability_radius=0.999, sample_time_s=self.config.sample_time_s,
                                forgetting=est.forgetting, passes=est.passes)

    def new_estimator(self, name: str) -> BatchRecursiveOE:
        """A fresh estimator of model ``name`` (one of :data:`PHASES`), with no memory.

        A pressure command: the inner loop makes p follow the command at DC (no offset); a
        current command: the pressure models start at the valve's dead zone (if known). The
        slip estimates its kiss point (an input offset), as a slip-rate model with the
        :class:`~ilc.config.SlipIntegrator`.
        """
        config = self.config
        est = config.estimation
        common = dict(sample_time_s=config.sample_time_s, forgetting=est.forgetting,
                      passes=est.passes)
        if name in ("filling_pressure", "slip_pressure"):
            u0 = 0.0
            if config.command_kind == "current" and config.valve_dead_zone is not None:
                u0 = config.valve_dead_zone.current_a
            radius = 0.999 if config.pressure_poles is None else config.pressure_poles.radius
            return BatchRecursiveOE(est.nb, est.nf, est.nk, offset="fixed", u_offset=u0,
                                    stability_radius=radius, **common)
        if name != "slip":
            raise ValueError(f"unknown model {name!r}; expected one of {', '.join(PHASES)}")
        si = config.slip_integrator
        if si is not None:
            return BatchRecursiveOE(si.nb, est.nf - 1, est.nk, offset="input",
                                    stability_radius=0.999, **common)
        return BatchRecursiveOE(est.nb, est.nf, est.nk, offset="input", y_offset=1.0,
                                stability_radius=0.999, **common)

    # -- the models ---------------------------------------------------------------------------
    def estimators(self) -> tuple[BatchRecursiveOE, BatchRecursiveOE, BatchRecursiveOE]:
        """The three estimators, in :data:`PHASES` order."""
        return (self.filling_pressure, self.slip_pressure, self.slip)

    @property
    def models(self) -> ModelSet | None:
        """The three current models for the LP (None before the first estimate)."""
        raw = tuple(e.model for e in self.estimators())
        if any(m is None for m in raw):
            return None
        key, models = self._cache
        if len(key) != 3 or any(a is not b for a, b in zip(key, raw, strict=True)):
            slip = raw[2]
            if self.config.slip_integrator is not None:
                slip = integrate_slip_rate(slip, self.config.slip_integrator.leak)
            models = ModelSet(raw[0], raw[1], slip)
            self._cache = (raw, models)
        return models

    def state_dict(self) -> dict:
        """The estimators' states (the three models', and the driveline check's where it is
        on), JSON-safe (:meth:`load_state_dict` restores them exactly); also what the
        controller reverts to."""
        out = {"version": self.version, "refused": dict(self.refused),
               "mismatch": dict(self.mismatch), "reidentified": dict(self.reidentified),
               "estimators": [e.state_dict() for e in self.estimators()]}
        if self.driveline is not None:
            out["driveline"] = self.driveline.state_dict()
        return out

    def load_state_dict(self, state: dict) -> None:
        """Go back to a :meth:`state_dict` (the report histories start anew)."""
        try:
            ests = [BatchRecursiveOE.from_state_dict(d) for d in state["estimators"]]
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a model-bank state: {exc}") from None
        if len(ests) != 3:
            raise ValueError(f"a model-bank state holds 3 estimators, got {len(ests)}")
        for new, old, name in zip(ests, self.estimators(), PHASES, strict=True):
            if (new.nb, new.nf, new.nk) != (old.nb, old.nf, old.nk):
                raise ValueError(f"the {name} estimator of the state has orders "
                                 f"{(new.nb, new.nf, new.nk)}, this bank "
                                 f"{(old.nb, old.nf, old.nk)}")
        drive = None
        check = self.config.driveline_check
        if check is not None:  # a state without one (older, or the check was off): afresh
            drive = self._driveline_estimator(check)
            if state.get("driveline") is not None:
                try:
                    drive = BatchRecursiveOE.from_state_dict(state["driveline"])
                except (KeyError, TypeError) as exc:
                    raise ValueError(f"not a model-bank state: {exc}") from None
                if (drive.nb, drive.nf) != (check.nb, check.n_poles):
                    raise ValueError(f"the driveline estimator of the state has orders "
                                     f"{(drive.nb, drive.nf)}, this bank "
                                     f"{(check.nb, check.n_poles)}")
        self.filling_pressure, self.slip_pressure, self.slip = ests
        self.driveline = drive
        self.version = int(state.get("version", self.version)) + 1
        for counts, key in ((self.refused, "refused"), (self.mismatch, "mismatch"),
                            (self.reidentified, "reidentified")):
            counts.update({k: int(v) for k, v in state.get(key, {}).items() if k in counts})

    def _reidentify(self, name: str, u: np.ndarray, y: np.ndarray, kwargs: dict,
                    gate: UpdateGate) -> str | None:
        """Model ``name`` re-identified from this batch alone (a fresh estimator), where its
        fit reaches ``gate.restart_fit_pct`` and the gate's floor; the outcome for the
        update report (None: not taken, the current model stays)."""
        n = self.mismatch[name]
        need = max(gate.restart_fit_pct, gate.min_fit_pct)
        fresh = self.new_estimator(name)
        try:
            fresh.update(u, y, **kwargs)
        except ValueError as exc:
            log.warning("%s model: re-identification from this engagement failed (%s)",
                        name, exc)
            return None
        rep = fresh.last_report
        if not (rep.accepted and fresh.model is not None and rep.fit_after_pct >= need):
            log.warning("%s model: re-identified from this engagement alone it fits %.1f %%, "
                        "below the %.1f %% that would replace its memory; the current model "
                        "stays", name, rep.fit_after_pct, need)
            return None
        setattr(self, name, fresh)
        self.mismatch[name] = 0
        self.reidentified[name] += 1
        log.warning("%s model re-identified from this engagement alone (fit %.1f %%): the "
                    "current model fitted the last %d engagements below the gate's %.1f %% "
                    "and so did its updates (the plant changed?)", name, rep.fit_after_pct,
                    n, gate.min_fit_pct)
        return (f"re-identified: fit {rep.fit_after_pct:.1f} % from this engagement alone "
                f"(the model fitted {n} engagements in a row below the gate's floor)")

    # -- derived quantities ---------------------------------------------------------------
    def kiss_point_bar(self) -> float:
        """The kiss point (pressure at which the plates start to transmit torque), bar.

        The slip model's input offset; for a current command converted to bar through the
        filling-pressure model. NaN without models.
        """
        slip = self.slip.model
        if slip is None:
            return math.nan
        u0 = float(slip.u_offset)
        if self.config.command_kind == "pressure":
            return u0
        fill = self.filling_pressure.model
        if fill is None:
            return math.nan
        return float(fill.y_offset + fill.dc_gain * (u0 - fill.u_offset))

    def p1_sensitivity_per_bar(self, n_contact: int | None = None) -> float:
        """Fall of the slip at K1* per bar of p1 the slip model predicts, 1/bar.

        Over the N samples (``n_contact``, default the LP's) from contact to K1* the
        pressure ramps linearly to p1, so a bar more of p1 adds half a bar on average; the
        slip-rate gain turns that into slip. For a current command the filling model's DC
        gain converts units. NaN without a model or without the slip integrator (a generic
        slip model has no rate gain).
        """
        slip = self.slip.model
        if slip is None or self.config.slip_integrator is None:
            return math.nan
        gain = -float(slip.dc_gain)  # slip fall per sample per command unit
        if self.config.command_kind == "current":
            fill = self.filling_pressure.model
            bar_per_unit = float(fill.dc_gain) if fill is not None else math.nan
            gain = gain / bar_per_unit if bar_per_unit > 0 else math.nan
        n = self.config.lp.n_contact if n_contact is None else int(n_contact)
        return gain * n / 2.0

    # -- learning -------------------------------------------------------------------------
    def update(self, u: np.ndarray, p: np.ndarray, s: np.ndarray, switch: int
               ) -> dict[str, str]:
        """Re-estimate the three models on one engagement's segments.

        Parameters
        ----------
        u, p, s : ndarray
            Command, measured pressure (bar) and slip on the models' time base.
        switch : int
            Sample of the phase switch (K1*, or where the slip phase really began).

        Returns
        -------
        dict
            Per model, what happened (``accepted``, ``kept`` or ``refused`` and why).
        """
        self.version += 1
        est = self.config.estimation
        n = u.size
        n_past = max(est.nf, est.nb + est.nk - 1)
        if not n_past <= switch < n - 5:
            return {"all": f"refused: switch index {switch} outside the record"}
        # the segments end at lock-up: a stuck clutch is outside the slip model
        try:
            seg = split_engagement(u, p, s, switch_index=switch, nb=est.nb, nf=est.nf,
                                   nk=est.nk, lockup_margin=0)
        except ValueError as exc:  # e.g. a slip locked within two samples of the switch
            return {"all": f"refused: no slip phase to learn from ({exc})"}
        out = {}
        for name, estimator in zip(PHASES, self.estimators(), strict=True):
            sg = getattr(seg, name)
            y, kwargs = sg.y, sg.update_kwargs()
            if name == "slip" and self.config.slip_integrator is not None:
                # the estimator sees the slip rate (per sample)
                past = np.atleast_1d(np.asarray(sg.y_past, dtype=float))
                y = np.diff(np.concatenate([past[-1:], sg.y]))
                kwargs["y_past"] = np.diff(past) if past.size > 1 else 0.0
                n_u = estimator.nb + estimator.nk - 1
                up = np.atleast_1d(np.asarray(kwargs["u_past"], dtype=float))
                kwargs["u_past"] = up[up.size - n_u:] if n_u > 0 else None
            gate = self.config.update_gate
            before = estimator.snapshot() if gate is not None else None
            try:
                estimator.update(sg.u, y, **kwargs)
            except ValueError as exc:
                log.warning("%s model not updated: %s", name, exc)
                out[name] = f"refused: {exc}"
                self.refused[name] += 1
                continue
            rep = estimator.last_report
            if rep.accepted and gate is not None and not rep.fit_after_pct >= gate.min_fit_pct:
                estimator.restore(before)
                self.refused[name] += 1
                log.warning("%s model update refused: fitted to this engagement it fits "
                            "%.1f %%, below the gate's %.1f %% (refusal %d)", name,
                            rep.fit_after_pct, gate.min_fit_pct, self.refused[name])
                out[name] = (f"refused: fit {rep.fit_after_pct:.1f} % below the gate's "
                             f"{gate.min_fit_pct:.1f} %")
                # the current model fits the batch below the floor too: it no longer
                # describes the plant, or the batch is faulty; in a row, the plant changed
                both = not rep.fit_before_pct >= gate.min_fit_pct
                self.mismatch[name] = self.mismatch[name] + 1 if both else 0
                if gate.restart_after is not None and self.mismatch[name] >= gate.restart_after:
                    out[name] = self._reidentify(name, sg.u, y, kwargs, gate) or out[name]
                continue
            self.mismatch[name] = 0
            if not rep.accepted:
                self.refused[name] += 1
            out[name] = (f"{'accepted' if rep.accepted else 'kept'}: fit "
                         f"{rep.fit_before_pct:.1f} -> {rep.fit_after_pct:.1f} % "
                         f"({rep.reason})")
        if self.driveline is not None:
            self._update_driveline(u, p, s, switch)
        return out

    def _update_driveline(self, u: np.ndarray, p: np.ndarray, s: np.ndarray, switch: int
                          ) -> None:
        """The :class:`~ilc.config.DrivelineCheck` model on this engagement's slip segment
        (the slip rate, as the slip model's estimator sees it), kept only where it fits its
        own batch at the update gate's floor (0 % without a gate)."""
        check, est, drive = self.config.driveline_check, self.config.estimation, self.driveline
        try:
            sg = split_engagement(u, p, s, switch_index=switch, nb=max(est.nb, check.nb),
                                  nf=check.n_poles + 1, nk=est.nk, lockup_margin=0).slip
            past = np.atleast_1d(np.asarray(sg.y_past, dtype=float))
            rate = np.diff(np.concatenate([past[-1:], sg.y]))
            n_u = drive.nb + drive.nk - 1
            up = np.atleast_1d(np.asarray(sg.u_past, dtype=float))
            before = drive.snapshot()
            drive.update(sg.u, rate, y_past=np.diff(past),
                         u_past=up[up.size - n_u:] if n_u > 0 else None)
        except ValueError as exc:
            log.info("driveline check not updated: %s", exc)
            return
        rep = drive.last_report
        gate = self.config.update_gate
        floor = gate.min_fit_pct if gate is not None else 0.0
        if rep.accepted and not rep.fit_after_pct >= floor:
            drive.restore(before)

    def driveline_mode(self) -> tuple[float, float] | None:
        """The driveline mode the :class:`~ilc.config.DrivelineCheck` model shows in the
        measured slip: ``(frequency_hz, damping_ratio)`` of its least damped pole pair where
        that is damped below the check's limit within its band, else None (also with the
        check off or before its first fit). The frequency is the mode's with the clutch
        slipping (hub and load against the shaft), from the z-plane pole ``z = exp(s Ts)``."""
        check, drive = self.config.driveline_check, self.driveline
        if check is None or drive is None or drive.model is None:
            return None
        poles = np.roots(np.concatenate([[1.0], drive.model.f]))
        ts = self.config.sample_time_s
        best = None
        for z in poles[(poles.imag > 1e-9) & (np.abs(poles) > 0)]:
            sc = np.log(z) / ts
            wn = abs(sc)
            zeta, f_hz = -sc.real / wn, wn / (2.0 * math.pi)
            if zeta < check.max_damping_ratio and check.band_hz[0] <= f_hz <= check.band_hz[1] \
                    and (best is None or zeta < best[1]):
                best = (float(f_hz), float(zeta))
        return best
