"""Command line: ``python -m pipeline solve|run|search|plot|verify``, on top of everything.

The module only calls downward (model, evaluation, storage, grid, search, plots) and
imports the heavy parts inside the sub-command that needs them, so ``--help`` is fast.
Bad input (an invalid design field, an unreadable design file, a bad study or search
file) exits with status 2, prints one message naming the field and value, and writes
nothing; a cluster that cannot run exits with status 1. Ctrl-C exits with status 130 and
one line, and so does any error that follows a Ctrl-C (a press that a library swallowed
and turned into an error of its own), naming that error; a press that a library swallowed
without an error still ends the command with 130 (``solve`` then writes and prints
nothing). Flags are never abbreviated
(``--thickness`` is not ``--thickness-taper``).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from pipeline import __version__
from pipeline.cluster import (
    check_cluster_flags,
    check_interrupt,
    remembered_interrupts,
    was_interrupted,
)
from pipeline.errors import (
    DesignError,
    ExpressionError,
    IncompleteResultsWarning,
    RunError,
    StorageError,
    StudyError,
    UsageError,
)
from pipeline.model.parameters import BASES, COUPLINGS, FIELD_BY_NAME, FIELDS, is_number_text
from pipeline.model.units import BLADE, COUNTERPARTS, PHYSICAL_NAMES, QUANTITIES

if TYPE_CHECKING:
    import pyarrow as pa

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def _add_design_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("design options (model names, defaults: paper)")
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
    _add_physical_options(parser)


def _add_physical_options(parser: argparse.ArgumentParser) -> None:
    """Engineering units (:mod:`pipeline.model.units`), each in place of its counterpart."""
    group = parser.add_argument_group(
        "physical design options (SI numbers or strings with units, e.g. '0.5 m', "
        "'210 GPa', '3000 rpm'; a physical design gives blade length, chord, thickness, "
        "Young's modulus and density; each other option replaces its dimensionless "
        "counterpart)")
    for q in QUANTITIES:
        text = f"{q.meaning}, {q.unit} (e.g. {q.example!r})".replace("%", "%%")
        group.add_argument("--" + q.name.replace("_", "-"), dest=q.name, default=None,
                           metavar="QTY", help=text)


def _add_metric_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("stored results and metrics")
    group.add_argument("--n-sets", type=int, default=None,
                       help="frequency sets stored and measured (default 3)")
    group.add_argument("--cluster-tolerance", type=float, default=None,
                       help="relative gap that separates frequency clusters")
    group.add_argument("--resonance-orders", default=None, metavar="ORDERS",
                       help="engine orders of the resonance and SAFE margins: K (orders "
                            "1..K, default 8) or a comma list with ranges, e.g. 1-8,92,184")
    group.add_argument("--excitation-threshold", type=float, default=None,
                       help="force factor F_k at which a mode counts as excited "
                            "(safe_* columns; default 0.1)")
    group.add_argument("--method", choices=("cyclic", "dense"), default="cyclic",
                       help="eigensolver path (dense: assembled reference, slow)")


def _positive_int(text: str) -> int:
    """An integer >= 1 (``--workers 0`` never silently means "all cores")."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, not {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, not {value}")
    return value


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
    solve.add_argument("--mode-forces", action="store_true",
                       help="also report F_k of every stored mode for every engine order "
                            "(mode_forces: one list per mode, in the order of the orders)")
    solve.add_argument("--designs", type=Path, help="CSV or Parquet file, one design per row")
    solve.add_argument("--output", help="Parquet file for --designs results")

    run = sub.add_parser("run", **no_abbrev, help="run a parameter study on a Dask cluster")
    run.add_argument("study", type=Path)
    run.add_argument("--scheduler", default=None,
                     help="address of an existing Dask scheduler (or DASK_SCHEDULER_ADDRESS)")
    run.add_argument("--workers", type=_positive_int, default=None,
                     help="worker processes of the local cluster (default: all cores)")
    run.add_argument("--results", type=_results_root, default=None,
                     help="results root: directory or fsspec URL such as s3://bucket/prefix "
                          "(default ./results)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")

    search = sub.add_parser("search", **no_abbrev, help="run an optuna frequency-placement search")
    search.add_argument("study", type=Path)
    search.add_argument("--trials", type=int, default=None, help="trial budget (total)")
    search.add_argument("--storage", default=None,
                        help="optuna storage URL (postgresql+psycopg2://... shares the "
                             "search between machines)")
    search.add_argument("--scheduler", default=None, help="address of a Dask scheduler")
    search.add_argument("--workers", type=_positive_int, default=None,
                        help="parallel batch workers")
    search.add_argument("--results", type=_results_root, default=None,
                        help="results root: directory or fsspec URL such as "
                             "s3://bucket/prefix (then --storage is required: a database "
                             "URL or journal:LOCAL_PATH)")
    search.add_argument("--no-progress", action="store_true", help="no progress bar")

    verify = sub.add_parser("verify", **no_abbrev,
                            help="check every result chunk against its checksum")
    verify.add_argument("target", type=str,
                        help="STUDY.toml, results directory or s3://.../<study> prefix")
    verify.add_argument("--results", type=_results_root, default=None,
                        help="results root: directory or fsspec URL")

    plot = sub.add_parser("plot", **no_abbrev,
                          help="draw the figures of a study or results directory")
    plot.add_argument("target", type=str,
                      help="STUDY.toml, results directory or s3://.../<study> prefix")
    plot.add_argument("--results", type=_results_root, default=None,
                      help="results root: directory or fsspec URL")
    return parser


