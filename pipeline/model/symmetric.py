"""Eigen-decomposition of many small symmetric matrices (compiled).

The packet blocks B_j (μ × μ with μ = 5-9, m of them per design) are too small for
LAPACK: ``numpy.linalg.eigh`` spends about 2.1 µs on a 5 × 5 matrix, mostly in its
driver's set-up. Here each matrix is reduced to tridiagonal form by Householder
reflections, accumulated (EISPACK ``tred2``), and the tridiagonal matrix is diagonalised
by the implicit QL method with shifts (``tql2``), as in Wilkinson & Reinsch, *Handbook
for Automatic Computation* II (1971), in the form of the public-domain JAMA library.
Both steps are backward stable: eigenvalues within a few units of roundoff times ‖B‖ of
LAPACK's, eigenvectors orthonormal to working accuracy (the tests hold both).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: QL iterations allowed per eigenvalue (about two are needed; NaN input stops at once).
MAX_QL_ITERATIONS = 60


def symmetric_eigh(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Eigenvalues (ascending) and orthonormal eigenvectors of a stack of symmetric matrices.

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
    n = a.shape[-1]
    vectors = np.array(a.reshape(-1, n, n), order="C")  # overwritten by the vectors
    values = np.empty(vectors.shape[:2])
    if vectors.size:
        _eigh_all(vectors, values)
    return values.reshape(a.shape[:-1]), vectors.reshape(a.shape)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _eigh_all(v: FloatArray, d: FloatArray) -> None:
    """In place: each v[b] (n, n) -> its eigenvectors, d[b] (n,) its eigenvalues ascending."""
    n = v.shape[1]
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
        _tred2(v[b], d[b], e)
        _tql2(v[b], d[b], e)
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


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _tql2(v: FloatArray, d: FloatArray, e: FloatArray) -> None:
    """Implicit QL on the tridiagonal (d, e[1:]), the rotations applied to the columns of
    v; then the eigenvalues sorted ascending with their vectors."""
    n = v.shape[0]
    for i in range(1, n):
        e[i - 1] = e[i]
    e[n - 1] = 0.0
    f = 0.0
    tst1 = 0.0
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
                r = math.hypot(p, 1.0)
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
                    r = math.hypot(p, e[i])
                    e[i + 1] = s * r
                    s = e[i] / r
                    c = p / r
                    p = c * d[i] - s * g
                    d[i + 1] = h + s * (c * g + s * d[i])
                    for k in range(n):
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
    for i in range(n - 1):  # ascending, the vectors with them
        k = i
        p = d[i]
        for j in range(i + 1, n):
            if d[j] < p:
                k = j
                p = d[j]
        if k != i:
            d[k] = d[i]
            d[i] = p
            for j in range(n):
                p = v[j, i]
                v[j, i] = v[j, k]
                v[j, k] = p
