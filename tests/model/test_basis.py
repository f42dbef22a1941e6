"""Clamped-free modes, attachment modes and quadrature of one blade."""

import numpy as np
import pytest

from pipeline.model.basis import (
    attachment_modes,
    cantilever_modes,
    clamped_free_roots,
    enriched_basis,
    gauss_legendre,
    panel_polynomials,
    panel_quadrature,
    pool_breaks,
)
from pipeline.model.blade import blade_matrices
from pipeline.model.section import centrifugal_tension

LAMBDA = np.array([1.8751041, 4.6940911, 7.8547574, 10.9955407, 14.1371684])


def test_roots_match_tabulated_values() -> None:
    """analytic: roots of cos λ cosh λ = −1 (docs/model.md, 7-8 digits printed)."""
    np.testing.assert_allclose(clamped_free_roots(5), LAMBDA, rtol=0, atol=5e-8)
    lam = clamped_free_roots(40)
    # the well-conditioned form of the same equation: cos λ + 1/cosh λ = 0
    np.testing.assert_allclose(np.cos(lam) + 1.0 / np.cosh(lam), 0.0, atol=1e-14)
    assert np.all(np.diff(lam) > 2.5)  # one root per branch, none skipped


@pytest.mark.parametrize("count", [5, 20, 30, 40])
def test_modes_stay_orthonormal_to_high_order(count: int) -> None:
    """property: the stable formula keeps ∫φ_iφ_j = δ_ij and ∫φ_i''φ_j'' = λ⁴δ_ij up to μ = 40.

    The naive cosh − σ sinh form loses ~λ/ln 10 digits (≈ 50 at μ = 40)."""
    x, w = gauss_legendre(2 * count + 60)
    phi, _, ddphi = cantilever_modes(x, count)
    lam = clamped_free_roots(count)
    mass = phi.T @ (w[:, None] * phi)
    stiff = ddphi.T @ (w[:, None] * ddphi) / np.outer(lam**2, lam**2)
    np.testing.assert_allclose(mass, np.eye(count), atol=1e-11)
    np.testing.assert_allclose(stiff, np.eye(count), atol=1e-11)


def test_modes_satisfy_clamped_free_conditions() -> None:
    """analytic: φ(0) = φ'(0) = 0 and φ''(1) = 0, |φ(1)| = 2 for every mode."""
    phi0, dphi0, _ = cantilever_modes(0.0, 30)
    phi1, _, ddphi1 = cantilever_modes(1.0, 30)
    lam = clamped_free_roots(30)
    np.testing.assert_allclose(phi0, 0.0, atol=1e-12)
    np.testing.assert_allclose(dphi0, 0.0, atol=1e-12 * lam.max())
    np.testing.assert_allclose(ddphi1 / lam**2, 0.0, atol=1e-11)
    np.testing.assert_allclose(np.abs(phi1), 2.0, rtol=1e-12)


def test_uniform_attachment_mode_is_the_cubic() -> None:
    """analytic: uniform cantilever under a unit load at c: w = x²(3c − x)/6 for x ≤ c."""
    c = 0.3
    x = np.linspace(0.0, 1.0, 41)[None, :]
    w, dw, ddw = attachment_modes(x, np.array([[c]]), np.zeros(1), np.zeros(1))
    xs = x[0]
    inside = np.where(xs <= c, xs**2 * (3 * c - xs) / 6, c**2 * (3 * xs - c) / 6)
    np.testing.assert_allclose(w[0, :, 0], inside, atol=1e-14)
    np.testing.assert_allclose(dw[0, :, 0], np.where(xs <= c, c * xs - xs**2 / 2, c**2 / 2),
                               atol=1e-14)
    np.testing.assert_allclose(ddw[0, :, 0], np.maximum(c - xs, 0.0), atol=1e-15)


