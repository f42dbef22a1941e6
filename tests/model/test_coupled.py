"""The stretch-bending coupled model (eq. 8): Table 1, limits, exactness, convergence.

Tiers as in ``tests/conftest.py``. The oracle here is a small independent finite-element
model of one coupled blade (Hermite-cubic bending, quadratic Lagrange axial elements,
mesh graded toward the root, general eigensolver of the first-order form), written from
the equations in docs/model.md without any code from ``pipeline``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.linalg

from pipeline.errors import DesignError
from pipeline.model.coupled import (
    DEFAULT_N_AXIAL,
    CoupledSpectra,
    axial_modes,
    blade_operators,
    coupled_blade_matrices,
    hermitian_gyroscopic,
    solve_coupled,
)
from pipeline.model.parameters import DesignBatch, make_designs
from pipeline.model.solver import solve

S_TABLE1 = 70.0
TABLE1_INCLUDED = {  # (δ, γ): first frequency, coupling included, printed in Table 1
    (0, 2): "3.62", (0, 10): "4.97", (0, 50): "7.55",
    (1, 2): "4.40", (1, 10): "13.1", (1, 50): "41.4",
    (5, 2): "6.64", (5, 10): "27.3", (5, 50): "74.2",
}
MU_CONVERGED = 40  # cantilever modes (MAX_N_MODES): γ ≤ 10 converged to < 1e-6
N_AXIAL_CONVERGED = 8


def _single(speed: float | list[float], hub: float | list[float], mu: int | list[int],
            **kw: object) -> DesignBatch:
    """Single blades (n = 1, no springs) in the cantilever basis."""
    return make_designs(n_blades=1, n_packets=1, speed=speed, hub_radius=hub,
                        disc_stiffness=0.0, shroud_stiffness=0.0, basis="cantilever",
                        n_modes=mu, **kw)


def _lowest(result: CoupledSpectra, i: int) -> float:
    """Lowest frequency of design i over both sets (Table 1 lists the first mode, whatever
    its character)."""
    d = result.design(i)
    return float(min(d["frequency"][0], d["axial_frequency"][0]))


def _fe_coupled(speed: float, hub: float, slenderness: float, n_el: int = 40) -> float:
    """Oracle: lowest frequency of one uniform coupled blade by finite elements."""
    nodes = np.linspace(0.0, 1.0, n_el + 1) ** 2  # graded: the root boundary layer
    gx, gw = np.polynomial.legendre.leggauss(8)
    nb, na = 2 * (n_el + 1), 2 * n_el + 1
    mb, kb, kg = np.zeros((nb, nb)), np.zeros((nb, nb)), np.zeros((nb, nb))
    ma, ka, mab = np.zeros((na, na)), np.zeros((na, na)), np.zeros((na, nb))
    for e in range(n_el):
        h = nodes[e + 1] - nodes[e]
        r = 0.5 * (gx + 1.0)
        x, w = nodes[e] + h * r, 0.5 * h * gw
        tension = hub * (1 - x) + 0.5 * (1 - x**2)
        hw = np.stack([1 - 3 * r**2 + 2 * r**3, h * (r - 2 * r**2 + r**3), 3 * r**2 - 2 * r**3,
                       h * (r**3 - r**2)], 1)
        dhw = np.stack([6 * r**2 - 6 * r, h * (1 - 4 * r + 3 * r**2), 6 * r - 6 * r**2,
                        h * (3 * r**2 - 2 * r)], 1) / h
        ddhw = np.stack([12 * r - 6, h * (6 * r - 4), 6 - 12 * r, h * (6 * r - 2)], 1) / h**2
        lag = np.stack([2 * (r - 0.5) * (r - 1), -4 * r * (r - 1), 2 * r * (r - 0.5)], 1)
        dlag = np.stack([4 * r - 3, 4 - 8 * r, 4 * r - 1], 1) / h
        bi, ai = np.arange(2 * e, 2 * e + 4), np.arange(2 * e, 2 * e + 3)
        mb[np.ix_(bi, bi)] += (hw * w[:, None]).T @ hw
        kb[np.ix_(bi, bi)] += (ddhw * w[:, None]).T @ ddhw
        kg[np.ix_(bi, bi)] += (dhw * (w * tension)[:, None]).T @ dhw
        ma[np.ix_(ai, ai)] += (lag * w[:, None]).T @ lag
        ka[np.ix_(ai, ai)] += (dlag * w[:, None]).T @ dlag
        mab[np.ix_(ai, bi)] += (lag * w[:, None]).T @ hw
    fb, fa = np.arange(2, nb), np.arange(1, na)  # clamped root: w = w' = 0, s = 0
    mb, kb, kg = (a[np.ix_(fb, fb)] for a in (mb, kb, kg))
    ma, ka, mab = ma[np.ix_(fa, fa)], ka[np.ix_(fa, fa)], mab[np.ix_(fa, fb)]
    a_n, n = ma.shape[0], ma.shape[0] + mb.shape[0]
    mass = scipy.linalg.block_diag(ma, mb)
    stiff = scipy.linalg.block_diag(slenderness**2 * ka - speed**2 * ma,
                                    kb + speed**2 * (kg - mb))
    gyro = np.zeros((n, n))
    gyro[:a_n, a_n:] = -2 * speed * mab
    gyro[a_n:, :a_n] = 2 * speed * mab.T
    lam = scipy.linalg.eigvals(np.block([[-gyro, -stiff], [np.eye(n), np.zeros((n, n))]]),
                               scipy.linalg.block_diag(mass, np.eye(n)))
    return float(np.min(lam.imag[lam.imag > 0]))


def _round(value: float, printed: str) -> str:
    return f"{value:.{len(printed.split('.')[1])}f}"


@pytest.mark.parametrize("delta,gamma", [(d, g) for d in (0, 1, 5) for g in (2, 10)
                                         if (d, g) != (1, 10)])
def test_table1_coupled_low_speed(delta: int, gamma: int) -> None:
    """paper: Table 1 "coupling included" (S = 70) at the printed digits for γ = 2, 10,
    with a converged basis (μ = 40 cantilever modes, μ₁ = 8 axial modes)."""
    s = solve_coupled(_single(gamma, delta, MU_CONVERGED), S_TABLE1, n_axial=N_AXIAL_CONVERGED)
    printed = TABLE1_INCLUDED[(delta, gamma)]
    assert _round(_lowest(s, 0), printed) == printed


def test_table1_delta1_gamma10_rounding_edge() -> None:
    """paper + oracle: δ = 1, γ = 10. The converged value 13.0482 (Ritz μ = 40 and the FE
    oracle agree to 1e-5) rounds to 13.0, 0.0018 (0.014 %) below the interval [13.05,
    13.15) of the printed 13.1. The printed digit is that of a ≈10-mode bending basis
    with one axial mode (13.0504); docs/model.md's "reproduced by a converged model" holds only
    to this edge."""
    s = solve_coupled(_single(10.0, 1.0, [10, MU_CONVERGED]), S_TABLE1,
                      n_axial=N_AXIAL_CONVERGED)
    converged = _lowest(s, 1)
    assert converged == pytest.approx(_fe_coupled(10.0, 1.0, S_TABLE1), rel=1e-5)
    assert _round(converged, "13.1") == "13.0"
    assert 0.0 < 13.05 - converged < 0.002
    small = solve_coupled(_single(10.0, 1.0, 10), S_TABLE1, n_axial=1)
    assert _round(_lowest(small, 0), "13.1") == "13.1"


@pytest.mark.parametrize("delta,low,high", [(0, 0.025, 0.035), (1, 0.001, 0.01),
                                            (5, 0.001, 0.01)])
def test_table1_coupled_high_speed_not_converged(delta: int, low: float, high: float) -> None:
    """paper + oracle: γ = 50. docs/model.md: the printed values are not converged. The
    converged value (FE oracle; Ritz μ = 40 is an upper bound within 2e-4 of it) is LOWER
    than printed by ≈ 2.9 % at δ = 0 (7.334 vs 7.55) and by a few tenths of a percent at
    δ = 1 (41.227 vs 41.4, 0.42 %) and δ = 5 (74.008 vs 74.2, 0.26 %). So this test
    checks the converged value, not the printed digits."""
    printed = float(TABLE1_INCLUDED[(delta, 50)])
    oracle = _fe_coupled(50.0, float(delta), S_TABLE1)
    s = solve_coupled(_single(50.0, delta, MU_CONVERGED), S_TABLE1, n_axial=N_AXIAL_CONVERGED)
    ritz = _lowest(s, 0)
    assert oracle <= ritz * (1 + 1e-9)  # Ritz frequencies are upper bounds (Duffin 1960)
    assert ritz == pytest.approx(oracle, rel=2e-4)
    drop = (printed - oracle) / printed
    assert low < drop < high


def test_table1_delta5_gamma50_lowest_mode_is_axial() -> None:
    """property: at δ = 5, γ = 50 the uncoupled rod (≈ 97.9) lies below the uncoupled
    bending mode (135.5); the coupling repels them to 74.0 and 178.6, and the lowest mode,
    Table 1's 74.2, carries most of its kinetic energy in stretching (axial set)."""
    s = solve_coupled(_single(50.0, 5.0, 20), S_TABLE1, n_axial=N_AXIAL_CONVERGED)
    d = s.design(0)
    assert d["axial_frequency"][0] < d["frequency"][0]
    assert d["axial_kinetic_fraction"][0] > 0.7
    assert not s.ambiguous[0]


