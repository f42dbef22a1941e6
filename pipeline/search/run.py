"""Running a search: the batched ask / evaluate / store / tell loop and its executors.

:func:`run_search` opens (or resumes) the optuna study of a search under the search lock,
recovers the trials a dead driver left RUNNING, then keeps batches in flight until the
trial budget is asked and told:

1. **ask** a batch of trials (:func:`pipeline.search.trials.ask`, under the file lock, so
   that several drivers on one storage never exceed the budget);
2. **evaluate** it with :func:`pipeline.search.evaluate.evaluate_trials`, in this process
   (``--workers 1``) or as a Dask task (the cluster of :func:`pipeline.cluster.connect`);
3. **store** its rows in one Parquet file (:func:`pipeline.search.storage.write_trials`);
4. **tell** optuna the values, constraints and failure reasons
   (:func:`pipeline.search.trials.tell`).

Rows are written before the tell, so a killed driver loses no evaluated trial. The run
ends with the summary of :mod:`pipeline.search.summary`.
"""

from __future__ import annotations

import contextlib
import errno
import os
import sys
import time
import warnings
from collections.abc import Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import IO, Any, Protocol

import pandas as pd

from pipeline import objstore
from pipeline.cluster import check_interrupt
from pipeline.errors import SearchError, StorageError
from pipeline.search.evaluate import LOST_TASK, evaluate_trials, failed_trials
from pipeline.search.sampler import build_sampler, default_batch_size
from pipeline.search.shared import (
    Claims,
    bind_results,
    check_results_binding,
    connection_errors,
    open_claims,
    unreachable,
)
from pipeline.search.storage import (
    DRIVER_HEARTBEAT,
    MANIFEST,
    MASK,
    Driver,
    Location,
    check_object_store,
    check_storage,
    clear_stale_journal_lock,
    journal_file,
    live_drivers,
    open_manifest,
    open_storage,
    repair_torn_journal,
    storage_label,
    stored_chunks,
    write_trials,
)
from pipeline.search.study import SearchStudy
from pipeline.search.summary import SearchSummary, print_summary, summarize
from pipeline.search.trials import (
    ask,
    check_study,
    claim_stale,
    driver_seed,
    recover_trials,
    repair_missing_rows,
    tell,
    trial_of,
)
from pipeline.storage import (
    damaged_chunks,
    ensure_directory,
    is_remote,
    mark_complete,
    read_json,
    remove_chunk,
    remove_orphan_checksums,
    remove_temporaries,
    results_location,
    storage_error,
)


