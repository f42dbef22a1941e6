"""Trials per second of a search: batched evaluation against one-trial-at-a-time optimize().

For each sampler (TPE and the cheap random sampler by default) and each trial count,
three ways of running the same search on the same tiny design space (12 blades, 3
cantilever modes, so the solver is cheap and the per-trial overheads show):

- ``optimize``: ``study.optimize(objective)`` with an in-memory storage, the objective
  solving one design per trial with :func:`pipeline.evaluate.evaluate_frame`;
- ``batched``: :func:`pipeline.search.run_search` with ``--storage :memory:``, one process
  (``workers=1``): ask a batch, one ``evaluate_frame`` call, write one Parquet chunk, tell;
- ``optimize+journal`` / ``batched+journal``: both with the default journal-file storage
  (what a user of ``python -m pipeline search`` gets; every storage operation is an
  fsync'd append, so the storage, not the solver, then sets the pace).

Ratios are printed against ``optimize`` with the same storage (in memory, or the journal
file for ``optimize+journal`` / ``batched+journal``). Run::

    .venv/bin/python benchmarks/bench_search.py            # 1k and 10k trials
    .venv/bin/python benchmarks/bench_search.py --quick    # 200 and 1k trials
"""

from __future__ import annotations

import argparse
import io
import tempfile
import time
from pathlib import Path
from typing import Any

import optuna
import pandas as pd

from pipeline.evaluate import evaluate_frame
from pipeline.search import parse_search, run_search
from pipeline.search.sampler import build_sampler
from pipeline.search.storage import open_storage

SEARCH = """
name = "bench-search"
[parameters]
n_blades = 12
speed = 2.0
[model]
basis = "cantilever"
n_modes = 3
[store]
n_sets = 2
resonance_orders = 4
[search]
trials = 100
seed = 0
sampler = "{sampler}"
batch_size = {batch}
[search.space]
n_packets = {{ divisors = true }}
shroud_position = {{ low = 0.3, high = 1.0 }}
shroud_stiffness = {{ low = 0.1, high = 1000.0, log = true }}
thickness_taper = {{ low = 0.0, high = 0.6 }}
[[search.objectives]]
metric = "resonance_margin"
direction = "maximize"
"""


def suggest(trial: optuna.Trial, name: str, d: Any) -> Any:
    """``trial.suggest_*`` for an optuna distribution."""
    if isinstance(d, optuna.distributions.CategoricalDistribution):
        return trial.suggest_categorical(name, d.choices)
    if isinstance(d, optuna.distributions.IntDistribution):
        return trial.suggest_int(name, d.low, d.high, step=d.step, log=d.log)
    return trial.suggest_float(name, d.low, d.high, step=d.step, log=d.log)


def run_optimize(sampler: str, n: int, journal: bool = False) -> float:
    """Seconds for ``n`` trials of plain ``study.optimize`` (one design per trial), with an
    in-memory or a journal-file storage."""
    search = parse_search(SEARCH.format(sampler=sampler, batch=1))
    with tempfile.TemporaryDirectory() as tmp:
        storage = open_storage(None, Path(tmp)) if journal else None
        study = optuna.create_study(direction="maximize", storage=storage,
                                    sampler=build_sampler(sampler, {}, 0, 1))
        return _optimize(search, study, n)


def _optimize(search: Any, study: optuna.Study, n: int) -> float:
    dists = search.distributions
    fixed = dict(search.fixed)

    def objective(trial: optuna.Trial) -> float:
        params = {name: suggest(trial, name, d) for name, d in dists.items()}
        out = evaluate_frame(pd.DataFrame([{**fixed, **params}]), search.options)
        return float(out["resonance_margin"].iloc[0])

    t = time.perf_counter()
    study.optimize(objective, n_trials=n)
    return time.perf_counter() - t


def run_batched(sampler: str, n: int, batch: int, storage: str | None) -> float:
    """Seconds for ``n`` trials of the pipeline's batched search."""
    search = parse_search(SEARCH.format(sampler=sampler, batch=batch))
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        run_search(search, trials=n, storage=storage, workers=1, results_root=Path(tmp),
                   progress=False, out=io.StringIO())
        return time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="200 and 1000 trials")
    parser.add_argument("--trials", type=int, nargs="*", default=None)
    parser.add_argument("--samplers", default="tpe,random")
    parser.add_argument("--batch", type=int, default=64, help="trials per batch")
    parser.add_argument("--no-journal", action="store_true",
                        help="skip the journal-storage variants")
    parser.add_argument("--journal-max", type=int, default=10**9,
                        help="run the journal variants only up to this many trials")
    args = parser.parse_args()
    counts = args.trials or ([200, 1000] if args.quick else [1000, 10000])
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    rows: list[dict[str, Any]] = []
    print(f"{'sampler':8} {'trials':>7} {'mode':16} {'seconds':>9} {'trials/s':>9} "
          f"{'vs optimize':>11}", flush=True)
    for sampler in args.samplers.split(","):
        for n in counts:
            modes: list[tuple[str, Any]] = [
                ("optimize", lambda s=sampler, n=n: run_optimize(s, n)),
                ("batched", lambda s=sampler, n=n: run_batched(s, n, args.batch, ":memory:"))]
            journal = not args.no_journal and n <= args.journal_max
            if journal:
                modes += [("optimize+journal", lambda s=sampler, n=n: run_optimize(s, n, True)),
                          ("batched+journal",
                           lambda s=sampler, n=n: run_batched(s, n, args.batch, None))]
            base: dict[bool, float] = {}
            for mode, fn in modes:
                seconds = fn()
                rate = n / seconds
                key = mode.endswith("journal")
                base.setdefault(key, rate)
                rows.append({"sampler": sampler, "trials": n, "mode": mode,
                             "seconds": seconds, "trials_per_s": rate})
                print(f"{sampler:8} {n:7d} {mode:16} {seconds:9.2f} {rate:9.1f} "
                      f"{rate / base[key]:10.2f}x", flush=True)


if __name__ == "__main__":
    main()
