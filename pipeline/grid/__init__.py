"""Parameter studies: a design space in a TOML file, run on Dask, stored as Parquet.

The workflow::

    study    = load_study("studies/fig04-speed.toml")   # grid.studyfile: parse, validate
    study.chunk(0)                                       # grid.study: designs of chunk 0
    summary  = run_study(study)                          # grid.run: missing chunks on Dask
    frame    = pipeline.storage.load("results/fig04-speed")

- :mod:`~pipeline.grid.study`: :class:`Study`, its blocks (axes, zipped groups, samples)
  and the mixed-radix decoding of design ids;
- :mod:`~pipeline.grid.studyfile`: :func:`load_study` and :func:`parse_study`, every
  check of a study file (a :class:`pipeline.errors.StudyError` naming file, key, value);
- :mod:`~pipeline.grid.run`: :func:`run_study`, the bounded, resumable Dask driver.
"""

from pipeline.grid.run import RunSummary, run_study
from pipeline.grid.study import Study
from pipeline.grid.studyfile import load_study, parse_study

__all__ = ["RunSummary", "Study", "load_study", "parse_study", "run_study"]