def run_search(search: SearchStudy, *, trials: int | None = None, storage: str | None = None,
               scheduler: str | None = None, workers: int | None = None,
               results_root: str | Path | None = None, progress: bool = True,
               batch_size: int | None = None, out: IO[str] | None = None) -> SearchSummary:
    """Run (or resume) a search to its trial budget and print a summary.

    Parameters
    ----------
    search : from :func:`load_search`
    trials : total trial budget (default: the file's ``trials``); trials of earlier runs,
        any state, count towards it
    storage : optuna storage URL (default: the one recorded by the first run if it has no
        password, else the journal file ``results/<name>/_optuna.journal``; see
        :func:`open_storage`)
    scheduler : Dask scheduler address (default ``$DASK_SCHEDULER_ADDRESS``)
    workers : local cluster processes (default: all cores); ``1`` evaluates in this
        process without Dask (a sequential, reproducible run)
    results_root : default ``$PIPELINE_RESULTS`` or ``results``; an object-store URL
        (``s3://bucket/prefix``) puts the rows under ``<url>/<name>/`` and then needs a
        ``storage`` outside it (:func:`pipeline.search.storage.check_object_store`)
    progress : show a tqdm progress bar on stderr
    batch_size : trials per evaluation batch (default: the file's, else
        :func:`default_batch_size`)
    out : where the summary goes (default: stdout)

    Returns
    -------
    SearchSummary

    Raises
    ------
    SearchError
        Bad ``trials`` / ``workers`` / ``batch_size``.
    pipeline.storage.StorageError
        Results directory of another definition or storage, unwritable directory, or
        (object-store results) another live driver holding the prefix's lease.
    """
    import optuna

    budget = search.trials if trials is None else trials
    for key, value, low in (("--trials", budget, 1), ("--workers", workers, 1),
                            ("batch_size", batch_size, 1)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                  or value < low):
            raise SearchError(search.source, key, value, f"must be an integer >= {low}")
    out = sys.stdout if out is None else out
    directory = results_location(search, results_root)
    remote = is_remote(directory)
    given = storage
    if not remote:
        check_storage(storage, search, directory)
        check_results_binding(storage, search, directory)
        ensure_directory(Path(directory))
    if storage is None:  # a re-run without --storage uses the storage of the first run
        manifest = objstore.read_json(f"{directory}/{MANIFEST}") if remote \
            else read_json(Path(directory) / MANIFEST)
        recorded = (manifest or {}).get("storage")
        if isinstance(recorded, str) and recorded != storage_label(None, directory) \
                and MASK not in recorded and recorded != ":memory:":
            storage = recorded
    if remote:  # refused before anything is written (the lease comes later)
        check_object_store(storage, search, str(directory))
        check_storage(storage, search, directory)
    if remote or storage != given:
        check_results_binding(storage, search, directory)
    label = storage_label(storage, directory)
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    driver = Driver(directory)
    executor: _Executor | None = None
    claims: Claims | None = None
    try:
        # the cluster first: a scheduler out of reach stops the search before it writes
        executor = _executor(search, scheduler, workers)
        claims = open_claims(storage, search, directory, driver)
        study, store, manifest, stale = _open_study(search, storage, directory, label,
                                                    budget, driver, claims)
        stored = len(study.get_trials(deepcopy=False))
        if stored > budget:  # nothing is asked; trials left running are still finished
            print(f"note: the budget of {budget} trials is below the {stored} already in "
                  f"{label}: no new trial is asked", file=sys.stderr)
        sampler_name = manifest["sampler"]["name"]
        sampler_options = manifest["sampler"]["options"]
        dims = len(search.space)
        batch = batch_size or search.batch_size or default_batch_size(
            sampler_name, sampler_options, budget, dims)
        names = [p.name for p in search.space]
        pending = recover_trials(search, study, directory, stale, names, driver, batch,
                                 claims)
        ran = _loop(search, study, store, claims, directory, driver, executor, budget,
                    batch, pending, progress)
        repair_missing_rows(search, study, directory, names, claims)
        _mark_complete(study, directory)
    except connection_errors() as exc:
        raise unreachable(storage, directory, exc) from None
    except OSError as exc:  # a write of the search's own files (a journal append, the
        # drivers' registry) on a full disk or without permission
        if exc.errno not in WRITE_ERRNOS:
            raise
        what = exc.filename or f"the optuna storage {label} or the results in {directory}"
        raise storage_error(f"cannot write {what}", exc) from None
    finally:
        if executor is not None:
            executor.close()
        if claims is not None:
            claims.close()
        driver.remove()
        optuna.logging.set_verbosity(verbosity)
    try:
        summary = summarize(search, directory, study, label, ran,
                            f"{sampler_name} ({manifest['sampler'].get('why', '')})")
    except connection_errors() as exc:
        raise unreachable(storage, directory, exc) from None
    print_summary(search, summary, out)
    return summary


WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM})
"""Errors of a storage's own writes that say what to fix (space, quota, permissions)."""

SHARED_POLL = 2.0
"""Seconds between two looks at the trials other drivers are running (shared storage)."""


def _others_running(study: Any) -> bool:
    from optuna.trial import TrialState

    return any(t.state == TrialState.RUNNING for t in study.get_trials(deepcopy=False))