def _design_columns(args: argparse.Namespace) -> dict[str, Any]:
    names = [*(f.name for f in FIELDS), *PHYSICAL_NAMES]
    return {n: getattr(args, n) for n in names if getattr(args, n) is not None}


def _results_root(value: str) -> str:
    """``--results``: :func:`pipeline.storage.check_results_root` as an argparse type."""
    from pipeline.storage import check_results_root

    try:
        return check_results_root(value)
    except StorageError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _metric_options(args: argparse.Namespace) -> Any:
    from pipeline.metrics import MetricOptions

    given = {k: getattr(args, k) for k in ("n_sets", "cluster_tolerance", "resonance_orders",
                                            "excitation_threshold")
             if getattr(args, k) is not None}
    if getattr(args, "mode_forces", False):
        given["mode_forces"] = True
    try:
        if "resonance_orders" in given:
            given["resonance_orders"] = parse_orders(given["resonance_orders"])
        return MetricOptions(**given)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def parse_orders(text: str) -> int | tuple[int, ...]:
    """``--resonance-orders``: ``K`` (orders 1..K) or ``a-b,c,...`` (an explicit list).

    Raises
    ------
    DesignError
        Naming ``resonance_orders`` and the text.
    """
    from pipeline.errors import DesignError
    from pipeline.metrics import MAX_ORDER, ORDERS_ALLOWED

    allowed = ORDERS_ALLOWED + ", written K or a comma list with ranges a-b"
    body = text.strip()
    try:
        if body.isascii() and body.isdigit():
            return int(body)
        out: list[int] = []
        for part in body.split(","):
            lo, sep, hi = part.strip().partition("-")
            numbers = (lo, hi) if sep else (lo,)
            if not all(t.strip().isascii() and t.strip().isdigit() for t in numbers):
                raise ValueError(part)  # int() would read 1_0 and full-width digits
            if sep:
                a, b = int(lo), int(hi)
                if not 1 <= a <= b <= MAX_ORDER:  # checked before a range is built
                    raise ValueError(part)
                out.extend(range(a, b + 1))
            else:
                out.append(int(lo))
    except ValueError:
        raise DesignError("resonance_orders", text, allowed) from None
    return tuple(out)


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
    from pipeline.evaluate import check_sets
    from pipeline.metrics import design_metrics
    from pipeline.model.solver import solve
    from pipeline.model.units import physical_designs

    if args.output is not None:
        raise UsageError(f"--output {args.output} goes with --designs TABLE (one design "
                         "prints its result: use --json and redirect it)")
    raw = _design_columns(args)
    columns = {k: v if k in PHYSICAL_NAMES else _parse_scalar(k, v) for k, v in raw.items()}
    designs, physical = physical_designs(**columns)
    options = _metric_options(args)
    check_sets(options, designs)
    spectra = solve(designs, method=args.method, mode_shapes=args.mode_shapes,
                    load_sets=options.n_sets + 1)
    row = design_metrics(spectra, designs, options).iloc[0].to_dict()
    one = spectra.design(0)
    out: dict[str, Any] = {"parameters": designs.row(0) | {
        "blades_per_packet": int(designs.blades_per_packet[0])}}
    # per-mode lists under their Parquet names; the short names of the JSON contract
    # (harmonic, set, nodal_diameter, tip_shapes) stay as aliases for this release
    out["frequencies"] = one["frequency"]
    if physical is not None:  # engineering units beside the dimensionless values
        out["frequencies_hz"] = physical.hertz([np.asarray(one["frequency"], dtype=float)])[0]
        out["rpm"] = float(physical.columns["rpm"][0])
        out["time_scale_s"] = float(physical.time_scale_s[0])
        out["physical"] = physical.row(0)
    out["harmonics"] = out["harmonic"] = one["harmonic"]
    out["sets"] = out["set"] = one["set"]
    if args.mode_shapes:
        out["mode_nodal_diameter"] = out["nodal_diameter"] = one["nodal_diameter"]
        out["mode_tip_shapes"] = out["tip_shapes"] = one["tip_shapes"]
    if options.mode_forces:  # F_k of each stored mode, one per engine order
        out["orders"] = options.orders
        out["mode_forces"] = row["mode_forces"]
    metrics = {str(k): v for k, v in row.items()
               if k not in ("frequencies", "harmonics", "sets", "mode_nodal_diameter",
                            "mode_tip_shapes", "mode_forces")}
    out["metrics"] = metrics
    out["axial_frequencies"] = spectra.axial(0)
    out["stable"] = bool(spectra.stable[0])
    out["sets_overlap"] = bool(spectra.sets_overlap[0])
    # the metrics also at the top level, as the JSON contract lists them beside the spectrum
    out.update({k: v for k, v in metrics.items() if k not in out})
    out["method"] = args.method
    out["version"] = __version__
    check_interrupt()  # a swallowed Ctrl-C: nothing printed
    if args.json:
        print(json.dumps(_jsonable(out)))
    else:
        _print_human(out)
    return 0


