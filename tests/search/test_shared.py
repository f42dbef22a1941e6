"""Searches shared between machines on a PostgreSQL storage (:mod:`pipeline.search.shared`),
against a real throw-away server (:mod:`tests.search.postgres`). Two results roots stand
for two machines that share no disk."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import optuna
import pytest

from pipeline.search.shared import OWNER, is_postgres
from pipeline.storage import load
from tests.search.helpers import tiny
from tests.search.postgres import Server, fresh_database, start_server, stop_server


def _server() -> Server:
    try:
        return start_server()
    except FileNotFoundError as exc:  # .ci/run installs them: CI never skips
        pytest.skip(f"{exc} not installed (apt-get install postgresql-15)")


@pytest.fixture(scope="module")
def server() -> Iterator[Server]:
    s = _server()
    yield s
    stop_server(s)


@pytest.fixture
def url(server: Server, request: pytest.FixtureRequest) -> str:
    return fresh_database(server, request.node.name.lower()[:60])


def _args(path: Path, root: Path, url: str) -> list[str]:
    return [sys.executable, "-m", "pipeline", "search", str(path), "--workers", "1",
            "--results", str(root), "--no-progress", "--storage", url]


def _driver(path: Path, root: Path, url: str) -> subprocess.Popen[str]:
    return subprocess.Popen(_args(path, root, url), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _rerun(path: Path, root: Path, url: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(_args(path, root, url), capture_output=True, text=True,
                          timeout=300)


def _trials(url: str, name: str = "tiny") -> list[optuna.trial.FrozenTrial]:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = optuna.storages.RDBStorage(url, engine_kwargs={"poolclass": _nullpool()})
    try:
        return optuna.load_study(study_name=name, storage=storage).trials
    finally:
        storage.engine.dispose()


def _nullpool() -> type:
    from sqlalchemy.pool import NullPool

    return NullPool


def _chunks(root: Path) -> int:
    return len(list((root / "tiny").glob("chunk-*.parquet")))


def _ran(stdout: str) -> int:
    return int(stdout.split(";")[1].split()[0])


def test_is_postgres() -> None:
    """unit: which storage URLs are coordinated through PostgreSQL."""
    assert is_postgres("postgresql://u@h/db") and is_postgres("postgresql+psycopg2://h/db")
    assert not is_postgres(None) and not is_postgres("sqlite:///x.db")
    assert not is_postgres("journal:/tmp/x.journal") and not is_postgres(":memory:")


def test_a_driver_that_lost_its_session_stops(tmp_path: Path, url: str) -> None:
    """unit: the claims check passes while the driver's session holds its liveness lock,
    and raises StorageError once the lock is gone (released, or the session terminated by
    the server; RunError then, the storage lost): other drivers then take its trials, so
    it must not write again."""
    import sqlalchemy

    from pipeline.errors import RunError, StorageError
    from pipeline.search.file import load_search
    from pipeline.search.shared import _NS_DRIVER, PostgresClaims

    search = load_search(tiny(tmp_path))
    claims = PostgresClaims(url, search, tmp_path / "r")
    try:
        claims.check()
        for key in (-5, 7):  # a negative id too: pg_locks shows keys as unsigned oids
            claims._sql("SELECT pg_advisory_unlock(:a, :b)", a=_NS_DRIVER, b=claims.id)
            assert claims._sql("SELECT pg_try_advisory_lock(:a, :b)", a=_NS_DRIVER, b=key)
            claims.id = key
            claims.check()
        claims._sql("SELECT pg_advisory_unlock(:a, :b)", a=_NS_DRIVER, b=claims.id)
        with pytest.raises(StorageError, match="no longer holds the lock"):
            claims.check()
    finally:
        claims.close()
    claims = PostgresClaims(url, search, tmp_path / "r")
    try:
        claims.check()
        pid = claims._sql("SELECT pg_backend_pid()")
        engine = sqlalchemy.create_engine(url, isolation_level="AUTOCOMMIT")
        with engine.connect() as conn:
            conn.execute(sqlalchemy.text("SELECT pg_terminate_backend(:p)"), {"p": pid})
        engine.dispose()
        for _ in range(2):  # the first use finds it gone, later ones too: status 1, as
            # when the server goes away (it was a StorageError, status 2, found by a review)
            with pytest.raises(RunError, match="lost the optuna storage"):
                claims.check()
    finally:
        claims.close()


def _kill_third_once(procs: list[subprocess.Popen[str]], ready: Callable[[], bool]) -> None:
    """SIGKILL the third driver once ``ready()`` holds (within 120 s, while it runs), then
    wait for the other two, which must succeed."""
    deadline = time.monotonic() + 120
    while not ready():
        assert time.monotonic() < deadline and procs[2].poll() is None
        time.sleep(0.02)
    os.kill(procs[2].pid, signal.SIGKILL)
    procs[2].communicate()
    outs = [p.communicate(timeout=300) for p in procs[:2]]
    assert all(p.returncode == 0 for p in procs[:2]), outs


@pytest.mark.slow
def test_two_machines_three_drivers_one_killed(tmp_path: Path, url: str) -> None:
    """property: the issue's scenario. Two working copies (two results roots, no shared
    disk), three drivers (two on copy A, one on B), B's driver SIGKILLed mid-search, then
    B re-runs: the storage ends with exactly the budget, every trial finished once, and
    each copy's results directory holds every trial exactly once with equal values."""
    budget = 120
    path = tiny(tmp_path, trials=budget, batch=2)
    a, b = tmp_path / "A", tmp_path / "B"
    procs = [_driver(path, a, url), _driver(path, a, url), _driver(path, b, url)]
    # killed mid-search, once it has stored rows of its own
    _kill_third_once(procs, lambda: _chunks(b) >= 3)
    # the live drivers waited for every trial and recovered the killed driver's ones
    trials = _trials(url)
    assert len(trials) == budget and all(t.state.is_finished() for t in trials)
    again = _rerun(path, b, url)
    assert again.returncode == 0, again.stderr
    assert _ran(again.stdout) == 0  # nothing left to evaluate: B only gathers
    trials = _trials(url)
    assert len(trials) == budget and all(t.state.is_finished() for t in trials)
    frames = [load(root / "tiny") for root in (a, b)]
    for frame in frames:
        assert list(frame["design_id"]) == list(range(budget))
    col = "objective_resonance_margin"
    np.testing.assert_array_equal(frames[0][col].to_numpy(), frames[1][col].to_numpy())
    told = np.array([t.values[0] if t.values else np.nan for t in trials])
    np.testing.assert_array_equal(frames[0][col].to_numpy(), told)
    assert len({tuple(sorted(t.params.items())) for t in trials}) == budget


