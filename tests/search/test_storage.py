"""Trial storage URLs (:mod:`pipeline.search.storage`): checked before anything is written."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from pipeline.cli import main
from tests.search.helpers import tiny

BAD_URLS = ["", "   ", "garbage", "/tmp", "sqlite:////nonexistent/dir/x.db",
            "sqlite:///:memory:", "mysql://u@127.0.0.1/db", "postgresql://u@127.0.0.1:1/db",
            "nosuchdialect://x/y", "journal:/", "journal:/nonexistent/dir/x.journal"]


def files_under(path: Path) -> list[str]:
    return sorted(str(p) for p in path.rglob("*"))


@pytest.mark.parametrize("url", BAD_URLS)
def test_bad_storage_urls_exit_2_and_write_nothing(url: str, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """unit: an empty, unparsable, driverless, in-memory SQLite or unwritable storage is
    refused naming --storage (exit 2), and neither the results directory nor its
    manifest is created, so the plain command works afterwards."""
    path = tiny(tmp_path, trials=2, batch=2)
    before = files_under(tmp_path)
    assert main(["search", str(path), "--storage", url, "--results",
                 str(tmp_path / "r"), "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--storage" in err and "Traceback" not in err
    assert files_under(tmp_path) == before
    assert main(["search", str(path), "--results", str(tmp_path / "r"), "--workers", "1",
                 "--no-progress"]) == 0


def test_read_only_sqlite_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """unit: an SQLite file in a directory that cannot be written is refused (exit 2). The
    directory's access is denied through os.access, so the test means the same as root."""
    import pipeline.search.storage as trial_storage

    locked = tmp_path / "ro"
    locked.mkdir()
    real = trial_storage.os.access
    monkeypatch.setattr(trial_storage.os, "access",
                        lambda p, mode: False if Path(p) == locked else real(p, mode))
    path = tiny(tmp_path, trials=2, batch=2)
    assert main(["search", str(path), "--storage", f"sqlite:///{locked}/x.db", "--results",
                 str(tmp_path / "r"), "--no-progress"]) == 2
    assert "cannot write" in capsys.readouterr().err
    assert not (tmp_path / "r").exists() and not any(locked.iterdir())