def _open_study(search: SearchStudy, storage: str | None, directory: Location, label: str,
                budget: int, driver: Driver, claims: Claims
                ) -> tuple[Any, Any, dict[str, Any], list[Any]]:
    """Open or create the study under the directory's lock and the claims lock, seed the
    sampler, and claim the RUNNING trials no live driver owns.

    Returns the study, its storage, the manifest and the claimed stale trials.
    """
    import optuna

    remote = is_remote(directory)
    with claims.results_lock(), (claims.lock() if claims.shared else contextlib.nullcontext()):
        manifest = open_manifest(search, directory, label, budget)
        live = {} if remote else live_drivers(Path(directory), driver.token)
        if remote:
            # damaged chunk objects go (their rows are rewritten later from the optuna
            # storage like any missing row); drivers of other machines may be writing to
            # a shared prefix: a chunk whose checksum is not there yet is left alone for
            # LEASE_SECONDS
            url = str(directory)
            fs, _ = objstore.filesystem(url)
            for bad in objstore.damaged_chunks(
                    url, objstore.lease_seconds() if claims.shared else None):
                objstore.remove_chunk(fs, bad)
            objstore.remove_orphan_checksums(url)
        elif not live:
            remove_temporaries(Path(directory))
            # damaged trial chunks (bit flips, truncation) go; their rows are rewritten
            # later from the optuna storage like any missing row
            for damaged in damaged_chunks(Path(directory)):
                remove_chunk(damaged)
            remove_orphan_checksums(Path(directory))
            if storage is None:
                clear_stale_journal_lock(Path(directory))
        with claims.schema():
            repair_torn_journal(storage, directory)  # a writer killed mid-record
            store = _open_storage_of_rows(storage, search, directory, label)
            study = optuna.create_study(study_name=search.name, storage=store,
                                        directions=search.directions,  # type: ignore[arg-type]
                                        load_if_exists=True)
        check_study(search, study)
        bind_results(storage, search, study, directory)
        existing = study.get_trials(deepcopy=False)
        if not existing and not study.user_attrs.get("enqueued"):
            for params in search.enqueue:
                study.enqueue_trial(dict(params), user_attrs={"enqueued": True})
            study.set_user_attr("enqueued", True)
        others = bool(live)
        if claims.shared:  # drivers elsewhere are not in this directory's registry
            started = int(study.user_attrs.get("drivers_started", 0))
            study.set_user_attr("drivers_started", started + 1)
            others = others or started > 0
        sampler_name = manifest["sampler"]["name"]
        study.sampler = build_sampler(
            sampler_name, manifest["sampler"]["options"],
            driver_seed(search.seed, sampler_name, len(existing), others, driver.token),
            len(search.objectives), bool(search.constraints))
        stale = claims.stale(existing)
        claims.claim(store, stale)
        driver.running |= {t.number for t in stale}
        driver.write()
    return study, store, manifest, stale


def _mark_complete(study: Any, directory: Location) -> None:
    """Every trial finished (and its row rewritten where it was missing): record in the
    manifest how many rows the results hold, for ``verify`` (a resumed run with a larger
    budget records its own count when it ends)."""
    trials = study.get_trials(deepcopy=False)
    if not trials or not all(t.state.is_finished() for t in trials):
        return
    if is_remote(directory):
        objstore.mark_complete(str(directory), len(trials), MANIFEST)
    else:
        mark_complete(Path(directory), len(trials), MANIFEST)


def _open_storage_of_rows(storage: str | None, search: SearchStudy, directory: Location,
                          label: str) -> Any:
    """The optuna storage of a search, refused when trial rows are stored for the search
    but the storage does not know it (its journal deleted, an empty database): starting
    afresh would silently replace them. A missing journal file is not created first.

    Raises
    ------
    StorageError
    """
    journal = journal_file(storage, directory)
    store = None if journal is not None and not journal.exists() \
        else open_storage(storage, directory)
    if store is not None:
        try:
            store.get_study_id_from_name(search.name)
            return store
        except KeyError:
            pass
    names = stored_chunks(directory)
    if names:
        raise StorageError(
            f"{directory} holds {len(names)} chunk files of trials of search {search.name!r}, "
            f"but its optuna storage {label} has no such search (its journal deleted, or "
            "an empty database): restore the storage to resume, or move the results away "
            "to start the search afresh")
    return store if store is not None else open_storage(storage, directory)


