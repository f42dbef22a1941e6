"""Designs in, result rows out: validation, batched solve and metrics in one call.

This is the unit of work every front end shares: ``solve --designs``, a study chunk on a
Dask worker and a batch of optuna trials all call :func:`evaluate_frame`, or
:func:`evaluate_table` where the rows go straight to Parquet (the same rows as an Arrow
table, without an object per list cell on the way).
"""

from __future__ import annotations

import difflib
import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pyarrow as pa

from pipeline.errors import DesignError
from pipeline.metrics import (
    MetricOptions,
    list_array,
    metric_arrays,
    metric_columns,
    metric_schema,
    pandas_column,
)
from pipeline.model.parameters import PARAMETER_NAMES, DesignBatch, designs_from_frame
from pipeline.model.solver import solve
from pipeline.model.spectra import Spectra
from pipeline.model.units import PHYSICAL_NAMES, PhysicalColumns, frame_designs


def evaluate_frame(
    frame: pd.DataFrame, options: MetricOptions | None = None, *, method: str = "cyclic",
    quadrature_order: int | None = None, mode_shapes: bool = False,
) -> pd.DataFrame:
    """Solve every design (row) of ``frame`` and return its input columns plus results.

    Parameters
    ----------
    frame : one design per row; parameter columns by name (missing ones take defaults),
        physical columns (:mod:`pipeline.model.units`: metres, pascals, rpm, N/m, or
        strings with units) in place of their dimensionless counterparts, other columns
        (ids, labels) are passed through unchanged
    options : what to store and measure (sets, cluster tolerance, engine orders)
    method : "cyclic" or "dense"
    quadrature_order : Gauss points for the blade integrals (default: resolved)
    mode_shapes : also store, per stored mode, its blade-level nodal diameter
        (``mode_nodal_diameter``) and the tip displacement of every blade
        (``mode_tip_shapes``, float32)

    Returns
    -------
    DataFrame with the same index and row order: every parameter column (defaults filled
    in, ``blades_per_packet`` derived), the passed-through columns, then the metrics of
    :func:`pipeline.metrics.design_metrics` (``frequencies`` list column included) and
    ``axial_frequencies`` (empty unless ``coupling = "stretch"``). When ``frame`` has a
    physical column, the physical columns of :data:`pipeline.model.units.OUTPUT_NAMES`
    (SI, ``rpm``, ``time_scale_s`` = T) follow the parameters and ``frequencies_hz``
    (ωT / (2πT)) comes last; rows that give no physical value have NaN there and a null
    ``frequencies_hz``.

    Raises
    ------
    pipeline.model.parameters.DesignError
        On the first invalid field, before any work is done.
    """
    solved = _evaluate(frame, options, method, quadrature_order, mode_shapes)
    return _as_frame(solved)


def _as_frame(solved: _Solved | pd.DataFrame) -> pd.DataFrame:
    """The finished DataFrame of :func:`_evaluate`'s result."""
    return solved if isinstance(solved, pd.DataFrame) else solved.frame()


def evaluate_table(
    frame: pd.DataFrame, options: MetricOptions | None = None, *, method: str = "cyclic",
    quadrature_order: int | None = None, mode_shapes: bool = False,
) -> pa.Table:
    """:func:`evaluate_frame` as an Arrow table: ``pa.Table.from_pandas(evaluate_frame(...),
    preserve_index=False)``, the same columns, types, values and pandas metadata, built
    from the metric arrays directly (the list columns are never a NumPy array per row).

    Physical designs, mode shapes, mode forces and batches with a failed solve take the
    DataFrame route (their extra columns are built per row anyway).
    """
    solved = _evaluate(frame, options, method, quadrature_order, mode_shapes)
    if isinstance(solved, pd.DataFrame):
        return pa.Table.from_pandas(solved, preserve_index=False)
    return solved.table()


_METRICS_SCHEMAS: dict[tuple[tuple[str, str], ...], pa.Schema] = {}
"""Schemas of :meth:`_Solved.metrics_schema` by column layout."""


