"""Shared helpers of the benchmarks (imported by the bench scripts, not a benchmark)."""

from __future__ import annotations

import os
import statistics
import time
from typing import Callable


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``repeats`` calls of ``fn``, s."""
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


def load_average() -> str:
    """The 1, 5 and 15 min load averages, as every bench prints them with its results."""
    return " ".join(f"{v:.2f}" for v in os.getloadavg())
