"""Where a search keeps its state: the results directory, the optuna storage, the lock
and the registry of live drivers.

Results directory layout (``_``-prefixed names are ignored by Parquet readers)::

    results/<study>/
        _search.json          manifest: definition and hash, storage, resolved sampler
        _optuna.journal       default optuna storage (JournalStorage, file backend)
        _search.lock          flock taken to ask / recover trials
        _drivers/<token>.json live drivers and the trials they are running
        _plots/*.png          ``python -m pipeline plot STUDY.toml``
        chunk-<first trial>-<id>.parquet  one file per evaluated batch

Trial rows are written with :func:`pipeline.storage.write_chunk` (atomic, one file per
batch) and read back with :func:`stored_trials`; :func:`open_manifest` writes the
manifest or refuses a
directory of another definition, package version or storage
(:func:`pipeline.storage.check_manifest`); :func:`open_storage` opens
the optuna storage; :func:`locked` serialises drivers; :class:`Driver` and
:func:`live_drivers` tell which RUNNING trials still have a live driver.

Object stores
-------------
With an object-store results root (``--results s3://bucket/prefix``) the rows, their
checksums and the manifest go to ``<url>/<study>/`` (:mod:`pipeline.objstore`: one PUT per
chunk, manifest created by a conditional PUT), while nothing else can live there: an
object store has no lock, no append and no rename, so neither the journal file nor the
``_search.lock`` / ``_drivers/`` registry can. Such a search therefore needs an
explicit ``--storage`` that is a database (``sqlite:///PATH``, ``postgresql://...``) or a
local journal file the user names (``journal:PATH``) (:func:`check_object_store`), and its
drivers coordinate through the lease object ``_run.lock`` of the prefix (one driver) or,
for a PostgreSQL storage, through the database (any number of machines writing to the
same prefix: :mod:`pipeline.search.shared`).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import tempfile
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.dataset as ds

import pipeline
from pipeline import objstore
from pipeline.errors import SearchError, StorageError
from pipeline.search.evaluate import result_schema
from pipeline.search.sampler import resolve_sampler
from pipeline.search.study import SearchStudy
from pipeline.storage import (
    SEARCH_MANIFEST,
    FileLock,
    check_manifest,
    chunk_files,
    damaged_chunks,
    is_remote,
    process_alive,
    process_identity,
    read_json,
    remove_chunk,
    utc_now,
    write_chunk,
    write_json_atomic,
)

MANIFEST = SEARCH_MANIFEST
JOURNAL = "_optuna.journal"
LOCK = "_search.lock"
DRIVERS = "_drivers"
FIGURES = "_plots"
"""Figure folder, the same as :data:`pipeline.plots.grid.PLOTS_DIR` of grid studies."""

STALE_SECONDS = 600.0
"""A driver on another host is presumed dead when its registry file is this old."""

DRIVER_HEARTBEAT = 30.0
"""Seconds between two rewrites of a running driver's registry file (and the longest
wait for a batch before the driver checks in again)."""


# ----------------------------------------------------------------------- trial rows


Location = Path | str
"""A search's results: a local directory or an object-store prefix URL."""


def write_trials(search: SearchStudy, rows: pd.DataFrame, directory: Location
                 ) -> Path | str | None:
    """Write one batch of trial rows atomically; the file is named after its first trial.

    A trial belongs to exactly one batch and a batch's file index is its smallest trial
    number, so two batches never share a file name, and re-writing a batch (a recovered
    one) replaces its file instead of adding rows.
    """
    if rows.empty:
        return None
    numbers = rows["design_id"].to_numpy(dtype=np.int64)
    first, last = int(numbers.min()), int(numbers.max())
    writer = objstore.write_chunk if is_remote(directory) else write_chunk
    written = writer(rows, search, first, directory,  # type: ignore[arg-type]
                     reference=result_schema(search), design_range=(first, last + 1))
    return written.path


def stored_trials(directory: Location, columns: Sequence[str] | None = None, *,
                  verified: bool = False) -> pd.DataFrame:
    """The trial rows stored in a results directory or prefix (only ``columns`` if
    given), or an empty frame.

    With ``verified``, chunk files that fail their checksum are left out with a warning
    (readers such as ``plot`` never crash on a damaged file; the next search run repairs
    it).
    """
    fs: Any = None
    files: list[Any]
    if is_remote(directory):
        fs, files = objstore.chunk_objects(str(directory))
        bad: set[Any] = set(objstore.damaged_chunks(str(directory))) if verified else set()
    else:
        try:
            files = chunk_files(directory)
        except StorageError:
            return pd.DataFrame(columns=list(columns or ["design_id"]))
        bad = set(damaged_chunks(Path(directory))) if verified else set()
    for path in sorted(bad):
        warnings.warn(f"{path} is damaged (checksum or footer): left out; run the "
                      "search again to repair it", stacklevel=2)
    files = [f for f in files if f not in bad]
    if not files:
        return pd.DataFrame(columns=list(columns or ["design_id"]))
    dataset = ds.dataset([str(f) for f in files], format="parquet", filesystem=fs)
    cols = None if columns is None else [c for c in columns if c in dataset.schema.names]
    return dataset.to_table(columns=cols).to_pandas()