def test_unreachable_server_exits_1_and_writes_nothing(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    """unit: a well-formed URL whose server does not answer is exit 1, one line, nothing
    written."""
    path = tiny(tmp_path, trials=2, batch=2)
    assert main(["search", str(path), "--storage",
                 "postgresql+psycopg2://u@127.0.0.1:1/db", "--results",
                 str(tmp_path / "r"), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "cannot reach the optuna storage" in err and "nothing was written" in err
    assert not (tmp_path / "r").exists()


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@example(url="-:")  # starts like an option: CI found it
@given(url=st.one_of(st.text(max_size=30),
                     st.builds(lambda s, r: f"{s}://{r}", st.sampled_from(
                         ["sqlite", "mysql", "postgresql", "oracle", "xyz", "journal", ""]),
                         st.text(alphabet="abc/:@.%?#", max_size=15))))
def test_generated_storage_urls(url: str, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    """property: any --storage string is either refused before anything is written (exit
    2 naming --storage, or 1 for an unreachable server) or accepted; never a traceback."""
    path = tiny(tmp_path, trials=1, batch=1, name="g")
    results = tmp_path / "gr"
    from pipeline.errors import RunError, SearchError
    from pipeline.search import load_search
    from pipeline.search.storage import check_storage

    try:
        check_storage(url, load_search(path), results)
    except SearchError as exc:
        assert exc.key == "--storage"
        # --storage=URL: a value starting with "-" stays a value (argparse)
        assert main(["search", str(path), f"--storage={url}", "--results", str(results),
                     "--no-progress"]) == 2
        assert not results.exists()
    except RunError:
        assert not results.exists()


@pytest.mark.parametrize("kind", ["sqlite", "journal"])
def test_one_results_directory_per_local_storage(kind: str, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """contract: the drivers of a search on an SQLite or journal ``--storage`` coordinate
    through their results directory (lock, running trials), so a second results directory
    for the same stored search is refused (exit 2, naming ``--results`` and the first one,
    nothing written); the first one again is fine, and once it is moved away the storage
    serves the new one, which gets every row."""
    from pipeline.storage import load

    path = tiny(tmp_path, trials=4, batch=2)
    url = f"sqlite:///{tmp_path}/s.db" if kind == "sqlite" else f"journal:{tmp_path}/s.journal"
    args = ["search", str(path), "--storage", url, "--workers", "1", "--no-progress"]
    assert main([*args, "--results", str(tmp_path / "a")]) == 0
    capsys.readouterr()
    before = files_under(tmp_path)
    assert main([*args, "--results", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert f"--results {tmp_path / 'a'}" in err and str(tmp_path / "a" / "tiny") in err
    assert "Traceback" not in err
    assert files_under(tmp_path) == before
    assert main([*args, "--results", str(tmp_path / "a")]) == 0
    (tmp_path / "a").rename(tmp_path / "moved")
    assert main([*args, "--results", str(tmp_path / "b")]) == 0
    assert sorted(load(tmp_path / "b" / "tiny")["design_id"]) == [0, 1, 2, 3]


def test_default_journals_bind_nothing(tmp_path: Path) -> None:
    """contract: without ``--storage`` each results directory has its own journal, so the
    same search runs in two of them independently."""
    path = tiny(tmp_path, trials=2, batch=2)
    for root in ("a", "b"):
        assert main(["search", str(path), "--results", str(tmp_path / root), "--workers", "1",
                     "--no-progress"]) == 0


def test_first_starts_with_two_results_directories(tmp_path: Path) -> None:
    """property: two drivers started together on one new SQLite storage with different
    results directories: one runs the whole budget, the other is refused (exit 2, no
    traceback), whichever check it meets (before anything is written, or when it binds
    the study); the storage creation itself is not raced either (it was: optuna's schema
    stamp failed with a UNIQUE constraint)."""
    path = tiny(tmp_path, trials=30, batch=2)
    url = f"sqlite:///{tmp_path}/s.db"
    procs = [subprocess.Popen([sys.executable, "-m", "pipeline", "search", str(path),
                               "--storage", url, "--results", str(tmp_path / root),
                               "--workers", "1", "--no-progress"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for root in ("a", "b")]
    outs = [p.communicate(timeout=180) for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 2], outs
    winner = "ab"[[p.returncode for p in procs].index(0)]
    loser_err = outs["ab".index(winner) ^ 1][1]
    assert "Traceback" not in loser_err and f"--results {tmp_path / winner}" in loser_err
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    trials = optuna.load_study(study_name="tiny", storage=url).trials
    assert len(trials) == 30 and all(t.state.is_finished() for t in trials)
    from pipeline.storage import load

    assert sorted(load(tmp_path / winner / "tiny")["design_id"]) == list(range(30))


def test_remove_settled_damage(tmp_path: Path) -> None:
    """property: a chunk left without its checksum (its writer killed between the two
    files), or with a wrong one, goes once all its trials are finished, and only then; a
    sound chunk never."""
    from pipeline.search.storage import remove_settled_damage
    from pipeline.storage import checksum_path, chunk_files, verify_results
    from tests.search.helpers import quiet_run

    quiet_run(tiny(tmp_path, trials=12, batch=4), tmp_path / "r")
    directory = tmp_path / "r" / "tiny"
    files = chunk_files(directory)
    assert len(files) == 3
    checksum_path(files[1]).unlink()
    everything = set(range(12))
    assert remove_settled_damage(directory, everything - {5}) == []  # a trial running
    assert files[1].exists()
    assert remove_settled_damage(directory, everything) == [files[1]]
    assert chunk_files(directory) == [files[0], files[2]]
    assert remove_settled_damage(directory, everything) == []
    assert not verify_results(directory).damaged
    checksum_path(files[2]).write_text("0" * 64 + "\n")  # a wrong checksum: damaged too
    assert remove_settled_damage(directory, everything) == [files[2]]
    assert chunk_files(directory) == [files[0]]


@pytest.mark.parametrize("url, shown", [
    ("postgresql+psycopg2://u:secret@h/db", "postgresql+psycopg2://u:***@h/db"),
    ("postgresql+psycopg2://u@h/db?password=secret&sslmode=require",
     "postgresql+psycopg2://u@h/db?password=***&sslmode=require"),
    ("mysql+pymysql://u@h/db?PASSWORD=secret", "mysql+pymysql://u@h/db?PASSWORD=***"),
    ("postgresql+psycopg2://u:pa/ss@h/db", "postgresql+psycopg2://u:***@h/db"),
    ("postgresql+psycopg2://u:p%40ss@h/db", "postgresql+psycopg2://u:***@h/db"),
    ("sqlite:///tmp/x.db", "sqlite:///tmp/x.db"),
    ("postgresql+psycopg2://u@h:5432/db", "postgresql+psycopg2://u@h:5432/db"),
    ("postgresql+psycopg2://u:pw@h/opt?sslmode=require&application_name=blades",
     "postgresql+psycopg2://u:***@h/opt?sslmode=require&application_name=blades"),
    ("postgresql+psycopg2://u:pw@/opt?host=/var/run/pg",
     "postgresql+psycopg2://u:***@/opt?host=/var/run/pg"),
    ("postgresql+psycopg2://u:pw@h/db?options=a@b", "postgresql+psycopg2://u:***@h/db?options=a@b"),
])
def test_storage_passwords_are_masked_in_every_form(url: str, shown: str) -> None:
    """unit: the storage recorded in _search.json and shown in messages never holds a
    password: neither user:PASSWORD@ (a '/' in it included) nor a ?password= parameter
    (found by a review: the query form was stored and printed in clear); every other
    character stays as given (query order, unencoded paths: a resumed search compares
    the label with the recorded one), and URLs without one are shown unchanged."""
    from pipeline.search.storage import storage_label

    assert storage_label(url, "r") == shown
    assert "secret" not in storage_label(url, "r")