def test_convergence_table_gamma50() -> None:
    """property: convergence in bending modes μ and axial modes μ₁ at γ = 50, S = 70
    (the table itself: ``python benchmarks/convergence_coupled.py``). Frequencies never
    increase when either basis grows
    (nested bases, Ritz upper bounds); μ₁ = 6 → 16 changes < 1e-7 (relative); the bending
    basis converges slowly (μ = 30 → 40 still changes 3e-4 at δ = 0)."""
    mus = [5, 10, 15, 20, 25, 30, 35, 40]
    nas = [1, 2, 3, 4, 6, 8, 12, 16]
    for delta in (0.0, 1.0, 5.0):
        designs = _single(50.0, delta, mus)
        table = np.array([[_lowest(s, i) for i in range(len(mus))]
                          for s in (solve_coupled(designs, S_TABLE1, n_axial=na)
                                    for na in nas)])
        assert np.all(np.diff(table, axis=0) <= 1e-9 * table[1:])
        assert np.all(np.diff(table, axis=1) <= 1e-9 * table[:, 1:])
        i6 = nas.index(DEFAULT_N_AXIAL)
        assert np.all(np.abs(table[i6] - table[-1]) < 1e-7 * table[-1])


def test_convergence_in_axial_modes_multi_packet() -> None:
    """property: a 48-blade ring (enriched μ = 7, β_D = 2e6, γ = 10, S = 70): every entry
    of the whole sorted spectrum decreases as μ₁ grows (nested axial bases, Ritz upper
    bounds), and at the default μ₁ = 6 the lowest three bending sets are within 5e-6 of
    μ₁ = 16 (higher sets converge more slowly: docs/coupled.md)."""
    designs = make_designs(n_blades=48, n_packets=8, speed=10.0, hub_radius=2.0,
                           thickness_taper=0.3, width_taper=0.3, n_modes=7)
    runs = {na: solve_coupled(designs, S_TABLE1, n_axial=na) for na in (2, 4, 6, 8, 16)}
    keep = 48 * (7 + 2)
    spectra = [np.sort(np.concatenate([r.bending.frequency, r.axial_frequency]))[:keep]
               for r in runs.values()]
    for coarse, fine in itertools.pairwise(spectra):
        assert np.all(fine <= coarse * (1 + 1e-10))
    low = runs[DEFAULT_N_AXIAL].bending.set <= 3
    rel = runs[DEFAULT_N_AXIAL].bending.frequency / runs[16].bending.frequency - 1
    assert np.all(rel[low] >= -1e-12) and np.max(rel[low]) < 5e-6


