"""golden: full spectra of a few designs pinned to 1e-10 (``python -m tests.regenerate_golden``)."""

import json

import numpy as np
import pytest

from tests.regenerate_golden import GOLDEN, compute


@pytest.fixture(scope="module")
def golden() -> list[dict[str, object]]:
    return json.loads(GOLDEN.read_text())["designs"]


def test_golden_spectra(golden: list[dict[str, object]]) -> None:
    """golden: frequencies to 1e-10 relative; harmonic and set labels exactly."""
    now = compute()
    assert [g["parameters"] for g in golden] == [n["parameters"] for n in now]
    for g, n in zip(golden, now, strict=True):
        np.testing.assert_allclose(n["frequency"], g["frequency"], rtol=1e-10)
        assert n["set"] == g["set"]
        # harmonic labels of exactly degenerate pairs may swap order; compare per frequency
        f = np.asarray(n["frequency"])
        same = np.abs(np.diff(f)) > 1e-9 * f[1:]
        keep = np.concatenate([[True], same]) & np.concatenate([same, [True]])
        np.testing.assert_array_equal(np.asarray(n["harmonic"])[keep],
                                      np.asarray(g["harmonic"])[keep])
