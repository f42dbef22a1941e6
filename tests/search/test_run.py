"""Running searches (:mod:`pipeline.search.run`, ``trials``, ``storage``): batching,
resume, recovery, several drivers, Dask."""

from __future__ import annotations

import io
import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
import pytest

from pipeline.errors import StorageError
from pipeline.evaluate import evaluate_frame
from pipeline.search import load_search, parse_search, run_search
from pipeline.search.evaluate import evaluate_trials, operating_margin
from pipeline.search.storage import open_storage
from pipeline.search.summary import pareto_mask
from pipeline.storage import load
from tests.search.helpers import BASE, cli, journal_trials, quiet_run, tiny

# -------------------------------------------------------------------------- searching


OPT = BASE.replace("[parameters]", "[parameters]\nspeed = 2.0") + """
[search]
trials = 50
seed = 3
batch_size = 4
[search.space]
n_packets = { divisors = true }
shroud_position = { low = 0.25, high = 1.0, step = 0.25 }
thickness_taper = { low = 0.0, high = 0.6, step = 0.1 }
[[search.objectives]]
metric = "set1_width"
direction = "maximize"
"""


def test_finds_known_optimum_of_small_grid(tmp_path: Path) -> None:
    """property: TPE finds the exact optimum of a 168-design grid within 50 trials.

    The optimum (widest set 1: one packet, shroud at the tip, thickness taper 0.3, an
    interior value) is computed here by evaluating the whole grid; it is unique (the runner
    up is 0.2 % lower). Offline, seeds 0-7 all found it within 50 trials.
    """
    search = parse_search(OPT.replace("{name}", "opt"), path=tmp_path / "opt.toml")
    grid = [dict(zip(("n_packets", "shroud_position", "thickness_taper"), v, strict=True))
            for v in itertools.product(search.space[0].choices, [0.25, 0.5, 0.75, 1.0],
                                       [round(0.1 * i, 10) for i in range(7)])]
    rows = evaluate_trials(search, list(enumerate(grid)))
    values = rows["objective_set1_width"].to_numpy(dtype=float)
    best = values.max()
    assert np.isclose(values, best, rtol=1e-9).sum() == 1
    summary = run_search(search, results_root=tmp_path / "r", workers=1, progress=False,
                         out=io.StringIO())
    found = summary.best.iloc[0]
    assert found["objective_set1_width"] == pytest.approx(best, rel=1e-9)
    assert (int(found["n_packets"]), found["shroud_position"],
            found["thickness_taper"]) == (1, 1.0, pytest.approx(0.3))


def test_same_seed_same_trials(tmp_path: Path) -> None:
    """property: a sequential run is reproducible from its seed; another seed differs."""
    path = tiny(tmp_path, trials=16, batch=4)
    cols = ["trial", "n_packets", "shroud_position", "shroud_stiffness"]
    runs = []
    for root in ("a", "b"):
        quiet_run(path, tmp_path / root)
        runs.append(load(tmp_path / root / "tiny")[cols])
    pd.testing.assert_frame_equal(runs[0], runs[1])
    other = tiny(tmp_path, name="tiny", trials=16, batch=4, seed=2)
    quiet_run(other, tmp_path / "c")
    assert not load(tmp_path / "c" / "tiny")[cols].equals(runs[0])


def test_operating_points_take_the_worst(tmp_path: Path) -> None:
    """exactness: a trial's objective is the minimum margin over its operating speeds and its
    stored row is the governing speed."""
    search = load_search(tiny(tmp_path))
    params = {"n_packets": 3, "shroud_position": 0.7, "shroud_stiffness": 5.0}
    row = evaluate_trials(search, [(0, params)]).iloc[0]
    per_speed = evaluate_frame(pd.DataFrame([{"n_blades": 12, "basis": "cantilever",
                                              "n_modes": 3, **params, "speed": s}
                                             for s in (1.5, 2.0, 2.5)]), search.options)
    margins = per_speed["resonance_margin"].to_numpy()
    assert row["objective_resonance_margin"] == pytest.approx(margins.min(), rel=1e-12)
    assert row["speed"] == (1.5, 2.0, 2.5)[int(np.argmin(margins))]
    assert row["operating_points"] == 3 and row["trial_state"] == "COMPLETE"