def remove_settled_damage(directory: Location, finished: set[int]) -> list[Path | str]:
    """Delete the damaged chunks (no checksum, or a wrong one) all of whose trials are
    finished; their rows are then rewritten like any missing row. Returns what went.

    Call it under the directory's results lock (:meth:`Claims.results_lock`). A writer
    stores a chunk only for trials it still runs (they are told after their rows are
    stored), and rows of finished trials are written only under that lock
    (:func:`pipeline.search.trials.repair_missing_rows`). Another driver finishes a
    writer's trials only once the writer is dead to the others, and a writer that lost
    that standing while alive (lease taken over, database session lost) stops before its
    next write (:meth:`Claims.check`). So such a chunk is no write in progress: its
    writer died between the chunk and its checksum, or its bytes went bad. (What is left
    is a writer losing its standing between its check and its write, milliseconds, while
    another driver both finishes its trials and reaches the end of its run.) A chunk
    whose trial numbers cannot be read, or that holds a trial not finished, is left to
    the start of a later run (:func:`pipeline.objstore.damaged_chunks`).
    """
    import pyarrow.parquet as pq

    fs: Any = None
    if is_remote(directory):
        fs, _ = objstore.filesystem(str(directory))
        damaged: list[Any] = objstore.damaged_chunks(str(directory))
    else:
        damaged = damaged_chunks(Path(directory))
    gone: list[Path | str] = []
    for path in damaged:
        try:
            ids = pq.read_table(str(path), columns=["design_id"], filesystem=fs)
        except (OSError, ValueError, KeyError, pa.ArrowException):  # nothing to judge by
            continue
        if ids.num_rows and set(ids.column(0).to_pylist()) <= finished:
            if fs is None:
                remove_chunk(Path(path))
            else:
                objstore.remove_chunk(fs, str(path))
            gone.append(path)
    return gone


# ------------------------------------------------------------ manifest and storage


def locked(directory: Path) -> contextlib.AbstractContextManager[None]:
    """Wait for, then hold, the search's ``_search.lock`` (a :class:`FileLock`)."""
    return FileLock(directory / LOCK, "driver of this search").held()


def storage_label(url: str | None, directory: Location) -> str:
    """How the storage is recorded and shown: ``journal:PATH`` or the URL, its password
    masked (:func:`masked_url`)."""
    if url is None:
        return f"journal:{directory}/{JOURNAL}"
    return masked_url(url)


MASK = "***"


def masked_url(url: str) -> str:
    """``url`` with its password shown as ``***``, whether given as ``user:PASSWORD@``
    (the password may hold '/' or encoded characters) or as a ``password=`` query
    parameter (any letter case); every other character stays as given (the label of a
    resumed search must match the one recorded)."""
    scheme, sep, rest = url.partition("://")
    if sep:
        netloc = rest.split("?", 1)[0]
        userinfo, at, _ = netloc.rpartition("@")
        if at and ":" in userinfo:
            user = userinfo.split(":", 1)[0]
            rest = f"{user}:{MASK}@" + rest[len(userinfo) + 1:]
        url = scheme + sep + rest
    return re.sub(r"([?&]password=)[^&]*", rf"\1{MASK}", url, flags=re.IGNORECASE)