def test_tapered_attachment_mode_solves_its_ode() -> None:
    """property: finite differences of w reproduce w' and w'' = (c − ξ)₊/EI(ξ)."""
    alpha, beta, c = np.array([0.6]), np.array([0.4]), 0.72
    x = np.linspace(0.05, 0.95, 19)
    h = 1e-4
    pts = np.concatenate([x - h, x, x + h])[None, :]
    w, dw, _ddw = attachment_modes(pts, np.array([[c]]), alpha, beta)
    w = w[0, :, 0].reshape(3, -1)
    fd1 = (w[2] - w[0]) / (2 * h)
    fd2 = (w[2] - 2 * w[1] + w[0]) / h**2
    np.testing.assert_allclose(fd1, dw[0, 19:38, 0], rtol=1e-7)
    ei = (1 - alpha * x) ** 3 * (1 - beta * x)
    np.testing.assert_allclose(fd2, np.maximum(c - x, 0) / ei, atol=2e-5)


def test_enriched_basis_is_energy_orthonormal() -> None:
    """property: the orthonormalised enriched functions have ∫EI φ_i''φ_j'' = I."""
    a, b = np.array([0.0, 0.5, 0.3]), np.array([0.0, 0.5, 0.0])
    xd, xs = np.array([0.1, 0.1, 0.4]), np.array([1.0, 0.7, 0.4])  # last: ξ_S = ξ_D
    mats = blade_matrices("enriched", 8, a, b, xd, xs)
    np.testing.assert_allclose(mats.bending, np.broadcast_to(np.eye(8), (3, 8, 8)), atol=1e-9)
    assert np.all(np.linalg.eigvalsh(mats.mass) > 0)


def test_dependent_attachment_mode_is_replaced() -> None:
    """property: with ξ_S = ξ_D the basis still spans μ independent functions."""
    one = np.ones(1)
    values = enriched_basis(6, 0 * one, 0 * one, 0.4 * one, 0.4 * one)
    gram = np.einsum("bq,bqi,bqj->bij", values.weights, values.phi, values.phi)
    assert np.linalg.cond(gram[0]) < 1e6


def test_centrifugal_tension_is_the_integral() -> None:
    """analytic: g(ξ) = ∫_ξ^1 (1−αs)(1−βs)(δ+s) ds (eq. 17)."""
    alpha, beta, delta = 0.4, 0.7, 2.5
    x, w = gauss_legendre(8)
    for xi in np.linspace(0.0, 1.0, 11):
        s = xi + (1 - xi) * x
        expected = np.sum((1 - xi) * w * (1 - alpha * s) * (1 - beta * s) * (delta + s))
        assert centrifugal_tension(np.array(xi), delta, alpha, beta) == pytest.approx(
            expected, rel=1e-13, abs=1e-15)


@pytest.mark.parametrize("basis,mu", [("cantilever", 20), ("enriched", 12)])
def test_quadrature_is_converged_at_default_order(basis: str, mu: int) -> None:
    """property: doubling the Gauss order changes no blade matrix entry by more than 1e-11."""
    a, b = np.array([0.7, 0.0]), np.array([0.7, 0.5])
    xd, xs = np.array([0.1, 0.2]), np.array([1.0, 0.8])
    base = blade_matrices(basis, mu, a, b, xd, xs)
    from pipeline.model.basis import default_quadrature_order

    fine = blade_matrices(basis, mu, a, b, xd, xs,
                          quadrature_order=2 * default_quadrature_order(mu))
    for name in ("mass", "bending", "geometric_hub", "geometric_tip"):
        ref = getattr(fine, name)
        scale = np.abs(ref).max(axis=(1, 2), keepdims=True)
        assert np.max(np.abs(getattr(base, name) - ref) / scale) < 1e-11, name


def test_too_coarse_quadrature_is_visible() -> None:
    """property: the quadrature check can fail: 12 points do not resolve mode 20."""
    a = np.zeros(1)
    coarse = blade_matrices("cantilever", 20, a, a, a + 0.1, a + 1.0, quadrature_order=12)
    good = blade_matrices("cantilever", 20, a, a, a + 0.1, a + 1.0)
    assert np.max(np.abs(coarse.mass - good.mass)) > 1e-3


