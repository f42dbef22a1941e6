"""Results of a grid study on an object store (``s3://bucket/prefix``, any fsspec URL).

A results root given as a URL (``--results s3://bucket/prefix`` or ``$PIPELINE_RESULTS``)
puts the study's results under ``<url>/<study>/`` with the layout of a local results
directory (:mod:`pipeline.storage`): ``_study.json``, ``_run.lock`` and one
``chunk-<index>-<chunk id>.parquet`` object per chunk, written by the Dask workers
themselves. ``file://`` URLs are plain local paths (:func:`pipeline.storage.results_root`).

Credentials and endpoint come from the environment of the driver *and of every worker*,
never from study files: the usual variables of the store's fsspec driver (for S3
``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``, ``AWS_ENDPOINT_URL``, profiles), or
fsspec storage options as JSON in ``$PIPELINE_STORAGE_OPTIONS``
(e.g. ``{"client_kwargs": {"endpoint_url": "http://127.0.0.1:9000"}}``).

Object stores have no rename, so the guarantees of the local directory are kept
differently:

* **no partial chunk visible**: a chunk is serialised in memory and stored with one PUT;
  an object store makes an object visible only once its upload is complete (a multipart
  upload only at its completion), so readers see the whole chunk or none;
* **one row per design**: chunk names are deterministic (:func:`pipeline.storage.chunk_id`),
  a chunk written twice replaces itself;
* **resume** lists the prefix and checks each chunk object byte for byte against the
  sha256 its writer stored after it (``_checksums/<chunk>.sha256``, as on a local disk),
  then its footer; a damaged chunk, one without a checksum, or one of another size or
  chunk id, is deleted and recomputed; only missing chunks are computed;
* **changed study refused**: the manifest object is checked as a local one is;
* **one driver per prefix**: a lease object ``_run.lock`` created with a conditional PUT
  (``If-None-Match: *``: only one creator wins), holding the driver's host, pid and a
  heartbeat renewed every :data:`LEASE_SECONDS` / 3 by the driver. A lease whose driver
  is dead (same host: by pid; another host: heartbeat older than :data:`LEASE_SECONDS`)
  is taken over by **replacing it with a conditional PUT** ``If-Match: <ETag of the dead
  lease>``: the ETag is read *before* the body that was judged dead, so the replacement
  succeeds only if the object is still that very version; of two takers one wins, the
  other gets ``412 Precondition Failed`` and looks again (then finds a live lease).
  Renewals are ``If-Match: <ETag of our last write>`` too, so a holder that was taken
  over (e.g. after a long pause) learns it at its next renewal instead of overwriting the
  new holder, and stops the run; the release is a ``DELETE`` with ``If-Match``.
  Stores whose fsspec driver cannot send ``If-Match`` (anything but ``s3fs``) fall back
  to delete-then-conditional-create plus a read-back after 0.2 s: there, two takers that
  both judged the same dead lease within that window can still both win.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import math
import os
import secrets
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa

from pipeline.errors import RunError, StorageError
from pipeline.storage import (
    CHECKSUMS,
    CHUNK_RE,
    LOCK,
    MANIFEST,
    OPTIONS_ENV,
    SEARCH_MANIFEST,
    Chunked,
    ChunkWrite,
    Definition,
    ResultState,
    Verification,
    check_chunk_bytes,
    check_manifest,
    check_results_root,
    chunk_filename,
    chunk_objects,
    chunk_table,
    complete_rows,
    filesystem,
    is_remote,
    json_object,
    manifest_for,
    parquet_bytes,
    process_alive,
    process_identity,
    storage_options,
    unfinished_designs,
    utc_now,
)

__all__ = ["LEASE_SECONDS", "OPTIONS_ENV", "Lease", "chunk_objects", "filesystem", "is_remote",
           "lease_seconds", "open_results", "storage_options", "verify_results", "write_chunk"]
LEASE_SECONDS = 60.0
"""A lease whose heartbeat is older than this (driver on another host) is presumed dead;
``$PIPELINE_LEASE_SECONDS`` overrides it (:func:`lease_seconds`)."""
LEASE_ENV = "PIPELINE_LEASE_SECONDS"
MIN_LEASE_SECONDS = 1.0


def lease_seconds() -> float:
    """The lease time in force: ``$PIPELINE_LEASE_SECONDS`` when set, else
    :data:`LEASE_SECONDS`.

    Raises
    ------
    StorageError
        The variable is not a number of seconds >= :data:`MIN_LEASE_SECONDS` (a lease of
        0 s would renew in a busy loop and let every other driver take it over).
    """
    text = os.environ.get(LEASE_ENV)
    if text is None:
        return LEASE_SECONDS
    try:
        value = _lease_time(float(text))
    except ValueError:
        value = None
    if value is None:
        raise StorageError(f"${LEASE_ENV}={text!r}: must be a number of seconds >= "
                           f"{MIN_LEASE_SECONDS:g}")
    return value


def _lease_time(value: object) -> float | None:
    """``value`` as a lease time in seconds (finite, >= :data:`MIN_LEASE_SECONDS`), else
    None."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) \
            and math.isfinite(value) and value >= MIN_LEASE_SECONDS:
        return float(value)
    return None