@pytest.mark.slow
def test_killed_machine_recovered_by_rerun_elsewhere(tmp_path: Path, url: str) -> None:
    """property: the only driver, on copy A, is SIGKILLed; a run on copy B resumes the
    search (A's RUNNING trials are re-run, not double-counted); A re-runs and gathers:
    both directories end with every trial once."""
    budget = 60
    path = tiny(tmp_path, trials=budget, batch=3)
    a, b = tmp_path / "A", tmp_path / "B"
    proc = _driver(path, a, url)
    deadline = time.monotonic() + 120
    while _chunks(a) < 4:
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    before = _trials(url)
    assert 0 < len(before) < budget
    finished = sum(t.state.is_finished() for t in before)
    other = _rerun(path, b, url)
    assert other.returncode == 0, other.stderr
    assert budget - len(before) <= _ran(other.stdout) <= budget - finished
    back = _rerun(path, a, url)
    assert back.returncode == 0, back.stderr
    assert _ran(back.stdout) == 0
    trials = _trials(url)
    assert len(trials) == budget and all(t.state.is_finished() for t in trials)
    for root in (a, b):
        assert list(load(root / "tiny")["design_id"]) == list(range(budget))


@pytest.mark.slow
def test_concurrent_first_starts(tmp_path: Path, url: str) -> None:
    """property: five drivers started at once on an empty database (optuna's schema not
    yet created) all succeed and the budget is exact."""
    path = tiny(tmp_path, trials=20, batch=2)
    procs = [_driver(path, tmp_path / f"r{i}", url) for i in range(5)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    assert not any("Traceback" in o[1] for o in outs)
    assert sum(_ran(o[0]) for o in outs) == 20
    trials = _trials(url)
    assert len(trials) == 20 and all(t.state.is_finished() for t in trials)
    assert all(isinstance(t.system_attrs.get(OWNER), int) for t in trials)
    for i in range(5):
        assert list(load(tmp_path / f"r{i}" / "tiny")["design_id"]) == list(range(20))


@pytest.mark.slow
def test_server_going_away_mid_search(tmp_path: Path) -> None:
    """property: the database stops mid-search: the driver exits with status 1 and a
    one-line error (no traceback), the rows on disk are intact; once the server is back
    the same command resumes and ends with every trial once."""
    server = _server()
    try:
        url = fresh_database(server, "away")
        budget = 200
        path = tiny(tmp_path, trials=budget, batch=2)
        root = tmp_path / "r"
        proc = _driver(path, root, url)
        deadline = time.monotonic() + 120
        while _chunks(root) < 5:
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.02)
        server.stop("fast")
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 1, (out, err)
        assert "Traceback" not in err
        assert "lost the optuna storage" in err and "run the same command again" in err
        kept = load(root / "tiny")
        assert kept["design_id"].is_unique and len(kept) >= 10
        server.start()
        again = subprocess.run(proc.args, capture_output=True, text=True, timeout=300)
        assert again.returncode == 0, again.stderr
        trials = _trials(url)
        assert len(trials) == budget and all(t.state.is_finished() for t in trials)
        final = load(root / "tiny")
        assert list(final["design_id"]) == list(range(budget))
        merged = final.set_index("design_id").loc[kept["design_id"]]
        np.testing.assert_array_equal(merged["objective_resonance_margin"].to_numpy(),
                                      kept["objective_resonance_margin"].to_numpy())
    finally:
        stop_server(server)


