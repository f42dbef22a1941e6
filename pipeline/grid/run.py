"""Running a study on Dask: only the missing chunks, bounded in flight, resumable.

:func:`run_study` is the entry point (``python -m pipeline run STUDY.toml``). Each Dask
task builds one chunk's designs from the study definition, evaluates them into an Arrow
table (:func:`pipeline.evaluate.evaluate_table`) and writes the chunk's Parquet file itself, on
the worker; only a few numbers travel back. The driver keeps at most ``max_in_flight``
futures, so its memory does not grow with the grid.

Cluster
-------
:func:`pipeline.cluster.connect`: an existing scheduler or a local cluster of
single-threaded worker processes (one per core by default).

Failures
--------
A worker that dies mid-task is replaced by its nanny and the scheduler reruns the task
elsewhere; a task lost more often than dask allows (``KilledWorker``) or to a broken
connection is resubmitted up to ``max_attempts`` times. A deterministic failure (bad
design, disk full, unwritable directory) stops the run with a :class:`StorageError` or
:class:`RunError` whose message says what to do; finished chunks stay on disk and the
same command resumes.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa

from pipeline import objstore, storage
from pipeline.cluster import check_interrupt, connect, warm_up
from pipeline.errors import RunError, StorageError, StudyError
from pipeline.grid.study import Study

PROBE_DESIGNS = 4
FATAL = (StudyError, StorageError, ValueError, TypeError, KeyError, IndexError,
         AttributeError, AssertionError, ArithmeticError, NotImplementedError, ImportError,
         MemoryError)
"""Exceptions that would fail again on a retry: they stop the run."""

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- the task


@dataclass(frozen=True)
class ChunkStats:
    """What a chunk task sends back: a few numbers, never the results themselves."""

    index: int
    rows: int
    compute_seconds: float
    write_seconds: float
    bytes: int
    worker: str


def evaluate_chunk(study: Study, index: int, frame: pd.DataFrame | None = None
                   ) -> pd.DataFrame:
    """Results of chunk ``index`` (no I/O): design_id, parameters and metrics columns.

    ``frame`` overrides the chunk's designs (used to probe the schema on a few rows).
    """
    from pipeline.evaluate import evaluate_frame

    designs = study.chunk(index) if frame is None else frame
    return evaluate_frame(designs, study.options, **_model_options(study))


def evaluate_chunk_table(study: Study, index: int) -> pa.Table:
    """:func:`evaluate_chunk` as the Arrow table a chunk file stores
    (:func:`pipeline.evaluate.evaluate_table`: no pandas object per list cell)."""
    from pipeline.evaluate import evaluate_table

    return evaluate_table(study.chunk(index), study.options, **_model_options(study))


def _model_options(study: Study) -> dict[str, Any]:
    return {"method": study.method, "quadrature_order": study.quadrature_order,
            "mode_shapes": study.mode_shapes}


def compute_chunk(study: Study, index: int, directory: str,
                  reference: pa.Schema | None = None) -> ChunkStats:
    """The Dask task: build chunk ``index``, evaluate it, write its Parquet file."""
    t0 = time.perf_counter()
    result = evaluate_chunk_table(study, index)
    t1 = time.perf_counter()
    if objstore.is_remote(directory):
        written = objstore.write_chunk(result, study, index, directory, reference)
    else:
        written = storage.write_chunk(result, study, index, Path(directory), reference)
    t2 = time.perf_counter()
    return ChunkStats(index, written.rows, t1 - t0, t2 - t1, written.bytes, _worker_name())


@dataclass
class _Totals:
    """Running totals of finished chunks (constant memory, whatever the study size)."""

    chunks: int = 0
    rows: int = 0
    bytes: int = 0
    worker_seconds: float = 0.0
    resubmitted: int = 0

    def add(self, stats: ChunkStats) -> None:
        self.chunks += 1
        self.rows += stats.rows
        self.bytes += stats.bytes
        self.worker_seconds += stats.compute_seconds + stats.write_seconds


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


def probe_schema(study: Study) -> pa.Schema | None:
    """Arrow schema of a few evaluated designs: every chunk file is cast to it, so the
    dataset has one schema even when a column happens to be all-null in some chunk."""
    for index in range(study.n_chunks):
        start, stop = study.chunk_range(index)
        head = study.designs(range(start, min(stop, start + PROBE_DESIGNS * 50)))
        if len(head):
            result = evaluate_chunk(study, index, head.head(PROBE_DESIGNS))
            schema = storage.to_table(result).schema.remove_metadata()
            return _declared_types(schema, study.options.n_sets)
    return None


def _declared_types(schema: pa.Schema, n_sets: int) -> pa.Schema:
    """Replace probed metric types by those the metrics module declares (a list column
    that is empty in every probed row would otherwise be inferred as list<null>)."""
    from pipeline import metrics

    declared = getattr(metrics, "metric_schema", None)
    types = {} if declared is None else {f.name: f.type for f in declared(n_sets)}

    def widen(t: pa.DataType) -> pa.DataType:
        # a list column empty in every probed row (e.g. axial frequencies of bending-only
        # designs) is inferred as list<null>: every list column here is numeric
        if pa.types.is_list(t) and pa.types.is_null(t.value_type):
            return pa.list_(pa.float64())
        return t

    return pa.schema([pa.field(f.name, types.get(f.name, widen(f.type))) for f in schema])


# ----------------------------------------------------------------------------- summary


COMPILING_SECONDS = 5.0
"""Checks longer than this were mostly the solver's compilation (a first run), and the
summary says so."""


@dataclass(frozen=True)
class RunSummary:
    """The outcome of :func:`run_study`.

    ``designs_per_second`` counts the designs computed in this run over the compute phase
    (first submission to last result); ``seconds`` is the whole call; ``checks_seconds``
    the checks before the cluster starts (a probe solve of a few designs, which on a
    machine's first run compiles the solver's kernels).
    """

    study: str
    directory: Path
    n_designs: int
    n_chunks: int
    chunks_computed: int
    chunks_reused: int
    chunks_repaired: int
    designs_computed: int
    rows_written: int
    rows_total: int
    bytes_written: int
    seconds: float
    startup_seconds: float
    compute_seconds: float
    checks_seconds: float
    scheduler: str
    workers: int
    resubmitted: int
    worker_compute_seconds: float

    @property
    def designs_per_second(self) -> float:
        return self.designs_computed / self.compute_seconds if self.compute_seconds else 0.0

    @property
    def complete(self) -> bool:
        return self.rows_total == self.n_designs

    def __str__(self) -> str:
        lines = [
            f"study {self.study}: {self.n_designs} designs in {self.n_chunks} chunks; "
            f"{self.designs_computed} computed now ({self.chunks_computed} chunks), "
            f"{self.chunks_reused} chunks already on disk"
            + (f", {self.chunks_repaired} damaged chunks redone" if self.chunks_repaired
               else ""),
            f"time {self.seconds:.1f} s (checks {self.checks_seconds:.1f} s"
            + (", most of it compiling the solver, once per machine"
               if self.checks_seconds > COMPILING_SECONDS else "")
            + f"; cluster start {self.startup_seconds:.1f} s; compute "
            f"{self.compute_seconds:.1f} s): "
            + (f"{self.designs_per_second:,.0f} designs/s" if self.designs_computed
               else "nothing left to compute"),
            f"rows written {self.rows_written} ({self.bytes_written / 2**20:.1f} MiB); "
            f"{self.rows_total} of {self.n_designs} rows in {self.directory}"
            + ("" if self.complete else " (incomplete)"),
            f"scheduler {self.scheduler}"
            + (f", {self.workers} worker threads" if self.workers else "")
            + (f", {self.resubmitted} tasks resubmitted" if self.resubmitted else ""),
        ]
        return "\n".join(lines)


# ------------------------------------------------------------------------------ cluster


def run_study(study: Study, scheduler: str | None = None, workers: int | None = None,
              progress: bool = True, *, results_root: str | Path | None = None,
              processes: bool = True, max_in_flight: int | None = None,
              max_attempts: int = 3, connect_timeout: float = 20.0) -> RunSummary:
    """Compute every missing chunk of ``study`` and store it under ``results/<name>/``.

    Parameters
    ----------
    study : from :func:`pipeline.grid.study.load_study`
    scheduler : address of an existing Dask scheduler (default ``$DASK_SCHEDULER_ADDRESS``,
        else a LocalCluster on this machine)
    workers : LocalCluster processes (default: one per core); with an existing cluster,
        wait until it has this many workers
    progress : show a tqdm bar (designs done, rate, ETA) on stderr
    results_root : parent of the study's results directory (default ``$PIPELINE_RESULTS``
        or ``results``)
    processes : LocalCluster of processes (default) or of threads in this process
    max_in_flight : futures outstanding at once (default 2 per worker thread)
    max_attempts : submissions of one chunk before giving up on lost workers
    connect_timeout : seconds to wait for an existing scheduler

    Returns
    -------
    RunSummary (its ``str`` is the end-of-run report)

    Raises
    ------
    StorageError
        Results directory unusable, of another definition, or a write failed (disk full).
    RunError
        Scheduler unreachable, or a chunk failed ``max_attempts`` times.
    KeyboardInterrupt
        Passed on after the cluster is shut down; finished chunks are kept.
    """
    t_start = time.perf_counter()
    remote = objstore.remote_root(results_root)
    directory: Any
    lock: Any
    opener: Any
    complete: Any
    if remote is not None:  # an object store: lease object instead of flock
        objstore.lease_seconds()  # a bad $PIPELINE_LEASE_SECONDS is refused before any work
        directory = f"{remote}/{study.name}"
        opener, complete = objstore.open_results, objstore.mark_complete
    else:
        directory = storage.results_dir(study, results_root)
        opener, complete = storage.open_results, storage.mark_complete
    # everything that can be refused is checked before the first byte is written: the
    # probe solves a few designs of the study, the connection reaches the cluster
    reference = probe_schema(study)
    t_connect = time.perf_counter()
    checks = t_connect - t_start
    with connect(scheduler, workers, processes, connect_timeout) as (client, where):
        startup = time.perf_counter() - t_connect
        if remote is not None:
            lock = objstore.Lease(directory)
        else:
            storage.ensure_directory(directory)
            lock = storage.RunLock(directory)
        with lock:
            state = opener(study, directory)
            missing = _missing_chunks(study, state.done)
            first = next(missing, None)
            if first is None:
                complete(directory, state.rows)
                return _summary(study, state, _Totals(), t_start, checks, startup, 0.0,
                                f"{where} (nothing to do)", 0)
            t_warm = time.perf_counter()
            warm_up(client)
            threads = max(1, sum(client.nthreads().values()))
            startup += time.perf_counter() - t_warm
            limit = max_in_flight or 2 * threads
            t_compute = time.perf_counter()
            # on an object store, the lease must stay ours: checked before every submission
            # and after every result (the chunks in flight may still land, at most `limit`)
            guard = None if remote is None else lambda: lock.check(
                "re-run to check the results and resume")
            totals = _drive(client, study, directory, reference, _chain(first, missing),
                            limit, max_attempts, progress, state.rows, guard)
            compute = time.perf_counter() - t_compute
            if remote is None:
                storage.remove_temporaries(directory)  # left by a worker killed mid-write
            else:
                lock.check("re-run to check the results and resume")
            summary = _summary(study, state, totals, t_start, checks, startup, compute,
                               where, threads)
            if summary.complete:
                _check_visible(directory, remote is not None, len(state.done) + totals.chunks)
                complete(directory, summary.rows_total)
    return summary


def _check_visible(directory: Any, remote: bool, expected: int) -> None:
    """Refuse to mark results complete unless the driver sees every chunk the workers
    reported written: a worker on another machine writes a local results directory on
    its own disk.

    Raises
    ------
    StorageError
        Fewer sound chunk files (objects) than ``expected`` where the driver looks.
    """
    if remote:  # whole objects: seen is sound
        seen = len(objstore.chunk_objects(directory)[1])
    else:  # a file cut short after its worker wrote it has no footer
        seen = sum(storage.chunk_footer(f) is not None for f in storage.chunk_files(directory))
    if seen < expected:
        raise StorageError(
            f"the workers reported {expected} chunks written to {directory}, but this "
            f"machine sees {seen} sound ones: a chunk file was removed or damaged while "
            "the run ran (run it again: those chunks are recomputed), or the workers write "
            "where the driver does not look (a worker on another machine writes its own "
            "disk: give every machine the same results directory, a shared file system, or "
            "an object store, --results s3://..., then run again)")


def _chain(first: int, rest: Iterator[int]) -> Iterator[int]:
    yield first
    yield from rest


def _missing_chunks(study: Study, done: Mapping[int, int]) -> Iterator[int]:
    """Chunk indices still to compute (lazily; empty chunks of a skip study are passed)."""
    for index in range(study.n_chunks):
        if index not in done and study.chunk_design_count(index) > 0:
            yield index


def _drive(client: Any, study: Study, directory: Path, reference: pa.Schema | None,
           todo: Iterator[int], limit: int, max_attempts: int, progress: bool,
           initial: int, guard: Callable[[], None] | None = None) -> _Totals:
    """Submit chunks with at most ``limit`` in flight; resubmit lost ones; stop on fatal.

    ``guard`` is called before every submission and after every result; what it raises
    stops the run (the futures in flight are cancelled)."""
    from distributed import as_completed
    from tqdm.auto import tqdm

    token = secrets.token_hex(4)
    attempts: dict[int, int] = {}
    owner: dict[str, int] = {}
    totals = _Totals()
    queue = as_completed(loop=client.loop)
    bar = tqdm(total=study.n_designs, initial=initial, unit="design", unit_scale=True,
               smoothing=0.05, dynamic_ncols=True, disable=not progress, file=sys.stderr,
               desc=study.name)

    def submit(index: int) -> None:
        attempts[index] = attempts.get(index, 0) + 1
        fut = client.submit(compute_chunk, study, index, str(directory), reference,
                            key=f"chunk-{index:06d}-{token}-{attempts[index]}")
        owner[fut.key] = index
        queue.add(fut)

    def top_up() -> None:
        while queue.count() < limit:
            if guard is not None:
                guard()
            index = next(todo, None)
            if index is None:
                return
            submit(index)

    try:
        top_up()
        for fut in queue:
            check_interrupt()
            if guard is not None:
                guard()
            index = owner.pop(fut.key)
            if fut.status == "finished":
                result: ChunkStats = fut.result()
                totals.add(result)
                attempts.pop(index, None)
                bar.update(result.rows)
            else:
                exc = _exception(fut)
                if isinstance(exc, (StudyError, StorageError)):
                    raise exc
                if isinstance(exc, FATAL):
                    raise RunError(f"chunk {index} of study {study.name} failed: "
                                   f"{type(exc).__name__}: {exc}") from exc
                if attempts[index] >= max_attempts:
                    raise RunError(f"chunk {index} of study {study.name} was lost "
                                   f"{attempts[index]} times ({type(exc).__name__}: {exc}); "
                                   f"finished chunks are kept: re-run to resume") from exc
                log.warning("chunk %d lost (%s); resubmitting", index, exc)
                totals.resubmitted += 1
                submit(index)
            fut.release()
            top_up()
    except BaseException:
        with contextlib.suppress(Exception):
            client.cancel(list(queue.futures))
        raise
    finally:
        bar.close()
    return totals


def _exception(fut: Any) -> BaseException:
    try:
        exc = fut.exception(timeout=30)
    except (KeyboardInterrupt, SystemExit):  # Ctrl-C while waiting: not the chunk's error
        raise
    except BaseException as err:  # cancelled futures raise here
        return err
    return exc if exc is not None else RunError(f"task ended with status {fut.status}")


def _summary(study: Study, state: storage.ResultState, totals: _Totals, t_start: float,
             checks: float, startup: float, compute: float, where: str,
             threads: int) -> RunSummary:
    return RunSummary(
        study=study.name, directory=state.directory, n_designs=study.n_designs,
        n_chunks=study.n_chunks, chunks_computed=totals.chunks,
        chunks_reused=len(state.done), chunks_repaired=len(state.removed),
        designs_computed=totals.rows, rows_written=totals.rows,
        rows_total=state.rows + totals.rows, bytes_written=totals.bytes,
        seconds=time.perf_counter() - t_start, startup_seconds=startup,
        compute_seconds=compute, checks_seconds=checks, scheduler=where, workers=threads,
        resubmitted=totals.resubmitted, worker_compute_seconds=totals.worker_seconds,
    )
