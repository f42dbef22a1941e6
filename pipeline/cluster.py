"""The Dask cluster a run or a search uses: an existing scheduler or a local cluster.

:func:`connect` yields a ``distributed.Client``: to ``scheduler`` (or
``$DASK_SCHEDULER_ADDRESS``) when given, otherwise to a :class:`distributed.LocalCluster`
of ``workers`` single-threaded processes (default: one per core) started with
``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` and ``MKL_NUM_THREADS`` set to 1 before the
worker processes are spawned (dask's ``distributed.nanny.pre-spawn-environ``, plus the
nanny ``env``), so one worker = one core. Workers of an existing cluster should be started
with the same variables; :func:`connect` warns when they are not. :func:`warm_up` imports
the engine on every worker before the first task.

The local workers also get the C allocator settings of :data:`MALLOC_ENV` in place of
dask's ``MALLOC_TRIM_THRESHOLD_=65536``. Dask's value returns freed memory to the system
at once, and setting it turns off glibc's adaptive mmap threshold, so every array above
128 KiB is mapped afresh and page-faulted in, chunk after chunk: a third of the run's
page faults and about a tenth of a 5-mode chunk's time. Arrays up to 32 MiB (a
5,000-design chunk's largest is ~10 MiB) are reused from the heap instead, and up to
128 MiB of free heap is kept per worker.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import signal
import sys
import threading
import warnings
from collections.abc import Iterator, Mapping
from typing import Any

from pipeline.errors import RunError, UsageError

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
BLAS_ENV: Mapping[str, str] = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                               "MKL_NUM_THREADS": "1"}
MALLOC_ENV: Mapping[str, str] = {"MALLOC_MMAP_THRESHOLD_": str(32 * 2**20),
                                 "MALLOC_TRIM_THRESHOLD_": str(128 * 2**20)}
"""glibc allocator settings of the local workers (module docstring)."""
WORKER_ENV: Mapping[str, str] = {**BLAS_ENV, **MALLOC_ENV}


@contextlib.contextmanager
def _pinned_blas() -> Iterator[None]:
    """BLAS threads = 1 in processes spawned inside the block (restored afterwards), and
    the allocator settings of :data:`MALLOC_ENV` in the dask workers spawned."""
    import dask

    saved = {k: os.environ.get(k) for k in BLAS_ENV}
    os.environ.update(BLAS_ENV)
    try:
        with dask.config.set({f"distributed.nanny.pre-spawn-environ.{k}": v
                              for k, v in WORKER_ENV.items()}):
            yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


ADDRESS_RE = re.compile(r"^(?:(?:tcp|tls|ucx|ws|wss)://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+)"
                        r":(\d{1,5})$")


def check_address(address: str, source: str) -> None:
    """Refuse a scheduler address that is not ``[PROTOCOL://]HOST:PORT`` before dialling it
    (distributed would try to resolve ``garbage`` for 40 s)."""
    m = ADDRESS_RE.match(address)
    if m is None or not 1 <= int(m.group(1)) <= 65535:
        raise UsageError(f"{source}={address!r} is not a Dask scheduler address: give "
                         "tcp://HOST:PORT (e.g. tcp://10.0.0.5:8786)")


_REMEMBERING = threading.Event()
"""Set inside :func:`remembered_interrupts` (the command line): Ctrl-C is remembered."""
_PRESSED = threading.Event()
"""Set when Ctrl-C is pressed while remembering."""


@contextlib.contextmanager
def remembered_interrupts() -> Iterator[None]:
    """Inside the block Ctrl-C (and SIGTERM) raises KeyboardInterrupt, as Python's default
    handler does for Ctrl-C, and is also remembered, so that code which swallows the
    exception (a library's bare
    ``except``, a wait inside distributed) cannot lose it: :func:`check_interrupt` raises
    it again. For the command line; the previous handler is back afterwards. Re-entrant:
    inside an enclosing block (``python -m pipeline`` opens one before its imports) it
    changes nothing, so a press made before stays remembered."""
    if threading.current_thread() is not threading.main_thread() or _REMEMBERING.is_set():
        yield
        return

    def pressed(sig: int, frame: object) -> None:
        _PRESSED.set()
        raise KeyboardInterrupt

    hook = sys.unraisablehook

    def unraisable(info: Any) -> None:
        # a Ctrl-C that lands in a callback from C (llvmlite writing numba's cache while
        # the solver compiles) cannot propagate, and Python would print its traceback as
        # "Exception ignored in ...": remembered instead, it ends the run at the next check
        if info.exc_type is not None and issubclass(info.exc_type, KeyboardInterrupt):
            _PRESSED.set()
            return
        hook(info)

    _PRESSED.clear()
    _REMEMBERING.set()
    previous = signal.signal(signal.SIGINT, pressed)
    # SIGTERM (kill PID, a batch system's stop) ends the command as Ctrl-C does: the
    # cluster closed, "interrupted: rerun the same command to resume", status 130
    terminated = signal.signal(signal.SIGTERM, pressed)
    sys.unraisablehook = unraisable
    try:
        yield
    finally:
        sys.unraisablehook = hook
        signal.signal(signal.SIGINT, signal.SIG_DFL if previous is None else previous)
        signal.signal(signal.SIGTERM, signal.SIG_DFL if terminated is None else terminated)
        _REMEMBERING.clear()
        _PRESSED.clear()


def check_interrupt() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed inside :func:`remembered_interrupts`
    (the run and search loops call it between chunks and batches)."""
    if was_interrupted():
        raise KeyboardInterrupt


def was_interrupted() -> bool:
    """Whether Ctrl-C was pressed inside :func:`remembered_interrupts`. A press can surface
    as another library's error: one landing in llvmlite's cache callback while numba
    compiles is swallowed there, and numba then fails with ``RuntimeError: no compiled
    object yet``; the command line reports such an error as the interruption it is."""
    return _PRESSED.is_set()


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[list[int]]:
    """Hold back Ctrl-C while the local cluster and its client start.

    SIGINT is blocked in this thread while the workers are spawned, so that they inherit
    it blocked: Ctrl-C reaches the driver only (which then closes the cluster) instead of
    every worker printing its own traceback. A SIGINT meanwhile may still be delivered to
    another thread of the driver; the Python handler then only records it (a
    KeyboardInterrupt raised inside distributed's start-up can be swallowed there, leaving
    a run that neither stops nor ends). Yields the list of signals received: the caller
    raises KeyboardInterrupt once the cluster exists, so that it is closed cleanly.
    """
    received: list[int] = []
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - not POSIX
        yield received
        return

    def record(sig: int, frame: object) -> None:
        received.append(sig)
        if _REMEMBERING.is_set():
            _PRESSED.set()
        if len(received) > 1:  # pressed again: the start-up may hang, give up waiting
            raise KeyboardInterrupt

    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, record) if main else None
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield received
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)  # a pending SIGINT runs the recorder
        if main:  # a handler installed outside Python reads as None: restore the default
            signal.signal(signal.SIGINT, signal.SIG_DFL if previous is None else previous)


