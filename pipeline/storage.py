"""Results on disk: one Parquet file per chunk under ``results/<study>/``.

Layout of a results directory::

    results/<study>/
        _study.json                     manifest: definition, its hash, package version
        _run.lock                       flock held while a run is active (pid, host inside)
        chunk-000000-<chunk id>.parquet one file per chunk, written atomically
        .chunk-...tmp                   a write in progress (hidden; removed if stale)

Readers (``pd.read_parquet(dir)``, pyarrow datasets, DuckDB's ``read_parquet('dir/*.parquet')``,
Polars) skip names starting with ``_`` or ``.``, so the directory reads as one table.

Object stores (``s3://...``, :mod:`pipeline.objstore`) keep the same layout under a
prefix; the fsspec access both modules need (:func:`is_remote`, :func:`filesystem`,
:func:`chunk_objects`) and the in-memory chunk check (:func:`check_chunk_bytes`) live
here, and :func:`load` reads either.

The module is written against two small protocols, not against the study types above it:
:class:`Definition` (what is stored: a grid study or a search) and :class:`Chunked` (a
definition cut into chunks of design ids).

Guarantees
----------
* A chunk file appears only complete: it is written to a hidden temporary file in the same
  directory, fsynced, then :func:`os.replace`'d onto its final name (atomic on POSIX).
* The chunk id is ``sha256(definition hash, chunk index, package version)``: re-running a
  chunk rewrites the same name, so a chunk computed twice (a retried task, a worker that
  outlived its driver) never duplicates rows.
* A directory belongs to one study definition and package version (the manifest). A
  changed definition is **refused** (:class:`StorageError` says to delete the directory
  or to rename the study): old and new results never mix.
* One driver per directory: :class:`FileLock` is an ``flock`` on ``_run.lock``, released
  by the kernel when its holder dies, so a lock left by a killed driver is never "stale"
  and two drivers started together cannot both take it.
* On resume, each chunk file's footer is read; a truncated or corrupt one, or one whose
  row count or chunk id does not match, is removed and recomputed.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import fcntl
import hashlib
import json
import os
import platform
import re
import secrets
import socket
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Protocol

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

import pipeline
from pipeline.errors import StorageError

MANIFEST = "_study.json"
SEARCH_MANIFEST = "_search.json"
"""The manifest of a search's results (:mod:`pipeline.search.storage`)."""
LOCK = "_run.lock"
METADATA_KEY = b"pipeline"
CHUNK_RE = re.compile(r"^chunk-(\d{6,})-([0-9a-f]{20})\.parquet$")
TMP_RE = re.compile(r"^\.chunk-\d{6,}-[0-9a-f]{20}\.parquet\..+\.tmp$")
RESULTS_ENV = "PIPELINE_RESULTS"
CHECKSUMS = "_checksums"
"""Folder of one ``<chunk file>.sha256`` per chunk, written by the chunk's writer right
after the chunk (a chunk without one, or whose bytes no longer match it, is damaged)."""
COMPRESSION = "zstd"


class Definition(Protocol):
    """What the storage needs to know about a definition it stores results of."""

    @property
    def name(self) -> str: ...

    @property
    def path(self) -> Path | None: ...

    @property
    def definition(self) -> Mapping[str, Any]: ...

    @property
    def definition_hash(self) -> str: ...

    @property
    def file_sha256(self) -> str: ...

    @property
    def source(self) -> str: ...

    @property
    def model(self) -> dict[str, Any]: ...


class Chunked(Definition, Protocol):
    """A definition whose designs are cut into chunks of consecutive design ids."""

    @property
    def n_designs(self) -> int: ...

    @property
    def n_enumerated(self) -> int: ...

    @property
    def chunk_size(self) -> int: ...

    @property
    def n_chunks(self) -> int: ...

    def chunk_range(self, index: int) -> tuple[int, int]: ...

    def chunk_design_count(self, index: int) -> int: ...


# ------------------------------------------------------------------------------ naming


_URL_LIKE = re.compile(r"^([A-Za-z][A-Za-z0-9+.-]+):(/*)(.*)$")
RESULTS_SCHEMES = frozenset({"file", "s3", "s3a", "gs", "gcs", "az", "abfs", "abfss"})
"""URL schemes a results root may have: local files and the object stores whose writes
are whole objects (no partial chunk visible). fsspec knows others (ftp, http, zip,
github, ...): read-only, or without those guarantees; they are refused."""


def url_scheme(value: str) -> str | None:
    """The scheme of ``value`` when it is written like a URL of a known kind (a
    :data:`RESULTS_SCHEMES` one with any slashes, or anything with ``://``), else None."""
    url = _URL_LIKE.match(value)
    if url is None:
        return None
    scheme, slashes, _ = url.groups()
    return scheme.lower() if len(slashes) >= 2 or scheme.lower() in RESULTS_SCHEMES else None


