"""The optuna side of a search: asking, telling, and mending trials left behind.

:func:`ask` draws new trials under the claims lock (:mod:`pipeline.search.shared`), never
beyond the budget; :func:`tell`
records an evaluated trial from its result row (values, constraints, failure reason);
:func:`recover_trials` finishes the RUNNING trials of a dead driver (from their stored
rows, or by handing them back for evaluation); :func:`repair_missing_rows` writes rows for
finished trials that have none. :func:`check_study` ties an optuna study to one search
definition and :func:`driver_seed` gives each driver its sampler seed.
"""

from __future__ import annotations

import hashlib
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

import pipeline
from pipeline.errors import StorageError
from pipeline.search.evaluate import (
    UNSAMPLED,
    evaluate_trials,
    failed_trials,
    rebuilt_failure,
)
from pipeline.search.sampler import HAS_SET_CONSTRAINT
from pipeline.search.shared import Claims
from pipeline.search.storage import (
    Driver,
    Location,
    locked,
    remove_settled_damage,
    stored_trials,
    write_trials,
)
from pipeline.search.study import SearchStudy


def trial_params(frozen: Any, names: Sequence[str]) -> dict[str, Any] | None:
    """A trial's parameters, or ``None`` if it was interrupted before all were sampled."""
    params = dict(frozen.params)
    return params if all(n in params for n in names) else None


def check_study(search: SearchStudy, study: Any) -> None:
    """Record the search definition in a new optuna study; refuse one of another search."""
    attrs = study.user_attrs
    if "definition_hash" not in attrs:
        study.set_user_attr("definition_hash", search.definition_hash)
        study.set_user_attr("objectives", search.objective_names)
        study.set_user_attr("constraints", [c.name for c in search.constraints])
        study.set_user_attr("package_version", pipeline.__version__)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            study.set_metric_names(search.objective_names)
    elif attrs["definition_hash"] != search.definition_hash:
        raise StorageError(f"the optuna storage already holds a study named "
                           f"{search.name!r} for a different search definition: give this "
                           "search another name or use another storage")


def driver_seed(seed: int, sampler: str, n_existing: int, others: bool, token: str) -> int:
    """The seed itself for a fresh sequential run; otherwise one derived from it.

    A resumed run must not replay the random draws of the first one (its first trials
    would repeat), and parallel drivers must not all draw the same points. QMC keeps the
    seed: its sequence position is shared through the storage.
    """
    if sampler == "qmc" or (n_existing == 0 and not others):
        return seed
    text = f"{seed}:{n_existing}:{token if others else ''}"
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


def recover_trials(search: SearchStudy, study: Any, directory: Location, stale: Sequence[Any],
                   names: Sequence[str], driver: Driver, batch: int,
                   claims: Claims | None = None) -> list[list[tuple[int, dict[str, Any]]]]:
    """Finish trials a dead driver left RUNNING (claimed by this driver): from their
    Parquet rows if stored here or (shared storage) in the database, else return them
    (in batches) for evaluation."""
    if not stale:
        return []
    if claims is not None:
        claims.check()  # rows are written below: only by a driver still alive to others
    stored = stored_trials(directory)
    if claims is not None and claims.shared:
        local = set(stored["design_id"].astype(int)) if "design_id" in stored else set()
        elsewhere = claims.load_rows(search, [t.number for t in stale
                                              if t.number not in local])
        if not elsewhere.empty:
            write_trials(search, elsewhere, directory)
        here = stored[stored["design_id"].astype(int).isin([t.number for t in stale])] \
            if "design_id" in stored else stored
        claims.save_rows(search, here)  # rows written here before the driver died
        stored = pd.concat([stored, elsewhere], ignore_index=True) if not elsewhere.empty \
            else stored
    have = set(stored["design_id"].astype(int)) if "design_id" in stored else set()
    todo: list[tuple[int, dict[str, Any]]] = []
    from optuna.trial import TrialState

    for frozen in stale:
        if frozen.number in have:
            row = stored[stored["design_id"] == frozen.number].iloc[0]
            tell(search, study, trial_of(study, frozen), row)
            driver.running.discard(frozen.number)
            continue
        params = trial_params(frozen, names)
        if params is None:
            reason = UNSAMPLED
            rows = failed_trials(search, [(frozen.number, dict(frozen.params))], reason,
                                 penalise=False)
            write_trials(search, rows, directory)
            if claims is not None:
                claims.save_rows(search, rows)
            trial = trial_of(study, frozen)
            trial.set_user_attr("fail_reason", reason)
            study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
            driver.running.discard(frozen.number)
            continue
        todo.append((frozen.number, params))
    driver.write()
    return [todo[i:i + batch] for i in range(0, len(todo), batch)]


def claim_stale(study: Any, store: Any, claims: Claims, driver: Driver) -> list[Any]:
    """The RUNNING trials no live driver owns, claimed by this one (takes the lock)."""
    with claims.lock():
        stale = claims.stale(study.get_trials(deepcopy=False))
        if stale:
            claims.claim(store, stale)
            driver.running |= {t.number for t in stale}
            driver.write()
    return stale