@dataclass
class _Solved:
    """The parts of a result (:func:`evaluate_frame`), before they are one frame."""

    extra: pd.DataFrame  # passed-through input columns
    params: pd.DataFrame  # every parameter, defaults filled in
    metrics: dict[str, np.ndarray | pa.Array]  # metric columns, then the model's extras
    physical: PhysicalColumns | None
    index: pd.Index

    def metrics_frame(self, rows: slice | None = None) -> pd.DataFrame:
        data = {name: pandas_column(value if rows is None else value[rows])
                for name, value in self.metrics.items()}
        index = self.index if rows is None else self.index[rows]
        return pd.DataFrame(data, index=index, columns=list(self.metrics))

    def frame(self) -> pd.DataFrame:
        return _with_physical(self.extra, self.params, self.metrics_frame(), self.physical,
                              self.index)

    def metrics_schema(self) -> pa.Schema:
        """The metric columns' types and pandas metadata, as from_pandas gives them, from
        one row (every metric column has one type whatever its values), kept per layout
        (names and array types) for the process."""
        key = tuple((name, str(value.type) if isinstance(value, pa.Array) else value.dtype.str)
                    for name, value in self.metrics.items())
        schema = _METRICS_SCHEMAS.get(key)
        if schema is None:
            schema = pa.Schema.from_pandas(self.metrics_frame(slice(0, 1)),
                                           preserve_index=False)
            if len(_METRICS_SCHEMAS) > 64:
                _METRICS_SCHEMAS.clear()
            _METRICS_SCHEMAS[key] = schema
        return schema

    def table(self) -> pa.Table:
        # columns inferred per row (physical units, mode shapes, mode forces), empty
        # batches and lists past 2³¹ values (large_list, chunked by from_pandas) take the
        # frame route
        if self.physical is not None or len(self.index) == 0 \
                or not {"mode_tip_shapes", "mode_forces"}.isdisjoint(self.metrics) \
                or any(isinstance(v, pa.LargeListArray) for v in self.metrics.values()):
            return pa.Table.from_pandas(self.frame(), preserve_index=False)
        # one thread: a worker is one core, and the pool's hand-offs cost more than the
        # few scalar columns' conversion
        left = pa.Table.from_pandas(pd.concat([self.extra, self.params], axis=1),
                                    preserve_index=False, nthreads=1)
        head = self.metrics_schema()
        arrays, fields = list(left.columns), list(left.schema)
        for field in head:
            value = self.metrics[field.name]
            array = value if isinstance(value, pa.Array) else \
                pa.array(value, type=field.type, from_pandas=True)  # NaN is null, as there
            arrays.append(array if array.type == field.type else array.cast(field.type))
            fields.append(field)
        meta = json.loads(left.schema.metadata[b"pandas"])
        meta["columns"] += json.loads(head.metadata[b"pandas"])["columns"]
        schema = pa.schema(fields, metadata={b"pandas": json.dumps(meta).encode()})
        return pa.Table.from_arrays(arrays, schema=schema)


