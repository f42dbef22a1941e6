"""Designs in, rows out (:mod:`pipeline.evaluate`): a failing solve is a flagged row."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

import pipeline.evaluate as evaluate
from pipeline.errors import DesignError
from pipeline.evaluate import evaluate_frame
from pipeline.metrics import MetricOptions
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


def _frames() -> dict[str, pd.DataFrame]:
    rng = np.random.default_rng(11)
    mixed = pd.DataFrame({
        "n_blades": [48, 24, 12, 12], "n_packets": [8, 6, 4, 1],
        "speed": rng.uniform(0, 40, 4), "hub_radius": [0.0, 1.0, 4.0, 2.0],
        "basis": ["enriched", "cantilever", "enriched", "cantilever"], "n_modes": [6, 5, 4, 3],
        "label": ["a", None, "c", "d"], "run": [3, 1, 4, 1], "weight": [0.5, 1.5, 2.5, 3.5],
        "keep": [True, False, True, True]})
    stretch = pd.DataFrame({"n_blades": 12, "n_packets": 3, "coupling": "stretch",
                            "slenderness": 70.0, "speed": [0.0, 10.0, 50.0]})
    physical = pd.DataFrame({"n_blades": 12, "n_packets": 3, "rpm": [0.0, 3000.0],
                             "blade_length": 0.1, "thickness": 0.004, "chord": 0.02,
                             "youngs_modulus": 2.0e11, "density": 7800.0})
    return {"mixed": mixed, "stretch": stretch, "physical": physical}


@pytest.mark.parametrize("case", ["mixed", "stretch", "physical", "n_sets 1",
                                  "n_sets 5", "mode forces", "mode shapes", "failure"])
def test_the_table_is_the_frame_as_arrow(case: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """exactness: evaluate_table (metric arrays straight to Arrow, what solve --designs
    and grid chunks write) is pa.Table.from_pandas(evaluate_frame(...)): the same columns,
    types, values and pandas metadata, so a file reads back as before. Passed-through
    columns (strings with None, ints, floats, bools), stretch coupling, physical units,
    missing sets (NaN stored as null, as from_pandas does) and few sets, mode forces, mode
    shapes and a failed solve."""
    from pipeline.evaluate import evaluate_table
    from pipeline.metrics import MetricOptions

    frames = _frames()
    frame = frames.get(case, frames["mixed"])
    options = MetricOptions(n_sets=int(case[-1])) if case.startswith("n_sets") else \
        MetricOptions(mode_forces=case == "mode forces")
    shapes = case == "mode shapes"
    if case == "failure":
        def flaky(designs, **kwargs):  # type: ignore[no-untyped-def]
            if np.any(designs.n_blades == 24):
                raise np.linalg.LinAlgError("not positive definite")
            return real_solve(designs, **kwargs)

        monkeypatch.setattr(evaluate, "solve", flaky)
    with monkeypatch.context() as patch:
        if case == "mixed":  # the fast route, not the frame one
            patch.setattr(evaluate._Solved, "frame", lambda self: pytest.fail("frame route"))
        table = evaluate_table(frame, options, mode_shapes=shapes)
    expected = pa.Table.from_pandas(evaluate_frame(frame, options, mode_shapes=shapes),
                                    preserve_index=False)
    assert table.schema.equals(expected.schema, check_metadata=True), case
    assert table.equals(expected), case


def test_the_table_schema_is_kept_per_layout_and_nan_in_lists_is_null() -> None:
    """exactness: two batches of one column layout, the second from the kept schema, are
    each pa.Table.from_pandas of their frame; a NaN inside a list cell is stored as null,
    as from_pandas stores it."""
    from pipeline.evaluate import evaluate_table

    evaluate._METRICS_SCHEMAS.clear()
    for speed in ([1.0, 2.0], [30.0, 0.0, 7.0]):
        frame = pd.DataFrame({"n_blades": 12, "n_packets": 3, "speed": speed})
        table = evaluate_table(frame)
        assert table.equals(pa.Table.from_pandas(evaluate_frame(frame), preserve_index=False))
        assert table.schema.equals(pa.Table.from_pandas(
            evaluate_frame(frame), preserve_index=False).schema, check_metadata=True)
    assert len(evaluate._METRICS_SCHEMAS) == 1
    solved = evaluate._evaluate(frame, None, "cyclic", None, False)
    lists = solved.metrics["frequencies"]
    values = lists.values.to_numpy().copy()
    values[3] = np.nan
    solved.metrics["frequencies"] = pa.ListArray.from_arrays(
        lists.offsets, pa.array(values, from_pandas=True))
    table = solved.table()
    assert table["frequencies"].combine_chunks().values.null_count == 1
    assert table.equals(pa.Table.from_pandas(solved.frame(), preserve_index=False))


def test_bending_rows_of_a_mixed_batch_are_those_of_their_own_batch() -> None:
    """exactness: in a batch that mixes bending and stretch-coupled designs, the bending
    rows (SAFE columns included: their mode loads are kept) equal the same designs
    evaluated alone; the stretch rows have no SAFE pair (margin inf, order 0)."""
    rng = np.random.default_rng(3)
    n = 18
    frame = pd.DataFrame({"n_blades": rng.choice([12, 24], n), "n_packets": 4,
                          "speed": rng.uniform(0, 10, n), "basis": "cantilever",
                          "n_modes": 5,
                          "coupling": np.where(np.arange(n) % 3 == 0, "stretch", "none")})
    mixed = evaluate_frame(frame)
    bend = (frame["coupling"] == "none").to_numpy()
    alone = evaluate_frame(frame[bend].reset_index(drop=True))
    assert np.isfinite(alone["safe_margin"]).all()
    for column in alone.columns:
        for got, want in zip(mixed[column][bend], alone[column], strict=True):
            if isinstance(want, np.ndarray | list):
                np.testing.assert_array_equal(np.asarray(got), np.asarray(want), column)
            else:
                assert got == want or (got != got and want != want), column
    # stretch-coupled: no mode vectors, the SAFE margin not known (NaN, as the README
    # says; it was +inf, "no pair excited", found by an audit of the figures)
    assert np.isnan(mixed["safe_margin"][~bend]).all()
    assert (mixed["safe_order"][~bend] == 0).all()


def test_a_failing_design_in_a_table_of_mixed_n_modes(monkeypatch: pytest.MonkeyPatch) -> None:
    """fault: n_sets between the smallest and the largest n_modes of a table is taken
    (the sets a design lacks are empty), also when one design's solve fails and the
    batch is halved until it is alone: the halves holding only the smaller n_modes are
    not refused, and the failing row is flagged."""
    frame = pd.DataFrame({"n_blades": 12, "n_packets": 3, "speed": [0.0, 1.0, 2.0, 3.0],
                          "basis": "cantilever", "n_modes": [6, 3, 3, 3]})

    def flaky(designs, **kwargs):  # type: ignore[no-untyped-def]
        if np.any(designs.speed == 3.0):
            raise np.linalg.LinAlgError("Matrix is not positive definite")
        return real_solve(designs, **kwargs)

    monkeypatch.setattr(evaluate, "solve", flaky)
    out = evaluate_frame(frame, MetricOptions(n_sets=5))
    assert list(out.index) == list(frame.index)
    assert out.loc[3, "solve_error"].startswith("LinAlgError")
    assert (out.loc[:2, "solve_error"] == "").all()
    with pytest.raises(DesignError, match="n_sets"):
        evaluate_frame(frame, MetricOptions(n_sets=7))


def test_a_nan_handed_to_the_python_api_is_refused() -> None:
    """bad input: ``designs_from_frame`` (and so ``evaluate_frame``) refuses a NaN as a
    value out of range, naming field and row; only a design table's reader fills its empty
    cells with defaults (a NaN from a user's own arithmetic must not be solved at γ = 5)."""
    import pandas as pd

    from pipeline.errors import DesignError
    from pipeline.model import designs_from_frame

    with pytest.raises(DesignError, match=r"speed=nan \(design row 1\)"):
        designs_from_frame(pd.DataFrame({"speed": [1.0, float("nan")]}))
    batch = designs_from_frame(pd.DataFrame({"n_blades": [48, 48], "n_packets": [8, 6],
                                             "blades_per_packet": [float("nan"), 8.0]}))
    assert list(batch.blades_per_packet) == [6, 8]  # an empty blades_per_packet: not given
