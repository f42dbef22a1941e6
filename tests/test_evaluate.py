"""Designs in, rows out (:mod:`pipeline.evaluate`): a failing solve is a flagged row."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

import pipeline.evaluate as evaluate
from pipeline.evaluate import evaluate_frame
from pipeline.model.solver import solve as real_solve


def test_a_failing_design_is_a_flagged_row(monkeypatch: pytest.MonkeyPatch) -> None:
    """fault: when the solve of one design fails (LinAlgError), the batch still returns
    one row per design in order: the failing one flagged with the reason and NaN / -1 /
    empty metrics, the others exactly as without the failure; the Arrow schema is that of
    a clean batch."""
    frame = pd.DataFrame({"n_blades": 12, "n_packets": 3,
                          "speed": [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]})
    clean = evaluate_frame(frame)

    def flaky(designs, **kwargs):  # type: ignore[no-untyped-def]
        if np.any(designs.speed == 4.0):
            raise np.linalg.LinAlgError("Matrix is not positive definite")
        return real_solve(designs, **kwargs)

    monkeypatch.setattr(evaluate, "solve", flaky)
    out = evaluate_frame(frame)
    assert list(out.index) == list(frame.index) and list(out.columns) == list(clean.columns)
    bad = out.loc[4]
    assert bad["solve_error"] == "LinAlgError: Matrix is not positive definite"
    assert len(bad["frequencies"]) == 0 and np.isnan(bad["resonance_margin"])
    assert bad["resonance_order"] == -1 and not bad["stable"]
    good = out.drop(index=4)
    assert (good["solve_error"] == "").all()
    pd.testing.assert_frame_equal(good.drop(columns=["frequencies", "harmonics", "sets"]),
                                  clean.drop(index=4).drop(columns=["frequencies", "harmonics",
                                                                    "sets"]))
    for col in ("frequencies", "harmonics", "sets"):
        for a, b in zip(good[col], clean.drop(index=4)[col], strict=True):
            assert np.array_equal(a, b)
    schema = pa.Table.from_pandas(out, preserve_index=False).schema.remove_metadata()
    assert schema.equals(pa.Table.from_pandas(clean, preserve_index=False).schema.remove_metadata())