def _evaluate(frame: pd.DataFrame, options: MetricOptions | None, method: str,
              quadrature_order: int | None, mode_shapes: bool, whole: bool = True
              ) -> _Solved | pd.DataFrame:
    """Validate, solve and measure ``frame``; a batch whose solve failed comes back as its
    finished DataFrame (halved until the culprits are alone; the halves, ``whole`` False,
    are not checked against the sets of the whole batch again)."""
    options = options or MetricOptions()
    check_input_columns(frame, options)
    model_frame, physical = frame_designs(frame)
    designs = designs_from_frame(model_frame)
    if whole:
        check_sets(options, designs)
    # loads of one set more than stored: a group reaching above the last stored set; the
    # metrics read no set beyond it (set n_sets overlapping the next), so the solver
    # leaves the others out
    load_sets = options.n_sets + 1
    try:
        spectra = solve(designs, method=method, mode_shapes=mode_shapes,
                        quadrature_order=quadrature_order, load_sets=load_sets,
                        n_sets=load_sets)
    except SOLVE_FAILURES as exc:
        # a design inside the model's domain whose solve still fails is a flagged row,
        # never the end of its batch: halve the batch until the culprits are alone
        if len(frame) == 1:
            return failed_rows(frame, designs, options, f"{type(exc).__name__}: {exc}",
                               mode_shapes, physical)
        half = len(frame) // 2
        parts = [_evaluate(part, options, method, quadrature_order, mode_shapes, False)
                 for part in (frame.iloc[:half], frame.iloc[half:])]
        return pd.concat([_as_frame(p) for p in parts])
    params = designs.to_frame()
    params.index = frame.index
    extra = frame[[c for c in frame.columns
                   if c not in PARAMETER_NAMES and c != "blades_per_packet"
                   and c not in PHYSICAL_NAMES]]
    metrics = metric_arrays(spectra, designs, options)
    # axial frequencies of stretch-coupled designs, apart from the bending metrics
    metrics["axial_frequencies"] = _axial_array(spectra)
    if mode_shapes:
        nodal, tips = stored_mode_shapes(spectra, designs, options.n_sets)
        metrics["mode_nodal_diameter"] = _object_array(nodal)
        metrics["mode_tip_shapes"] = _object_array(tips)
    metrics["solve_error"] = np.full(len(frame), "", dtype=object)
    return _Solved(extra, params, metrics, physical, frame.index)


def _axial_array(spectra: Spectra) -> pa.Array:
    """``axial_frequencies`` as a list<double> array (empty lists for bending designs)."""
    if spectra.axial_offsets is None or spectra.axial_frequency is None:
        return list_array(np.zeros(len(spectra) + 1, dtype=np.int64), np.empty(0), pa.float64())
    return list_array(np.asarray(spectra.axial_offsets, dtype=np.int64),
                      np.asarray(spectra.axial_frequency, dtype=np.float64), pa.float64())


def _object_array(items: Sequence[object]) -> np.ndarray:
    """A 1-D object array holding ``items`` as they are (never stacked into 2-D)."""
    out = np.empty(len(items), dtype=object)
    for i, item in enumerate(items):
        out[i] = item
    return out


SOLVE_FAILURES: tuple[type[BaseException], ...] = (np.linalg.LinAlgError, ArithmeticError)
"""Numerical failures of a solve (``scipy.linalg.LinAlgError`` is numpy's)."""


def _with_physical(extra: pd.DataFrame, params: pd.DataFrame, metrics: pd.DataFrame,
                   physical: PhysicalColumns | None, index: pd.Index) -> pd.DataFrame:
    """The result frame: passed-through columns, parameters, then (physical designs) the
    physical columns, then the metrics with ``frequencies_hz`` last."""
    if physical is None:
        return pd.concat([extra, params, metrics], axis=1)
    metrics["frequencies_hz"] = pd.Series(physical.hertz(list(metrics["frequencies"])),
                                          index=index, dtype=object)
    return pd.concat([extra, params, physical.frame(index), metrics], axis=1)


def failed_rows(frame: pd.DataFrame, designs: DesignBatch, options: MetricOptions,
                reason: str, mode_shapes: bool,
                physical: PhysicalColumns | None = None) -> pd.DataFrame:
    """Result rows for designs whose solve failed: their parameters, ``solve_error`` the
    reason, no frequencies, NaN metrics, -1 for integer metrics, ``stable`` false."""
    params = designs.to_frame()
    params.index = frame.index
    extra = frame[[c for c in frame.columns
                   if c not in PARAMETER_NAMES and c != "blades_per_packet"
                   and c not in PHYSICAL_NAMES]]
    n = len(frame)
    data: dict[str, object] = {}
    for field in metric_schema(options.n_sets):
        if pa.types.is_list(field.type):
            empty = np.empty(0, dtype=field.type.value_type.to_pandas_dtype())
            data[field.name] = [empty] * n
        elif pa.types.is_boolean(field.type):
            data[field.name] = np.zeros(n, dtype=bool)
        elif pa.types.is_integer(field.type):
            data[field.name] = np.full(n, -1, dtype=np.int64)
        else:
            data[field.name] = np.full(n, np.nan)
    data["cluster_tolerance"] = np.full(n, options.cluster_tolerance)
    data["axial_frequencies"] = [np.empty(0)] * n
    if mode_shapes:
        data["mode_nodal_diameter"] = [np.empty(0, dtype=np.int64)] * n
        data["mode_tip_shapes"] = [[]] * n
    data["solve_error"] = [reason] * n
    metrics = pd.DataFrame(data, index=frame.index)
    return _with_physical(extra, params, metrics, physical, frame.index)


