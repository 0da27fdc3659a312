"""Identification: output-error models, the batch recursive OE estimator, valve hysteresis."""