def _parse_scalar(name: str, text: str) -> Any:
    """Command-line text to a number where the field is numeric (validation comes later)."""
    field = next(f for f in FIELDS if f.name == name)
    if field.kind == "str":
        return text
    if field.kind == "int" and is_number_text(text):
        with contextlib.suppress(ValueError):
            return int(text)  # exact, whatever its size: range checks name it as given
    try:
        if not is_number_text(text):  # float() would read 1_000 and full-width digits
            raise ValueError(text)
        number = float(text)
    except ValueError:
        allowed = f"a number, {field.allowed}"
        physical = [p for p, d in COUNTERPARTS.items() if d == name]
        if physical:  # "--speed 3000rpm": say where values with units go
            allowed += (f" (dimensionless; a value with units goes to "
                        f"--{physical[0].replace('_', '-')})")
        raise DesignError(name, text, allowed) from None
    if field.kind == "int":
        if not (number.is_integer() and abs(number) <= 2**31 - 1):
            raise DesignError(name, text, field.allowed)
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
    print(f"(a basis of μ = {p['n_modes']} functions per blade is most accurate in its lowest "
          "sets and far from converged in its top ones; the default, enriched μ = 9, is "
          "within 1e-4 of the converged model in sets 1-3: docs/model.md, section 5.4)")
    if "physical" in out:
        ph = out["physical"]
        print("physical: " + ", ".join(f"{k}={v:.6g}" for k, v in ph.items()))
        hz, rpm = np.asarray(out["frequencies_hz"]), out["rpm"]
        print(f"at {rpm:.6g} rpm (T = {out['time_scale_s']:.6g} s), in Hz:")
        for s in np.unique(sets):
            print(f"set {s}: " + " ".join(f"{f:.2f}" for f in hz[sets == s]))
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


