"""Objective and constraint expressions (:mod:`pipeline.search.objectives`): safe, named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import ExpressionError
from pipeline.search.objectives import expression_names, parse_expression

# ------------------------------------------------------------------------ expressions


def test_expression_values() -> None:
    """unit: arithmetic, functions, comparisons and booleans, vectorised over rows."""
    names = expression_names(2)
    e = parse_expression("min(resonance_margin, 0.2) - 1e-3 * log(shroud_stiffness) "
                         "+ (set1_clusters >= 3) + stable", names)
    assert e.names == ("resonance_margin", "set1_clusters", "shroud_stiffness", "stable")
    cols = {"resonance_margin": [0.1, 0.5], "shroud_stiffness": [10.0, 100.0],
            "set1_clusters": [2, 4], "stable": [True, False]}
    want = np.minimum([0.1, 0.5], 0.2) - 1e-3 * np.log([10.0, 100.0]) + [0, 1] + [1, 0]
    np.testing.assert_allclose(e.evaluate(cols), want)
    assert np.isnan(parse_expression("log(0 - set1_min)", names).evaluate({"set1_min": [1.0]})[0])
    np.testing.assert_allclose(parse_expression("-2 ** 2", names).evaluate({}, 3), [-4.0] * 3)
    assert "set2_cluster_centres" not in names and "frequencies" not in names


@pytest.mark.parametrize("text", [
    "__import__('os').system('touch PWNED')", "open('x')", "resonance_margin.real",
    "(1).__class__", "set1_min[0]", "lambda: 1", "1 if stable else 0", "stable and 1",
    "[1, 2]", "'text'", "2 % 3", "eval('1')", "exec('1')", "globals()", "log(x=1)",
    "min(*[1, 2])", "(x := 1)", "f'{1}'", "1 << 2", "not stable", "abs", "min(1)",
    "sqrt(1, 2)", "basis", "frequencies", "resonance_margn", "1 +", "",
])
def test_expression_rejects_unsafe_or_unknown(text: str, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """unit: only the whitelist parses; nothing is executed."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ExpressionError):
        parse_expression(text, expression_names(2))
    assert not (tmp_path / "PWNED").exists()


def test_expression_unknown_name_suggests() -> None:
    """unit: the message names the unknown column and the closest known one."""
    with pytest.raises(ExpressionError, match=r"resonance_margn.*did you mean 'resonance_margin'"):
        parse_expression("resonance_margn", expression_names(3))
