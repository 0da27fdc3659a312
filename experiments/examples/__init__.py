"""Runnable examples of the Python API (``python -m experiments.examples.<name>``)."""