def check_storage(url: str | None, search: SearchStudy, directory: Location) -> None:
    """Refuse a ``--storage`` that cannot work, before anything is created or recorded.

    Empty or unparsable URLs, a missing database driver, an SQLite file in a missing or
    read-only directory, and a journal path that is a directory are input errors
    (:class:`SearchError`, exit 2); a server that does not answer is a
    :class:`pipeline.errors.RunError` (exit 1). Nothing is written either way.
    """
    if url is None or url == ":memory:":
        return
    label = storage_label(url, directory)

    def bad(problem: str) -> SearchError:
        return SearchError(search.source, "--storage", label, problem)

    if not url.strip():
        raise bad("give an optuna storage URL (sqlite:///PATH, postgresql://..., "
                  "journal:PATH) or leave it out for the journal file in the results")
    journal = journal_path(url)
    if journal is not None:
        _check_file_target(Path(journal).absolute(), bad, "journal")
        return
    import sqlalchemy
    import sqlalchemy.exc

    try:
        parsed = sqlalchemy.engine.make_url(url)
    except (sqlalchemy.exc.ArgumentError, ValueError, TypeError):
        raise bad("not a storage URL: give sqlite:///PATH, postgresql://USER@HOST/DB, "
                  "a journal:PATH or a path ending in .journal") from None
    try:
        parsed.get_dialect()
    except (ValueError, TypeError) as exc:
        raise bad(f"not a usable storage URL ({exc})") from None
    except (sqlalchemy.exc.NoSuchModuleError, ImportError) as exc:
        hint = "for PostgreSQL: pip install 'packet-blades[postgres]' and write " \
               "postgresql+psycopg2://USER@HOST/DB"
        raise bad(f"no database driver for {parsed.drivername!r} ({exc}); {hint}") from None
    if parsed.get_backend_name() == "sqlite":
        file = storage_file(url)
        if file is None:
            raise bad("an in-memory SQLite database cannot hold a search (use :memory:)")
        _check_file_target(file, bad, "sqlite")
        return
    from pipeline.errors import RunError

    if parsed.port is not None and not 1 <= parsed.port <= 65535:
        raise bad(f"port {parsed.port} is not a TCP port (1-65535)")
    try:
        engine = sqlalchemy.create_engine(
            url, connect_args={"connect_timeout": 10} if "postgres" in parsed.drivername
            else {})
        with engine.connect():
            pass
        engine.dispose()
    except (ImportError, ModuleNotFoundError) as exc:
        raise bad(f"no database driver ({exc}); for PostgreSQL: pip install "
                  "'packet-blades[postgres]' and write postgresql+psycopg2://USER@HOST/DB"
                  ) from None
    except (ValueError, TypeError, sqlalchemy.exc.ArgumentError) as exc:
        raise bad(f"not a usable storage URL ({exc})") from None
    except sqlalchemy.exc.SQLAlchemyError as exc:
        first = str(getattr(exc, "orig", None) or exc).strip().splitlines()
        if first and first[0].startswith(("invalid ", "invalid connection option")):
            # libpq refusing the URL itself (sslmode=bogus, an unknown option): input
            raise bad(f"not a usable storage URL ({first[0]})") from None
        raise RunError(f"cannot reach the optuna storage {label}: "
                       f"{first[0] if first else type(exc).__name__}; nothing was "
                       "written") from None


STORAGE_FILE_HEADS = {"sqlite": b"SQLite format 3\x00", "journal": b"{"}
"""How an existing storage file of each kind begins (an SQLite database; a journal of
JSON records)."""


def _check_file_target(path: Path, bad: Any, kind: str) -> None:
    """A storage file must be a (new or existing) regular file in a writable directory,
    and an existing one must be of its ``kind`` ("sqlite" or "journal")."""
    if path.is_dir():
        raise bad(f"{path} is a directory, not a storage file")
    if path.exists() and not path.is_file():
        raise bad(f"{path} is not a regular file")
    if not path.parent.is_dir():
        raise bad(f"the directory {path.parent} does not exist")
    if not os.access(path.parent, os.W_OK | os.X_OK) or (
            path.exists() and not os.access(path, os.W_OK)):
        raise bad(f"cannot write {path} (read-only or no permission)")
    if path.exists():
        head = STORAGE_FILE_HEADS[kind]
        with contextlib.suppress(OSError), open(path, "rb") as fh:
            first = fh.read(len(head))
            if first and first != head:
                raise bad(f"{path} exists and is not an "
                          f"{'SQLite database' if kind == 'sqlite' else 'optuna journal'}")
        return
    try:  # a directory that lets nothing be created in it (/proc), root or not
        probe = tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.name}.")
    except OSError as exc:
        raise bad(f"cannot create files in {path.parent} ({exc.strerror or exc})") from None
    probe.close()


def journal_path(url: str | None) -> str | None:
    """The file of a journal storage URL (``journal:PATH`` or a path ending in ``.journal``
    or ``.log``) as written, else None."""
    if url is not None and (url.startswith("journal:") or url.endswith((".journal", ".log"))):
        return url.removeprefix("journal:")
    return None


