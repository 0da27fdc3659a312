"""Tests of BatchRecursiveOE checkpoints: state_dict / from_state_dict, snapshot / restore."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from identification import BatchRecursiveOE, EstimatorSnapshot, OutputErrorModel, UpdateReport

#: poles 0.9 and 0.7 +- 0.2j (as in test_identification), kiss-point-like input offset
TRUE = OutputErrorModel([0.05, 0.03, 0.01], [-2.3, 1.79, -0.477], 1, u_offset=0.3)


def batches(n_batches: int = 5, n: int = 300, seed: int = 0, constant_at: int | None = None):
    """Batches of TRUE with 5 % white output noise, each starting at rest."""
    rng = np.random.default_rng(seed)
    out = []
    for j in range(n_batches):
        if j == constant_at:
            u = np.full(n, 0.5)  # carries no information: the update is refused
        else:
            u = np.repeat(rng.uniform(0.0, 1.0, n), rng.integers(2, 10, n))[:n]
        y0 = TRUE.simulate(u)
        out.append((u, y0 + 0.05 * np.std(y0) * rng.standard_normal(n)))
    return out


CONFIGS = {
    "defaults, offset fixed": dict(kw=dict(u_offset=0.3), constant_at=None),
    "input offset estimated": dict(kw=dict(offset="input", forgetting=0.8, passes=30),
                                   constant_at=None),
    "initial model, output offset, refused batch": dict(
        kw=dict(offset="output", initial_model=TRUE.replace(b=1.2 * TRUE.b, y_offset=0.1),
                initial_covariance=[1e3] * 6 + [1e2], stability_radius=0.99,
                min_samples=20, tol=1e-12),
        constant_at=3),
}


def report_key(r: UpdateReport) -> tuple:
    """Every field of a report, NaN-aware (NaN != NaN), floats compared bit for bit."""
    out = []
    for name in UpdateReport.__dataclass_fields__:
        v = getattr(r, name)
        if isinstance(v, OutputErrorModel):
            out.append(json.dumps(v.to_dict()))
        elif isinstance(v, float):
            out.append("nan" if math.isnan(v) else v.hex())
        else:
            out.append(v)
    return tuple(out)


def through_json(d: dict) -> dict:
    return json.loads(json.dumps(d, allow_nan=False))


def assert_same_state(a: BatchRecursiveOE, b: BatchRecursiveOE) -> None:
    assert (a.model is None) == (b.model is None)
    if a.model is not None:
        assert np.array_equal(a.model.b, b.model.b) and np.array_equal(a.model.f, b.model.f)
        assert a.model == b.model
        assert np.array_equal(a._info, b._info)
    assert np.array_equal(a._info0, b._info0)
    assert (math.isnan(a.noise_variance) and math.isnan(b.noise_variance)) or (
        a.noise_variance == b.noise_variance)


@pytest.mark.parametrize("name", CONFIGS)
def test_restored_estimator_continues_bit_identically(name):
    cfg = CONFIGS[name]
    data = batches(constant_at=cfg["constant_at"])
    est = BatchRecursiveOE(3, 3, 1, **cfg["kw"])
    for u, y in data[:2]:
        est.update(u, y)
    d = through_json(est.state_dict())
    assert d["schema"] == 1
    twin = BatchRecursiveOE.from_state_dict(d)
    assert_same_state(est, twin)
    assert twin.history == [] and report_key(twin.last_report) == report_key(est.last_report)
    for u, y in data[2:]:
        m_a, m_b = est.update(u, y), twin.update(u, y)
        assert np.array_equal(m_a.b, m_b.b) and np.array_equal(m_a.f, m_b.f)
        assert m_a == m_b  # offsets too
        ra, rb = est.last_report, twin.last_report
        assert (ra.fit_before_pct, ra.fit_after_pct) == (rb.fit_before_pct, rb.fit_after_pct)
        assert report_key(ra) == report_key(rb)
        assert_same_state(est, twin)
    assert len(twin.history) == 3
    if cfg["constant_at"] is not None:
        assert not est.history[cfg["constant_at"]].accepted


def test_state_before_the_first_batch_round_trips():
    """No model yet: the first batch (least-squares starts, estimated offset) is the same."""
    data = batches(n_batches=3, seed=4)
    est = BatchRecursiveOE(3, 3, 1, offset="input")
    d = through_json(est.state_dict())
    assert d["model"] is None and d["information"] is None and d["last_report"] is None
    assert d["noise_variance"] is None
    twin = BatchRecursiveOE.from_state_dict(d)
    for u, y in data:
        assert est.update(u, y) == twin.update(u, y)
        assert report_key(est.last_report) == report_key(twin.last_report)


def test_state_dict_keeps_the_settings():
    est = BatchRecursiveOE(2, 1, 0, sample_time_s=0.005, forgetting=0.7, passes=7,
                           initial_covariance=[10.0, 20.0, 30.0], u_offset=0.13,
                           stability_radius=0.95, enable_adaptation=False, tol=1e-8,
                           min_samples=9)
    twin = BatchRecursiveOE.from_state_dict(through_json(est.state_dict()))
    for attr in ("nb", "nf", "nk", "sample_time_s", "forgetting", "passes", "offset",
                 "stability_radius", "enable_adaptation", "tol", "min_samples", "n_params"):
        assert getattr(twin, attr) == getattr(est, attr), attr
    assert np.array_equal(twin._info0, est._info0)
    assert twin._u0 == 0.13 and twin._offset_given == est._offset_given


# ---------------------------------------------------------------------------- snapshot
def test_snapshot_restore_reverts_exactly():
    data = batches(seed=2)
    est = BatchRecursiveOE(3, 3, 1, offset="input")
    ref = BatchRecursiveOE(3, 3, 1, offset="input")
    for u, y in data[:2]:
        est.update(u, y)
        ref.update(u, y)
    snap = est.snapshot()
    assert isinstance(snap, EstimatorSnapshot)
    report_at_snapshot = est.last_report
    for u, y in data[2:4]:  # two updates the controller will throw away
        est.update(u, y)
    assert est.model != ref.model
    est.restore(snap)
    assert est.last_report is report_at_snapshot and len(est.history) == 2
    assert_same_state(est, ref)
    for u, y in data[2:]:
        assert est.update(u, y) == ref.update(u, y)
        assert report_key(est.last_report) == report_key(ref.last_report)
    # the snapshot is not changed by later updates and can be restored again
    est.restore(snap)
    assert_same_state(est, BatchRecursiveOE.from_state_dict(
        _state_after(data[:2], offset="input")))
    with pytest.raises(ValueError):  # its information matrix is read-only
        snap.information[0, 0] = 1.0


def _state_after(data, **kw) -> dict:
    est = BatchRecursiveOE(3, 3, 1, **kw)
    for u, y in data:
        est.update(u, y)
    return est.state_dict()


def test_restore_refuses_a_snapshot_of_another_structure():
    snap = BatchRecursiveOE(3, 3, 1).snapshot()
    for other in (BatchRecursiveOE(2, 3, 1), BatchRecursiveOE(3, 3, 1, offset="input"),
                  BatchRecursiveOE(3, 3, 1, sample_time_s=0.01),
                  BatchRecursiveOE(3, 3, 1, u_offset=0.13)):  # another fixed offset
        with pytest.raises(ValueError, match="snapshot"):
            other.restore(snap)
    with pytest.raises(ValueError, match="EstimatorSnapshot"):
        BatchRecursiveOE(3, 3, 1).restore({"model": None})  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- validation
def _valid_state() -> dict:
    return through_json(_state_after(batches(n_batches=1, seed=3), offset="input"))


def _set(path: str, value):
    def mutate(d):
        keys = path.split(".")
        target = d
        for k in keys[:-1]:
            target = target[k]
        target[keys[-1]] = value
    return mutate


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.pop("information"), "missing key.*'information'"),
    (lambda d: d.pop("schema"), "missing key.*'schema'"),
    (lambda d: d.update(history=[]), "unknown key.*'history'"),
    (_set("schema", 2), "'schema'"),
    (_set("schema", True), "'schema'"),
    (_set("estimator", "RLS"), "'estimator'"),
    (_set("nb", 3.0), "'nb'"),
    (_set("nb", True), "'nb'"),
    (_set("nb", 2), r"'initial_information'.*shape \(6, 6\)"),
    (_set("forgetting", "0.9"), "'forgetting'"),
    (_set("forgetting", 1.5), "forgetting"),
    (_set("tol", float("nan")), "'tol'"),
    (_set("offset", "both"), "offset"),
    (_set("offset", 1), "'offset'"),
    (_set("enable_adaptation", 1), "'enable_adaptation'"),
    (_set("offset_given", None), "'offset_given'"),
    (_set("information", [[1.0, 0.0], [0.0, 1.0]]), r"'information'.*shape \(7, 7\)"),
    (_set("information", "eye"), "'information'"),
    (_set("initial_information", [[float("nan")] * 7] * 7), "'initial_information'.*NaN"),
    (_set("initial_information", (-np.eye(7)).tolist()), "'initial_information'.*positive"),
    (_set("information", None), "'model' and 'information'"),
    (_set("noise_variance", float("inf")), "'noise_variance'"),
    (_set("noise_variance", -1.0), "'noise_variance'"),
    (_set("noise_variance", "small"), "'noise_variance'"),
    (_set("model.b", [0.1, float("nan"), 0.2]), "'model'.*'b'"),
    (_set("model.nk", 2), "'model'.*nk=2"),
    (_set("model.sample_time_s", 0.5), "'model'.*sample_time_s"),
    (lambda d: d["model"].pop("f"), "'model'.*'f'"),
    (_set("last_report.passes", -1), "'last_report.passes'"),
    (_set("last_report.fit_after_pct", "high"), "'last_report.fit_after_pct'"),
    (_set("last_report.accepted", "yes"), "'last_report.accepted'"),
    (_set("last_report.reason", 3), "'last_report.reason'"),
    (lambda d: d["last_report"].pop("cost_after"), "'last_report'.*'cost_after'"),
    (_set("last_report", [1, 2]), "'last_report'"),
    # JSON integers beyond a float (400 digits): OverflowError and TypeError before
    (_set("noise_variance", 10**400), "'noise_variance'"),
    (_set("information", [[10**400] * 7] * 7), "'information'"),
    (_set("model.b", [10**400]), "'model'.*'b'.*401 characters"),
    (_set("model.nk", 10**400), "'model'.*'nk'.*401 characters"),
    (_set("last_report.fit_after_pct", 10**400), "'last_report.fit_after_pct'"),
])
def test_from_state_dict_validates(mutate, match):
    d = _valid_state()
    mutate(d)
    with pytest.raises(ValueError, match=match):
        BatchRecursiveOE.from_state_dict(d)


def test_from_state_dict_refuses_non_mapping():
    with pytest.raises(ValueError, match="dict"):
        BatchRecursiveOE.from_state_dict("state.json")  # type: ignore[arg-type]


def test_last_report_nan_fields_survive():
    """The first report has fit_before_pct = NaN: written as null, read back as NaN."""
    d = _valid_state()
    assert d["last_report"]["fit_before_pct"] is None
    twin = BatchRecursiveOE.from_state_dict(d)
    assert math.isnan(twin.last_report.fit_before_pct)
    assert twin.last_report.accepted


def test_state_functions_are_what_the_methods_do():
    """identification.estimator_state is the implementation; the methods are thin wrappers."""
    from identification import estimator_state

    data = batches(n_batches=3, seed=5)
    est = BatchRecursiveOE(3, 3, 1, offset="input")
    for u, y in data[:2]:
        est.update(u, y)
    d = estimator_state.state_dict(est)
    assert json.dumps(d, sort_keys=True) == json.dumps(est.state_dict(), sort_keys=True)
    twin_f = estimator_state.estimator_from_state(through_json(d), cls=BatchRecursiveOE)
    twin_m = BatchRecursiveOE.from_state_dict(through_json(d))
    for twin in (twin_f, twin_m):
        assert type(twin) is BatchRecursiveOE
        twin.update(*data[2])
    assert report_key(twin_f.last_report) == report_key(twin_m.last_report)
    snap = estimator_state.snapshot(est)
    assert isinstance(snap, EstimatorSnapshot)
    est.update(*data[2])
    estimator_state.restore(est, snap)
    assert len(est.history) == 2
    assert json.dumps(est.state_dict(), sort_keys=True) == json.dumps(d, sort_keys=True)


def test_from_state_dict_builds_the_calling_class():
    class Tagged(BatchRecursiveOE):
        pass

    twin = Tagged.from_state_dict(_valid_state())
    assert type(twin) is Tagged
