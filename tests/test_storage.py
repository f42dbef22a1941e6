"""Results storage: atomic chunk files, provenance, resume checks, refusal, disk errors."""

from __future__ import annotations

import errno
import itertools
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import duckdb
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

import pipeline
from pipeline import storage
from pipeline.errors import StorageError
from pipeline.grid.run import evaluate_chunk, probe_schema, run_study
from pipeline.grid.study import Study
from pipeline.grid.studyfile import load_study

SMALL = """
    name = "small"
    chunk_size = 20
    [model]
    basis = "cantilever"
    n_modes = 3
    [store]
    n_sets = 2
    [parameters]
    n_blades = 12
    n_packets = [2, 3, 4, 6]
    speed = { linspace = [0.0, 10.0, 25] }
"""


def make_study(tmp_path: Path, text: str = SMALL, name: str = "small.toml") -> Study:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return load_study(path)


def run(study: Study, root: Path, **kwargs: object) -> object:
    """A run on an in-process cluster (threads), so monkeypatches reach the workers."""
    return run_study(study, workers=1, progress=False, results_root=root, processes=False,
                     **kwargs)  # type: ignore[arg-type]


def chunk_paths(directory: Path) -> list[Path]:
    return sorted(directory.glob("chunk-*.parquet"))


def hidden(directory: Path) -> list[Path]:
    return sorted(p for p in directory.iterdir() if p.name.startswith(".") or "tmp" in p.name)


def assert_one_row_per_design(study: Study, directory: Path) -> pd.DataFrame:
    frame = storage.load(directory)
    assert len(frame) == study.n_designs
    assert frame["design_id"].is_unique
    assert frame["design_id"].tolist() == sorted(frame["design_id"])
    return frame


# ---------------------------------------------------------------------------- writing