def test_uncoupled_limit_large_slenderness() -> None:
    """analytic: S → ∞ recovers pipeline.model.solve (frequencies, harmonics, sets)
    on multi-packet designs; the coupling correction decays like S⁻²."""
    designs = make_designs(n_blades=[12, 8, 1], n_packets=[3, 2, 1], speed=[6.0, 10.0, 8.0],
                           hub_radius=[1.0, 3.0, 0.5], thickness_taper=[0.3, 0.0, 0.5],
                           width_taper=[0.2, 0.5, 0.0], basis=["enriched", "cantilever",
                                                               "cantilever"],
                           n_modes=[5, 4, 6])
    ref = solve(designs)
    errors = []
    for s_ratio in (1e4, 1e5):
        c = solve_coupled(designs, s_ratio, n_axial=4)
        np.testing.assert_array_equal(c.bending.harmonic, ref.harmonic)
        np.testing.assert_array_equal(c.bending.set, ref.set)
        errors.append(np.max(np.abs(c.bending.frequency / ref.frequency - 1)))
    assert errors[1] < 1e-8
    assert 50 < errors[0] / errors[1] < 200  # ∝ S⁻²


def test_zero_speed_decouples() -> None:
    """analytic: γ = 0 has no Coriolis term: bending frequencies equal the uncoupled model
    (multi-packet, springs on), axial ones are the rod's (2i−1)π/2·S for a uniform blade
    (n-fold, one per blade), and every mode is purely axial or purely bending."""
    designs = make_designs(n_blades=[16, 6], n_packets=[4, 6], speed=0.0, hub_radius=2.0,
                           basis=["enriched", "cantilever"], n_modes=[6, 5])
    slender = np.array([70.0, 23.0])
    c = solve_coupled(designs, slender, n_axial=4)
    ref = solve(designs)
    # 1e-11: the uncoupled eigvalsh of ω² loses ~eps·β_D/ω² (the SVD here does not)
    np.testing.assert_allclose(c.bending.frequency, ref.frequency, rtol=1e-10)
    np.testing.assert_array_equal(c.bending.harmonic, ref.harmonic)
    np.testing.assert_allclose(c.bending_kinetic_fraction, 1.0, atol=1e-12)
    np.testing.assert_allclose(c.axial_kinetic_fraction, 1.0, atol=1e-12)
    for i, n in enumerate(designs.n_blades):
        rod = (2 * np.arange(1, 5) - 1) * np.pi / 2 * slender[i]
        np.testing.assert_allclose(c.design(i)["axial_frequency"], np.repeat(rod, n),
                                   rtol=1e-12)
        assert np.array_equal(c.design(i)["axial_set"], np.repeat(np.arange(1, 5), n))


