"""Figures of studies and searches (matplotlib, Agg backend), never imported by the
package face: ``import pipeline`` stays free of matplotlib.

- :func:`plot_study`: a grid study's frequency loci per set, Campbell diagrams and
  spectra (:mod:`~pipeline.plots.grid`), and SAFE and interference (ZZENF) diagrams of
  its designs (:mod:`~pipeline.plots.safe`);
- :func:`plot_search`: a search's history, importances, slices, Pareto front and its best
  design re-solved over a speed sweep (:mod:`~pipeline.plots.search`).

Both write into the results directory's ``_plots/`` folder and return the files written.
"""

from pipeline.plots.grid import plot_study
from pipeline.plots.search import plot_search

__all__ = ["plot_search", "plot_study"]
