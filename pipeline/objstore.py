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
  is taken over by deleting it and creating a new one, again conditionally; the taker
  then reads it back to be sure it is its own. The holder checks on every renewal that
  the lease is still its own and stops the run otherwise.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import secrets
import socket
import threading
import time
from collections.abc import Mapping
from typing import Any

import pandas as pd
import pyarrow as pa

from pipeline.errors import StorageError
from pipeline.storage import (
    CHECKSUMS,
    CHUNK_RE,
    LOCK,
    MANIFEST,
    Chunked,
    ChunkWrite,
    Definition,
    ResultState,
    check_manifest,
    chunk_filename,
    chunk_rows,
    chunk_table,
    manifest_for,
    parquet_bytes,
    process_alive,
    process_start,
    utc_now,
)

OPTIONS_ENV = "PIPELINE_STORAGE_OPTIONS"
LEASE_SECONDS = float(os.environ.get("PIPELINE_LEASE_SECONDS", "60"))
"""A lease whose heartbeat is older than this (driver on another host) is presumed dead."""


def is_remote(root: object) -> bool:
    """True for a results root that is a URL other than ``file://``."""
    return isinstance(root, str) and "://" in root and not root.startswith("file://")


def remote_root(root: str | os.PathLike[str] | None) -> str | None:
    """The object-store URL of the results root (``root``, else ``$PIPELINE_RESULTS``), or
    ``None`` when results are local."""
    value = os.environ.get("PIPELINE_RESULTS") if root is None else root
    return str(value).rstrip("/") if is_remote(value) else None


def storage_options() -> dict[str, Any]:
    """fsspec storage options from ``$PIPELINE_STORAGE_OPTIONS`` (JSON), else none."""
    text = os.environ.get(OPTIONS_ENV)
    if not text:
        return {}
    try:
        options = json.loads(text)
        if not isinstance(options, dict):
            raise ValueError("not a JSON object")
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


def _error(what: str, exc: BaseException) -> StorageError:
    return StorageError(f"{what}: {type(exc).__name__}: {exc}; re-run the same command once "
                        "the cause is fixed: finished chunks are kept")


# ------------------------------------------------------------------------------ lease


class Lease:
    """The lease object ``<prefix>/_run.lock``: one driver per results prefix."""

    def __init__(self, url: str, what: str = "run of this study"):
        self.url = f"{url}/{LOCK}"
        self.what = what
        self.fs, self.path = filesystem(self.url)
        self.token = secrets.token_hex(8)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.lost = False

    def _body(self) -> bytes:
        return json.dumps({"token": self.token, "host": socket.gethostname(),
                           "pid": os.getpid(), "start": process_start(os.getpid()),
                           "updated": time.time(), "started": utc_now()}).encode()

    def _read(self) -> dict[str, Any] | None:
        try:
            data = json.loads(self.fs.cat_file(self.path))
        except FileNotFoundError:
            return None
        except ValueError:
            return {}
        return data if isinstance(data, dict) else {}

    def _create(self) -> bool:
        try:
            self.fs.pipe_file(self.path, self._body(), mode="create")
        except FileExistsError:
            return False
        return True

    def acquire(self) -> None:
        """Take the lease or raise :class:`StorageError` naming the live holder."""
        try:
            for _ in range(3):
                if self._create():
                    break
                holder = self._read()
                if holder is None:
                    continue  # released meanwhile
                if holder and process_alive(holder, LEASE_SECONDS):
                    raise StorageError(
                        f"another {self.what} is active (pid {holder.get('pid')} on "
                        f"{holder.get('host')}, since {holder.get('started')}; lease "
                        f"{self.url}); wait for it to finish")
                with contextlib.suppress(FileNotFoundError):
                    self.fs.rm_file(self.path)  # a dead driver's lease
            else:
                raise StorageError(f"cannot take the lease {self.url}: other drivers keep "
                                   "taking it; wait for them to finish")
            time.sleep(0.2)
            mine = self._read()
            if not mine or mine.get("token") != self.token:
                raise StorageError(f"another {self.what} took the lease {self.url} at the "
                                   "same moment; wait for it to finish")
        except StorageError:
            raise
        except Exception as exc:  # network, credentials, missing bucket
            raise _error(f"cannot take the lease {self.url}", exc) from None
        self._thread = threading.Thread(target=self._renew, daemon=True)
        self._thread.start()

    def _renew(self) -> None:
        while not self._stop.wait(LEASE_SECONDS / 3):
            with contextlib.suppress(Exception):
                holder = self._read()
                if not holder or holder.get("token") != self.token:
                    self.lost = True
                    return
                self.fs.pipe_file(self.path, self._body())

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        with contextlib.suppress(Exception):
            holder = self._read()
            if holder and holder.get("token") == self.token:
                self.fs.rm_file(self.path)

    def __enter__(self) -> Lease:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


# -------------------------------------------------------------------- opening a run


def open_results(study: Chunked, url: str) -> ResultState:
    """:func:`pipeline.storage.open_results` for a prefix: check or write the manifest,
    verify the chunk objects (damaged ones are deleted). Call it holding the :class:`Lease`.
    """
    fs, path = filesystem(url)
    try:
        try:
            manifest = json.loads(fs.cat_file(f"{path}/{MANIFEST}"))
        except FileNotFoundError:
            manifest = None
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
        elif not isinstance(manifest, dict):
            raise StorageError(f"{url}/{MANIFEST} is damaged (not a JSON object); delete "
                               f"{url} to start afresh")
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
            data = fs.cat_file(f"{path}/{name}")
            try:
                recorded = fs.cat_file(f"{path}/{CHECKSUMS}/{name}.sha256").decode().strip()
            except FileNotFoundError:
                recorded = None  # a writer stopped between the two objects: not trusted
            sound = recorded == hashlib.sha256(data).hexdigest()
            rows = chunk_rows(io.BytesIO(data), study, index) if sound else None
            if rows is None:
                fs.rm_file(f"{path}/{name}")
                with contextlib.suppress(FileNotFoundError):
                    fs.rm_file(f"{path}/{CHECKSUMS}/{name}.sha256")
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


def mark_complete(url: str, rows: int) -> None:
    """Record in the manifest object that every chunk is stored."""
    fs, path = filesystem(url)
    try:
        manifest = json.loads(fs.cat_file(f"{path}/{MANIFEST}"))
        manifest.update(complete=True, rows=rows, completed=utc_now())
        fs.pipe_file(f"{path}/{MANIFEST}", json.dumps(manifest, indent=1,
                                                       sort_keys=True).encode())
    except Exception as exc:
        raise _error(f"cannot update {url}/{MANIFEST}", exc) from None


def write_chunk(frame: pd.DataFrame, study: Definition, index: int, url: str,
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