def test_operating_margin_sees_crossings_between_speeds(tmp_path: Path) -> None:
    """analytic: f = 3 at speeds 1 and 2 has margins 1/3 (k = 2, 4) and 1/3 (k = 1, 2) at
    the samples, but the 2E line passes f = 3 at speed 1.5: operating_margin is 0."""
    out = pd.DataFrame({"resonance_margin": [1 / 3, 1 / 3], "speed": [1.0, 2.0],
                        "frequencies": [np.array([3.0]), np.array([3.0])]})
    np.testing.assert_allclose(operating_margin(out, 1, 2, 2), [0.0, 0.0])
    np.testing.assert_allclose(operating_margin(out, 1, 2, 1), [1 / 3, 1 / 3])
    path = tiny(tmp_path, name="om")
    path.write_text(path.read_text().replace('metric = "resonance_margin"',
                                             'metric = "operating_margin"'))
    search = load_search(path)
    row = evaluate_trials(search, [(0, {"n_packets": 3, "shroud_position": 0.7,
                                        "shroud_stiffness": 5.0})]).iloc[0]
    assert row["objective_operating_margin"] <= row["resonance_margin"]


def test_resume_runs_remaining_budget_and_enqueue_first(tmp_path: Path) -> None:
    """unit: re-running resumes (no new study), --trials raises the budget; enqueued
    designs are the first trials; Parquet has one row per trial in the grid schema."""
    path = tiny(tmp_path, trials=10, extra="[[search.enqueue]]\nn_packets = 4\n"
                "shroud_position = 1.0\nshroud_stiffness = 10.0\n")
    s1 = quiet_run(path, tmp_path / "r")
    s2 = quiet_run(path, tmp_path / "r")
    s3 = quiet_run(path, tmp_path / "r", trials=15)
    assert (s1.ran, s2.ran, s3.ran) == (10, 0, 5)  # type: ignore[attr-defined]
    frame = load(tmp_path / "r" / "tiny")
    assert list(frame["design_id"]) == list(range(15)) and frame["trial"].equals(
        frame["design_id"])
    first = frame.iloc[0]
    assert (first["n_packets"], first["shroud_position"], first["shroud_stiffness"]) == (
        4, 1.0, 10.0)
    grid_cols = evaluate_frame(pd.DataFrame({"n_blades": [12], "n_packets": [3]}),
                               load_search(path).options).columns
    assert set(grid_cols) <= set(frame.columns)
    assert pd.read_parquet(tmp_path / "r" / "tiny").shape == frame.shape


def test_recovers_trials_a_dead_driver_left_running(tmp_path: Path) -> None:
    """unit: RUNNING trials owned by no live driver are finished once: from their Parquet
    row when it was written before the crash, else by evaluating them."""
    from pipeline.search.storage import write_trials

    path = tiny(tmp_path, trials=6, batch=3)
    root = tmp_path / "r"
    quiet_run(path, root)
    search = load_search(path)
    study = optuna.load_study(study_name="tiny", storage=open_storage(None, root / "tiny"))
    orphans = [study.ask(search.distributions) for _ in range(3)]  # a driver that died
    written = evaluate_trials(search, [(t.number, t.params) for t in orphans[:1]])
    write_trials(search, written, root / "tiny")  # it had stored its first row
    summary = quiet_run(path, root, trials=10)
    assert summary.ran == 3  # type: ignore[attr-defined]  # two orphans + one new trial
    trials = journal_trials(root / "tiny", "tiny")
    assert len(trials) == 10 and all(t.state.is_finished() for t in trials)
    assert trials[6].values[0] == pytest.approx(written["objective_resonance_margin"].iloc[0])
    assert list(load(root / "tiny")["design_id"]) == list(range(10))