def test_write_is_atomic_and_leaves_nothing_on_failure(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    study = make_study(tmp_path)
    directory = tmp_path / "out"
    directory.mkdir()
    result = evaluate_chunk(study, 0)

    def boom(src: object, dst: object) -> None:
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(storage.os, "replace", boom)
    with pytest.raises(StorageError, match="Input/output error"):
        storage.write_chunk(result, study, 0, directory)
    assert list(directory.iterdir()) == []  # neither the final file nor the temporary
    monkeypatch.undo()
    written = storage.write_chunk(result, study, 0, directory)
    assert written.path.name == storage.chunk_filename(study, 0)
    assert sorted(p.name for p in directory.iterdir()) == [storage.CHECKSUMS,
                                                           written.path.name]
    assert storage.check_file(written.path) == 20  # its checksum recorded beside it
    # rewriting a chunk replaces the file: same name, same rows, no duplicate
    again = storage.write_chunk(result, study, 0, directory)
    assert again.path == written.path and len(chunk_paths(directory)) == 1
    assert pq.read_metadata(written.path).num_rows == len(result) == 20


def test_chunk_ids_are_deterministic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    study = make_study(tmp_path)
    again = make_study(tmp_path, name="copy.toml")
    assert study.definition_hash == again.definition_hash  # the path is not hashed
    ids = [storage.chunk_id(study, i) for i in range(study.n_chunks)]
    assert len(set(ids)) == study.n_chunks
    assert ids == [storage.chunk_id(study, i) for i in range(study.n_chunks)]
    monkeypatch.setattr(pipeline, "__version__", "99.0")
    assert storage.chunk_id(study, 0) != ids[0]  # model version is part of the id


def test_provenance_metadata(tmp_path: Path) -> None:
    study = make_study(tmp_path)
    summary = run(study, tmp_path / "results")
    directory = summary.directory  # type: ignore[attr-defined]
    files = chunk_paths(directory)
    assert len(files) == study.n_chunks == 5
    prov = json.loads(pq.read_metadata(files[2]).metadata[b"pipeline"])
    assert prov["package_version"] == pipeline.__version__
    assert prov["study"] == "small"
    assert prov["study_file"] == str((tmp_path / "small.toml").absolute())
    assert prov["study_hash"] == study.definition_hash
    assert prov["study_file_sha256"] == study.file_sha256
    assert prov["model"] == {"basis": "cantilever", "n_modes": 3, "method": "cyclic",
                             "quadrature_order": None}
    assert prov["store"]["n_sets"] == 2
    assert prov["chunk_index"] == 2 and prov["design_id_range"] == [40, 60]
    assert prov["definition"] == json.loads(json.dumps(study.definition))
    assert prov["created"].endswith("+00:00")
    assert storage.read_provenance(directory)["chunk_index"] == 0
    manifest = json.loads((directory / storage.MANIFEST).read_text())
    assert manifest["definition_hash"] == study.definition_hash and manifest["complete"]


def test_load_clean_dtypes_and_other_readers(tmp_path: Path) -> None:
    study = make_study(tmp_path)
    directory = run(study, tmp_path / "results").directory  # type: ignore[attr-defined]
    frame = assert_one_row_per_design(study, directory)
    assert frame["n_packets"].dtype == np.int64 and frame["speed"].dtype == np.float64
    assert frame["stable"].dtype == bool and frame["basis"].iloc[0] == "cantilever"
    freq = frame["frequencies"].iloc[0]
    assert isinstance(freq, np.ndarray) and freq.dtype == np.float64
    assert len(freq) == 2 * 12 and np.all(np.diff(freq) >= 0)
    plain = pd.read_parquet(directory)
    assert len(plain) == study.n_designs and set(plain.columns) == set(frame.columns)
    sub = storage.load(directory, columns=["speed"])
    assert list(sub.columns) == ["design_id", "speed"]
    count = duckdb.sql(f"select count(distinct design_id) from "
                       f"read_parquet('{directory}/*.parquet')").fetchall()
    assert count == [(study.n_designs,)]


def test_integer_and_string_columns_are_dictionary_encoded(tmp_path: Path) -> None:
    """unit: every integer and string column, list values included (harmonics, sets), is
    written dictionary-encoded (the column paths named to the writer are the file's own:
    a wrong path would silently write them plain), the float columns plainly; the values
    read back as written (ints stay int64)."""
    study = make_study(tmp_path)
    directory = run(study, tmp_path / "results").directory  # type: ignore[attr-defined]
    meta = pq.ParquetFile(chunk_paths(directory)[0]).metadata
    group = meta.row_group(0)
    encoded = {group.column(i).path_in_schema: group.column(i).encodings
               for i in range(group.num_columns)}
    for path in ("harmonics.list.element", "sets.list.element", "n_packets", "basis",
                 "resonance_order", "set1_clusters"):
        assert "RLE_DICTIONARY" in encoded[path], (path, encoded[path])
    for path in ("frequencies.list.element", "speed", "resonance_margin"):
        assert "RLE_DICTIONARY" not in encoded[path], (path, encoded[path])
    frame = storage.load(directory)
    assert frame["harmonics"].iloc[0].dtype == np.int64
    fresh = evaluate_chunk(study, 0)
    for column in ("harmonics", "sets"):
        for got, want in zip(frame[column].iloc[:len(fresh)], fresh[column], strict=True):
            np.testing.assert_array_equal(got, want)


# --------------------------------------------------------------------------- resuming


def test_truncated_and_corrupt_chunks_are_redone(tmp_path: Path) -> None:
    study = make_study(tmp_path)
    root = tmp_path / "results"
    directory = run(study, root).directory  # type: ignore[attr-defined]
    files = chunk_paths(directory)
    reference = storage.load(directory)
    data = files[1].read_bytes()
    files[1].write_bytes(data[: len(data) // 2])  # truncated by a crash
    files[3].write_bytes(b"PAR1" + b"\0" * 64)  # garbage
    (directory / f".{files[0].name}.123-dead.tmp").write_bytes(b"partial")  # stale temp
    summary = run(study, root)
    assert summary.chunks_repaired == 2 and summary.chunks_computed == 2  # type: ignore[attr-defined]
    assert summary.chunks_reused == 3  # type: ignore[attr-defined]
    again = assert_one_row_per_design(study, directory)
    pd.testing.assert_frame_equal(again, reference)
    assert hidden(directory) == []


def test_nothing_to_do_is_fast_and_idempotent(tmp_path: Path) -> None:
    study = make_study(tmp_path)
    root = tmp_path / "results"
    run(study, root)
    summary = run(study, root)
    assert summary.chunks_computed == 0 and summary.rows_total == study.n_designs  # type: ignore[attr-defined]
    assert "100 of 100 rows" in str(summary)


def test_changed_study_is_refused(tmp_path: Path) -> None:
    study = make_study(tmp_path)
    root = tmp_path / "results"
    directory = run(study, root).directory  # type: ignore[attr-defined]
    before = sorted(p.name for p in directory.iterdir())
    changed = make_study(tmp_path, SMALL.replace("25]", "26]"))
    with pytest.raises(StorageError) as info:
        run(changed, root)
    message = str(info.value)
    assert "different definition" in message and "delete" in message and "new name" in message
    assert str(directory) in message
    assert sorted(p.name for p in directory.iterdir()) == before
    assert_one_row_per_design(study, directory)


def test_new_package_version_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    study = make_study(tmp_path)
    root = tmp_path / "results"
    run(study, root)
    monkeypatch.setattr(pipeline, "__version__", "99.0")
    with pytest.raises(StorageError, match="package version"):
        run(study, root)


def test_foreign_directory_is_refused(tmp_path: Path) -> None:
    study = make_study(tmp_path)
    directory = tmp_path / "results" / "small"
    directory.mkdir(parents=True)
    pd.DataFrame({"a": [1]}).to_parquet(directory / "other.parquet")
    with pytest.raises(StorageError, match="not written by this pipeline"):
        run(study, tmp_path / "results")


def _hold_lock(directory: Path) -> subprocess.Popen[bytes]:
    """A separate process holding the study's run lock until it is killed."""
    script = ("import sys, time; from pathlib import Path; from pipeline import storage; "
              "storage.RunLock(Path(sys.argv[1])).acquire(); print('held', flush=True); "
              "time.sleep(600)")
    proc = subprocess.Popen([sys.executable, "-c", script, str(directory)],
                            stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"held"
    return proc


def test_live_lock_refuses_killed_holder_frees_it(tmp_path: Path) -> None:
    """fault: a live holder (another process) refuses the run; killed with SIGKILL it
    leaves its lock file behind, and the next run takes it at once (flock dies with its
    process: no stale-lock guessing)."""
    study = make_study(tmp_path)
    root = tmp_path / "results"
    directory = storage.results_dir(study, root)
    directory.mkdir(parents=True)
    holder = _hold_lock(directory)
    try:
        with pytest.raises(StorageError, match="another run of this study is active"):
            run(study, root)
        assert not any(directory.glob("chunk-*"))
    finally:
        holder.kill()
        holder.wait()
    assert (directory / storage.LOCK).exists()  # left behind by the killed holder
    run(study, root)
    assert not (directory / storage.LOCK).exists()
    assert_one_row_per_design(study, directory)


def test_lock_in_process_is_exclusive(tmp_path: Path) -> None:
    """property: two lock objects on one directory in one process exclude each other (flock
    is per open file), and a released lock can be taken again."""
    first, second = storage.RunLock(tmp_path), storage.RunLock(tmp_path)
    first.acquire()
    with pytest.raises(StorageError, match="another run of this study is active"):
        second.acquire()
    first.release()
    second.acquire()
    assert json.loads((tmp_path / storage.LOCK).read_text())["pid"] == os.getpid()
    second.release()
    assert not (tmp_path / storage.LOCK).exists()


def test_two_lockers_racing_over_a_stale_file(tmp_path: Path) -> None:
    """fault: with a stale lock file present (a killed driver's), processes started
    together never hold the lock at the same time: each records its hold interval and the
    intervals do not overlap."""
    (tmp_path / storage.LOCK).write_text(json.dumps({"pid": 2**22 + 12345, "host": "x"}))
    script = ("import sys, time; from pathlib import Path; from pipeline import storage\n"
              "from pipeline.errors import StorageError\n"
              "lock = storage.RunLock(Path(sys.argv[1]))\n"
              "try:\n    lock.acquire()\nexcept StorageError:\n    print('refused'); sys.exit(0)\n"
              "t0 = time.monotonic_ns(); time.sleep(0.3); t1 = time.monotonic_ns()\n"
              "lock.release(); print(t0, t1)\n")
    procs = [subprocess.Popen([sys.executable, "-c", script, str(tmp_path)],
                              stdout=subprocess.PIPE, text=True) for _ in range(4)]
    outs = [p.communicate(timeout=60)[0].split() for p in procs]
    held = sorted((int(o[0]), int(o[1])) for o in outs if o != ["refused"])
    assert held, "nobody took the lock"
    for (_, end), (start, _) in itertools.pairwise(held):
        assert start >= end


# ------------------------------------------------------------------------ disk errors


def test_unwritable_results_root(tmp_path: Path) -> None:
    study = make_study(tmp_path)
    blocker = tmp_path / "results"
    blocker.write_text("a file where the results directory should be")
    with pytest.raises(StorageError) as info:
        run(study, blocker)
    assert "cannot create results directory" in str(info.value)
    assert blocker.read_text().startswith("a file")


def test_read_only_results_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    study = make_study(tmp_path)
    real_access = os.access
    monkeypatch.setattr(storage.os, "access", lambda p, mode: False if str(p).endswith(
        "small") else real_access(p, mode))
    with pytest.raises(StorageError, match="not writable"):
        run(study, tmp_path / "results")


def test_disk_full_mid_run_then_resume(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    study = make_study(tmp_path)
    root = tmp_path / "results"
    real = storage._write_parquet
    calls = {"n": 0}

    def fill_up(table: object, fh: object) -> None:
        calls["n"] += 1
        if calls["n"] >= 3:  # the third chunk finds the disk full half-way
            fh.write(b"PAR1 half a file")  # type: ignore[attr-defined]
            raise OSError(errno.ENOSPC, "No space left on device")
        real(table, fh)  # type: ignore[arg-type]

    monkeypatch.setattr(storage, "_write_parquet", fill_up)
    with pytest.raises(StorageError) as info:
        run(study, root)
    message = str(info.value)
    assert "No space left on device" in message and "ENOSPC" in message
    assert "re-run the same command" in message
    directory = storage.results_dir(study, root)
    assert hidden(directory) == []  # no partial temporary
    kept = chunk_paths(directory)
    assert 2 <= len(kept) < study.n_chunks
    for f in kept:  # every file left is whole
        assert pq.read_metadata(f).num_rows == 20
    monkeypatch.undo()
    summary = run(study, root)
    assert summary.chunks_reused == len(kept)  # type: ignore[attr-defined]
    assert_one_row_per_design(study, directory)


def test_duplicate_rows_are_reported(tmp_path: Path) -> None:
    study = make_study(tmp_path)
    directory = run(study, tmp_path / "results").directory  # type: ignore[attr-defined]
    first = chunk_paths(directory)[0]
    (directory / "copy.parquet").write_bytes(first.read_bytes())
    with pytest.raises(StorageError, match="stored twice"):
        storage.load(directory)


def test_schema_is_consistent_across_chunks(tmp_path: Path) -> None:
    study = make_study(tmp_path)
    reference = probe_schema(study)
    assert reference is not None
    directory = run(study, tmp_path / "results").directory  # type: ignore[attr-defined]
    schemas = {str(pq.read_schema(f).remove_metadata()) for f in chunk_paths(directory)}
    assert len(schemas) == 1


def test_mode_shapes_are_stored_aligned(tmp_path: Path) -> None:
    study = make_study(tmp_path, SMALL.replace("n_sets = 2", "n_sets = 2\n    mode_shapes = true")
                       .replace("speed = { linspace = [0.0, 10.0, 25] }", "speed = [0.0, 5.0]"))
    directory = run(study, tmp_path / "results").directory  # type: ignore[attr-defined]
    frame = assert_one_row_per_design(study, directory)
    for _, row in frame.iterrows():
        n_modes = len(row["frequencies"])
        assert n_modes == 2 * row["n_blades"]
        assert len(row["mode_nodal_diameter"]) == n_modes
        shapes = np.stack(list(row["mode_tip_shapes"]))
        assert shapes.shape == (n_modes, row["n_blades"])
        assert np.allclose(np.abs(shapes).max(axis=1), 1.0, atol=1e-5)


def test_full_disk_while_taking_the_lock(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """fault: the disk is full when the lock records its holder: a StorageError that says
    so, and no lock file is left behind."""
    def full(*args: object) -> int:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(storage.os, "pwrite", full)
    with pytest.raises(StorageError, match="ENOSPC"):
        storage.RunLock(tmp_path).acquire()
    assert not (tmp_path / storage.LOCK).exists()


def test_empty_manifest_is_not_another_definition(tmp_path: Path) -> None:
    """unit: ``_study.json = {}`` is reported as a damaged or foreign manifest, not as
    "a different definition of study None"."""
    study = make_study(tmp_path)
    directory = storage.results_dir(study, tmp_path / "results")
    directory.mkdir(parents=True)
    (directory / storage.MANIFEST).write_text("{}")
    with pytest.raises(StorageError, match="without a definition hash") as info:
        run(study, tmp_path / "results")
    assert "None" not in str(info.value)


def _flip_bit(data: bytes) -> bytes:
    b = bytearray(data)
    b[len(b) // 2] ^= 0x10
    return bytes(b)


def _invert_16(data: bytes) -> bytes:
    b = bytearray(data)
    at = len(b) // 3
    b[at:at + 16] = bytes(x ^ 0xFF for x in b[at:at + 16])
    return bytes(b)


def _zero_block(data: bytes) -> bytes:
    b = bytearray(data)
    at = min(4096, max(0, len(b) - 4096 - 8))
    b[at:at + 4096] = bytes(min(4096, len(b) - at))
    return bytes(b[:len(data)])


DAMAGES = {"bit flip": _flip_bit, "16 inverted bytes": _invert_16,
           "zeroed 4 KiB": _zero_block, "truncation": lambda d: d[: len(d) - 100]}


def test_every_kind_of_damage_is_found_and_recomputed(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    """fault: a flipped bit, 16 inverted bytes, a zeroed 4 KiB block, truncation, a
    foreign file under a chunk's name and a chunk whose checksum is missing are all found
    by ``verify`` (exit 1, read only) and recomputed by the next run (only those), and the
    final data equals the uninterrupted run's bit for bit."""
    from pipeline.cli import main

    study = make_study(tmp_path)
    root = tmp_path / "results"
    directory = run(study, root).directory  # type: ignore[attr-defined]
    files = chunk_paths(directory)
    reference = storage.load(directory)
    for path, damage in zip(files, DAMAGES.values(), strict=False):
        path.write_bytes(damage(path.read_bytes()))
    other = make_study(tmp_path, SMALL.replace("n_modes = 3", "n_modes = 4"), "other.toml")
    foreign = run(other, tmp_path / "other").directory  # type: ignore[attr-defined]
    files[4].write_bytes(chunk_paths(foreign)[4].read_bytes())  # another study's chunk
    assert main(["verify", str(study.path), "--results", str(root)]) == 1
    out = capsys.readouterr().out
    assert "0 chunk files sound" in out and "5 damaged" in out
    assert all(p.name in out for p in files)
    summary = run(study, root)
    assert summary.chunks_repaired == 5 and summary.chunks_computed == 5  # type: ignore[attr-defined]
    pd.testing.assert_frame_equal(storage.load(directory), reference)
    assert main(["verify", str(directory)]) == 0
    assert main(["verify", f"file://{directory}"]) == 0  # a file:// URL is its path
    # a chunk whose writer died before recording its checksum is not trusted either
    storage.checksum_path(files[2]).unlink()
    assert storage.damaged_chunks(directory) == [files[2]]
    summary = run(study, root)
    assert summary.chunks_computed == 1  # type: ignore[attr-defined]
    pd.testing.assert_frame_equal(storage.load(directory), reference)


@pytest.mark.parametrize("value", ["results", "run:3", "./run:/x", "/tmp/r", "file:///tmp/r",
                                   "s3://bucket/prefix", "simplecache::s3://bucket/p",
                                   "C:\\results"])
def test_results_roots_that_are_taken(value: str) -> None:
    """unit: what --results and $PIPELINE_RESULTS take as given: local names (a colon
    with no slash after it included), file:// and object-store URLs, chained fsspec URLs."""
    assert storage.check_results_root(value) == value


@pytest.mark.parametrize("value", ["", "  ", "s3:/bucket", "run:/x", "s3://", "file://",
                                   "s3:bucket", "file:relative", "ftp://x/y", "zip://x",
                                   "github://a:b@/", "http://host/r"])
def test_results_roots_that_are_refused(value: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """unit: an empty root (the working directory), one slash or none after a known
    scheme, a URL with nothing after ``://`` and a file system that cannot hold results
    with a run's guarantees (ftp, zip, github, http: read-only or without whole-object
    writes; they used to end in tracebacks) are refused naming the value, from the flag
    and from $PIPELINE_RESULTS alike."""
    with pytest.raises(StorageError, match="results root"):
        storage.check_results_root(value)
    monkeypatch.setenv(storage.RESULTS_ENV, value)
    with pytest.raises(StorageError, match="results root"):
        storage.results_root()


def test_a_process_of_another_pid_namespace_is_judged_by_its_heartbeat() -> None:
    """fault: a lease or driver record of another container of this host (same host name
    under host networking, its own pid namespace) is alive while its heartbeat is fresh:
    its pid means nothing here (a review took over a live holder's lease at once from
    another pid namespace, where the pid was not found); a record of this namespace is
    judged by pid and creation time, as before."""
    import os
    import socket
    import time

    from pipeline.storage import pid_namespace, process_alive, process_identity

    me = process_identity()
    assert me["pid"] == os.getpid() and me["host"] == socket.gethostname()
    assert process_alive({**me, "updated": 0.0}, 60.0)  # this process: by pid
    absent = {**me, "pid": 2**22 + 12345, "updated": time.time()}  # no such pid here
    assert not process_alive(absent, 60.0)
    if pid_namespace() is None:
        pytest.skip("no pid namespaces on this system")
    other = {**absent, "pid_namespace": "another-boot/pid:[1]"}
    assert process_alive(other, 60.0)  # fresh heartbeat: alive, whatever the pid
    assert not process_alive({**other, "updated": time.time() - 120.0}, 60.0)


def test_a_lock_held_by_a_foreign_process_is_named_as_such(tmp_path: Path) -> None:
    """unit: a run lock held (flock) by a process that wrote no holder record is refused
    saying so, not "pid None on None, since None"."""
    import fcntl

    fd = os.open(tmp_path / storage.LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        with pytest.raises(StorageError, match="records no holder") as info:
            storage.RunLock(tmp_path).acquire()
        assert "None" not in str(info.value)
    finally:
        os.close(fd)
