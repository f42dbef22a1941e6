"""Per-design metrics: clusters, set ranges, resonance margin, the result-table contract.

Tiers (named in each docstring): "analytic/unit" (hand-built arrays with known answers),
"property" (hypothesis), "paper law" (the n/n_p + 1 cluster law of Lim, Chung & Yoo 2009,
Figs. 10, 13, 14, at the paper's typical parameters with the default enriched basis).
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from pipeline.errors import DesignError
from pipeline.metrics import (
    DEFAULT_CLUSTER_TOLERANCE,
    MetricOptions,
    cluster_labels,
    design_metrics,
    metric_columns,
    metric_schema,
    resonance,
    set_metrics,
)
from pipeline.model.parameters import DesignBatch, make_designs
from pipeline.model.solver import solve
from pipeline.model.spectra import Spectra, signed_sqrt

PER_SET = ("min", "max", "width", "overlaps_next", "clusters", "cluster_law",
           "cluster_gap_min", "cluster_spread_max", "cluster_inner_gap_max",
           "cluster_centres", "cluster_widths")


def contract_columns(n_sets: int) -> list[str]:
    """The column list of the README's schema, spelled out independently."""
    cols = ["frequencies", "harmonics", "sets"]
    for s in range(1, n_sets + 1):
        cols += [f"set{s}_{x}" for x in PER_SET]
    tail = ["resonance_margin", "resonance_order", "resonance_mode", "resonance_set",
            "safe_margin", "safe_order", "safe_mode", "safe_set", "safe_force",
            "excitation_threshold", "stable", "sets_overlap", "n_unstable", "cluster_tolerance"]
    return [*cols, *tail]


LIST_TYPES = {"frequencies": np.float64, "harmonics": np.int64, "sets": np.int64}
INT_COLUMNS = {"resonance_order", "resonance_mode", "resonance_set", "n_unstable",
               "safe_order", "safe_mode", "safe_set"}
BOOL_COLUMNS = {"stable", "sets_overlap"}


def expected_dtype(name: str) -> tuple[np.dtype, np.dtype | None]:
    """(column dtype, dtype of each row's array for list columns, else None)."""
    suffix = name.split("_", 1)[1] if name[:3] == "set" and name[3].isdigit() else None
    if name in LIST_TYPES:
        return np.dtype(object), np.dtype(LIST_TYPES[name])
    if suffix in ("cluster_centres", "cluster_widths"):
        return np.dtype(object), np.dtype(np.float64)
    return scalar_dtype(name, suffix), None


def scalar_dtype(name: str, suffix: str | None) -> np.dtype:
    if name in INT_COLUMNS or suffix == "clusters":
        return np.dtype(np.int64)
    if name in BOOL_COLUMNS or suffix in ("overlaps_next", "cluster_law"):
        return np.dtype(bool)
    return np.dtype(np.float64)


def synthetic_spectra(blocks: list[tuple[np.ndarray, np.ndarray]]) -> Spectra:
    """A Spectra from per-design (eigenvalue, set) arrays (sorted here, harmonics 0)."""
    eigs, sets = [], []
    for w, s in blocks:
        order = np.argsort(w, kind="stable")
        eigs.append(np.asarray(w, float)[order])
        sets.append(np.asarray(s, np.int64)[order])
    counts = np.array([e.size for e in eigs])
    eig = np.concatenate(eigs)
    set_ = np.concatenate(sets)
    owner = np.repeat(np.arange(len(blocks)), counts)
    stable = np.ones(len(blocks), bool)
    stable[owner[eig < 0]] = False
    overlap = np.zeros(len(blocks), bool)
    for i, (e, s) in enumerate(zip(eigs, sets, strict=True)):
        overlap[i] = any(e[s == k].max() > e[s == k + 1].min() for k in range(1, s.max()))
    return Spectra(offsets=np.concatenate([[0], np.cumsum(counts)]), frequency=signed_sqrt(eig),
                   eigenvalue=eig, harmonic=np.zeros(eig.size, np.int64), set=set_,
                   stable=stable, sets_overlap=overlap)


# --------------------------------------------------------------------------- options


def test_default_options() -> None:
    """analytic/unit: defaults are n_sets 3, tolerance 0.01, orders 8."""
    opt = MetricOptions()
    assert (opt.n_sets, opt.cluster_tolerance, opt.resonance_orders) == (3, 0.01, 8)
    assert DEFAULT_CLUSTER_TOLERANCE == 0.01


@pytest.mark.parametrize(("field", "value"), [
    ("n_sets", 0), ("n_sets", -1), ("n_sets", 1.5), ("n_sets", True),
    ("cluster_tolerance", 0.0), ("cluster_tolerance", 1.0), ("cluster_tolerance", -0.1),
    ("cluster_tolerance", float("nan")), ("cluster_tolerance", float("inf")),
    ("cluster_tolerance", "0.01"), ("resonance_orders", 0), ("resonance_orders", 2.0),
])
def test_options_validation_names_field_and_value(field: str, value: object) -> None:
    """analytic/unit: bad options raise ValueError naming the field and the value."""
    with pytest.raises(ValueError, match=field) as info:
        MetricOptions(**{field: value})  # type: ignore[arg-type]
    assert repr(value) in str(info.value)