def check_results_root(value: str) -> str:
    """A results root as given (``--results``): a local directory, or a URL with ``://``
    and something after it. Refused: the empty string (it would mean the working
    directory), ``s3:/bucket`` (one slash: a local directory named ``s3:``, surely not
    meant), ``s3://`` with no bucket or path, and ``memory://`` (fsspec's memory of one
    process: the workers would write their chunks where no other process sees them).

    Raises
    ------
    StorageError
        Naming the value.
    """
    if not value.strip():
        raise StorageError(f"results root {value!r}: empty; give a directory or a URL such "
                           "as s3://bucket/prefix")
    url = _URL_LIKE.match(value)
    if url is not None:
        scheme, slashes, rest = url.groups()
        if not slashes and scheme.lower() in RESULTS_SCHEMES:  # 's3:bucket': a slip
            raise StorageError(f"results root {value!r}: {scheme}: must be followed by two "
                               f"slashes ({scheme}://...)")
        if len(slashes) >= 2 and scheme.lower() not in RESULTS_SCHEMES | {"memory"}:
            raise StorageError(
                f"results root {value!r}: {scheme}:// cannot hold results with the "
                "guarantees of a run (whole chunks written at once, resumable); give a "
                "directory or an object store URL (" +
                ", ".join(f"{k}://" for k in sorted(RESULTS_SCHEMES - {"file"})) + ")")
        if len(slashes) == 1:  # none ('run:3') may well be a directory's name
            raise StorageError(f"results root {value!r}: {scheme}: must be followed by two "
                               f"slashes ({scheme}://...); a local directory of that name "
                               f"is ./{value}")
        if len(slashes) >= 2 and not rest.strip("/") and not (scheme == "file"
                                                              and len(slashes) > 2):
            raise StorageError(f"results root {value!r}: names no bucket or path after "
                               f"{scheme}://")
        if scheme.lower() == "memory":
            raise StorageError(f"results root {value!r}: memory:// is the memory of one "
                               "process, where the workers' chunks would be lost; give a "
                               "directory or an object store URL such as s3://bucket/prefix")
    return value


def results_root(root: str | Path | None = None) -> Path:
    """Where local results directories live: ``root``, else ``$PIPELINE_RESULTS``, else
    ``results``.

    A ``file://`` URL is its local path. Other URLs (``s3://...``) are object stores, whose
    results are addressed by :func:`results_location` (:mod:`pipeline.objstore`): a
    :class:`StorageError` here, for callers that need a directory.
    """
    value = check_results_root(str(root) if root is not None
                               else os.environ.get(RESULTS_ENV, "results"))
    if value.startswith("file://"):
        return Path(value.removeprefix("file://"))
    if "://" in value:
        raise StorageError(f"results root {value}: an object-store URL where a local "
                           "directory is needed")
    return Path(value)


def results_location(owner: Definition, root: str | Path | None = None) -> Path | str:
    """Where the results of ``owner`` live: ``<url>/<name>`` for an object-store root
    (``root``, else ``$PIPELINE_RESULTS``: see :func:`is_remote`), else the absolute local
    directory of :func:`results_dir`."""
    value = os.environ.get(RESULTS_ENV) if root is None else root
    if is_remote(value):
        return f"{str(value).rstrip('/')}/{owner.name}"
    return results_dir(owner, root)


# ------------------------------------------------------------------ object-store access


OPTIONS_ENV = "PIPELINE_STORAGE_OPTIONS"


def is_remote(root: object) -> bool:
    """True for a results location that is a URL other than ``file://`` (an object store).
    """
    return isinstance(root, str) and "://" in root and not root.startswith("file://")


def json_object(text: str | bytes) -> dict[str, Any]:
    """``json.loads`` of text that must hold a JSON object (ValueError otherwise)."""
    data = json.loads(text)
    if not isinstance(data, dict):
        raise ValueError("not a JSON object")
    return data


def storage_options() -> dict[str, Any]:
    """fsspec storage options from ``$PIPELINE_STORAGE_OPTIONS`` (JSON), else none."""
    text = os.environ.get(OPTIONS_ENV)
    if not text:
        return {}
    try:
        options = json_object(text)
    except ValueError as exc:
        raise StorageError(f"${OPTIONS_ENV} is not a JSON object of fsspec storage "
                           f"options: {exc}") from None
    return options


def filesystem(url: str) -> tuple[Any, str]:
    """The fsspec filesystem of ``url`` and the path inside it."""
    try:
        from fsspec.core import url_to_fs

        return url_to_fs(url, **storage_options())
    except (ImportError, ValueError) as exc:
        raise StorageError(f"cannot open results root {url}: {exc} (for s3:// URLs: "
                           "pip install 'packet-blades[s3]')") from None


def chunk_objects(url: str) -> tuple[Any, list[str]]:
    """The filesystem of an object-store results prefix and the paths of its chunk objects
    (sorted; names starting with ``_`` or ``.`` are skipped, as Parquet readers do)."""
    fs, path = filesystem(url)
    try:
        fs.invalidate_cache(path)
        listing = list(fs.ls(path, detail=False))
    except FileNotFoundError:
        listing = []
    except Exception as exc:  # network, credentials, missing bucket
        raise StorageError(f"cannot list results at {url}: {type(exc).__name__}: "
                           f"{exc}") from None
    return fs, sorted(p for p in listing if p.endswith(".parquet")
                      and not p.rsplit("/", 1)[-1].startswith((".", "_")))


def results_dir(study: Definition, root: str | Path | None = None) -> Path:
    """``<root>/<study name>`` as an absolute path (workers may have another cwd)."""
    return (results_root(root) / study.name).absolute()


def chunk_id(study: Definition, index: int) -> str:
    """Deterministic id of chunk ``index``: hash of definition, index and package version."""
    text = f"{study.definition_hash}\x00{index}\x00{pipeline.__version__}"
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def chunk_filename(study: Definition, index: int) -> str:
    """File name of chunk ``index``: ``chunk-<index>-<chunk id>.parquet``."""
    return f"chunk-{index:06d}-{chunk_id(study, index)}.parquet"


