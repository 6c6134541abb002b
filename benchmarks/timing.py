"""Shared timing helper of the benchmark scripts: medians, since the machine is shared."""

import statistics
import time


def median_time(func, repeats):
    """Median and minimum wall time of ``repeats`` calls of ``func``, s."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        func()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)