# --------------------------------------------------------------------------- clusters


def test_cluster_labels_known_clusters() -> None:
    """analytic/unit: three hand-built clusters, 1-D and batched 2-D."""
    f = np.array([1.0, 1.001, 1.002, 2.0, 2.001, 5.0])
    # mean 2.000667: scaled gaps 0.0005, 0.0005, 0.4988, 0.0005, 1.4990
    assert cluster_labels(f, 0.05).tolist() == [0, 0, 0, 1, 1, 2]
    assert cluster_labels(f, 0.6).tolist() == [0, 0, 0, 0, 0, 1]
    assert cluster_labels(f, 1e-4).tolist() == [0, 1, 2, 3, 4, 5]
    batch = np.stack([f, 2.0 * f])
    np.testing.assert_array_equal(cluster_labels(batch, 0.05),
                                  [[0, 0, 0, 1, 1, 2]] * 2)


def test_cluster_labels_threshold_is_strict() -> None:
    """analytic/unit: a gap exactly equal to tolerance * mean does not split."""
    f = np.array([2.0, 3.0, 3.0, 4.0])  # mean 3, gaps 1/3, 0, 1/3 of the mean (exact)
    assert cluster_labels(f, 1.0 / 3.0).tolist() == [0, 0, 0, 0]
    assert cluster_labels(f, 0.33).tolist() == [0, 1, 1, 2]


def test_cluster_labels_rejects_unsorted_and_bad_tolerance() -> None:
    """analytic/unit: unsorted input and tolerances outside (0, 1) raise ValueError."""
    with pytest.raises(ValueError, match="sorted"):
        cluster_labels(np.array([1.0, 3.0, 2.0]), 0.1)
    for tol in (0.0, 1.0, float("nan")):
        with pytest.raises(ValueError, match="tolerance"):
            cluster_labels(np.array([1.0, 2.0]), tol)
    assert cluster_labels(np.empty((2, 0)), 0.1).shape == (2, 0)


