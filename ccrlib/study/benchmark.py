"""Timing helpers for the benchmarks the notebooks print (medians, not timed unit tests)."""

from __future__ import annotations

import statistics
import time
from contextlib import contextmanager
from dataclasses import dataclass

__all__ = ["Timing", "time_call", "torch_threads"]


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


@contextmanager
def torch_threads(n: int):
    """Run the block with ``n`` torch intra-op threads, restoring the previous number after.

    Single-input work (one solve, one prediction) is too small to share between threads: a second
    thread only adds synchronisation, which on a busy 2-core machine measured many times slower.
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
