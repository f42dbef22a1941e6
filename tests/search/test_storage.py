"""Trial storage URLs (:mod:`pipeline.search.storage`): checked before anything is written."""

from __future__ import annotations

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