def test_panel_polynomials_are_clamped_c1_and_orthonormal() -> None:
    """analytic: the pool functions vanish with their slope at the root, are C¹ across the
    panel ends (value and slope from both sides agree to 1e-12), have curvatures
    orthonormal in ∫ w''v'' dξ (to 1e-12) and reproduce the clamped-free roots: a pool of
    3 × 12 gives λ₁²..λ₅² of the uniform cantilever to 1e-9 (measured 1.4e-10)."""
    breaks = np.array([[0.1, 0.7], [0.3, 0.55]])
    x, w = panel_quadrature(breaks, 40)
    p, _, ddp = panel_polynomials(x, breaks, 12)
    gram = np.einsum("bq,bqi,bqj->bij", w, ddp, ddp)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(36), gram.shape), atol=1e-12)
    root = panel_polynomials(np.zeros((2, 1)), breaks, 12)
    assert np.max(np.abs(root[0])) == 0.0 and np.max(np.abs(root[1])) < 1e-15
    for side in (0, 1):
        at = breaks[:, side:side + 1] + np.array([[-1e-13, 1e-13]])
        v, dv, _ = panel_polynomials(at, breaks, 12)
        assert np.max(np.abs(v[:, 0] - v[:, 1])) < 1e-11
        assert np.max(np.abs(dv[:, 0] - dv[:, 1])) < 1e-10
    mass = np.einsum("bq,bqi,bqj->bij", w, p, p)
    # K = I (orthonormal curvatures): λ⁴ are the reciprocals of the largest eigenvalues of M
    theta = np.linalg.eigvalsh(mass)[:, ::-1][:, :5]
    np.testing.assert_allclose(np.sqrt(1.0 / theta), np.broadcast_to(
        clamped_free_roots(5) ** 2, theta.shape), rtol=1e-9)


def test_panel_polynomials_are_their_definition() -> None:
    """exactness (an independent evaluation): the compiled pool against its definition
    built from numpy's Legendre series, curvature √((2k+1)/h) P_k(t) on the panel, slope
    and value its first and second integrals from the panel start (``legint``) scaled by
    h/2 and (h/2)², extended linearly beyond the panel and zero before it; at random
    points, at the panel ends and at the root and tip, to 1e-13 of the largest value.
    Past its panel a function's curvature, its slope (k ≥ 1) and its value (k ≥ 2) are
    exactly zero, which the pool's matrices rely on."""
    from numpy.polynomial import legendre

    rng = np.random.default_rng(8)
    breaks = np.array([[0.1, 0.7], [0.3, 0.55], [0.05, 0.95]])
    x = np.concatenate([rng.uniform(0, 1, (3, 50)), breaks, np.zeros((3, 1)), np.ones((3, 1))],
                       axis=1)
    per_panel = 12
    w, dw, ddw = panel_polynomials(x, breaks, per_panel)
    edges = np.concatenate([np.zeros((3, 1)), breaks, np.ones((3, 1))], axis=1)
    for b in range(3):
        for e in range(3):
            lo, hi = edges[b, e], edges[b, e + 1]
            h = hi - lo
            t = 2.0 * (x[b] - lo) / h - 1.0
            tc = np.clip(t, -1.0, 1.0)
            for k in range(per_panel):
                series = np.zeros(k + 1)
                series[k] = np.sqrt((2 * k + 1) / h)
                slope = 0.5 * h * legendre.legval(tc, legendre.legint(series, lbnd=-1))
                value = 0.25 * h * h * legendre.legval(tc, legendre.legint(series, 2, lbnd=-1))
                value = value + slope * np.maximum(x[b] - hi, 0.0)
                curvature = np.where(np.abs(t) <= 1.0, legendre.legval(tc, series), 0.0)
                before = t <= -1.0
                col = e * per_panel + k
                np.testing.assert_allclose(dw[b, :, col], np.where(before, 0.0, slope),
                                           rtol=0, atol=1e-13)
                np.testing.assert_allclose(w[b, :, col], np.where(before, 0.0, value),
                                           rtol=0, atol=1e-13)
                np.testing.assert_allclose(ddw[b, :, col], curvature, rtol=0,
                                           atol=1e-13 * np.sqrt((2 * k + 1) / h))
                # what the pool's matrices leave out (_pool_grams) is exactly zero: past
                # its panel a function has no curvature, no slope unless k = 0 and no
                # value unless k <= 1
                past = t > 1.0
                assert np.all(ddw[b, past, col] == 0.0)
                assert k == 0 or np.all(dw[b, past, col] == 0.0)
                assert k <= 1 or np.all(w[b, past, col] == 0.0)