# ---------------------------------------------------------------------------- manifest


def manifest_for(study: Chunked) -> dict[str, Any]:
    """The manifest written when a results directory is first used."""
    return {
        "study": study.name,
        "definition_hash": study.definition_hash,
        "package_version": pipeline.__version__,
        "study_file": _absolute(study),
        "study_file_sha256": study.file_sha256,
        "created": utc_now(),
        "n_designs": study.n_designs,
        "n_enumerated": study.n_enumerated,
        "n_chunks": study.n_chunks,
        "chunk_size": study.chunk_size,
        "complete": False,
        "definition": study.definition,
    }


def read_json(path: Path, what: str = "results directory") -> dict[str, Any] | None:
    """The JSON object in ``path`` (a manifest, a lock holder), ``None`` if there is none.

    Raises
    ------
    StorageError
        When the file exists but cannot be read, or is not a JSON object.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise storage_error(f"cannot read {path}", exc) from None
    try:
        data = json_object(text)
    except ValueError as exc:
        raise StorageError(f"{path} is damaged ({exc}); delete {path.parent} to start the "
                           f"{what} afresh") from None
    return data


def read_manifest(directory: Path, name: str = MANIFEST) -> dict[str, Any] | None:
    """The manifest ``name`` of ``directory``, ``None`` if it has none (:func:`read_json`)."""
    return read_json(directory / name)


def check_manifest(owner: Definition, directory: Path, manifest: Mapping[str, Any], *,
                   kind: str = "study", storage: str | None = None) -> None:
    """Refuse a results directory written for another definition, package version or
    (searches) optuna storage.

    Parameters
    ----------
    owner : what is about to be stored
    directory, manifest : the results directory and its manifest
    kind : ``"study"`` or ``"search"`` (for the message)
    storage : the storage label a search records; ``None`` for grid studies
    """
    if "definition_hash" not in manifest or "package_version" not in manifest:
        raise StorageError(
            f"{directory} holds a manifest without a definition hash or package version: "
            f"it was not written by this "
            f"pipeline (or was damaged); delete {directory} to start the {kind} afresh")
    problems = []
    if manifest.get("definition_hash") != owner.definition_hash:
        problems.append(
            f"a different definition of {kind} {manifest.get('study')!r} (definition "
            f"{str(manifest.get('definition_hash'))[:12]}, from {manifest.get('study_file')}, "
            f"created {manifest.get('created')}); {owner.source} now defines "
            f"{owner.definition_hash[:12]}")
    if manifest.get("package_version") != pipeline.__version__:
        problems.append(f"results of package version {manifest.get('package_version')}; "
                        f"this is version {pipeline.__version__}")
    if storage is not None and manifest.get("storage") != storage:
        problems.append(f"a search stored in {manifest.get('storage')} (this run would use "
                        f"{storage}; pass the same --storage)")
    if problems:
        raise StorageError(
            f"{directory} holds {'; '.join(problems)}. Results of different definitions or "
            f"model versions are never mixed: delete {directory} to recompute, or give the "
            f"changed {kind} a new name (name = \"...\" in the study file).")


def write_json_atomic(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as JSON to ``path`` atomically (temporary file, fsync, replace)."""
    with atomic_file(path, "w") as fh:
        json.dump(data, fh, indent=1, sort_keys=True)


@contextlib.contextmanager
def atomic_file(final: Path, mode: str = "wb") -> Iterator[Any]:
    """An open hidden temporary file beside ``final``; on success it is flushed, fsynced and
    renamed onto ``final`` (atomic), on any error removed. ``final`` always names a
    complete file or none."""
    tmp = final.with_name(f".{final.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, mode, encoding=None if "b" in mode else "utf-8") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(final.parent)


def mark_complete(directory: Path, rows: int, name: str = MANIFEST) -> None:
    """Record in the manifest (``name``: a study's, or :data:`SEARCH_MANIFEST`) that every
    chunk is on disk, holding ``rows`` rows (what :func:`verify_results` then expects)."""
    manifest = read_manifest(directory, name)
    if manifest is None:
        return
    manifest.update(complete=True, rows=rows, completed=utc_now())
    try:
        write_json_atomic(directory / name, manifest)
    except OSError as exc:
        raise storage_error(f"cannot update {directory / name}", exc) from None


# ------------------------------------------------------------------------------ locking


class FileLock:
    """An exclusive ``flock`` on ``path``, the one lock of the package.

    The kernel releases it when the holding process dies, however it dies, so there are no
    stale locks to detect and no window in which two processes both take one. The holder
    writes who it is into the file (for the message another process shows); on release the
    file is removed while still locked, and a process that locked a file someone removed
    meanwhile sees a different inode under the name and tries again.
    """

    def __init__(self, path: Path, what: str = "run of this study"):
        self.path = path
        self.what = what
        self._fd: int | None = None

    def acquire(self, wait: bool = False) -> None:
        """Take the lock; with ``wait=False`` raise :class:`StorageError` if it is held."""
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise storage_error(f"cannot open the lock file {self.path}", exc) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
            except BlockingIOError:
                holder = _holder(fd)
                os.close(fd)
                who = (f" (pid {holder.get('pid')} on {holder.get('host')}, since "
                       f"{holder.get('started')})") if holder.get("pid") else \
                    f" (a process that records no holder holds {self.path})"
                raise StorageError(f"another {self.what} is active{who}; wait for it to "
                                   "finish") from None
            except BaseException:
                os.close(fd)
                raise
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the previous holder removed the file between open and flock
                os.close(fd)
                continue
            try:
                me = json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                 "started": utc_now()}).encode()
                os.ftruncate(fd, 0)
                os.pwrite(fd, me, 0)
            except OSError as exc:
                self._fd = fd
                self.release()
                raise storage_error(f"cannot write the lock file {self.path}", exc) from None
            self._fd = fd
            return

    def release(self) -> None:
        """Remove the file and drop the lock (no-op when not held)."""
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            self.path.unlink()
        with contextlib.suppress(OSError):
            fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None

    @contextlib.contextmanager
    def held(self) -> Iterator[None]:
        """Wait for the lock and hold it for the block (``with lock.held(): ...``)."""
        self.acquire(wait=True)
        try:
            yield
        finally:
            self.release()

    def __enter__(self) -> FileLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def RunLock(directory: Path) -> FileLock:
    """The lock of a study's results directory: ``_run.lock``, one driver at a time."""
    return FileLock(directory / LOCK)


