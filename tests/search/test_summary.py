"""The search summary (:mod:`pipeline.search.summary`)."""

from __future__ import annotations

import numpy as np

from pipeline.search.summary import pareto_mask


def test_pareto_mask() -> None:
    """analytic: non-dominated points for mixed directions."""
    v = np.array([[1.0, 1.0], [2.0, 2.0], [2.0, 1.0], [0.5, 0.5]])
    assert list(pareto_mask(v, [True, False])) == [False, False, True, True]
    assert list(pareto_mask(v, [False, False])) == [False, False, False, True]
