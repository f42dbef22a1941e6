"""Grid results on an object store (:mod:`pipeline.objstore`), against a real
S3-compatible server (moto's standalone server) started on loopback by the tests."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import duckdb
import pandas as pd
import pytest

from pipeline import objstore, storage
from pipeline.errors import StorageError
from pipeline.grid.run import run_study
from pipeline.grid.study import Study
from pipeline.grid.studyfile import load_study
from tests.grid.test_run import MEDIUM

pytest.importorskip("s3fs", reason="s3fs (the dev extra) is needed for s3:// results")

from tests.s3server import fs as _fs


def _study(tmp_path: Path, name: str, n_speed: int) -> Study:
    path = tmp_path / f"{name}.toml"
    path.write_text(textwrap.dedent(MEDIUM.format(name=name, n_speed=n_speed)))
    return load_study(path)


def _chunks(prefix: str) -> list[str]:
    fs = _fs()
    fs.invalidate_cache()
    with contextlib.suppress(FileNotFoundError):
        return [p for p in fs.ls(prefix, detail=False)
                if p.rsplit("/", 1)[-1].startswith("chunk-")]
    return []


def test_run_to_s3_and_read_back(tmp_path: Path, s3: str) -> None:
    """property: a run with --results s3://... stores one row per design, readable by
    pd.read_parquet("s3://...") and DuckDB (through fsspec), equal to a local run; a
    second run computes nothing; a changed study of the same name is refused."""
    study = _study(tmp_path, "s3e2e", 250)  # 1000 designs in 3 chunks
    summary = run_study(study, workers=2, progress=False,
                        results_root="s3://bucket/runs")
    assert summary.complete and summary.chunks_computed == 3
    url = "s3://bucket/runs/s3e2e"
    frame = pd.read_parquet(url, storage_options=objstore.storage_options())
    assert sorted(frame["design_id"]) == list(range(1000))
    local = run_study(study, workers=1, progress=False,
                      results_root=tmp_path / "local")
    ref = storage.load(local.directory)
    got = frame.sort_values("design_id").reset_index(drop=True)
    pd.testing.assert_series_equal(got["set1_min"], ref["set1_min"])
    con = duckdb.connect()
    con.register_filesystem(_fs())  # DuckDB reads through the same fsspec filesystem
    [(rows, ids)] = con.sql("select count(*), count(distinct design_id) from "
                            "read_parquet('s3://bucket/runs/s3e2e/chunk-*.parquet')"
                            ).fetchall()
    assert rows == ids == 1000
    again = run_study(study, workers=1, progress=False,
                      results_root="s3://bucket/runs")
    assert again.chunks_computed == 0 and again.chunks_reused == 3
    manifest = json.loads(_fs().cat_file("bucket/runs/s3e2e/_study.json"))
    assert manifest["complete"] is True and manifest["rows"] == 1000
    changed = _study(tmp_path, "s3e2e", 260)
    with pytest.raises(StorageError, match="different definition"):
        run_study(changed, workers=1, progress=False,
                  results_root="s3://bucket/runs")


def test_lease_keeps_a_second_driver_off_the_prefix(s3: str) -> None:
    """unit: a live lease refuses a second driver; a dead holder's lease is taken over."""
    first = objstore.Lease("s3://bucket/lease")
    first.acquire()
    try:
        with pytest.raises(StorageError, match="another run of this study is active"):
            objstore.Lease("s3://bucket/lease").acquire()
    finally:
        first.release()
    dead = {"token": "x", "host": socket.gethostname(), "pid": 2**22 + 12345, "start": 1.0,
            "updated": time.time()}
    _fs().pipe_file("bucket/lease/_run.lock", json.dumps(dead).encode())
    taker = objstore.Lease("s3://bucket/lease")
    taker.acquire()
    holder = json.loads(_fs().cat_file("bucket/lease/_run.lock"))
    assert holder["token"] == taker.token
    taker.release()
    assert not _fs().exists("bucket/lease/_run.lock")


