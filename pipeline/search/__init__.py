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

The package, in the order a search runs through it:

- :mod:`~pipeline.search.study`: :class:`SearchStudy` and its objectives and constraints
  (what a validated search is);
- :mod:`~pipeline.search.space`: the ``[search.space]`` table, divisors, design rows;
- :mod:`~pipeline.search.objectives`: safe expressions over metrics and parameters;
- :mod:`~pipeline.search.file`: reading and validating a search file;
- :mod:`~pipeline.search.sampler`: the optuna sampler and the batch size;
- :mod:`~pipeline.search.evaluate`: a batch of trials solved at every operating speed;
- :mod:`~pipeline.search.storage`: results directory, trial rows, optuna storage, lock
  and driver registry;
- :mod:`~pipeline.search.trials`: ask, tell, recovery of trials left RUNNING;
- :mod:`~pipeline.search.run`: :func:`run_search`, the batched loop and its executors;
- :mod:`~pipeline.search.summary`: the summary printed at the end.

Figures are in :mod:`pipeline.plots`; the command line in :mod:`pipeline.cli`.
"""

from __future__ import annotations

from pipeline.search.file import is_search_file, load_search, parse_search
from pipeline.search.run import run_search
from pipeline.search.storage import is_search_results, stored_trials
from pipeline.search.study import SearchStudy
from pipeline.search.summary import SearchSummary

__all__ = ["SearchStudy", "SearchSummary", "is_search_file", "is_search_results",
           "load_search", "parse_search", "run_search", "stored_trials"]
