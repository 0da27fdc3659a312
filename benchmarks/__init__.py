"""Benchmarks run by ``clutch-ilc bench``: solver timing, simulator and estimator speed."""
