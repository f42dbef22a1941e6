"""Who may ask, run and recover which trials: claims kept locally or in PostgreSQL.

A search's drivers must agree on three things: how many trials are asked (the exact
budget), which RUNNING trials still have a live driver (the others are recovered), and
where each trial's result row is. :func:`open_claims` returns the object that answers
them for a storage:

- :class:`LocalClaims` (journal files, SQLite, ``:memory:``, other RDB URLs): drivers on
  one machine sharing one results directory. The lock is the directory's
  ``_search.lock`` (:func:`pipeline.search.storage.locked`), the live drivers and their
  trials are the ``_drivers/`` registry.
- :class:`LeaseClaims` (an object-store results prefix with any storage but PostgreSQL):
  one driver per prefix, kept by the prefix's lease object ``_run.lock``
  (:class:`pipeline.objstore.Lease`, held for the whole run); every RUNNING trial that
  is not this driver's is stale. A driver whose lease was taken over stops before its
  next write (:meth:`Claims.check`).
- :class:`PostgresClaims` (``postgresql://`` URLs): drivers on any number of machines,
  each with its own results directory, or all writing into one object-store prefix
  (then each trial's row is written there once, by the driver that evaluated or
  recovered it, and the end-of-run repair runs under the database lock, so the prefix
  holds one row per trial overall). Everything else lives in the database:

  * **the lock** is a PostgreSQL advisory lock on the study name, held while counting and
    asking trials, recovering stale ones and setting the study up; the server releases it
    when the holding session ends, so a killed driver never leaves it behind;
  * **liveness**: each driver holds a second advisory lock on its own random id for as
    long as it runs, and tags each trial it asks or recovers with that id (trial system
    attribute :data:`OWNER`). A RUNNING trial is stale when its owner's lock is free
    (the session is gone: at once for a killed process, after the TCP keepalive for a
    machine that vanished, about a minute) or when it has no owner;
  * **schema creation** (optuna's tables and ours) runs under a third advisory lock, so
    drivers started together never create the schema twice;
  * **result rows**: every evaluated row is also stored in the table
    :data:`ROWS_TABLE` (one Arrow IPC record per trial) before the trial is told, so each
    machine copies the rows of trials evaluated elsewhere into its own results
    directory at the end of a run instead of recomputing them.
"""

from __future__ import annotations

import contextlib
import secrets
import zlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

import pandas as pd
import pyarrow as pa

from pipeline import objstore
from pipeline.errors import RunError, StorageError
from pipeline.search.evaluate import result_schema
from pipeline.search.storage import (
    Driver,
    Location,
    is_search_results,
    live_drivers,
    locked,
    open_storage,
    storage_file,
    storage_label,
)
from pipeline.search.study import SearchStudy
from pipeline.storage import FileLock, is_remote, to_table

OWNER = "pipeline_driver"
"""Trial system attribute: the id of the driver that asked or recovered the trial."""

ROWS_TABLE = "pipeline_trial_rows"
"""Table of the result rows of a shared search (study name, trial number, Arrow IPC)."""

_NS_DRIVER = 0x50420001
_NS_CLAIM = 0x50420002
_NS_SCHEMA = 0x50420003
"""First keys of the advisory locks (the second is a driver id, a study key or 0)."""

KEEPALIVE = {"tcp_keepalives_idle": 30, "tcp_keepalives_interval": 10,
             "tcp_keepalives_count": 3}
"""Server-side TCP keepalive of a driver's session: the server drops the session (and its
locks) of a machine that vanished about a minute after it went silent."""


def is_postgres(url: str | None) -> bool:
    """True for a PostgreSQL storage URL (``postgresql://``, ``postgresql+psycopg2://``)."""
    return url is not None and url.split(":", 1)[0].split("+", 1)[0] in ("postgresql",
                                                                         "postgres")


RESULTS_ATTR = "pipeline_results"
"""Study user attribute: the results location of a search kept in a storage whose drivers
coordinate through their results directory (see :func:`check_results_binding`)."""


