"""Figures of searches (:mod:`pipeline.plots.search`)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from pipeline.plots.search import plot_search
from tests.search.helpers import quiet_run, tiny


def test_plot_search(tmp_path: Path) -> None:
    """unit: history, importances, slices, Pareto front and the best design's loci; the
    figures do not break ``pd.read_parquet`` of the results directory."""
    body = tiny(tmp_path, trials=12, batch=6).read_text() + (
        "[[search.objectives]]\nname = 'cost'\nmetric = 'shroud_stiffness'\n"
        "direction = 'minimize'\n")
    path = tmp_path / "pl.toml"
    path.write_text(body.replace('name = "tiny"', 'name = "pl"'))
    quiet_run(path, tmp_path / "r")
    names = {p.name for p in plot_search(path, tmp_path / "r")}
    for want in ("pl-history.png", "pl-slices.png", "pl-pareto.png", "pl-best-set1-loci.png",
                 "pl-best-campbell.png", "pl-best-margin.png"):
        assert want in names
        assert (tmp_path / "r" / "pl" / "_plots" / want).stat().st_size > 1000
    assert len(pd.read_parquet(tmp_path / "r" / "pl")) == 12