@contextlib.contextmanager
def connect(scheduler: str | None, workers: int | None, processes: bool = True,
            timeout: float = 20.0) -> Iterator[tuple[Any, str]]:
    """A Dask client: to ``scheduler`` / ``$DASK_SCHEDULER_ADDRESS``, else a LocalCluster.

    Yields
    ------
    (client, description of the scheduler)
    """
    from distributed import Client, LocalCluster

    address = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if address:
        check_address(address, "--scheduler" if scheduler else SCHEDULER_ENV)
        try:
            client = Client(address, timeout=timeout, set_as_default=False)
        except Exception as exc:  # OSError, TimeoutError, CommClosedError, ...
            raise RunError(f"cannot connect to the Dask scheduler at {address}: {exc}") from None
        try:
            if workers:
                try:
                    client.wait_for_workers(workers, timeout=120)
                except TimeoutError:
                    raise RunError(f"the scheduler at {address} has fewer than {workers} "
                                   f"workers after 120 s") from None
            _check_worker_env(client)
            yield client, address
        finally:
            client.close()
        return
    n = workers or _cpu_count()
    if n < 1:
        raise RunError(f"workers must be >= 1, got {n}")
    # worker processes ignore the terminal's Ctrl-C (pipeline._worker): the driver stops them
    kwargs: dict[str, Any] = {"env": dict(WORKER_ENV), "preload": ["pipeline._worker"]} \
        if processes else {}
    cluster: LocalCluster | None = None
    local: Client | None = None
    try:
        with _sigint_deferred() as interrupted:
            with _pinned_blas():
                # no dashboard; the scheduler's HTTP server (its /health, /info, /json,
                # /metrics routes) on a free port of the loopback interface, not on
                # distributed's 8787, which another run or a notebook may hold (":0"
                # alone would listen on every interface)
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=processes,
                                       dashboard_address=None,
                                       scheduler_kwargs={"dashboard_address": HTTP_ADDRESS},
                                       silence_logs=logging.CRITICAL, **kwargs)
            local = Client(cluster, set_as_default=False)
        if interrupted:
            raise KeyboardInterrupt
        yield local, f"LocalCluster {cluster.scheduler_address}"
    except KeyboardInterrupt:
        # closing a cluster mid-task makes distributed log lost heartbeats and
        # connections with tracebacks: nothing a user who pressed Ctrl-C can act on
        for name in ("distributed", "tornado", "asyncio"):
            logging.getLogger(name).setLevel(logging.CRITICAL)
        raise
    finally:
        if local is not None:
            local.close()
        if cluster is not None:
            with _pinned_blas():
                cluster.close()


