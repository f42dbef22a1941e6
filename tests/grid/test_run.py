"""Running studies on real Dask clusters: local processes, resume after kill -9 of the
driver, a worker killed mid-run, and separate ``dask scheduler`` / ``dask worker``
processes on loopback."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest

from pipeline import storage
from pipeline.errors import RunError, StorageError
from pipeline.grid.run import run_study
from pipeline.grid.study import Study
from pipeline.grid.studyfile import load_study

# 48 blades, 8 packets, 5 cantilever modes: ~0.1-0.2 s per 400-design chunk on one core
MEDIUM = """
    name = "{name}"
    chunk_size = 400
    [model]
    basis = "cantilever"
    n_modes = 5
    [store]
    n_sets = 2
    [parameters]
    hub_radius = 4.0
    n_packets = [4, 6, 8, 12]
    speed = {{ linspace = [0.0, 10.0, {n_speed}] }}
"""
DASK = Path(sys.executable).with_name("dask")
BLAS1 = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def make_study(tmp_path: Path, name: str, n_speed: int) -> Study:
    path = tmp_path / f"{name}.toml"
    path.write_text(textwrap.dedent(MEDIUM.format(name=name, n_speed=n_speed)))
    return load_study(path)


def check_complete(study: Study, directory: Path) -> pd.DataFrame:
    frame = storage.load(directory)
    assert len(frame) == study.n_designs
    assert frame["design_id"].is_unique
    assert sorted(frame["design_id"]) == list(range(study.n_designs))
    assert not [p for p in directory.iterdir() if p.name.endswith(".tmp")]
    return frame


def wait_for_files(directory: Path, count: int, timeout: float = 120.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        n = len(list(directory.glob("chunk-*.parquet"))) if directory.exists() else 0
        if n >= count:
            return n
        time.sleep(0.05)
    raise AssertionError(f"fewer than {count} chunk files after {timeout} s")


def test_local_cluster_end_to_end(tmp_path: Path) -> None:
    study = make_study(tmp_path, "e2e", 250)  # 1000 designs in 3 chunks
    summary = run_study(study, workers=2, progress=False, results_root=tmp_path / "results")
    assert summary.complete and summary.workers == 2
    assert summary.chunks_computed == study.n_chunks == 3
    assert summary.rows_written == study.n_designs == 1000
    text = str(summary)
    assert "designs/s" in text and str(summary.directory) in text and "LocalCluster" in text
    frame = check_complete(study, summary.directory)
    assert set(frame["n_packets"]) == {4, 6, 8, 12}
    assert (frame["set1_clusters"] >= 1).all()
    # the same command again: nothing to compute, and the summary says so (no "0
    # designs/s", no "0 worker threads")
    again = run_study(study, workers=2, progress=False, results_root=tmp_path / "results")
    text = str(again)
    assert again.complete and again.chunks_computed == 0 and again.chunks_reused == 3
    assert "nothing left to compute" in text and "designs/s" not in text
    assert "worker threads" not in text and "(nothing to do)" in text


def test_workers_pin_blas_threads(tmp_path: Path) -> None:
    from pipeline.cluster import connect

    with connect(None, 1) as (client, _):
        env = next(iter(client.run(lambda: dict(os.environ)).values()))
    assert all(env.get(k) == "1" for k in BLAS1)


def _faults_of_fresh_arrays() -> int:
    """Minor page faults of allocating, filling and freeing a 4 MiB array 40 times."""
    import resource

    import numpy as np

    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(40):
        a = np.ones(2**19)
        del a
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def test_local_workers_reuse_freed_arrays() -> None:
    """property: the local workers run with the allocator settings of
    pipeline.cluster.MALLOC_ENV (not dask's MALLOC_TRIM_THRESHOLD_=65536), so a chunk-sized
    array freed and allocated again is reused from the heap: 40 rounds of a 4 MiB array
    fault in about one array's pages (1,024), where dask's setting maps each afresh (about
    20,000 faults measured in a process started with it)."""
    from pipeline.cluster import MALLOC_ENV, connect

    with connect(None, 1) as (client, _):
        env = next(iter(client.run(lambda: dict(os.environ)).values()))
        faults = next(iter(client.run(_faults_of_fresh_arrays).values()))
    assert all(env.get(k) == v for k, v in MALLOC_ENV.items())
    assert faults < 8 * 1024, faults


@pytest.mark.slow
def test_resume_after_driver_sigkill(tmp_path: Path) -> None:
    study = make_study(tmp_path, "killed", 2500)  # 10,000 designs in 25 chunks
    root = tmp_path / "results"
    script = textwrap.dedent("""
        import sys
        from pipeline.grid import load_study, run_study
        run_study(load_study(sys.argv[1]), workers=2, progress=False, results_root=sys.argv[2])
    """)
    proc = subprocess.Popen([sys.executable, "-c", script, str(study.path), str(root)],
                            start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    directory = storage.results_dir(study, root)
    try:
        wait_for_files(directory, 3)
        os.kill(proc.pid, signal.SIGKILL)  # the driver, mid-run
        proc.wait(timeout=30)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # its orphaned worker processes
    done = len(list(directory.glob("chunk-*.parquet")))
    assert done < study.n_chunks, "the run finished before it was killed"
    assert (directory / storage.LOCK).exists()  # left behind by the dead driver
    summary = run_study(study, workers=2, progress=False, results_root=root)
    assert summary.complete
    assert summary.chunks_reused >= 3
    assert summary.chunks_reused + summary.chunks_computed == study.n_chunks
    check_complete(study, directory)
    assert not (directory / storage.LOCK).exists()


@pytest.mark.slow
def test_worker_killed_mid_run(tmp_path: Path) -> None:
    from distributed import Client, LocalCluster

    study = make_study(tmp_path, "lost-worker", 2500)
    root = tmp_path / "results"
    directory = storage.results_dir(study, root)
    killed: dict[str, int] = {}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None, env=BLAS1) as cluster, Client(cluster) as client:
        pids = client.run(os.getpid)

        def kill_one() -> None:
            killed["files"] = wait_for_files(directory, 2)
            pid = sorted(pids.values())[0]
            os.kill(pid, signal.SIGKILL)
            killed["pid"] = pid

        killer = threading.Thread(target=kill_one, daemon=True)
        killer.start()
        summary = run_study(study, scheduler=cluster.scheduler_address, progress=False,
                            results_root=root)
        killer.join(timeout=5)
    assert "pid" in killed and killed["files"] < study.n_chunks
    assert summary.complete and summary.chunks_computed == study.n_chunks
    check_complete(study, directory)


@contextlib.contextmanager
def dask_processes(tmp_path: Path, n_workers: int) -> Iterator[str]:
    """A real ``dask scheduler`` and ``dask worker`` on loopback; yields the address."""
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, **BLAS1}
    log = open(tmp_path / "dask.log", "wb")
    procs = [subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sched_file)],
                              env=env, stdout=log, stderr=log)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(subprocess.Popen(
            [str(DASK), "worker", "--scheduler-file", str(sched_file), "--nworkers",
             str(n_workers), "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1",
             "--memory-limit", "4GiB"], env=env, stdout=log, stderr=log))
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        log.close()


@pytest.mark.slow
def test_real_scheduler_and_worker_processes(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    study = make_study(tmp_path, "external", 500)
    root = tmp_path / "results"
    with dask_processes(tmp_path, 2) as address:
        summary = run_study(study, scheduler=address, workers=2, progress=False,
                            results_root=root)
        assert summary.complete and summary.scheduler == address and summary.workers == 2
        check_complete(study, summary.directory)
        # the same cluster found through DASK_SCHEDULER_ADDRESS; the rerun has nothing to do
        other = make_study(tmp_path, "external-env", 300)
        monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", address)
        again = run_study(other, progress=False, results_root=root)
        assert again.complete and again.scheduler == address
        check_complete(other, again.directory)


def test_unreachable_scheduler_is_a_run_error(tmp_path: Path) -> None:
    study = make_study(tmp_path, "nowhere", 10)
    with pytest.raises(RunError, match="cannot connect to the Dask scheduler"):
        run_study(study, scheduler="tcp://127.0.0.1:9", progress=False,
                  results_root=tmp_path / "results", connect_timeout=2.0)


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.3, 1.0, 2.5])
def test_early_ctrl_c_prints_no_traceback(delay: float, tmp_path: Path) -> None:
    """fault: Ctrl-C in the first seconds (importing, starting the local cluster, the
    first chunks) ends the run with one line and no traceback from the driver or its
    workers; status 130 (a shell also shows 130 for death by SIGINT, -2 here)."""
    study = Path(__file__).resolve().parents[2] / "studies" / "grid-million.toml"
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", "run", str(study), "--results",
                             str(tmp_path / "r"), "--no-progress"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode in (130, -signal.SIGINT), out
    assert "Traceback" not in out and "interrupted: rerun the same command" in out


@pytest.mark.slow
def test_sigterm_ends_a_run_as_ctrl_c_does_and_it_resumes(tmp_path: Path) -> None:
    """fault: SIGTERM to the driver mid-run (``kill PID``, a batch system's stop) closes
    the cluster and says how to resume, status 130, no traceback (it died with 143 and a
    leaked-semaphore warning); the same command then completes every design once."""
    study = Path(__file__).resolve().parents[2] / "studies" / "grid-million.toml"
    args = [sys.executable, "-m", "pipeline", "run", str(study), "--results",
            str(tmp_path / "r"), "--no-progress"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    while not list((tmp_path / "r" / "grid-million").glob("chunk-*.parquet")):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 130, out
    assert "Traceback" not in out and "interrupted: rerun the same command" in out
    again = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert storage.read_manifest(tmp_path / "r" / "grid-million")["complete"] is True


@pytest.mark.slow
def test_ctrl_c_in_a_terminal_prints_one_line(tmp_path: Path) -> None:
    """fault: a terminal's Ctrl-C reaches the whole process group, workers included; the
    workers ignore it (a Dask preload, pipeline._worker) and the driver stops them: one
    line, no traceback (each worker printed its KeyboardInterrupt and CancelledError)."""
    study = Path(__file__).resolve().parents[2] / "studies" / "grid-million.toml"
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", "run", str(study), "--results",
                             str(tmp_path / "r"), "--no-progress"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while not list((tmp_path / "r" / "grid-million").glob("chunk-*.parquet")):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 130, out
    assert "Traceback" not in out and "interrupted: rerun the same command" in out


def test_ctrl_c_while_a_lost_chunk_is_looked_at_is_not_its_error() -> None:
    """fault: a Ctrl-C while the run waits for a failed chunk's exception is raised, not
    taken for that chunk's error (which would resubmit the chunk and carry on)."""
    from concurrent.futures import CancelledError

    from pipeline.grid.run import _exception

    class Waiting:
        status = "error"

        def __init__(self, raised: BaseException) -> None:
            self.raised = raised

        def exception(self, timeout: float) -> BaseException:
            raise self.raised

    with pytest.raises(KeyboardInterrupt):
        _exception(Waiting(KeyboardInterrupt()))
    cancelled = CancelledError()
    assert _exception(Waiting(cancelled)) is cancelled


def test_summary_accounts_for_the_whole_time() -> None:
    """unit: the summary splits the time into checks, cluster start and compute, and says
    when the checks were mostly the solver's first compilation (a newcomer's first run
    spent 37 of its 42 s there, unexplained)."""
    from dataclasses import replace

    from pipeline.grid.run import COMPILING_SECONDS, RunSummary

    base = RunSummary(
        study="s", directory=Path("results/s"), n_designs=10, n_chunks=1, chunks_computed=1,
        chunks_reused=0, chunks_repaired=0, designs_computed=10, rows_written=10,
        rows_total=10, bytes_written=1000, seconds=40.2, startup_seconds=1.8,
        compute_seconds=1.3, checks_seconds=37.1, scheduler="LocalCluster tcp://x",
        workers=2, resubmitted=0, worker_compute_seconds=2.0)
    text = str(base)
    assert "checks 37.1 s, most of it compiling the solver" in text
    assert "cluster start 1.8 s; compute 1.3 s" in text
    quick = str(replace(base, checks_seconds=COMPILING_SECONDS - 0.1))
    assert "compiling" not in quick and f"checks {COMPILING_SECONDS - 0.1:.1f} s;" in quick


def test_chunks_the_driver_cannot_see_are_not_called_complete(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """fault: workers that write a local results directory the driver does not see (their
    own disk, on another machine) leave the run unfinished with a StorageError saying so,
    not marked complete; and `verify` of complete results from which a chunk is gone
    ends with status 1 and counts the rows missing (both found by a review: the manifest
    said complete with no chunk on the driver's disk, and verify exited 0)."""
    import pipeline.grid.run as grid_run
    from pipeline.cli import main
    from pipeline.errors import StorageError

    study = make_study(tmp_path, "unseen", 250)  # 1000 designs in 3 chunks
    elsewhere = tmp_path / "other-machine"
    elsewhere.mkdir()
    real = grid_run.compute_chunk

    def other_disk(study: Study, index: int, directory: str, reference: object = None
                   ) -> grid_run.ChunkStats:
        return real(study, index, str(elsewhere), reference)  # type: ignore[arg-type]

    monkeypatch.setattr(grid_run, "compute_chunk", other_disk)
    with pytest.raises(StorageError, match="this machine sees 0 sound ones"):
        run_study(study, workers=1, processes=False, progress=False, results_root=tmp_path)
    assert storage.read_manifest(tmp_path / "unseen")["complete"] is False
    monkeypatch.setattr(grid_run, "compute_chunk", real)
    summary = run_study(study, workers=1, processes=False, progress=False,
                        results_root=tmp_path)
    assert summary.complete
    capsys.readouterr()
    assert main(["verify", str(summary.directory)]) == 0
    storage.chunk_files(summary.directory)[1].unlink()
    assert main(["verify", str(summary.directory)]) == 1
    out = capsys.readouterr()
    assert "missing: 400 of the 1000 rows" in out.out and "missing chunks" in out.err


def test_a_chunk_cut_short_during_the_run_leaves_it_unfinished(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """fault: a chunk file truncated after its worker reported it written (a disk error,
    another process) is not counted as seen: the run ends with a StorageError saying a
    chunk was damaged, not marked complete (it used to report every row stored), and the
    next run recomputes it."""
    import pipeline.grid.run as grid_run
    from pipeline.errors import StorageError

    study = make_study(tmp_path, "cut", 250)  # 1000 designs in 3 chunks
    real = grid_run.compute_chunk

    def cut_first(study: Study, index: int, directory: str, reference: object = None
                  ) -> grid_run.ChunkStats:
        stats = real(study, index, directory, reference)  # type: ignore[arg-type]
        if index == 0:
            path = storage.chunk_files(Path(directory))[0]
            path.write_bytes(path.read_bytes()[:100])
        return stats

    monkeypatch.setattr(grid_run, "compute_chunk", cut_first)
    with pytest.raises(StorageError, match="sees 2 sound ones: a chunk file was removed or "
                                           "damaged"):
        run_study(study, workers=1, processes=False, progress=False, results_root=tmp_path)
    assert storage.read_manifest(tmp_path / "cut")["complete"] is False
    monkeypatch.setattr(grid_run, "compute_chunk", real)
    summary = run_study(study, workers=1, processes=False, progress=False,
                        results_root=tmp_path)
    assert summary.complete and len(storage.load(summary.directory)) == 1000


def test_verify_of_an_unfinished_run_says_so(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """unit: ``verify`` of results whose run has not finished (a chunk never written)
    reports its sound chunks (status 0) and says how many of the study's designs are
    stored; it read like finished results."""
    from pipeline.cli import main

    study = make_study(tmp_path, "part", 250)  # 1000 designs in 3 chunks
    summary = run_study(study, workers=1, processes=False, progress=False,
                        results_root=tmp_path)
    manifest = storage.read_manifest(summary.directory)
    storage.write_json_atomic(summary.directory / storage.MANIFEST,
                              {**manifest, "complete": False})
    lost = storage.chunk_files(summary.directory)[0]
    rows = len(pd.read_parquet(lost))
    lost.unlink()
    capsys.readouterr()
    assert main(["verify", str(summary.directory)]) == 0
    out = capsys.readouterr().out
    assert f"incomplete: {1000 - rows} of the study's 1000 designs stored" in out


@pytest.mark.parametrize("damage", ["deleted", "truncated"])
def test_a_lost_manifest_is_rebuilt_from_the_chunk_names(tmp_path: Path, damage: str) -> None:
    """fault: a results directory whose _study.json was deleted or damaged, but whose
    chunks are all named as this study's (a hash of its definition, the index and the
    package version), gets a fresh manifest and keeps its chunks (nothing recomputed);
    it used to be refused, throwing away every row. Chunks of another definition are
    still refused."""
    study = make_study(tmp_path, "lost", 250)  # 1000 designs in 3 chunks
    first = run_study(study, workers=1, processes=False, progress=False,
                      results_root=tmp_path)
    manifest = first.directory / storage.MANIFEST
    if damage == "deleted":
        manifest.unlink()
    else:
        manifest.write_text(manifest.read_text()[:40])
    again = run_study(study, workers=1, processes=False, progress=False,
                      results_root=tmp_path)
    assert again.chunks_computed == 0 and again.complete  # type: ignore[attr-defined]
    assert storage.read_manifest(first.directory)["complete"] is True
    assert len(storage.load(first.directory)) == 1000
    manifest.unlink()
    other = make_study(tmp_path, "lost", 200)  # another definition under the same name
    with pytest.raises(StorageError, match=f"no {storage.MANIFEST}"):
        run_study(other, workers=1, processes=False, progress=False, results_root=tmp_path)
