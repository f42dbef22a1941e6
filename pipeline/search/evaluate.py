"""Evaluating trials: a batch of trials in, one result row per trial out.

:func:`evaluate_trials` is the task of a search (run in the driver or on a Dask worker):
it builds the designs of a batch (:func:`design_frame`, one row per trial and operating
point), solves them in one :func:`pipeline.evaluate.evaluate_frame` call, evaluates the
objective and constraint expressions, aggregates them over the operating points and
returns one row per trial in the schema of :func:`result_schema`. A failed design is a
failed (or penalised) trial, never an exception; :func:`failed_trials` makes the rows of
trials whose task was lost.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from pipeline.metrics import engine_orders, metric_schema
from pipeline.model.parameters import FIELD_BY_NAME, PARAMETER_NAMES
from pipeline.options import DERIVED
from pipeline.search.space import design_row
from pipeline.search.study import OPERATING_MARGIN, SearchStudy

PENALTY_CONSTRAINT = 1e9
"""Constraint value given to a penalised (failed) trial: infeasible for every constraint."""

TRIAL_COLUMNS: tuple[tuple[str, pa.DataType], ...] = (
    ("trial_state", pa.large_string()), ("feasible", pa.bool_()), ("penalised", pa.bool_()),
    ("fail_reason", pa.large_string()), ("operating_points", pa.int64()),
)


_SCHEMAS: dict[str, pa.Schema] = {}


def result_schema(search: SearchStudy) -> pa.Schema:
    """Arrow schema of a search's Parquet rows (one row per trial).

    ``design_id`` (= trial number), ``trial``, then exactly the columns of a grid study's
    rows (what :func:`pipeline.evaluate.evaluate_frame` returns: the design parameters,
    ``blades_per_packet`` and every metric; probed once on the space's first design, so
    that new model columns follow automatically), then ``trial_state`` (COMPLETE / FAIL),
    ``objective_<name>`` per objective, ``constraint_<name>`` per constraint,
    ``feasible``, ``penalised``, ``fail_reason`` and ``operating_points``.
    """
    cached = _SCHEMAS.get(search.definition_hash)
    if cached is not None:
        return cached
    declared = metric_schema(search.options.n_sets)
    fields = [pa.field("design_id", pa.int64()), pa.field("trial", pa.int64())]
    try:
        from pipeline.evaluate import evaluate_frame

        params = {p.name: (p.candidates() or [p.low])[0] for p in search.space}
        frame = design_frame(search, [(0, params)]).iloc[:1].drop(columns=["_point"])
        out = evaluate_frame(frame, search.options, method=search.method,
                             quadrature_order=search.quadrature_order)
        probed = pa.Table.from_pandas(out, preserve_index=False).schema
        for f in probed:
            if f.name == "design_id":
                continue
            kind = declared.field(f.name).type if f.name in declared.names else f.type
            fields.append(pa.field(f.name, pa.float64() if pa.types.is_null(kind) else kind))
    except Exception:  # fall back to the declared columns (and say nothing: best effort)
        for name in (*PARAMETER_NAMES[:2], DERIVED, *PARAMETER_NAMES[2:]):
            f = FIELD_BY_NAME.get(name)
            if name == DERIVED or (f is not None and f.kind == "int"):
                fields.append(pa.field(name, pa.int64()))
            elif f is not None and f.kind == "str":
                fields.append(pa.field(name, pa.large_string()))
            else:
                fields.append(pa.field(name, pa.float64()))
        fields.extend(declared)
    if search.speeds is not None and len(search.speeds) > 1:
        fields.append(pa.field(OPERATING_MARGIN, pa.float64()))
    fields.append(pa.field("trial_state", pa.large_string()))
    fields.extend(pa.field(f"objective_{o.name}", pa.float64()) for o in search.objectives)
    fields.extend(pa.field(f"constraint_{c.name}", pa.float64()) for c in search.constraints)
    fields.extend(pa.field(n, t) for n, t in TRIAL_COLUMNS if n != "trial_state")
    schema = pa.schema(fields)
    _SCHEMAS[search.definition_hash] = schema
    return schema


def design_frame(search: SearchStudy, trials: Sequence[tuple[int, Mapping[str, Any]]]
                 ) -> pd.DataFrame:
    """Designs to solve for ``trials`` (number, params): one row per operating point.

    Columns: ``design_id`` (trial number), ``_point`` (operating point index) and the
    design parameters; rows grouped by trial, points in order.
    """
    speeds: Sequence[float | None] = search.speeds if search.speeds is not None else (None,)
    rows = []
    for number, params in trials:
        base = design_row(search.fixed, params, search.derive)
        for p, speed in enumerate(speeds):
            row = dict(base)
            if speed is not None:
                row[search.speed_name] = speed
            row["design_id"] = int(number)
            row["_point"] = p
            rows.append(row)
    return pd.DataFrame(rows)


def _evaluate(search: SearchStudy, frame: pd.DataFrame) -> tuple[pd.DataFrame | None,
                                                                   dict[int, str]]:
    """evaluate_frame on the whole batch; on an error, trial by trial to isolate it."""
    from pipeline.evaluate import evaluate_frame

    kwargs: dict[str, Any] = {"method": search.method,
                              "quadrature_order": search.quadrature_order}
    try:
        return evaluate_frame(frame, search.options, **kwargs), {}
    except Exception:  # isolate the failing trial(s) below
        pass
    parts, errors = [], {}
    for _, sub in frame.groupby("design_id", sort=False):
        try:
            parts.append(evaluate_frame(sub, search.options, **kwargs))
        except Exception as exc:  # a failed design is a failed trial, never a crash
            errors[int(sub["design_id"].iloc[0])] = f"{type(exc).__name__}: {exc}"
    return (pd.concat(parts) if parts else None), errors


def operating_margin(out: pd.DataFrame, n_trials: int, n_points: int,
                     orders: int | tuple[int, ...]) -> np.ndarray:
    """``resonance_margin`` per row, but 0 where a locus crosses an engine order between
    this operating speed and a neighbouring one.

    ``out`` holds ``n_trials`` blocks of ``n_points`` rows (speeds ascending within a
    block, as :func:`design_frame` builds them). The stored frequencies of a row, sorted,
    give continuous rank curves f_j(γ); if f_j - k·γ changes sign between two consecutive
    speeds, some locus meets the order-k line in between, where the margin is 0, though
    both samples may show a comfortable margin.
    """
    margin = out["resonance_margin"].to_numpy(dtype=float).reshape(n_trials, n_points).copy()
    speed = out["speed"].to_numpy(dtype=float).reshape(n_trials, n_points)
    order = np.argsort(speed, axis=1)
    freqs = out["frequencies"].to_numpy()
    k = engine_orders(orders).astype(float)
    for t in range(n_trials):
        rows = [np.sort(np.asarray(freqs[t * n_points + i], dtype=float)) for i in order[t]]
        width = min(len(r) for r in rows)
        if width == 0:
            continue
        f = np.stack([r[:width] for r in rows])  # (P, S), speeds ascending
        g = f[:, :, None] - k[None, None, :] * speed[t, order[t]][:, None, None]
        valid = (f[:-1] > 0) & (f[1:] > 0)
        cross = (np.sign(g[:-1]) != np.sign(g[1:])) & valid[:, :, None]
        hit = cross.any(axis=(1, 2))  # (P-1,): a crossing between point i and i+1
        zero = np.zeros(n_points, dtype=bool)
        zero[:-1] |= hit
        zero[1:] |= hit
        margin[t, order[t][zero]] = 0.0
    return margin.reshape(-1)


def _aggregate(values: np.ndarray, how: str, maximize: bool) -> tuple[np.ndarray, np.ndarray]:
    """Combine (T, P) values over operating points; also the governing point index."""
    worst_low = maximize  # the worst of a maximised quantity is its minimum
    if how == "mean":
        agg = values.mean(axis=1)
        idx = np.argmin(values, axis=1) if worst_low else np.argmax(values, axis=1)
        return agg, idx
    take_min = worst_low if how == "worst" else not worst_low
    idx = np.argmin(values, axis=1) if take_min else np.argmax(values, axis=1)
    return values[np.arange(values.shape[0]), idx], idx


def evaluate_trials(search: SearchStudy, trials: Sequence[tuple[int, Mapping[str, Any]]]
                    ) -> pd.DataFrame:
    """Solve a batch of trials and measure their objectives: the Dask task of a search.

    Parameters
    ----------
    search : the search
    trials : (trial number, search-parameter values) pairs

    Returns
    -------
    DataFrame, one row per trial in the given order, columns :func:`result_schema`: the
    trial's governing operating point (where its first objective is worst) with every
    parameter and metric, the aggregated objectives and constraints, its state and, for a
    failed or penalised trial, the reason. Never raises for a bad design: an invalid or
    unstable design, or a non-finite objective or constraint, makes a failed trial
    (``trial_state = "FAIL"``) or, with ``on_failure = "penalise"``, a complete trial with
    the penalty values (``penalised = True``, infeasible).
    """
    schema = result_schema(search)
    if not trials:
        return pd.DataFrame({n: pd.Series(dtype=object) for n in schema.names})
    frame = design_frame(search, trials)
    out, errors = _evaluate(search, frame)
    P = search.n_points
    numbers = [int(n) for n, _ in trials]
    ok = [n for n in numbers if n not in errors]
    records: dict[int, dict[str, Any]] = {}
    governing: dict[int, int] = {}
    if out is not None and ok:
        out = out.reset_index(drop=True)
        if P > 1:
            out[OPERATING_MARGIN] = operating_margin(out, len(ok), P,
                                                     search.options.resonance_orders)
        speeds = out["speed"].to_numpy(dtype=float).reshape(len(ok), P)
        stable = out["stable"].to_numpy(dtype=bool).reshape(len(ok), P)
        n_unstable = out["n_unstable"].to_numpy().reshape(len(ok), P)
        size = len(out)
        obj_raw = [o.expression.evaluate(out, size).reshape(len(ok), P)
                   for o in search.objectives]
        con_raw = [c.expression.evaluate(out, size).reshape(len(ok), P)
                   for c in search.constraints]
        obj_vals, obj_idx = [], []
        for o, v in zip(search.objectives, obj_raw, strict=True):
            agg, idx = _aggregate(v, o.aggregate, o.direction == "maximize")
            obj_vals.append(agg)
            obj_idx.append(idx)
        con_vals = [_aggregate(v, "worst" if c.aggregate == "worst" else "mean", False)[0]
                    for c, v in zip(search.constraints, con_raw, strict=True)]
        for t, number in enumerate(ok):
            reason = ""
            point = int(obj_idx[0][t]) if obj_idx else 0
            bad_p = np.flatnonzero(~stable[t])
            if bad_p.size:
                point = int(bad_p[0])
                reason = (f"unstable at speed {speeds[t, point]:g}: "
                          f"{int(n_unstable[t, point])} mode(s) with ω² < 0")
            else:
                labelled: list[tuple[str, str, str, np.ndarray]] = [
                    *(("objective", o.name, o.expression.text, v)
                      for o, v in zip(search.objectives, obj_raw, strict=True)),
                    *(("constraint", c.name, c.expression.text, v)
                      for c, v in zip(search.constraints, con_raw, strict=True))]
                for kind, label, text, v in labelled:
                    nonfinite = np.flatnonzero(~np.isfinite(v[t]))
                    if nonfinite.size and not reason:
                        point = int(nonfinite[0])
                        reason = (f"{kind} {label} = {text} is {v[t, point]} at speed "
                                  f"{speeds[t, point]:g}")
            governing[number] = t * P + point
            records[number] = {
                "reason": reason,
                "values": [float(v[t]) for v in obj_vals],
                "constraints": [float(v[t]) for v in con_vals],
            }
    for number in errors:
        records[number] = {"reason": errors[number], "values": None, "constraints": None}

    rows = []
    design_rows = frame.drop_duplicates("design_id").set_index("design_id")
    for number in numbers:
        rec = records[number]
        if number in governing and out is not None:
            row: dict[str, Any] = {str(k): v for k, v in
                                   out.iloc[governing[number]].to_dict().items()}
        else:
            row = {str(k): v for k, v in design_rows.loc[number].to_dict().items()
                   if not (isinstance(v, float) and math.isnan(v))}
            with contextlib.suppress(Exception):
                row[DERIVED] = int(row["n_blades"]) // int(row["n_packets"])
        row.pop("_point", None)
        row["design_id"] = number
        row["trial"] = number
        reason = rec["reason"]
        failed = bool(reason)
        penalise = failed and search.on_failure == "penalise"
        values: list[float | None]
        cons: list[float | None]
        if failed and not penalise:
            values = [None] * len(search.objectives)
            cons = [None] * len(search.constraints)
        elif penalise:
            assert search.penalty is not None
            values = list(search.penalty)
            cons = [PENALTY_CONSTRAINT] * len(search.constraints)
        else:
            values = list(rec["values"])
            cons = list(rec["constraints"])
        for o, val in zip(search.objectives, values, strict=True):
            row[f"objective_{o.name}"] = val
        for c, val in zip(search.constraints, cons, strict=True):
            row[f"constraint_{c.name}"] = val
        row["trial_state"] = "FAIL" if failed and not penalise else "COMPLETE"
        row["feasible"] = (not failed) and all(x is not None and x <= 0.0 for x in cons)
        row["penalised"] = penalise
        row["fail_reason"] = reason
        row["operating_points"] = P
        rows.append(row)
    result = pd.DataFrame(rows)
    for name in schema.names:
        if name not in result.columns:
            result[name] = None
    return result[list(schema.names)]


LOST_TASK = "evaluation task failed"
"""Start of the ``fail_reason`` of trials whose evaluation task was lost (their rows are
:func:`failed_trials`, never evaluated)."""

UNSAMPLED = "interrupted before all its parameters were sampled"
"""``fail_reason`` of a trial whose driver died while sampling it (no design to evaluate)."""


def rebuilt_failure(search: SearchStudy, trial: Any) -> pd.DataFrame | None:
    """The row of a finished trial that was never evaluated (:data:`LOST_TASK`,
    :data:`UNSAMPLED`), rebuilt from what optuna recorded of it, or ``None`` for a trial
    whose row comes from evaluating its design (evaluating again gives that row)."""
    reason = trial.user_attrs.get("fail_reason")
    if not isinstance(reason, str) or not (reason.startswith(LOST_TASK) or reason == UNSAMPLED):
        return None
    return failed_trials(search, [(trial.number, dict(trial.params))], reason,
                         penalise=bool(trial.user_attrs.get("penalised", False)))


def failed_trials(search: SearchStudy, trials: Sequence[tuple[int, Mapping[str, Any]]],
                  reason: str, penalise: bool | None = None) -> pd.DataFrame:
    """Rows for trials whose evaluation could not run at all (a lost Dask task).

    ``penalise`` defaults to the search's ``on_failure``.
    """
    if penalise is None:
        penalise = search.on_failure == "penalise"
    schema = result_schema(search)
    rows = []
    for number, params in trials:
        row: dict[str, Any] = {n: None for n in schema.names}
        row.update(design_row(search.fixed, params, search.derive))
        row.update(design_id=int(number), trial=int(number), fail_reason=reason,
                   operating_points=search.n_points, feasible=False)
        if penalise:
            assert search.penalty is not None
            row.update({f"objective_{o.name}": v for o, v in
                        zip(search.objectives, search.penalty, strict=True)})
            row.update({f"constraint_{c.name}": PENALTY_CONSTRAINT for c in search.constraints})
            row.update(trial_state="COMPLETE", penalised=True)
        else:
            row.update(trial_state="FAIL", penalised=False)
        rows.append(row)
    return pd.DataFrame(rows, columns=list(schema.names))