def test_unreachable_server_is_a_clear_error(tmp_path: Path) -> None:
    """unit: a storage URL nobody answers: exit status 1, one message, no traceback,
    nothing in Parquet."""
    from tests.search.postgres import free_port

    path = tiny(tmp_path, trials=4, batch=2)
    url = f"postgresql+psycopg2://pb@127.0.0.1:{free_port()}/none"
    proc = _rerun(path, tmp_path / "r", url)
    assert proc.returncode == 1, proc.stderr
    assert "cannot reach the optuna storage" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not list((tmp_path / "r").rglob("*.parquet"))


@pytest.mark.slow
def test_machines_share_one_object_store_prefix(tmp_path: Path, url: str, s3: str) -> None:
    """property: three drivers (three "machines", no shared disk) write their rows into
    one s3 prefix, coordinated by PostgreSQL (no lease); one is SIGKILLed mid-search and
    the survivors recover its trials; its re-run evaluates nothing. The prefix ends with
    every trial exactly once (load refuses a design id stored twice), equal to the values
    told to optuna, and `verify` finds every object sound."""
    pytest.importorskip("s3fs")
    from tests.s3server import fs

    budget = 60
    path = tiny(tmp_path, trials=budget, batch=2)
    root = "s3://bucket/shared"

    def chunks() -> int:
        fs().invalidate_cache()
        try:
            return sum(p.rsplit("/", 1)[-1].startswith("chunk-")
                       for p in fs().ls("bucket/shared/tiny", detail=False))
        except FileNotFoundError:
            return 0

    procs = [_driver(path, root, url) for _ in range(3)]  # type: ignore[arg-type]
    _kill_third_once(procs, lambda: chunks() >= 6)
    again = _rerun(path, root, url)  # type: ignore[arg-type]
    assert again.returncode == 0, again.stderr
    assert _ran(again.stdout) == 0
    trials = _trials(url)
    assert len(trials) == budget and all(t.state.is_finished() for t in trials)
    frame = load(f"{root}/tiny")
    assert list(frame["design_id"]) == list(range(budget))
    told = np.array([t.values[0] if t.values else np.nan for t in trials])
    np.testing.assert_array_equal(frame["objective_resonance_margin"].to_numpy(), told)
    proc = subprocess.run([sys.executable, "-m", "pipeline", "verify", f"{root}/tiny"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and f"({budget} rows), 0 damaged" in proc.stdout, proc.stdout
    fs().invalidate_cache()
    assert not fs().exists("bucket/shared/tiny/_run.lock")


@pytest.mark.slow
def test_chunk_left_without_checksum_on_a_shared_prefix(
        tmp_path: Path, url: str, s3: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """property: a driver killed between a chunk's PUT and its checksum's leaves a chunk
    that a new run cannot tell from a write in progress on another machine (its start
    leaves it alone: a lease of an hour here, so only the end can settle it); the re-run
    right after settles it at its end (every trial in it finished), and `verify` then
    finds every object sound, with each trial stored once."""
    pytest.importorskip("s3fs")
    monkeypatch.setenv("PIPELINE_LEASE_SECONDS", "3600")  # inherited by the drivers
    from tests.s3server import fs

    budget = 12
    path = tiny(tmp_path, trials=budget, batch=4)
    root = "s3://bucket/unsealed"
    first = _rerun(path, root, url)  # type: ignore[arg-type]
    assert first.returncode == 0, first.stderr
    fs().invalidate_cache()
    sums = sorted(fs().ls("bucket/unsealed/tiny/_checksums", detail=False))
    assert len(sums) == 3
    fs().rm_file(sums[1])  # as if its writer had been killed before this PUT
    again = _rerun(path, root, url)  # type: ignore[arg-type]
    assert again.returncode == 0, again.stderr
    assert _ran(again.stdout) == 0  # the rows come back from the database
    proc = subprocess.run([sys.executable, "-m", "pipeline", "verify", f"{root}/tiny"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and f"({budget} rows), 0 damaged" in proc.stdout, proc.stdout
    assert list(load(f"{root}/tiny")["design_id"]) == list(range(budget))