HTTP_ADDRESS = "127.0.0.1:0"
"""Where a local cluster's scheduler serves its HTTP routes: loopback, a free port."""


def _import_engine() -> str:
    import pyarrow.parquet  # noqa: F401

    import pipeline.evaluate  # noqa: F401

    return os.environ.get("OMP_NUM_THREADS", "")


def warm_up(client: Any) -> None:
    """Import the engine on every worker now (so the first chunks are not slow, and a
    worker that cannot import :mod:`pipeline` is reported before any work is sent)."""
    try:
        client.run(_import_engine)
    except ImportError as exc:
        raise RunError(f"the Dask workers cannot import the pipeline package ({exc}); "
                       f"install it in the workers' environment") from None


LOCAL_WORKERS_PER_CORE = 4
"""A local cluster starts at most this many worker processes a core (``--workers``)."""


def check_cluster_flags(workers: int | None, scheduler: str | None) -> None:
    """Refuse an empty ``--scheduler`` (it used to mean a local cluster) and a local
    cluster of more workers than :data:`LOCAL_WORKERS_PER_CORE` a core (``--workers
    100000`` would start processes until memory runs out); with a scheduler
    (``--scheduler`` or ``$DASK_SCHEDULER_ADDRESS``) ``--workers`` is how many to wait
    for, and any number is allowed.

    Raises
    ------
    UsageError
    """
    if scheduler is not None and not scheduler.strip():  # it would mean a local cluster
        raise UsageError("--scheduler: empty; give [PROTOCOL://]HOST:PORT, or leave it out "
                         "for a local cluster")
    if workers is None or scheduler or os.environ.get(SCHEDULER_ENV):
        return
    top = LOCAL_WORKERS_PER_CORE * _cpu_count()
    if workers > top:
        raise UsageError(f"--workers {workers}: a local cluster on this machine runs at most "
                         f"{top} worker processes ({LOCAL_WORKERS_PER_CORE} a core); give "
                         "--scheduler for a cluster of more")


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _check_worker_env(client: Any) -> None:
    try:
        seen = client.run(lambda: {k: os.environ.get(k) for k in BLAS_ENV})
    except Exception:  # pragma: no cover - diagnostics only
        return
    loose = sorted(w for w, env in seen.items() if any(env.get(k) != "1" for k in BLAS_ENV))
    if loose:
        warnings.warn(f"{len(loose)} Dask workers do not pin BLAS threads to 1 (start them "
                      f"with OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1): "
                      f"they may oversubscribe the cores", RuntimeWarning, stacklevel=3)


# -------------------------------------------------------------------------------- run