def test_a_driver_finishes_the_trials_of_one_that_dies_while_it_runs(tmp_path: Path) -> None:
    """property: driver B finds trials RUNNING under a live driver A of the same results
    directory; once B has asked its budget it waits for A, and when A dies (here a stand-in
    process killed once B has asked its budget) B claims and finishes A's trials: the
    search ends with exactly its budget, none left RUNNING (B used to exit 0 leaving
    them)."""
    import json as json_module

    from pipeline.search.storage import DRIVERS
    from pipeline.storage import pid_namespace, process_start

    path = tiny(tmp_path, trials=6, batch=3)
    root = tmp_path / "r"
    quiet_run(path, root)
    search = load_search(path)
    study = optuna.load_study(study_name="tiny", storage=open_storage(None, root / "tiny"))
    held = [study.ask(search.distributions).number for _ in range(2)]  # A's trials
    stand_in = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])

    def die_once_b_waits() -> None:  # A dies only after B has asked its whole budget
        deadline = time.monotonic() + 100
        while len(journal_trials(root / "tiny", "tiny")) < 10 and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.5)
        stand_in.kill()
        stand_in.wait()  # reaped: no zombie left to look alive

    killer = threading.Thread(target=die_once_b_waits)
    try:
        (root / "tiny" / DRIVERS).mkdir(exist_ok=True)
        (root / "tiny" / DRIVERS / "a0a0a0a0a0a0a0a0.json").write_text(json_module.dumps({
            "host": os.uname().nodename, "pid": stand_in.pid,
            "start": process_start(stand_in.pid), "pid_namespace": pid_namespace(),
            "updated": time.time(), "running": held}))
        killer.start()
        summary = quiet_run(path, root, trials=10)
    finally:
        killer.join()
        if stand_in.poll() is None:
            stand_in.kill()
            stand_in.wait()
    assert summary.ran == 4  # type: ignore[attr-defined]  # two new trials, A's two
    trials = journal_trials(root / "tiny", "tiny")
    assert len(trials) == 10 and all(t.state.is_finished() for t in trials)
    assert list(load(root / "tiny")["design_id"]) == list(range(10))


def test_missing_rows_are_rewritten(tmp_path: Path) -> None:
    """unit: a finished trial whose Parquet file was lost gets its row back on re-run."""
    path = tiny(tmp_path, trials=10, batch=5)
    root = tmp_path / "r"
    quiet_run(path, root)
    before = load(root / "tiny")
    sorted((root / "tiny").glob("chunk-*.parquet"))[1].unlink()
    assert quiet_run(path, root).ran == 0  # type: ignore[attr-defined]
    after = load(root / "tiny")
    assert list(after["design_id"]) == list(range(10))
    pd.testing.assert_series_equal(after["objective_resonance_margin"],
                                   before["objective_resonance_margin"])


@pytest.mark.parametrize("on_failure", ["fail", "penalise"])
def test_rows_of_lost_tasks_are_rebuilt_not_evaluated(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, on_failure: str) -> None:
    """unit: a batch whose evaluation task was lost failed its trials (or penalised
    them); when their chunk is lost too, the rerun writes that recorded failure again
    instead of evaluating the designs, which would store a row optuna never saw."""
    import pipeline.search.run as run_module

    real = run_module.evaluate_trials

    def lost(search: object, items: list[tuple[int, dict[str, object]]]) -> pd.DataFrame:
        if any(number == 5 for number, _ in items):
            raise RuntimeError("worker lost")
        return real(search, items)  # type: ignore[arg-type]

    monkeypatch.setattr(run_module, "evaluate_trials", lost)
    text = tiny(tmp_path, trials=10, batch=5).read_text()
    if on_failure == "penalise":
        text = text.replace("[search]\n", '[search]\non_failure = "penalise"\npenalty = -10.0\n')
    path = tmp_path / "lost.toml"
    path.write_text(text.replace('name = "tiny"', 'name = "lost"'))
    root = tmp_path / "r"
    quiet_run(path, root)
    monkeypatch.setattr(run_module, "evaluate_trials", real)
    before = load(root / "lost")
    assert before.loc[5, "fail_reason"].startswith("evaluation task failed: RuntimeError")
    sorted((root / "lost").glob("chunk-*.parquet"))[1].unlink()  # trials 5..9
    assert quiet_run(path, root).ran == 0  # type: ignore[attr-defined]
    after = load(root / "lost")
    assert list(after["design_id"]) == list(range(10))
    trials = journal_trials(root / "lost", "lost")
    for number in range(5, 10):
        assert after.loc[number, "fail_reason"] == before.loc[number, "fail_reason"]
        assert after.loc[number, "trial_state"] == trials[number].state.name
    assert bool(after.loc[5, "penalised"]) == (on_failure == "penalise")