def test_pool_breaks_are_distinct_and_interior() -> None:
    """unit: springs at the tip, repeated or within rounding of each other still give two
    distinct interior panel ends (a zero-length panel would make the pool singular)."""
    springs = np.array([[0.1, 1.0], [0.4, 0.4], [1.0, 1.0], [0.9999999999999999, 1.0],
                        [0.2, 0.7]])
    b = pool_breaks(springs)
    assert np.all((b[:, 0] > 0) & (b[:, 1] - b[:, 0] > 1e-7) & (b[:, 1] < 1 - 1e-7))
    np.testing.assert_array_equal(b[[0, 1, 4], 0], [0.1, 0.4, 0.2])
    assert b[4, 1] == 0.7


def _pool(alpha: np.ndarray, beta: np.ndarray, xd: np.ndarray, xs: np.ndarray):
    """The enriched basis' polynomial pool and its matrices for each geometry (as
    :func:`enriched_basis` builds them)."""
    from pipeline.model.basis import (
        POOL_PER_PANEL,
        _pool_grams,
        enriched_quadrature_order,
    )

    springs = np.stack([xd, xs], axis=1)
    breaks = pool_breaks(np.sort(springs, axis=1))
    points, weights = panel_quadrature(breaks, enriched_quadrature_order(POOL_PER_PANEL))
    at = np.concatenate([points, springs, np.ones((xd.shape[0], 1))], axis=1)
    pool = panel_polynomials(at, breaks, POOL_PER_PANEL)
    attached = attachment_modes(at, springs, alpha, beta)
    both = tuple(np.concatenate([p, w], axis=2) for p, w in zip(pool, attached, strict=True))
    return pool, _pool_grams(both, pool[0].shape[2], points, weights, alpha, beta)