def _holder(fd: int) -> dict[str, Any]:
    with contextlib.suppress(OSError, ValueError):
        data = json.loads(os.pread(fd, 4096, 0) or b"{}")
        if isinstance(data, dict):
            return data
    return {}


def process_start(pid: int) -> float | None:
    """Creation time of process ``pid`` (seconds since the epoch), ``None`` if none runs
    (a zombie, dead but not yet reaped by its parent, runs no more)."""
    try:
        import psutil

        process = psutil.Process(pid)
        if process.status() == psutil.STATUS_ZOMBIE:
            return None
        return float(process.create_time())
    except Exception:  # psutil.NoSuchProcess, AccessDenied, ...
        return None


def pid_namespace() -> str | None:
    """Where this process's pid means something: the boot id and the pid namespace
    (Linux; None elsewhere). Containers that share a host name (host networking) have
    each their own."""
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text(encoding="ascii").strip()
        return f"{boot}/{os.readlink('/proc/self/ns/pid')}"
    except (OSError, UnicodeDecodeError):
        return None


def process_identity() -> dict[str, Any]:
    """Who this process is, as lease and driver records store it for
    :func:`process_alive`: ``host``, ``pid``, ``start`` (its creation time) and
    ``pid_namespace``."""
    pid = os.getpid()
    return {"host": socket.gethostname(), "pid": pid, "start": process_start(pid),
            "pid_namespace": pid_namespace()}


def process_alive(info: Mapping[str, Any], stale_seconds: float) -> bool:
    """Is the process described by ``info`` (:func:`process_identity`, with ``updated``:
    its last heartbeat) still running?

    In this pid namespace of this host by pid and creation time (a reused pid has a later
    one); elsewhere (another host, or another container of this one, whose pids are not
    ours to look up) the heartbeat must be younger than ``stale_seconds``.
    """
    recorded_ns = info.get("pid_namespace")
    elsewhere = info.get("host") != socket.gethostname() or (
        recorded_ns is not None and recorded_ns != pid_namespace())
    if elsewhere:
        return bool(_dt.datetime.now(_dt.UTC).timestamp() - float(info.get("updated", 0.0))
                    < stale_seconds)
    pid = info.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return False
    start = process_start(pid)
    recorded = info.get("start")
    if start is None:
        return False
    return not (isinstance(recorded, (int, float)) and abs(start - recorded) > 1.0)


# ----------------------------------------------------------------------- opening a run


@dataclass(frozen=True)
class ResultState:
    """What is already on disk for a study.

    Attributes
    ----------
    directory : the results directory
    done : chunk index -> rows, for every verified chunk file
    removed : chunk files found damaged (truncated, corrupt, wrong rows) and removed
    stale_temporaries : leftover temporary files removed
    """

    directory: Path
    done: Mapping[int, int]
    removed: tuple[Path, ...]
    stale_temporaries: int

    @property
    def rows(self) -> int:
        return int(sum(self.done.values()))


def open_results(study: Chunked, directory: Path) -> ResultState:
    """Prepare ``directory`` for ``study``: create it, check or write the manifest, clean up
    temporaries, verify existing chunk files (damaged ones are removed).

    Call it while holding the directory's :func:`RunLock`.

    Raises
    ------
    StorageError
        Unwritable or foreign directory, or results of a different definition.
    """
    ensure_directory(directory)
    existing = sorted(p for p in directory.iterdir() if p.suffix == ".parquet"
                      and not p.name.startswith((".", "_")))
    try:
        manifest, damaged = read_manifest(directory), None
    except StorageError as exc:
        manifest, damaged = None, exc
    # a manifest deleted or damaged beside chunks all named as this study's (each name is a
    # hash of its definition, index and package version): written afresh, chunks kept
    ours = manifest is None and _all_chunks_of(study, existing)
    if damaged is not None and not ours:
        raise damaged
    if manifest is None:
        if existing and not ours:
            raise StorageError(
                f"{directory} contains Parquet files but no {MANIFEST}: it was not written "
                f"by this pipeline (or its manifest was deleted). Move or delete it, or give "
                f"the study a new name.")
        try:
            write_json_atomic(directory / MANIFEST, manifest_for(study))
        except OSError as exc:
            raise storage_error(f"results directory {directory} is not writable",
                                exc) from None
    else:
        check_manifest(study, directory, manifest)

    stale = remove_temporaries(directory)

    done: dict[int, int] = {}
    removed: list[Path] = []
    for path in existing:
        m = CHUNK_RE.match(path.name)
        if m is None:
            raise StorageError(
                f"{path} is not a chunk of this pipeline; delete {directory} to recompute, "
                "or move the file away")
        index = int(m.group(1))
        belongs = index < study.n_chunks and path.name == chunk_filename(study, index)
        rows = verify_chunk(path, study, index) if belongs else None
        if rows is None:  # damaged, or a chunk-named file of no chunk of this study
            remove_chunk(path)
            removed.append(path)
        else:
            done[index] = rows
    remove_orphan_checksums(directory)
    if removed:
        _fsync_dir(directory)
    return ResultState(directory, done, tuple(removed), stale)


