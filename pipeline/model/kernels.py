"""Compiled per-root and per-design loops (numba): eigenvector loads and the SAFE scan.

The batched numpy routes of the model are vectorised across designs; a few mechanisms
work one root or one design at a time on short rows (a root's eigenvector from its
eigenvalue, the candidate (mode, engine order) pairs of one design tried in turn), where
numpy's per-call overhead dominates. They live here as ``@njit`` kernels, each with a
typed Python wrapper; the arithmetic is that of the numpy formulas they replaced
(:mod:`pipeline.model.secular`, :class:`pipeline.model.bending.CyclicLoads`,
:mod:`pipeline.model.excitation`), summed in another order (results agree to rounding).

No fastmath: the loops use inf / NaN sentinels. ``error_model="numpy"``: a division by
zero gives inf or NaN as in numpy (the formulas rely on it), not an exception.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from numba import njit

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
ComplexArray = npt.NDArray[np.complex128]



def _compiled(fn: Callable[..., Any]) -> Any:
    """``numba.njit``, cached on disk, with numpy's division semantics (no fastmath)."""
    return njit(cache=True, error_model="numpy")(fn)


_EPS = float(np.finfo(np.float64).eps)
#: Tolerance factor (units of roundoff times the matrix norm) for the deflation of the
#: secular solver (:mod:`pipeline.model.secular`) and the close poles rotated together here.
DEFLATION_FACTOR = 8.0
#: Newton steps refining each root relative to its nearest pole (eigenvectors).
REFINE_STEPS = 1
#: Singular values below this fraction of the largest are dropped when a group's load
#: vectors (each normalised) are orthonormalised (:mod:`pipeline.model.excitation`).
RANK_TOLERANCE = 1e-10


# --------------------------------------------------------------------------- root vectors


@_compiled
def root_projection(poles: FloatArray, weights: FloatArray, values: FloatArray,
                    project: FloatArray, root: int, out: FloatArray) -> None:
    """Projection of the unit eigenvector of one root of diag(δ) + z zᵀ.

    The eigenvector of root λ_k is v ∝ (diag(δ) − λ_k)⁻¹ z. Its differences δ_i − λ_k are
    computed relative to the nearest pole: poles sorted (stable), adjacent poles closer
    than the roundoff level rotated together (as LAPACK's dlaed2), the root re-expressed
    relative to its nearest pole δ_o and refined by :data:`REFINE_STEPS` safeguarded
    Newton steps on η(g − η) f(δ_o + η), so that they keep relative accuracy also next to
    a pole. A root on a pole (a zero weight) has the unit vector of that pole. Only the
    signs of z come from the problem (fold them into ``project``). The residual
    ‖(A − λ_k)v‖ = |f(λ_k)| ‖z‖ / ‖y‖ (f the secular function, y the unnormalised vector)
    is O(u‖A‖) since Σ z_i² / |δ_i − λ_k| ≤ ‖z‖ ‖y‖; the direction is accurate to u‖A‖
    over the gap to the neighbouring roots, as for any eigenvector. Unlike the
    eigenvectors of all roots at once (Gu & Eisenstat 1994: weights recomputed from every
    root) this costs O(d) per root, with no O(d²) step.

    Parameters
    ----------
    poles : (d,)
        Diagonal entries δ, any order.
    weights : (d,)
        z_i² ≥ 0.
    values : (d,)
        All eigenvalues, ascending.
    project : (d, c)
        Row i: what a unit amplitude of coordinate i contributes (sign of z_i included).
    root : int
        Which eigenvalue, 0-based.
    out : (c,)
        Filled with Σ_i project_i v_i.
    """
    d = poles.shape[0]
    c = project.shape[1]
    order = np.argsort(poles, kind="mergesort")
    delta = np.empty(d)
    w = np.empty(d)
    rows = np.empty((d, c))
    total = 0.0
    biggest = 0.0
    for j in range(d):
        delta[j] = poles[order[j]]
        w[j] = weights[order[j]]
        total += w[j]
        biggest = max(biggest, abs(delta[j]))
        for col in range(c):
            rows[j, col] = project[order[j], col]
    lam = values[root]
    # deflation of close poles (rotations in order, a weight may combine again)
    tol = 2.0 * DEFLATION_FACTOR * _EPS * (biggest + total)
    for k in range(d - 1):
        if delta[k + 1] - delta[k] <= tol:
            a = math.sqrt(w[k])
            b = math.sqrt(w[k + 1])
            rho = math.sqrt(a * a + b * b)
            if rho > 0.0:
                ca = a / rho
                cb = b / rho
                for col in range(c):
                    pk = rows[k, col]
                    pn = rows[k + 1, col]
                    rows[k, col] = cb * pk - ca * pn
                    rows[k + 1, col] = ca * pk + cb * pn
                w[k + 1] = rho * rho
                w[k] = 0.0
                if k == root:
                    lam = delta[k]
    # the root relative to its nearest pole δ_o (δ_n the other end of its interval)
    i = root
    up = min(i + 1, d - 1)
    lower = delta[i]
    upper = delta[up]
    top_root = i == d - 1
    to_upper = (abs(upper - lam) < abs(lam - lower)) and not top_root
    near = up if to_upper else i
    if to_upper:
        other = i
    elif top_root:
        other = max(d - 2, 0)
    else:
        other = up
    pole_o = delta[near]
    pole_n = delta[other]
    eta = lam - pole_o
    g = pole_n - pole_o
    w_o = w[near]
    w_n = 0.0 if other == near else w[other]
    lo_b = delta[near - 1] - pole_o if near > 0 else -np.inf
    hi_b = delta[near + 1] - pole_o if near < d - 1 else np.inf
    for _ in range(REFINE_STEPS):
        psi = 0.0
        dpsi = 0.0
        for j in range(d):
            if j == near or j == other:
                continue
            t = 1.0 / ((delta[j] - pole_o) - eta)
            psi += t * w[j]
            dpsi += (t * t) * w[j]
        span = eta * (g - eta)
        big_g = span * (1.0 + psi) - w_o * (g - eta) + w_n * eta
        slope = (g - 2.0 * eta) * (1.0 + psi) + span * dpsi + w_o + w_n
        new = eta - big_g / slope
        if np.isfinite(new) and new > lo_b and new < hi_b:
            eta = new
    # v ∝ (diag(δ) − λ)⁻¹ z, or the pole's unit vector
    y = np.empty(d)
    norm2 = 0.0
    for j in range(d):
        gap = (delta[j] - pole_o) - eta
        if gap == 0.0:
            for col in range(c):
                out[col] = rows[j, col]
            return
        y[j] = math.sqrt(w[j]) / gap
        norm2 += y[j] * y[j]
    norm = math.sqrt(norm2)
    if not norm > 0.0:
        norm = 1.0
    for col in range(c):
        out[col] = 0.0
    for j in range(d):
        yj = y[j] / norm
        for col in range(c):
            out[col] += yj * rows[j, col]


