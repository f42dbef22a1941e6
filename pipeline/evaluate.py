"""Designs in, result rows out: validation, batched solve and metrics in one call.

This is the unit of work every front end shares: ``solve --designs``, a study chunk on a
Dask worker and a batch of optuna trials all call :func:`evaluate_frame`.
"""

from __future__ import annotations

import pandas as pd

from pipeline.eigensolver import solve
from pipeline.metrics import MetricOptions, design_metrics
from pipeline.parameters import PARAMETER_NAMES, designs_from_frame


def evaluate_frame(
    frame: pd.DataFrame, options: MetricOptions | None = None, *, method: str = "cyclic",
    quadrature_order: int | None = None,
) -> pd.DataFrame:
    """Solve every design (row) of ``frame`` and return its input columns plus results.

    Parameters
    ----------
    frame : one design per row; parameter columns by name (missing ones take defaults),
        other columns (ids, labels) are passed through unchanged
    options : what to store and measure (sets, cluster tolerance, engine orders)
    method : "cyclic" or "dense"

    Returns
    -------
    DataFrame with the same index and row order: every parameter column (defaults filled
    in, ``blades_per_packet`` derived), the passed-through columns, then the metrics of
    :func:`pipeline.metrics.design_metrics` (``frequencies`` list column included).

    Raises
    ------
    pipeline.parameters.DesignError
        On the first invalid field, before any work is done.
    """
    options = options or MetricOptions()
    designs = designs_from_frame(frame)
    spectra = solve(designs, method=method, quadrature_order=quadrature_order)
    params = designs.to_frame()
    params.index = frame.index
    extra = frame[[c for c in frame.columns
                   if c not in PARAMETER_NAMES and c != "blades_per_packet"]]
    metrics = design_metrics(spectra, designs, options)
    # axial frequencies of stretch-coupled designs, apart from the bending metrics
    metrics["axial_frequencies"] = [spectra.axial(i) for i in range(len(designs))]
    metrics.index = frame.index
    return pd.concat([extra, params, metrics], axis=1)
