"""Command-line entry points of searches: ``python -m pipeline search`` and the search
branch of ``python -m pipeline plot``.

Both turn validation and storage errors into :class:`pipeline.cli.UsageError` (exit
status 2, the message naming the file, key and value). The figures themselves are drawn
by :mod:`pipeline.plots.search`, imported only when plotting (matplotlib is slow to load).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.errors import StorageError, StudyError
from pipeline.search.file import load_search
from pipeline.search.run import run_search
from pipeline.search.storage import MANIFEST, read_json
from pipeline.search.study import SearchStudy
from pipeline.storage import results_dir


def search_main(args: Any) -> int:
    """``python -m pipeline search STUDY.toml [--trials N] [--storage URL] ...``.

    Validation and storage errors are re-raised as :class:`pipeline.cli.UsageError`, which
    the CLI turns into exit status 2 with the message (file, key, value).
    """
    from pipeline.errors import UsageError

    try:
        search = load_search(args.study)
        run_search(search, trials=args.trials, storage=args.storage,
                   scheduler=args.scheduler, workers=args.workers, results_root=args.results,
                   progress=not args.no_progress)
    except (StudyError, StorageError) as exc:
        raise UsageError(str(exc)) from None
    return 0


def plot_search(study: Any, results_root: str | Path | None = None) -> int:
    """``python -m pipeline plot`` for a search: figures into ``results/<name>/_plots/``.

    ``study`` is a :class:`SearchStudy`, a search-file path, a results directory of a
    search, or any object with a ``path`` attribute naming the search file (a
    :class:`pipeline.grid.study.Study` loaded from it). Prints the files written.
    """
    from pipeline.errors import UsageError
    from pipeline.plots.search import search_figures

    try:
        search = _as_search(study)
        directory = results_dir(search, results_root)  # type: ignore[arg-type]
        if isinstance(study, (str, Path)) and Path(study).is_dir():
            directory = Path(study).absolute()
        for path in search_figures(search, directory):
            print(path)
    except (StudyError, StorageError) as exc:
        raise UsageError(str(exc)) from None
    return 0


def _as_search(study: Any) -> SearchStudy:
    if isinstance(study, SearchStudy):
        return study
    if isinstance(study, (str, Path)):
        p = Path(study)
        if p.is_dir():
            manifest = read_json(p / MANIFEST)
            if manifest is None or "study_file" not in manifest:
                raise StorageError(f"{p} is not a search results directory (no {MANIFEST})")
            return load_search(manifest["study_file"])
        return load_search(p)
    path = getattr(study, "path", None)
    if path is None:
        raise StorageError("plot_search needs a search file or its results directory")
    return load_search(path)