@_compiled
def _root_projections(poles: FloatArray, weights: FloatArray, values: FloatArray,
                      project: FloatArray, root: IntArray) -> FloatArray:
    """:func:`root_projection` of roots ``root`` (u, R) of problems (u, d): (u, R, c)."""
    u, n_roots = root.shape
    out = np.empty((u, n_roots, project.shape[2]))
    for p in range(u):
        for r in range(n_roots):
            root_projection(poles[p], weights[p], values[p], project[p], root[p, r], out[p, r])
    return out


def root_projections(poles: FloatArray, weights: FloatArray, values: FloatArray,
                     project: FloatArray, root: npt.NDArray[np.integer]) -> FloatArray:
    """Typed wrapper of :func:`root_projection` over problems (u, d) and roots (u, R).

    Returns
    -------
    array (u, R, c)
    """
    return _root_projections(
        np.ascontiguousarray(poles, dtype=np.float64),
        np.ascontiguousarray(weights, dtype=np.float64),
        np.ascontiguousarray(values, dtype=np.float64),
        np.ascontiguousarray(project, dtype=np.float64),
        np.ascontiguousarray(root, dtype=np.int64))


# --------------------------------------------------------------------------- cyclic loads


class CyclicArrays(NamedTuple):
    """What the loads of the cyclic solver's modes are computed from
    (:class:`pipeline.model.bending.CyclicLoads`): B designs, P harmonic problems."""

    theta: FloatArray  # (B, m, μ) poles of the path-mode blocks
    weight: FloatArray  # (B, m, μ) rank-one weights q_j(0)² (P_jᵀDP_j)_ii
    rows: FloatArray  # (B, m, μ) P_jᵀℓ with the sign of z_ji folded in
    q: FloatArray  # (m, m) path modes q_j(b), blades × modes
    owner: IntArray  # (P,) design of each problem
    h: IntArray  # (P,) harmonic
    n_packets: IntArray  # (P,)
    values: FloatArray  # (P, mμ) ascending eigenvalues
    n_roots: int  # roots with loads per problem
    standing_row: IntArray  # (P,) row of a standing problem in its standing arrays
    solved_zero: FloatArray  # (S0, a0) active roots of the h = 0 problems
    order_zero: IntArray  # (S0, mμ) their merge order (active roots, then free poles)
    solved_half: FloatArray  # (S1, a1) the same for h = n_p/2
    order_half: IntArray  # (S1, mμ)


