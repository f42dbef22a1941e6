"""exactness: the compiled kernels of pipeline.model.kernels against numpy routes and oracles.

- group_force and force_factors of packet loads (which runs group_force over every
  group) against the definition, the projection of g_k onto the span of a group's loads
  of class k mod n_p (numpy SVD): one and several modes, repeated directions, zero loads,
  modes without loads, several groups and classes per row;
- merge_harmonics against sorting all n_p copies of the harmonic values literally;
- excited_scan from stored loads (the mode-shape path's StoredLoads) against the cyclic
  arrays of the eigenvalue-only path: the same SAFE columns;
- part_loads against loads taken one request at a time (each row's merged sources
  reused for many requests gives the same loads);
- quotient (the merge's division-free ⌊o/q⌋) against integer division;
- cluster_rows, group_rows and nearest_orders (the compiled metric passes) against
  their numpy definitions on rows with ties, NaN, non-positive and overflowing values.

The per-root eigenvector projections (root_projection) are checked against the
eigenvectors of LAPACK in tests/model/test_excitation.py, the whole SAFE scan against every
mode's force factors in tests/test_metrics.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.metrics import MetricOptions, design_metrics
from pipeline.model.excitation import FORCE_TOLERANCE, force_factors
from pipeline.model.kernels import (
    cluster_rows,
    group_force,
    group_rows,
    merge_harmonics,
    nearest_orders,
    quotient,
)
from pipeline.model.parameters import make_designs
from pipeline.model.solver import solve


def _projection_oracle(loads: np.ndarray, n: int, k: int) -> float:
    """‖Q^H g_k‖ for an orthonormal basis Q of the span of the loads (numpy SVD, rank by
    singular values above 1e-10 of the largest), g_kb = e^{−2πikb/n}/√m: the definition."""
    m = loads.shape[1]
    g = np.exp(-2j * np.pi * k * np.arange(m) / n) / np.sqrt(m)
    kept = loads[np.linalg.norm(loads, axis=1) > 0]
    if kept.shape[0] == 0:
        return 0.0
    u, sv, _ = np.linalg.svd((kept / np.linalg.norm(kept, axis=1)[:, None]).T,
                             full_matrices=False)
    q = u[:, sv > 1e-10 * sv[0]]
    return float(min(np.linalg.norm(np.conj(q.T) @ g), 1.0))


def test_group_force_matches_the_projection() -> None:
    """One group of one class: one and several modes, a repeated direction, zero loads."""
    rng = np.random.default_rng(3)
    m, n_p = 6, 8
    n = m * n_p
    for count in (1, 2, 3):
        for trial in range(30):
            loads = rng.standard_normal((count, m)) + 1j * rng.standard_normal((count, m))
            if trial % 5 == 0 and count > 1:  # a repeated direction: rank below count
                loads[1] = 2.0 * loads[0]
            if trial % 7 == 0:
                loads[0] = 0.0
            k = int(rng.integers(1, 60))
            got = group_force(np.ascontiguousarray(loads), n, k)
            expected = _projection_oracle(loads, n, k)
            assert abs(got - expected) <= 1e-14, (count, trial, got, expected)


def test_group_force_of_nearly_parallel_pairs() -> None:
    """Two loads at a small angle ε (rank 2, ill-conditioned) against the exact answer:
    b = i(a + εd) is exact in floating point (small integers, ε a power of 2), so
    span{a, b} = span{a, d}, whose projection is well-conditioned. The error grows as
    rounding / ε (measured 1e-16 / ε to 2e-16 / ε), and the rank-2 span is kept down to
    the smallest ε here (no drop to rank 1, which would be wrong by far more)."""
    rng = np.random.default_rng(11)
    m, n = 6, 48
    for power in (8, 14, 20, 24):
        eps = 2.0 ** -power
        worst = 0.0
        for _ in range(30):
            a = rng.integers(-8, 9, m) + 1j * rng.integers(-8, 9, m)
            d = rng.integers(-8, 9, m) + 1j * rng.integers(-8, 9, m)
            loads = np.array([a, 1j * (a + eps * d)])
            k = int(rng.integers(1, 60))
            exact = _projection_oracle(np.array([a, d]), n, k)
            worst = max(worst, abs(group_force(loads, n, k) - exact))
        assert worst <= 1e-15 / eps, (eps, worst)


def test_force_factors_of_packet_loads_match_the_projection() -> None:
    """force_factors (packet loads, the kernel route) on rows with several groups of mixed
    classes, NaN rows (no loads) and zero rows, against the oracle per group and order."""
    rng = np.random.default_rng(4)
    m, n_p = 4, 5
    n = m * n_p
    b, n_modes = 20, 12
    freq = np.sort(rng.choice([1.0, 2.0, 3.0, 5.0, 8.0], (b, n_modes)), axis=1)
    loads = rng.standard_normal((b, n_modes, m)) + 1j * rng.standard_normal((b, n_modes, m))
    cls = rng.integers(0, n_p, (b, n_modes))
    loads[rng.random((b, n_modes)) < 0.1] = np.nan
    loads[rng.random((b, n_modes)) < 0.1] = 0.0
    orders = np.arange(1, 13)
    got = force_factors(freq, loads, cls, np.full(b, n), np.full(b, n_p), orders)
    for i in range(b):
        for j in range(n_modes):
            if np.isnan(loads[i, j]).any():
                assert np.all(np.isnan(got[i, j]))
                continue
            for ki, k in enumerate(orders):
                group = (freq[i] == freq[i, j]) & (cls[i] == k % n_p) & \
                    ~np.isnan(loads[i]).any(axis=1)
                expected = _projection_oracle(loads[i, group], n, int(k))
                assert abs(got[i, j, ki] - expected) <= 1e-14, (i, j, k)


def test_merge_harmonics_equals_sorting_every_copy() -> None:
    """Position by position against a literal construction: the flattened values sorted
    stably (ties to the lower harmonic, then the lower root), each written once for
    h = 0 and n_p/2 and twice otherwise (class h, then n_p − h); a wrong shape is refused."""
    rng = np.random.default_rng(5)
    for n_p, m, mu in ((8, 6, 5), (5, 3, 4), (1, 4, 2), (2, 1, 3), (12, 2, 3)):
        n_harm = n_p // 2 + 1
        d = m * mu
        values = np.round(rng.standard_normal((7, n_harm, d)), 1)  # many ties
        values = np.sort(values, axis=2)
        eigenvalue, harmonic, set_, order, cls = merge_harmonics(values, n_p, m)
        for i in range(7):
            flat = [(values[i, h, r], h, r) for h in range(n_harm) for r in range(d)]
            ranked = sorted(range(len(flat)), key=lambda t: flat[t][0])  # stable
            assert order[i].tolist() == ranked
            rows = []
            for t in ranked:
                value, h, r = flat[t]
                copies = [h] if h == 0 or 2 * h == n_p else [h, n_p - h]
                rows.extend((value, h, r // m + 1, c) for c in copies)
            assert eigenvalue[i].tolist() == [row[0] for row in rows]
            assert harmonic[i].tolist() == [row[1] for row in rows]
            assert set_[i].tolist() == [row[2] for row in rows]
            assert cls[i].tolist() == [row[3] for row in rows]
    with pytest.raises(ValueError, match="values must be"):
        merge_harmonics(np.zeros((2, 4, 6)), 4, 2)


def test_scan_from_stored_loads_equals_cyclic_arrays() -> None:
    rng = np.random.default_rng(11)
    count = 10
    designs = make_designs(n_blades=[48, 24, 30, 12, 36, 40, 48, 24, 30, 12][:count],
                           n_packets=[8, 4, 5, 12, 6, 8, 8, 4, 5, 12][:count],
                           speed=rng.uniform(1.0, 9.0, count),
                           shroud_stiffness=rng.uniform(0.0, 40.0, count),
                           disc_stiffness=10 ** rng.uniform(3.0, 6.0, count))
    fast = solve(designs, load_sets=4)
    shapes = solve(designs, load_sets=4, mode_shapes=True)
    for threshold in (0.0, 0.1, 0.5):
        options = MetricOptions(resonance_orders=16, excitation_threshold=threshold)
        a = design_metrics(fast, designs, options)
        b = design_metrics(shapes, designs, options)
        np.testing.assert_array_equal(a["safe_order"], b["safe_order"])
        np.testing.assert_array_equal(a["safe_set"], b["safe_set"])
        # the mode-shape path has LAPACK's eigenvalues: margins agree to their rounding
        np.testing.assert_allclose(a["safe_margin"], b["safe_margin"], rtol=1e-9, atol=1e-10)
        # F_k to the accuracy the closed-form vectors are documented to (measured: 7e-12)
        np.testing.assert_allclose(a["safe_force"], b["safe_force"], atol=FORCE_TOLERANCE)


def test_part_loads_one_request_at_a_time() -> None:
    designs = make_designs(n_blades=[48, 48, 24], n_packets=[8, 8, 4], speed=[2.0, 5.0, 7.0])
    spectra = solve(designs, load_sets=4)
    assert spectra.loads is not None
    n_modes = int(spectra.offsets[1])
    rng = np.random.default_rng(2)
    design = rng.integers(0, 2, 200)
    position = rng.integers(0, n_modes, 200)
    together = spectra.loads.take(design, position)
    apart = np.concatenate([spectra.loads.take(design[i:i + 1], position[i:i + 1])
                            for i in range(200)])
    np.testing.assert_array_equal(together, apart)
    # modes above the loaded sets have none
    assert np.isnan(together[spectra.set[spectra.offsets[design] + position] > 4]).all()


def test_quotient_is_floor_division() -> None:
    """exactness: quotient(o, 1/q) == o // q for every divisor the merge uses (q = mμ and
    m up to 400) over o up to 2²⁰ and at the top of its range, 2³⁰."""
    o = np.concatenate([np.arange(1 << 20, step=7), (1 << 30) - 1 - np.arange(2000)])
    for q in (*range(1, 64), 81, 90, 135, 200, 399, 400):
        got = np.array([quotient(int(x), 1.0 / q) for x in o[::5]])
        np.testing.assert_array_equal(got, o[::5] // q, err_msg=str(q))


def test_cluster_rows_follow_the_definition() -> None:
    """exactness: labels, counts, gaps, centres, widths and spreads of cluster_rows equal
    the numpy definition (gaps over the mean |v|, runs, bincount means) bit for bit, on
    random sorted rows with ties, negative values, an all-zero row and a NaN."""
    rng = np.random.default_rng(3)
    rows = np.sort(np.round(rng.uniform(-1, 10, (400, 17)), 1), axis=1)
    rows[0] = 0.0
    rows[1, 5:] = np.nan
    tol = 0.02
    got = cluster_rows(rows, tol)
    scale = np.mean(np.abs(rows), axis=1, keepdims=True)
    scale = np.where(scale > 0.0, scale, 1.0)
    gaps = np.diff(rows, axis=1) / scale
    split = gaps > tol
    labels = np.zeros(rows.shape, dtype=np.int64)
    np.cumsum(split, axis=1, out=labels[:, 1:])
    np.testing.assert_array_equal(got.labels, labels)
    np.testing.assert_array_equal(got.clusters, labels[:, -1] + 1)
    gap_min = np.min(np.where(split, gaps, np.inf), axis=1)
    np.testing.assert_array_equal(got.gap_min, np.where(labels[:, -1] == 0, np.nan, gap_min))
    np.testing.assert_array_equal(got.inner_gap_max,
                                  np.max(np.where(split, 0.0, gaps), axis=1, initial=0.0))
    for i in range(rows.shape[0]):
        count = labels[i, -1] + 1
        members = [rows[i][labels[i] == c] for c in range(count)]
        centre = np.array([np.add.reduce(x) / x.size for x in members])
        width = np.array([x[-1] - x[0] for x in members])
        np.testing.assert_array_equal(got.centres[i, :count], centre)
        np.testing.assert_array_equal(got.widths[i, :count], width)
        assert np.all(np.isnan(got.centres[i, count:])) and np.all(np.isnan(got.widths[i, count:]))
        with np.errstate(divide="ignore", invalid="ignore"):
            spread = np.where(width > 0.0, width / np.abs(centre), 0.0)
        np.testing.assert_array_equal(got.spread_max[i], np.max(spread))


def test_group_rows_and_nearest_orders_follow_the_definition() -> None:
    """exactness: group_rows splits where |Δf| > tol·max(|f|) or NaN; nearest_orders gives
    the first least |f − kγ|/f over positive f and k = 1..K (⌊f/γ⌋ or ⌊f/γ⌋ + 1, the
    higher only if strictly nearer), NaN / 0 / −1 for a row without a positive f, and a
    huge finite ratio ahead of a non-positive frequency."""
    rng = np.random.default_rng(4)
    f = np.sort(np.round(rng.uniform(-2, 30, (300, 12)), 2), axis=1)
    f[0, 3] = np.nan
    f[1] = -1.0
    f[2, -1] = 1e-310
    labels = group_rows(f, 1e-3)
    with np.errstate(invalid="ignore"):
        split = ~(np.abs(np.diff(f, axis=1)) <= 1e-3 * np.maximum(np.abs(f[:, 1:]),
                                                                   np.abs(f[:, :-1])))
    want = np.zeros(f.shape, dtype=np.int64)
    np.cumsum(split, axis=1, out=want[:, 1:])
    np.testing.assert_array_equal(labels, want)
    speed = rng.uniform(0.5, 6.0, f.shape[0])
    speed[2] = 1e300
    speed[3], speed[4] = 1e-20, 5e-324  # f/γ beyond 2⁶³ and infinite: clipped to K
    for k_max in (1, 4, 12):
        margin, order, mode = nearest_orders(f, speed, k_max)
        g = speed[:, None]
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            k_low = np.clip(np.floor(f / g), 1, k_max)
            d_low = np.abs(f - k_low * g)
            d_high = np.abs(f - np.minimum(k_low + 1, k_max) * g)
            rel = np.minimum(d_low, d_high) / f
        rel = np.where(f > 0.0, np.where(np.isinf(rel), np.finfo(float).max, rel), np.inf)
        for i in range(f.shape[0]):
            if not np.any(f[i] > 0.0):
                assert np.isnan(margin[i]) and order[i] == 0 and mode[i] == -1
                continue
            j = int(np.argmin(rel[i]))
            k = min(k_low[i, j] + (d_high[i, j] < d_low[i, j]), k_max)
            assert (margin[i], order[i], mode[i]) == (rel[i, j], k, j), i
        assert np.all(order[3:5] == k_max)


def test_excited_scan_refuses_rows_past_the_classes() -> None:
    """unit: the scan's design rows must lie inside the batch's load classes (the compiled
    loop would read past them): a ValueError naming both lengths."""
    from pipeline.model.kernels import ScanSource, excited_scan

    freq = np.array([[1.0, 2.0, 3.0]])
    with pytest.raises(ValueError, match="runs past the 3 load classes"):
        excited_scan(freq, np.ones((1, 3), dtype=np.int64), 1, 2, 1e-8,
                     np.zeros(3, dtype=np.int64), np.array([1]), freq, np.array([1.0]),
                     np.arange(1, 4), np.array([3]), np.array([1]), 0.1, 1e-9,
                     ScanSource(np.zeros((1, 3, 3), dtype=np.complex128)))
