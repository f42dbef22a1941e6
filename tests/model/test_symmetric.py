"""The compiled small symmetric eigensolver (:mod:`pipeline.model.symmetric`).

Tiers: analytic (diagonal, 2 × 2 closed form, zero matrix), exactness (against LAPACK's
``syevd`` through numpy on the same matrices, and on the packet blocks it serves),
properties (residual, orthonormality, ascending order). The same tiers for the largest
eigenpairs alone (:func:`symmetric_top`) and the tridiagonal solver beside it."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.model.symmetric import (
    eigh_projections,
    symmetric_eigh,
    symmetric_top,
    tridiagonal_factor,
    tridiagonal_solve,
)

EPS = float(np.finfo(float).eps)
#: Units of roundoff times ‖A‖ allowed against LAPACK and for the residual (both solvers
#: are backward stable; measured up to 13 on the families below).
UNITS = 64.0


def _check(a: np.ndarray) -> None:
    w, v = symmetric_eigh(a)
    ref = np.linalg.eigvalsh(a)
    n = a.shape[-1]
    norm = n * np.abs(a).max(axis=(-2, -1))[..., None]  # ≥ ‖A‖₂, without underflow
    assert np.all(np.abs(w - ref) <= UNITS * EPS * norm)
    assert np.all(np.diff(w, axis=-1) >= 0.0)
    residual = np.linalg.norm(a @ v - v * w[..., None, :], axis=-2)
    assert np.all(residual <= UNITS * EPS * norm)
    gram = np.swapaxes(v, -1, -2) @ v
    assert np.all(np.abs(gram - np.eye(n)) <= UNITS * EPS)


def test_closed_forms() -> None:
    """analytic: a diagonal matrix is its own decomposition (values sorted); the 2 × 2
    [[a, b], [b, c]] has (a + c)/2 ∓ sqrt(((a − c)/2)² + b²); the zero matrix gives zeros
    and the identity's vectors."""
    w, v = symmetric_eigh(np.diag([3.0, -1.0, 2.0]))
    np.testing.assert_array_equal(w, [-1.0, 2.0, 3.0])
    np.testing.assert_array_equal(np.abs(v), np.eye(3)[:, [1, 2, 0]])
    a, b, c = 1.0, 0.3, -2.0
    disc = np.sqrt(((a - c) / 2) ** 2 + b * b)
    w, _ = symmetric_eigh(np.array([[a, b], [b, c]]))
    np.testing.assert_allclose(w, [(a + c) / 2 - disc, (a + c) / 2 + disc], rtol=1e-15)
    w, v = symmetric_eigh(np.zeros((4, 4)))
    np.testing.assert_array_equal(w, np.zeros(4))
    np.testing.assert_array_equal(np.abs(v), np.eye(4))


@pytest.mark.parametrize("n", [1, 2, 3, 5, 9, 16])
@pytest.mark.parametrize("kind", ["random", "repeated", "graded", "tiny", "rank-one"])
def test_matches_lapack(n: int, kind: str) -> None:
    """exactness: within 64 u‖A‖ of LAPACK, residual and orthonormality to 64 u, on random
    matrices, repeated eigenvalues (Q diag Qᵀ with ties), eigenvalues graded over 12 decades,
    tiny norms (1e-300) and rank one."""
    rng = np.random.default_rng(n)
    b = 300
    if kind == "random":
        a = rng.standard_normal((b, n, n))
    elif kind in ("repeated", "graded"):
        q, _ = np.linalg.qr(rng.standard_normal((b, n, n)))
        lam = np.round(rng.standard_normal((b, n)), 1) if kind == "repeated" else \
            10.0 ** rng.uniform(-6, 6, (b, n))
        a = q @ (lam[:, :, None] * np.swapaxes(q, 1, 2))
    elif kind == "tiny":
        a = 1e-300 * rng.standard_normal((b, n, n))
    else:
        z = rng.standard_normal((b, n))
        a = z[:, :, None] * z[:, None, :]
    _check(0.5 * (a + np.swapaxes(a, 1, 2)))