class _Progress:
    """tqdm bar: trials done, best so far, rate."""

    def __init__(self, search: SearchStudy, study: Any, budget: int, enabled: bool):
        from tqdm.auto import tqdm

        done = sum(t.state.is_finished() for t in study.get_trials(deepcopy=False))
        self.search = search
        self.single = len(search.objectives) == 1
        self.maximize = search.objectives[0].direction == "maximize"
        self.best: float | None = None
        self.front = 0
        self.bar = tqdm(total=budget, initial=min(done, budget), unit="trial",
                        desc=search.name, disable=not enabled, dynamic_ncols=True,
                        file=sys.stderr, smoothing=0.1)
        if self.single:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    self.best = float(study.best_value)
            except (ValueError, RuntimeError):
                self.best = None
        self._postfix()

    def _postfix(self) -> None:
        if self.single:
            shown = "-" if self.best is None else f"{self.best:.6g}"
            self.bar.set_postfix_str(f"best {self.search.objectives[0].name}={shown}")
        else:
            self.bar.set_postfix_str(f"feasible={self.front}")

    def update(self, rows: pd.DataFrame) -> None:
        good = rows[(rows["trial_state"] == "COMPLETE") & rows["feasible"].astype(bool)]
        if self.single and not good.empty:
            col = good[f"objective_{self.search.objectives[0].name}"].astype(float)
            v = float(col.max() if self.maximize else col.min())
            if self.best is None or (v > self.best if self.maximize else v < self.best):
                self.best = v
        else:
            self.front += len(good)
        self._postfix()
        self.bar.update(len(rows))

    def close(self) -> None:
        self.bar.close()


def _loop(search: SearchStudy, study: Any, store: Any, claims: Claims, directory: Location,
          driver: Driver, executor: _Executor, budget: int, batch: int,
          pending: list[list[tuple[int, dict[str, Any]]]], progress: bool) -> int:
    """Keep ``executor.slots`` batches in flight until the budget is asked and told.

    Where other drivers may share the storage (:attr:`Claims.coordinated`: the drivers of
    one results directory, or of a shared PostgreSQL) a driver that finds the budget asked
    claims the trials of drivers that died meanwhile (:func:`claim_stale`) and runs them
    too, and it ends only when every trial is finished (polling every
    :data:`SHARED_POLL` seconds), so that no trial is left RUNNING and its results
    directory can be completed with the rows of the others.
    """
    bar = _Progress(search, study, budget, progress)
    in_flight: dict[Any, tuple[list[tuple[int, dict[str, Any]]], dict[int, Any]]] = {}
    ran = 0
    exhausted = False
    try:
        while True:
            check_interrupt()
            while len(in_flight) < executor.slots and (pending or not exhausted):
                if pending:
                    items = pending.pop(0)
                    handles = {n: None for n, _ in items}
                else:
                    asked = ask(search, study, store, claims, driver, budget, batch)
                    if not asked:
                        if claims.coordinated:
                            stale = claim_stale(study, store, claims, driver)
                            pending += recover_trials(search, study, directory, stale,
                                                      [p.name for p in search.space],
                                                      driver, batch, claims)
                            if pending:
                                continue
                        exhausted = True
                        break
                    items = [(t.number, dict(t.params)) for t in asked]
                    handles = {t.number: t for t in asked}
                fut = executor.submit(search, items)
                in_flight[fut] = (items, handles)
            if not in_flight:
                if claims.coordinated and _others_running(study):
                    time.sleep(SHARED_POLL)  # wait for them: they may die and need us
                    driver.heartbeat()
                    exhausted = False
                    continue
                break
            done = executor.wait(list(in_flight), timeout=DRIVER_HEARTBEAT)
            driver.heartbeat()
            for fut in done:
                items, handles = in_flight.pop(fut)
                try:
                    rows = executor.result(fut)
                except Exception as exc:  # a lost task: its trials fail, the search goes on
                    rows = failed_trials(search, items, f"{LOST_TASK}: "
                                         f"{type(exc).__name__}: {exc}")
                claims.check()  # a driver whose lease was taken over writes nothing more
                write_trials(search, rows, directory)
                claims.save_rows(search, rows)
                frozen = None
                for _, row in rows.iterrows():
                    number = int(row["design_id"])
                    trial = handles.get(number)
                    if trial is None:
                        if frozen is None:
                            frozen = {t.number: t for t in study.get_trials(deepcopy=False)}
                        trial = trial_of(study, frozen[number])
                    tell(search, study, trial, row)
                driver.running -= set(handles)
                driver.write()
                ran += len(rows)
                bar.update(rows)
    finally:
        bar.close()
    return ran


