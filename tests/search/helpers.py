"""Shared fixtures of the search tests: a tiny search (12 blades, 3 cantilever modes, 2
stored sets) whose trials cost well under a millisecond of solver time."""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import optuna

from pipeline.search import load_search, run_search
from pipeline.search.storage import open_storage

BASE = """
name = "{name}"
[parameters]
n_blades = 12
[model]
basis = "cantilever"
n_modes = 3
[store]
n_sets = 2
resonance_orders = 4
"""

TINY = BASE + """
[search]
trials = {trials}
seed = {seed}
batch_size = {batch}
[search.space]
n_packets = {{ divisors = true }}
shroud_position = {{ low = 0.3, high = 1.0 }}
shroud_stiffness = {{ low = 0.1, high = 1000.0, log = true }}
[search.operating]
speed = {{ low = 1.5, high = 2.5, num = 3 }}
[[search.objectives]]
metric = "resonance_margin"
direction = "maximize"
"""


def tiny(tmp_path: Path, name: str = "tiny", trials: int = 20, seed: int = 1,
         batch: int = 5, extra: str = "") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(TINY.format(name=name, trials=trials, seed=seed, batch=batch) + extra)
    return path


def quiet_run(path: Path, root: Path, **kwargs: object) -> object:
    return run_search(load_search(path), results_root=root, workers=1, progress=False,
                      out=io.StringIO(), **kwargs)  # type: ignore[arg-type]


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pipeline", *args], capture_output=True,
                          text=True, timeout=timeout)


def journal_trials(directory: Path, name: str) -> list[optuna.trial.FrozenTrial]:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(study_name=name, storage=open_storage(None, directory))
    return study.trials
