"""Figures of searches (:mod:`pipeline.plots.search`)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from pipeline.cli import main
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


def test_plot_search_with_no_complete_trial_draws_the_history_only(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """unit: a search whose every trial failed (a non-finite objective) plots its history,
    status 0, with a ``warning:`` saying no trial completed, and no empty slices, importance
    or best-design figures."""
    body = tiny(tmp_path, trials=6, batch=3).read_text().replace(
        'metric = "resonance_margin"', 'expr = "resonance_margin / 0"')
    path = tmp_path / "nf.toml"
    path.write_text(body.replace('name = "tiny"', 'name = "nf"'))
    quiet_run(path, tmp_path / "r")
    assert main(["plot", str(path), "--results", str(tmp_path / "r")]) == 0
    captured = capsys.readouterr()
    assert "warning: none of the 6 stored trials of nf completed" in captured.err
    assert [Path(p).name for p in captured.out.split()] == ["nf-history.png"]
    assert {p.name for p in (tmp_path / "r" / "nf" / "_plots").iterdir()} == {"nf-history.png"}