def binds_results(url: str | None) -> bool:
    """True for a ``--storage`` whose drivers coordinate through their results directory
    (its lock, its registry of running trials: :class:`LocalClaims`, :class:`LeaseClaims`):
    SQLite, a journal file, any database but PostgreSQL. Not for the default journal (it
    lives inside its results), ``:memory:`` (one process) or PostgreSQL (shared by design)."""
    return url is not None and url != ":memory:" and not is_postgres(url)


def check_results_binding(url: str | None, search: SearchStudy, directory: Location) -> None:
    """Refuse, before anything is written, a run whose storage already keeps this search
    for results elsewhere that still hold it.

    Two results directories on one such storage would each count the budget under their
    own lock and take the other's running trials for a dead driver's: trials asked over
    the budget, trials recovered under a live driver, which then fails telling them. The
    first run records its location in the study (:func:`bind_results`); a moved or deleted
    results directory is rebound.

    Raises
    ------
    StorageError
        The recorded location is another one and holds this search (exit status 2).
    """
    if not binds_results(url):
        return
    assert url is not None
    try:
        recorded = _recorded_results(url, search, directory)
    except connection_errors():
        return  # the run reports the unreachable storage when it opens it
    _refuse_elsewhere(url, search, directory, recorded)


def bind_results(url: str | None, search: SearchStudy, study: Any, directory: Location
                 ) -> None:
    """Record ``directory`` as the results of ``study``, or refuse as
    :func:`check_results_binding` does. For a storage file (SQLite, journal) the check
    and the record are one step under a lock beside it, so of two first starts with
    different results directories one is refused."""
    if not binds_results(url):
        return
    assert url is not None
    with storage_file_lock(url):
        recorded = study.user_attrs.get(RESULTS_ATTR)
        _refuse_elsewhere(url, search, directory, recorded if isinstance(recorded, str) else None)
        if recorded != str(directory):
            study.set_user_attr(RESULTS_ATTR, str(directory))


def _refuse_elsewhere(url: str, search: SearchStudy, directory: Location,
                      recorded: str | None) -> None:
    here = str(directory)
    if recorded is None or recorded == here or not is_search_results(recorded):
        return
    root = recorded.rsplit("/", 1)[0] if is_remote(recorded) else str(Path(recorded).parent)
    raise StorageError(
        f"the optuna storage {storage_label(url, directory)} keeps search {search.name!r} "
        f"for the results in {recorded}; the drivers of a search on this storage "
        f"coordinate through one results directory, so run it with --results {root}, or "
        "give these results their own --storage (a PostgreSQL storage shares one search "
        "between results directories)")


def storage_file_lock(url: str | None) -> contextlib.AbstractContextManager[None]:
    """A lock beside an SQLite or journal storage file, held while its schema is created
    and while a search's results are bound to it, so that drivers starting together with
    different results directories do it one at a time (no lock for other storages)."""
    file = storage_file(url)
    if file is None:
        return contextlib.nullcontext()
    return FileLock(file.with_name(file.name + ".pipeline.lock"),
                    "start of a search on this storage").held()


def _recorded_results(url: str, search: SearchStudy, directory: Location) -> str | None:
    """The results location the storage records for ``search``; None when the storage or
    the study does not exist yet (a missing SQLite or journal file is not created)."""
    file = storage_file(url)
    if file is not None and not file.exists():
        return None
    store = open_storage(url, directory)
    try:
        study_id = store.get_study_id_from_name(search.name)
    except KeyError:
        return None
    value = store.get_study_user_attrs(study_id).get(RESULTS_ATTR)
    return value if isinstance(value, str) else None


def connection_errors() -> tuple[type[BaseException], ...]:
    """Exceptions that mean the database went away (or could not be reached)."""
    import optuna
    import sqlalchemy.exc

    return (sqlalchemy.exc.OperationalError, sqlalchemy.exc.InterfaceError,
            optuna.exceptions.StorageInternalError)


def unreachable(url: str | None, directory: Location, exc: BaseException) -> RunError:
    """The error shown when the storage is lost: what happened, what is kept, what to do."""
    first = str(getattr(exc, "orig", None) or exc).strip().splitlines()
    detail = first[0] if first else type(exc).__name__
    return RunError(f"lost the optuna storage {storage_label(url, directory)} ({detail}); "
                    f"every row evaluated so far is kept in {directory}; run the same "
                    "command again once the database is reachable: the search resumes")