# --------------------------------------------------------------------------- executors


class _Executor(Protocol):
    slots: int

    def submit(self, search: Any, items: list[tuple[int, dict[str, Any]]]) -> Any: ...

    def wait(self, futures: Sequence[Any], timeout: float) -> list[Any]: ...

    def result(self, future: Any) -> pd.DataFrame: ...

    def close(self) -> None: ...


class _InProcess:
    """Evaluates each batch at once in this process (``--workers 1``)."""

    slots = 1

    def __init__(self, search: SearchStudy):
        self.search = search

    def submit(self, search: Any, items: list[tuple[int, dict[str, Any]]]) -> Future[Any]:
        fut: Future[Any] = Future()
        try:
            fut.set_result(evaluate_trials(self.search, items))
        except Exception as exc:  # evaluate_trials does not raise for designs
            fut.set_exception(exc)
        return fut

    def wait(self, futures: Sequence[Any], timeout: float) -> list[Any]:
        return [f for f in futures if f.done()]

    def result(self, future: Any) -> pd.DataFrame:
        return future.result()

    def close(self) -> None:
        pass


class _Dask:
    """Batches as Dask tasks on the cluster of :func:`pipeline.cluster.connect`
    (``--scheduler`` / ``$DASK_SCHEDULER_ADDRESS``, else a LocalCluster of ``workers``
    single-threaded processes with BLAS pinned to one thread), as ``run`` does."""

    def __init__(self, search: SearchStudy, scheduler: str | None, workers: int | None):
        from pipeline.cluster import connect, warm_up

        self.stack = contextlib.ExitStack()
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
                self.client, self.where = self.stack.enter_context(connect(scheduler, workers))
            warm_up(self.client)
        except BaseException:  # scheduler unreachable (RunError: status 1), Ctrl-C
            self.stack.close()
            raise
        threads = self.client.nthreads()
        self.slots = max(1, sum(threads.values()))
        self.search_future = self.client.scatter(search, broadcast=True)

    def submit(self, search: Any, items: list[tuple[int, dict[str, Any]]]) -> Any:
        return self.client.submit(evaluate_trials, self.search_future, items, pure=False,
                                  retries=1)

    def wait(self, futures: Sequence[Any], timeout: float) -> list[Any]:
        # distributed.wait needs a default client; poll the futures of ours instead
        deadline = time.monotonic() + timeout
        pause = 0.001
        while True:
            done = [f for f in futures if f.done()]
            if done or time.monotonic() > deadline:
                return done
            time.sleep(pause)
            pause = min(2 * pause, 0.02)

    def result(self, future: Any) -> pd.DataFrame:
        return future.result()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.stack.close()


def _executor(search: SearchStudy, scheduler: str | None, workers: int | None) -> _Executor:
    address = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
    if address is None and workers == 1:
        return _InProcess(search)
    return _Dask(search, address, workers)
