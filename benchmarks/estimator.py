"""Estimator speed: time per :meth:`BatchRecursiveOE.update` of a 1000-sample batch.

Goal (issue 3): under 5 % of the batch's physical duration at 1 kHz, i.e. under 50 ms per
1000-sample update, so that estimation never holds the learning loop back.

Run ``python -m benchmarks.estimator`` (or ``clutch-ilc bench``).
"""

from __future__ import annotations

import time

import numpy as np

from identification import BatchRecursiveOE, OutputErrorModel

BATCH_SAMPLES = 1000
SAMPLE_TIME_S = 1e-3  # 1 kHz
#: third-order test system: poles 0.9 and 0.7 +- 0.2j, one sample of delay
TRUE_MODEL = OutputErrorModel([0.05, 0.03, 0.01], [-2.3, 1.79, -0.477], 1,
                              sample_time_s=SAMPLE_TIME_S)


def _batch(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random multi-level input held 2-9 samples, output with 5 % white noise."""
    levels = rng.uniform(-1.0, 1.0, BATCH_SAMPLES)
    u = np.repeat(levels, rng.integers(2, 10, BATCH_SAMPLES))[:BATCH_SAMPLES]
    y0 = TRUE_MODEL.simulate(u)
    return u, y0 + 0.05 * np.std(y0) * rng.standard_normal(BATCH_SAMPLES)


def _time_updates(est: BatchRecursiveOE, batches: list) -> tuple[list[float], list[int]]:
    times, passes = [], []
    for u, y in batches:
        t0 = time.perf_counter()
        est.update(u, y)
        times.append(time.perf_counter() - t0)
        assert est.last_report is not None
        passes.append(est.last_report.passes)
    return times, passes


def run_estimator_benchmark(repeats: int = 20) -> dict:
    """Time the batch recursive OE update on 1000-sample batches.

    Parameters
    ----------
    repeats : int, default 20
        Number of timed updates (each on a fresh noisy batch).

    Returns
    -------
    dict
        ``oe_update_ms``: median wall time of one update with the default settings, started
        from the previous batch's model (the steady state of a campaign), ms;
        ``oe_update_fraction_of_batch``: that divided by the batch's 1000 ms at 1 kHz;
        ``oe_update_passes``: median number of passes those updates made;
        ``oe_update_max_passes``: the default maximum number of passes;
        ``oe_update_tol0_ms`` and ``oe_update_tol0_passes``: the same with ``tol=0``, i.e.
        passes until no step decreases the cost any more (a pessimistic case);
        ``oe_first_update_ms``: median time of a first update without a model (least-squares
        starts plus passes); ``oe_batch_samples``, ``oe_repeats``.
    """
    if isinstance(repeats, bool) or int(repeats) != repeats or repeats < 1:
        raise ValueError(f"repeats must be a positive integer, got {repeats!r}")
    repeats = int(repeats)
    rng = np.random.default_rng(2024)
    warm_batches = [_batch(rng) for _ in range(repeats + 1)]

    est = BatchRecursiveOE(3, 3, 1, sample_time_s=SAMPLE_TIME_S)
    est.update(*warm_batches[0])  # first batch: initialisation, not timed here
    times, passes = _time_updates(est, warm_batches[1:])

    worst = BatchRecursiveOE(3, 3, 1, sample_time_s=SAMPLE_TIME_S, tol=0.0)
    worst.update(*warm_batches[0])
    worst_times, worst_passes = _time_updates(worst, warm_batches[1:])

    first_times = []
    for u, y in warm_batches[1:min(repeats, 5) + 1]:
        fresh = BatchRecursiveOE(3, 3, 1, sample_time_s=SAMPLE_TIME_S)
        t0 = time.perf_counter()
        fresh.update(u, y)
        first_times.append(time.perf_counter() - t0)

    median_ms = 1e3 * float(np.median(times))
    batch_ms = 1e3 * BATCH_SAMPLES * SAMPLE_TIME_S
    return {
        "oe_update_ms": median_ms,
        "oe_update_fraction_of_batch": median_ms / batch_ms,
        "oe_update_passes": float(np.median(passes)),
        "oe_update_max_passes": est.passes,
        "oe_update_tol0_ms": 1e3 * float(np.median(worst_times)),
        "oe_update_tol0_passes": float(np.median(worst_passes)),
        "oe_first_update_ms": 1e3 * float(np.median(first_times)),
        "oe_batch_samples": BATCH_SAMPLES,
        "oe_repeats": repeats,
    }


if __name__ == "__main__":
    for key, value in run_estimator_benchmark().items():
        print(f"{key:28s} {value:.4g}" if isinstance(value, float) else f"{key:28s} {value}")