def trial_of(study: Any, frozen: Any) -> Any:
    """The live :class:`optuna.trial.Trial` of a RUNNING frozen trial (to tell it)."""
    import optuna

    # optuna has no public way to re-open a RUNNING trial by number; Trial(study, id) is
    # what Study.ask builds.
    return optuna.trial.Trial(study, frozen._trial_id)


def tell(search: SearchStudy, study: Any, trial: Any, row: Mapping[str, Any] | pd.Series
         ) -> None:
    """Record one evaluated trial in optuna: reason, constraints, values, state."""
    from optuna.trial import TrialState

    reason = row["fail_reason"]
    if isinstance(reason, str) and reason:
        trial.set_user_attr("fail_reason", reason)
        if bool(row["penalised"]):
            trial.set_user_attr("penalised", True)
    if row["trial_state"] == "COMPLETE":
        cons = [float(row[f"constraint_{c.name}"]) for c in search.constraints]
        if search.constraints:
            if HAS_SET_CONSTRAINT:
                for c, v in zip(search.constraints, cons, strict=True):
                    trial.set_constraint(c.name, v)
            else:  # pragma: no cover - optuna < 5
                trial.set_user_attr("constraints", cons)
        values = [float(row[f"objective_{o.name}"]) for o in search.objectives]
        study.tell(trial, values, state=TrialState.COMPLETE, skip_if_finished=True)
    else:
        study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)


def ask(search: SearchStudy, study: Any, store: Any, claims: Claims, driver: Driver,
        budget: int, k: int) -> list[Any]:
    """Up to ``k`` new trials, never more than the budget allows (under the claims lock:
    the directory's lock, or the database's for a shared storage)."""
    from optuna.trial import TrialState

    distributions = search.distributions
    with claims.lock():
        trials = study.get_trials(deepcopy=False)
        waiting = sum(t.state == TrialState.WAITING for t in trials)
        room = budget - len(trials) + waiting
        k = min(k, room)
        if k <= 0:
            return []
        asked = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in range(k):
                asked.append(study.ask(distributions))
        claims.claim(store, asked)
        driver.running |= {t.number for t in asked}
        driver.write()
    return asked


def repair_missing_rows(search: SearchStudy, study: Any, directory: Location,
                        names: Sequence[str], claims: Claims | None = None) -> None:
    """Write rows for finished trials that have none here: copied from the database for
    a shared storage (trials other machines evaluated), else rebuilt from optuna's record
    for trials never evaluated (a lost task, a driver dead while sampling:
    :func:`pipeline.search.evaluate.rebuilt_failure`), else evaluated again (e.g. deleted
    chunk files).

    The finished trials are listed *before* the rows are read: a trial is told only after
    its row is on disk (and, shared, in the database), so every trial finished at the
    first moment has its row visible at the second, and a batch that another driver tells
    in between is not mistaken for a missing one (and written twice). Drivers of one
    directory do this under its lock (:meth:`Claims.results_lock`), and under it they
    first delete the damaged chunks whose trials are all finished
    (:func:`pipeline.search.storage.remove_settled_damage`): a driver killed between a
    chunk and its checksum leaves one that no later start may delete while drivers
    elsewhere run, since it cannot be told from a write in progress.
    """
    with claims.results_lock() if claims is not None else locked(Path(directory)):
        if claims is not None:
            claims.check()  # as before every write of rows
        finished = [t for t in study.get_trials(deepcopy=False) if t.state.is_finished()]
        remove_settled_damage(directory, {t.number for t in finished})
        stored = stored_trials(directory, ["design_id"])
        have = set(stored["design_id"].astype(int)) if not stored.empty else set()
        missing = sorted((t for t in finished if t.number not in have),
                         key=lambda t: t.number)
        if claims is not None and claims.shared and missing:
            copied = claims.load_rows(search, [t.number for t in missing])
            for i in range(0, len(copied), 256):
                write_trials(search, copied.iloc[i:i + 256], directory)
            got = set(copied["design_id"].astype(int)) if not copied.empty else set()
            missing = [t for t in missing if t.number not in got]
        # trials never evaluated (a lost task, a driver dead while sampling) get their
        # failure row again, as recorded; the others are evaluated again
        rebuilt = {t.number: row for t in missing
                   if (row := rebuilt_failure(search, t)) is not None}
        rows = list(rebuilt.values())
        for i in range(0, len(rows), 256):
            write_trials(search, pd.concat(rows[i:i + 256], ignore_index=True), directory)
        items = [(t.number, p) for t in missing
                 if t.number not in rebuilt and (p := trial_params(t, names)) is not None]
        for i in range(0, len(items), 256):
            write_trials(search, evaluate_trials(search, items[i:i + 256]), directory)
