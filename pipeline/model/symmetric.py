"""Eigen-decomposition of many small symmetric matrices (compiled).

The packet blocks B_j (μ × μ with μ = 5-9, m of them per design) are too small for
LAPACK: ``numpy.linalg.eigh`` spends about 2.1 µs on a 5 × 5 matrix, mostly in its
driver's set-up. Here each matrix is reduced to tridiagonal form by Householder
reflections, accumulated (EISPACK ``tred2``), and the tridiagonal matrix is diagonalised
by the implicit QL method with shifts (``tql2``), as in Wilkinson & Reinsch, *Handbook
for Automatic Computation* II (1971), in the form of the public-domain JAMA library.
Both steps are backward stable: eigenvalues within a few units of roundoff times ‖B‖ of
LAPACK's, eigenvectors orthonormal to working accuracy (the tests hold both). The solver
needs the eigenvectors only through a few projections Pᵀx (the disc-spring vector and the
blade load): :func:`eigh_projections` applies the QL rotations to those instead of to the
eigenvector matrix, and :func:`symmetric_eigh` is the same kernel on the identity.

The enriched basis needs only the largest eigenpairs of a 36 × 36 matrix per design
(:func:`symmetric_top`, :func:`top_eigenpairs`): the Householder reflections are kept
instead of accumulated, the tridiagonal matrix gives all its eigenvalues by QL without
vectors, and only the wanted eigenvectors come by inverse iteration on it (LAPACK's
``dstein`` scheme), reflected back: about a third of the work of the full decomposition.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from pipeline._arrays import FloatArray

#: QL iterations allowed per eigenvalue (about two are needed; NaN input stops at once).
MAX_QL_ITERATIONS = 60


def symmetric_eigh(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Eigenvalues (ascending) and orthonormal eigenvectors of a stack of symmetric matrices:
    :func:`eigh_projections` of the identity (the projections of e_k are the rows of Pᵀ).

    Parameters
    ----------
    a : (..., n, n)
        Symmetric matrices; the lower triangle is used, as by :func:`numpy.linalg.eigh`.

    Returns
    -------
    values (..., n) ascending and vectors (..., n, n), the columns the eigenvectors
    """
    a = np.asarray(a, dtype=np.float64)
    if a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        raise ValueError(f"a must be a stack of square matrices, got shape {a.shape}")
    identity = np.broadcast_to(np.eye(a.shape[-1]), a.shape)
    values, projections = eigh_projections(a, identity)
    return values, np.ascontiguousarray(np.swapaxes(projections, -1, -2))


