"""Experiments: learning campaigns, sweeps, valve tests, the ``clutch-ilc`` CLI."""