class Claims(Protocol):
    """What the search loop needs from its coordination (see the module docstring)."""

    shared: bool
    coordinated: bool
    """Other drivers may run trials of this storage at the same time (the drivers of one
    results directory, or on a shared PostgreSQL): a driver that has asked its budget
    claims the trials of those that died meanwhile, and waits for the live ones before it
    ends, so that no trial is left RUNNING."""

    def lock(self) -> contextlib.AbstractContextManager[None]: ...

    def results_lock(self) -> contextlib.AbstractContextManager[None]:
        """Held while the results are set up or repaired (manifest, damaged chunks,
        missing rows): the drivers writing to the same results must not do it at once."""

    def schema(self) -> contextlib.AbstractContextManager[None]: ...

    def check(self) -> None:
        """Raise :class:`StorageError` when this driver may no longer write its results."""

    def claim(self, store: Any, trials: Sequence[Any]) -> None:
        """Mark ``trials`` as this driver's (call under :meth:`lock`; the caller also adds
        them to its :class:`~pipeline.search.storage.Driver` registry entry)."""

    def stale(self, trials: Sequence[Any]) -> list[Any]: ...

    def save_rows(self, search: SearchStudy, rows: pd.DataFrame) -> None: ...

    def load_rows(self, search: SearchStudy, numbers: Sequence[int]) -> pd.DataFrame: ...

    def close(self) -> None: ...


class LocalClaims:
    """Drivers of one results directory: its lock and its ``_drivers/`` registry."""

    shared = False
    coordinated = True

    def __init__(self, directory: Path, driver: Driver, url: str | None = None):
        self.directory = directory
        self.driver = driver
        self.url = url

    def lock(self) -> contextlib.AbstractContextManager[None]:
        return locked(self.directory)

    def results_lock(self) -> contextlib.AbstractContextManager[None]:
        return locked(self.directory)

    def schema(self) -> contextlib.AbstractContextManager[None]:
        return storage_file_lock(self.url)

    def check(self) -> None:
        pass

    def claim(self, store: Any, trials: Sequence[Any]) -> None:
        """Nothing to record beyond ``driver.running`` (the caller's registry entry)."""

    def stale(self, trials: Sequence[Any]) -> list[Any]:
        from optuna.trial import TrialState

        live = live_drivers(self.directory, self.driver.token)
        owned = {n for info in live.values() for n in info.get("running", [])}
        owned |= self.driver.running
        return [t for t in trials if t.state == TrialState.RUNNING and t.number not in owned]

    def save_rows(self, search: SearchStudy, rows: pd.DataFrame) -> None:
        pass

    def load_rows(self, search: SearchStudy, numbers: Sequence[int]) -> pd.DataFrame:
        return pd.DataFrame()

    def close(self) -> None:
        pass


class LeaseClaims:
    """The one driver of an object-store prefix: its lease (see the module docstring)."""

    shared = False
    coordinated = False

    def __init__(self, url: str, driver: Driver, storage: str | None = None):
        self.driver = driver
        self.storage = storage
        self.lease = objstore.Lease(url, "driver of this search")
        self.lease.acquire()

    def lock(self) -> contextlib.AbstractContextManager[None]:
        return contextlib.nullcontext()  # the lease: no other driver of this prefix

    def results_lock(self) -> contextlib.AbstractContextManager[None]:
        return contextlib.nullcontext()

    def schema(self) -> contextlib.AbstractContextManager[None]:
        return storage_file_lock(self.storage)

    def check(self) -> None:
        self.lease.check("run the search again to resume")

    def claim(self, store: Any, trials: Sequence[Any]) -> None:
        """Nothing to record beyond ``driver.running``."""

    def stale(self, trials: Sequence[Any]) -> list[Any]:
        from optuna.trial import TrialState

        return [t for t in trials if t.state == TrialState.RUNNING
                and t.number not in self.driver.running]

    def save_rows(self, search: SearchStudy, rows: pd.DataFrame) -> None:
        pass

    def load_rows(self, search: SearchStudy, numbers: Sequence[int]) -> pd.DataFrame:
        return pd.DataFrame()

    def close(self) -> None:
        self.lease.release()