def _all_chunks_of(study: Chunked, files: Sequence[Path]) -> bool:
    """Whether ``files`` (at least one) are all named as chunks of ``study``."""
    def named(path: Path) -> bool:
        m = CHUNK_RE.match(path.name)
        return m is not None and int(m.group(1)) < study.n_chunks \
            and path.name == chunk_filename(study, int(m.group(1)))
    return bool(files) and all(named(f) for f in files)


def remove_temporaries(directory: Path) -> int:
    """Delete leftover temporary chunk files (from a killed writer); returns how many.

    Only call it when no writer of this study is active (start and end of a run).
    """
    removed = 0
    for p in directory.iterdir():
        if TMP_RE.match(p.name):
            with contextlib.suppress(OSError):
                p.unlink()
                removed += 1
    return removed


def ensure_directory(directory: Path) -> None:
    """Create ``directory`` (and parents) or raise a :class:`StorageError` saying why not."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise storage_error(f"cannot create results directory {directory}", exc) from None
    if not os.access(directory, os.W_OK | os.X_OK):
        with contextlib.suppress(OSError):
            if os.statvfs(directory).f_flag & os.ST_RDONLY:
                raise StorageError(f"results directory {directory} is on a read-only file "
                                   "system; choose another results root")
        raise StorageError(f"results directory {directory} is not writable (permission "
                           f"denied); choose another results root or fix its permissions")


def verify_chunk(path: Path, study: Chunked, index: int) -> int | None:
    """Rows in a chunk file that is sound and belongs to the study, else ``None``.

    Sound: the file's sha256 equals the one its writer recorded (:func:`sha256_matches`),
    so any flipped bit, zeroed block or truncation is found; it belongs: its footer names
    this chunk id with the expected row count (:func:`chunk_rows`).
    """
    return chunk_rows(path, study, index) if sha256_matches(path) else None


def chunk_footer(source: Path | BinaryIO) -> tuple[int, dict[str, Any]] | None:
    """Rows and provenance of a chunk's footer, ``None`` when it cannot be read."""
    try:
        meta = pq.read_metadata(source)
        prov = json.loads(meta.metadata[METADATA_KEY]) if meta.metadata else None
    except (OSError, ValueError, KeyError, pa.ArrowException):
        return None
    return None if not isinstance(prov, dict) else (int(meta.num_rows), prov)


def chunk_rows(source: Path | BinaryIO, study: Chunked, index: int) -> int | None:
    """Rows of a chunk (a file or an open binary stream) whose footer is readable and
    names chunk ``index`` of ``study`` with its expected row count, else ``None``."""
    footer = chunk_footer(source)
    if footer is None or footer[1].get("chunk_id") != chunk_id(study, index):
        return None
    return footer[0] if footer[0] == study.chunk_design_count(index) else None


def checksum_path(chunk: Path) -> Path:
    """Where the sha256 of ``chunk`` is recorded: ``_checksums/<name>.sha256``."""
    return chunk.parent / CHECKSUMS / f"{chunk.name}.sha256"


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def sha256_matches(path: Path) -> bool:
    """Do the bytes of a chunk file match the sha256 its writer recorded? (False when
    the checksum is missing: a writer stopped between the two files.)"""
    try:
        return checksum_path(path).read_text(encoding="ascii").strip() == file_sha256(path)
    except (OSError, UnicodeDecodeError):
        return False


def check_file(path: Path) -> int | None:
    """Rows of a chunk file whose bytes match its recorded sha256 and whose footer and
    provenance read; ``None`` for a damaged file (or one whose checksum is missing)."""
    footer = chunk_footer(path) if sha256_matches(path) else None
    return None if footer is None else footer[0]


def remove_chunk(path: Path) -> None:
    """Delete a chunk file and its checksum."""
    for p in (path, checksum_path(path)):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def remove_orphan_checksums(directory: Path) -> None:
    """Checksums of chunk files that are gone (a writer killed between the two files)."""
    folder = directory / CHECKSUMS
    if folder.is_dir():
        for p in folder.iterdir():
            if p.name.endswith(".sha256") and not (directory / p.name[:-7]).exists():
                with contextlib.suppress(OSError):
                    p.unlink()