def remote_root(root: str | os.PathLike[str] | None) -> str | None:
    """The object-store URL of the results root (``root``, else ``$PIPELINE_RESULTS``), or
    ``None`` when results are local."""
    value = os.environ.get("PIPELINE_RESULTS") if root is None else root
    if value is not None:
        check_results_root(str(value))
    return str(value).rstrip("/") if is_remote(value) else None


def _error(what: str, exc: BaseException) -> StorageError:
    return StorageError(f"{what}: {type(exc).__name__}: {exc}; re-run the same command once "
                        "the cause is fixed: finished chunks are kept")


# ------------------------------------------------------------------------------ lease


def _error_chain(exc: BaseException) -> list[BaseException]:
    """``exc`` and its causes and contexts (s3fs raises FileNotFoundError from botocore's
    error, which carries the S3 error code)."""
    chain: list[BaseException] = []
    seen: BaseException | None = exc
    while seen is not None and seen not in chain:
        chain.append(seen)
        seen = seen.__cause__ or seen.__context__
    return chain


def _s3_code(exc: BaseException) -> str:
    response = getattr(exc, "response", None)
    return str(response.get("Error", {}).get("Code", "")) if isinstance(response, dict) else ""


def _precondition_failed(exc: BaseException) -> bool:
    """Did a conditional request fail because the object changed (``412``, or ``409
    ConditionalRequestConflict``: a concurrent conditional write) or vanished (``404``)?
    A missing bucket (also a 404) is not that: it is a wrong URL."""
    chain = _error_chain(exc)
    if any(_s3_code(e) == "NoSuchBucket" for e in chain):
        return False
    for seen in chain:
        if isinstance(seen, FileNotFoundError):
            return True
        response = getattr(seen, "response", None)
        status = response.get("ResponseMetadata", {}).get("HTTPStatusCode") \
            if isinstance(response, dict) else None
        if _s3_code(seen) in ("PreconditionFailed", "ConditionalRequestConflict", "NoSuchKey") \
                or status in (404, 409, 412):
            return True
    return False