class PostgresClaims:
    """Drivers on any machines sharing a PostgreSQL storage (see the module docstring)."""

    shared = True
    coordinated = True

    def __init__(self, url: str, search: SearchStudy, directory: Location | None = None):
        import sqlalchemy
        from sqlalchemy.pool import NullPool

        self.url = url
        self.search = search
        self.directory = directory
        self.key = _int4(zlib.crc32(search.name.encode()))
        self.engine = sqlalchemy.create_engine(url, poolclass=NullPool)
        self.conn = self.engine.connect().execution_options(isolation_level="AUTOCOMMIT")
        for name, value in KEEPALIVE.items():
            self._sql("SELECT set_config(:n, :v, false)", n=name, v=str(int(value)))
        while True:  # a random id no live driver holds
            self.id = _int4(secrets.randbits(32))
            if self._sql("SELECT pg_try_advisory_lock(:a, :b)", a=_NS_DRIVER, b=self.id):
                break
        self._rows: Any = None

    def _sql(self, text: str, **params: Any) -> Any:
        import sqlalchemy

        return self.conn.execute(sqlalchemy.text(text), params).scalar()

    @contextlib.contextmanager
    def _advisory(self, ns: int, key: int) -> Iterator[None]:
        self._sql("SELECT pg_advisory_lock(:a, :b)", a=ns, b=key)
        try:
            yield
        finally:
            with contextlib.suppress(*connection_errors()):
                self._sql("SELECT pg_advisory_unlock(:a, :b)", a=ns, b=key)

    def lock(self) -> contextlib.AbstractContextManager[None]:
        return self._advisory(_NS_CLAIM, self.key)

    def results_lock(self) -> contextlib.AbstractContextManager[None]:
        """The directory's lock, or (drivers of many machines sharing an object-store
        prefix) the database's claims lock."""
        if self.directory is None or is_remote(self.directory):
            return self.lock()
        return locked(Path(self.directory))

    def check(self) -> None:
        """Stop a driver that is no longer alive to the others: its session's advisory
        lock on its id is what tells them (:meth:`stale`), and a session that was lost
        (the server restarted, the network broke for longer than the keepalive) took it
        along, so another driver may be finishing this one's trials already. Called
        before each write of rows; the rows' own writes open connections of their own,
        so without this a driver that lost its session would go on writing.

        Raises
        ------
        RunError
            The session is gone (the server went away: :func:`unreachable`).
        StorageError
            The session no longer holds the lock.
        """
        import sqlalchemy.exc

        lost: tuple[type[BaseException], ...] = (*connection_errors(),
                                                 sqlalchemy.exc.PendingRollbackError)
        try:
            held = self._sql(
                "SELECT EXISTS (SELECT 1 FROM pg_locks WHERE locktype = 'advisory' AND "
                "granted AND pid = pg_backend_pid() AND objsubid = 2 AND "
                "classid::bigint = :a AND objid::bigint = :b)",
                a=_NS_DRIVER & 0xFFFFFFFF, b=self.id & 0xFFFFFFFF)
        except lost as exc:  # the server went away: status 1, as for any lost storage
            raise unreachable(self.url, self.directory or "", exc) from None
        if not held:
            where = storage_label(self.url, self.directory or "")
            raise StorageError(
                f"this driver no longer holds the lock on {where} that tells the other drivers "
                "it is alive (they may be finishing its trials already); it stopped "
                "before its next write: run the search again to resume")

    @contextlib.contextmanager
    def schema(self) -> Iterator[None]:
        """Hold the schema lock: optuna's tables and the rows table are created once."""
        with self._advisory(_NS_SCHEMA, 0):
            self._rows_table().create(self.engine, checkfirst=True)
            yield

    def _rows_table(self) -> Any:
        if self._rows is None:
            import sqlalchemy as sa

            self._rows = sa.Table(ROWS_TABLE, sa.MetaData(),
                                  sa.Column("study", sa.String(512), primary_key=True),
                                  sa.Column("number", sa.Integer, primary_key=True),
                                  sa.Column("row", sa.LargeBinary, nullable=False))
        return self._rows

    def claim(self, store: Any, trials: Sequence[Any]) -> None:
        for t in trials:
            store.set_trial_system_attr(t._trial_id, OWNER, self.id)

    def stale(self, trials: Sequence[Any]) -> list[Any]:
        """RUNNING trials without a live owner (call under :meth:`lock`)."""
        from optuna.trial import TrialState

        dead: dict[int, bool] = {}
        out = []
        for t in trials:
            if t.state != TrialState.RUNNING:
                continue
            owner = t.system_attrs.get(OWNER)
            if not isinstance(owner, int):
                out.append(t)  # asked and left before it was tagged (tags are set under lock)
                continue
            if owner == self.id:
                continue
            if owner not in dead:
                free = bool(self._sql("SELECT pg_try_advisory_lock(:a, :b)", a=_NS_DRIVER,
                                      b=owner))
                if free:
                    self._sql("SELECT pg_advisory_unlock(:a, :b)", a=_NS_DRIVER, b=owner)
                dead[owner] = free
            if dead[owner]:
                out.append(t)
        return out

    def save_rows(self, search: SearchStudy, rows: pd.DataFrame) -> None:
        """Store the rows (one per trial) in :data:`ROWS_TABLE`, replacing older ones."""
        if rows.empty:
            return
        table = to_table(rows, result_schema(search)).replace_schema_metadata(None)
        numbers = [int(n) for n in table.column("design_id").to_pylist()]
        blobs = [_ipc(table.slice(i, 1)) for i in range(table.num_rows)]
        t = self._rows_table()
        with self.engine.begin() as conn:
            conn.execute(t.delete().where(t.c.study == search.name, t.c.number.in_(numbers)))
            conn.execute(t.insert(), [{"study": search.name, "number": n, "row": b}
                                      for n, b in zip(numbers, blobs, strict=True)])

    def load_rows(self, search: SearchStudy, numbers: Sequence[int]) -> pd.DataFrame:
        """The stored rows of trials ``numbers`` (those that have one), as a frame."""
        if not numbers:
            return pd.DataFrame()
        t = self._rows_table()
        tables = []
        with self.engine.connect() as conn:
            wanted = [int(n) for n in numbers]
            for i in range(0, len(wanted), 1000):
                result = conn.execute(t.select().where(t.c.study == search.name,
                                                       t.c.number.in_(wanted[i:i + 1000])))
                tables += [pa.ipc.open_stream(bytes(r.row)).read_all() for r in result]
        if not tables:
            return pd.DataFrame()
        return pa.concat_tables(tables).to_pandas()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.conn.close()
        with contextlib.suppress(Exception):
            self.engine.dispose()


