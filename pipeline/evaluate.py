"""Designs in, result rows out: validation, batched solve and metrics in one call.

This is the unit of work every front end shares: ``solve --designs``, a study chunk on a
Dask worker and a batch of optuna trials all call :func:`evaluate_frame`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.metrics import MetricOptions, design_metrics
from pipeline.model.parameters import PARAMETER_NAMES, DesignBatch, designs_from_frame
from pipeline.model.solver import solve
from pipeline.model.spectra import Spectra


def evaluate_frame(
    frame: pd.DataFrame, options: MetricOptions | None = None, *, method: str = "cyclic",
    quadrature_order: int | None = None, mode_shapes: bool = False,
) -> pd.DataFrame:
    """Solve every design (row) of ``frame`` and return its input columns plus results.

    Parameters
    ----------
    frame : one design per row; parameter columns by name (missing ones take defaults),
        other columns (ids, labels) are passed through unchanged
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
    ``axial_frequencies`` (empty unless ``coupling = "stretch"``).

    Raises
    ------
    pipeline.model.parameters.DesignError
        On the first invalid field, before any work is done.
    """
    options = options or MetricOptions()
    designs = designs_from_frame(frame)
    # loads of one set more than stored: a group reaching above the last stored set
    load_sets = options.n_sets + 1
    spectra = solve(designs, method=method, mode_shapes=mode_shapes,
                    quadrature_order=quadrature_order, load_sets=load_sets)
    params = designs.to_frame()
    params.index = frame.index
    extra = frame[[c for c in frame.columns
                   if c not in PARAMETER_NAMES and c != "blades_per_packet"]]
    metrics = design_metrics(spectra, designs, options)
    metrics.index = frame.index
    # axial frequencies of stretch-coupled designs, apart from the bending metrics
    metrics["axial_frequencies"] = pd.Series(
        [spectra.axial(i) for i in range(len(designs))], index=frame.index, dtype=object)
    if mode_shapes:
        nodal, tips = stored_mode_shapes(spectra, designs, options.n_sets)
        metrics["mode_nodal_diameter"] = pd.Series(nodal, index=frame.index, dtype=object)
        metrics["mode_tip_shapes"] = pd.Series(tips, index=frame.index, dtype=object)
    return pd.concat([extra, params, metrics], axis=1)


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