class Lease:
    """The lease object ``<prefix>/_run.lock``: one driver per results prefix.

    See the module docstring for the protocol (conditional create, takeover of a dead
    holder's lease by ``If-Match`` on its ETag, ``If-Match`` renewals).

    Parameters
    ----------
    url : the results prefix (the lease is ``<url>/_run.lock``)
    what : what the lease guards, for the message a refused driver shows
    """

    def __init__(self, url: str, what: str = "run of this study"):
        self.seconds = lease_seconds()
        """The lease time of this driver (:func:`lease_seconds`, read once)."""
        self.url = f"{url}/{LOCK}"
        self.what = what
        self.fs, self.path = filesystem(self.url)
        self.token = secrets.token_hex(8)
        self.etag: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.lost = False
        self.renewed = 0.0
        """``time.monotonic()`` of the last write of the lease that reached the store."""
        self.conditional = hasattr(self.fs, "call_s3")
        """True when the store takes ``If-Match`` writes (s3fs): takeover without window."""

    def _body(self) -> bytes:
        return json.dumps({"token": self.token, **process_identity(),
                           "updated": time.time(), "started": utc_now(),
                           "lease_seconds": self.seconds}).encode()

    def holder_seconds(self, holder: Mapping[str, Any]) -> float:
        """The lease time a holder renews by (recorded in its lease; this driver's own
        when it records none or nonsense): another driver is dead only once *its* lease
        time has passed without a heartbeat, whatever this one's."""
        recorded = _lease_time(holder.get("lease_seconds"))
        return self.seconds if recorded is None else recorded

    def _read(self) -> tuple[dict[str, Any] | None, str | None]:
        """The holder (``None``: no lease; ``{}``: unreadable) and the ETag of the version
        read. The ETag is taken *before* the body: a body newer than the ETag only makes
        the conditional takeover fail, never succeed over a live lease."""
        etag = None
        try:
            if self.conditional:
                self.fs.invalidate_cache(self.path)
                etag = self.fs.info(self.path).get("ETag")
            data = json.loads(self.fs.cat_file(self.path))
        except FileNotFoundError:
            return None, None
        except ValueError:
            return {}, etag
        return (data if isinstance(data, dict) else {}), etag

    def _put(self, **condition: str) -> bool:
        """PUT our body under ``condition`` (``IfNoneMatch="*"`` or ``IfMatch=etag``);
        False when the condition failed. Records the new ETag."""
        bucket, key, _ = self.fs.split_path(self.path)
        try:
            out = self.fs.call_s3("put_object", Bucket=bucket, Key=key, Body=self._body(),
                                  **condition)
        except FileExistsError:
            return False
        except Exception as exc:
            if _precondition_failed(exc):
                return False
            raise
        finally:
            self.fs.invalidate_cache(self.path)
        self.etag = out.get("ETag")
        return True

    def _create(self) -> bool:
        if self.conditional:
            return self._put(IfNoneMatch="*")
        try:
            self.fs.pipe_file(self.path, self._body(), mode="create")
        except FileExistsError:
            return False
        return True

    def _take_over(self, etag: str | None) -> bool:
        """Replace a dead holder's lease: atomically (``If-Match``) when the store can."""
        if self.conditional and etag:
            return self._put(IfMatch=etag)
        with contextlib.suppress(FileNotFoundError):
            self.fs.rm_file(self.path)
        return self._create()

    def acquire(self) -> None:
        """Take the lease or raise :class:`StorageError` naming the live holder.

        Raises
        ------
        StorageError
            A live driver holds it (its pid, host and start are named), other drivers keep
            taking it, or the store cannot be reached.
        """
        try:
            for _ in range(5):
                if self._create():
                    break
                holder, etag = self._read()
                if holder is None:
                    continue  # released meanwhile
                if holder and holder.get("token") == self.token:
                    self.etag = etag  # our own PUT, retried after it had succeeded
                    break
                if holder and process_alive(holder, self.holder_seconds(holder)):
                    raise StorageError(
                        f"another {self.what} is active (pid {holder.get('pid')} on "
                        f"{holder.get('host')}, since {holder.get('started')}; lease "
                        f"{self.url}); wait for it to finish")
                if self._take_over(etag):  # a dead driver's lease
                    break
            else:
                raise StorageError(f"cannot take the lease {self.url}: other drivers keep "
                                   "taking it; wait for them to finish")
            if not self.conditional:  # delete + create: a second taker may have won
                time.sleep(0.2)
                mine, _ = self._read()
                if not mine or mine.get("token") != self.token:
                    raise StorageError(f"another {self.what} took the lease {self.url} at "
                                       "the same moment; wait for it to finish")
        except StorageError:
            raise
        except Exception as exc:  # network, credentials, missing bucket
            raise _error(f"cannot take the lease {self.url}", exc) from None
        self.renewed = time.monotonic()
        self._thread = threading.Thread(target=self._renew, daemon=True)
        self._thread.start()

    def renew(self) -> bool:
        """Rewrite the heartbeat if the lease is still ours; False (and :attr:`lost`) when
        another driver took it over."""
        if self.conditional and self.etag:
            if not self._put(IfMatch=self.etag):
                holder, etag = self._read()
                if holder and holder.get("token") == self.token and etag:
                    self.etag = etag  # our own PUT, retried after it had succeeded
                else:
                    self.lost = True
        else:
            holder, _ = self._read()
            if not holder or holder.get("token") != self.token:
                self.lost = True
            else:
                self.fs.pipe_file(self.path, self._body())
        if not self.lost:
            self.renewed = time.monotonic()
        return not self.lost

    @property
    def expired(self) -> bool:
        """No renewal has reached the store for 2/3 of this driver's lease time
        (:attr:`seconds`): another driver may soon judge it dead and take the lease, so
        stop writing."""
        return time.monotonic() - self.renewed > self.seconds * 2.0 / 3.0

    def check(self, again: str = "run it again to resume") -> None:
        """Stop this driver before its next write when another driver took the lease over
        (:attr:`lost`: :class:`StorageError`) or no renewal has reached the store for a
        while (:attr:`expired`, the store out of reach: :class:`RunError`, status 1, as
        any storage lost; another driver may take the lease over). ``again``: what to do
        then."""
        if self.lost:
            raise StorageError(f"the lease {self.url} was taken over by another driver; "
                               f"this driver stopped before its next write: {again}")
        if self.expired:
            raise RunError(f"the lease {self.url} could not be renewed for "
                           f"{time.monotonic() - self.renewed:.0f} s (the store is out of "
                           "reach); this driver stopped before its next write, so another "
                           f"driver may take over: {again}")

    def _renew(self) -> None:
        while not self._stop.wait(self.seconds / 3):
            with contextlib.suppress(Exception):
                if not self.renew():
                    return

    def release(self) -> None:
        """Stop renewing and delete the lease if it is still ours."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self.lost:
            return
        with contextlib.suppress(Exception):
            if self.conditional and self.etag:
                bucket, key, _ = self.fs.split_path(self.path)
                self.fs.call_s3("delete_object", Bucket=bucket, Key=key, IfMatch=self.etag)
                self.fs.invalidate_cache(self.path)
                return
            holder, _ = self._read()
            if holder and holder.get("token") == self.token:
                self.fs.rm_file(self.path)

    def __enter__(self) -> Lease:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


# ------------------------------------------------------------------- chunk objects


def check_object(fs: Any, path: str, study: Chunked | None = None,
                 index: int = -1) -> int | None:
    """Rows of the chunk object ``path`` if sound (bytes match its ``_checksums`` sidecar,
    footer readable and, given the ``study``, its chunk ``index``), else ``None``
    (:func:`pipeline.storage.check_chunk_bytes`)."""
    data = fs.cat_file(path)
    head, name = path.rsplit("/", 1)
    try:
        recorded: str | None = fs.cat_file(f"{head}/{CHECKSUMS}/{name}.sha256").decode()
    except FileNotFoundError:
        recorded = None  # a writer stopped between the two objects: not trusted
    except UnicodeDecodeError:
        recorded = None
    return check_chunk_bytes(data, recorded, study, index)


def remove_chunk(fs: Any, path: str) -> None:
    """Delete a chunk object and its checksum."""
    head, name = path.rsplit("/", 1)
    for p in (path, f"{head}/{CHECKSUMS}/{name}.sha256"):
        with contextlib.suppress(FileNotFoundError):
            fs.rm_file(p)


def verify_results(url: str, study: Chunked | None = None) -> Verification:
    """:func:`pipeline.storage.verify_results` for a prefix: every chunk object against its
    checksum (and, given the ``study``, its chunk id and rows). Reads only.

    Raises
    ------
    StorageError
        The prefix holds no chunk object, or cannot be listed or read.
    """
    fs, paths = chunk_objects(url)
    manifest = _manifest_or_none(url)
    expected = complete_rows(manifest)
    if not paths:
        if expected:  # complete results whose every chunk object is gone
            return Verification(url, (), 0, (), expected)
        raise StorageError(f"no results at {url}: run the study or search first (or check "
                           "the prefix)")
    sound: list[Path | str] = []
    damaged: list[Path | str] = []
    rows = 0
    try:
        for path in paths:
            name = path.rsplit("/", 1)[-1]
            m = CHUNK_RE.match(name)
            if study is not None and m is not None:
                index = int(m.group(1))
                ok = index < study.n_chunks and name == chunk_filename(study, index)
                n = check_object(fs, path, study, index) if ok else None
            else:
                n = check_object(fs, path)
            if n is None:
                damaged.append(f"{url}/{name}")
            else:
                sound.append(f"{url}/{name}")
                rows += n
    except Exception as exc:
        raise _error(f"cannot read results at {url}", exc) from None
    return Verification(url, tuple(sound), rows, tuple(damaged), expected,
                        unfinished_designs(manifest))


def _manifest_or_none(url: str) -> dict[str, Any] | None:
    """The study manifest of a prefix for :func:`verify_results`; None when it has none
    or it is damaged (verify reports the chunks, as before it read manifests)."""
    try:
        return read_json(f"{url}/{MANIFEST}") or read_json(f"{url}/{SEARCH_MANIFEST}")
    except StorageError:
        return None


def damaged_chunks(url: str, older_than: float | None = None) -> list[str]:
    """Paths of the chunk objects under ``url`` that fail :func:`check_object`.

    With ``older_than`` (seconds), only objects last modified longer ago than that count:
    while other drivers write to the prefix, a chunk object whose checksum is not there
    yet may be a write in progress.
    """
    fs, paths = chunk_objects(url)
    out = []
    for path in paths:
        if older_than is not None:
            modified = modified_seconds(fs.info(path))
            if modified is None or time.time() - modified < older_than:
                continue  # young, or of unknown age: perhaps a write in progress
        if check_object(fs, path) is None:
            out.append(path)
    return out


MODIFIED_KEYS = ("LastModified", "mtime", "last_modified", "updated", "modified", "created")
"""Where fsspec drivers put an object's modification time in ``info()`` (s3fs, the local
and memory filesystems, gcsfs, adlfs, ...), first match wins."""


def modified_seconds(info: Mapping[str, Any]) -> float | None:
    """The POSIX time an object was last written, from its fsspec ``info()``: a datetime,
    a number of seconds or an ISO 8601 string under one of :data:`MODIFIED_KEYS`; None
    when the driver gives none."""
    for key in MODIFIED_KEYS:
        value = info.get(key)
        if value is None:
            continue
        if hasattr(value, "timestamp"):
            return float(value.timestamp())
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            with contextlib.suppress(ValueError):
                return _dt.datetime.fromisoformat(value.replace("Z", "+00:00")).timestamp()
    return None


def remove_orphan_checksums(url: str) -> None:
    """Delete the checksums of chunk objects that are gone (a writer killed in between)."""
    fs, path = filesystem(url)
    # checksums first: a writer stores its chunk before the checksum, so every checksum
    # of this listing already has its chunk in the next (another driver may be writing)
    sums = _listing(fs, f"{path}/{CHECKSUMS}")
    names = {p.rsplit("/", 1)[-1] for p in _listing(fs, path)}
    for p in sums:
        name = p.rsplit("/", 1)[-1]
        if name.endswith(".sha256") and name[:-7] not in names:
            with contextlib.suppress(FileNotFoundError):
                fs.rm_file(p)


def read_json(url: str) -> dict[str, Any] | None:
    """The JSON object stored at ``url`` (a manifest), ``None`` if there is none.

    Raises
    ------
    StorageError
        The object exists but is not a JSON object, or the store cannot be read.
    """
    fs, path = filesystem(url)
    try:
        fs.invalidate_cache(path)
        data = json_object(fs.cat_file(path))
    except FileNotFoundError:
        return None
    except ValueError as exc:
        raise StorageError(f"{url} is damaged ({exc}); delete its prefix to start "
                           "afresh") from None
    except Exception as exc:
        raise _error(f"cannot read {url}", exc) from None
    return data


def create_json(url: str, data: Mapping[str, Any]) -> bool:
    """Store ``data`` at ``url`` only if no object is there (conditional PUT); True when
    this call created it."""
    fs, path = filesystem(url)
    try:
        fs.pipe_file(path, json.dumps(data, indent=1, sort_keys=True).encode(),
                     mode="create")
    except FileExistsError:
        return False
    except Exception as exc:
        raise _error(f"cannot write {url}", exc) from None
    return True


def upload(local: Path, url: str) -> str:
    """Copy the local file ``local`` to ``url`` (one PUT); returns ``url``."""
    fs, path = filesystem(url)
    try:
        fs.pipe_file(path, local.read_bytes())
    except Exception as exc:
        raise _error(f"cannot write {url}", exc) from None
    return url


def remove_others(url: str, keep: Sequence[str], suffix: str) -> None:
    """Delete the objects directly under ``url`` whose names end with ``suffix`` and are
    not in ``keep`` (URLs): the figures of an earlier plot that a new one did not draw."""
    fs, path = filesystem(url)
    kept = {filesystem(k)[1] for k in keep}
    try:
        for other in _listing(fs, path):
            if other.endswith(suffix) and other not in kept:
                fs.rm_file(other)
    except Exception as exc:
        raise _error(f"cannot tidy {url}", exc) from None


# -------------------------------------------------------------------- opening a run


def open_results(study: Chunked, url: str) -> ResultState:
    """:func:`pipeline.storage.open_results` for a prefix: check or write the manifest,
    verify the chunk objects (damaged ones are deleted). Call it holding the :class:`Lease`.
    """
    fs, path = filesystem(url)
    try:
        manifest = read_json(f"{url}/{MANIFEST}")
        names = sorted(p.rsplit("/", 1)[-1] for p in _listing(fs, path))
        existing = [n for n in names if n.endswith(".parquet")
                    and not n.startswith((".", "_"))]
        if manifest is None:
            if existing:
                raise StorageError(f"{url} contains Parquet objects but no {MANIFEST}: it "
                                   "was not written by this pipeline; use another prefix "
                                   "or give the study a new name")
            fs.pipe_file(f"{path}/{MANIFEST}", json.dumps(manifest_for(study), indent=1,
                                                           sort_keys=True).encode())
        else:
            check_manifest(study, url, manifest)  # type: ignore[arg-type]
        done: dict[int, int] = {}
        removed = []
        for name in existing:
            m = CHUNK_RE.match(name)
            index = int(m.group(1)) if m else -1
            if m is None or index >= study.n_chunks or name != chunk_filename(study, index):
                raise StorageError(f"{url}/{name} does not belong to this definition of "
                                   f"study {study.name!r}; delete {url} to recompute")
            rows = check_object(fs, f"{path}/{name}", study, index)
            if rows is None:
                remove_chunk(fs, f"{path}/{name}")
                removed.append(f"{url}/{name}")
            else:
                done[index] = rows
    except (StorageError, KeyboardInterrupt):
        raise
    except Exception as exc:
        raise _error(f"cannot read results at {url}", exc) from None
    return ResultState(url, done, tuple(removed), 0)  # type: ignore[arg-type]


def _listing(fs: Any, path: str) -> list[str]:
    try:
        fs.invalidate_cache(path)
        return list(fs.ls(path, detail=False))
    except FileNotFoundError:
        return []


def mark_complete(url: str, rows: int, name: str = MANIFEST) -> None:
    """Record in the manifest object (``name``: a study's or a search's) that every chunk
    is stored, holding ``rows`` rows."""
    fs, path = filesystem(url)
    try:
        manifest = json.loads(fs.cat_file(f"{path}/{name}"))
        manifest.update(complete=True, rows=rows, completed=utc_now())
        fs.pipe_file(f"{path}/{name}", json.dumps(manifest, indent=1,
                                                  sort_keys=True).encode())
    except Exception as exc:
        raise _error(f"cannot update {url}/{name}", exc) from None


def write_chunk(frame: pd.DataFrame | pa.Table, study: Definition, index: int, url: str,
                reference: pa.Schema | None = None,
                design_range: tuple[int, int] | None = None) -> ChunkWrite:
    """:func:`pipeline.storage.write_chunk` to a prefix: serialised in memory, one PUT."""
    table = chunk_table(frame, study, index, reference, design_range)
    data = parquet_bytes(table)
    final = f"{url}/{chunk_filename(study, index)}"
    fs, path = filesystem(final)
    try:
        fs.pipe_file(path, data)
        # its checksum after it, as on a local disk (pipeline.storage.CHECKSUMS)
        head, name = path.rsplit("/", 1)
        fs.pipe_file(f"{head}/{CHECKSUMS}/{name}.sha256",
                     (hashlib.sha256(data).hexdigest() + "\n").encode())
    except Exception as exc:
        raise _error(f"cannot write results chunk {final}", exc) from None
    return ChunkWrite(index, table.num_rows, len(data), final)  # type: ignore[arg-type]


def read_url(url: str, columns: list[str] | None = None,
             options: Mapping[str, Any] | None = None) -> pd.DataFrame:
    """All chunk objects under ``url`` as one frame (``pd.read_parquet`` with the options)."""
    return pd.read_parquet(url, columns=columns,
                           storage_options=dict(options or storage_options()) or None)