def _random_designs(count: int, seed: int, fast: int = 0) -> tuple[DesignBatch, np.ndarray]:
    """Random small designs and slenderness ratios; the first ``fast`` spin at γ = 25."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(0, 30, count)
    speed[:fast] = 25.0
    n = rng.choice([1, 2, 3, 4, 6, 8, 9, 12], count)
    n_p = np.array([rng.choice([k for k in range(1, v + 1) if v % k == 0]) for v in n])
    basis = rng.choice(["cantilever", "enriched"], count)
    designs = make_designs(
        n_blades=n, n_packets=n_p, speed=speed,
        hub_radius=rng.uniform(0, 5, count), thickness_taper=rng.uniform(0, 0.7, count),
        width_taper=rng.uniform(0, 0.7, count), disc_stiffness=10 ** rng.uniform(1, 6.5, count),
        shroud_stiffness=rng.uniform(0, 30, count), disc_position=rng.uniform(0.05, 1, count),
        shroud_position=rng.uniform(0.3, 1, count), basis=basis,
        n_modes=rng.integers(3, 6, count))
    return designs, rng.uniform(8, 100, count)


@pytest.mark.parametrize("seed", [0, 1])
def test_cyclic_equals_dense(seed: int) -> None:
    """exactness: the cyclic SVD form equals the dense Hermitian 2N form of the assembled
    coupled ring, for random small multi-packet designs (taper, springs, both bases, odd
    and even n_p, unstable ones included): frequencies, growth rates, labels, classes."""
    designs, slender = _random_designs(14, seed, fast=2)
    slender[:2] = [9.0, 6.0]  # γ = 25 > (π/2)S: axial divergence, K indefinite
    cyc = solve_coupled(designs, slender, n_axial=3)
    den = solve_coupled(designs, slender, n_axial=3, method="dense")
    np.testing.assert_array_equal(cyc.stable, den.stable)
    assert not np.all(cyc.stable)
    for field in ("frequency", "harmonic", "set"):
        a, b = getattr(cyc.bending, field), getattr(den.bending, field)
        if field == "frequency":
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-9)
        else:
            np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(cyc.axial_frequency, den.axial_frequency, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(cyc.bending_growth_rate, den.bending_growth_rate, atol=1e-7)
    np.testing.assert_allclose(cyc.axial_growth_rate, den.axial_growth_rate, atol=1e-7)
    stable = np.repeat(cyc.stable, np.diff(cyc.bending.offsets))
    np.testing.assert_allclose(cyc.bending_kinetic_fraction[stable],
                               den.bending_kinetic_fraction[stable], atol=1e-6)


def test_bending_set_sizes_and_labels() -> None:
    """property: each design has exactly nμ bending and nμ₁ axial frequencies, ascending,
    sets 1..μ of n entries each, harmonics in 0..⌊n_p/2⌋."""
    designs, slender = _random_designs(20, 2)
    c = solve_coupled(designs, slender, n_axial=2)
    for i in range(len(designs)):
        d = c.design(i)
        n, mu, n_p = (int(designs.n_blades[i]), int(designs.n_modes[i]),
                      int(designs.n_packets[i]))
        assert d["frequency"].shape == (n * mu,)
        assert d["axial_frequency"].shape == (n * 2,)
        assert np.all(np.diff(d["frequency"]) >= 0)
        assert np.all(np.diff(d["axial_frequency"]) >= 0)
        assert np.array_equal(np.bincount(d["set"])[1:], np.full(mu, n))
        assert d["harmonic"].min() >= 0 and d["harmonic"].max() <= n_p // 2
    assert c.bending.stable is not None and np.array_equal(c.bending.stable, c.stable)


def test_divergent_design_reported_unstable() -> None:
    """property: γ = 50 > (π/2)·S for S = 20 makes the axial stiffness S²K^S − γ²M^11
    indefinite with one negative eigenvalue per blade; for one blade (odd count,
    Thomson-Tait) the system must diverge: stable=False, a real λ reported as a negative
    frequency with equal growth rate, never as |λ|. The same blade at S = 70 is stable."""
    designs = _single([50.0, 50.0], 1.0, 8)
    c = solve_coupled(designs, [20.0, 70.0], n_axial=3)
    assert c.stable.tolist() == [False, True]
    bad = c.design(0)
    assert bad["axial_frequency"][0] < 0
    assert bad["axial_growth_rate"][0] == pytest.approx(-bad["axial_frequency"][0])
    # the general eigensolver of the first-order form agrees
    m, g, k = blade_operators(
        coupled_blade_matrices("cantilever", 8, 3, [0.0], [0.0], [0.1], [1.0]),
        np.array([50.0]), np.array([1.0]), np.array([20.0]))
    n = m.shape[-1]
    lam = scipy.linalg.eigvals(np.block([[-g[0], -k[0]], [np.eye(n), np.zeros((n, n))]]),
                               scipy.linalg.block_diag(m[0], np.eye(n)))
    assert np.max(lam.real) == pytest.approx(bad["axial_growth_rate"][0], rel=1e-8)
    good = c.design(1)
    assert np.all(good["growth_rate"] == 0) and np.all(good["axial_growth_rate"] == 0)


def test_hermitian_form_matches_general_eigensolver() -> None:
    """exactness: for random SPD M, K and skew G, the Hermitian i·W eigenvalues equal the
    imaginary parts of a general eigensolve of the first-order form, ± paired."""
    rng = np.random.default_rng(5)
    n = 9
    a, b, c = (rng.standard_normal((n, n)) for _ in range(3))
    mass, stiff = a @ a.T + n * np.eye(n), b @ b.T + n * np.eye(n)
    gyro = 3.0 * (c - c.T)
    freq, _ = hermitian_gyroscopic(mass[None], gyro[None], stiff[None])
    lam = scipy.linalg.eigvals(np.block([[-gyro, -stiff], [np.eye(n), np.zeros((n, n))]]),
                               scipy.linalg.block_diag(mass, np.eye(n)))
    assert np.max(np.abs(lam.real)) < 1e-10 * np.max(np.abs(lam))
    np.testing.assert_allclose(freq[0], np.sort(lam.imag[lam.imag > 0]), rtol=1e-10)


def test_axial_matrices_analytic_and_quadrature() -> None:
    """analytic: uniform rod M^11 = ½I, K^S = diag(((2i−1)π/2)²)/2 and ψ(0) = 0, ψ'(1) = 0;
    doubling the quadrature order changes no coupled matrix beyond rounding."""
    psi, dpsi = axial_modes(np.array([0.0, 1.0]), 5)
    np.testing.assert_allclose(psi[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(dpsi[1], 0.0, atol=1e-13)
    mats = coupled_blade_matrices("cantilever", 6, 5, [0.0], [0.0], [0.1], [1.0])
    k = (2 * np.arange(1, 6) - 1) * np.pi / 2
    np.testing.assert_allclose(mats.axial_mass[0], 0.5 * np.eye(5), atol=1e-14)
    np.testing.assert_allclose(mats.axial_stiffness[0], np.diag(k**2 / 2), atol=1e-12)
    for basis in ("cantilever", "enriched"):
        args = (basis, 8, 10, [0.4], [0.6], [0.15], [0.8])
        lo, hi = coupled_blade_matrices(*args), coupled_blade_matrices(*args,
                                                                       quadrature_order=160)
        for name in ("axial_mass", "axial_stiffness", "coupling"):
            np.testing.assert_allclose(getattr(lo, name), getattr(hi, name), atol=1e-12)


def test_operators_structure() -> None:
    """property: M, K symmetric, G skew; G carries −2γM^12 in the axial rows (eq. 8)."""
    mats = coupled_blade_matrices("enriched", 6, 3, [0.3], [0.2], [0.1], [0.9], [4.0], [1.5])
    m, g, k = blade_operators(mats, np.array([4.0]), np.array([1.5]), np.array([50.0]))
    np.testing.assert_allclose(m, np.swapaxes(m, 1, 2), atol=1e-15)
    np.testing.assert_allclose(k, np.swapaxes(k, 1, 2), atol=1e-12)
    np.testing.assert_allclose(g, -np.swapaxes(g, 1, 2), atol=0)
    np.testing.assert_allclose(g[0, :3, 3:], -8.0 * mats.coupling[0])


@pytest.mark.parametrize("value", [0.0, -1.0, np.nan, np.inf])
def test_slenderness_validated(value: float) -> None:
    """property: slenderness must be finite and > 0; errors name the field and row."""
    designs = _single([2.0, 2.0], 0.0, 5)
    with pytest.raises(DesignError, match="slenderness") as err:
        solve_coupled(designs, [70.0, value])
    assert err.value.row == 1


def test_bad_arguments() -> None:
    """property: n_axial, method and the slenderness length are checked."""
    designs = _single([2.0, 2.0], 0.0, 5)
    with pytest.raises(DesignError, match="n_axial"):
        solve_coupled(designs, 70.0, n_axial=0)
    with pytest.raises(DesignError, match="slenderness"):
        solve_coupled(designs, [70.0, 70.0, 70.0])
    with pytest.raises(ValueError, match="method"):
        solve_coupled(designs, 70.0, method="eig")


@pytest.mark.parametrize("delta", [0.0, 1.0, 5.0])
@pytest.mark.parametrize("speed,bound", [(50.0, 1e-6), (49.75, 1e-5)])
def test_table1_coupled_high_speed_default_basis(delta: float, speed: float,
                                                 bound: float) -> None:
    """oracle: γ = 50, S = 70 with the default bending basis (enriched, μ = 9) and the
    default μ₁ = 6: within 1e-6 of the coupled FE oracle (120 graded elements; measured
    3.9e-8 .. 8.6e-8) and above it, where 40 cantilever modes are 2e-4 off and the former
    default basis needed μ = 20. At γ = 49.75 the bending functions come from the blade
    at γ_ref = 50 (:func:`pipeline.model.basis.reference_speed`): within 1e-5 (measured
    5.8e-8 .. 1.8e-6)."""
    oracle = _fe_coupled(speed, delta, S_TABLE1, n_el=120)
    designs = make_designs(n_blades=1, n_packets=1, speed=speed, hub_radius=delta,
                           disc_stiffness=0.0, shroud_stiffness=0.0)
    ritz = _lowest(solve_coupled(designs, S_TABLE1), 0)
    assert oracle <= ritz * (1 + 1e-9)
    assert ritz / oracle - 1 < bound