def test_damaged_chunk_object_is_recomputed(tmp_path: Path, s3: str) -> None:
    """property: a truncated chunk object is deleted and recomputed on resume."""
    study = _study(tmp_path, "s3damaged", 250)
    run_study(study, workers=1, progress=False,
              results_root="s3://bucket/dmg")
    name = _chunks("bucket/dmg/s3damaged")[1]
    data = _fs().cat_file(name)
    _fs().pipe_file(name, data[: len(data) // 2])
    summary = run_study(study, workers=1, progress=False,
                        results_root="s3://bucket/dmg")
    assert summary.chunks_repaired == 1 and summary.chunks_computed == 1
    frame = pd.read_parquet("s3://bucket/dmg/s3damaged",
                            storage_options=objstore.storage_options())
    assert sorted(frame["design_id"]) == list(range(1000))


@pytest.mark.slow
def test_s3_resume_after_driver_sigkill(tmp_path: Path, s3: str) -> None:
    """property: while a driver runs, a second one is refused (the lease); the driver is
    SIGKILLed mid-run; the rerun (same host: the dead pid's lease is taken over at once)
    reuses the finished chunk objects and ends with one row per design."""
    # 40,000 designs in 100 chunks: the first driver must still be running when the
    # second one asks for the lease (a 25-chunk run can finish in that time)
    study = _study(tmp_path, "s3killed", 10000)
    script = textwrap.dedent("""
        import sys
        from pipeline.grid.run import run_study
        from pipeline.grid.studyfile import load_study
        run_study(load_study(sys.argv[1]), workers=2, progress=False, results_root=sys.argv[2])
    """)
    proc = subprocess.Popen([sys.executable, "-c", script, str(study.path),
                             "s3://bucket/kill"], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    prefix = "bucket/kill/s3killed"
    try:
        deadline = time.monotonic() + 180
        while len(_chunks(prefix)) < 3:
            assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read()
            time.sleep(0.1)
        with pytest.raises(StorageError, match="another run of this study is active"):
            run_study(study, workers=1, progress=False, results_root="s3://bucket/kill")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    done = len(_chunks(prefix))
    assert done < study.n_chunks
    assert _fs().exists(f"{prefix}/_run.lock")
    summary = run_study(study, workers=2, progress=False,
                        results_root="s3://bucket/kill")
    assert summary.complete and summary.chunks_reused >= 3
    assert summary.chunks_reused + summary.chunks_computed == study.n_chunks
    frame = pd.read_parquet("s3://" + prefix, storage_options=objstore.storage_options())
    assert len(frame) == 40_000 and frame["design_id"].is_unique
    assert not _fs().exists(f"{prefix}/_run.lock")


def test_results_root_needs_a_directory_but_location_takes_urls(tmp_path: Path) -> None:
    """unit: results_root (callers that need a directory) refuses an s3:// root clearly;
    results_location addresses the prefix of a study under it; file:// is local."""
    with pytest.raises(StorageError, match="object-store URL where a local directory"):
        storage.results_root("s3://bucket/x")
    assert storage.results_root("file:///tmp/x") == Path("/tmp/x")
    study = _study(tmp_path, "where", 5)
    assert storage.results_location(study, "s3://bucket/x/") == "s3://bucket/x/where"
    assert storage.results_location(study, tmp_path) == tmp_path / "where"


def _lease_body(host: str, age: float) -> bytes:
    return json.dumps({"token": "other", "host": host, "pid": 4242, "start": 1.0,
                       "updated": time.time() - age, "started": "earlier"}).encode()


def test_lease_of_another_host_expires_by_heartbeat(s3: str) -> None:
    """property: a lease of another host whose heartbeat is older than LEASE_SECONDS is
    taken over (by a conditional PUT on its ETag); a fresh one is refused naming its host
    and pid, and is left untouched."""
    fs = _fs()
    key = "bucket/xhost/_run.lock"
    fs.pipe_file(key, _lease_body("elsewhere.example", 0.0))
    with pytest.raises(StorageError, match=r"pid 4242 on elsewhere\.example"):
        objstore.Lease("s3://bucket/xhost").acquire()
    assert json.loads(fs.cat_file(key))["token"] == "other"
    fs.pipe_file(key, _lease_body("elsewhere.example", objstore.LEASE_SECONDS + 5))
    taker = objstore.Lease("s3://bucket/xhost")
    assert taker.conditional  # s3fs: the takeover is an If-Match PUT
    taker.acquire()
    try:
        assert json.loads(fs.cat_file(key))["token"] == taker.token
    finally:
        taker.release()
    assert not fs.exists(key)


def test_takeover_is_conditional_on_the_stale_version(s3: str) -> None:
    """property: the takeover of a dead lease fails if the lease object changed after it
    was judged dead (a second taker that read the same stale version loses: 412), and a
    holder whose lease was taken over learns it at its next renewal without overwriting
    the new holder."""
    fs = _fs()
    key = "bucket/race/_run.lock"
    fs.pipe_file(key, _lease_body("elsewhere.example", objstore.LEASE_SECONDS + 5))
    first, second = objstore.Lease("s3://bucket/race"), objstore.Lease("s3://bucket/race")
    holder, stale_etag = first._read()
    assert holder is not None and stale_etag
    assert second._read()[1] == stale_etag  # both judged the same version dead
    assert first._take_over(stale_etag)
    assert not second._take_over(stale_etag)  # If-Match on a replaced version: refused
    assert json.loads(fs.cat_file(key))["token"] == first.token
    fs.pipe_file(key, _lease_body("elsewhere.example", 0.0))  # someone took it from first
    assert not first.renew() and first.lost
    assert json.loads(fs.cat_file(key))["token"] == "other"
    first.release()  # a lost lease is not deleted
    assert fs.exists(key)
    fs.rm_file(key)


def test_lease_without_conditional_writes(monkeypatch: pytest.MonkeyPatch) -> None:
    """property: on a store whose fsspec driver cannot send If-Match (fsspec's memory
    filesystem here, as any driver but s3fs) the lease falls back to create-if-absent,
    delete-and-create takeover and read-before-write renewal: a live holder refuses a second
    driver, a dead holder's lease is taken over, a holder whose lease was taken learns it
    at renewal and leaves the new lease alone, and a second taker that wins the delete +
    create window is detected by the re-read."""
    import fsspec

    fs = fsspec.filesystem("memory")
    url = "memory://fallback-lease"
    key = "/fallback-lease/_run.lock"
    first = objstore.Lease(url)
    assert not first.conditional
    first.acquire()
    try:
        with pytest.raises(StorageError, match="another run of this study is active"):
            objstore.Lease(url).acquire()
        before = json.loads(fs.cat_file(key))["updated"]
        time.sleep(0.01)
        assert first.renew()
        assert json.loads(fs.cat_file(key))["updated"] > before
    finally:
        first.release()
    assert not fs.exists(key)

    dead = {"token": "x", "host": socket.gethostname(), "pid": 2**22 + 12345, "start": 1.0,
            "updated": time.time()}
    fs.pipe_file(key, json.dumps(dead).encode())
    taker = objstore.Lease(url)
    taker.acquire()  # delete + create, then the re-read after 0.2 s
    assert json.loads(fs.cat_file(key))["token"] == taker.token
    fs.pipe_file(key, json.dumps({**dead, "token": "thief"}).encode())
    assert not taker.renew() and taker.lost
    assert json.loads(fs.cat_file(key))["token"] == "thief"  # not overwritten
    taker.release()  # a lost lease is not deleted
    assert fs.exists(key)

    fs.pipe_file(key, json.dumps(dead).encode())
    loser = objstore.Lease(url)
    real_sleep = time.sleep

    def other_taker_wins(seconds: float) -> None:  # inside the delete + create window
        fs.pipe_file(key, json.dumps({**dead, "token": "winner"}).encode())
        real_sleep(0)

    import types

    # objstore's own clock, with its sleep replaced (the time module itself is untouched)
    monkeypatch.setattr(objstore, "time", types.SimpleNamespace(
        time=time.time, monotonic=time.monotonic, sleep=other_taker_wins))
    with pytest.raises(StorageError, match=r"took the lease .* at the same moment"):
        loser.acquire()
    fs.rm_file(key)


def test_a_run_whose_lease_is_taken_over_stops_submitting(
        tmp_path: Path, s3: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """fault: a grid run on an object store whose lease another driver takes over mid-run
    stops at once (StorageError naming the lease) instead of writing every remaining chunk
    into a prefix it no longer holds and only then saying so; found by a review (the
    driver checked the lease after its last chunk only)."""
    import pipeline.grid.run as grid_run

    monkeypatch.setattr(objstore, "LEASE_SECONDS", 3.0)  # renewed every second
    path = tmp_path / "taken.toml"
    path.write_text(textwrap.dedent(MEDIUM.format(name="taken", n_speed=300)).replace(
        "chunk_size = 400", "chunk_size = 100"))
    study = load_study(path)  # 1200 designs in 12 chunks
    real = grid_run.compute_chunk
    fs = _fs()
    key = "bucket/taken/taken/_run.lock"

    def slow(study: Study, index: int, directory: str, reference: object = None
             ) -> grid_run.ChunkStats:
        if index == 1:  # another driver takes the lease (a live holder elsewhere)
            fs.pipe_file(key, _lease_body("elsewhere.example", 0.0))
        time.sleep(0.4)
        return real(study, index, directory, reference)  # type: ignore[arg-type]

    monkeypatch.setattr(grid_run, "compute_chunk", slow)
    with pytest.raises(StorageError, match="taken over by another driver"):
        run_study(study, workers=1, processes=False, progress=False,
                  results_root="s3://bucket/taken", max_in_flight=1)
    assert len(_chunks("bucket/taken/taken")) <= 6  # takeover seen within ~1 s, not 12
    assert json.loads(fs.cat_file(key))["token"] == "other"  # the new holder's lease kept
    fs.rm(key)


def test_a_young_chunk_is_left_alone_on_any_fsspec_store() -> None:
    """fault: ``damaged_chunks(older_than=...)`` (a shared prefix: another driver may be
    writing) leaves a chunk object without its checksum alone while it is young on every
    fsspec store, not only on S3 (the age was read from s3fs's LastModified only: on the
    memory and local filesystems a write in progress was reported damaged, and deleted);
    the modification time is read from each driver's own info key."""
    import datetime as dt

    import fsspec

    fs = fsspec.filesystem("memory")
    url = "memory://young-chunk/search"
    fs.pipe_file("/young-chunk/search/chunk-000000-0123456789abcdef0123.parquet", b"PAR1 ...")
    assert objstore.damaged_chunks(url, older_than=60.0) == []
    assert len(objstore.damaged_chunks(url)) == 1  # without the guard: damaged
    assert len(objstore.damaged_chunks(url, older_than=0.0)) == 1
    fs.rm("/young-chunk", recursive=True)
    now = time.time()
    stamp = dt.datetime.fromtimestamp(now, dt.UTC)
    for info in ({"LastModified": stamp}, {"mtime": now}, {"created": stamp},
                 {"updated": stamp.isoformat().replace("+00:00", "Z")}):
        assert objstore.modified_seconds(info) == pytest.approx(now, abs=1e-3)
    assert objstore.modified_seconds({"size": 3}) is None


@pytest.mark.parametrize("text", ["abc", "0", "-1", "nan", "inf", ""])
def test_a_bad_lease_time_is_refused_naming_it(text: str,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """fault: $PIPELINE_LEASE_SECONDS that is not a number of seconds >= 1 is refused with
    a StorageError naming the variable and the value, when a lease is needed (it was a
    ValueError traceback at import for every command, or with 0 and below a renewal in a
    busy loop and a lease every other driver judged dead; found by a review)."""
    monkeypatch.setenv(objstore.LEASE_ENV, text)
    with pytest.raises(StorageError, match=f"PIPELINE_LEASE_SECONDS={text!r}"):
        objstore.lease_seconds()
    with pytest.raises(StorageError, match="PIPELINE_LEASE_SECONDS"):
        objstore.Lease("memory://lease-time")
    monkeypatch.setenv(objstore.LEASE_ENV, "5")
    assert objstore.lease_seconds() == 5.0 == objstore.Lease("memory://lease-time").seconds
    monkeypatch.delenv(objstore.LEASE_ENV)
    assert objstore.lease_seconds() == objstore.LEASE_SECONDS


def test_a_missing_bucket_is_named_not_taken_for_contention(
        tmp_path: Path, s3: str, capsys: pytest.CaptureFixture[str]) -> None:
    """fault: --results s3://<no such bucket>/... ends with status 2 and a message that
    says the bucket does not exist, before any work; a review found it reported as
    contention for the lease ("other drivers keep taking it") after five retries (the
    bucket's 404 was read as an object that vanished)."""
    from pipeline.cli import main

    study = _study(tmp_path, "nobucket", 10)
    assert main(["run", str(study.path), "--results", "s3://no-such-bucket/p", "--workers",
                 "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "bucket does not exist" in err and "keep taking" not in err


def test_plot_and_verify_on_an_object_store_as_on_disk(
        tmp_path: Path, s3: str, capsys: pytest.CaptureFixture[str]) -> None:
    """fault: on an object store as on disk, a plot replaces the figures of the one before
    (a stale figure object was kept), and verify of complete results whose chunk objects
    are all gone counts the rows missing and ends with status 1 (it said "no results",
    status 2); found by a review of the local fixes."""
    from pipeline.cli import main

    study = _study(tmp_path, "tidy", 6)  # 24 designs in one chunk
    run_study(study, workers=1, processes=False, progress=False,
              results_root="s3://bucket/tidy")
    fs = _fs()
    stale = "bucket/tidy/tidy/_plots/tidy-safe-stale.png"
    fs.pipe_file(stale, b"a figure of an earlier plot")
    assert main(["plot", "s3://bucket/tidy/tidy"]) == 0
    drawn = [line for line in capsys.readouterr().out.splitlines() if line.endswith(".png")]
    fs.invalidate_cache()
    assert drawn and not fs.exists(stale)
    assert sorted(fs.ls("bucket/tidy/tidy/_plots", detail=False)) == sorted(
        d.removeprefix("s3://") for d in drawn)
    for path in _chunks("bucket/tidy/tidy"):
        fs.rm_file(path)
    assert main(["verify", "s3://bucket/tidy/tidy"]) == 1
    assert "missing: 24 of the 24 rows" in capsys.readouterr().out


def test_a_holder_is_judged_by_its_own_lease_time(s3: str) -> None:
    """fault: a lease records the lease time its holder renews by, and another driver
    judges it by that, not by its own $PIPELINE_LEASE_SECONDS: a holder renewing every
    200 s (600 s leases) with a 100 s old heartbeat is alive for a driver of 60 s leases
    (which took it over before; found by a review); a nonsense recorded time falls back
    to the driver's own."""
    fs = _fs()
    key = "bucket/own-time/_run.lock"
    body = json.loads(_lease_body("elsewhere.example", 100.0))
    fs.pipe_file(key, json.dumps({**body, "lease_seconds": 600.0}).encode())
    with pytest.raises(StorageError, match="another run of this study is active"):
        objstore.Lease("s3://bucket/own-time").acquire()
    fs.pipe_file(key, json.dumps({**body, "lease_seconds": "600"}).encode())
    taker = objstore.Lease("s3://bucket/own-time")  # 60 s: the 100 s old lease is dead
    taker.acquire()
    try:
        assert json.loads(fs.cat_file(key))["lease_seconds"] == objstore.LEASE_SECONDS
    finally:
        taker.release()
