"""Tests of OutputErrorModel export: dicts (JSON), MATLAB arrays (.mat), python-control."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import io, signal

from identification import OutputErrorModel

MODELS = {
    # third order with delay 2 and both offsets (awkward floats on purpose)
    "third order": OutputErrorModel([0.05, 0.03, 0.01], [-2.3, 1.79, -0.477], 2,
                                    sample_time_s=0.001, u_offset=0.1 + 0.2, y_offset=-1 / 3),
    # pressure-like: dead-zone current offset, no delay
    "no delay": OutputErrorModel([0.3, -0.1], [-0.8], 0, sample_time_s=0.005,
                                 u_offset=0.13),
    # FIR (nf = 0) with a long numerator
    "FIR": OutputErrorModel([1e-17, 2.5, np.pi, -0.0], [], 3, sample_time_s=1.0),
    # static gain
    "static": OutputErrorModel([2.0], [], 0, y_offset=5.0),
    # slip-like: a pole near 1, numerator shorter than the denominator
    "slip": OutputErrorModel([1e-3], [-1.9, 0.9009], 1, sample_time_s=0.002,
                             u_offset=0.42),
}


def input_signal(n: int = 400, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.repeat(rng.uniform(0.0, 1.0, n), rng.integers(2, 10, n))[:n]


def bits(a) -> list[str]:
    return [float(v).hex() for v in np.atleast_1d(a)]


# ---------------------------------------------------------------------------- dict / JSON
@pytest.mark.parametrize("name", MODELS)
def test_dict_round_trip_through_json_is_bit_exact(name):
    m = MODELS[name]
    d = m.to_dict()
    assert d["structure"] == "output-error"
    text = json.dumps(d, allow_nan=False)  # strict JSON: no NaN/inf to write
    back = OutputErrorModel.from_dict(json.loads(text))
    assert back == m
    assert bits(back.b) == bits(m.b) and bits(back.f) == bits(m.f)
    for key in ("sample_time_s", "u_offset", "y_offset"):
        assert float(getattr(back, key)).hex() == float(getattr(m, key)).hex()
    assert back.nk == m.nk and isinstance(d["nk"], int)
    assert all(type(v) is float for v in d["b"] + d["f"])
    np.testing.assert_array_equal(back.simulate(input_signal()), m.simulate(input_signal()))


def test_negative_zero_survives():
    m = MODELS["FIR"]
    back = OutputErrorModel.from_dict(json.loads(json.dumps(m.to_dict())))
    assert np.signbit(back.b[-1])


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.pop("b"), "missing key.*'b'"),
    (lambda d: d.pop("y_offset"), "missing key.*'y_offset'"),
    (lambda d: d.update(extra=1), "unknown key.*'extra'"),
    (lambda d: d.update(structure="arx"), "'structure'"),
    (lambda d: d.update(b=[]), "'b'"),
    (lambda d: d.update(b=[0.1, float("nan")]), "'b'.*finite"),
    (lambda d: d.update(f=[float("inf")]), "'f'.*finite"),
    (lambda d: d.update(f="0.5"), "'f'"),
    (lambda d: d.update(b=[[0.1, 0.2]]), "'b'"),
    (lambda d: d.update(b=["0.1"]), "'b'"),
    (lambda d: d.update(nk=1.0), "'nk'"),
    (lambda d: d.update(nk=True), "'nk'"),
    (lambda d: d.update(nk=-1), "'nk'"),
    (lambda d: d.update(sample_time_s=0.0), "'sample_time_s'"),
    (lambda d: d.update(sample_time_s="0.01"), "'sample_time_s'"),
    (lambda d: d.update(u_offset=float("nan")), "'u_offset'"),
    (lambda d: d.update(y_offset=None), "'y_offset'"),
    (lambda d: d.update(y_offset=False), "'y_offset'"),
    (lambda d: d.update(f=[0.0] * 1_000_000), "'f'.*1000000 coefficients"),
    (lambda d: d.update(b=[0.1] * 101), "'b'.*101 coefficients"),
    (lambda d: d.update(nk=10**12), "'nk'.*samples of delay"),
])
def test_from_dict_validates(mutate, match):
    d = MODELS["third order"].to_dict()
    mutate(d)
    with pytest.raises(ValueError, match=match):
        OutputErrorModel.from_dict(d)


def test_from_dict_warns_of_an_unstable_model_and_not_of_an_integrator(caplog):
    d = MODELS["third order"].to_dict()
    with caplog.at_level("WARNING", logger="identification.export"):
        OutputErrorModel.from_dict(d)
        OutputErrorModel.from_dict(dict(d, f=[-1.0]))  # a pole at 1: an integrator
        assert not caplog.records
        m = OutputErrorModel.from_dict(dict(d, f=[-2.5, 1.0, 0.2]))
    assert "|z| = 1.927" in caplog.text and not m.is_stable()


def test_from_dict_refuses_non_mapping():
    with pytest.raises(ValueError, match="dict"):
        OutputErrorModel.from_dict([0.5, -0.5])  # type: ignore[arg-type]


def test_from_dict_accepts_numpy_values():
    m = MODELS["third order"]
    d = m.to_dict()
    d.update(b=np.asarray(d["b"]), nk=np.int64(2), u_offset=np.float64(d["u_offset"]))
    assert OutputErrorModel.from_dict(d) == m


# ---------------------------------------------------------------------------- MATLAB
@pytest.mark.parametrize("name", MODELS)
def test_to_matlab_arrays_simulate_like_the_model(name):
    m = MODELS[name]
    mat = m.to_matlab()
    for key in ("B", "F", "num", "den"):
        assert isinstance(mat[key], np.ndarray) and mat[key].dtype == float, key
    assert mat["num"].size == mat["den"].size == max(m.nk + m.nb, m.nf + 1)
    np.testing.assert_array_equal(mat["B"][:m.nk], 0.0)
    np.testing.assert_array_equal(mat["B"][m.nk:], m.b)
    np.testing.assert_array_equal(mat["F"], np.r_[1.0, m.f])
    assert mat["Ts"] == m.sample_time_s and mat["nk"] == m.nk
    u = input_signal()
    y = signal.lfilter(mat["num"], mat["den"], u - mat["u_offset"]) + mat["y_offset"]
    np.testing.assert_allclose(y, m.simulate(u), rtol=0, atol=1e-12)
    # idpoly's B/F gives the same filter
    y_bf = signal.lfilter(mat["B"], mat["F"], u - mat["u_offset"]) + mat["y_offset"]
    np.testing.assert_allclose(y_bf, m.simulate(u), rtol=0, atol=1e-12)
    assert all(v is not None for v in mat.values())


@pytest.mark.parametrize("name", MODELS)
def test_mat_file_round_trip_reproduces_the_simulation(name, tmp_path):
    m = MODELS[name]
    path = tmp_path / "model.mat"
    io.savemat(path, m.to_matlab())
    s = io.loadmat(path, squeeze_me=True)
    num, den = np.atleast_1d(s["num"]), np.atleast_1d(s["den"])
    u = input_signal(seed=1)
    y = signal.lfilter(num, den, u - float(s["u_offset"])) + float(s["y_offset"])
    np.testing.assert_allclose(y, m.simulate(u), rtol=0, atol=1e-12)
    assert float(s["Ts"]) == m.sample_time_s
    # the file keeps the coefficients bit for bit (doubles)
    assert bits(np.atleast_1d(s["B"])[m.nk:]) == bits(m.b)
    # without squeeze_me MATLAB-style row vectors come back
    raw = io.loadmat(path)
    assert raw["F"].shape == (1, m.nf + 1)


# ---------------------------------------------------------------------------- python-control
# the FIR model's 1e-17 leading coefficient makes scipy's tf2ss (used by python-control) warn
@pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients")
@pytest.mark.parametrize("name", MODELS)
def test_to_control_forced_response_equals_simulate(name):
    control = pytest.importorskip("control")
    m = MODELS[name]
    sys_tf = m.to_control()
    assert isinstance(sys_tf, control.TransferFunction)
    assert sys_tf.dt == m.sample_time_s
    u = input_signal(seed=2)
    resp = control.forced_response(sys_tf, inputs=u - m.u_offset)
    np.testing.assert_allclose(np.asarray(resp.outputs) + m.y_offset, m.simulate(u),
                               rtol=0, atol=1e-10)
    np.testing.assert_allclose(resp.time, np.arange(u.size) * m.sample_time_s, rtol=1e-12)


def test_to_control_step_response_equals_model_step_response():
    control = pytest.importorskip("control")
    m = MODELS["third order"]
    resp = control.step_response(m.to_control(), timepts=np.arange(200) * m.sample_time_s)
    np.testing.assert_allclose(np.asarray(resp.outputs), m.step_response(200), rtol=0,
                               atol=1e-10)
    assert control.dcgain(m.to_control()) == pytest.approx(m.dc_gain, rel=1e-9)


def test_to_control_without_python_control_says_how_to_install(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "control" or name.startswith("control."):
            raise ImportError("No module named 'control'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    with pytest.raises(ImportError, match=r"pip install clutch-ilc\[control\]"):
        MODELS["third order"].to_control()


# ---------------------------------------------------------------------------- functional API
@pytest.mark.parametrize("name", MODELS)
def test_export_functions_are_what_the_methods_return(name):
    """identification.export is the implementation; the methods are thin wrappers."""
    from identification import model_from_dict, model_to_dict, model_to_matlab

    m = MODELS[name]
    d = model_to_dict(m)
    assert json.dumps(d, sort_keys=True) == json.dumps(m.to_dict(), sort_keys=True)
    assert model_from_dict(json.loads(json.dumps(d)), cls=OutputErrorModel) == \
        OutputErrorModel.from_dict(d) == m
    back = model_from_dict(json.loads(json.dumps(d)))  # the public function needs no class
    assert type(back) is OutputErrorModel and back == m
    mat_f, mat_m = model_to_matlab(m), m.to_matlab()
    assert list(mat_f) == list(mat_m)
    for key, val in mat_f.items():
        assert bits(val) == bits(mat_m[key]) and type(val) is type(mat_m[key])


def test_from_dict_builds_the_calling_class():
    class Tagged(OutputErrorModel):
        __slots__ = ()

    m = MODELS["slip"]
    twin = Tagged.from_dict(m.to_dict())
    assert type(twin) is Tagged and twin == m
