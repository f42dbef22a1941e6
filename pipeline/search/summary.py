"""What a search found: its best design or Pareto front, its counts, the printed report.

Everything here is read from the Parquet rows (:func:`summarize` also counts the optuna
trials): :func:`best_rows` is the best feasible design of a single-objective search or the
feasible Pareto front (:func:`pareto_mask`) of a multi-objective one; :func:`print_summary`
is the end-of-run report of ``python -m pipeline search``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import pandas as pd

from pipeline.search.storage import stored_trials
from pipeline.search.study import SearchStudy
from pipeline.storage import plain_value


@dataclass
class SearchSummary:
    """What a search run ended with.

    Attributes
    ----------
    name, directory, storage : the search, its results directory and optuna storage
    trials : trials in the study (any state); ``complete``, ``failed``, ``penalised``,
        ``feasible`` count them by outcome (from the Parquet rows)
    best : rows (Parquet schema) of the best design (one objective: the best feasible
        trial) or the feasible Pareto front (several), best first by the first objective
    ran : trials evaluated by this run
    sampler : the sampler used and why
    """

    name: str
    directory: Path | str
    storage: str
    trials: int
    complete: int
    failed: int
    penalised: int
    feasible: int
    best: pd.DataFrame
    ran: int
    sampler: str


def pareto_mask(values: np.ndarray, maximize: Sequence[bool]) -> np.ndarray:
    """Non-dominated rows of ``values`` (n, k) for the given directions."""
    v = np.asarray(values, dtype=float) * np.where(np.asarray(maximize), -1.0, 1.0)
    n = v.shape[0]
    keep = np.ones(n, dtype=bool)
    order = np.lexsort(v.T[::-1])
    front: list[int] = []
    for i in order:
        if front:
            f = v[front]
            dominated = np.any(np.all(f <= v[i], axis=1) & np.any(f < v[i], axis=1))
            if dominated:
                keep[i] = False
                continue
        front.append(int(i))
    return keep


def best_rows(search: SearchStudy, frame: pd.DataFrame) -> pd.DataFrame:
    """The best feasible design (one objective) or the feasible Pareto front (several)."""
    cols = [f"objective_{o.name}" for o in search.objectives]
    ok = frame[(frame["trial_state"] == "COMPLETE") & frame["feasible"].astype(bool)
               & ~frame["penalised"].astype(bool)]
    if ok.empty:
        return ok
    first = search.objectives[0]
    ascending = first.direction == "minimize"
    if len(cols) == 1:
        return ok.sort_values([cols[0], "trial"], ascending=[ascending, True]).head(1)
    mask = pareto_mask(ok[cols].to_numpy(), [o.direction == "maximize"
                                             for o in search.objectives])
    return ok[mask].sort_values([cols[0], "trial"], ascending=[ascending, True])


def summarize(search: SearchStudy, directory: Path | str, study: Any, storage: str, ran: int,
              sampler: str) -> SearchSummary:
    """Counts and best design(s) of a search from its Parquet rows."""
    frame = stored_trials(directory)
    n_trials = len(study.get_trials(deepcopy=False))
    if frame.empty:
        return SearchSummary(search.name, directory, storage, n_trials, 0, 0, 0, 0, frame,
                             ran, sampler)
    state = frame["trial_state"]
    pen = frame["penalised"].astype(bool)
    return SearchSummary(
        name=search.name, directory=directory, storage=storage, trials=n_trials,
        complete=int(((state == "COMPLETE") & ~pen).sum()), failed=int((state == "FAIL").sum()),
        penalised=int(pen.sum()), feasible=int(frame["feasible"].astype(bool).sum()),
        best=best_rows(search, frame), ran=ran, sampler=sampler)


SUMMARY_METRICS = ("resonance_margin", "resonance_order", "set1_min", "set1_max",
                   "set1_clusters", "set1_cluster_gap_min", "stable")


def print_summary(search: SearchStudy, summary: SearchSummary, out: IO[str]) -> None:
    """Human-readable end-of-run report."""
    p = out.write
    p(f"{search.name}: {summary.trials} trials ({summary.complete} complete, "
      f"{summary.failed} failed, {summary.penalised} penalised, {summary.feasible} feasible; "
      f"{summary.ran} run now), sampler {summary.sampler}\n")
    if summary.best.empty:
        p("no feasible design yet\n")
    else:
        what = "best design" if len(search.objectives) == 1 else (
            f"Pareto front: {len(summary.best)} design(s), by "
            f"{search.objectives[0].name}")
        p(f"{what}:\n")
        names = [pname.name for pname in search.space]
        for _, row in summary.best.head(10).iterrows():
            objs = ", ".join(f"{o.name} = {float(row[f'objective_{o.name}']):.6g} "
                             f"({o.direction})" for o in search.objectives)
            p(f"  trial {int(row['trial'])}: {objs}\n")
            p("    parameters: " + ", ".join(f"{n}={_fmt(row[n])}" for n in names) + "\n")
            shown = [m for m in SUMMARY_METRICS if m in row.index]
            extra = [n for o in search.objectives for n in o.expression.names
                     if n not in shown and n not in names]
            metrics = ", ".join(f"{m}={_fmt(row[m])}" for m in [*shown, *dict.fromkeys(extra)])
            at = f" at speed {_fmt(row['speed'])}" if search.speeds is not None else ""
            if at and search.speed_name == "rpm" and "rpm" in row.index:
                at = f" at {_fmt(row['rpm'])} rpm (speed {_fmt(row['speed'])})"
            p(f"    metrics{at}: {metrics}\n")
        if len(summary.best) > 10:
            p(f"  ... {len(summary.best) - 10} more on the front\n")
    src = search.source if search.path is not None else "STUDY.toml"
    p(f"results: {summary.directory} (pandas: pd.read_parquet({str(summary.directory)!r}))\n")
    p(f"plot: python -m pipeline plot {src}\n")
    if summary.storage.startswith("journal:"):
        p(f"dashboard: optuna-dashboard {summary.storage.removeprefix('journal:')}\n")
    else:
        p(f"dashboard: optuna-dashboard {summary.storage}\n")


def _fmt(v: Any) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.6g}"
    return str(plain_value(v))
