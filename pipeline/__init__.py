"""Modal analysis of rotating multi-packet blade systems (Lim, Chung & Yoo 2009).

The package in layers, each importing only those below it::

    pipeline.model      designs -> labelled natural frequencies (solve)
    pipeline.metrics    per-design metrics of a spectrum (sets, clusters, resonance)
    pipeline.evaluate   a table of designs -> a table of results (solve + metrics)
    pipeline.storage    results on disk: atomic Parquet chunks, manifests, locks
    pipeline.grid       parameter studies (TOML) run on Dask
    pipeline.search     optuna frequency-placement searches
    pipeline.plots      figures (never imported here)
    pipeline.cli        the command line, on top

Shared by all: :mod:`pipeline.errors` (every exception), :mod:`pipeline.options` (TOML
checks), :mod:`pipeline.cluster` (the Dask connection). The public entry points::

    from pipeline import make_designs, solve, evaluate_frame, load
    from pipeline import load_study, run_study, load_search, run_search
"""

from __future__ import annotations

from typing import Any

__version__ = "0.2.0"

__all__ = [
    "DesignBatch",
    "DesignError",
    "MetricOptions",
    "Spectra",
    "__version__",
    "designs_from_frame",
    "evaluate_frame",
    "load",
    "load_search",
    "load_study",
    "make_designs",
    "run_search",
    "run_study",
    "solve",
]

_EXPORTS = {
    "DesignBatch": "pipeline.model", "make_designs": "pipeline.model",
    "designs_from_frame": "pipeline.model", "Spectra": "pipeline.model",
    "solve": "pipeline.model", "DesignError": "pipeline.errors",
    "MetricOptions": "pipeline.metrics", "evaluate_frame": "pipeline.evaluate",
    "load": "pipeline.storage", "load_study": "pipeline.grid", "run_study": "pipeline.grid",
    "load_search": "pipeline.search", "run_search": "pipeline.search",
}


def __getattr__(name: str) -> Any:
    # lazy re-exports: `import pipeline` stays cheap (no pandas/dask until needed)
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