MAX_TABLE_BYTES = 2 * 1024**3
"""Largest design table read (2 GiB); a CSV field may hold at most csv.field_size_limit()."""


def read_designs(path: Path) -> pd.DataFrame:
    """A design table from CSV or Parquet (by extension), every row complete.

    Raises
    ------
    UsageError
        Missing, unreadable or oversized file, unknown type, a CSV row with more or fewer
        cells than the header (naming the line), an over-long field.
    """
    if not path.is_file():
        what = "a directory, not a table file" if path.is_dir() else "no such file"
        raise UsageError(f"--designs: {what}: {path}")
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".parquet", ".pq"):
        raise UsageError(f"--designs: unknown file type {suffix!r} of {path} (use .csv or "
                         ".parquet)")
    if path.stat().st_size > MAX_TABLE_BYTES:
        raise UsageError(f"--designs: {path} is {path.stat().st_size / 1024**3:.1f} GiB, more "
                         f"than the {MAX_TABLE_BYTES / 1024**3:.0f} GiB a design table may be")
    try:
        if suffix == ".csv":
            _check_csv_rows(path)
            frame = pd.read_csv(path)
            written = None
        else:
            import pyarrow.parquet as pq

            table = pq.read_table(path)
            frame, written = table.to_pandas(), table
    except UsageError:
        raise
    except Exception as exc:  # any reader failure is bad input
        raise UsageError(f"--designs: cannot read {path}: {exc}") from None
    _refuse_written_nan(frame, path, written)
    return fill_empty_cells(frame)


def fill_empty_cells(frame: pd.DataFrame) -> pd.DataFrame:
    """A design table's empty cells (NaN or None as read) of dimensionless parameters take
    their defaults, as a missing column does, except where the row gives the quantity in
    engineering units (``rpm`` sets ``speed``; a physical blade sets ``slenderness``);
    ``n_modes`` is left to :func:`pipeline.model.make_designs` (the default of the row's
    basis)."""
    out = frame
    for name in (f.name for f in FIELDS):
        if name not in frame.columns or name == "n_modes" or not frame[name].isna().any():
            continue
        empty = frame[name].isna().to_numpy().copy()
        sources = [p for p, d in COUNTERPARTS.items() if d == name and p in frame.columns]
        if name == "slenderness":
            sources = [p for p in BLADE if p in frame.columns]
        for source in sources:
            empty = empty & frame[source].isna().to_numpy()
        if empty.any():
            if out is frame:
                out = frame.copy()
            column = out[name].astype(object)
            column[empty] = FIELD_BY_NAME[name].default
            out[name] = column.infer_objects()
    return out


def _refuse_written_nan(frame: pd.DataFrame, path: Path, table: pa.Table | None) -> None:
    """An empty cell of a design column takes its default; a NaN written as a value
    (``nan`` in a CSV cell, a NaN float in Parquet, not a null) is bad input."""
    import pyarrow as pa
    import pyarrow.compute as pc

    design_columns = [c for c in (*(f.name for f in FIELDS), *PHYSICAL_NAMES)
                      if c in frame.columns and frame[c].isna().any()]
    if not design_columns:
        return
    if table is None:  # CSV: the cells as written
        raw = pd.read_csv(path, dtype=str, keep_default_na=False, usecols=design_columns)
        written = {c: frame[c].isna().to_numpy() & (raw[c].str.strip() != "").to_numpy()
                   for c in design_columns}
        shown = {c: raw[c] for c in design_columns}
    else:  # Parquet: NaN floats, not nulls
        written = {c: pc.fill_null(pc.is_nan(table.column(c)), False).to_numpy(
                       zero_copy_only=False)
                   for c in design_columns if pa.types.is_floating(table.column(c).type)}
        shown = {}
    for name, where in written.items():
        if where.any():
            row = int(np.flatnonzero(where)[0])
            value = shown[name].iloc[row] if name in shown else "NaN"
            field = FIELD_BY_NAME.get(name)
            wanted = f"{field.allowed}" if field is not None and field.kind == "str" \
                else "a number" if field is not None else "a number or a value with units"
            raise UsageError(f"--designs: invalid {name}={value!r} (design row {row}) in "
                             f"{path}: {wanted}, or an empty cell for the default")