def storage_file(url: str | None) -> Path | None:
    """The local file of an SQLite or journal storage URL (absolute), else None (no URL,
    ``:memory:``, a server, an in-memory SQLite database, an unparsable URL)."""
    journal = journal_path(url)
    if journal is not None:
        return Path(journal).absolute()
    if url is None or url == ":memory:":
        return None
    import sqlalchemy
    import sqlalchemy.exc

    try:
        parsed = sqlalchemy.engine.make_url(url)
    except (sqlalchemy.exc.ArgumentError, ValueError, TypeError):
        return None
    if parsed.get_backend_name() != "sqlite" or parsed.database in (None, "", ":memory:"):
        return None
    return Path(parsed.database).absolute()


def open_storage(url: str | None, directory: Location) -> Any:
    """The optuna storage: the journal file under ``directory`` by default.

    ``url`` may be any optuna RDB URL (``sqlite:///...``, ``postgresql://...``), a
    journal file (``journal:PATH`` or a path ending in ``.journal`` / ``.log``), or
    ``:memory:`` (in-process only: no resume, no parallel drivers; for benchmarks).
    """
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    if url is None:
        return JournalStorage(JournalFileBackend(str(Path(directory) / JOURNAL)))
    if url == ":memory:":
        return optuna.storages.InMemoryStorage()
    journal = journal_path(url)
    if journal is not None:
        return JournalStorage(JournalFileBackend(str(Path(journal).absolute())))
    return optuna.storages.RDBStorage(url)


def journal_file(url: str | None, directory: Location) -> Path | None:
    """The journal file of a search's storage (the default one in its results directory,
    or a ``journal:`` URL's), else None (an RDB, ``:memory:``, object-store results)."""
    if url is None:
        return None if is_remote(directory) else Path(directory) / JOURNAL
    journal = journal_path(url)
    return None if journal is None else Path(journal).absolute()


def repair_torn_journal(url: str | None, directory: Location) -> int:
    """Drop a torn last record of a journal storage; returns the bytes dropped.

    A writer killed (or out of disk space) in the middle of appending leaves a last line
    without its newline. optuna's reader skips it, but the next append would follow it on
    the same line and make a record no reader can parse: the search could never be opened
    again. The check runs under optuna's own journal lock, which every append holds, so a
    line without its newline then is not one being written. Only the last record can be
    repaired: a torn record followed by others (a live driver breaking a dead writer's
    lock after optuna's 30 s grace and appending after it) is not, and opening the
    journal then fails.
    """
    from optuna.storages.journal import JournalFileSymlinkLock

    path = journal_file(url, directory)
    if path is None or not path.is_file() or path.stat().st_size == 0:
        return 0
    lock = JournalFileSymlinkLock(str(path))
    lock.acquire()
    try:
        with open(path, "rb+") as fh:
            size = fh.seek(0, os.SEEK_END)
            fh.seek(size - 1)
            if fh.read(1) == b"\n":
                return 0
            keep, block = size, 1 << 16
            while keep > 0:  # back to the last complete record's newline
                start = max(0, keep - block)
                fh.seek(start)
                at = fh.read(keep - start).rfind(b"\n")
                if at >= 0:
                    keep = start + at + 1
                    break
                keep = start
            fh.truncate(keep)
            fh.flush()
            os.fsync(fh.fileno())
        return size - keep
    finally:
        lock.release()


def clear_stale_journal_lock(directory: Path, hold: float = 1.0) -> None:
    """Remove the journal's lock file left by a killed driver (call when none is alive).

    optuna's symlink lock is held only while one log line is appended (milliseconds); a
    killed holder leaves it behind and every later writer would wait its 30 s grace
    period. A lock that is still the same file after ``hold`` seconds is stale (another
    reader of the journal, e.g. optuna-dashboard, would have released it by then).
    """
    lock = directory / (JOURNAL + ".lock")
    with contextlib.suppress(OSError):
        if not os.path.lexists(lock):
            return
        before = os.lstat(lock)
        time.sleep(max(0.0, hold - (time.time() - before.st_mtime)))
        after = os.lstat(lock)
        if (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns):
            lock.unlink()


def stored_chunks(directory: Location) -> list[Any]:
    """The chunk files (or object paths) a search's results directory (or prefix) holds."""
    if is_remote(directory):
        return list(objstore.chunk_objects(str(directory))[1])
    return list(chunk_files(directory))