def test_rebuilt_failures(tmp_path: Path) -> None:
    """unit: which finished trials get their row rebuilt from optuna's record (a lost
    task, a driver dead while sampling: no design was evaluated) and which are evaluated
    again (every other trial, failed designs included: evaluating gives their row)."""
    from optuna.distributions import IntDistribution
    from optuna.trial import TrialState, create_trial

    from pipeline.search.evaluate import LOST_TASK, UNSAMPLED, rebuilt_failure

    search = load_search(tiny(tmp_path))

    def trial(reason: str | None, **attrs: object) -> optuna.trial.FrozenTrial:
        t = create_trial(state=TrialState.FAIL, params={"n_packets": 4},
                         distributions={"n_packets": IntDistribution(2, 12)},
                         user_attrs={**({"fail_reason": reason} if reason else {}), **attrs})
        t.number = 7
        return t

    row = rebuilt_failure(search, trial(UNSAMPLED))
    assert row is not None and row.loc[0, "design_id"] == 7
    assert row.loc[0, "trial_state"] == "FAIL" and row.loc[0, "fail_reason"] == UNSAMPLED
    penalising = tmp_path / "pen.toml"
    penalising.write_text(tiny(tmp_path).read_text().replace(
        "[search]\n", '[search]\non_failure = "penalise"\npenalty = -10.0\n'))
    pen = rebuilt_failure(load_search(penalising),
                          trial(f"{LOST_TASK}: KilledWorker", penalised=True))
    assert pen is not None and bool(pen.loc[0, "penalised"])
    assert pen.loc[0, "trial_state"] == "COMPLETE"
    assert pen.loc[0, "objective_resonance_margin"] == -10.0
    assert rebuilt_failure(search, trial("LinAlgError: singular")) is None
    assert rebuilt_failure(search, trial(None)) is None