def _check_csv_rows(path: Path) -> None:
    """Every CSV row has as many cells as the header (pandas would shift or pad)."""
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        try:
            header = next(reader, None)
            if header is None:
                raise UsageError(f"--designs: {path} is empty (no header row)")
            unnamed = [i for i, name in enumerate(header) if not name.strip()]
            for row in reader:
                if row and len(row) != len(header):
                    raise UsageError(
                        f"--designs: {path} line {reader.line_num}: {len(row)} cells, but the "
                        f"header has {len(header)} ({', '.join(header)})")
                filled = [i for i in unnamed if row and row[i].strip()]
                if filled:  # values without a name (an index written with the table):
                    # pandas would pass them through as "Unnamed: 0" (trailing empty
                    # columns, as spreadsheets write them, are left alone)
                    raise UsageError(f"--designs: {path} line {reader.line_num}: column "
                                     f"{filled[0] + 1} holds values but the header gives it "
                                     "no name (an index column written with the table?)")
        except csv.Error as exc:
            raise UsageError(f"--designs: {path} line {reader.line_num}: {exc}") from None


def check_output(given: str | Path | None, *, inputs: Sequence[Path] = ()) -> Path:
    """Refuse an output file before any work: empty name, a URL, a name not ending in
    ``.parquet``, one of the inputs, an existing directory or device (never replaced), or
    a directory that cannot be written; returns it as a path."""
    if given is None or str(given) in ("", "."):
        raise UsageError(f"--output: a file name is needed, not {str(given or '')!r}")
    from pipeline.storage import url_scheme

    if url_scheme(str(given)) is not None:  # as a path, 's3://b/x' would be ./s3:/b/x
        raise UsageError(f"--output {given}: a local file name, not a URL (write the table "
                         "here, then copy it)")
    target = Path(given)
    for source in inputs:
        with contextlib.suppress(OSError):
            if target.exists() and os.path.samefile(target, source):
                raise UsageError(f"--output {target} is the input file; choose another name")
    if target.exists() and not target.is_file():
        raise UsageError(f"--output {target} exists and is not a regular file (a directory "
                         "or a device); it is never replaced")
    parent = target.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"--output {target}: cannot write in {parent} (not a writable "
                         "directory)")
    if target.suffix.lower() not in (".parquet", ".pq"):
        raise UsageError(f"--output {target}: the table is written as Parquet; name it "
                         "*.parquet (or *.pq)")
    return target


def _solve_many(args: argparse.Namespace) -> int:
    from pipeline.evaluate import evaluate_table

    if args.output is None:
        raise UsageError("--designs needs --output OUT.parquet")
    if _design_columns(args):
        raise UsageError("--designs takes the designs from the file; drop the design options")
    if args.json:
        raise UsageError("--json prints one design; --designs writes its table to --output")
    output = check_output(args.output, inputs=[args.designs])
    frame = read_designs(args.designs)
    options = _metric_options(args)
    result = evaluate_table(frame.reset_index(drop=True), options, method=args.method)
    check_interrupt()  # a swallowed Ctrl-C: nothing written
    write_table_atomic(result, output, metadata={"command": "solve", "version": __version__})
    print(f"wrote {result.num_rows} designs to {output}", file=sys.stderr)
    return 0


def _run(args: argparse.Namespace) -> int:
    """``python -m pipeline run STUDY.toml [--scheduler ADDRESS] [--workers N]``."""
    from pipeline.grid import load_study, run_study
    from pipeline.search import is_search_file

    if is_search_file(args.study):
        raise UsageError(f"{args.study} is a search study: use `python -m pipeline search "
                         f"{args.study}`")
    study = load_study(args.study)
    check_cluster_flags(args.workers, args.scheduler)
    summary = run_study(study, scheduler=args.scheduler, workers=args.workers,
                        progress=not args.no_progress, results_root=args.results)
    print(summary)
    return 0


