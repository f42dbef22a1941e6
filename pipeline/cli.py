"""Command line: ``python -m pipeline solve|run|search|plot``, on top of everything.

The module only calls downward (model, evaluation, storage, grid, search, plots) and
imports the heavy parts inside the sub-command that needs them, so ``--help`` is fast.
Bad input (an invalid design field, an unreadable design file, a bad study or search
file) exits with status 2, prints one message naming the field and value, and writes
nothing; a cluster that cannot run exits with status 1. Flags are never abbreviated
(``--thickness`` is not ``--thickness-taper``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline import __version__
from pipeline.errors import (
    DesignError,
    ExpressionError,
    RunError,
    StorageError,
    StudyError,
    UsageError,
)
from pipeline.model.parameters import BASES, COUPLINGS, FIELDS

EXIT_BAD_INPUT = 2


def _add_design_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("design options (MODEL.md names, defaults: paper)")
    for f in FIELDS:
        flag = "--" + f.name.replace("_", "-")
        default = "per basis: cantilever 5, enriched 9" if f.name == "n_modes" else f.default
        text = f"{f.symbol} {f.meaning} (default {default})".replace("%", "%%")
        kwargs: dict[str, Any] = {"dest": f.name, "default": None, "help": text}
        if f.name == "basis":
            kwargs["choices"] = BASES
        if f.name == "coupling":
            kwargs["choices"] = COUPLINGS
        group.add_argument(flag, metavar=f.kind.upper(), **kwargs)


def _add_metric_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("stored results and metrics")
    group.add_argument("--n-sets", type=int, default=None,
                       help="frequency sets stored and measured (default 3)")
    group.add_argument("--cluster-tolerance", type=float, default=None,
                       help="relative gap that separates frequency clusters")
    group.add_argument("--resonance-orders", type=int, default=None,
                       help="engine orders k = 1..K for the resonance margin (default 8)")
    group.add_argument("--method", choices=("cyclic", "dense"), default="cyclic",
                       help="eigensolver path (dense: assembled reference, slow)")


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree of all sub-commands."""
    parser = argparse.ArgumentParser(
        prog="python -m pipeline", allow_abbrev=False,
        description="Natural frequencies of rotating multi-packet blade systems "
                    "(Lim, Chung & Yoo 2009): solve designs, run studies, search, plot.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    no_abbrev: dict[str, Any] = {"allow_abbrev": False}

    solve = sub.add_parser("solve", **no_abbrev,
                           help="solve one design (options) or many (--designs)")
    _add_design_options(solve)
    _add_metric_options(solve)
    solve.add_argument("--json", action="store_true", help="print one JSON object")
    solve.add_argument("--mode-shapes", action="store_true",
                       help="also report tip displacement per blade and nodal diameters")
    solve.add_argument("--designs", type=Path, help="CSV or Parquet file, one design per row")
    solve.add_argument("--output", type=Path, help="Parquet file for --designs results")

    run = sub.add_parser("run", **no_abbrev, help="run a parameter study on a Dask cluster")
    run.add_argument("study", type=Path)
    run.add_argument("--scheduler", default=None,
                     help="address of an existing Dask scheduler (or DASK_SCHEDULER_ADDRESS)")
    run.add_argument("--workers", type=int, default=None,
                     help="worker processes of the local cluster (default: all cores)")
    run.add_argument("--results", type=Path, default=None,
                     help="results root directory (default ./results)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")

    search = sub.add_parser("search", **no_abbrev, help="run an optuna frequency-placement search")
    search.add_argument("study", type=Path)
    search.add_argument("--trials", type=int, default=None, help="trial budget (total)")
    search.add_argument("--storage", default=None, help="optuna storage URL")
    search.add_argument("--scheduler", default=None, help="address of a Dask scheduler")
    search.add_argument("--workers", type=int, default=None, help="parallel batch workers")
    search.add_argument("--results", type=Path, default=None, help="results root directory")
    search.add_argument("--no-progress", action="store_true", help="no progress bar")

    plot = sub.add_parser("plot", **no_abbrev,
                          help="draw the figures of a study or results directory")
    plot.add_argument("target", type=Path, help="STUDY.toml or results directory")
    plot.add_argument("--results", type=Path, default=None, help="results root directory")
    return parser


def _design_columns(args: argparse.Namespace) -> dict[str, Any]:
    return {f.name: getattr(args, f.name) for f in FIELDS if getattr(args, f.name) is not None}


def _metric_options(args: argparse.Namespace) -> Any:
    from pipeline.metrics import MetricOptions

    given = {k: getattr(args, k) for k in ("n_sets", "cluster_tolerance", "resonance_orders")
             if getattr(args, k) is not None}
    try:
        return MetricOptions(**given)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _jsonable(value: Any) -> Any:
    """Plain JSON types; NaN and infinities become null."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _solve_one(args: argparse.Namespace) -> int:
    from pipeline.metrics import design_metrics
    from pipeline.model.parameters import make_designs
    from pipeline.model.solver import solve

    raw = _design_columns(args)
    columns = {k: _parse_scalar(k, v) for k, v in raw.items()}
    designs = make_designs(**columns)
    options = _metric_options(args)
    spectra = solve(designs, method=args.method, mode_shapes=args.mode_shapes)
    row = design_metrics(spectra, designs, options).iloc[0].to_dict()
    one = spectra.design(0)
    out: dict[str, Any] = {"parameters": designs.row(0) | {
        "blades_per_packet": int(designs.blades_per_packet[0])}}
    # per-mode lists under their Parquet names; the short names of the JSON contract
    # (harmonic, set, nodal_diameter, tip_shapes) stay as aliases for this release
    out["frequencies"] = one["frequency"]
    out["harmonics"] = out["harmonic"] = one["harmonic"]
    out["sets"] = out["set"] = one["set"]
    if args.mode_shapes:
        out["mode_nodal_diameter"] = out["nodal_diameter"] = one["nodal_diameter"]
        out["mode_tip_shapes"] = out["tip_shapes"] = one["tip_shapes"]
    out["metrics"] = {k: v for k, v in row.items()
                      if k not in ("frequencies", "harmonics", "sets", "mode_nodal_diameter",
                                   "mode_tip_shapes")}
    out["axial_frequencies"] = spectra.axial(0)
    out["stable"] = bool(spectra.stable[0])
    out["sets_overlap"] = bool(spectra.sets_overlap[0])
    out["method"] = args.method
    out["version"] = __version__
    if args.json:
        print(json.dumps(_jsonable(out)))
    else:
        _print_human(out)
    return 0


def _parse_scalar(name: str, text: str) -> Any:
    """Command-line text to a number where the field is numeric (validation comes later)."""
    kind = next(f.kind for f in FIELDS if f.name == name)
    if kind == "str":
        return text
    try:
        number = float(text)
    except ValueError:
        raise DesignError(name, text, next(f.allowed for f in FIELDS if f.name == name)) from None
    if kind == "int" and number.is_integer():
        return int(number)
    return number


def _print_human(out: dict[str, Any]) -> None:
    p = out["parameters"]
    print("design: " + ", ".join(f"{k}={v}" for k, v in p.items()))
    freq, harm, sets = (np.asarray(out[k]) for k in ("frequencies", "harmonic", "set"))
    for s in np.unique(sets):
        sel = sets == s
        body = " ".join(f"{f:.4f}(h{h})" for f, h in zip(freq[sel], harm[sel], strict=True))
        print(f"set {s}: {body}")
    m = out["metrics"]
    print(f"stable: {out['stable']}  sets overlap: {out['sets_overlap']}")
    keys = [k for k in m if k.startswith("set1_") or k.startswith("resonance")]
    print("  ".join(f"{k}={_short(m[k])}" for k in keys))


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, np.ndarray)):
        return "[" + ", ".join(_short(float(x)) for x in v) + "]"
    return str(v)


def read_designs(path: Path) -> pd.DataFrame:
    """A design table from CSV or Parquet (by extension)."""
    if not path.is_file():
        raise UsageError(f"--designs: no such file: {path}")
    suffix = path.suffix.lower()
    try:
        if suffix == ".csv":
            return pd.read_csv(path)
        if suffix in (".parquet", ".pq"):
            return pd.read_parquet(path)
    except Exception as exc:  # any reader failure is bad input
        raise UsageError(f"--designs: cannot read {path}: {exc}") from None
    raise UsageError(f"--designs: unknown file type {suffix!r} of {path} (use .csv or .parquet)")


def _solve_many(args: argparse.Namespace) -> int:
    from pipeline.evaluate import evaluate_frame

    if args.output is None:
        raise UsageError("--designs needs --output OUT.parquet")
    if _design_columns(args):
        raise UsageError("--designs takes the designs from the file; drop the design options")
    frame = read_designs(args.designs)
    options = _metric_options(args)
    result = evaluate_frame(frame.reset_index(drop=True), options, method=args.method)
    write_table_atomic(result, args.output, metadata={"command": "solve", "version": __version__})
    print(f"wrote {len(result)} designs to {args.output}", file=sys.stderr)
    return 0


def _run(args: argparse.Namespace) -> int:
    """``python -m pipeline run STUDY.toml [--scheduler ADDRESS] [--workers N]``."""
    from pipeline.grid import load_study, run_study
    from pipeline.search import is_search_file

    if is_search_file(args.study):
        raise UsageError(f"{args.study} is a search study: use `python -m pipeline search "
                         f"{args.study}`")
    study = load_study(args.study)
    summary = run_study(study, scheduler=args.scheduler, workers=args.workers,
                        progress=not args.no_progress, results_root=args.results)
    print(summary)
    return 0


def _search(args: argparse.Namespace) -> int:
    """``python -m pipeline search STUDY.toml [--trials N] [--storage URL] ...``."""
    from pipeline.search import load_search, run_search

    search = load_search(args.study)
    run_search(search, trials=args.trials, storage=args.storage, scheduler=args.scheduler,
               workers=args.workers, results_root=args.results,
               progress=not args.no_progress)
    return 0


def _plot(args: argparse.Namespace) -> int:
    """``python -m pipeline plot STUDY.toml|RESULTS_DIR``: figures into ``_plots/``."""
    from pipeline.search import is_search_file, is_search_results
    from pipeline.storage import results_root

    target: Path = args.target
    root = results_root(args.results)
    if is_search_file(target) or is_search_results(target):
        from pipeline.plots import plot_search

        paths = plot_search(target, root)
    else:
        from pipeline.plots import plot_study

        paths = plot_study(target, root)
    for path in paths:
        print(path)
    return 0


def write_table_atomic(frame: pd.DataFrame, path: Path, metadata: dict[str, str]) -> None:
    """Write ``frame`` to Parquet at ``path`` atomically (:func:`storage.write_parquet_atomic`),
    with ``metadata`` as JSON under the file's ``pipeline`` key."""
    import pyarrow as pa

    from pipeline.storage import write_parquet_atomic

    table = pa.Table.from_pandas(frame, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta[b"pipeline"] = json.dumps(metadata).encode()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_parquet_atomic(table.replace_schema_metadata(meta), path)
    except OSError as exc:
        raise UsageError(f"--output: cannot write {path}: {exc}") from None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "solve":
            return _solve_many(args) if args.designs is not None else _solve_one(args)
        if args.command == "run":
            return _run(args)
        if args.command == "search":
            return _search(args)
        if args.command == "plot":
            return _plot(args)
    except (DesignError, UsageError, StudyError, StorageError, ExpressionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RunError as exc:  # the cluster, not the input: no traceback, status 1
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted: rerun the same command to resume", file=sys.stderr)
        return 130
    parser.error(f"unknown command {args.command}")
    return EXIT_BAD_INPUT