def test_damaged_trial_chunks_are_repaired(tmp_path: Path) -> None:
    """fault: a truncated and a bit-flipped trial chunk make neither the rerun nor
    ``plot`` crash: plot leaves them out with a warning, the rerun removes them and
    rewrites their rows from the optuna storage (each trial once, values unchanged)."""
    from pipeline.plots import plot_search

    path = tiny(tmp_path, trials=15, batch=5)
    root = tmp_path / "r"
    quiet_run(path, root)
    before = load(root / "tiny")
    files = sorted((root / "tiny").glob("chunk-*.parquet"))
    data = files[0].read_bytes()
    files[0].write_bytes(data[: len(data) // 2])
    flipped = bytearray(files[2].read_bytes())
    flipped[len(flipped) // 2] ^= 1
    files[2].write_bytes(bytes(flipped))
    with pytest.warns(UserWarning, match="damaged"):
        assert plot_search(path, root)
    assert quiet_run(path, root).ran == 0  # type: ignore[attr-defined]
    after = load(root / "tiny")
    assert list(after["design_id"]) == list(range(15))
    pd.testing.assert_series_equal(after["objective_resonance_margin"],
                                   before["objective_resonance_margin"])


def test_changed_definition_is_refused(tmp_path: Path) -> None:
    """unit: a changed search never mixes with the stored one (exit 2, says what to do)."""
    path = tiny(tmp_path, trials=4, batch=4)
    quiet_run(path, tmp_path / "r")
    path.write_text(path.read_text().replace("high = 1000.0", "high = 100.0"))
    with pytest.raises(StorageError, match="different definition"):
        quiet_run(path, tmp_path / "r")


def test_failed_and_penalised_trials(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """unit: a non-finite objective or a solver error fails the trial (reason recorded in
    Parquet and in optuna's user attrs), never the search; penalise completes it."""
    import pipeline.evaluate

    real = pipeline.evaluate.evaluate_frame

    def flaky(frame: pd.DataFrame, *args: object, **kwargs: object) -> pd.DataFrame:
        if (frame["n_packets"] == 6).any():
            raise np.linalg.LinAlgError("synthetic solver failure")
        return real(frame, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(pipeline.evaluate, "evaluate_frame", flaky)
    extra = "".join(f"[[search.enqueue]]\nn_packets = {n}\nshroud_position = {p}\n"
                    for n, p in ((6, 0.9), (4, 0.4), (4, 0.9)))
    body = tiny(tmp_path, trials=6, batch=3, extra=extra).read_text().replace(
        'metric = "resonance_margin"', 'expr = "log(shroud_position - 0.5)"')
    path = tmp_path / "fail.toml"
    path.write_text(body.replace('name = "tiny"', 'name = "fail"'))
    quiet_run(path, tmp_path / "r")
    frame = load(tmp_path / "r" / "fail")
    assert frame.loc[0, "trial_state"] == "FAIL"
    assert "LinAlgError: synthetic solver failure" in frame.loc[0, "fail_reason"]
    assert frame.loc[1, "trial_state"] == "FAIL" and "is nan" in frame.loc[1, "fail_reason"]
    assert frame.loc[2, "trial_state"] == "COMPLETE" and frame.loc[2, "fail_reason"] == ""
    trials = journal_trials(tmp_path / "r" / "fail", "fail")
    assert trials[0].state == optuna.trial.TrialState.FAIL
    assert "synthetic" in trials[0].user_attrs["fail_reason"]

    pen = tmp_path / "pen.toml"
    pen.write_text(path.read_text().replace('name = "fail"', 'name = "pen"').replace(
        "[search]\n", '[search]\non_failure = "penalise"\npenalty = -10.0\n'))
    quiet_run(pen, tmp_path / "r")
    frame = load(tmp_path / "r" / "pen")
    assert list(frame.loc[:1, "trial_state"]) == ["COMPLETE", "COMPLETE"]
    assert list(frame.loc[:1, "objective_objective_0"]) == [-10.0, -10.0]
    assert frame.loc[:1, "penalised"].all() and not frame.loc[:1, "feasible"].any()


def test_multi_objective_constraints_pareto(tmp_path: Path) -> None:
    """unit: two objectives and a constraint through optuna's constraint API; the summary
    front is feasible and non-dominated."""
    body = tiny(tmp_path, trials=24, batch=6).read_text() + (
        "[[search.objectives]]\nname = 'cost'\nexpr = 'log(shroud_stiffness)'\n"
        "direction = 'minimize'\n[[search.constraints]]\nname = 'pos'\n"
        "expr = '0.5 - shroud_position'\n")
    path = tmp_path / "mo.toml"
    path.write_text(body.replace('name = "tiny"', 'name = "mo"'))
    summary = quiet_run(path, tmp_path / "r")
    best = summary.best  # type: ignore[attr-defined]
    assert len(best) >= 1 and best["feasible"].all() and (best["shroud_position"] >= 0.5).all()
    frame = load(tmp_path / "r" / "mo")
    ok = frame[frame["feasible"]]
    vals = ok[["objective_resonance_margin", "objective_cost"]].to_numpy()
    front = ok[pareto_mask(vals, [True, False])]
    assert set(front["trial"]) == set(best["trial"])
    trials = journal_trials(tmp_path / "r" / "mo", "mo")
    assert all(set(t.constraints) == {"pos"} for t in trials)




# ------------------------------------------------------------ processes, kill, Dask


@pytest.mark.slow
def test_parallel_processes_exact_budget(tmp_path: Path) -> None:
    """property: three driver processes on one journal storage stop at exactly the budget
    and every trial is in Parquet exactly once."""
    path = tiny(tmp_path, trials=90, batch=2)
    root = tmp_path / "r"
    procs = [subprocess.Popen([sys.executable, "-m", "pipeline", "search", str(path),
                               "--workers", "1", "--results", str(root), "--no-progress"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(3)]
    outs = [p.communicate(timeout=180) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    ran = [int(o[0].split(";")[1].split()[0]) for o in outs]
    assert sum(ran) == 90 and sum(r > 0 for r in ran) >= 2, ran
    trials = journal_trials(root / "tiny", "tiny")
    assert len(trials) == 90 and all(t.state.is_finished() for t in trials)
    frame = load(root / "tiny")
    assert list(frame["design_id"]) == list(range(90))
    params = {tuple(sorted(t.params.items())) for t in trials}
    assert len(params) == 90  # the drivers did not replay each other's draws


@pytest.mark.slow
def test_kill_and_resume(tmp_path: Path) -> None:
    """property: SIGKILL mid-search, re-run the same command: the remaining budget runs,
    interrupted trials are finished once, Parquet ends with one row per trial."""
    path = tiny(tmp_path, trials=120, batch=4)
    root = tmp_path / "r"
    args = [sys.executable, "-m", "pipeline", "search", str(path), "--workers", "1",
            "--results", str(root), "--no-progress"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while len(list((root / "tiny").glob("chunk-*.parquet"))) < 5:
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    before = journal_trials(root / "tiny", "tiny")
    assert 0 < len(before) < 120
    again = subprocess.run(args, capture_output=True, text=True, timeout=180)
    assert again.returncode == 0, again.stderr
    ran = int(again.stdout.split(";")[1].split()[0])
    finished_before = sum(t.state.is_finished() for t in before)
    assert 120 - len(before) <= ran <= 120 - finished_before
    trials = journal_trials(root / "tiny", "tiny")
    assert len(trials) == 120 and all(t.state.is_finished() for t in trials)
    assert list(load(root / "tiny")["design_id"]) == list(range(120))


@pytest.mark.slow
def test_dask_local_cluster(tmp_path: Path) -> None:
    """unit: batches on a two-process local Dask cluster (no lost or duplicated trials)."""
    path = tiny(tmp_path, trials=24, batch=3)
    proc = cli("search", str(path), "--workers", "2", "--results", str(tmp_path / "r"),
               "--no-progress", timeout=240)
    assert proc.returncode == 0, proc.stderr
    assert "24 trials (24 complete" in proc.stdout
    frame = load(tmp_path / "r" / "tiny")
    assert list(frame["design_id"]) == list(range(24))
    assert len(journal_trials(tmp_path / "r" / "tiny", "tiny")) == 24


def test_an_unreachable_scheduler_stops_the_search_before_it_writes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """fault: a search whose --scheduler is out of reach ends with RunError (status 1, as
    `run`) before it writes anything into its results directory; found by a review (it
    ended with StorageError, status 2, after writing _search.json, the journal and its
    _drivers entry)."""
    import functools

    import pipeline.cluster
    from pipeline.errors import RunError

    monkeypatch.setattr(pipeline.cluster, "connect",
                        functools.partial(pipeline.cluster.connect, timeout=1.0))
    root = tmp_path / "r"
    with pytest.raises(RunError, match="cannot connect to the Dask scheduler"):
        run_search(load_search(tiny(tmp_path)), results_root=root,
                   scheduler="tcp://127.0.0.1:1", progress=False, out=io.StringIO())
    assert [p for p in root.rglob("*") if p.is_file()] == []


def test_a_torn_journal_record_is_dropped_on_resume(tmp_path: Path) -> None:
    """property: a driver killed (or out of disk) while appending leaves a last journal
    line without its newline; the next run drops it before appending and reaches the
    budget (every later open used to fail with a JSONDecodeError: the search was lost)."""
    path = tiny(tmp_path, trials=6, batch=3)
    root = tmp_path / "r"
    quiet_run(path, root)
    journal = root / "tiny" / "_optuna.journal"
    whole = journal.read_bytes()
    journal.write_bytes(whole + b'{"op_code": 5, "worker_id": "x", "trial_id": 3, "val')
    summary = quiet_run(path, root, trials=9)
    assert summary.ran == 3  # type: ignore[attr-defined]
    assert journal.read_bytes().startswith(whole)
    trials = journal_trials(root / "tiny", "tiny")
    assert len(trials) == 9 and all(t.state.is_finished() for t in trials)
    assert list(load(root / "tiny")["design_id"]) == list(range(9))


def test_a_full_disk_under_the_journal_is_a_clear_error(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """bad environment: the journal's append failing with ENOSPC ends the search with a
    StorageError naming the storage and what to do (it used to be a raw OSError
    traceback, status 1)."""
    import errno

    from optuna.storages.journal import JournalFileBackend

    path = tiny(tmp_path, trials=6, batch=3)
    root = tmp_path / "r"
    quiet_run(path, root)

    def full(self: object, logs: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(JournalFileBackend, "append_logs", full)
    with pytest.raises(StorageError, match=r"cannot write.*ENOSPC.*free disk space"):
        quiet_run(path, root, trials=9)


def test_rows_without_their_trial_storage_are_not_replaced(tmp_path: Path) -> None:
    """property: a search whose journal was deleted while its trial rows remain is
    refused (StorageError naming both), nothing rewritten; it used to start a new search
    over the old rows (a trial stored twice, or every earlier row replaced)."""
    path = tiny(tmp_path, trials=6, batch=3)
    root = tmp_path / "r"
    quiet_run(path, root)
    before = {p.name: p.read_bytes() for p in (root / "tiny").glob("chunk-*.parquet")}
    (root / "tiny" / "_optuna.journal").unlink()
    with pytest.raises(StorageError, match=r"chunk files of trials.*has no such search"):
        quiet_run(path, root)
    assert {p.name: p.read_bytes() for p in (root / "tiny").glob("chunk-*.parquet")} == before
    assert not (root / "tiny" / "_optuna.journal").exists()


def test_verify_counts_the_rows_a_finished_search_is_missing(tmp_path: Path) -> None:
    """property: a search that ends with every trial finished records its row count in
    its manifest; ``verify`` of it with a chunk file deleted exits 1 naming the missing
    rows (it used to say all sound, status 0), and a rerun restores them."""
    import json as json_module

    path = tiny(tmp_path, trials=6, batch=3)
    root = tmp_path / "r"
    quiet_run(path, root)
    manifest = json_module.loads((root / "tiny" / "_search.json").read_text())
    assert manifest["complete"] is True and manifest["rows"] == 6
    assert cli("verify", str(path), "--results", str(root)).returncode == 0
    first = sorted((root / "tiny").glob("chunk-*.parquet"))[0]
    lost = len(pd.read_parquet(first))
    first.unlink()
    proc = cli("verify", str(path), "--results", str(root))
    assert proc.returncode == 1 and f"missing: {lost} of the 6 rows" in proc.stdout
    quiet_run(path, root)
    assert cli("verify", str(path), "--results", str(root)).returncode == 0


def test_a_budget_below_the_stored_trials_says_so(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """unit: ``--trials`` below the trials a search already holds asks nothing and says so
    on stderr (it ended silently, as if it had run)."""
    path = tiny(tmp_path, trials=6, batch=3)
    root = tmp_path / "r"
    quiet_run(path, root)
    capsys.readouterr()
    summary = quiet_run(path, root, trials=4)
    assert summary.ran == 0  # type: ignore[attr-defined]
    assert "budget of 4 trials is below the 6 already in" in capsys.readouterr().err
    assert len(journal_trials(root / "tiny", "tiny")) == 6