def _search(args: argparse.Namespace) -> int:
    """``python -m pipeline search STUDY.toml [--trials N] [--storage URL] ...``."""
    from pipeline.search import load_search, run_search

    search = load_search(args.study)
    check_cluster_flags(args.workers, args.scheduler)
    run_search(search, trials=args.trials, storage=args.storage, scheduler=args.scheduler,
               workers=args.workers, results_root=args.results,
               progress=not args.no_progress)
    return 0


def _plot(args: argparse.Namespace) -> int:
    """``python -m pipeline plot STUDY.toml|RESULTS``: figures into ``_plots/``."""
    from pipeline.search import is_search_file, is_search_results
    from pipeline.storage import is_remote

    target: str = args.target
    root = args.results
    local = not is_remote(target)
    if not local:
        from pipeline.storage import check_results_root

        check_results_root(target)
    if local and Path(target).is_file() and Path(target).suffix != ".toml":
        raise UsageError(f"plot: {target} is a file, not a study or search file (.toml) "
                         "or a results directory (a table written by solve --designs has "
                         "no figures of its own)")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", IncompleteResultsWarning)
        if (local and is_search_file(target)) or is_search_results(target):
            from pipeline.plots import plot_search

            paths = plot_search(target, root)
        else:
            from pipeline.plots import plot_study

            paths = plot_study(target, root)
    for warning in caught:
        if issubclass(warning.category, IncompleteResultsWarning):
            print(f"warning: {warning.message}", file=sys.stderr)
        else:  # the others as Python shows them
            warnings.showwarning(warning.message, warning.category, warning.filename,
                                 warning.lineno)
    for path in paths:
        print(path)
    return 0


def _verify(args: argparse.Namespace) -> int:
    """``python -m pipeline verify STUDY.toml|RESULTS``: 0 when every chunk file (or
    object) is sound, 1 when some are damaged (the next run or search recomputes them)."""
    from pipeline import objstore, storage
    from pipeline.grid import load_study
    from pipeline.search import is_search_file, load_search

    target: str = args.target
    study: Any = None
    location: Path | str
    if not storage.is_remote(target) and target.endswith(".toml"):
        search = is_search_file(target)
        owner = load_search(target) if search else load_study(Path(target))
        location = storage.results_location(owner, args.results)
        study = None if search else owner
    else:
        if storage.is_remote(target):
            storage.check_results_root(target)
        location = target if storage.is_remote(target) \
            else Path(target.removeprefix("file://"))
        if isinstance(location, Path):
            _check_results_target(location)
    if storage.is_remote(location):
        report = objstore.verify_results(str(location), study)
    else:
        report = storage.verify_results(Path(location), study)
    print(report)
    if report.damaged or report.missing:
        from pipeline.search import is_search_results

        again = "search" if is_search_results(location) else "run"
        print(f"rerun `python -m pipeline {again} ...` to recompute the damaged or missing chunks",
              file=sys.stderr)
        return 1
    return 0


def _check_results_target(path: Path) -> None:
    """What ``verify`` reads locally: a results directory (of a study or a search) or one
    Parquet file; anything else (a plain directory, a CSV file) is refused, not reported
    as damaged."""
    from pipeline import storage
    from pipeline.search import is_search_results

    if path.is_dir():
        if not ((path / storage.MANIFEST).is_file() or is_search_results(path)):
            raise StorageError(f"{path}: not a results directory (no {storage.MANIFEST} of "
                               "a study or _search.json of a search)")
    elif path.is_file():
        if path.suffix != ".parquet":
            raise StorageError(f"{path}: not a results directory or a Parquet chunk file")
        footer = storage.chunk_footer(path)
        if footer is None:  # no readable footer: a damaged chunk, verify reports it
            return
        if "chunk_id" not in footer[1]:
            raise StorageError(f"{path}: a Parquet file, but not a chunk of a study's or a "
                               "search's results (a solve --designs table?): nothing to "
                               "verify against")
    else:
        raise StorageError(f"{path}: no such results directory or file")


