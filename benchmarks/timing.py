"""Shared timing helpers of the benchmark scripts: medians, since the machine is shared."""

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


def probe_seconds(repeats=3):
    """Median seconds of a 3-million-step Python loop: the machine's speed today."""

    def loop():
        total = 0
        for i in range(3_000_000):
            total += i
        return total

    return median_time(loop, repeats)[0]
