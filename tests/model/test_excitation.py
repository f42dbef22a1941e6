"""Engine-order force factors F_k (pipeline.model.excitation) and the closed-form
eigenvectors behind them (pipeline.model.kernels.root_projection, against LAPACK's)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.model import make_designs, solve
from pipeline.model.excitation import excited_harmonic, force_factors, mode_groups
from pipeline.model.kernels import root_projections
from pipeline.model.secular import rank_one_eigenvalues

ORDERS = np.arange(1, 41)


def design_factors(designs, method: str = "cyclic", n_sets: int = 3, i: int = 0,
                   orders: np.ndarray = ORDERS):
    """(frequency, harmonic, F) of the modes of sets 1..n_sets of design i."""
    spectra = solve(designs, method=method, load_sets=n_sets)
    x = spectra.design(i)
    keep = np.asarray(x["set"]) <= n_sets if method == "dense" else np.isfinite(
        x["packet_load"]).all(axis=1)
    n, n_p = int(designs.n_blades[i]), int(designs.n_packets[i])
    f = np.asarray(x["frequency"])
    factors = force_factors(f[None], x["packet_load"][None], x["load_class"][None],
                            np.array([n]), np.array([n_p]), orders)[0]
    return f[keep], np.asarray(x["harmonic"])[keep], factors[keep]


def random_designs(rng: np.random.Generator, basis: str, count: int, max_disc: float = 1e4):
    shapes = [(12, 4), (15, 5), (24, 4), (12, 3), (18, 3), (16, 4), (8, 2), (10, 5)]
    pick = [shapes[int(j)] for j in rng.integers(0, len(shapes), count)]
    return make_designs(
        n_blades=[p[0] for p in pick], n_packets=[p[1] for p in pick],
        speed=rng.uniform(0.0, 6.0, count), basis=basis,
        n_modes=5 if basis == "cantilever" else 8,
        disc_stiffness=10 ** rng.uniform(1.0, np.log10(max_disc), count),
        shroud_stiffness=rng.uniform(0.0, 50.0, count),
        shroud_position=rng.uniform(0.5, 1.0, count),
        disc_position=rng.uniform(0.05, 0.5, count),
        thickness_taper=rng.uniform(0.0, 0.5, count), width_taper=rng.uniform(0.0, 0.5, count),
        hub_radius=rng.uniform(0.0, 3.0, count))


@pytest.mark.parametrize("basis", ["cantilever", "enriched"])
def test_orders_excite_only_their_harmonic(basis):
    """exactness: F_k = 0 to rounding for k ≢ ±h (mod n_p) on random designs (the group's
    harmonics when frequencies coincide), and F_k ∈ [0, 1]; k and k + n act alike."""
    rng = np.random.default_rng(11)
    designs = random_designs(rng, basis, 8)
    for i in range(len(designs)):
        n, n_p = int(designs.n_blades[i]), int(designs.n_packets[i])
        orders = np.arange(1, 2 * n + 1)
        f, h, factors = design_factors(designs, i=i, orders=orders)
        assert np.all((factors >= 0.0) & (factors <= 1.0 + 1e-12))
        labels = mode_groups(f[None])[0]
        for r in range(f.size):
            group_h = set(h[labels == labels[r]].tolist())
            foreign = ~np.isin(excited_harmonic(orders, n_p), list(group_h))
            assert np.all(factors[r, foreign] <= 1e-12), (i, r)
        np.testing.assert_allclose(factors[:, :n], factors[:, n:], atol=1e-10)


def test_single_blade_packets_are_fully_excited():
    """exactness: m = 1 (n = n_p): every mode group of harmonic h has F_k = 1 for the
    orders k ≡ ±h (mod n) and 0 for the others."""
    designs = make_designs(n_blades=[7, 8], n_packets=[7, 8], speed=[2.0, 4.0],
                           disc_stiffness=300.0)
    for i in range(2):
        n = int(designs.n_blades[i])
        _, h, factors = design_factors(designs, i=i, orders=np.arange(1, 2 * n + 1))
        match = excited_harmonic(np.arange(1, 2 * n + 1), n)[None, :] == h[:, None]
        np.testing.assert_allclose(factors[match], 1.0, atol=1e-12)
        assert np.all(factors[~match] <= 1e-12)


def test_factors_invariant_under_rotations_in_degenerate_pairs():
    """exactness: F of a degenerate pair does not depend on the basis inside the pair:
    the dense path's standing-wave loads, rotated by random real rotations and by a
    random unitary 2x2 matrix, give the same factors."""
    rng = np.random.default_rng(5)
    designs = make_designs(n_blades=15, n_packets=5, speed=3.0, disc_stiffness=500.0,
                           basis="cantilever", n_modes=5)
    spectra = solve(designs, method="dense", load_sets=1)
    x = spectra.design(0)
    f, loads, cls = x["frequency"][:15], x["packet_load"][:15], x["load_class"][:15]
    base = force_factors(f[None], loads[None], cls[None], np.array([15]), np.array([5]),
                         ORDERS)[0]
    labels = mode_groups(f[None])[0]
    pairs = [np.flatnonzero(labels == g) for g in np.unique(labels)]
    pairs = [p for p in pairs if p.size == 2]
    assert len(pairs) >= 4
    for _ in range(3):
        rotated = loads.copy()
        for p in pairs:
            a = rng.uniform(0, 2 * np.pi)
            u = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            u = u @ np.diag(np.exp(1j * rng.uniform(0, 2 * np.pi, 2)))
            rotated[p] = u.T @ loads[p]
        again = force_factors(f[None], rotated[None], cls[None], np.array([15]),
                              np.array([5]), ORDERS)[0]
        np.testing.assert_allclose(again, base, atol=1e-12)


@pytest.mark.parametrize("basis", ["cantilever", "enriched"])
def test_factors_match_dense_eigenvectors(basis):
    """exactness: the fast path's factors (closed-form eigenvectors of the
    diagonal-plus-rank-one problems, travelling waves) equal those of the literal
    projection onto the dense assembled system's eigenvectors (scipy eigh), on random
    designs. Tolerance 1e-6: the dense eigenvectors themselves are accurate only to
    about u‖K‖/gap, and neighbouring groups here are 1e-7..1e-6 apart relative."""
    rng = np.random.default_rng(2024 if basis == "cantilever" else 7)
    designs = random_designs(rng, basis, 6)
    for i in range(len(designs)):
        f_c, _, fac_c = design_factors(designs, "cyclic", i=i)
        f_d, _, fac_d = design_factors(designs, "dense", i=i)
        np.testing.assert_allclose(f_c, f_d, rtol=1e-9)
        np.testing.assert_allclose(fac_c, fac_d, atol=1e-6)


def test_mode_shape_path_loads_match_fast_path():
    """exactness: the loads from the LAPACK eigenvectors of the mode-shape path give the
    same factors as the closed-form eigenvectors of the eigenvalue path."""
    designs = random_designs(np.random.default_rng(3), "enriched", 3)
    for i in range(3):
        fast = solve(designs, load_sets=2).design(i)
        shapes = solve(designs, load_sets=2, mode_shapes=True).design(i)
        n, n_p = np.array([designs.n_blades[i]]), np.array([designs.n_packets[i]])
        a = force_factors(fast["frequency"][None], fast["packet_load"][None],
                          fast["load_class"][None], n, n_p, ORDERS)[0]
        b = force_factors(shapes["frequency"][None], shapes["packet_load"][None],
                          shapes["load_class"][None], n, n_p, ORDERS)[0]
        ok = np.isfinite(a[:, 0])
        np.testing.assert_allclose(a[ok], b[ok], atol=1e-9)


def test_bloch_singh_forty_blades_in_eight_packets():
    """paper (Bloch & Singh, Steam Turbines, ch. 11): 40 blades in 8 packets of 5. The
    modes of packet harmonic 1 (blade-level nodal diameters 1, 7, 9, 15, 17) respond to
    engine orders 1, 7, 9, 15 and 17 and to no other order up to 20. (Groups that
    coincide across harmonics, the modes pinned at the stiff disc spring, are excluded:
    they belong to every harmonic.)"""
    designs = make_designs(n_blades=40, n_packets=8, speed=3.0)
    f, h, factors = design_factors(designs, orders=np.arange(1, 21))
    labels = mode_groups(f[None])[0]
    pure = np.array([set(h[labels == labels[r]].tolist()) == {1} for r in range(f.size)])
    assert pure.sum() >= 20
    responding = np.array([1, 7, 9, 15, 17]) - 1
    others = np.setdiff1d(np.arange(20), responding)
    assert np.all(factors[pure][:, others] <= 1e-12)
    assert np.all(factors[pure][:, responding].max(axis=0) >= 0.5)
    np.testing.assert_array_equal(np.flatnonzero(excited_harmonic(np.arange(1, 21), 8) == 1),
                                  responding)


HARD = {
    "random": lambda rng, p, d: (rng.normal(size=(p, d)), rng.random((p, d))),
    "tiny weights": lambda rng, p, d: (np.sort(rng.normal(size=(p, d)), axis=1),
                                       rng.random((p, d)) * np.where(np.arange(d) % 3 == 0,
                                                                     1e-20, 1.0)),
    "weights over 28 decades": lambda rng, p, d: (
        np.sort(rng.normal(size=(p, d)), axis=1),
        rng.random((p, d)) * 10 ** rng.uniform(-28, 0, (p, d))),
    "zero weights": lambda rng, p, d: (rng.normal(size=(p, d)),
                                       rng.random((p, d)) * (np.arange(d) % 4 != 1)),
}


def _close(gap):
    def make(rng, p, d):
        poles = np.sort(rng.normal(size=(p, d)), axis=1)
        poles[:, 2] = poles[:, 1] + gap
        poles[:, d - 2] = poles[:, d - 3] + gap * np.abs(poles[:, d - 3])
        return poles, rng.random((p, d))
    return make


for _gap in (1e-8, 1e-10, 1e-13, 0.0):
    HARD[f"poles {_gap:g} apart"] = _close(_gap)


@pytest.mark.parametrize("family", sorted(HARD))
@pytest.mark.parametrize("d", [7, 30])
def test_one_root_vectors_are_accurate(family, d):
    """exactness: the eigenvector of one root at a time (no recomputed weights) has a
    residual within 64 u‖A‖ on the hard families; roots more than 1e-6‖A‖ from every
    other root have LAPACK's eigenvector (``numpy.linalg.eigh`` of the dense matrix) to
    the perturbation bound 2·64 u‖A‖ / gap of two such residuals, and are orthogonal to
    1e-9."""
    rng = np.random.default_rng(d + 100)
    poles, weights = HARD[family](rng, 12, d)
    signs = np.where(rng.random((12, d)) < 0.5, -1.0, 1.0)
    values = rank_one_eigenvalues(poles, weights[:, None])[:, 0]
    eye = np.eye(d)[None] * signs[:, :, None]
    one = root_projections(poles, weights, values, eye, np.tile(np.arange(d), (12, 1)))
    eps = np.finfo(float).eps
    checked = 0
    for p in range(12):
        z = np.sqrt(weights[p]) * signs[p]
        a = np.diag(poles[p]) + np.outer(z, z)
        v = one[p].T  # columns
        scale = np.abs(poles[p]).max() + weights[p].sum()
        residual = np.linalg.norm(a @ v - v * values[p], axis=0).max()
        assert residual <= 64 * eps * scale, (p, residual)
        gaps = np.abs(values[p][:, None] - values[p][None, :]) + np.diag(np.full(d, np.inf))
        gap = gaps.min(axis=1)
        apart = gap > 1e-6 * scale
        _, ref = np.linalg.eigh(a)
        sign = np.sign(np.sum(v * ref, axis=0))
        diff = np.linalg.norm(v - ref * sign, axis=0)
        bound = 2.0 * 64.0 * eps * scale / gap
        assert np.all(diff[apart] <= bound[apart]), (p, (diff[apart] / bound[apart]).max())
        gram = v[:, apart].T @ v[:, apart]
        assert np.abs(gram - np.eye(int(apart.sum()))).max() <= 1e-9
        checked += int(apart.sum())
    assert checked >= 12 * d // 2