def write_table_atomic(rows: pd.DataFrame | pa.Table, path: Path, metadata: dict[str, str]
                       ) -> None:
    """Write ``rows`` to Parquet at ``path`` atomically (:func:`storage.write_parquet_atomic`),
    with ``metadata`` as JSON under the file's ``pipeline`` key."""
    from pipeline.storage import to_table, write_parquet_atomic

    table = to_table(rows)
    meta = dict(table.schema.metadata or {})
    meta[b"pipeline"] = json.dumps(metadata).encode()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_parquet_atomic(table.replace_schema_metadata(meta), path)
    except OSError as exc:
        raise UsageError(f"--output: cannot write {path}: {exc}") from None


def _interrupted(cause: BaseException | None = None) -> int:
    """Say that the command was interrupted (and, after a Ctrl-C that some library turned
    into an error of its own, that error, on the same line); the exit status."""
    said = f" (the interrupt surfaced as {type(cause).__name__}: {cause})" if cause else ""
    print(f"interrupted: rerun the same command to resume{said}", file=sys.stderr)
    return EXIT_INTERRUPTED


def _refuse_unknown(parser: argparse.ArgumentParser, command: str,
                    unknown: Sequence[str]) -> None:
    """Exit 2 on arguments the sub-command does not know, with its usage line and, for a
    misspelt flag, the flag that was probably meant (``--n-pakets``: ``--n-packets``)."""
    import difflib

    sub = next(a for a in parser._actions
               if isinstance(a, argparse._SubParsersAction)).choices[command]
    flags = [o for a in sub._actions for o in a.option_strings if o.startswith("--")]
    hints = []
    for token in unknown:
        if token.startswith("--"):
            name = token.split("=", 1)[0]
            close = difflib.get_close_matches(name, flags, n=1, cutoff=0.75)
            if close:
                hints.append(f"{name}: did you mean {close[0]}?")
    sub.error(f"unrecognized arguments: {' '.join(unknown)}"
              + (f" ({'; '.join(hints)})" if hints else ""))


def _negative_values_joined(argv: list[str]) -> list[str]:
    """``--speed -inf`` as ``--speed=-inf``: argparse takes ``-1`` and ``-1.5`` for
    values but ``-inf`` and ``-1e-300`` for options ("expected one argument"), so a bad
    value would not be named; joined, it reaches the field's own check."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        token = argv[i]
        if token.startswith("--") and "=" not in token and i + 1 < len(argv) \
                and argv[i + 1].startswith("-") and is_number_text(argv[i + 1]):
            out.append(f"{token}={argv[i + 1]}")
            i += 2
            continue
        out.append(token)
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    parser = build_parser()
    args, unknown = parser.parse_known_args(_negative_values_joined(
        sys.argv[1:] if argv is None else list(argv)))
    if unknown:
        _refuse_unknown(parser, args.command, unknown)
    # a Ctrl-C that some library swallows still ends the run (cluster.check_interrupt)
    with remembered_interrupts():
        return _main(parser, args)


def _main(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    commands = {"run": _run, "search": _search, "verify": _verify, "plot": _plot,
                "solve": _solve_many if getattr(args, "designs", None) is not None
                else _solve_one}
    if args.command not in commands:
        parser.error(f"unknown command {args.command}")
    try:
        status = commands[args.command](args)
        # a Ctrl-C that a library swallowed without an error of its own (llvmlite's cache
        # callback while numba compiles) still ends the command as interrupted
        check_interrupt()
        return status
    except KeyboardInterrupt:
        return _interrupted()
    except Exception as exc:
        if was_interrupted():  # a Ctrl-C that a library turned into an error of its own
            return _interrupted(exc)
        if isinstance(exc, (DesignError, UsageError, StudyError, StorageError,
                            ExpressionError)):
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        if isinstance(exc, RunError):  # the cluster, not the input: no traceback, status 1
            print(f"error: {exc}", file=sys.stderr)
            return 1
        if isinstance(exc, BrokenPipeError):  # `... | head`: the reader left; say no more
            with contextlib.suppress(OSError):
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 141
        raise