def test_stack_shapes_and_errors() -> None:
    """contract: any leading shape, an empty stack; non-square input is refused."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((2, 3, 4, 4))
    a = a + np.swapaxes(a, -1, -2)
    w, v = symmetric_eigh(a)
    assert w.shape == (2, 3, 4) and v.shape == (2, 3, 4, 4)
    np.testing.assert_allclose(w, np.linalg.eigvalsh(a), atol=1e-13)
    w, v = symmetric_eigh(np.empty((0, 5, 5)))
    assert w.shape == (0, 5) and v.shape == (0, 5, 5)
    with pytest.raises(ValueError, match="square"):
        symmetric_eigh(np.zeros((3, 4)))


def test_lower_triangle_only_huge_entries_and_nan() -> None:
    """contract: only the lower triangle is read (garbage above the diagonal changes
    nothing); entries near the largest double (1.5e308) are not overflowed by the scaling;
    NaN input terminates with NaN values."""
    rng = np.random.default_rng(9)
    a = rng.standard_normal((50, 6, 6))
    a = a + np.swapaxes(a, 1, 2)
    garbage = a.copy()
    upper = np.triu_indices(6, 1)
    garbage[:, upper[0], upper[1]] = np.nan
    w, v = symmetric_eigh(a)
    wg, vg = symmetric_eigh(garbage)
    np.testing.assert_array_equal(w, wg)
    np.testing.assert_array_equal(v, vg)
    w, _ = symmetric_eigh(np.array([[0.0, 1.5e308], [1.5e308, 0.0]]))
    np.testing.assert_allclose(w, [-1.5e308, 1.5e308], rtol=1e-15)
    w, _ = symmetric_eigh(np.array([[1e308, 0.0], [0.0, 1.0]]))
    np.testing.assert_allclose(w, [1.0, 1e308], rtol=1e-15)
    w, _ = symmetric_eigh(np.full((3, 3), np.nan))
    assert np.all(np.isnan(w))


def _families(n: int, b: int = 200) -> dict[str, np.ndarray]:
    """Symmetric test matrices (b, n, n): random, repeated eigenvalues, graded over 12
    decades (the spectrum of the blade pool's whitened mass), tiny norms, rank one."""
    rng = np.random.default_rng(100 + n)
    q, _ = np.linalg.qr(rng.standard_normal((b, n, n)))
    out = {"random": rng.standard_normal((b, n, n))}
    for kind, lam in (("repeated", np.round(rng.standard_normal((b, n)), 1)),
                      ("graded", 10.0 ** rng.uniform(-12, 0, (b, n)))):
        out[kind] = q @ (lam[:, :, None] * np.swapaxes(q, 1, 2))
    out["tiny"] = 1e-300 * rng.standard_normal((b, n, n))
    z = rng.standard_normal((b, n))
    out["rank-one"] = z[:, :, None] * z[:, None, :]
    return {k: 0.5 * (a + np.swapaxes(a, 1, 2)) for k, a in out.items()}


@pytest.mark.parametrize("n", [1, 2, 3, 8, 20, 36])
def test_top_eigenpairs_match_lapack(n: int) -> None:
    """exactness: the k largest eigenvalues within 64 u‖A‖ of LAPACK's, descending; each
    vector's residual ‖Av − λv‖ within 64 u‖A‖ and the vectors orthonormal to 64 u where
    the eigenvalues are apart (orthonormal to 64 u n: inverse iteration, like LAPACK's
    dstein, loses orthogonality like u/gap within 1e-3‖A‖, where it re-orthogonalises)."""
    count = min(n, 8)
    for kind, a in _families(n).items():
        w, v = symmetric_top(a, count)
        ref = np.linalg.eigvalsh(a)[:, ::-1][:, :count]
        norm = n * np.abs(a).max(axis=(1, 2))[:, None]
        assert np.all(np.abs(w - ref) <= UNITS * EPS * norm), kind
        assert np.all(np.diff(w, axis=1) <= 0.0), kind
        residual = np.linalg.norm(a @ v - v * w[:, None, :], axis=1)
        assert np.all(residual <= UNITS * EPS * norm), kind
        gram = np.swapaxes(v, 1, 2) @ v
        assert np.all(np.abs(gram - np.eye(count)) <= UNITS * EPS * n), kind


def test_top_eigenpairs_contract() -> None:
    """contract: the count must lie in 1..n and the input be a (B, n, n) stack; a diagonal
    matrix gives its largest entries and unit vectors (analytic); NaN input terminates
    with NaN values; a subnormal norm (1e-310) is scaled by division, not by an infinite
    reciprocal."""
    w, v = symmetric_top(np.diag([3.0, -1.0, 2.0, 0.5])[None], 2)
    np.testing.assert_array_equal(w, [[3.0, 2.0]])
    np.testing.assert_allclose(np.abs(v[0]), np.eye(4)[:, [0, 2]], atol=1e-15)
    w, _ = symmetric_top(np.full((1, 4, 4), np.nan), 2)
    assert np.all(np.isnan(w))
    w, v = symmetric_top(1e-310 * np.eye(3)[None], 3)  # a subnormal scale
    assert np.all(np.isfinite(v)) and np.allclose(w, 1e-310, rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="count"):
        symmetric_top(np.eye(3)[None], 4)
    with pytest.raises(ValueError, match=r"\(B, n, n\)"):
        symmetric_top(np.eye(3), 1)


def _tridiagonal(diag: np.ndarray, off: np.ndarray, rhs: np.ndarray, tiny: float = 0.0
                 ) -> tuple[np.ndarray, bool]:
    n = diag.shape[0]
    x = rhs.copy()
    work = np.empty((5, n))
    regular = tridiagonal_factor(diag, off, work[0], work[1], work[2], work[3], work[4], tiny)
    tridiagonal_solve(work[0], work[1], work[2], work[3], work[4], x)
    return x, regular


@pytest.mark.parametrize("n", [1, 2, 3, 7, 36])
def test_tridiagonal_solve_is_backward_stable(n: int) -> None:
    """exactness: LU with partial pivoting of symmetric tridiagonal matrices (indefinite,
    some with zero diagonal, which forces every interchange, some graded over 16 decades,
    which makes tiny multipliers inside interchanges) solves with a residual
    ‖Tx − b‖ ≤ 64 u n (‖T‖‖x‖ + ‖b‖), a backward error as small as LAPACK's (no
    condition-number factor)."""
    rng = np.random.default_rng(n)
    for trial in range(60):
        diag = rng.standard_normal(n) * (0.0 if trial % 5 == 0 else 1.0)
        off = rng.standard_normal(n)
        if trial % 3 == 0:  # graded
            diag *= 10.0 ** rng.uniform(-16, 0, n)
            off *= 10.0 ** rng.uniform(-16, 0, n)
        off[n - 1] = 0.0
        if trial % 5 == 0 and n % 2:  # an odd all-zero diagonal is singular: shift one
            diag[0] = 1.0
        t = np.diag(diag) + np.diag(off[:n - 1], 1) + np.diag(off[:n - 1], -1)
        rhs = rng.standard_normal(n)
        x, regular = _tridiagonal(diag, off, rhs)
        assert regular
        norm = np.abs(t).sum(axis=1).max()
        residual = np.abs(t @ x - rhs).max()
        assert residual <= UNITS * EPS * n * (norm * np.abs(x).max() + np.abs(rhs).max())


def test_tridiagonal_solve_flags_a_singular_matrix() -> None:
    """contract: an exactly singular matrix is reported (False) with ``tiny`` = 0 (a zero
    pivot above a zero off-diagonal included, where an unguarded elimination would divide
    0 by 0), and solved as perturbed (finite) with ``tiny`` > 0, as inverse iteration
    needs."""
    diag, off = np.array([1.0, 0.0, 1.0]), np.zeros(3)
    _, regular = _tridiagonal(diag, off, np.ones(3))
    assert not regular
    x, regular = _tridiagonal(diag, off, np.ones(3), tiny=1e-30)
    assert regular and np.all(np.isfinite(x))
    x, regular = _tridiagonal(np.array([2.0, 1.0]), np.array([2.0, 0.0]), np.array([4.0, 3.0]))
    assert regular  # [[2, 2], [2, 1]] x = [4, 3]: x = [1, 1]
    np.testing.assert_allclose(x, [1.0, 1.0], rtol=1e-15)
    _, regular = _tridiagonal(np.array([1.0, 1.0]), np.array([1.0, 0.0]), np.ones(2))
    assert not regular  # [[1, 1], [1, 1]]


@pytest.mark.parametrize("n", [1, 2, 5, 9, 12])
def test_projections_are_those_of_the_eigenvectors(n: int) -> None:
    """exactness: eigh_projections gives the eigenvalues of symmetric_eigh bit for bit and
    Pᵀx to rounding, with the same sign for each eigenvector (a consistency check: the
    kernel is one, the eigenvectors are the projections of the identity), on random,
    graded and repeated spectra; and |Pᵀx| as LAPACK's eigenvectors give it (the
    independent reference, on the well-separated random matrices)."""
    rng = np.random.default_rng(n)
    a = rng.standard_normal((200, n, n))
    a = a + np.swapaxes(a, 1, 2)
    a[50:100] *= 10.0 ** rng.uniform(-8, 8, (50, 1, 1))
    a[100:150] = np.eye(n) * 2.0 + 1e-9 * a[100:150]  # nearly repeated eigenvalues
    x = rng.standard_normal((200, n, 3))
    values, proj = eigh_projections(a, x)
    ref_values, vectors = symmetric_eigh(a)
    np.testing.assert_array_equal(values, ref_values)
    ref = np.swapaxes(vectors, 1, 2) @ x
    scale = np.linalg.norm(x, axis=1, keepdims=True)
    assert np.max(np.abs(proj - ref) / scale) < 1e-13
    # independently of this kernel: LAPACK's eigenvectors of the well-separated random
    # matrices give the same projections up to each eigenvector's sign
    _, lapack = np.linalg.eigh(a[:50])
    want = np.abs(np.swapaxes(lapack, 1, 2) @ x[:50])
    assert np.max(np.abs(np.abs(proj[:50]) - want) / scale[:50]) < 1e-10
    with pytest.raises(ValueError, match="stack of square matrices"):
        eigh_projections(a, x[:, :-1])