def test_rotating_pool_modes_solve_their_definitions() -> None:
    """exactness: the compiled pool solve against its definitions by LAPACK. The modes are
    the lowest eigenvectors of K v = ω² M v, K = K^B + γ²(δK^G_hub + K^G_tip − M), solved
    as M v = θ(K + γ²M) v: θ within 1e-12 relative of LAPACK's ``eigh`` of the same
    whitened matrix (the former implementation; ``scipy.linalg.eigh(K, M)`` whitens by
    the mass matrix, condition ~1e6, and is off by up to 2e-6 here), residuals
    ‖Mv − θ(K + γ²M)v‖ within 1e-12 of ‖M‖‖v‖, the vectors (K + γ²M)-orthonormal to 1e-12
    and positive at the tip; the attachment corrections solve K v = −γ²(δ L_hub + L_tip −
    L_M) to a residual of 1e-12 relative. Speeds 0-50, hub radii 0-5, tapers 0-0.7,
    springs anywhere, ξ_S = ξ_D and ξ_S = 1 included."""
    from pipeline.model.basis import rotating_pool_modes

    rng = np.random.default_rng(21)
    n = 40
    alpha, beta = rng.uniform(0, 0.7, n), rng.uniform(0, 0.7, n)
    xd, xs = rng.uniform(0.05, 0.4, n), rng.uniform(0.4, 1.0, n)
    xs[:5] = xd[:5]
    xs[5:10] = 1.0
    speed, hub = rng.uniform(0, 50, n), rng.uniform(0, 5, n)
    speed[:3] = 0.0
    pool, grams = _pool(alpha, beta, xd, xs)
    count = 8
    modes, attached = rotating_pool_modes(grams, pool[0][:, -1, :], np.arange(n), speed, hub,
                                          count)
    assert modes.shape == (n, grams.mass.shape[1], count)
    for i in range(n):
        g2 = speed[i] ** 2
        mass = grams.mass[i]
        stiff = grams.bending[i] + g2 * (hub[i] * grams.tension_hub[i] + grams.tension_tip[i])
        root = np.linalg.inv(np.linalg.cholesky(stiff))
        theta = np.linalg.eigvalsh(root @ mass @ root.T)[::-1][:count]
        x = modes[i]
        np.testing.assert_allclose(x.T @ stiff @ x, np.eye(count), atol=1e-12)
        np.testing.assert_allclose(np.diag(x.T @ mass @ x), theta, rtol=1e-12)
        residual = np.abs(mass @ x - stiff @ x * theta).max(axis=0)
        assert np.all(residual <= 1e-12 * np.abs(mass).max() * np.abs(x).max(axis=0))
        assert np.all(pool[0][i, -1] @ x > 0)
        k = stiff - g2 * mass
        rhs = -g2 * (hub[i] * grams.load_hub[i] + grams.load_tip[i] - grams.load_mass[i])
        residual = np.abs(k @ attached[i] - rhs).max()
        assert residual <= 1e-12 * (np.abs(k).max() * np.abs(attached[i]).max()
                                    + np.abs(rhs).max() + 1e-300)
    assert np.all(attached[:3] == 0.0)  # no rotation, no correction


def test_rotating_pool_modes_refuse_an_indefinite_pool() -> None:
    """contract: a pool whose K^B + γ²K^G is not positive definite (never for δ ≥ 0; here
    forced by flipping K^B at rest) raises numpy's LinAlgError naming the design, which
    evaluate_frame turns into a flagged row."""
    import dataclasses

    from pipeline.model.basis import rotating_pool_modes

    one = np.ones(2)
    pool, grams = _pool(0 * one, 0 * one, 0.2 * one, 0.8 * one)
    # geometry 0 as it is, geometry 1 with K^B flipped
    bad = dataclasses.replace(grams, bending=grams.bending * np.array([1.0, -1.0])[:, None, None])
    with pytest.raises(np.linalg.LinAlgError, match="design 1"):
        rotating_pool_modes(bad, pool[0][:, -1, :], np.array([0, 1]),
                            np.array([30.0, 0.0]), np.zeros(2), 4)


@pytest.mark.parametrize("basis", ["enriched", "cantilever"])
def test_blade_matrices_do_not_depend_on_the_batch(basis: str) -> None:
    """exactness: a blade's matrices are the same bits whichever other blades share its
    batch (geometries repeated or not, tapers from 0 to 0.7: each blade's attachment
    modes use the Gauss rule of its own tapers), so a cache of blades can never change a
    result."""
    rng = np.random.default_rng(5)
    n = 400
    a, b = rng.uniform(0, 0.7, n), rng.uniform(0, 0.7, n)
    a[:150], b[:150] = 0.3, 0.0  # one geometry many times
    a[150:160] = 0.0
    xd = rng.choice([0.1, 0.2], n)
    xs = rng.choice([0.6, 0.8, 1.0], n)
    speed, hub = rng.uniform(0, 50, n), rng.uniform(0, 5, n)
    full = blade_matrices(basis, 9 if basis == "enriched" else 5, a, b, xd, xs, speed=speed,
                          hub_radius=hub)
    for sel in (np.arange(3), np.arange(145, 165), np.array([0, 155, 399]), np.arange(n)[::7]):
        part = blade_matrices(basis, 9 if basis == "enriched" else 5, a[sel], b[sel], xd[sel],
                              xs[sel], speed=speed[sel], hub_radius=hub[sel])
        for field in full.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(part, field), getattr(full, field)[sel],
                                          err_msg=field)