@dataclass(frozen=True)
class Verification:
    """What :func:`verify_results` found: sound chunk files (and their rows), damaged ones,
    and the rows the manifest records for complete results (``expected``; None when it
    records none), of which ``missing`` are in no sound chunk."""

    directory: Path | str
    sound: tuple[Path | str, ...]
    rows: int
    damaged: tuple[Path | str, ...]
    expected: int | None = None
    designs: int | None = None
    """The designs of a study whose results are not complete yet (said, not an error)."""

    @property
    def missing(self) -> int:
        return max(0, self.expected - self.rows) if self.expected is not None else 0

    def __str__(self) -> str:
        head = (f"{self.directory}: {len(self.sound)} chunk files sound ({self.rows} rows), "
                f"{len(self.damaged)} damaged")
        lines = [head, *(f"  damaged: {str(p).rsplit('/', 1)[-1]}" for p in self.damaged)]
        if self.missing:
            lines.append(f"  missing: {self.missing} of the {self.expected} rows the manifest "
                         "records as complete are in no sound chunk (a chunk damaged or "
                         "deleted, or written where this machine does not see it)")
        elif self.expected is None and self.designs is not None and self.rows < self.designs:
            lines.append(f"  incomplete: {self.rows} of the study's {self.designs} designs "
                         "stored (its run has not finished: run it again to complete it)")
        return "\n".join(lines)


def complete_rows(manifest: Mapping[str, Any] | None) -> int | None:
    """The rows a study manifest records when it marked its results complete, else None."""
    if not manifest or manifest.get("complete") is not True:
        return None
    return _count(manifest, "rows")


def _count(manifest: Mapping[str, Any], key: str) -> int | None:
    value = manifest.get(key)
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def check_chunk_bytes(data: bytes, recorded: str | None, study: Chunked | None = None,
                      index: int = -1) -> int | None:
    """Rows of a chunk held in memory (an object read from a store) whose bytes match the
    sha256 its writer recorded (``recorded``; ``None``: missing) and whose footer reads
    (and, given the ``study``, names its chunk ``index`` with the expected rows), else
    ``None``: the in-memory twin of :func:`verify_chunk` / :func:`check_file`."""
    import io

    if recorded is None or recorded.strip() != hashlib.sha256(data).hexdigest():
        return None
    if study is not None:
        return chunk_rows(io.BytesIO(data), study, index)
    footer = chunk_footer(io.BytesIO(data))
    return None if footer is None else footer[0]


def verify_results(directory: Path, study: Chunked | None = None) -> Verification:
    """Check every chunk file of ``directory`` byte for byte against its checksum (and,
    given the ``study``, that it is one of the study's chunks with the expected rows).
    Reads only; the next ``run`` (or ``search``) recomputes what is damaged."""
    sound, damaged, rows = [], [], 0
    for path in chunk_files(directory):
        m = CHUNK_RE.match(path.name)
        if study is not None and m is not None:
            index = int(m.group(1))
            ok = index < study.n_chunks and path.name == chunk_filename(study, index)
            n = verify_chunk(path, study, index) if ok else None
        else:
            n = check_file(path)
        if n is None:
            damaged.append(path)
        else:
            sound.append(path)
            rows += n
    try:
        manifest = (read_manifest(directory) or read_manifest(directory, SEARCH_MANIFEST)) \
            if directory.is_dir() else None
    except StorageError:  # a damaged manifest: the chunks are reported all the same
        manifest = None
    return Verification(directory, tuple(sound), rows, tuple(damaged), complete_rows(manifest),
                        unfinished_designs(manifest))


def unfinished_designs(manifest: Mapping[str, Any] | None) -> int | None:
    """The designs of a grid study whose manifest is not marked complete, else None."""
    if not manifest or manifest.get("complete") is True:
        return None
    return _count(manifest, "n_designs")


def damaged_chunks(directory: Path) -> list[Path]:
    """The chunk files of ``directory`` that fail :func:`check_file` (reads every byte)."""
    return [p for p in chunk_files(directory) if check_file(p) is None]


# ------------------------------------------------------------------------------ writing


@dataclass(frozen=True)
class ChunkWrite:
    """A chunk file on disk: index, rows, bytes and where."""

    index: int
    rows: int
    bytes: int
    path: Path


def provenance(study: Definition, index: int, rows: int, design_range: tuple[int, int]
               ) -> dict[str, Any]:
    """Provenance stored in each chunk file's Parquet metadata under key ``pipeline``."""
    start, stop = design_range
    return {
        "package": "packet-blades",
        "package_version": pipeline.__version__,
        "study": study.name,
        "study_file": _absolute(study),
        "study_file_sha256": study.file_sha256,
        "study_hash": study.definition_hash,
        "model": study.model,
        "store": dict(study.definition["store"]),
        "chunk_index": index,
        "chunk_id": chunk_id(study, index),
        "design_id_range": [start, stop],
        "rows": rows,
        "created": utc_now(),
        "host": socket.gethostname(),
        "versions": _versions(),
        "definition": study.definition,
    }


def to_table(frame: pd.DataFrame | pa.Table, reference: pa.Schema | None = None) -> pa.Table:
    """Arrow table of a result frame (or of a table, :func:`pipeline.evaluate.evaluate_table`),
    conformed to ``reference`` (types of the first chunk).

    Raises
    ------
    StorageError
        If the columns differ from the reference or a column cannot be cast to its type.
    """
    if isinstance(frame, pa.Table):
        return frame if reference is None else conform(frame, reference)
    if reference is not None:
        try:  # the reference schema spares the type inference of the list columns
            return conform(pa.Table.from_pandas(frame, schema=reference, preserve_index=False),
                           reference)
        except (pa.ArrowInvalid, pa.ArrowTypeError, KeyError):
            pass  # columns or types differ: let conform() say how
    table = pa.Table.from_pandas(frame, preserve_index=False)
    return table if reference is None else conform(table, reference)


