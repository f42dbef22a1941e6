"""Searches with their result rows on an object store (``--results s3://...``), against
the moto S3 server of :mod:`tests.s3server`: rows, checksums and manifest in the prefix,
the optuna storage outside it, one driver per prefix by the lease (or many, sharing a
PostgreSQL storage)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from pipeline import objstore, storage
from pipeline.errors import RunError, SearchError, StorageError
from pipeline.search import load_search, run_search
from tests.search.helpers import cli, quiet_run, tiny

pytest.importorskip("s3fs", reason="s3fs (the dev extra) is needed for s3:// results")

from tests.s3server import fs


def _objects(prefix: str) -> list[str]:
    with contextlib.suppress(FileNotFoundError):
        return sorted(p.rsplit("/", 1)[-1] for p in fs().ls(prefix, detail=False))
    return []


def _chunks(prefix: str) -> list[str]:
    return [n for n in _objects(prefix) if n.startswith("chunk-")]


def _sqlite(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'optuna.db'}"


def _trials(url: str, name: str = "tiny") -> list[object]:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna.load_study(study_name=name, storage=url).trials


def test_search_to_s3_and_read_back(tmp_path: Path, s3: str) -> None:
    """property: a search with --results s3://... stores one row per trial in the prefix,
    readable by pd.read_parquet("s3://...") and pipeline.storage.load; its rows equal
    those of the same search stored locally; a re-run asks nothing; a larger budget
    resumes; a changed search of the same name is refused; the lease is released."""
    path = tiny(tmp_path, trials=20, batch=5)
    url = "s3://bucket/srch/tiny"
    summary = quiet_run(path, "s3://bucket/srch", storage=_sqlite(tmp_path))  # type: ignore[arg-type]
    assert summary.trials == 20 and summary.ran == 20  # type: ignore[attr-defined]
    assert summary.directory == url  # type: ignore[attr-defined]
    frame = pd.read_parquet(url, storage_options=objstore.storage_options())
    assert sorted(frame["design_id"]) == list(range(20))
    loaded = storage.load(url)
    assert list(loaded["design_id"]) == list(range(20))
    local = quiet_run(path, tmp_path / "local", storage=f"sqlite:///{tmp_path / 'l.db'}")
    ref = storage.load(local.directory)  # type: ignore[attr-defined]
    pd.testing.assert_series_equal(loaded["objective_resonance_margin"],
                                   ref["objective_resonance_margin"])
    names = _objects("bucket/srch/tiny")
    assert "_search.json" in names and "_checksums" in names and "_run.lock" not in names
    manifest = json.loads(fs().cat_file("bucket/srch/tiny/_search.json"))
    assert manifest["storage"] == _sqlite(tmp_path)
    again = quiet_run(path, "s3://bucket/srch")  # the storage recorded by the first run
    assert again.ran == 0  # type: ignore[attr-defined]
    more = quiet_run(path, "s3://bucket/srch", trials=30)
    assert more.ran == 10  # type: ignore[attr-defined]
    assert list(storage.load(url)["design_id"]) == list(range(30))
    (tmp_path / "changed").mkdir()
    changed = tiny(tmp_path / "changed", trials=20, batch=5, seed=7)
    with pytest.raises(StorageError, match="different definition"):
        quiet_run(changed, "s3://bucket/srch", storage=_sqlite(tmp_path))


@pytest.mark.parametrize("storage_arg, shown", [
    (None, "(not given)"), (":memory:", ":memory:"),
    ("journal:s3://bucket/x.journal", "journal:s3://bucket/x.journal")])
def test_object_store_needs_a_storage_outside_it(tmp_path: Path, s3: str,
                                                 storage_arg: str | None, shown: str) -> None:
    """unit: an s3:// results root without --storage (the default journal would be in the
    store), with :memory: or with a journal in the store exits 2 naming --storage and
    its value, and writes nothing (no manifest, no lease, no optuna file)."""
    path = tiny(tmp_path)
    args = ["search", str(path), "--results", "s3://bucket/bad", "--workers", "1",
            "--no-progress"] + ([] if storage_arg is None else ["--storage", storage_arg])
    proc = cli(*args)
    assert proc.returncode == 2, proc.stderr
    assert "--storage" in proc.stderr and shown in proc.stderr
    assert "object store" in proc.stderr and "Traceback" not in proc.stderr
    assert _objects("bucket/bad") == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.toml"]
    with pytest.raises(SearchError, match="--storage"):
        run_search(load_search(path), results_root="s3://bucket/bad", storage=storage_arg,
                   workers=1, progress=False)


def test_damaged_row_object_is_found_and_repaired(tmp_path: Path, s3: str) -> None:
    """property: `verify` of an s3 search finds a truncated chunk object (exit 1), `plot`
    leaves it out with a warning, the next search run rewrites its rows (from the optuna
    storage) and `verify` is clean again; one row per trial throughout."""
    path = tiny(tmp_path, trials=15, batch=5)
    db = _sqlite(tmp_path)
    quiet_run(path, "s3://bucket/dmg", storage=db)
    victim = _chunks("bucket/dmg/tiny")[1]
    data = fs().cat_file(f"bucket/dmg/tiny/{victim}")
    fs().pipe_file(f"bucket/dmg/tiny/{victim}", data[: len(data) // 2])
    proc = cli("verify", "s3://bucket/dmg/tiny")
    assert proc.returncode == 1 and f"damaged: {victim}" in proc.stdout, proc.stdout
    assert "rerun `python -m pipeline search" in proc.stderr
    again = quiet_run(path, "s3://bucket/dmg", storage=db)
    assert again.ran == 0  # type: ignore[attr-defined]
    proc = cli("verify", str(path), "--results", "s3://bucket/dmg")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "3 chunk files sound (15 rows), 0 damaged" in proc.stdout
    assert list(storage.load("s3://bucket/dmg/tiny")["design_id"]) == list(range(15))


@pytest.mark.slow
def test_plot_from_object_store_results(tmp_path: Path, s3: str) -> None:
    """unit: `plot` draws a search's and a grid study's figures from s3:// results and
    stores them as PNG objects under <prefix>/_plots/ (skipped by Parquet readers)."""
    from tests.grid.test_objstore import _study

    path = tiny(tmp_path, trials=12, batch=4)
    quiet_run(path, "s3://bucket/plots", storage=_sqlite(tmp_path))
    proc = cli("plot", str(path), "--results", "s3://bucket/plots", timeout=300)
    assert proc.returncode == 0, proc.stderr
    urls = proc.stdout.split()
    assert urls and all(u.startswith("s3://bucket/plots/tiny/_plots/") for u in urls)
    assert any(u.endswith("-history.png") for u in urls)
    for u in urls:
        assert fs().cat_file(u.removeprefix("s3://"))[:8] == b"\x89PNG\r\n\x1a\n"
    by_prefix = cli("plot", "s3://bucket/plots/tiny", timeout=300)
    assert by_prefix.returncode == 0 and by_prefix.stdout.split() == urls, by_prefix.stderr
    assert len(pd.read_parquet("s3://bucket/plots/tiny",
                               storage_options=objstore.storage_options())) == 12
    from pipeline.grid.run import run_study

    study = _study(tmp_path, "gridplot", 5)
    run_study(study, workers=1, progress=False, results_root="s3://bucket/plots")
    proc = cli("plot", str(study.path), "--results", "s3://bucket/plots", timeout=300)
    assert proc.returncode == 0, proc.stderr
    grid_urls = proc.stdout.split()
    assert grid_urls and all(u.startswith("s3://bucket/plots/gridplot/_plots/")
                             and u.endswith(".png") for u in grid_urls)
    assert set(_objects("bucket/plots/gridplot/_plots")) == {u.rsplit("/", 1)[-1]
                                                             for u in grid_urls}


@pytest.mark.slow
def test_kill_and_resume_on_s3(tmp_path: Path, s3: str) -> None:
    """property: while a search driver writes to an s3 prefix a second one is refused
    (the lease); SIGKILL it mid-search; the same command again takes the dead driver's
    lease over, runs the remaining budget, finishes the interrupted trials once and
    leaves one row per trial in the prefix, readable with pd.read_parquet("s3://...")."""
    path = tiny(tmp_path, trials=120, batch=4)
    db = _sqlite(tmp_path)
    args = [sys.executable, "-m", "pipeline", "search", str(path), "--workers", "1",
            "--results", "s3://bucket/kill", "--no-progress", "--storage", db]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while len(_chunks("bucket/kill/tiny")) < 5:
            assert time.monotonic() < deadline and proc.poll() is None, proc.stderr
            time.sleep(0.05)
        second = cli(*args[3:])
        assert second.returncode == 2, second.stderr
        assert "another driver of this search is active" in second.stderr
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    assert "_run.lock" in _objects("bucket/kill/tiny")  # the dead driver's lease
    before = _trials(db)
    assert 0 < len(before) < 120
    again = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    ran = int(again.stdout.split(";")[1].split()[0])
    finished_before = sum(t.state.is_finished() for t in before)  # type: ignore[attr-defined]
    assert 120 - len(before) <= ran <= 120 - finished_before
    trials = _trials(db)
    assert len(trials) == 120 and all(t.state.is_finished()  # type: ignore[attr-defined]
                                      for t in trials)
    fs().invalidate_cache()  # this process listed the prefix before the re-run changed it
    frame = pd.read_parquet("s3://bucket/kill/tiny",
                            storage_options=objstore.storage_options())
    assert sorted(frame["design_id"]) == list(range(120))
    assert "_run.lock" not in _objects("bucket/kill/tiny")


def test_lease_of_another_host_guards_the_search_prefix(tmp_path: Path, s3: str) -> None:
    """property: a fresh lease of a driver on another host keeps a search off the prefix
    (exit-2 error naming its pid and host, nothing written); once its heartbeat is older
    than LEASE_SECONDS it is taken over and the search runs; a driver whose lease is
    taken over meanwhile refuses to write more rows."""
    from pipeline.search.shared import LeaseClaims
    from pipeline.search.storage import Driver

    path = tiny(tmp_path, trials=6, batch=3)
    db = _sqlite(tmp_path)
    other = {"token": "other", "host": "elsewhere.example", "pid": 4242, "start": 1.0,
             "started": "earlier"}
    key = "bucket/held/tiny/_run.lock"
    fs().pipe_file(key, json.dumps({**other, "updated": time.time()}).encode())
    with pytest.raises(StorageError, match=r"another driver of this search is active "
                                           r"\(pid 4242 on elsewhere\.example"):
        quiet_run(path, "s3://bucket/held", storage=db)
    assert _objects("bucket/held/tiny") == ["_run.lock"]
    assert not (tmp_path / "optuna.db").exists()
    stale = time.time() - objstore.LEASE_SECONDS - 5
    fs().pipe_file(key, json.dumps({**other, "updated": stale}).encode())
    summary = quiet_run(path, "s3://bucket/held", storage=db)
    assert summary.ran == 6  # type: ignore[attr-defined]
    assert "_run.lock" not in _objects("bucket/held/tiny")
    claims = LeaseClaims("s3://bucket/held/tiny", Driver("s3://bucket/held/tiny"))
    try:
        claims.check()
        fs().pipe_file(key, json.dumps({**other, "updated": time.time()}).encode())
        assert not claims.lease.renew()
        with pytest.raises(StorageError, match="was taken over by another driver"):
            claims.check()
    finally:
        claims.close()
    assert json.loads(fs().cat_file(key))["token"] == "other"  # not deleted by the loser


def test_empty_prefix_is_a_clear_error(tmp_path: Path, s3: str) -> None:
    """unit: verify, plot and load of a prefix that holds no results exit 2 / raise
    StorageError saying to run first (not an empty success), and write nothing."""
    for args in (("verify", "s3://bucket/nothing/tiny"), ("plot", "s3://bucket/nothing/tiny")):
        proc = cli(*args)
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert "s3://bucket/nothing/tiny" in proc.stderr and "run" in proc.stderr
        assert "Traceback" not in proc.stderr
    with pytest.raises(StorageError, match="no result files in s3://bucket/nothing/tiny"):
        storage.load("s3://bucket/nothing/tiny")
    assert _objects("bucket/nothing") == []


def test_driver_cut_off_from_the_store_stops_writing(tmp_path: Path, s3: str) -> None:
    """property: a lease no renewal has reached for 2/3 of LEASE_SECONDS (the store out of
    reach) makes the search driver stop before its next write, since another host may
    judge it dead and take over (RunError, status 1, as any storage lost; a review found
    status 2); a renewal that reaches the store lifts it; a renewal
    whose PUT had succeeded before a retry got 412 still finds the lease its own."""
    from pipeline.search.shared import LeaseClaims
    from pipeline.search.storage import Driver

    claims = LeaseClaims("s3://bucket/cut/tiny", Driver("s3://bucket/cut/tiny"))
    try:
        claims.check()
        claims.lease.renewed -= objstore.LEASE_SECONDS  # no renewal for a whole lease
        with pytest.raises(RunError, match="could not be renewed"):  # status 1: store lost
            claims.check()
        assert claims.lease.renew()
        claims.check()
        stale_etag = claims.lease.etag
        assert claims.lease.renew()  # the lease moved on: our own newer version
        claims.lease.etag = stale_etag  # as if the reply of that PUT had been lost
        assert claims.lease.renew() and not claims.lease.lost
        claims.check()
    finally:
        claims.close()
    assert _objects("bucket/cut/tiny") == []


def test_orphan_checksums_listed_before_the_chunks(s3: str, monkeypatch) -> None:
    """unit: remove_orphan_checksums lists the checksums before the chunk objects, so a
    chunk another driver writes meanwhile (object first, checksum after) keeps its
    checksum; a checksum whose chunk is really gone is deleted."""
    root = "bucket/orphans/tiny"
    fs().pipe_file(f"{root}/_checksums/chunk-0-gone.parquet.sha256", b"x\n")
    listing = objstore._listing
    calls: list[str] = []

    def racing(filesystem, path):  # another driver writes chunk 1 after the first listing
        out = listing(filesystem, path)
        calls.append(path)
        if len(calls) == 1:
            fs().pipe_file(f"{root}/chunk-1-new.parquet", b"data")
            fs().pipe_file(f"{root}/_checksums/chunk-1-new.parquet.sha256", b"y\n")
        return out

    monkeypatch.setattr(objstore, "_listing", racing)
    objstore.remove_orphan_checksums(f"s3://{root}")
    left = sorted(p.rsplit("/", 1)[-1] for p in fs().find(f"{root}/_checksums"))
    assert left == ["chunk-1-new.parquet.sha256"]
