"""SAFE and interference (ZZENF) diagrams (pipeline.plots.safe)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.evaluate import evaluate_frame
from pipeline.metrics import MetricOptions
from pipeline.model.excitation import excited_harmonic
from pipeline.plots.grid import study_figures
from pipeline.plots.safe import label_sides, zigzag


def test_zigzag_folds_orders_onto_nodal_diameters() -> None:
    """analytic: order k puts nodal diameter k folded into 0..n/2 on the blades: the line
    rises to n/2 and comes back (k and n − k, and k + n, alike)."""
    n = 10
    np.testing.assert_array_equal(zigzag(np.arange(0, 21), n),
                                  [0, 1, 2, 3, 4, 5, 4, 3, 2, 1, 0, 1, 2, 3, 4, 5, 4, 3, 2, 1,
                                   0])
    np.testing.assert_array_equal(excited_harmonic(np.arange(1, 9), 4), [1, 2, 1, 0, 1, 2, 1, 0])


def test_order_labels_never_overlap() -> None:
    """property: labels of one column closer than a label's height take the other side,
    and when both sides are taken move up until clear; other columns never interfere.
    (The SAFE diagram of the quick start had "5E" over "3E" at h = 3, 2 units apart.)"""
    assert label_sides([3, 3, 1], [20.0, 12.0, 12.0], 11.0) == [(-1, 0.0), (1, 0.0),
                                                                  (1, 0.0)]
    assert label_sides([3, 3], [12.0, 40.0], 11.0) == [(1, 0.0), (1, 0.0)]
    # three within one height: right, left, then right again moved up clear of the first
    assert label_sides([0, 0, 0], [0.0, 2.0, 4.0], 11.0) == [(1, 0.0), (-1, 0.0), (1, 7.0)]
    rng = np.random.default_rng(0)
    for _ in range(200):
        col = rng.integers(0, 3, 12)
        y = rng.uniform(0, 60, 12)
        placed = label_sides(col, y, 11.0)
        for c in range(3):
            for side in (1, -1):
                tops = sorted(y[i] + shift for i, (s, shift) in enumerate(placed)
                              if col[i] == c and s == side)
                assert np.all(np.diff(tops) >= 11.0 - 1e-9)


def test_small_study_gets_a_safe_and_interference_diagram_per_design(tmp_path: Path) -> None:
    """unit: with at most 12 designs every design gets a SAFE and a ZZENF figure, named by
    its n, n_p and speed (and the varying parameters), each a real image."""
    frame = pd.DataFrame({"n_blades": 40, "n_packets": [8, 8, 10], "speed": [3.0, 4.0, 4.0]})
    options = MetricOptions(resonance_orders=20)
    result = evaluate_frame(frame, options)
    written = study_figures(result, "bs", tmp_path, options=options)
    names = sorted(p.name for p in written)
    for kind in ("safe", "zzenf"):
        for tag in ("n40-np8-g3", "n40-np8-g4", "n40-np10-g4"):
            assert any(n.startswith(f"bs-{kind}-{tag}") for n in names), (kind, tag, names)
    assert all(p.stat().st_size > 10_000 for p in written)