def open_manifest(search: SearchStudy, directory: Location, label: str,
                  budget: int) -> dict[str, Any]:
    """Create the manifest, or check that the directory (or prefix) holds this search.

    Call it under the search's lock. On an object store the manifest is created by a
    conditional PUT: of drivers racing to create it one wins, the others check its.
    """
    remote = is_remote(directory)
    where = f"{directory}/{MANIFEST}" if remote else None
    manifest = objstore.read_json(str(where)) if where else \
        read_json(Path(directory) / MANIFEST, "search")
    if manifest is None:
        if stored_chunks(directory):
            raise StorageError(f"{directory} holds Parquet files but no {MANIFEST}: it is not "
                               "this search's results directory (a grid study of the same "
                               "name?). Move it away or rename the search.")
        name, options, why = resolve_sampler(search, budget)
        manifest = {
            "kind": "search", "study": search.name,
            "definition_hash": search.definition_hash,
            "package_version": pipeline.__version__,
            "study_file": search.source if search.path is None
            else str(Path(search.source).absolute()),
            "study_file_sha256": search.file_sha256, "created": utc_now(),
            "storage": label,
            "sampler": {"name": name, "options": options, "why": why},
            "objectives": search.objective_names, "directions": search.directions,
            "constraints": [c.name for c in search.constraints],
            "definition": search.definition,
        }
        if where is None:
            write_json_atomic(Path(directory) / MANIFEST, manifest)
            return manifest
        if objstore.create_json(where, manifest):
            return manifest
        manifest = objstore.read_json(where) or {}  # another driver created it meanwhile
    check_manifest(search, directory, manifest, kind="search",  # type: ignore[arg-type]
                   storage=label)
    return manifest


def is_search_results(directory: str | Path) -> bool:
    """True when ``directory`` (a local directory or an object-store prefix) holds a
    search's results (has ``_search.json``)."""
    if is_remote(directory):
        return objstore.read_json(f"{directory}/{MANIFEST}") is not None
    return (Path(directory) / MANIFEST).is_file()


def check_object_store(url: str | None, search: SearchStudy, location: str) -> None:
    """Refuse an optuna storage that cannot go with an object-store results prefix.

    The default journal file (``--storage`` left out) would live inside the results, and
    an object store cannot hold an appended, locked journal; ``:memory:`` would forget the
    trials whose rows the prefix keeps. Accepted: a database URL (``sqlite:///PATH``,
    ``postgresql://...``) or a local journal file named by the user (``journal:PATH``).

    Raises
    ------
    SearchError
        Naming ``--storage``, its value and what to give instead (exit status 2).
    """
    journal = journal_path(url)
    if url is None or url == ":memory:" or (journal is not None and is_remote(journal)):
        value = "(not given)" if url is None else url
        raise SearchError(
            search.source, "--storage", value,
            f"results on an object store ({location}) need an optuna storage outside it: "
            "give --storage sqlite:///LOCAL/PATH.db, postgresql+psycopg2://USER@HOST/DB "
            "(drivers on several machines) or journal:LOCAL/PATH.journal; the journal "
            "file cannot live in an object store")


# --------------------------------------------------------------------------- drivers


@dataclass
class Driver:
    """This process's entry in ``_drivers/``: who it is and which trials it is running."""

    directory: Location
    token: str = field(default_factory=lambda: secrets.token_hex(8))
    running: set[int] = field(default_factory=set)
    last_write: float = 0.0

    @property
    def registry(self) -> bool:
        """Whether the entry is a file: not for an object-store prefix, whose drivers are
        known through the lease or the database (:mod:`pipeline.search.shared`)."""
        return not is_remote(self.directory)

    @property
    def path(self) -> Path:
        return Path(self.directory) / DRIVERS / f"{self.token}.json"

    def write(self) -> None:
        if not self.registry:
            self.last_write = time.monotonic()
            return
        (Path(self.directory) / DRIVERS).mkdir(exist_ok=True)
        write_json_atomic(self.path, {**process_identity(), "updated": time.time(),
                                      "running": sorted(self.running)})
        self.last_write = time.monotonic()

    def heartbeat(self) -> None:
        if time.monotonic() - self.last_write > DRIVER_HEARTBEAT:
            self.write()

    def remove(self) -> None:
        if not self.registry:
            return
        with contextlib.suppress(OSError):
            self.path.unlink()


def live_drivers(directory: Path, me: str) -> dict[str, dict[str, Any]]:
    """Live drivers other than ``me``; removes the entries of dead ones (call under lock)."""
    live: dict[str, dict[str, Any]] = {}
    folder = directory / DRIVERS
    if not folder.is_dir():
        return live
    for path in folder.glob("*.json"):
        token = path.stem
        if token == me:
            continue
        try:
            info = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            info = {}
        if isinstance(info, dict) and process_alive(info, STALE_SECONDS):
            live[token] = info
        else:
            with contextlib.suppress(OSError):
                path.unlink()
    return live
