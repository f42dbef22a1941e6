"""Modal analysis of rotating multi-packet blade systems (Lim, Chung & Yoo 2009).

The public entry points::

    from pipeline import make_designs, solve, evaluate_frame, load
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

__all__ = [
    "DesignBatch",
    "DesignError",
    "MetricOptions",
    "Spectra",
    "__version__",
    "designs_from_frame",
    "evaluate_frame",
    "load",
    "load_study",
    "make_designs",
    "run_study",
    "solve",
]

_EXPORTS = {
    "DesignBatch": "pipeline.model.parameters", "DesignError": "pipeline.model.parameters",
    "make_designs": "pipeline.model.parameters", "designs_from_frame": "pipeline.model.parameters",
    "Spectra": "pipeline.model.bending", "solve": "pipeline.model.bending",
    "MetricOptions": "pipeline.metrics", "evaluate_frame": "pipeline.evaluate",
    "load": "pipeline.storage", "load_study": "pipeline.grid.study",
    "run_study": "pipeline.grid.run",
}


def __getattr__(name: str) -> Any:
    # lazy re-exports: `import pipeline` stays cheap (no pandas/dask until needed)
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
