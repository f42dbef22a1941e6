"""Frequency-placement searches: optuna over the design space, batched, stored like studies.

``python -m pipeline search STUDY.toml`` reads a *search file* (a study file with a
``[search]`` table, format in ``docs/search.md``), opens (or resumes) an optuna study and
runs it to its trial budget:

1. **ask** a batch of trials (under a file lock, so that several drivers on one storage
   never exceed the budget), each with every search parameter suggested;
2. **evaluate** the batch in one :func:`pipeline.evaluate.evaluate_frame` call (every
   trial at every operating speed), in this process or on a Dask worker
   (:func:`evaluate_trials`); objectives and constraints are expressions over the result
   columns (:mod:`pipeline.search.objectives`), aggregated over the operating speeds;
3. **store** one row per trial in a Parquet chunk under ``results/<study>/`` (the grid
   schema plus trial columns, written atomically by :func:`pipeline.storage.write_chunk`);
4. **tell** optuna the values, constraints (``Trial.set_constraint``) and failure reasons.

Crash safety: rows are written before the tell. A driver killed mid-batch leaves RUNNING
trials; the next driver (the same command again) finds the ones no live driver owns
(``_drivers/`` registry), tells those whose rows are already in Parquet from their rows,
and evaluates the others, so every trial ends up told once and stored once.

This module is the public face of the search package; the code lives in

- :mod:`pipeline.search.study`: :class:`SearchStudy`, :class:`Objective`,
  :class:`Constraint`, :class:`SearchError` (what a validated search is);
- :mod:`pipeline.search.space`: :class:`ParamSpec`, divisors, design rows and the checks
  of ``[search.space]``;
- :mod:`pipeline.search.file`: :func:`load_search`, :func:`parse_search`,
  :func:`is_search_file` (reading and validating a search file);
- :mod:`pipeline.search.sampler`: :func:`build_sampler`, :func:`resolve_sampler`,
  :func:`default_batch_size`;
- :mod:`pipeline.search.evaluate`: :func:`evaluate_trials` (the Dask task),
  :func:`result_schema`, :func:`design_frame`, :func:`operating_margin`;
- :mod:`pipeline.search.storage`: the results directory (layout there), trial rows,
  manifest, optuna storage, lock and driver registry;
- :mod:`pipeline.search.trials`: ask, tell, recovery of trials left RUNNING;
- :mod:`pipeline.search.run`: :func:`run_search`, the batched loop and its executors;
- :mod:`pipeline.search.summary`: :class:`SearchSummary`, :func:`best_rows`,
  :func:`pareto_mask`, :func:`print_summary`;
- :mod:`pipeline.search_cli`: :func:`search_main`, :func:`plot_search`;
- :mod:`pipeline.plots.search`: the figures.
"""

from __future__ import annotations

from pipeline.errors import SearchError
from pipeline.options import DERIVED, INT_PARAMETERS
from pipeline.search.evaluate import (
    PENALTY_CONSTRAINT,
    TRIAL_COLUMNS,
    design_frame,
    evaluate_trials,
    failed_trials,
    operating_margin,
    result_schema,
)
from pipeline.search.file import (
    AGGREGATES,
    DEFAULT_SEED,
    DEFAULT_TRIALS,
    DIRECTIONS,
    FAILURE_MODES,
    MAX_BATCH,
    MAX_OPERATING_POINTS,
    SEARCH_FORMAT,
    is_search_file,
    load_search,
    parse_search,
)
from pipeline.search.run import run_search
from pipeline.search.sampler import (
    SAMPLERS,
    SMALL_BUDGET,
    build_sampler,
    default_batch_size,
    resolve_sampler,
)
from pipeline.search.space import SEARCH_PARAMETERS, ParamSpec, design_row
from pipeline.search.storage import (
    DRIVER_HEARTBEAT,
    DRIVERS,
    FIGURES,
    JOURNAL,
    LOCK,
    MANIFEST,
    STALE_SECONDS,
    is_search_results,
    open_storage,
    stored_trials,
    write_trials,
)
from pipeline.search.study import OPERATING_MARGIN, Constraint, Objective, SearchStudy
from pipeline.search.summary import (
    SUMMARY_METRICS,
    SearchSummary,
    best_rows,
    pareto_mask,
    print_summary,
    summarize,
)
from pipeline.search_cli import plot_search, search_main

_design_row = design_row
"""Former private name of :func:`pipeline.search.space.design_row`."""

__all__ = [
    "AGGREGATES", "DEFAULT_SEED", "DEFAULT_TRIALS", "DERIVED", "DIRECTIONS", "DRIVERS",
    "DRIVER_HEARTBEAT", "FAILURE_MODES", "FIGURES", "INT_PARAMETERS", "JOURNAL", "LOCK",
    "MANIFEST", "MAX_BATCH", "MAX_OPERATING_POINTS", "OPERATING_MARGIN", "PENALTY_CONSTRAINT",
    "SAMPLERS", "SEARCH_FORMAT", "SEARCH_PARAMETERS", "SMALL_BUDGET", "STALE_SECONDS",
    "SUMMARY_METRICS", "TRIAL_COLUMNS",
    "Constraint", "Objective", "ParamSpec", "SearchError", "SearchStudy", "SearchSummary",
    "best_rows", "build_sampler", "default_batch_size", "design_frame", "design_row",
    "evaluate_trials", "failed_trials", "is_search_file", "is_search_results", "load_search",
    "open_storage", "operating_margin", "pareto_mask", "parse_search", "plot_search",
    "print_summary", "resolve_sampler", "result_schema", "run_search", "search_main",
    "stored_trials", "summarize", "write_trials",
]