@_compiled
def cyclic_load(theta: FloatArray, weight: FloatArray, rows: FloatArray, q: FloatArray,
                owner: IntArray, h: IntArray, n_packets: IntArray, values: FloatArray,
                standing_row: IntArray, solved_zero: FloatArray, order_zero: IntArray,
                solved_half: FloatArray, order_half: IntArray, problem: int, root: int,
                out: ComplexArray) -> None:
    """Loads c (m,) of blades 0..m−1 of packet 0 in root ``root`` of harmonic problem
    ``problem``: the travelling wave of class h (:class:`pipeline.model.bending.CyclicLoads`).

    General harmonics: the rank-one eigenvector y_ji ∝ u_ji / (Θ_ji − λ) in path-mode
    coordinates (:func:`root_projection`), each path mode's amplitude turned by the phase
    of (−1)^j − z, z = e^{2πih/n_p}, then c_b = Σ_j q_j(b) Σ_i (P_jᵀℓ)_i y_ji. Standing
    harmonics (h = 0, n_p/2): free poles are path mode j alone (no sign), the active
    roots come from their own rank-one problem (sign −1 for h = 0).

    Parameters
    ----------
    theta, weight, rows, q, owner, h, n_packets, values, standing_row, solved_zero,
    order_zero, solved_half, order_half : the fields of :class:`CyclicArrays`
    problem, root : which root of which problem (root < n_roots)
    out : (m,) complex, filled
    """
    m, mu = theta.shape[1], theta.shape[2]
    d = m * mu
    own = owner[problem]
    hp = h[problem]
    npk = n_packets[problem]
    picked = np.zeros(m)
    if hp == 0 or 2 * hp == npk:
        zero_h = hp == 0
        srow = standing_row[problem]
        if zero_h:
            solved = solved_zero[srow]
            order = order_zero[srow]
        else:
            solved = solved_half[srow]
            order = order_half[srow]
        n_active = solved.shape[0]
        src = order[root]
        if src >= n_active:  # a free pole: path mode j alone
            f = src - n_active
            count = 0
            for j in range(m):
                if (j % 2 == 1) == zero_h:  # active
                    continue
                if f < count + mu:
                    picked[j] = abs(rows[own, j, f - count])
                    break
                count += mu
        else:
            poles = np.empty(n_active)
            wts = np.empty(n_active)
            project = np.zeros((n_active, m))
            at = 0
            for j in range(m):
                if (j % 2 == 1) != zero_h:  # inactive
                    continue
                for i in range(mu):
                    poles[at] = theta[own, j, i]
                    wts[at] = 4.0 * weight[own, j, i]
                    project[at, j] = rows[own, j, i]
                    at += 1
            root_projection(poles, wts, solved, project, src, picked)
            sign = -1.0 if zero_h else 1.0
            for j in range(m):
                picked[j] = sign * picked[j]
        for b in range(m):
            acc = 0.0
            for j in range(m):
                acc += picked[j] * q[b, j]
            out[b] = acc
        return
    s2 = math.sin(np.pi * hp / npk) ** 2
    poles = np.empty(d)
    wts = np.empty(d)
    project = np.zeros((d, m))
    for j in range(m):
        scale = 4.0 * (s2 if j % 2 == 0 else 1.0 - s2)
        for i in range(mu):
            poles[j * mu + i] = theta[own, j, i]
            wts[j * mu + i] = weight[own, j, i] * scale
            project[j * mu + i, j] = rows[own, j, i]
    root_projection(poles, wts, values[problem], project, root, picked)
    angle = 2.0 * np.pi * hp / npk
    z = complex(math.cos(angle), math.sin(angle))
    for b in range(m):
        out[b] = 0.0
    for j in range(m):
        phase = (1.0 if j % 2 == 0 else -1.0) - z
        turned = picked[j] * (phase / abs(phase))
        for b in range(m):
            out[b] += turned * q[b, j]


