"""A campaign's models and configuration in open files: models.json, results.mat, config.toml.

* ``models.json`` (:func:`models_document`): per engagement the three models after it
  (:meth:`identification.OutputErrorModel.to_dict`: ``b``, ``f``, ``nk``, ``sample_time_s``,
  ``u_offset``, ``y_offset``) with their fit on that engagement and their validation fit on
  the next one (:mod:`experiments.validation`), gamma, 1/gamma and p1, and the residual
  analysis of the last models on the last engagement.
* ``results.mat`` (:func:`save_results_mat`, ``scipy.io.savemat``): one MATLAB struct per
  engagement, ``it00`` .. ``itNN``, with the command, the measurements, the LP's
  predictions, the three models as :meth:`~identification.OutputErrorModel.to_matlab`
  gives them (for ``idpoly`` and ``tf``) and the validation simulations; and ``info``.
* ``config.toml`` (:func:`config_toml`): the resolved configuration of the campaign, which
  ``clutch-ilc campaign --config DIR/config.toml --out OTHER`` runs again to the same
  numbers.

Also the provenance of the result files: :func:`package_version`, :func:`git_commit` and
:func:`platform_info`.
"""

from __future__ import annotations

import functools
import importlib.metadata
import json
import math
import re
import subprocess
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from experiments.results import _atomic_write, save_json
from experiments.validation import (
    MODEL_NAMES,
    CampaignValidation,
    SegmentFit,
    record_models,
    residual_summary,
)
from identification import OutputErrorModel
from plant.interface import Truth

MODELS_KIND = "clutch-ilc campaign models"
MODELS_FORMAT = 1
"""Version of the ``models.json`` layout."""


# ---- provenance ---------------------------------------------------------------------------
def package_version() -> str | None:
    """The installed version of clutch-ilc (``importlib.metadata``), None if not installed."""
    try:
        return importlib.metadata.version("clutch-ilc")
    except importlib.metadata.PackageNotFoundError:
        return None


PLATFORM_PACKAGES = ("numpy", "scipy", "highspy", "numba", "cvxpy")
"""The packages whose versions :func:`platform_info` records."""