RESULT_ONLY = ("frequencies", "harmonics", "sets", "axial_frequencies", "mode_nodal_diameter",
               "mode_tip_shapes", "solve_error", "frequencies_hz", "bending_stiffness",
               "mass_per_length", "time_scale_s")
"""Result columns that are not metrics of :func:`pipeline.metrics.metric_columns`."""


def check_sets(options: MetricOptions, designs: DesignBatch) -> None:
    """Refuse storing more sets than any design has (a design has n_modes sets; in a
    table of mixed n_modes the sets a design lacks are empty, as a study file of one
    n_modes refuses them outright).

    Raises
    ------
    DesignError
        Naming ``n_sets`` and its value.
    """
    if len(designs) and options.n_sets > (most := int(designs.n_modes.max())):
        raise DesignError("n_sets", options.n_sets, f"at most n_modes ({most}): a design "
                          "has only n_modes frequency sets")


def check_input_columns(frame: pd.DataFrame, options: MetricOptions) -> None:
    """Refuse input columns that would be mistaken: a result's name (``stable``,
    ``frequencies``, ``set1_min``: the output would hold two columns of that name) or a
    near-miss of a parameter name (``shroud_stifness``: a typo would silently mean the
    default). Other columns (ids, labels) are passed through.

    Raises
    ------
    DesignError
        Naming the column.
    """
    outputs = set(metric_columns(max(options.n_sets, 1))) | set(RESULT_ONLY)
    known = [*PARAMETER_NAMES, "blades_per_packet", *PHYSICAL_NAMES]
    lower = {k.lower(): k for k in known}
    for column in frame.columns:
        name = str(column)
        if name in known:
            continue
        if name in outputs or (name.startswith("set") and name[3:4].isdigit()):
            raise DesignError(name, "<column>", "an input column, not a result column "
                              "(rename or drop it)")
        for sep in (";", "\t", "|"):
            if sep in name and any(part.strip().lower() in lower
                                   for part in name.split(sep)):
                raise DesignError(name, "<column>", f"one column per parameter: this header "
                                  f"is several names joined by {sep!r}, so the table is not "
                                  "comma-separated (write it with commas)")
        if name.lower() in lower:
            raise DesignError(name, "<column>", f"a known parameter column (did you mean "
                              f"{lower[name.lower()]!r}? names are lower case); other "
                              "columns are passed through, so it would silently take its "
                              "default")
        close = difflib.get_close_matches(name, known, n=1, cutoff=0.8)
        if close:
            raise DesignError(name, "<column>", f"a known parameter column (did you mean "
                              f"{close[0]!r}?); other columns are passed through, so a "
                              "misspelt parameter would silently take its default")


def stored_mode_shapes(
    spectra: Spectra, designs: DesignBatch, n_sets: int
) -> tuple[list[np.ndarray], list[list[np.ndarray]]]:
    """Nodal diameters (N_s,) and tip shapes (N_s rows of n) of the stored sets' modes."""
    nodal, shapes = [], []
    for i in range(len(designs)):
        d = spectra.design(i)
        keep = np.asarray(d["set"]) <= n_sets
        nodal.append(np.asarray(d["nodal_diameter"])[keep])
        shapes.append(list(np.asarray(d["tip_shapes"])[keep].astype(np.float32)))
    return nodal, shapes
