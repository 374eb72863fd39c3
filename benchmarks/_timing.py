"""Shared timing helpers for the benchmarks: medians of repeated, interleaved runs."""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable


def pin_one_core() -> None:
    """Run on one core where the OS allows it (the goals are per core)."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})


def rates(candidates: dict[str, Callable[[], int]], repeats: int = 7) -> dict[str, float]:
    """Median items/s of each candidate; the candidates are interleaved in every repeat.

    Each callable does a batch of work and returns how many items it processed.
    """
    samples: dict[str, list[float]] = {name: [] for name in candidates}
    for _ in range(repeats):
        for name, work in candidates.items():
            start = time.perf_counter()
            items = work()
            samples[name].append(items / (time.perf_counter() - start))
    return {name: statistics.median(values) for name, values in samples.items()}
