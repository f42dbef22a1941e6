"""Self-tests of the independent finite-element oracle ``tests/oracle/fem.py``.

These tests check the oracle only (it shares no code with ``pipeline/``). Each test names its
tier in its docstring:

* analytic -- closed-form or classical values (cantilever eigenvalues, the tension integral);
* published -- values printed in Lim, Chung & Yoo (2009), compared at the printed digits;
* structural -- exact properties of the discretisation and assembly (symmetry, definiteness,
  pair rule, quadrature exactness, mesh, solver agreement, inertia count);
* convergence -- observed order of mesh refinement;
* regression -- consistency of the stored reference file ``tests/data/fem_reference.json``.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

try:
    from tests.oracle import fem
except ImportError:  # pytest "prepend" import mode puts tests/ itself on sys.path
    from oracle import fem  # type: ignore[no-redef]

#: Roots of cos λ cosh λ = -1 (clamped-free beam), to 15 digits.
CANTILEVER_ROOTS = np.array(
    [1.875104068711961, 4.694091132974175, 7.854757438237613, 10.99554073487547, 14.13716839104647]
)
#: docs/model.md's non-rotating uniform cantilever values ωT = λ².
MODEL_LAMBDA2 = np.array([3.5160153, 22.034492, 61.697214, 120.90192, 199.85953])

SINGLE: dict[str, Any] = {"n_blades": 1, "n_packets": 1}


def test_tension_equals_centrifugal_integral() -> None:
    """analytic: g(ξ) of docs/model.md equals ∫_ξ^1 (1-αs)(1-βs)(δ+s) ds (degree-3 integrand)."""
    xi = np.linspace(0.0, 1.0, 11)
    t, w = fem.gauss_points(4)
    for alpha, beta, delta in [(0, 0, 0), (0.5, 0, 1), (0, 0.5, 5), (0.7, 0.3, 2.5)]:
        s = xi[:, None] + (1.0 - xi[:, None]) * t[None, :]
        integrand = (1 - alpha * s) * (1 - beta * s) * (delta + s)
        integral = (1.0 - xi) * (integrand @ w)
        g = fem.tension(xi, alpha, beta, delta)
        np.testing.assert_allclose(g, integral, rtol=1e-13, atol=1e-15)


def test_nonrotating_uniform_cantilever() -> None:
    """analytic: uniform clamped-free blade at rest gives ω = λ_i² to 1e-7 (extrapolated)."""
    values, error = fem.fem_converged(k=5, levels=(40, 80), speed=0.0, **SINGLE)
    np.testing.assert_allclose(values, MODEL_LAMBDA2, rtol=1e-7)
    np.testing.assert_allclose(values, CANTILEVER_ROOTS**2, rtol=1e-8)
    assert np.all(error < 1e-6 * values)


def test_fe_values_are_upper_bounds() -> None:
    """analytic: conforming Hermite elements with exact quadrature bound ω² from above."""
    for n_el in (4, 8, 16):
        lam = fem.fem_eigenvalues(k=5, n_elements=n_el, speed=0.0, **SINGLE)
        assert np.all(lam >= CANTILEVER_ROOTS**4)


@pytest.mark.parametrize(
    ("delta", "gamma", "printed", "decimals"),
    [(0.0, 2.0, 3.62, 2), (1.0, 10.0, 13.3, 1), (5.0, 10.0, 27.7, 1)],
)
def test_rotating_uniform_blade_table1(
    delta: float, gamma: float, printed: float, decimals: int
) -> None:
    """published: Table 1 "coupling ignored" first frequency, at the printed digits."""
    values, error = fem.fem_converged(k=1, hub_radius=delta, speed=gamma, **SINGLE)
    assert error[0] < 1e-6 * values[0]
    assert round(float(values[0]), decimals) == printed


@pytest.mark.parametrize(("delta", "printed", "half_unit"), [(0.0, 10.5, 0.05), (5.0, 136.0, 0.5)])
def test_rotating_uniform_blade_table1_high_speed(
    delta: float, printed: float, half_unit: float
) -> None:
    """published: at γ = 50 the printed "coupling ignored" values sit just above the converged
    FE values (10.447 -> "10.5", 135.45 -> "136"), as under-converged Ritz upper bounds do;
    an independent cantilever-mode Ritz model gives 10.4528 / 135.503 with 30 modes."""
    values, error = fem.fem_converged(k=1, levels=(80, 160), hub_radius=delta, speed=50.0, **SINGLE)
    assert error[0] < 1e-5 * values[0]
    assert 0.99 * printed < values[0] < printed - half_unit  # within 1 %, rounds below printed


def test_single_blade_springs_have_no_effect() -> None:
    """structural: n = 1 (disc pair (0, 0), no shroud pair) equals the blade alone."""
    base: dict[str, Any] = {
        "speed": 5.0,
        "thickness_taper": 0.3,
        "width_taper": 0.2,
        "n_elements": 30,
        **SINGLE,
    }
    springs: dict[str, Any] = {"disc_position": 0.37, "shroud_position": 0.81}
    loaded = fem.fem_frequencies(k=6, disc_stiffness=2e6, shroud_stiffness=50.0, **springs, **base)
    free = fem.fem_frequencies(k=6, disc_stiffness=0.0, shroud_stiffness=0.0, **springs, **base)
    np.testing.assert_allclose(loaded, free, rtol=1e-13)
    k_sys, _ = fem.assemble_system(disc_stiffness=2e6, shroud_stiffness=50.0, **springs, **base)
    k_free, _ = fem.assemble_system(disc_stiffness=0.0, shroud_stiffness=0.0, **springs, **base)
    assert abs(k_sys - k_free).max() == 0.0
    # converged, the mesh nodes forced at the spring positions do not matter either
    design = {key: val for key, val in base.items() if key != "n_elements"}
    a, _ = fem.fem_converged(k=6, levels=(40, 80), disc_position=0.37, **design)
    b, _ = fem.fem_converged(k=6, levels=(40, 80), disc_position=0.5, **design)
    np.testing.assert_allclose(a, b, rtol=1e-9)


def test_spring_pair_rule() -> None:
    """structural: disc pairs (k, k+1 mod n) always; shroud pairs only inside a packet."""
    disc, shroud = fem.spring_pairs(6, 2)
    assert disc == [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0)]
    assert shroud == [(0, 1), (1, 2), (3, 4), (4, 5)]
    assert fem.spring_pairs(1, 1) == ([(0, 0)], [])
    assert fem.spring_pairs(2, 1) == ([(0, 1), (1, 0)], [(0, 1)])
    assert fem.spring_pairs(2, 2) == ([(0, 1), (1, 0)], [])
    assert fem.spring_pairs(4, 4)[1] == []
    with pytest.raises(ValueError, match="multiple"):
        fem.spring_pairs(6, 4)


def test_two_blades_follow_pair_rule_literally() -> None:
    """structural: n = 2, n_p = 1 has two disc springs and one shroud spring between the blades.

    The in-phase modes are the free blade; the anti-phase modes are one blade on ground springs
    4 β_D at ξ_D (two springs, each ½κ(2u)²) and 2 β_S at ξ_S.
    """
    d: dict[str, Any] = {
        "speed": 3.0,
        "thickness_taper": 0.2,
        "disc_stiffness": 300.0,
        "shroud_stiffness": 40.0,
        "disc_position": 0.4,
        "shroud_position": 0.9,
        "n_elements": 20,
    }
    pair = fem.fem_eigenvalues(n_blades=2, n_packets=1, **d)
    design = fem.Design(n_blades=1, n_packets=1, **d)
    nodes = fem.design_mesh(design)
    m_b, kb_b, kg_b = fem.blade_matrices(nodes, 0.2, 0.0, 0.0)
    k_b = kb_b + 9.0 * (kg_b - m_b)
    k_anti = k_b.copy()
    k_anti[fem.node_dof(nodes, 0.4), fem.node_dof(nodes, 0.4)] += 4 * 300.0
    k_anti[fem.node_dof(nodes, 0.9), fem.node_dof(nodes, 0.9)] += 2 * 40.0
    expected = np.sort(
        np.concatenate(
            [sla.eigh(k_b, m_b, eigvals_only=True), sla.eigh(k_anti, m_b, eigvals_only=True)]
        )
    )
    np.testing.assert_allclose(pair[:20], expected[:20], rtol=1e-9)


def test_assembled_matrices_symmetric_positive_definite() -> None:
    """structural: n = 6, n_p = 2: K and M symmetric, M SPD, K SPD (stable design), and
    K + γ²M (bending + centrifugal + springs) SPD."""
    d: dict[str, Any] = {
        "n_blades": 6,
        "n_packets": 2,
        "n_elements": 12,
        "speed": 5.0,
        "thickness_taper": 0.5,
        "width_taper": 0.5,
    }
    k_sys, m_sys = fem.assemble_system(**d)
    assert k_sys.shape == m_sys.shape == (6 * 24, 6 * 24)
    for mat in (k_sys, m_sys):
        assert abs(mat - mat.T).max() <= 1e-14 * abs(mat).max()
    k_dense, m_dense = k_sys.toarray(), m_sys.toarray()
    np.linalg.cholesky(m_dense)
    np.linalg.cholesky(k_dense)
    np.linalg.cholesky(k_dense + 25.0 * m_dense)
    # blade blocks are identical, inter-blade blocks only at the spring dofs
    nb = 24
    for b in range(1, 6):
        blk = slice(b * nb, (b + 1) * nb)
        np.testing.assert_array_equal(m_dense[blk, blk], m_dense[:nb, :nb])
    assert sp.csr_matrix(m_dense[:nb, nb:]).nnz == 0


def test_quadrature_is_exact() -> None:
    """structural: element matrices with N_GAUSS points equal those with many more points."""
    args = (0.3, 0.45, 0.7, 0.6, 2.0)
    coarse = fem.element_matrices(*args)
    t, w = fem.gauss_points(12)
    x0, x1, alpha, beta, delta = args
    h = x1 - x0
    xi = x0 + h * t
    n0, n1, n2 = fem.hermite_shapes(t, h)
    fine = (
        (n0.T * (h * w * fem.mass_density(xi, alpha, beta))) @ n0,
        (n2.T * (h * w * fem.bending_stiffness(xi, alpha, beta))) @ n2,
        (n1.T * (h * w * fem.tension(xi, alpha, beta, delta))) @ n1,
    )
    for a, b in zip(coarse, fine, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * abs(b).max())


def test_mesh_has_nodes_at_springs() -> None:
    """structural: nodes exactly at ξ_D and ξ_S; elements split by segment length."""
    nodes = fem.build_mesh(40, (0.1, 1.0))
    assert len(nodes) == 41 and nodes[0] == 0.0 and nodes[-1] == 1.0
    assert 0.1 in nodes and np.count_nonzero(nodes <= 0.1) == 5
    nodes = fem.build_mesh(10, (0.37, 0.37))
    assert 0.37 in nodes and len(nodes) == 11
    nodes = fem.build_mesh(3, (0.01, 0.02))
    assert {0.01, 0.02} <= set(nodes.tolist()) and np.all(np.diff(nodes) > 0)
    np.testing.assert_array_equal(fem.segment_element_counts(np.array([0.1, 0.9]), 80), [8, 72])


def test_dense_sparse_and_inertia_agree() -> None:
    """structural: sparse shift-invert equals dense LAPACK; inertia counts match the spectrum."""
    d: dict[str, Any] = {
        "n_blades": 6,
        "n_packets": 2,
        "n_elements": 16,
        "speed": 5.0,
        "thickness_taper": 0.5,
    }
    dense = fem.fem_eigenvalues(k=40, solver="dense", **d)
    sparse = fem.fem_eigenvalues(k=40, solver="sparse", **d)
    np.testing.assert_allclose(sparse, dense, rtol=1e-10)
    k_sys, m_sys = fem.assemble_system(**d)
    full = sla.eigh(k_sys.toarray(), m_sys.toarray(), eigvals_only=True)
    np.testing.assert_allclose(dense, full[:40], rtol=1e-7)
    for j in (1, 7, 20, 33):
        shift = 0.5 * (full[j - 1] + full[j])
        assert fem.count_below(k_sys, m_sys, shift) == j


def test_signed_frequencies() -> None:
    """structural: negative ω² is reported as -sqrt(-ω²), never NaN."""
    np.testing.assert_array_equal(fem.signed_sqrt(np.array([-4.0, 0.0, 9.0])), [-2.0, 0.0, 3.0])


def test_convergence_order_uniform_cantilever() -> None:
    """convergence: first ω² error against the exact value falls as h⁴ (order 3.9 … 4.1)."""
    exact = CANTILEVER_ROOTS[0] ** 4
    counts = np.array([10, 20, 40, 80, 160])
    err = np.array(
        [fem.fem_eigenvalues(k=1, n_elements=n, speed=0.0, **SINGLE)[0] - exact for n in counts]
    )
    assert np.all(err > 0) and np.all(np.diff(err) < 0)
    orders = np.log(err[:-1] / err[1:]) / np.log(2.0)
    assert np.all((orders > 3.9) & (orders < 4.1)), orders


def test_convergence_order_rotating_tapered_system() -> None:
    """convergence: observed order ≈ 4 for the lowest frequencies of a stiff-spring system."""
    d: dict[str, Any] = {
        "n_blades": 6,
        "n_packets": 2,
        "speed": 5.0,
        "thickness_taper": 0.5,
        "width_taper": 0.5,
    }
    levels = (10, 20, 40)
    lams = tuple(fem.fem_eigenvalues(k=12, n_elements=n, **d) for n in levels)
    orders = fem.observed_order(levels, lams)
    assert np.all((orders > 3.7) & (orders < 4.3)), orders


def test_reference_file_consistent() -> None:
    """regression: stored Table 2 reference is complete, ordered, agrees with the paper's first
    frequencies (4 digits, within one printed unit) and a cheap 40-element recomputation."""
    with fem.REFERENCE_PATH.open() as fh:
        data = json.load(fh)
    assert data["regenerate"] == "python -m tests.oracle.fem"
    cases = data["cases"]
    assert [(c["thickness_taper"], c["width_taper"]) for c in cases] == list(fem.TABLE2_TAPERS)
    first_printed = [4.074, 4.525, 4.845, 5.305]
    for case, printed in zip(cases, first_printed, strict=True):
        f = np.array(case["frequencies"])
        e = np.array(case["error_estimate"])
        assert f.shape == e.shape == (144,)
        assert np.all(np.diff(f) >= 0) and np.all(e < 1e-6 * f)
        # The h = 0 in-phase mode is the lone blade. The paper's 5-cantilever-mode Ritz value
        # is an upper bound: (0, 0.5) prints 4.845 where the converged 4.84443 rounds to 4.844
        # (an independent 5-mode Ritz computation gives 4.84450).
        assert abs(f[0] - printed) < 1e-3 and f[0] <= printed + 5e-4
        assert f[47] < f[48] and f[95] < f[96]  # three non-overlapping sets of 48
        design: dict[str, Any] = {
            **fem.TABLE2_PARAMETERS,
            "thickness_taper": case["thickness_taper"],
            "width_taper": case["width_taper"],
        }
        coarse = fem.fem_frequencies(k=16, n_elements=40, **design)
        np.testing.assert_allclose(coarse, f[:16], rtol=1e-5)
        assert np.all(coarse >= f[:16] - 1e-12)  # mesh values approach from above
