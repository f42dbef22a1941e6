"""Shared helpers of the benchmark scripts (run as ``python benchmarks/bench_*.py``)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable


def pin_blas_threads() -> None:
    """One BLAS thread, so a benchmark measures one core (call before importing numpy)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"


def best_of(fn: Callable[[], object], repeat: int = 3, cold: bool = True) -> float:
    """Smallest wall time of ``repeat`` calls, seconds.

    ``cold``: the process's blade cache (``pipeline.model.blade.BLADE_CACHE``) is emptied
    before each call, so that a repeated call builds its blades again as the first did
    (the benchmarks time the solver as it meets new designs)."""
    times = []
    for _ in range(repeat):
        if cold:
            from pipeline.model.blade import BLADE_CACHE

            BLADE_CACHE.clear()
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)
