import numpy as np

from plant.interface import normalized_slip


def test_normalized_slip_is_one_at_rest_and_zero_synchronised():
    s = normalized_slip(np.array([100.0, 100.0, 100.0]), np.array([0.0, 50.0, 100.0]))
    np.testing.assert_allclose(s, [1.0, 0.5, 0.0])


def test_normalized_slip_undefined_without_input_speed():
    assert np.isnan(normalized_slip(np.array([0.0]), np.array([0.0]))[0])