def conform(table: pa.Table, reference: pa.Schema) -> pa.Table:
    """Cast ``table`` to the reference column order and types (null-typed columns widen)."""
    have, want = set(table.column_names), set(reference.names)
    if have != want:
        raise StorageError(f"result columns changed between chunks: missing "
                           f"{sorted(want - have)}, unexpected {sorted(have - want)}")
    arrays, fields = [], []
    for f in reference:
        col = table.column(f.name)
        if col.type != f.type and not pa.types.is_null(f.type):
            try:
                col = col.cast(f.type)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
                raise StorageError(f"column {f.name!r} is {col.type} in this chunk but "
                                   f"{f.type} in the first: {exc}") from None
        arrays.append(col)
        fields.append(pa.field(f.name, col.type))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=table.schema.metadata))


def write_chunk(frame: pd.DataFrame | pa.Table, study: Definition, index: int, directory: Path,
                reference: pa.Schema | None = None,
                design_range: tuple[int, int] | None = None) -> ChunkWrite:
    """Write chunk ``index`` atomically (temporary file, fsync, rename) with provenance.

    ``design_range`` is the ``[start, stop)`` of design ids the chunk covers (default: the
    study's :meth:`Chunked.chunk_range`; a search batch passes its trial numbers).

    Raises
    ------
    StorageError
        On any OS error (disk full, permission, ...); no partial file is left behind.
    """
    table = chunk_table(frame, study, index, reference, design_range)
    final = directory / chunk_filename(study, index)
    try:
        size = write_parquet_atomic(table, final)
        # the checksum after the chunk: a writer killed in between leaves a chunk without
        # one, which resume treats as damaged (recomputed), never as good
        (directory / CHECKSUMS).mkdir(exist_ok=True)
        with atomic_file(checksum_path(final), "w") as fh:
            fh.write(file_sha256(final) + "\n")
    except OSError as exc:
        raise storage_error(f"cannot write results chunk {final}", exc) from None
    return ChunkWrite(index, table.num_rows, size, final)


def chunk_table(frame: pd.DataFrame | pa.Table, study: Definition, index: int,
                reference: pa.Schema | None = None,
                design_range: tuple[int, int] | None = None) -> pa.Table:
    """The Arrow table of chunk ``index`` as stored: conformed to ``reference``, with its
    provenance (:func:`provenance`) in the schema metadata."""
    table = to_table(frame, reference)
    meta = dict(table.schema.metadata or {})
    if design_range is None:
        design_range = study.chunk_range(index)  # type: ignore[attr-defined]
    prov = provenance(study, index, table.num_rows, design_range)
    meta[METADATA_KEY] = json.dumps(prov).encode()
    return table.replace_schema_metadata(meta)


def dictionary_columns(schema: pa.Schema) -> list[str]:
    """The Parquet column paths written dictionary-encoded: strings and integers, scalar
    or the values of a list column (``harmonics.list.element``).

    Their few distinct values (labels, harmonics, sets, orders, counts) make a small
    dictionary and short indices: on ``grid-million`` chunks 0.5-2 µs a design less to
    write, 6-10 % smaller files, and half the time to read back (on random designs,
    ``solve --designs``, no difference beyond the noise, 3 % smaller). On the float columns the
    attempt costs a third of the write time for nothing. A column with too many distinct
    values falls back to plain encoding by itself (the dictionary page limit); the
    design ids, unique in a chunk, are written plainly from the start.
    """
    def wanted(t: pa.DataType) -> bool:
        return pa.types.is_integer(t) or pa.types.is_string(t) or pa.types.is_large_string(t)

    out = []
    for f in schema:
        if f.name == "design_id":  # unique in a chunk: a dictionary as large as the data
            continue
        if wanted(f.type):
            out.append(f.name)
        elif (pa.types.is_list(f.type) or pa.types.is_large_list(f.type)) \
                and wanted(f.type.value_type):
            out.append(f"{f.name}.list.element")  # the compliant nested names, as written
    return out


def _write_parquet(table: pa.Table, fh: BinaryIO) -> None:
    """Serialise ``table`` into an open binary file (patched in tests to simulate ENOSPC)."""
    pq.write_table(table, fh, compression=COMPRESSION,
                   use_dictionary=dictionary_columns(table.schema),
                   use_compliant_nested_type=True, write_page_checksum=True)


def parquet_bytes(table: pa.Table) -> bytes:
    """``table`` serialised as a Parquet file in memory (for one PUT to an object store)."""
    import io

    buffer = io.BytesIO()
    _write_parquet(table, buffer)
    return buffer.getvalue()


def write_parquet_atomic(table: pa.Table, final: Path) -> int:
    """Write ``table`` to ``final`` through :func:`atomic_file`; returns its size in bytes."""
    with atomic_file(final) as fh:
        _write_parquet(table, fh)
        fh.flush()
        return int(fh.tell())



