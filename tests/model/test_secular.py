"""The diagonal-plus-rank-one eigensolver and the path-mode reduction that feeds it.

Tiers: analytic (closed forms), exactness (against LAPACK on the same matrices, and the
reduction against the harmonic matrices it replaces), properties (interlacing, trace).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.model.assembly import (
    harmonic_real,
    packet_modes,
    packet_stiffness,
    path_modes,
    whiten,
)
from pipeline.model.bending import design_blade_matrices, harmonic_values
from pipeline.model.parameters import make_designs
from pipeline.model.secular import rank_one_eigenvalues

EPS = float(np.finfo(float).eps)
#: Units of roundoff times ‖diag(δ) + zzᵀ‖ allowed between this solver and LAPACK (both
#: are backward stable; each is within a few units of the exact eigenvalues).
UNITS = 32.0


def _dense(poles: np.ndarray, weights: np.ndarray) -> np.ndarray:
    z = np.sqrt(weights)
    a = z[:, :, None] * z[:, None, :]
    i = np.arange(poles.shape[1])
    a[:, i, i] += poles
    return np.linalg.eigvalsh(a)


def _assert_matches_lapack(poles: np.ndarray, weights: np.ndarray) -> None:
    got = rank_one_eigenvalues(poles, weights)
    ref = _dense(poles, weights)
    norm = np.abs(poles).max(axis=1) + weights.sum(axis=1)
    units = np.abs(got - ref) / (EPS * norm[:, None])
    assert np.all(units <= UNITS), float(units.max())


def test_two_by_two_closed_form() -> None:
    """analytic: diag(a, b) + zzᵀ has the eigenvalues of its 2×2 matrix in closed form."""
    a, b, z1, z2 = 1.0, 3.0, 0.7, 1.3
    m = np.array([[a + z1 * z1, z1 * z2], [z1 * z2, b + z2 * z2]])
    tr, det = np.trace(m), np.linalg.det(m)
    disc = np.sqrt(tr * tr / 4 - det)
    got = rank_one_eigenvalues(np.array([[b, a]]), np.array([[z2 * z2, z1 * z1]]))
    np.testing.assert_allclose(got[0], [tr / 2 - disc, tr / 2 + disc], rtol=1e-15)


def test_equal_poles_and_zero_weights_deflate() -> None:
    """analytic: a pole of zero weight is an eigenvalue; equal poles keep one copy, and the
    uniform case δ I + zzᵀ has δ (d−1 times) and δ + ‖z‖²."""
    d = 7
    got = rank_one_eigenvalues(np.full((1, d), 2.0), np.full((1, d), 0.5))
    np.testing.assert_allclose(got[0], [2.0] * (d - 1) + [2.0 + 0.5 * d], rtol=1e-15)
    got = rank_one_eigenvalues(np.array([[4.0, 1.0, 2.0]]), np.array([[0.0, 0.0, 0.0]]))
    np.testing.assert_array_equal(got[0], [1.0, 2.0, 4.0])


def test_empty_and_shape_errors() -> None:
    """contract: (0, d) and (P, 0) stacks are fine; mismatched shapes raise."""
    assert rank_one_eigenvalues(np.empty((0, 5)), np.empty((0, 5))).shape == (0, 5)
    assert rank_one_eigenvalues(np.empty((3, 0)), np.empty((3, 0))).shape == (3, 0)
    with pytest.raises(ValueError, match="same P and d"):
        rank_one_eigenvalues(np.zeros((2, 3)), np.zeros((2, 4)))


@pytest.mark.parametrize("kind", ["random", "clustered", "coincident", "zeros", "wild",
                                  "stiff", "tiny-weights"])
def test_matches_lapack_on_hard_families(kind: str) -> None:
    """exactness: within 32 u‖A‖ of LAPACK syevd on the same matrices, for families that
    stress the root finder: poles closer than roundoff, exactly equal poles, zero and
    tiny weights, weights spanning 28 decades, and weights 1e7 times the pole spacing."""
    rng = np.random.default_rng(7)
    p, d = 400, 30
    poles = rng.standard_normal((p, d))
    weights = rng.random((p, d))
    if kind == "clustered":
        poles = 5.0 + 1e-8 * poles
        weights *= 1e-9
    elif kind == "coincident":
        poles = np.sort(poles, axis=1)
        poles[:, 5] = poles[:, 4]
        poles[:, 10] = poles[:, 9] + 1e-14
    elif kind == "zeros":
        weights[:, ::3] = 0.0
    elif kind == "wild":
        weights *= 10.0 ** rng.uniform(-20, 8, (p, d))
        poles *= 10.0 ** rng.uniform(-3, 3, (p, 1))
    elif kind == "stiff":
        poles = np.tile(np.arange(d, dtype=float), (p, 1))
        weights *= 1e7
    elif kind == "tiny-weights":
        weights = 10.0 ** rng.uniform(-30, -10, (p, d))
    _assert_matches_lapack(poles, weights)


@pytest.mark.parametrize("kind", ["random", "coincident", "zeros", "wild", "tiny-weights"])
def test_lowest_count_equals_the_full_solve(kind: str) -> None:
    """exactness: the lowest ``count`` eigenvalues are bit for bit the first ``count`` of
    the full solve (each root is computed as among all of them; deflated poles anywhere),
    for every count 0..d+2 and for problems sharing their poles."""
    rng = np.random.default_rng(11)
    p, h, d = 60, 2, 18
    poles = rng.standard_normal((p, d))
    weights = rng.random((p, h, d))
    if kind == "coincident":
        poles = np.sort(poles, axis=1)
        poles[:, 5] = poles[:, 4]
    elif kind == "zeros":
        weights[:, :, ::3] = 0.0  # deflated poles among the lowest and the highest
    elif kind == "wild":
        weights *= 10.0 ** rng.uniform(-20, 8, (p, h, d))
    elif kind == "tiny-weights":
        weights = 10.0 ** rng.uniform(-30, -10, (p, h, d))
    full = rank_one_eigenvalues(poles, weights)
    for count in range(d + 3):
        got = rank_one_eigenvalues(poles, weights, count)
        assert got.shape == (p, h, min(count, d))
        np.testing.assert_array_equal(got, full[:, :, :count])
    np.testing.assert_array_equal(rank_one_eigenvalues(poles, weights[:, 0], 4),
                                  full[:, 0, :4])
    with pytest.raises(ValueError, match="count must be >= 0"):
        rank_one_eigenvalues(poles, weights, -1)


@settings(max_examples=60, deadline=None)
@given(d=st.integers(1, 40), seed=st.integers(0, 2**32 - 1),
       spread=st.floats(-4, 4), heavy=st.floats(-6, 8))
def test_matches_lapack_random_sizes(d: int, seed: int, spread: float, heavy: float) -> None:
    """exactness: random sizes, pole spreads and weight scales, within 32 u‖A‖ of LAPACK."""
    rng = np.random.default_rng(seed)
    poles = rng.standard_normal((20, d)) * 10.0 ** spread
    weights = rng.random((20, d)) * 10.0 ** heavy
    _assert_matches_lapack(poles, weights)


@pytest.mark.parametrize("deflate", [False, True])
def test_problems_sharing_poles(deflate: bool) -> None:
    """exactness: H weight vectors sharing each row of poles (the harmonics of a design)
    give, within 32 u‖A‖, LAPACK's eigenvalues of every diag(δ) + z_h z_hᵀ; with zero
    weights in some problems only (each problem deflates on its own)."""
    rng = np.random.default_rng(5)
    p, h, d = 80, 3, 24
    poles = rng.standard_normal((p, d)) * 50.0
    weights = rng.random((p, h, d)) * 10.0 ** rng.uniform(-2, 5, (p, h, 1))
    if deflate:
        weights[::2, 1, ::4] = 0.0  # every other row: one harmonic loses some weights
    got = rank_one_eigenvalues(poles, weights)
    assert got.shape == (p, h, d)
    flat_poles = np.repeat(poles, h, axis=0)
    flat_weights = weights.reshape(-1, d)
    ref = _dense(flat_poles, flat_weights).reshape(p, h, d)
    norm = np.abs(poles).max(axis=1)[:, None] + weights.sum(axis=2)
    assert np.all(np.abs(got - ref) <= UNITS * EPS * norm[:, :, None])


def test_interlacing_and_trace() -> None:
    """property: λ_k ∈ [δ_k, δ_{k+1}], λ_d ≤ δ_d + ‖z‖², and Σλ = Σδ + ‖z‖²."""
    rng = np.random.default_rng(3)
    poles = np.sort(rng.standard_normal((200, 12)), axis=1)
    weights = rng.random((200, 12))
    lam = rank_one_eigenvalues(poles, weights)
    scale = np.abs(poles).max(axis=1, keepdims=True) + weights.sum(axis=1, keepdims=True)
    slack = 8 * EPS * scale
    assert np.all(lam >= poles - slack)
    assert np.all(lam[:, :-1] <= poles[:, 1:] + slack)
    assert np.all(lam[:, -1] <= poles[:, -1] + weights.sum(axis=1) + slack[:, 0])
    np.testing.assert_allclose(lam.sum(axis=1), poles.sum(axis=1) + weights.sum(axis=1),
                               rtol=1e-12)


def test_result_does_not_depend_on_the_batch() -> None:
    """exactness: each problem's eigenvalues are the same, bit for bit, solved alone, in
    any batch, in any position, and as one of H problems sharing its poles (a design's
    spectrum must not depend on the designs it is solved with: resumed runs rely on it)."""
    rng = np.random.default_rng(11)
    poles = rng.standard_normal((60, 25)) * 100
    weights = rng.random((60, 25)) * 10.0 ** rng.uniform(-3, 6, (60, 25))
    ref = rank_one_eigenvalues(poles, weights)
    for i in (0, 17, 59):
        np.testing.assert_array_equal(rank_one_eigenvalues(poles[i:i + 1], weights[i:i + 1])[0],
                                      ref[i])
    flip = rank_one_eigenvalues(poles[::-1], weights[::-1])[::-1]
    np.testing.assert_array_equal(flip, ref)
    shared = rank_one_eigenvalues(poles[:20], weights.reshape(20, 3, 25))
    np.testing.assert_array_equal(shared.reshape(60, 25)[::3], rank_one_eigenvalues(
        poles[:20], weights.reshape(20, 3, 25)[:, 0]))


@pytest.mark.parametrize("m", [1, 2, 3, 5, 6])
def test_path_modes_diagonalise_the_packet_path(m: int) -> None:
    """analytic: σ_j and q_j(0)² are the eigenvalues and end components of the path
    Laplacian of m blades."""
    lap = np.diag(np.r_[1.0, 2.0 * np.ones(m - 2), 1.0]) if m > 1 else np.zeros((1, 1))
    lap -= np.diag(np.ones(m - 1), 1) + np.diag(np.ones(m - 1), -1)
    sigma, end = path_modes(m)
    j = np.arange(m)
    q = np.cos(np.pi * j[None, :] * (np.arange(m)[:, None] + 0.5) / m)
    q /= np.linalg.norm(q, axis=0)
    np.testing.assert_allclose(lap @ q, q * sigma, atol=1e-13)
    np.testing.assert_allclose(q[0] ** 2, end, atol=1e-14)
    np.testing.assert_allclose(q[-1], (-1.0) ** j * q[0], atol=1e-14)


@pytest.mark.parametrize(("n_blades", "n_packets", "basis"),
                         [(48, 8, "cantilever"), (21, 7, "enriched"), (12, 1, "cantilever"),
                          (10, 2, "enriched"), (36, 6, "enriched")])
def test_harmonic_values_equal_harmonic_matrices(n_blades: int, n_packets: int,
                                                 basis: str) -> None:
    """exactness: the path-mode reduction (blocks B_j + rank one, deflated halves at
    h = 0, n_p/2) has the eigenvalues of the real harmonic matrices R_h it replaces."""
    rng = np.random.default_rng(n_blades)
    b = 6
    designs = make_designs(
        n_blades=n_blades, n_packets=n_packets, basis=basis, speed=rng.uniform(0, 10, b),
        hub_radius=rng.uniform(0, 5, b), thickness_taper=rng.uniform(0, 0.7, b),
        disc_stiffness=np.array([0.0, 1e-2, 3.0, 2e6, 1e7, 50.0]),
        shroud_stiffness=np.array([10.0, 0.0, 1e4, 0.5, 30.0, 0.0]),
        disc_position=rng.uniform(0.05, 1, b), shroud_position=rng.uniform(0.05, 1, b))
    (_, blade), = design_blade_matrices(designs).values()
    system = whiten(blade, designs.speed, designs.hub_radius, designs.disc_stiffness,
                    designs.shroud_stiffness)
    m = n_blades // n_packets
    harmonics = np.arange(n_packets // 2 + 1)
    owner = np.repeat(np.arange(b), harmonics.size)
    h = np.tile(harmonics, b)
    got = harmonic_values(system, m, owner, h, np.full(owner.shape, n_packets))
    r = harmonic_real(packet_stiffness(system, m), system.disc, owner,
                      2 * np.pi * h / n_packets)
    ref = np.linalg.eigvalsh(r)
    norm = np.abs(ref).max(axis=1, keepdims=True)
    assert np.all(np.abs(got - ref) <= 64 * EPS * norm)


def test_standing_harmonics_keep_the_block_eigenvalues() -> None:
    """exactness: at h = 0 the even path modes (mirror-symmetric) do not feel the disc
    spring to the next packet, at h = n_p/2 the odd ones: the eigenvalues of those blocks
    B_j are eigenvalues of R_0 and R_{n_p/2}, and the weights are non-negative."""
    designs = make_designs(n_blades=48, n_packets=8, basis="cantilever")
    (_, blade), = design_blade_matrices(designs).values()
    system = whiten(blade, designs.speed, designs.hub_radius, designs.disc_stiffness,
                    designs.shroud_stiffness)
    theta, weight = packet_modes(system, 6)
    assert theta.shape == weight.shape == (1, 6, designs.n_modes[0])
    assert np.all(weight >= 0)
    k0 = packet_stiffness(system, 6)
    for angle, blocks in ((0.0, theta[0, ::2]), (np.pi, theta[0, 1::2])):
        r = np.linalg.eigvalsh(harmonic_real(k0, system.disc, np.array([0]),
                                             np.array([angle])))[0]
        for value in blocks.ravel():
            assert np.min(np.abs(r - value)) <= 64 * EPS * np.abs(r).max()
        # and the other parity does feel it: its block values are not all eigenvalues
        other = theta[0, 1::2] if angle == 0.0 else theta[0, ::2]
        assert max(np.min(np.abs(r - v)) for v in other.ravel()) > 1e-6 * np.abs(r).max()


def test_extreme_scales_and_non_finite_input() -> None:
    """analytic: deflation does not overflow or underflow at extreme scales (0 + zzᵀ with
    z_i² = 1e200 has the eigenvalues 0 and 2e200; a lone pole gets its weight); NaN or
    inf in a problem gives NaN eigenvalues, the other problems of the batch unaffected."""
    np.testing.assert_allclose(rank_one_eigenvalues(np.zeros((1, 2)), np.full((1, 2), 1e200))[0],
                               [0.0, 2e200], rtol=UNITS * EPS, atol=0)
    np.testing.assert_allclose(rank_one_eigenvalues(np.zeros((1, 2)), np.full((1, 2), 1e-200))[0],
                               [0.0, 2e-200], rtol=UNITS * EPS, atol=0)
    np.testing.assert_allclose(rank_one_eigenvalues(np.array([[1e-3]]), np.array([[1e300]]))[0],
                               [1e300], rtol=UNITS * EPS)
    poles = np.array([[0.0, 1.0], [0.0, 1.0], [np.inf, 1.0], [0.0, 1.0]])
    weights = np.array([[np.nan, 1.0], [0.5, np.inf], [0.5, 1.0], [0.5, 1.0]])
    got = rank_one_eigenvalues(poles, weights)
    assert np.all(np.isnan(got[:3]))
    np.testing.assert_allclose(got[3], _dense(poles[3:], weights[3:])[0], rtol=1e-14)
