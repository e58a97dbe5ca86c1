"""Timing helpers for the benchmarks the notebooks print (medians, not timed unit tests)."""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

__all__ = ["Timing", "time_call"]


@dataclass(frozen=True)
class Timing:
    """Wall-clock statistics of repeated calls [s]."""

    median: float
    minimum: float
    repeats: int

    def __str__(self) -> str:
        return f"median {self.median * 1e3:.3f} ms (min {self.minimum * 1e3:.3f} ms, {self.repeats} runs)"


def time_call(fn, repeats: int = 20, warmup: int = 3) -> Timing:
    """Median and minimum wall time of ``fn()`` over ``repeats`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return Timing(statistics.median(times), min(times), repeats)