def _source(a: CyclicArrays) -> tuple[np.ndarray, ...]:
    return (a.theta, a.weight, a.rows, a.q, a.owner, a.h, a.n_packets, a.values,
            a.standing_row, a.solved_zero, a.order_zero, a.solved_half, a.order_half)


@_compiled
def merged_sources(merge_order: IntArray, d: int, n_packets: int, src: IntArray,
                   second: BoolArray) -> None:
    """Where each position of a design's merged spectrum comes from.

    Parameters
    ----------
    merge_order : (H·d,)
        The sort order of the design's harmonic values h·d + root
        (:func:`pipeline.model.bending._merged_spectrum`); harmonics other than 0 and
        n_p/2 occur twice in the spectrum, the copy second being the mirror image.
    d, n_packets : problem size mμ, n_p
    src, second : (n_p·d,)
        Filled: the flat index h·d + root of each position, and whether it is the second
        copy.
    """
    pos = 0
    for j in range(merge_order.shape[0]):
        o = merge_order[j]
        hh = o // d
        copies = 1 if hh == 0 or 2 * hh == n_packets else 2
        for c in range(copies):
            src[pos] = o
            second[pos] = c == 1
            pos += 1


@_compiled
def mode_load(theta: FloatArray, weight: FloatArray, rows: FloatArray, q: FloatArray,
              owner: IntArray, h: IntArray, n_packets: IntArray, values: FloatArray,
              standing_row: IntArray, solved_zero: FloatArray, order_zero: IntArray,
              solved_half: FloatArray, order_half: IntArray, n_roots: int, first: int,
              src: int, second: bool, out: ComplexArray) -> None:
    """Loads (m,) of the merged-spectrum mode copying flat value ``src`` = h·d + root of
    the design whose harmonic 0 is problem ``first``: :func:`cyclic_load`, conjugated
    for the second copy (class n_p − h); NaN for roots without loads (≥ ``n_roots``)."""
    d = theta.shape[1] * theta.shape[2]
    root = src % d
    if root >= n_roots:
        for x in range(out.shape[0]):
            out[x] = np.nan + 0.0j
        return
    cyclic_load(theta, weight, rows, q, owner, h, n_packets, values, standing_row,
                solved_zero, order_zero, solved_half, order_half, first + src // d, root, out)
    if second:
        for x in range(out.shape[0]):
            out[x] = out[x].conjugate()


@_compiled
def _part_loads(theta: FloatArray, weight: FloatArray, rows: FloatArray, q: FloatArray,
                owner: IntArray, h: IntArray, n_packets: IntArray, values: FloatArray,
                standing_row: IntArray, solved_zero: FloatArray, order_zero: IntArray,
                solved_half: FloatArray, order_half: IntArray, n_roots: int,
                first: IntArray, merge_order: IntArray, part_packets: int, row: IntArray,
                position: IntArray, sequence: IntArray) -> ComplexArray:
    """:func:`mode_load` of requests (row, position), visited in ``sequence`` (sorted by
    row, so each row's merged sources are found once): (u, m)."""
    m = theta.shape[1]
    d = m * theta.shape[2]
    out = np.empty((row.shape[0], m), dtype=np.complex128)
    n_modes = merge_order.shape[1] * 2
    src = np.empty(n_modes, dtype=np.int64)
    second = np.empty(n_modes, dtype=np.bool_)
    last = -1
    for r in sequence:
        if row[r] != last:
            last = row[r]
            merged_sources(merge_order[last], d, part_packets, src, second)
        p = position[r]
        mode_load(theta, weight, rows, q, owner, h, n_packets, values, standing_row,
                  solved_zero, order_zero, solved_half, order_half, n_roots, first[last],
                  src[p], second[p], out[r])
    return out


def part_loads(arrays: CyclicArrays, first: IntArray, merge_order: IntArray, n_packets: int,
               row: IntArray, position: IntArray) -> ComplexArray:
    """Loads (u, m) of modes ``position`` (u,) of the merged spectra of designs ``row`` (u,)
    of one n_p (:class:`pipeline.model.bending.CyclicPart`): designs whose harmonic 0 is
    problem ``first`` and whose spectrum is merged by ``merge_order`` (b, H·mμ)."""
    row = np.ascontiguousarray(row, dtype=np.int64)
    return _part_loads(
        *_source(arrays), int(arrays.n_roots), np.ascontiguousarray(first, dtype=np.int64),
        np.ascontiguousarray(merge_order, dtype=np.int64), int(n_packets), row,
        np.ascontiguousarray(position, dtype=np.int64),
        np.argsort(row, kind="stable").astype(np.int64))


class ScanSource(NamedTuple):
    """The loads of some designs for :func:`excited_scan`: stored (b, N, m), or the
    cyclic arrays of their solver with each design's harmonic-0 problem ``first`` (b,)
    and merge order (b, H·mμ) (:class:`pipeline.model.bending.CyclicPart`)."""

    loads: CyclicArrays | ComplexArray
    first: IntArray | None = None
    merge_order: IntArray | None = None


@_compiled
def _merge_harmonics(flat: FloatArray, order: IntArray, d: int, m: int, n_packets: int,
                     eigenvalue: FloatArray, harmonic: IntArray, set_: IntArray,
                     cls: IntArray) -> None:
    """Fill the outputs of :func:`merge_harmonics` from the values in sorted ``order``."""
    width = n_packets * d
    src = np.empty(width, dtype=np.int64)
    second = np.empty(width, dtype=np.bool_)
    for i in range(flat.shape[0]):
        merged_sources(order[i], d, n_packets, src, second)
        for pos in range(width):
            o = src[pos]
            hh = o // d
            eigenvalue[i, pos] = flat[i, o]
            harmonic[i, pos] = hh
            set_[i, pos] = (o % d) // m + 1
            cls[i, pos] = n_packets - hh if second[pos] else hh


def merge_harmonics(values: FloatArray, n_packets: int, m: int
                    ) -> tuple[FloatArray, IntArray, IntArray, IntArray, IntArray]:
    """The n_p·d values of each design from its harmonics 0..⌊n_p/2⌋, ascending.

    The stable sort of the flattened rows (ties to the lower harmonic, then the lower
    root), each value written once for h = 0 and n_p/2 and twice in a row otherwise (the
    second copy the mirror image).

    Parameters
    ----------
    values : (b, H, d)
        Eigenvalues of harmonic h, ascending along d (d = mμ).
    n_packets, m : n_p and blades per packet

    Returns
    -------
    eigenvalue, harmonic, set : (b, n_p·d) each (the set of root r is r // m + 1);
    order : (b, H·d), the merge order of the flattened values (h·d + root);
    class : (b, n_p·d), the load class h of a first copy, n_p − h of a second
    """
    b, n_harm, d = values.shape
    if n_harm != n_packets // 2 + 1 or d % m:
        raise ValueError(f"values must be (b, n_p // 2 + 1, m·μ) = (b, {n_packets // 2 + 1}, "
                         f"{m}·μ), got {values.shape}")
    flat = np.ascontiguousarray(values.reshape(b, -1), dtype=np.float64)
    # numpy's stable sort (timsort) merges the H ascending runs of each row
    order = np.argsort(flat, axis=1, kind="stable")
    width = n_packets * d
    eigenvalue = np.empty((b, width))
    harmonic = np.empty((b, width), dtype=np.int64)
    set_ = np.empty((b, width), dtype=np.int64)
    cls = np.empty((b, width), dtype=np.int64)
    _merge_harmonics(flat, order, int(d), int(m), int(n_packets), eigenvalue, harmonic, set_,
                     cls)
    return eigenvalue, harmonic, set_, order, cls


# --------------------------------------------------------------------------- force factors


@_compiled
def group_force(loads: ComplexArray, n_blades: int, order: int) -> float:
    """F_k of a group of modes of one load class from their packet loads
    (:mod:`pipeline.model.excitation`).

    One mode: |⟨c, g_k⟩| / ‖c‖, g_kb = e^{−2πikb/n}/√m; several: the length of the
    projection of g_k onto the span of the loads (each normalised, orthonormalised by an
    SVD, singular values below :data:`RANK_TOLERANCE` of the
    largest dropped). Capped at 1.

    Parameters
    ----------
    loads : (G, m) complex
        The packet loads of the group's modes of class k mod n_p (G ≥ 1).
    n_blades : int
        n.
    order : int
        Engine order k.

    Returns
    -------
    float
        F_k in [0, 1] (NaN if a single mode's loads are NaN).
    """
    count, m = loads.shape
    g = np.empty(m, dtype=np.complex128)
    root_m = math.sqrt(m)
    for b in range(m):
        angle = -2.0 * np.pi * order * b / n_blades
        g[b] = complex(math.cos(angle), math.sin(angle)) / root_m
    if count == 1:
        re = 0.0
        im = 0.0
        prod = 0.0j
        for b in range(m):
            c = loads[0, b]
            re += c.real * c.real
            im += c.imag * c.imag
            prod += c * g[b].conjugate()
        norm = math.sqrt(re + im)
        if not np.isfinite(norm):
            return np.nan
        if not norm > 0.0:
            return 0.0
        amp = abs(prod) / norm
        return math.sqrt(min(amp * amp, 1.0))
    norms = np.empty(count)
    kept = 0
    for r in range(count):
        norm2 = 0.0
        for b in range(m):
            norm2 += loads[r, b].real ** 2 + loads[r, b].imag ** 2
        norms[r] = math.sqrt(norm2)
        if norms[r] > 0.0:
            kept += 1
    if kept == 0:
        return 0.0
    vectors = np.empty((m, kept), dtype=np.complex128)
    col = 0
    for r in range(count):
        if norms[r] > 0.0:
            for b in range(m):
                vectors[b, col] = loads[r, b] / norms[r]
            col += 1
    u, sv, _ = np.linalg.svd(vectors, full_matrices=False)
    total = 0.0
    for col in range(sv.shape[0]):
        if sv[col] > RANK_TOLERANCE * sv[0]:
            acc = 0.0j
            for b in range(m):
                acc += u[b, col].conjugate() * g[b]
            total += acc.real * acc.real + acc.imag * acc.imag
    return math.sqrt(min(total, 1.0))


@_compiled
def _packet_factors(c: ComplexArray, cls: IntArray, labels: IntArray, n_blades: IntArray,
                    n_packets: IntArray, orders: IntArray, out: FloatArray) -> None:
    """Fill ``out`` (b, N, K) as :func:`packet_factors`."""
    b, n_modes, m = c.shape
    members = np.empty((n_modes, m), dtype=np.complex128)
    valid = np.empty(n_modes, dtype=np.bool_)
    for i in range(b):
        for j in range(n_modes):
            ok = True
            for blade in range(m):
                if not np.isfinite(c[i, j, blade]):
                    ok = False
            valid[j] = ok
        start = 0
        while start < n_modes:
            end = start + 1
            while end < n_modes and labels[i, end] == labels[i, start]:
                end += 1
            for ki in range(orders.shape[0]):
                target = orders[ki] % n_packets[i]  # the class order k excites
                count = 0
                for j in range(start, end):
                    if valid[j] and cls[i, j] == target:
                        members[count] = c[i, j]
                        count += 1
                factor = group_force(members[:count], n_blades[i], orders[ki]) if count else 0.0
                for j in range(start, end):
                    out[i, j, ki] = factor if valid[j] else np.nan
            start = end


def packet_factors(c: ComplexArray, cls: IntArray, labels: IntArray, n_blades: IntArray,
                   n_packets: IntArray, orders: IntArray) -> FloatArray:
    """F_k of every mode's group from packet loads (:func:`group_force` per group).

    Parameters
    ----------
    c : (b, N, m) complex
        Packet loads; NaN rows for modes without loads.
    cls : (b, N)
        Load class of each mode.
    labels : (b, N)
        Group labels, non-decreasing along each row
        (:func:`pipeline.model.excitation.mode_groups`).
    n_blades, n_packets : (b,)
    orders : (K,) engine orders

    Returns
    -------
    array (b, N, K): F_k of each mode's group (its modes of class k mod n_p with loads),
    0 where the group has none; NaN for modes without loads
    """
    b, n_modes, _ = c.shape
    out = np.empty((b, n_modes, orders.shape[0]))
    _packet_factors(np.ascontiguousarray(c, dtype=np.complex128),
                    np.ascontiguousarray(cls, dtype=np.int64),
                    np.ascontiguousarray(labels, dtype=np.int64),
                    np.ascontiguousarray(n_blades, dtype=np.int64),
                    np.ascontiguousarray(n_packets, dtype=np.int64),
                    np.ascontiguousarray(orders, dtype=np.int64), out)
    return out


# --------------------------------------------------------------------------- SAFE scan


@_compiled
def _excited_scan(
    f_stored: FloatArray, position: IntArray, labels: IntArray, cls: IntArray,
    have: BoolArray, speed: FloatArray, orders: IntArray, n_blades: IntArray,
    n_packets: IntArray, threshold: float, force_tolerance: float, stored: ComplexArray,
    theta: FloatArray, weight: FloatArray, rows: FloatArray,
    q: FloatArray, owner: IntArray, h: IntArray, prob_packets: IntArray, values: FloatArray,
    standing_row: IntArray, solved_zero: FloatArray, order_zero: IntArray,
    solved_half: FloatArray, order_half: IntArray, n_roots: int, first: IntArray,
    merge_order: IntArray, margin: FloatArray, order_out: IntArray, mode_out: IntArray,
    force_out: FloatArray,
) -> None:
    """The SAFE margin of b designs, trying their candidate pairs one after the other.

    See :func:`excited_scan` (the wrapper) for the rule; the loads of a design's modes
    come from ``stored`` (b, N, m) when it has rows, else from the cyclic arrays
    (:func:`cyclic_load`) through the merge order of each design's spectrum, computed
    only for the groups tried (and once per mode).
    """
    b, width = position.shape
    n_modes = labels.shape[1]
    n_k = orders.shape[0]
    use_stored = stored.shape[0] > 0
    m = stored.shape[2] if use_stored else theta.shape[1]
    d = theta.shape[1] * theta.shape[2]
    rel = np.empty((width, n_k))
    best_k = np.empty(width, dtype=np.int64)
    best_rel = np.empty(width)
    start = np.empty(n_modes + 1, dtype=np.int64)  # start[g]: first mode of group g
    done = np.zeros(n_modes, dtype=np.bool_)
    cache = np.empty((n_modes, m), dtype=np.complex128)
    src = np.empty(n_modes, dtype=np.int64)
    second = np.empty(n_modes, dtype=np.bool_)
    members = np.empty((n_modes, m), dtype=np.complex128)
    k_class = np.empty(n_k, dtype=np.int64)
    for i in range(b):
        npk = n_packets[i]
        for j in range(n_k):
            k_class[j] = orders[j] % npk
        group = labels[i]  # non-decreasing from 0 (excitation.mode_groups)
        for n in range(n_modes):
            if n == 0 or group[n] != group[n - 1]:
                start[group[n]] = n
            done[n] = False
        if n_modes:
            start[group[n_modes - 1] + 1] = n_modes
        if not use_stored:  # merged position -> (h·d + root, mirror copy) of the design
            merged_sources(merge_order[i], d, npk, src, second)
        any_positive = False
        for col in range(width):
            f = f_stored[i, col]
            if f > 0.0:
                any_positive = True
            p = position[i, col]
            candidate = p >= 0 and f > 0.0 and have[i, max(p, 0)]
            best_k[col] = 0
            best_rel[col] = np.inf
            gi = group[max(p, 0)]
            for j in range(n_k):
                pair = candidate
                if pair and threshold > 0.0:
                    pair = False
                    for n in range(start[gi], start[gi + 1]):
                        if have[i, n] and cls[i, n] == k_class[j]:
                            pair = True
                            break
                value = abs(f - orders[j] * speed[i]) / f if pair else np.inf
                rel[col, j] = value
                if value < best_rel[col]:
                    best_rel[col] = value
                    best_k[col] = j
        margin[i] = np.inf if any_positive else np.nan
        order_out[i] = 0
        mode_out[i] = -1
        force_out[i] = np.nan
        while width > 0:
            col = 0
            for cc in range(1, width):
                if best_rel[cc] < best_rel[col]:
                    col = cc
            best = best_rel[col]
            if not np.isfinite(best):
                break
            ki = best_k[col]
            at = position[i, col]
            gi = group[at]
            t = k_class[ki]
            count = 0
            for n in range(start[gi], start[gi + 1]):
                if not (have[i, n] and cls[i, n] == t):
                    continue
                if not done[n]:
                    if use_stored:
                        for x in range(m):
                            cache[n, x] = stored[i, n, x]
                    else:
                        mode_load(theta, weight, rows, q, owner, h, prob_packets, values,
                                  standing_row, solved_zero, order_zero, solved_half,
                                  order_half, n_roots, first[i], src[n], second[n], cache[n])
                    done[n] = True
                for x in range(m):
                    members[count, x] = cache[n, x]
                count += 1
            factor = group_force(members[:count], n_blades[i], orders[ki]) if count else 0.0
            if factor >= threshold - force_tolerance:
                margin[i] = best
                order_out[i] = orders[ki]
                mode_out[i] = col
                force_out[i] = factor
                break
            # the group has one F_k: its other stored modes drop out at that order
            for cc in range(width):
                p = position[i, cc]
                if p < 0 or group[p] != gi:
                    continue
                rel[cc, ki] = np.inf
                best_k[cc] = 0
                best_rel[cc] = rel[cc, 0]
                for j in range(1, n_k):
                    if rel[cc, j] < best_rel[cc]:
                        best_rel[cc] = rel[cc, j]
                        best_k[cc] = j


class ScanResult(NamedTuple):
    """margin, order, mode, force of each design (:func:`excited_scan`)."""

    margin: FloatArray
    order: IntArray
    mode: IntArray
    force: FloatArray


def excited_scan(
    f_stored: FloatArray, position: IntArray, labels: IntArray, cls: IntArray,
    have: BoolArray, speed: FloatArray, orders: IntArray, n_blades: IntArray,
    n_packets: IntArray, threshold: float, force_tolerance: float, source: ScanSource,
) -> ScanResult:
    """SAFE margin of b designs of equal spectrum length N from few force factors.

    For each design: the candidate pairs (stored mode with f > 0 and loads, engine order
    k) are those whose mode's group has a mode with loads of class k mod n_p (every
    candidate mode at threshold 0); at distance |f − k·γ| / f. The pair of least
    distance (lowest mode, then lowest order on ties) is tried: its group's F_k
    (:func:`group_force` over the group's modes of that class) at or above
    ``threshold − force_tolerance`` makes it the result; otherwise the group's stored
    modes drop out at that order and the next pair is tried.

    Parameters
    ----------
    f_stored : (b, S) stored frequencies, NaN padding
    position : (b, S) position in the spectrum of each stored mode, −1 padding
    labels, cls, have : (b, N) group labels (:func:`pipeline.model.excitation.mode_groups`),
        load classes, modes with loads
    speed : (b,); orders : (K,); n_blades, n_packets : (b,)
    threshold, force_tolerance : as in :mod:`pipeline.model.excitation`
    source : the designs' loads (:class:`ScanSource`)

    Returns
    -------
    ScanResult of (b,) arrays: margin (+inf: none excited, NaN: no positive frequency),
    order (0 if none), mode (column of ``f_stored``, −1 if none), force (NaN if none)
    """
    b = position.shape[0]
    margin = np.empty(b)
    order = np.empty(b, dtype=np.int64)
    mode = np.empty(b, dtype=np.int64)
    force = np.empty(b)
    first, merge_order = source.first, source.merge_order
    if isinstance(source.loads, CyclicArrays):
        assert first is not None and merge_order is not None
        stored = np.empty((0, 0, 0), dtype=np.complex128)
        arrays = _source(source.loads)
        n_roots = source.loads.n_roots
    else:
        stored = np.ascontiguousarray(source.loads, dtype=np.complex128)
        arrays = _source(_EMPTY)
        n_roots = 0
        first = np.zeros(b, dtype=np.int64)
        merge_order = np.zeros((b, 0), dtype=np.int64)
    _excited_scan(
        np.ascontiguousarray(f_stored, dtype=np.float64),
        np.ascontiguousarray(position, dtype=np.int64),
        np.ascontiguousarray(labels, dtype=np.int64), np.ascontiguousarray(cls, dtype=np.int64),
        np.ascontiguousarray(have, dtype=np.bool_), np.ascontiguousarray(speed, dtype=np.float64),
        np.ascontiguousarray(orders, dtype=np.int64),
        np.ascontiguousarray(n_blades, dtype=np.int64),
        np.ascontiguousarray(n_packets, dtype=np.int64), float(threshold),
        float(force_tolerance), stored, *arrays, int(n_roots),
        np.ascontiguousarray(first, dtype=np.int64),
        np.ascontiguousarray(merge_order, dtype=np.int64), margin, order, mode, force)
    return ScanResult(margin, order, mode, force)


_EMPTY = CyclicArrays(
    theta=np.zeros((0, 1, 1)), weight=np.zeros((0, 1, 1)), rows=np.zeros((0, 1, 1)),
    q=np.zeros((1, 1)), owner=np.zeros(0, dtype=np.int64), h=np.zeros(0, dtype=np.int64),
    n_packets=np.zeros(0, dtype=np.int64), values=np.zeros((0, 1)), n_roots=0,
    standing_row=np.zeros(0, dtype=np.int64), solved_zero=np.zeros((0, 0)),
    order_zero=np.zeros((0, 1), dtype=np.int64), solved_half=np.zeros((0, 0)),
    order_half=np.zeros((0, 1), dtype=np.int64))