@functools.lru_cache(maxsize=1)
def platform_info() -> dict[str, Any]:
    """Where the numbers were made: Python, the CPU and the numerical packages' versions.

    A campaign's figures depend on the last bits of the floating point, which differ between
    CPUs (numpy picks SIMD code paths at run time) and package versions, and the closed loop
    amplifies them where the learning is marginal (docs/design-notes.md, "A second platform,
    a second golden set"), so a result file says what it was computed on. Keys: ``python``,
    ``machine`` (``platform.machine()``), ``cpu`` (the CPU's model name where the system
    tells it, else ``platform.processor()``), ``simd`` (the vector extensions numpy found:
    AVX-512F, AVX2, FMA3, NEON..., empty where it does not say) and ``packages`` (name ->
    version, None where not installed).
    """
    import platform

    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats
    except ImportError:  # pragma: no cover - another numpy layout
        feats = {}
    simd = [f for f in ("AVX512F", "AVX2", "FMA3", "AVX", "SSE42", "NEON", "ASIMD", "SVE")
            if feats.get(f)]
    packages: dict[str, str | None] = {}
    for name in PLATFORM_PACKAGES:
        try:
            packages[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            packages[name] = None
    return {"python": platform.python_version(), "machine": platform.machine(), "cpu": cpu,
            "simd": simd, "packages": packages}


@functools.lru_cache(maxsize=1)
def git_commit() -> str | None:
    """``git rev-parse HEAD`` in the package's directory, with ``-dirty`` appended when
    tracked files differ from it (the figures then come from code no commit holds); None
    without git or a repository."""
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here,
                           capture_output=True, text=True, timeout=10, check=False)
        sha = r.stdout.strip()
        if r.returncode != 0 or not re.fullmatch(r"[0-9a-f]{40}", sha):
            return None
        d = subprocess.run(["git", "diff", "--quiet", "HEAD", "--"], cwd=here,
                           capture_output=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return sha + "-dirty" if d.returncode == 1 else sha


def command_unit(config: Any) -> str:
    """Unit of the command: ``"bar"`` (pressure command) or ``"A"`` (valve current)."""
    return "bar" if config.command_kind == "pressure" else "A"


def command_sent(state: Any) -> str:
    """What the bench received: ``"current"`` where a pressure plan reached the valve through
    its open-loop hysteresis compensation (``--inner-loop none``), else the controller's
    command kind."""
    return state.meta.get("command_sent", state.controller.config.command_kind)


def compensated(state: Any) -> bool:
    """Whether the controller planned a pressure that the bench sent as a valve current."""
    return command_sent(state) == "current" and state.controller.config.command_kind == "pressure"


def inverse_gamma_unit(config: Any) -> str:
    """Unit of 1/gamma: bar for a pressure-driven piston model or a pressure command, else A.

    The piston model's input is the pressure with the ``pressure_piston`` extension
    (``lp.piston_input == "pressure"``), else the command.
    """
    if config.lp.piston_input == "pressure" or config.command_kind == "pressure":
        return "bar"
    return "A"


# ---- the per-engagement record (the campaign's hook) --------------------------------------
def _finite_or_none(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def iteration_record(iteration: int, controller: Any, plan: Any, report: Any) -> dict:
    """What a campaign keeps of one engagement's learning: JSON-safe, for ``CampaignState``.

    Called after ``controller.learn(plan, measurement)`` (or ``initialise``).

    Parameters
    ----------
    iteration : int
        0 for the feed-forward engagement, 1..N for the optimised ones.
    controller : ilc.LearningController
        The controller after learning.
    plan : ilc.controller.Plan
        The plan that was engaged.
    report : ilc.controller.LearnReport
        What ``learn`` returned.

    Returns
    -------
    dict
        ``iteration``, ``gamma``, ``p1_bar`` (bar), ``k1`` (samples; None for feed-forward),
        ``lp_samples`` (leading command samples that are the LP's; None for feed-forward),
        ``t_start_s`` (the detected contact, s), ``switch_index`` (the phase switch the
        estimators used, samples; None where there was none), ``updates`` (per model what
        the update did), ``models`` (``{name: model.to_dict()}`` of the three models the LP
        plans the next engagement with; None before the first estimate) and
        ``slip_rate_model`` (the estimated slip-rate model the slip model integrates, or
        None).
    """
    ms = controller.models
    models = None if ms is None else {n: m.to_dict() for n, m in zip(MODEL_NAMES, ms,
                                                                     strict=True)}
    rate = controller.bank.slip.model if controller.config.slip_integrator is not None \
        else None
    k1 = None if plan.k1 is None else int(plan.k1)
    t_start = _finite_or_none(report.t_start_s)
    switch = controller._switch_index(k1, math.nan if t_start is None else t_start)
    return {
        "iteration": int(iteration), "gamma": float(report.gamma),
        "p1_bar": float(report.p1_bar), "k1": k1,
        "lp_samples": int(plan.lp_samples) if plan.used is not None else None,
        "t_start_s": t_start, "switch_index": switch if isinstance(switch, int) else None,
        "updates": {str(k): str(v) for k, v in report.model_updates.items()},
        "models": models, "slip_rate_model": None if rate is None else rate.to_dict(),
    }


# ---- models.json --------------------------------------------------------------------------
def _fit_entry(fit: SegmentFit | None) -> dict[str, Any]:
    return {"fit_pct": None if fit is None else _finite_or_none(fit.fit_pct),
            "segment": None if fit is None else [fit.start, fit.stop]}


def models_document(state: Any, v: CampaignValidation) -> dict[str, Any]:
    """The content of ``models.json``.

    Returns
    -------
    dict
        ``kind``, ``format`` (1), ``clutch_ilc_version``, ``git_commit``, ``command_kind``,
        ``command_unit`` (the models' input), ``command_sent`` (what the bench received:
        ``"current"`` where the plan went through the valve's open-loop hysteresis
        compensation, which is then ``valve_compensator``: its ``name`` and the valve test's
        ``characterisation`` summary, the pressure model's input nonlinearity),
        ``inverse_gamma_unit``, ``sample_time_s``, ``conventions`` (the
        model equation and the meaning of the fits, as text), ``iterations`` (one entry per
        engagement: ``iteration``, ``engagement`` ("feed-forward" or "optimised"),
        ``gamma``, ``inverse_gamma``, ``p1_bar``, ``k1``, ``lp_samples``, ``switch_index``,
        ``updates``, ``models`` = ``{name: {"model": to_dict(), "fit_pct",
        "validation_fit_pct", "segment", "validation_segment"}}``, ``slip_rate_model``) and
        ``residual_analysis``.
    """
    cfg = state.controller.config
    entries = []
    for rec in state.models:
        i = int(rec["iteration"])
        models = None
        if rec.get("models"):
            models = {}
            for name in MODEL_NAMES:
                fit = v.fits.get(i, {}).get(name)
                nxt = v.validations.get(i + 1, {}).get(name)
                models[name] = {
                    "model": rec["models"][name], **_fit_entry(fit),
                    "validation_fit_pct": None if nxt is None
                    else _finite_or_none(nxt.fit_pct),
                    "validation_segment": None if nxt is None else [nxt.start, nxt.stop],
                }
        entries.append({
            "iteration": i, "engagement": "feed-forward" if i == 0 else "optimised",
            "gamma": rec["gamma"], "inverse_gamma": 1.0 / rec["gamma"],
            "p1_bar": rec["p1_bar"], "k1": rec.get("k1"), "lp_samples": rec.get("lp_samples"),
            "switch_index": rec.get("switch_index"), "updates": rec.get("updates"),
            "models": models, "slip_rate_model": rec.get("slip_rate_model"),
        })
    unit = command_unit(cfg)
    extra = {}
    if state.meta.get("valve_compensator") is not None:
        extra["valve_compensator"] = state.meta["valve_compensator"]
    return {
        "kind": MODELS_KIND, "format": MODELS_FORMAT, "clutch_ilc_version": package_version(),
        "git_commit": git_commit(), "command_kind": cfg.command_kind, "command_unit": unit,
        "command_sent": command_sent(state), **extra,
        "inverse_gamma_unit": inverse_gamma_unit(cfg), "sample_time_s": cfg.sample_time_s,
        "conventions": {
            "iterations": "iteration 0 is the feed-forward engagement, 1..N the optimised "
                          "ones; the models of iteration i are those after learning from "
                          "engagement i, which plan engagement i + 1",
            "model": "output error, deviations from the operating point: F(q) (y(k) - "
                     "y_offset) = B(q) (u(k - nk) - u_offset), B = b[0] + b[1] q^-1 + ..., "
                     "F = 1 + f[0] q^-1 + ...; u the command in " + unit + ", y the "
                     "pressure in bar (pressure models) or the normalised slip (slip model)",
            "segment": "[start, stop) in samples of sample_time_s from the first command "
                       "sample: filling_pressure before the phase switch, slip_pressure and "
                       "slip from the switch to lock-up",
            "fit_pct": "NRMSE fit (100 (1 - |y - yhat| / |y - mean y|)) of the free-run "
                       "simulation on this engagement, the data the model was estimated "
                       "from (in-sample)",
            "validation_fit_pct": "the same on the next engagement, which the model had "
                                  "not seen (out-of-sample); null for the last",
        },
        "iterations": entries,
        "residual_analysis": residual_summary(v),
    }


def save_models_json(path: str | Path, state: Any, v: CampaignValidation) -> None:
    """Write ``models.json`` (:func:`models_document`), atomically; NaN as null."""
    save_json(path, models_document(state, v))


# ---- results.mat --------------------------------------------------------------------------
def _row_vector(a: Any) -> np.ndarray:
    return np.asarray(a, dtype=float).reshape(1, -1)


def _matlab_model(m: OutputErrorModel) -> dict[str, Any]:
    d = m.to_matlab()
    for k in ("B", "F", "num", "den"):  # polynomials as rows (idpoly, tf, filter)
        d[k] = _row_vector(d[k])
    return d


def _matlab_fit(fit: SegmentFit) -> dict[str, Any]:
    return {"start": float(fit.start), "stop": float(fit.stop), "u": fit.u, "y": fit.y,
            "y_pred": fit.y_pred, "x0": np.asarray(fit.x0, dtype=float),
            "fit_pct": float(fit.fit_pct)}


def _nan(v: Any) -> float:
    f = _finite_or_none(v)
    return math.nan if f is None else f


def results_mat_content(state: Any, v: CampaignValidation) -> dict[str, Any]:
    """The variables of ``results.mat``: ``info`` and one struct per engagement.

    Returns
    -------
    dict
        ``info`` (``clutch_ilc_version``, ``git_commit``, ``command_kind``,
        ``command_unit``, ``inverse_gamma_unit``, ``sample_time_s``, ``iterations`` (N),
        ``engagements`` (N + 1), ``notes``) and ``itNN`` per engagement with ``iteration``,
        ``engagement``, ``gamma``, ``inverse_gamma``, ``p1_bar``, ``k1``, ``lp_samples``,
        ``switch_index`` (NaN where there is none), ``command`` (as sent, one value per
        ``sample_time_s``), ``command_sample_time_s``, ``measured`` (the sensor signals at
        their own rate: ``t``, ``current_a``, ``pressure_bar``, ``speed_in_rad_s``,
        ``speed_out_rad_s``, ``temperature_c``), ``truth`` (the simulator's, where there is
        one), ``lp`` (the LP's prediction of this engagement: ``predicted_pressure_bar``,
        ``predicted_slip``, ``predicted_position``; optimised engagements), ``models``
        (``filling_pressure``, ``slip_pressure``, ``slip``, and ``slip_rate`` where the slip
        integrates it: :meth:`~identification.OutputErrorModel.to_matlab`, the models after
        this engagement) and ``validation`` (the previous engagement's models simulated on
        this one's segments: ``start``, ``stop``, ``u``, ``y``, ``y_pred``, ``x0``,
        ``fit_pct``; optimised engagements). Signals are columns, polynomials rows; indices
        0-based.
    """
    cfg = state.controller.config
    tr = state.traces
    records = {int(r["iteration"]): r for r in state.models}
    out: dict[str, Any] = {"info": {
        "clutch_ilc_version": package_version() or "unknown",
        "git_commit": git_commit() or "none", "command_kind": cfg.command_kind,
        "command_unit": command_unit(cfg), "inverse_gamma_unit": inverse_gamma_unit(cfg),
        "command_sent": command_sent(state),
        "command_sent_unit": "A" if command_sent(state) == "current" else command_unit(cfg),
        "sample_time_s": cfg.sample_time_s, "iterations": float(state.done),
        "engagements": float(len(state.rows)),
        "notes": "itNN: engagement NN (it00 the feed-forward one). models: after learning "
                 "from it, in idpoly/tf form, deviations from u_offset/y_offset. validation: "
                 "the models of it(NN-1) simulated on this engagement: y_pred = y_offset + "
                 "filter(num, den, u - u_offset, x0). Indices 0-based.",
    }}
    for row in state.rows:
        i = int(row["iteration"])
        p = f"it{i:02d}_"
        rec = records.get(i, {})
        s: dict[str, Any] = {
            "iteration": float(i), "engagement": "feed-forward" if i == 0 else "optimised",
            "gamma": _nan(row["gamma"]), "inverse_gamma": 1.0 / _nan(row["gamma"]),
            "p1_bar": _nan(row["p1_bar"]), "k1": _nan(row.get("k1")),
            "lp_samples": _nan(rec.get("lp_samples")),
            "switch_index": _nan(rec.get("switch_index")),
        }
        if p + "command" in tr:
            s["command"] = np.asarray(tr[p + "command"], dtype=float)
            s["command_sample_time_s"] = float(tr[p + "command_sample_time_s"])
        if p + "planned_command" in tr:
            s["planned_command"] = np.asarray(tr[p + "planned_command"], dtype=float)
        s["measured"] = {k[len(p) + 9:]: np.asarray(a) for k, a in tr.items()
                         if k.startswith(p + "measured_")}
        truth = {f.name: np.asarray(tr[p + "true_" + f.name]) for f in fields(Truth)
                 if p + "true_" + f.name in tr}
        if truth:
            s["truth"] = truth
        lp = {k[len(p):]: np.asarray(tr[k], dtype=float) for k in
              (p + "predicted_pressure_bar", p + "predicted_slip", p + "predicted_position")
              if k in tr}
        if lp:
            s["lp"] = lp
        models = record_models(rec)
        if models is not None:
            s["models"] = {n: {**_matlab_model(m), **_fit_numbers(v, i, n)}
                           for n, m in models.items()}
            if rec.get("slip_rate_model"):
                s["models"]["slip_rate"] = _matlab_model(
                    OutputErrorModel.from_dict(rec["slip_rate_model"]))
        if v.validations.get(i):
            s["validation"] = {n: _matlab_fit(f) for n, f in v.validations[i].items()}
        out[f"it{i:02d}"] = s
    return out


def _fit_numbers(v: CampaignValidation, i: int, name: str) -> dict[str, float]:
    fit = v.fits.get(i, {}).get(name)
    nxt = v.validations.get(i + 1, {}).get(name)
    return {"fit_pct": math.nan if fit is None else float(fit.fit_pct),
            "validation_fit_pct": math.nan if nxt is None else float(nxt.fit_pct)}


def save_results_mat(path: str | Path, state: Any, v: CampaignValidation) -> None:
    """Write ``results.mat`` (:func:`results_mat_content`) with ``scipy.io.savemat``.

    Version 5 MAT-file, compressed; 1-D signals as columns. Read it in MATLAB with
    ``S = load('results.mat')`` and in Python with ``scipy.io.loadmat(path,
    squeeze_me=True, struct_as_record=False)``.
    """
    from scipy.io import savemat

    content = results_mat_content(state, v)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            savemat(fh, content, oned_as="column", do_compression=True)
    _atomic_write(Path(path), write)


# ---- config.toml --------------------------------------------------------------------------
def config_toml(state: Any) -> str:
    """The resolved configuration of a campaign as a campaign TOML file.

    ``[campaign]`` (``iterations``, and on the simulated bench ``seed`` and ``inner_loop``),
    ``[bench]`` (simulated bench only: its nearest ``preset``, the temperature, the inertia
    and every :class:`plant.BenchConfig` field that differs from the preset) and
    ``[controller]`` (every field, :func:`experiments.config.to_toml`).
    ``clutch-ilc campaign --config FILE --out DIR`` runs the same campaign again; explicit
    options override the file. A campaign on your own bench (``--bench``) keeps its bench on
    the command line: the file names it in a comment.
    """
    from experiments.config import to_toml
    from plant import BenchConfig

    m = state.meta
    commit = git_commit()
    head = [f"# clutch-ilc campaign configuration, resolved (clutch-ilc "
            f"{package_version() or 'unknown'}{f', commit {commit[:12]}' if commit else ''}).",
            "# Run it again: clutch-ilc campaign --config config.toml --out DIR",
            "# (options given on the command line override this file)."]
    campaign = [f"iterations = {int(state.iterations)}"]
    bench = None
    if m.get("bench") == "user":
        args = " ".join(f"--bench-arg {k}={_arg(v)}" for k, v in
                        (m.get("bench_args") or {}).items())
        head.append(f"# Your bench is not in this file: add --bench {m.get('bench_spec')}"
                    f"{' ' + args if args else ''}")
    else:
        campaign += [f"seed = {int(m.get('seed') or 0)}",
                     f"inner_loop = \"{m.get('inner_loop') or 'compound'}\""]
        cfg = m.get("bench_config")
        if isinstance(cfg, BenchConfig):
            bench = _bench_table(cfg)
    body = to_toml(state.controller.config, bench)
    return "\n".join([*head, "", "[campaign]", *campaign, "", body])


def _bench_table(cfg: Any) -> dict[str, Any]:
    """``cfg`` as a ``[bench]`` table: the nearest preset (fewest fields apart), then the
    temperature, the inertia and every field that differs from that preset. Read back it is
    ``cfg`` to the bit; with ``--bench-preset NAME`` on the command line it is that preset
    with the file's differences, so the option still applies."""
    from plant import bench_preset
    from plant.config import BENCH_PRESETS

    mine = cfg.to_dict()

    def differences(name: str) -> dict[str, Any]:
        base = bench_preset(name).to_dict()
        return {k: v for k, v in mine.items() if base[k] != v}  # NaN differs from all

    name = min(BENCH_PRESETS, key=lambda n: len(differences(n)))
    keep = ("temperature_c", "inertia_kgm2")
    return {"preset": name, **{k: mine[k] for k in keep},
            **{k: v for k, v in differences(name).items() if k not in keep}}


def _arg(v: Any) -> str:
    """A ``--bench-arg`` value that :func:`experiments.benches.parse_bench_value` reads back
    as ``v`` (a string that would read as something else quoted), quoted for a shell."""
    from experiments.benches import parse_bench_value

    if isinstance(v, str):
        text = v if parse_bench_value(v) == v else json.dumps(v)
    elif v is None:
        text = "null"
    elif isinstance(v, bool):
        text = "true" if v else "false"
    else:
        text = repr(v)
    return text if re.fullmatch(r"[\w./:+-]+", text) else "'" + text.replace("'", "'\\''") + "'"


def save_config_toml(path: str | Path, state: Any) -> None:
    """Write ``config.toml`` (:func:`config_toml`), atomically."""
    text = config_toml(state)
    _atomic_write(Path(path), lambda tmp: tmp.write_text(text))