def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def storage_error(what: str, exc: OSError) -> StorageError:
    reason = exc.strerror or str(exc)
    code = errno.errorcode.get(exc.errno, "") if exc.errno else ""
    hint = {
        "ENOSPC": "free disk space, then re-run the same command: finished chunks are kept",
        "EDQUOT": "free quota, then re-run the same command: finished chunks are kept",
        "EACCES": "fix the permissions or choose another results root",
        "EPERM": "fix the permissions or choose another results root",
        "EROFS": "the file system is read-only: choose another results root",
        "ENOTDIR": "a path component is a file, not a directory",
        "EEXIST": "a file is in the way of the results directory",
    }.get(code, "re-run the same command once the cause is fixed: finished chunks are kept")
    return StorageError(f"{what}: {reason}{f' ({code})' if code else ''}; no partial file "
                        f"was kept; {hint}")


# ------------------------------------------------------------------------------ reading


def chunk_files(path: str | Path) -> list[Path]:
    """The result files of a results directory (sorted), or ``[path]`` for one file."""
    p = Path(path)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise StorageError(f"no results at {p}: run the study first")
    return sorted(f for f in p.iterdir() if f.suffix == ".parquet"
                  and not f.name.startswith((".", "_")))


def load(path: str | Path, columns: Sequence[str] | None = None) -> pd.DataFrame:
    """Results of a study or search as one DataFrame, one row per design, sorted by
    ``design_id``.

    Parameters
    ----------
    path : a results directory (``results/<study>``), one chunk file, or an object-store
        results prefix (``s3://bucket/prefix/<study>``; credentials and endpoint as for
        ``run``: :mod:`pipeline.objstore`)
    columns : only these columns (``design_id`` is always included)

    Returns
    -------
    DataFrame with numpy dtypes for scalars (int64, float64, bool), ``str`` for strings
    and object columns holding 1-D numpy arrays for the list columns (``frequencies``,
    ``harmonics``, ...). The index is a fresh RangeIndex.

    Raises
    ------
    StorageError
        No results there, unreadable files, or a design id stored twice.
    """
    fs: Any = None
    if is_remote(path):
        fs, names = chunk_objects(str(path))
    else:
        names = [str(f) for f in chunk_files(path)]
    if not names:
        raise StorageError(f"no result files in {path}: run the study first")
    cols = None if columns is None else list(dict.fromkeys(["design_id", *columns]))
    try:
        dataset = ds.dataset(names, format="parquet", filesystem=fs)
        if cols is not None:
            cols = [c for c in cols if c in dataset.schema.names]
        table = dataset.to_table(columns=cols)
    except (OSError, pa.ArrowException) as exc:
        raise StorageError(f"cannot read results in {path}: {exc}") from None
    frame = _clean(table)
    if "design_id" in frame.columns:
        if frame["design_id"].duplicated().any():
            dup = frame.loc[frame["design_id"].duplicated(), "design_id"].iloc[0]
            raise StorageError(f"design_id {dup} is stored twice in {path}: the directory "
                               f"mixes result sets; delete it and re-run")
        frame = frame.sort_values("design_id", kind="stable").reset_index(drop=True)
    return frame


def _clean(table: pa.Table) -> pd.DataFrame:
    """Arrow -> pandas with plain dtypes: list columns as object arrays of numpy arrays."""
    data: dict[str, Any] = {}
    for name, col in zip(table.column_names, table.columns, strict=True):
        if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
            values = col.to_numpy(zero_copy_only=False)
            data[name] = pd.Series(values, dtype=object)
        else:
            data[name] = col.to_pandas()
    return pd.DataFrame(data, columns=table.column_names)


def read_provenance(path: str | Path) -> dict[str, Any]:
    """Provenance of a chunk file, or of the first chunk file of a results directory."""
    files = chunk_files(path)
    if not files:
        raise StorageError(f"no result files in {path}")
    try:
        meta = pq.read_metadata(files[0]).metadata or {}
        return dict(json.loads(meta[METADATA_KEY]))
    except (OSError, KeyError, ValueError, pa.ArrowException) as exc:
        raise StorageError(f"{files[0]} has no readable provenance: {exc}") from None


def stored_rows(directory: Path) -> int:
    """Rows on disk according to the chunk footers (cheap)."""
    return sum(pq.read_metadata(f).num_rows for f in chunk_files(directory))


def iter_chunks(path: str | Path, columns: Sequence[str] | None = None
                ) -> Iterator[pd.DataFrame]:
    """Chunk files one at a time (bounded memory for large studies)."""
    for f in chunk_files(path):
        yield _clean(pq.read_table(f, columns=None if columns is None else list(columns)))


# ------------------------------------------------------------------------------- misc


def _absolute(study: Definition) -> str:
    return str(study.path.absolute()) if study.path is not None else study.source


def utc_now() -> str:
    """The current UTC time in ISO 8601, to the second (as stored in manifests)."""
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")




def _versions() -> dict[str, str]:
    import scipy

    return {"python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "pandas": pd.__version__, "pyarrow": pa.__version__}


def definition_json(study: Definition) -> str:
    """The canonical JSON whose sha256 is the study's definition hash."""
    return canonical_json(study.definition)


def plain_value(value: Any) -> Any:
    """A numpy scalar or value as a plain JSON-able Python value."""
    return value.item() if hasattr(value, "item") else value


def plain_list(arr: np.ndarray) -> list[Any]:
    return [plain_value(v) for v in arr]


def canonical_json(obj: Any) -> str:
    """Deterministic JSON: sorted keys, no whitespace, exact float repr, no NaN."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False)