def test_set_metrics_hand_built() -> None:
    """analytic/unit: every per-set metric on two hand-built 2-set spectra (n = 6)."""
    set1 = np.array([1.0, 1.0, 1.02, 2.0, 2.0, 2.04])  # mean 1.51: clusters {1,1,1.02},{2,..}
    set2 = np.array([10.0, 10.0, 10.0, 10.0, 12.0, 12.0])
    # design 1: set 2 shifted down so that it overlaps set 1 (max 2.04 > min 1.9)
    set2_low = np.array([1.9, 30.0, 30.0, 30.0, 30.0, 30.0])
    freq = np.stack([np.concatenate([set1, set2]), np.concatenate([set1, set2_low])])
    labels = np.repeat([[1, 2]], 6, axis=1).repeat(2, axis=0)
    order = np.argsort(freq, axis=1, kind="stable")  # the engine's layout: ascending
    freq, labels = np.take_along_axis(freq, order, 1), np.take_along_axis(labels, order, 1)
    out = set_metrics(freq, labels, n_sets=3, tolerance=0.05, blades_per_packet=[1, 3])
    mean1 = set1.mean()
    np.testing.assert_allclose(out["set1_min"], [1.0, 1.0])
    np.testing.assert_allclose(out["set1_max"], [2.04, 2.04])
    np.testing.assert_allclose(out["set1_width"], [1.04, 1.04])
    assert out["set1_overlaps_next"].tolist() == [False, True]
    assert out["set1_clusters"].tolist() == [2, 2]
    assert out["set1_cluster_law"].tolist() == [True, False]  # m + 1 = 2, resp. 4
    np.testing.assert_allclose(out["set1_cluster_gap_min"], [(2.0 - 1.02) / mean1] * 2)
    np.testing.assert_allclose(out["set1_cluster_inner_gap_max"], [0.04 / mean1] * 2)
    centres = np.array([np.mean(set1[:3]), np.mean(set1[3:])])
    np.testing.assert_allclose(out["set1_cluster_centres"][0, :2], centres)
    assert np.isnan(out["set1_cluster_centres"][0, 2:]).all()
    np.testing.assert_allclose(out["set1_cluster_widths"][0, :2], [0.02, 0.04])
    np.testing.assert_allclose(out["set1_cluster_spread_max"],
                               [max(0.02 / centres[0], 0.04 / centres[1])] * 2)
    # set 2 of design 0: {10 x4}, {12 x2}; of design 1: {1.9}, {30 x5}
    assert out["set2_clusters"].tolist() == [2, 2]
    assert out["set2_overlaps_next"].tolist() == [False, False]  # no set 3: False
    np.testing.assert_allclose(out["set2_cluster_inner_gap_max"], [0.0, 0.0])
    np.testing.assert_allclose(out["set2_cluster_widths"][:, :2], [[0.0, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(out["set2_cluster_spread_max"], [0.0, 0.0])
    np.testing.assert_allclose(out["set2_min"], [10.0, 1.9])
    # set 3 is absent: NaN / False / 0 / empty
    for name in ("min", "max", "width", "cluster_gap_min", "cluster_spread_max",
                 "cluster_inner_gap_max"):
        assert np.isnan(out[f"set3_{name}"]).all(), name
    assert out["set3_clusters"].tolist() == [0, 0]
    assert not out["set3_overlaps_next"].any() and not out["set3_cluster_law"].any()
    assert out["set3_cluster_centres"].shape == (2, 0)


def test_single_cluster_gap_is_nan() -> None:
    """analytic/unit: one cluster -> gap_min NaN; all singletons -> inner gap 0."""
    one = set_metrics(np.array([[5.0, 5.0, 5.01]]), np.ones((1, 3), int), 1, 0.1, [2])
    assert one["set1_clusters"][0] == 1 and np.isnan(one["set1_cluster_gap_min"][0])
    many = set_metrics(np.array([[1.0, 2.0, 3.0]]), np.ones((1, 3), int), 1, 0.1, [2])
    assert many["set1_clusters"][0] == 3 and many["set1_cluster_inner_gap_max"][0] == 0.0
    assert many["set1_cluster_law"][0]
    np.testing.assert_allclose(many["set1_cluster_gap_min"], [0.5])


# --------------------------------------------------------------------------- resonance


@pytest.mark.parametrize(("f", "speed", "k", "margin", "order", "mode"), [
    ([10.0], 3.0, 8, 0.1, 3, 0),  # 10 vs 9
    ([10.0, 20.5], 5.0, 8, 0.0, 2, 0),  # exactly on 2 x 5
    ([31.0, 20.5], 5.0, 8, 0.5 / 20.5, 4, 1),  # 1/31 vs 0.5/20.5
    ([100.0], 1.0, 8, 0.92, 8, 0),  # beyond the highest order: k = K
    ([2.0], 10.0, 8, 4.0, 1, 0),  # every frequency below speed / 2: margin > 1
    ([12.5], 5.0, 8, 0.2, 2, 0),  # tie between k = 2 and 3: smallest k
    ([-3.0, 7.0], 3.5, 8, 0.0, 2, 1),  # negative (unstable) frequency ignored
    ([4.0, 8.0], 0.0, 8, 1.0, 1, 0),  # speed 0: margin 1, order 1, mode 0
])
def test_resonance_known_cases(f: list[float], speed: float, k: int, margin: float,
                               order: int, mode: int) -> None:
    """analytic/unit: margin, order and mode of hand-computed cases."""
    m, o, md = resonance(np.array([f]), np.array([speed]), k)
    np.testing.assert_allclose(m, [margin], atol=1e-15)
    assert (o[0], md[0]) == (order, mode)


def test_resonance_no_positive_frequency() -> None:
    """analytic/unit: no stored f > 0 at speed > 0 -> NaN, order 0, mode -1."""
    m, o, md = resonance(np.array([[-1.0, np.nan], [-1.0, -2.0]]), np.array([2.0, 0.0]), 4)
    assert np.isnan(m[0]) and o[0] == 0 and md[0] == -1
    assert (m[1], o[1], md[1]) == (1.0, 1, 0)
    with pytest.raises(ValueError, match="speed"):
        resonance(np.array([[1.0]]), np.array([-1.0]), 4)


@given(f=hnp.arrays(np.float64, st.tuples(st.integers(1, 4), st.integers(1, 12)),
                    elements=st.one_of(st.floats(-50, -1e-3), st.just(0.0),
                                       st.floats(1e-3, 200))),
       speed=st.floats(0, 40), k_max=st.integers(1, 10))
def test_resonance_matches_brute_force(f: np.ndarray, speed: float, k_max: int) -> None:
    """property: margin equals the brute-force min over (f > 0, k), lies in [0, 1] when
    some stored f >= speed / 2, and (order, mode) attain it."""
    sp = np.full(f.shape[0], speed)
    margin, order, mode = resonance(f, sp, k_max)
    ks = np.arange(1, k_max + 1)
    for i in range(f.shape[0]):
        pos = f[i] > 0
        if speed == 0:
            assert (margin[i], order[i], mode[i]) == (1.0, 1, 0)
            continue
        if not pos.any():
            assert np.isnan(margin[i]) and order[i] == 0 and mode[i] == -1
            continue
        rel = np.abs(f[i][pos, None] - ks * speed) / f[i][pos, None]
        np.testing.assert_allclose(margin[i], rel.min(), rtol=1e-12, atol=1e-15)
        assert margin[i] >= 0
        if f[i].max() >= speed / 2:
            assert margin[i] <= 1.0
        fi = f[i][mode[i]]
        assert fi > 0 and 1 <= order[i] <= k_max
        np.testing.assert_allclose(abs(fi - order[i] * speed) / fi, margin[i],
                                   rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------- properties


sorted_sets = hnp.arrays(
    np.float64, st.tuples(st.integers(1, 5), st.integers(1, 40)),
    elements=st.floats(0.5, 100.0, allow_nan=False),
).map(lambda a: np.sort(a, axis=1))


@given(f=sorted_sets, tol=st.floats(1e-4, 0.9))
def test_clusters_partition_the_set(f: np.ndarray, tol: float) -> None:
    """property: labels are contiguous runs 0, 1, ...; count in [1, n]; cluster sizes add
    to n; centres inside their cluster; gaps between clusters > tol, inside <= tol."""
    labels = cluster_labels(f, tol)
    steps = np.diff(labels, axis=1)
    assert labels[:, 0].tolist() == [0] * f.shape[0]
    assert np.isin(steps, [0, 1]).all()
    out = set_metrics(f, np.ones(f.shape, int), 1, tol, np.ones(f.shape[0], int))
    count = out["set1_clusters"]
    np.testing.assert_array_equal(count, labels[:, -1] + 1)
    assert ((1 <= count) & (count <= f.shape[1])).all()
    scale = f.mean(axis=1)
    for i in range(f.shape[0]):
        c = int(count[i])
        centres = out["set1_cluster_centres"][i]
        widths = out["set1_cluster_widths"][i]
        assert np.isfinite(centres[:c]).all() and np.isnan(centres[c:]).all()
        for j in range(c):
            members = f[i][labels[i] == j]
            assert members.size >= 1
            np.testing.assert_allclose(centres[j], members.mean(), rtol=1e-12)
            assert members.min() - 1e-12 <= centres[j] <= members.max() + 1e-12
            assert widths[j] == members.max() - members.min()
        gaps = np.diff(f[i]) / scale[i]
        between = steps[i] == 1
        if c > 1:
            assert out["set1_cluster_gap_min"][i] > tol
            np.testing.assert_allclose(out["set1_cluster_gap_min"][i], gaps[between].min())
        else:
            assert np.isnan(out["set1_cluster_gap_min"][i])
        assert 0 <= out["set1_cluster_inner_gap_max"][i] <= tol
        assert out["set1_cluster_spread_max"][i] >= 0


@given(f=sorted_sets, tol=st.floats(1e-4, 0.9), power=st.integers(-20, 20))
def test_cluster_count_scale_invariant(f: np.ndarray, tol: float, power: int) -> None:
    """property: scaling every frequency by 2**p leaves the clusters unchanged (a power
    of two scales exactly in floating point, so no gap crosses the threshold by rounding)."""
    np.testing.assert_array_equal(cluster_labels(f, tol), cluster_labels(f * 2.0**power, tol))


@given(f=sorted_sets, tol=st.floats(1e-4, 0.45))
def test_cluster_count_monotone_in_tolerance(f: np.ndarray, tol: float) -> None:
    """property: a larger tolerance never gives more clusters."""
    fine = cluster_labels(f, tol)[:, -1]
    coarse = cluster_labels(f, 2 * tol)[:, -1]
    assert (coarse <= fine).all()


# --------------------------------------------------------------------------- design_metrics


@pytest.fixture(scope="module")
def mixed() -> tuple[DesignBatch, Spectra, pd.DataFrame]:
    """A batch mixing spectrum lengths (and, at N = 240, different n inside one group)."""
    designs = make_designs(
        n_blades=[48, 24, 40, 48, 24, 48, 8],
        n_packets=[8, 4, 8, 6, 6, 8, 2],
        n_modes=[5, 10, 6, 7, 7, 2, 5],
        basis=["enriched", "enriched", "enriched", "enriched", "enriched", "cantilever",
               "cantilever"],
        speed=[5.0, 2.5, 0.0, 7.0, 1.0, 3.0, 4.0],
        hub_radius=[0.0, 4.0, 1.0, 0.0, 4.0, 0.0, 2.0],
    )
    spectra = solve(designs)
    return designs, spectra, design_metrics(spectra, designs, MetricOptions())


def test_contract_columns_and_dtypes(mixed: tuple[DesignBatch, Spectra, pd.DataFrame],
                                     tmp_path: Path) -> None:
    """analytic/unit (contract): exactly the documented columns, in order, with clean
    dtypes; RangeIndex in batch order; pyarrow converts it and Parquet round-trips."""
    _, spectra, df = mixed
    assert list(df.columns) == contract_columns(3) == list(metric_columns(3))
    assert isinstance(df.index, pd.RangeIndex) and len(df) == len(spectra)
    for name in df.columns:
        (want, item), got = expected_dtype(name), df[name].dtype
        assert isinstance(got, np.dtype) and got == want, name
        if item is not None:
            assert all(isinstance(v, np.ndarray) and v.dtype == item and v.ndim == 1
                       for v in df[name]), name
    table = pa.Table.from_pandas(df, preserve_index=False)  # types inferred
    assert table.schema.remove_metadata().equals(metric_schema(3))
    assert pa.Table.from_pandas(df, schema=metric_schema(3)).num_rows == len(df)
    path = tmp_path / "m.parquet"
    df.to_parquet(path)
    back = pd.read_parquet(path)  # the user's way back (fails for pd.ArrowDtype lists)
    assert list(back.columns) == list(df.columns)
    for name in df.columns:
        assert back[name].dtype == df[name].dtype, name
    pd.testing.assert_frame_equal(table.to_pandas(), back)
    for name in ("frequencies", "harmonics", "set1_cluster_centres"):
        for a, b in zip(df[name], back[name], strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("n_sets", [1, 5])
def test_contract_columns_other_n_sets(n_sets: int) -> None:
    """analytic/unit (contract): the per-set block repeats for s = 1..n_sets."""
    d = make_designs(n_blades=12, n_packets=3, n_modes=3)
    df = design_metrics(solve(d), d, MetricOptions(n_sets=n_sets))
    assert list(df.columns) == contract_columns(n_sets)
    if n_sets == 5:  # n_modes = 3 < 5: sets 4 and 5 are missing
        assert df["set4_clusters"].iloc[0] == 0 and np.isnan(df["set5_min"].iloc[0])
        assert len(df["set4_cluster_centres"].iloc[0]) == 0
        assert df["set4_cluster_centres"].iloc[0].dtype == np.float64
        assert not df["set3_overlaps_next"][0]
        table = pa.Table.from_pandas(df, preserve_index=False)  # all-empty list column
        assert table.schema.remove_metadata().equals(metric_schema(5))
        assert len(df["frequencies"].iloc[0]) == 36


def test_design_metrics_rows_match_single_designs(
        mixed: tuple[DesignBatch, Spectra, pd.DataFrame]) -> None:
    """analytic/unit: the batched table equals design-by-design tables (ragged groups are
    put back in batch order), and the stored lists are sets 1..3 of the spectrum."""
    designs, spectra, df = mixed
    for i in range(len(df)):
        one = designs.take([i])
        ref = design_metrics(solve(one), one, MetricOptions())
        for name in df.columns:
            a, b = df[name].iloc[i], ref[name].iloc[0]
            if isinstance(a, np.ndarray):
                np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float),
                                           rtol=1e-12, err_msg=name)
            else:
                np.testing.assert_allclose(a, b, rtol=1e-12, err_msg=name)
        spec = spectra.design(i)
        keep = spec["set"] <= 3
        np.testing.assert_array_equal(df["frequencies"].iloc[i], spec["frequency"][keep])
        np.testing.assert_array_equal(df["harmonics"].iloc[i], spec["harmonic"][keep])
        np.testing.assert_array_equal(df["sets"].iloc[i], spec["set"][keep])
        row = df.iloc[i]
        f = np.asarray(row["frequencies"])
        assert np.all(np.diff(f) >= 0)
        assert row["sets"][row["resonance_mode"]] == row["resonance_set"]
        fm = f[row["resonance_mode"]]
        np.testing.assert_allclose(abs(fm - row["resonance_order"] * designs.speed[i]) / fm,
                                   row["resonance_margin"], rtol=1e-12)
    assert df["set3_clusters"].iloc[5] == 0  # the 2-mode design has no set 3
    assert np.isnan(df["set3_width"].iloc[5])
    assert (df["resonance_margin"].iloc[2], df["resonance_order"].iloc[2]) == (1.0, 1)
    assert (df["cluster_tolerance"] == DEFAULT_CLUSTER_TOLERANCE).all()


def test_unstable_modes_are_measured() -> None:
    """analytic/unit: negative ω² -> negative signed frequency in the set metrics,
    excluded from the resonance margin, counted in n_unstable; overlaps flagged."""
    designs = make_designs(n_blades=2, n_packets=1, n_modes=2, basis="cantilever",
                           speed=[2.0, 2.0])
    spectra = synthetic_spectra([
        (np.array([-4.0, 9.0, 36.0, 49.0]), np.array([1, 1, 2, 2])),  # f = -2, 3, 6, 7
        (np.array([1.0, 30.25, 16.0, 64.0]), np.array([1, 1, 2, 2])),  # set 1 tops set 2
    ])
    df = design_metrics(spectra, designs, MetricOptions(n_sets=2, resonance_orders=4))
    assert df["n_unstable"].tolist() == [1, 0]
    assert df["stable"].tolist() == [False, True]
    assert df["set1_min"].iloc[0] == -2.0 and df["set1_width"].iloc[0] == 5.0
    np.testing.assert_array_equal(df["frequencies"].iloc[0], [-2.0, 3.0, 6.0, 7.0])
    # resonance over f > 0 only: 6 = 3 x 2 exactly
    assert (df["resonance_margin"].iloc[0], df["resonance_order"].iloc[0],
            df["resonance_mode"].iloc[0], df["resonance_set"].iloc[0]) == (0.0, 3, 2, 2)
    assert df["set1_overlaps_next"].tolist() == [False, True]
    assert df["sets_overlap"].tolist() == [False, True]
    assert df["set2_overlaps_next"].tolist() == [False, False]  # last set of the spectrum
    np.testing.assert_array_equal(df["frequencies"].iloc[1], [1.0, 4.0, 5.5, 8.0])
    np.testing.assert_array_equal(df["sets"].iloc[1], [1, 2, 1, 2])


# --------------------------------------------------------------------------- paper law


LAW_CASES = [(48, 6), (48, 8), (48, 12), (24, 4), (24, 6)]
LAW_GRID = list(itertools.product(LAW_CASES, (0.0, 4.0), (0.0, 1.0, 2.5, 5.0)))


@pytest.fixture(scope="module")
def law() -> tuple[DesignBatch, Spectra, pd.DataFrame]:
    """Paper-typical designs (β_D 2e6, β_S 10, ξ_D 0.1, ξ_S 1, no taper), default basis."""
    designs = make_designs(
        n_blades=[c[0][0] for c in LAW_GRID], n_packets=[c[0][1] for c in LAW_GRID],
        hub_radius=[c[1] for c in LAW_GRID], speed=[c[2] for c in LAW_GRID],
        disc_stiffness=2e6, shroud_stiffness=10.0, disc_position=0.1, shroud_position=1.0,
        thickness_taper=0.0, width_taper=0.0)
    spectra = solve(designs)
    return designs, spectra, design_metrics(spectra, designs, MetricOptions())


def law_window(spectra: Spectra, designs: DesignBatch, set_index: int) -> np.ndarray:
    """Per design, the tolerance interval (lo, hi] for which set ``set_index`` has
    exactly m + 1 clusters: the (m+1)-th and m-th largest scaled gaps."""
    out = []
    for i in range(len(spectra)):
        spec = spectra.design(i)
        f = np.sort(spec["frequency"][spec["set"] == set_index])
        m = int(designs.blades_per_packet[i])
        gaps = np.sort(np.diff(f) / f.mean())[::-1]
        out.append((gaps[m], gaps[m - 1]))
    return np.array(out)


def test_paper_law_set1(law: tuple[DesignBatch, Spectra, pd.DataFrame]) -> None:
    """paper law: at the default tolerance set 1 has n/n_p + 1 clusters for n = 48
    (n_p = 6, 8, 12) and n = 24 (n_p = 4, 6), δ ∈ {0, 4}, γ ∈ {0, 1, 2.5, 5}; the law
    holds for tolerances in about (0.0083, 0.0139), and the default sits well inside."""
    designs, spectra, df = law
    assert (df["set1_clusters"] == designs.blades_per_packet + 1).all()
    assert df["set1_cluster_law"].all()
    window = law_window(spectra, designs, 1)
    lo, hi = window[:, 0].max(), window[:, 1].min()
    assert 0.007 < lo < 0.0095 and 0.0125 < hi < 0.016
    assert lo * 1.15 < DEFAULT_CLUSTER_TOLERANCE < hi / 1.3
    # the recomputable parts are consistent: clusters are separated by > tol, tight inside
    assert (df["set1_cluster_gap_min"] > DEFAULT_CLUSTER_TOLERANCE).all()
    assert (df["set1_cluster_inner_gap_max"] <= DEFAULT_CLUSTER_TOLERANCE).all()
    assert not df["sets_overlap"].any()


def test_paper_law_sets_2_and_3(law: tuple[DesignBatch, Spectra, pd.DataFrame]) -> None:
    """paper law (what is true beyond the paper's set 1): every design's sets 2 and 3
    have their own m + 1 window, but no single relative tolerance fits all the cases;
    at the default tolerance set 3 (relatively much narrower) shows only 2 or 3 clusters,
    and set 2 follows the law for n_p = 8 but not everywhere."""
    designs, spectra, df = law
    for s in (2, 3):
        window = law_window(spectra, designs, s)
        assert (window[:, 0] < window[:, 1]).all()
        assert window[:, 0].max() > window[:, 1].min()
    assert df["set3_clusters"].isin([2, 3]).all()
    assert (df["set3_clusters"] < designs.blades_per_packet + 1).all()
    law2 = df["set2_cluster_law"].to_numpy()
    assert law2[designs.n_packets == 8].all()
    assert not law2.all()


# --------------------------------------------------------------------------- SAFE margin


def _safe_designs(seed: int, count: int = 12):
    rng = np.random.default_rng(seed)
    shapes = [(48, 8), (24, 4), (30, 5), (12, 12), (36, 6), (40, 8)]
    pick = [shapes[int(j)] for j in rng.integers(0, len(shapes), count)]
    return make_designs(n_blades=[p[0] for p in pick], n_packets=[p[1] for p in pick],
                        speed=rng.uniform(0.0, 10.0, count),
                        shroud_stiffness=rng.uniform(0.0, 40.0, count),
                        disc_stiffness=10 ** rng.uniform(3.0, 6.5, count),
                        hub_radius=rng.uniform(0.0, 4.0, count))


def _with_loads(designs, method: str = "cyclic", n_sets: int = 3):
    return solve(designs, method=method, load_sets=n_sets + 1)


@pytest.mark.parametrize("orders", [8, 20, (1, 2, 3, 4, 5, 6, 7, 8, 92, 184)])
def test_safe_margin_at_least_resonance_margin(orders):
    """property: safe_margin >= resonance_margin always (it looks at a subset of the
    pairs), and equal, with the same order and mode, when the threshold is 0."""
    designs = _safe_designs(1)
    spectra = _with_loads(designs)
    df = design_metrics(spectra, designs, MetricOptions(resonance_orders=orders))
    assert np.all(df["safe_margin"] >= df["resonance_margin"])
    assert np.all(df["safe_force"].between(0.1, 1.0))
    zero = design_metrics(spectra, designs, MetricOptions(resonance_orders=orders,
                                                          excitation_threshold=0.0))
    np.testing.assert_array_equal(zero["safe_margin"], zero["resonance_margin"])
    np.testing.assert_array_equal(zero["safe_mode"], zero["resonance_mode"])
    np.testing.assert_array_equal(zero["safe_order"], zero["resonance_order"])
    assert np.all(zero["excitation_threshold"] == 0.0)


def test_safe_metrics_against_dense_route():
    """exactness: the SAFE columns from the fast path's closed-form eigenvectors equal
    those from the dense assembled system's eigenvectors (both bases)."""
    for basis, mu in (("enriched", 8), ("cantilever", 5)):
        rng = np.random.default_rng(17)
        designs = make_designs(n_blades=[24, 30, 16], n_packets=[4, 5, 8], basis=basis,
                               n_modes=mu, speed=rng.uniform(1.0, 8.0, 3),
                               shroud_stiffness=rng.uniform(1.0, 30.0, 3),
                               disc_stiffness=10 ** rng.uniform(2.0, 4.0, 3))
        options = MetricOptions(resonance_orders=16)
        fast = design_metrics(_with_loads(designs), designs, options)
        dense = design_metrics(_with_loads(designs, "dense"), designs, options)
        np.testing.assert_allclose(fast["safe_margin"], dense["safe_margin"], rtol=1e-9)
        np.testing.assert_array_equal(fast["safe_order"], dense["safe_order"])
        np.testing.assert_array_equal(fast["safe_set"], dense["safe_set"])
        np.testing.assert_allclose(fast["safe_force"], dense["safe_force"], atol=1e-6)


def _tricky_designs():
    """No shroud (F_k = 1 exactly for some groups), springs of 1e10, two blades per packet,
    one packet, one blade per packet."""
    return make_designs(n_blades=[48, 48, 24, 16, 12, 8, 30], n_packets=[8, 8, 12, 8, 12, 1, 6],
                        speed=[3.0, 5.0, 2.0, 7.5, 4.0, 6.0, 0.0],
                        shroud_stiffness=[0.0, 1e10, 0.0, 25.0, 5.0, 10.0, 0.0],
                        disc_stiffness=[2e6, 1e10, 1e3, 1e4, 2e6, 2e6, 1e5],
                        hub_radius=[0.0, 1.0, 4.0, 0.5, 0.0, 2.0, 0.0])


@pytest.mark.parametrize("threshold", [0.0, 0.1, 0.5, 0.9, 1.0])
def test_safe_columns_from_few_pairs_equal_all_factors(threshold):
    """exactness: the SAFE columns from the candidate pairs tried one after the other
    (excited_resonance: the compiled scan, F_k computed for few pairs) equal
    safe_resonance over every stored mode's factors (stored_factors). Shapes include
    m = 1 (12 blades in 12 packets), m = 2, one packet, no shroud (F_k = 1 exactly:
    threshold 1 keeps them), springs of 1e10, and more than 64 orders."""
    for designs in (_safe_designs(7, 40), _tricky_designs()):
        spectra = _with_loads(designs)
        _assert_safe_routes_agree(spectra, designs, threshold)


def _assert_safe_routes_agree(spectra, designs, threshold):
    for orders in (8, (1, 3, 5, 7, 9, 11, 13, 48, 96), 70):
        options = MetricOptions(resonance_orders=orders, excitation_threshold=threshold)
        fast = design_metrics(spectra, designs, options)
        full = design_metrics(spectra, designs, replace(options, mode_forces=True))
        for name in ("safe_margin", "safe_order", "safe_mode", "safe_set"):
            np.testing.assert_array_equal(fast[name], full[name])
        np.testing.assert_allclose(fast["safe_force"], full["safe_force"], rtol=0, atol=1e-13)
    assert np.isfinite(fast["safe_margin"]).any()


def test_safe_columns_without_loads_and_mode_forces():
    """unit: without packet loads nothing is excited (safe_margin +inf, order 0, mode -1,
    force NaN); with mode_forces every stored mode gets its K factors, in [0, 1], and the
    stored safe_force is the factor of the governing mode and order."""
    designs = _safe_designs(4, 3)
    bare = design_metrics(solve(designs), designs, MetricOptions())
    assert np.all(np.isinf(bare["safe_margin"])) and np.all(bare["safe_mode"] == -1)
    assert np.all(bare["safe_order"] == 0) and bare["safe_force"].isna().all()
    opt = MetricOptions(mode_forces=True, resonance_orders=(2, 5, 9))
    df = design_metrics(_with_loads(designs), designs, opt)
    for _, row in df.iterrows():
        forces = np.array([list(f) for f in row["mode_forces"]])
        assert forces.shape == (len(row["frequencies"]), 3)
        assert np.all((forces >= 0.0) & (forces <= 1.0 + 1e-12))
        k = [2, 5, 9].index(row["safe_order"])
        assert forces[row["safe_mode"], k] == pytest.approx(row["safe_force"])


@pytest.mark.parametrize(("field", "value"), [
    ("resonance_orders", []), ("resonance_orders", [1, 1]), ("resonance_orders", [0, 3]),
    ("resonance_orders", [2.5]), ("excitation_threshold", -0.1),
    ("excitation_threshold", 1.5), ("excitation_threshold", "0.1"), ("mode_forces", 1)])
def test_bad_safe_options_are_refused(field, value):
    """unit: bad engine-order lists, thresholds and flags raise DesignError naming the
    field and the value."""
    with pytest.raises(DesignError) as err:
        MetricOptions(**{field: value})
    assert field in str(err.value)


def _assert_frames_identical(new: pd.DataFrame, old: pd.DataFrame) -> None:
    """Same columns, dtypes and values (NaN where NaN; list columns element by element)."""
    assert list(new.columns) == list(old.columns)
    for name in old.columns:
        a, b = new[name], old[name]
        assert a.dtype == b.dtype, name
        if a.dtype == object:
            assert all(np.array_equal(x, y, equal_nan=True) and x.dtype == y.dtype
                       for x, y in zip(a, b, strict=True)), name
        else:
            np.testing.assert_array_equal(a.to_numpy(), b.to_numpy(), err_msg=name)


def _with_overlaps(spectra: Spectra, rng: np.random.Generator) -> Spectra:
    """The spectra with sets 1 and 2 overlapping in a tenth of the designs: their labels
    swapped on the highest mode of set 1 and the lowest of set 2 (in this bending model
    genuine overlaps are rare, and marginal ones flip with rounding)."""
    labels = spectra.set.copy()
    overlap = spectra.sets_overlap.copy()
    for i in np.flatnonzero(rng.random(len(overlap)) < 0.1):
        lo, hi = spectra.offsets[i], spectra.offsets[i + 1]
        s = labels[lo:hi]
        if not np.any(s == 2):
            continue
        top = lo + np.flatnonzero(s == 1)[np.argmax(spectra.eigenvalue[lo:hi][s == 1])]
        bottom = lo + np.flatnonzero(s == 2)[np.argmin(spectra.eigenvalue[lo:hi][s == 2])]
        labels[top], labels[bottom] = 2, 1
        overlap[i] = True
    return replace(spectra, set=labels, sets_overlap=overlap)


@pytest.mark.parametrize("n_sets", [1, 3, 5])
def test_design_metrics_equal_the_implementation_before_the_speed_ups(
        n_sets: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """exactness: the batched metrics (row blocks, set columns without a sort, resonance
    distances formed once) give every column of the implementation they replaced
    (``tests/oracle/metrics_before.py``) bit for bit, on 3,000 random designs: lengths mixed
    (n = 1..48, μ = 3..9, both bases), overlapping sets (:func:`_with_overlaps`),
    missing sets (μ < n_sets), engine orders 1..12, more designs than one row block. The
    SAFE columns, which the old implementation did not have, are tested on their own."""
    from tests.oracle import metrics_before as before

    rng = np.random.default_rng(7)
    count = 3000
    n_packets = rng.choice([1, 2, 4, 8], count)
    m = rng.choice([1, 2, 3, 6], count)
    basis = rng.choice(["cantilever", "enriched"], count)
    designs = make_designs(
        n_blades=n_packets * m, n_packets=n_packets, basis=basis,
        n_modes=np.where(basis == "enriched", rng.integers(3, 10, count),
                         rng.integers(1, 8, count)),
        speed=np.where(rng.random(count) < 0.1, 0.0, rng.uniform(0, 50, count)),
        hub_radius=rng.uniform(0, 5, count), thickness_taper=rng.uniform(0, 0.7, count),
        width_taper=rng.uniform(0, 0.7, count),
        disc_stiffness=10 ** rng.uniform(-2, 7, count),
        shroud_stiffness=10 ** rng.uniform(-1, 4, count),
        disc_position=rng.uniform(0.05, 1, count), shroud_position=rng.uniform(0.05, 1, count))
    spectra = _with_overlaps(solve(designs), rng)
    assert np.any(spectra.sets_overlap) and not np.all(spectra.sets_overlap)
    for orders in (1, 8, 12):
        options = MetricOptions(n_sets=n_sets, resonance_orders=orders)
        old = before.design_metrics(spectra, designs, before.MetricOptions(
            n_sets=n_sets, resonance_orders=orders))
        new = design_metrics(spectra, designs, options)
        _assert_frames_identical(new[list(old.columns)], old)
    # one shape for every design (the column fast path), more than one row block
    import pipeline.metrics as metrics

    taken = []
    original = metrics._uniform_sorted_sets

    def spy(f: np.ndarray, labels: np.ndarray) -> np.ndarray | None:
        common = original(f, labels)
        taken.append(common is not None)
        return common

    monkeypatch.setattr(metrics, "_uniform_sorted_sets", spy)
    same = make_designs(basis="cantilever", n_modes=5, speed=rng.uniform(0, 8, 5000),
                        shroud_stiffness=10 ** rng.uniform(-1, 2, 5000))
    spectra = solve(same)
    old = before.design_metrics(spectra, same, before.MetricOptions(n_sets=n_sets))
    new = design_metrics(spectra, same, MetricOptions(n_sets=n_sets))
    _assert_frames_identical(new[list(old.columns)], old)
    assert any(taken), "the column fast path was not exercised"