def eigh_projections(a: FloatArray, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Eigenvalues (ascending) of a stack of symmetric matrices and the projections Pᵀx of
    some vectors on their eigenvectors P, without forming P's QL updates.

    The Householder transformations Q (``tred2``) are accumulated and applied to x once;
    the QL rotations then go to the c projections Qᵀx (c values per rotation) instead of
    to the n × n eigenvector matrix. The packet blocks' eigenvectors are only ever used
    through the projections of the disc-spring vector and the load (c = 2), and no
    (B, m, μ, μ) product of them is formed. :func:`symmetric_eigh` is this kernel with
    x = I, so the eigenvalues are the same bits and each eigenvector has the same sign.

    Parameters
    ----------
    a : (..., n, n)
        Symmetric matrices; the lower triangle is used.
    x : (..., n, c)
        Vectors to project, as columns.

    Returns
    -------
    values (..., n) ascending and projections (..., n, c), row i that of eigenvector i
    """
    a = np.asarray(a, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    if a.ndim < 2 or a.shape[-1] != a.shape[-2] or x.shape[:-1] != a.shape[:-1]:
        raise ValueError(f"a must be a stack of square matrices (..., n, n) and x (..., n, c), "
                         f"got shapes {a.shape} and {x.shape}")
    n, c = a.shape[-1], x.shape[-1]
    work = np.array(a.reshape(-1, n, n), order="C")
    values = np.empty(work.shape[:2])
    projections = np.empty((work.shape[0], c, n))  # transposed: QL rotates its columns
    if work.size:
        _projections_all(work, np.ascontiguousarray(x.reshape(-1, n, c)), values, projections)
    return (values.reshape(a.shape[:-1]),
            np.swapaxes(projections, 1, 2).reshape(x.shape))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _projections_all(v: FloatArray, x: FloatArray, d: FloatArray, y: FloatArray) -> None:
    """Each v[b] (n, n) overwritten; d[b] (n,) its eigenvalues ascending, y[b] (c, n) the
    projections of x[b] (n, c) on its eigenvectors (column i: eigenvector i)."""
    n = v.shape[1]
    c = x.shape[2]
    e = np.empty(n)
    for b in range(v.shape[0]):
        # scaled by a power of two near its largest entry (exact), as LAPACK scales
        # matrices of extreme norm: no underflow in the squares of tiny entries
        biggest = 0.0
        for i in range(n):
            for j in range(i + 1):
                biggest = max(biggest, abs(v[b, i, j]))
        # 2^(e−1) ≤ biggest < 2^e: entries then in [0, 2), and 2^(e−1) finite up to 2^1023
        scale = math.ldexp(1.0, math.frexp(biggest)[1] - 1) if 0.0 < biggest < np.inf else 1.0
        for i in range(n):
            for j in range(n):
                v[b, i, j] /= scale
        _tred2(v[b], d[b], e)  # v[b] = Q, the Householder form T = Qᵀ A Q
        for k in range(c):
            for i in range(n):
                acc = 0.0
                for r in range(n):
                    acc += v[b, r, i] * x[b, r, k]
                y[b, k, i] = acc  # (Qᵀ x)_i
        for i in range(1, n):
            e[i - 1] = e[i]
        e[n - 1] = 0.0
        _implicit_ql(d[b], e, y[b], True, 0.0)  # P = Q G: Pᵀx = Gᵀ (Qᵀx), G's rotations
        for i in range(n - 1):  # ascending, the projections with them
            k = i
            p = d[b, i]
            for j in range(i + 1, n):
                if d[b, j] < p:
                    k = j
                    p = d[b, j]
            if k != i:
                d[b, k] = d[b, i]
                d[b, i] = p
                for r in range(c):
                    p = y[b, r, i]
                    y[b, r, i] = y[b, r, k]
                    y[b, r, k] = p
        for i in range(n):
            d[b, i] *= scale


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _tred2(v: FloatArray, d: FloatArray, e: FloatArray) -> None:
    """Householder tridiagonalisation of v (its lower triangle), the transformations
    accumulated in v; the diagonal into d, the subdiagonal into e[1:]."""
    n = v.shape[0]
    for j in range(n):
        d[j] = v[n - 1, j]
    for i in range(n - 1, 0, -1):
        scale = 0.0
        h = 0.0
        for k in range(i):
            scale += abs(d[k])
        if scale == 0.0:
            e[i] = d[i - 1]
            for j in range(i):
                d[j] = v[i - 1, j]
                v[i, j] = 0.0
                v[j, i] = 0.0
        else:
            for k in range(i):
                d[k] /= scale
                h += d[k] * d[k]
            f = d[i - 1]
            g = math.sqrt(h)
            if f > 0.0:
                g = -g
            e[i] = scale * g
            h -= f * g
            d[i - 1] = f - g
            for j in range(i):
                e[j] = 0.0
            for j in range(i):
                f = d[j]
                v[j, i] = f
                g = e[j] + v[j, j] * f
                for k in range(j + 1, i):
                    g += v[k, j] * d[k]
                    e[k] += v[k, j] * f
                e[j] = g
            f = 0.0
            for j in range(i):
                e[j] /= h
                f += e[j] * d[j]
            hh = f / (h + h)
            for j in range(i):
                e[j] -= hh * d[j]
            for j in range(i):
                f = d[j]
                g = e[j]
                for k in range(j, i):
                    v[k, j] -= f * e[k] + g * d[k]
                d[j] = v[i - 1, j]
                v[i, j] = 0.0
        d[i] = h
    for i in range(n - 1):  # accumulate the transformations
        v[n - 1, i] = v[i, i]
        v[i, i] = 1.0
        h = d[i + 1]
        if h != 0.0:
            for k in range(i + 1):
                d[k] = v[k, i + 1] / h
            for j in range(i + 1):
                g = 0.0
                for k in range(i + 1):
                    g += v[k, i + 1] * v[k, j]
                for k in range(i + 1):
                    v[k, j] -= g * d[k]
        for k in range(i + 1):
            v[k, i + 1] = 0.0
    for j in range(n):
        d[j] = v[n - 1, j]
        v[n - 1, j] = 0.0
    v[n - 1, n - 1] = 1.0
    e[0] = 0.0


# ---------------------------------------------------------------------------------------
# The largest eigenpairs of a definite pencil M x = θ K x (the rotating blade's own modes
# in the enriched basis' polynomial pool, 36 × 36): Cholesky K = L Lᵀ, the standard
# problem A = L⁻¹ M L⁻ᵀ reduced to tridiagonal T = Qᵀ A Q by Householder reflections
# (kept, not accumulated), all eigenvalues of T by implicit QL (values only), and only the
# wanted eigenvectors by inverse iteration on T, reflected back by Q and L⁻ᵀ. That is
# about 5n³/3 flops against LAPACK's ~9n³ for every eigenvector; the inner loops run
# along rows, so they vectorise without reassociation.

#: Inverse-iteration steps per eigenvector on T (the eigenvalue is accurate to rounding,
#: so the first step already gains a factor ~1/u; two more make it converge).
INVERSE_STEPS = 3
#: Eigenvectors whose eigenvalues lie within this fraction of ‖T‖ are re-orthogonalised
#: against each other (LAPACK ``dstein``'s criterion).
CLUSTER_FRACTION = 1e-3


def symmetric_top(a: FloatArray, count: int) -> tuple[FloatArray, FloatArray]:
    """The ``count`` largest eigenvalues (descending) and their orthonormal eigenvectors.

    Parameters
    ----------
    a : (B, n, n) symmetric matrices (both triangles are read)
    count : eigenpairs wanted, 1 <= count <= n

    Returns
    -------
    values (B, count) descending, vectors (B, n, count)
    """
    a = np.array(a, dtype=np.float64, order="C")
    if a.ndim != 3 or a.shape[1] != a.shape[2]:
        raise ValueError(f"a must be (B, n, n), got shape {a.shape}")
    n = a.shape[1]
    if not 1 <= count <= n:
        raise ValueError(f"count must be in 1..{n}, got {count}")
    values = np.empty((a.shape[0], count))
    vectors = np.empty((a.shape[0], n, count))
    _top_all(a, values, vectors)
    return values, vectors


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _top_all(a: FloatArray, values: FloatArray, vectors: FloatArray) -> None:
    n = a.shape[1]
    work = top_work(n)
    start = inverse_start(n, values.shape[1])
    for b in range(a.shape[0]):
        top_eigenpairs(a[b], work, start, values[b], vectors[b])


@numba.njit(cache=True, nogil=True)
def top_work(n: int) -> tuple[FloatArray, ...]:
    """Work vectors of :func:`top_eigenpairs`: twelve of length n, each its own allocation
    (views of one array would alias, and the compiler would not vectorise their loops)."""
    return (np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n),
            np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def inverse_start(n: int, count: int) -> FloatArray:
    """Start vectors (n, count) of inverse iteration: no special structure, a different
    one for every eigenvector (as LAPACK ``dstein`` starts from random vectors)."""
    start = np.empty((n, count))
    for i in range(n):
        for c in range(count):
            start[i, c] = 1.0 + 0.5 * math.sin(1.0 + 7.0 * i + 3.3 * c)
    return start


@numba.njit(cache=True, nogil=True, error_model="numpy")
def top_eigenpairs(a: FloatArray, work: tuple[FloatArray, ...], start: FloatArray,
                   values: FloatArray, vectors: FloatArray) -> float:
    """Largest eigenpairs of the symmetric a (n, n; both triangles read, destroyed).

    values (k,) descending, vectors (n, k) orthonormal; ``work`` from :func:`top_work`, ``start``
    (n, k) from :func:`inverse_start`. On return
    a holds the reflectors, work[0] and work[1] the tridiagonal T (diagonal, off-diagonal)
    of a / scale, and the scale is returned: a = scale · Q T Qᵀ (:func:`reflect`).
    """
    n = a.shape[0]
    count = values.shape[0]
    d, e, tau, p, w, all_values, y = work[0], work[1], work[2], work[3], work[4], work[5], work[6]
    biggest = 0.0
    for i in range(n):
        for j in range(n):
            biggest = max(biggest, abs(a[i, j]))
    scale = math.ldexp(1.0, math.frexp(biggest)[1] - 1) if 0.0 < biggest < np.inf else 1.0
    for i in range(n):
        for j in range(n):
            a[i, j] /= scale  # a division: 1/scale overflows for a subnormal scale
    _tridiagonalize(a, d, e, tau, p, w)
    # T is graded, large at the top (A's eigenvalues decay fast); QL wants the large
    # entries at the bottom (as LAPACK dsteqr chooses), so it runs on T reversed
    for i in range(n):
        all_values[i] = d[n - 1 - i]
        y[i] = e[n - 2 - i] if i < n - 1 else 0.0
    norm = 0.0
    for i in range(n):
        off = abs(e[i - 1]) if i > 0 else 0.0
        if i < n - 1:
            off += abs(e[i])
        norm = max(norm, abs(d[i]) + off)
    _tridiagonal_values(all_values, y, norm)  # ascending
    previous = np.inf
    for c in range(count):
        lam = all_values[n - 1 - c]
        values[c] = lam * scale
        # equal eigenvalues: shifts apart by 10 u‖T‖ (as LAPACK dstein), so the solves differ
        lam = min(lam, previous - 10.0 * 2.0 ** -52 * norm)
        previous = lam
        for i in range(n):
            w[i] = start[i, c]
        _inverse_iteration(work, lam, norm, c, vectors)
    reflect(a, tau, vectors, False, p)
    return scale


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _tridiagonalize(a: FloatArray, d: FloatArray, e: FloatArray, tau: FloatArray,
                    p: FloatArray, w: FloatArray) -> None:
    """Householder reduction of the symmetric a (n, n; both triangles) to tridiagonal form.

    On return d (n,) is the diagonal and e (n-1 used) the off-diagonal of T = Qᵀ a Q,
    Q = H_0 ⋯ H_{n−3}, H_k = I − τ_k v_k v_kᵀ acting on rows k+1.. with v_k stored in
    a[k, k+1:] (its first entry 1) and τ_k in tau[k].
    """
    n = a.shape[0]
    for k in range(n - 2):
        m = n - k - 1
        alpha = a[k, k + 1]
        tail = 0.0
        for i in range(k + 2, n):
            tail += a[k, i] * a[k, i]
        d[k] = a[k, k]
        if tail == 0.0:
            tau[k] = 0.0
            e[k] = alpha
            continue
        beta = -math.copysign(math.sqrt(alpha * alpha + tail), alpha)
        tau[k] = (beta - alpha) / beta
        inv = 1.0 / (alpha - beta)
        a[k, k + 1] = 1.0
        for i in range(k + 2, n):
            a[k, i] *= inv
        e[k] = beta
        t = tau[k]
        # p = τ A₂₂ v as a sum of the rows of A₂₂ (symmetric), each scaled by v_j
        for i in range(m):
            p[i] = 0.0
        for j in range(m):
            vj = t * a[k, k + 1 + j]
            row = k + 1 + j
            for i in range(m):
                p[i] += a[row, k + 1 + i] * vj
        pv = 0.0
        for i in range(m):
            pv += p[i] * a[k, k + 1 + i]
        half = 0.5 * t * pv
        for i in range(m):
            w[i] = p[i] - half * a[k, k + 1 + i]
        # A₂₂ −= v wᵀ + w vᵀ
        for i in range(m):
            vi = a[k, k + 1 + i]
            wi = w[i]
            row = k + 1 + i
            for j in range(m):
                a[row, k + 1 + j] -= vi * w[j] + wi * a[k, k + 1 + j]
    if n >= 2:
        d[n - 2] = a[n - 2, n - 2]
        e[n - 2] = a[n - 2, n - 1]
        tau[n - 2] = 0.0
    d[n - 1] = a[n - 1, n - 1]
    e[n - 1] = 0.0
    tau[n - 1] = 0.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def reflect(a: FloatArray, tau: FloatArray, y: FloatArray, transpose: bool, s: FloatArray
            ) -> None:
    """In place Y ← Q Y (or Qᵀ Y) for the columns of y (n, k), with the reflectors of
    :func:`_tridiagonalize`, all columns at once (the inner loops run along a row of y);
    s (≥ k) is work."""
    n, k = y.shape
    for step in range(n - 2):
        r = step if transpose else n - 3 - step
        t = tau[r]
        if t == 0.0:
            continue
        for c in range(k):
            s[c] = y[r + 1, c]
        for i in range(r + 2, n):
            v = a[r, i]
            for c in range(k):
                s[c] += v * y[i, c]
        for c in range(k):
            s[c] *= t
            y[r + 1, c] -= s[c]
        for i in range(r + 2, n):
            v = a[r, i]
            for c in range(k):
                y[i, c] -= s[c] * v


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _tridiagonal_values(d: FloatArray, e: FloatArray, norm: float) -> None:
    """Eigenvalues of the symmetric tridiagonal (d, off-diagonal e[:n−1]) into d,
    ascending (implicit QL without vectors, ``tql1``; e is destroyed), each to u·``norm``
    (‖T‖): an off-diagonal entry below that is negligible from the start, so the tiny
    eigenvalues of a graded matrix cost no iterations."""
    e[d.shape[0] - 1] = 0.0
    _implicit_ql(d, e, np.empty((1, 1)), False, norm)
    d.sort()


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _implicit_ql(d: FloatArray, e: FloatArray, v: FloatArray, vectors: bool, tst1: float
                 ) -> None:
    """Implicit QL with shifts on the tridiagonal (d, off-diagonal e[:n−1], e[n−1] = 0):
    the eigenvalues into d (unsorted), the rotations applied to the columns of v if
    ``vectors``. An off-diagonal entry is negligible below u·tst1, tst1 the running
    largest |d| + |e| (JAMA's relative test; start at ‖T‖ for an absolute one)."""
    n = d.shape[0]
    f = 0.0
    eps = 2.0 ** -52
    for ll in range(n):
        tst1 = max(tst1, abs(d[ll]) + abs(e[ll]))
        m = ll
        while m < n - 1 and not abs(e[m]) <= eps * tst1:  # find a negligible subdiagonal
            m += 1
        if m > ll:
            for _ in range(MAX_QL_ITERATIONS):
                g = d[ll]  # the shift, from the leading 2 × 2 block
                p = (d[ll + 1] - g) / (2.0 * e[ll])
                r = math.sqrt(p * p + 1.0) if abs(p) < 1e150 else abs(p)
                if p < 0.0:
                    r = -r
                d[ll] = e[ll] / (p + r)
                d[ll + 1] = e[ll] * (p + r)
                dl1 = d[ll + 1]
                h = g - d[ll]
                for i in range(ll + 2, n):
                    d[i] -= h
                f += h
                p = d[m]
                c = 1.0
                c2 = c
                c3 = c
                el1 = e[ll + 1]
                s = 0.0
                s2 = 0.0
                for i in range(m - 1, ll - 1, -1):
                    c3 = c2
                    c2 = c
                    s2 = s
                    g = c * e[i]
                    h = c * p
                    r = math.sqrt(p * p + e[i] * e[i])
                    if not 1e-150 < r < 1e150:  # the squares under- or overflowed
                        r = math.hypot(p, e[i])
                    e[i + 1] = s * r
                    s = e[i] / r
                    c = p / r
                    p = c * d[i] - s * g
                    d[i + 1] = h + s * (c * g + s * d[i])
                    if vectors:
                        for k in range(v.shape[0]):
                            h = v[k, i + 1]
                            v[k, i + 1] = s * v[k, i] + c * h
                            v[k, i] = c * v[k, i] - s * h
                p = -s * s2 * c3 * el1 * e[ll] / dl1
                e[ll] = s * p
                d[ll] = c * p
                if not abs(e[ll]) > eps * tst1:
                    break
        d[ll] += f
        e[ll] = 0.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def tridiagonal_factor(diag: FloatArray, off: FloatArray, dl: FloatArray, dd: FloatArray,
                       du: FloatArray, pivot: FloatArray, swap: FloatArray, tiny: float
                       ) -> bool:
    """LU with partial pivoting of the symmetric tridiagonal (diag, off-diagonal off[:n−1])
    (LAPACK ``dgttrf``): dd the reciprocal pivots, du and dl the first and second
    super-diagonals of U, pivot[i] the multiplier of step i and swap[i] = 1 where rows i
    and i + 1 were interchanged (else 0). A zero pivot becomes ``tiny``; with ``tiny`` = 0
    it stays, and the return value is False (the matrix is singular)."""
    n = diag.shape[0]
    for i in range(n):
        dd[i] = diag[i]
        du[i] = off[i] if i < n - 1 else 0.0
        dl[i] = 0.0
    regular = True
    sub = off[0] if n > 1 else 0.0
    for i in range(n - 1):
        if abs(dd[i]) >= abs(sub):
            if dd[i] == 0.0:
                dd[i] = tiny
            # nothing to eliminate below a zero sub-diagonal entry (as dgttrf)
            fact = sub / dd[i] if sub != 0.0 else 0.0
            dd[i + 1] -= fact * du[i]
            pivot[i] = fact
            swap[i] = 0.0
        else:
            fact = dd[i] / sub
            dd[i] = sub
            temp = dd[i + 1]
            dd[i + 1] = du[i] - fact * temp
            if i < n - 2:
                dl[i] = off[i + 1]
                du[i + 1] = -fact * dl[i]
            du[i] = temp
            pivot[i] = fact
            swap[i] = 1.0
        sub = off[i + 1] if i < n - 2 else 0.0
    if dd[n - 1] == 0.0:
        dd[n - 1] = tiny
    for i in range(n):
        if dd[i] == 0.0:
            regular = False
        dd[i] = 1.0 / dd[i]
    return regular


@numba.njit(cache=True, nogil=True, error_model="numpy")
def tridiagonal_solve(dl: FloatArray, dd: FloatArray, du: FloatArray, pivot: FloatArray,
                      swap: FloatArray, rhs: FloatArray) -> None:
    """Solve in place with the factors of :func:`tridiagonal_factor` (``dgttrs``)."""
    n = dd.shape[0]
    for i in range(n - 1):
        fact = pivot[i]
        if swap[i] != 0.0:  # rows i and i+1 were interchanged
            temp = rhs[i]
            rhs[i] = rhs[i + 1]
            rhs[i + 1] = temp - fact * rhs[i + 1]
        else:
            rhs[i + 1] -= fact * rhs[i]
    rhs[n - 1] *= dd[n - 1]
    if n > 1:
        rhs[n - 2] = (rhs[n - 2] - du[n - 2] * rhs[n - 1]) * dd[n - 2]
    for i in range(n - 3, -1, -1):
        rhs[i] = (rhs[i] - du[i] * rhs[i + 1] - dl[i] * rhs[i + 2]) * dd[i]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _inverse_iteration(work: tuple[FloatArray, ...], lam: float, norm: float, c: int,
                       vectors: FloatArray) -> None:
    """Eigenvector c of T (work[0], work[1]) for its eigenvalue ``lam`` into vectors[:, c],
    orthogonal to the earlier columns whose eigenvalues (work[5], ascending) are within
    CLUSTER_FRACTION·‖T‖; work[4] holds the start vector."""
    d, e, all_values, x, shifted = work[0], work[1], work[5], work[6], work[7]
    dl, dd, du, pivot, swap = work[8], work[9], work[10], work[3], work[11]
    n = d.shape[0]
    for i in range(n):
        x[i] = work[4][i]
        shifted[i] = d[i] - lam
    # T is scaled (‖T‖ ≥ 1, or T = 0, whose every vector is an eigenvector): a zero pivot
    # becomes u‖T‖, which T − λI has anyway within its rounding
    tridiagonal_factor(shifted, e, dl, dd, du, pivot, swap,
                       2.0 ** -52 * norm if norm > 0.0 else 1.0)
    for _ in range(INVERSE_STEPS):
        tridiagonal_solve(dl, dd, du, pivot, swap, x)
        for j in range(c):
            if abs(all_values[n - 1 - j] - lam) <= CLUSTER_FRACTION * norm:
                s = 0.0
                for i in range(n):
                    s += vectors[i, j] * x[i]
                for i in range(n):
                    x[i] -= s * vectors[i, j]
        size = 0.0
        for i in range(n):
            size = max(size, abs(x[i]))
        size = 1.0 / size  # to O(1) first: the solves grow x by up to 1/u
        s = 0.0
        for i in range(n):
            x[i] *= size
            s += x[i] * x[i]
        s = 1.0 / math.sqrt(s)
        for i in range(n):
            x[i] *= s
    for i in range(n):
        vectors[i, c] = x[i]