def open_claims(url: str | None, search: SearchStudy, directory: Location,
                driver: Driver) -> Claims:
    """:class:`PostgresClaims` for a PostgreSQL URL, else :class:`LeaseClaims` for an
    object-store prefix (takes its lease), else :class:`LocalClaims`.

    Raises
    ------
    RunError
        The database cannot be reached.
    StorageError
        Another driver holds the prefix's lease, or the store cannot be reached.
    """
    if not is_postgres(url):
        if is_remote(directory):
            return LeaseClaims(str(directory), driver, url)
        return LocalClaims(Path(directory), driver, url)
    assert url is not None
    try:
        return PostgresClaims(url, search, directory)
    except ModuleNotFoundError as exc:
        raise RunError(f"--storage {storage_label(url, directory)} needs the PostgreSQL "
                       f"driver ({exc.name} is not installed): pip install "
                       "'packet-blades[postgres]'") from None
    except connection_errors() as exc:
        first = str(getattr(exc, "orig", None) or exc).strip().splitlines()
        raise RunError(f"cannot reach the optuna storage {storage_label(url, directory)}: "
                       f"{first[0] if first else exc}") from None


def _int4(value: int) -> int:
    """``value`` folded into a signed 32-bit integer (an advisory lock key)."""
    value &= 0xFFFFFFFF
    return value - (1 << 32) if value >= 1 << 31 else value


def _ipc(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return bytes(sink.getvalue().to_pybytes())
