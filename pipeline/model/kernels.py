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

from pipeline._arrays import BoolArray, ComplexArray, FloatArray, IntArray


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
def stable_argsort(x: FloatArray, order: IntArray) -> None:
    """Stable ascending order of x into ``order[:len(x)]`` (insertion sort: short rows,
    often sorted in runs, and no allocation)."""
    for i in range(x.shape[0]):
        j = i
        while j > 0 and x[order[j - 1]] > x[i]:
            order[j] = order[j - 1]
            j -= 1
        order[j] = i


@_compiled
def root_vector(poles: FloatArray, weights: FloatArray, values: FloatArray, root: int,
                y: FloatArray, work: FloatArray, order: IntArray) -> None:
    """Unit eigenvector of one root of diag(δ) + z zᵀ, for z ≥ 0 (fold the signs of z into
    what it is projected on).

    The eigenvector of root λ_k is v ∝ (diag(δ) − λ_k)⁻¹ z. Its differences δ_i − λ_k are
    computed relative to the nearest pole: poles sorted (stable), adjacent poles closer
    than the roundoff level rotated together (as LAPACK's dlaed2), the root re-expressed
    relative to its nearest pole δ_o and refined by :data:`REFINE_STEPS` safeguarded
    Newton steps on η(g − η) f(δ_o + η), so that they keep relative accuracy also next to
    a pole. A root on a pole (a zero weight) has the unit vector of that pole (in the
    rotated coordinates). The residual ‖(A − λ_k)v‖ = |f(λ_k)| ‖z‖ / ‖y‖ (f the secular
    function, y the unnormalised vector) is O(u‖A‖) since Σ z_i² / |δ_i − λ_k| ≤ ‖z‖ ‖y‖;
    the direction is accurate to u‖A‖ over the gap to the neighbouring roots, as for any
    eigenvector. Unlike the eigenvectors of all roots at once (Gu & Eisenstat 1994: weights
    recomputed from every root) this costs O(d) per root beyond sorting its poles (an
    insertion sort, allocation-free: O(d) for poles that come sorted, up to O(d²) when the
    path-mode blocks interleave, still below the former dense projection for d ≤ 100).

    Parameters
    ----------
    poles : (d,)
        Diagonal entries δ, any order.
    weights : (d,)
        z_i² ≥ 0.
    values : (≥ root + 1,)
        The eigenvalues, ascending (all of them, or only the lowest; only
        ``values[root]`` is read).
    root : int
        Which eigenvalue, 0-based.
    y : (d,)
        Filled with the unit eigenvector, in the order of ``poles``.
    work : (≥ 5, ≥ d), order : (≥ d,) int
        Scratch (nothing is allocated here: this runs once per root).
    """
    d = poles.shape[0]
    stable_argsort(poles, order)
    delta = work[0]
    w = work[1]
    turn_a = work[2]
    turn_b = work[3]
    v = work[4]
    total = 0.0
    biggest = 0.0
    for j in range(d):
        delta[j] = poles[order[j]]
        w[j] = weights[order[j]]
        total += w[j]
        biggest = max(biggest, abs(delta[j]))
    lam = values[root]
    # deflation of close poles (rotations in order, a weight may combine again); the
    # rotation (c_a, c_b) of pair (k, k+1) is kept to turn the vector back at the end
    tol = 2.0 * DEFLATION_FACTOR * _EPS * (biggest + total)
    for k in range(d):
        turn_a[k] = 0.0
        turn_b[k] = 1.0
    for k in range(d - 1):
        if delta[k + 1] - delta[k] <= tol:
            a = math.sqrt(w[k])
            b = math.sqrt(w[k + 1])
            rho = math.sqrt(a * a + b * b)
            if rho > 0.0:
                turn_a[k] = a / rho
                turn_b[k] = b / rho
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
    # v ∝ (diag(δ) − λ)⁻¹ z, or the pole's unit vector (sorted, rotated coordinates)
    norm2 = 0.0
    on_pole = -1
    for j in range(d):
        gap = (delta[j] - pole_o) - eta
        if gap == 0.0:
            on_pole = j
            break
        v[j] = math.sqrt(w[j]) / gap
        norm2 += v[j] * v[j]
    if on_pole >= 0:
        for j in range(d):
            v[j] = 0.0
        v[on_pole] = 1.0
    else:
        norm = math.sqrt(norm2)
        if not norm > 0.0:
            norm = 1.0
        for j in range(d):
            v[j] = v[j] / norm
    # turned back through the rotations (last first), then unsorted
    for k in range(d - 2, -1, -1):
        if turn_a[k] != 0.0:
            ca = turn_a[k]
            cb = turn_b[k]
            vk = v[k]
            vn = v[k + 1]
            v[k] = cb * vk + ca * vn
            v[k + 1] = cb * vn - ca * vk
    for j in range(d):
        y[order[j]] = v[j]


@_compiled
def root_projection(poles: FloatArray, weights: FloatArray, values: FloatArray,
                    project: FloatArray, root: int, out: FloatArray) -> None:
    """Projection Σ_i project_i v_i of the unit eigenvector v of one root of
    diag(δ) + z zᵀ (:func:`root_vector`; the signs of z folded into ``project``).

    Parameters
    ----------
    poles, weights, values, root : as :func:`root_vector`
    project : (d, c)
        Row i: what a unit amplitude of coordinate i contributes (sign of z_i included).
    out : (c,)
        Filled.
    """
    d = poles.shape[0]
    y = np.empty(d)
    root_vector(poles, weights, values, root, y, np.empty((5, d)), np.empty(d, dtype=np.int64))
    for col in range(project.shape[1]):
        out[col] = 0.0
    for j in range(d):
        for col in range(project.shape[1]):
            out[col] += y[j] * project[j, col]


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
    values: FloatArray  # (P, r) the lowest r ascending eigenvalues (r = mμ, or K·m)
    n_roots: int  # roots with loads per problem
    standing_row: IntArray  # (P,) row of a standing problem in its standing arrays
    solved_zero: FloatArray  # (S0, ≤ a0) the (lowest) active roots of the h = 0 problems
    order_zero: IntArray  # (S0, r) their merge order (active roots, then free poles)
    solved_half: FloatArray  # (S1, ≤ a1) the same for h = n_p/2
    order_half: IntArray  # (S1, r)


@_compiled
def cyclic_load(theta: FloatArray, weight: FloatArray, rows: FloatArray, q: FloatArray,
                owner: IntArray, h: IntArray, n_packets: IntArray, values: FloatArray,
                standing_row: IntArray, solved_zero: FloatArray, order_zero: IntArray,
                solved_half: FloatArray, order_half: IntArray, problem: int, root: int,
                out: ComplexArray, work: FloatArray, order_work: IntArray) -> None:
    """Loads c (m,) of blades 0..m−1 of packet 0 in root ``root`` of harmonic problem
    ``problem``: the travelling wave of class h (:class:`pipeline.model.bending.CyclicLoads`).

    General harmonics: the rank-one eigenvector y_ji ∝ u_ji / (Θ_ji − λ) in path-mode
    coordinates (:func:`root_vector`), each path mode's amplitude turned by the phase
    of (−1)^j − z, z = e^{2πih/n_p}, then c_b = Σ_j q_j(b) Σ_i (P_jᵀℓ)_i y_ji. Standing
    harmonics (h = 0, n_p/2): free poles are path mode j alone (no sign), the active
    roots come from their own rank-one problem (sign −1 for h = 0).

    Parameters
    ----------
    theta, weight, rows, q, owner, h, n_packets, values, standing_row, solved_zero,
    order_zero, solved_half, order_half : the fields of :class:`CyclicArrays`
    problem, root : which root of which problem (root < n_roots)
    out : (m,) complex, filled
    work : (≥ 9, ≥ mμ), order_work : (≥ mμ,) int
        Scratch (:func:`load_work`; nothing is allocated per root).
    """
    m, mu = theta.shape[1], theta.shape[2]
    d = m * mu
    own = owner[problem]
    hp = h[problem]
    npk = n_packets[problem]
    picked = work[8]
    for j in range(m):
        picked[j] = 0.0
    if not mirrored(hp, npk):  # a standing harmonic
        zero_h = hp == 0
        srow = standing_row[problem]
        if zero_h:
            solved = solved_zero[srow]
            order = order_zero[srow]
        else:
            solved = solved_half[srow]
            order = order_half[srow]
        n_active = solved.shape[0]  # the active roots computed (all, or the lowest)
        n_poles = mu * (m // 2 if zero_h else (m + 1) // 2)  # active: odd j (h = 0), even j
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
            poles = work[5, :n_poles]
            wts = work[6, :n_poles]
            at = 0
            for j in range(m):
                if (j % 2 == 1) != zero_h:  # inactive
                    continue
                for i in range(mu):
                    poles[at] = theta[own, j, i]
                    wts[at] = 4.0 * weight[own, j, i]
                    at += 1
            y = work[7, :n_poles]
            root_vector(poles, wts, solved, src, y, work, order_work)
            sign = -1.0 if zero_h else 1.0
            at = 0
            for j in range(m):  # each pole projects on its own path mode j only
                if (j % 2 == 1) != zero_h:
                    continue
                acc = 0.0
                for i in range(mu):
                    acc += y[at] * rows[own, j, i]
                    at += 1
                picked[j] = sign * acc
        for b in range(m):
            acc = 0.0
            for j in range(m):
                acc += picked[j] * q[b, j]
            out[b] = acc
        return
    s2 = math.sin(np.pi * hp / npk) ** 2
    poles = work[5, :d]
    wts = work[6, :d]
    for j in range(m):
        scale = 4.0 * (s2 if j % 2 == 0 else 1.0 - s2)
        for i in range(mu):
            poles[j * mu + i] = theta[own, j, i]
            wts[j * mu + i] = weight[own, j, i] * scale
    y = work[7, :d]
    root_vector(poles, wts, values[problem], root, y, work, order_work)
    for j in range(m):  # each pole projects on its own path mode j only
        acc = 0.0
        for i in range(mu):
            acc += y[j * mu + i] * rows[own, j, i]
        picked[j] = acc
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
def quotient(o: int, inverse: float) -> int:
    """⌊o / q⌋ for 0 ≤ o < 2³⁰ from ``inverse`` = 1/q (q ≥ 1) without an integer division
    (tens of cycles each, in the hot loops of the merge): (o + ½)/q lies at least 1/(2q)
    from every integer, far beyond the rounding of the product."""
    return int((o + 0.5) * inverse)


@_compiled
def mirrored(h: int, n_packets: int) -> bool:
    """Harmonic h has a mirror copy (class n_p − h) in the spectrum: h ∉ {0, n_p/2}."""
    return h != 0 and 2 * h != n_packets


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
    d, n_packets : values per harmonic (mμ, or the lowest sets' K·m), n_p
    src, second : (n_p·d,)
        Filled: the flat index h·d + root of each position, and whether it is the second
        copy.
    """
    pos = 0
    inverse = 1.0 / d
    for j in range(merge_order.shape[0]):
        o = merge_order[j]
        hh = quotient(o, inverse)
        src[pos] = o
        second[pos] = False
        pos += 1
        if mirrored(hh, n_packets):
            src[pos] = o
            second[pos] = True
            pos += 1


@_compiled
def load_work(d: int) -> tuple[FloatArray, IntArray]:
    """Scratch of :func:`cyclic_load` for problems of size ≤ d, allocated once per batch."""
    return np.empty((9, max(d, 1))), np.empty(max(d, 1), dtype=np.int64)


@_compiled
def mode_load(theta: FloatArray, weight: FloatArray, rows: FloatArray, q: FloatArray,
              owner: IntArray, h: IntArray, n_packets: IntArray, values: FloatArray,
              standing_row: IntArray, solved_zero: FloatArray, order_zero: IntArray,
              solved_half: FloatArray, order_half: IntArray, n_roots: int, first: int,
              src: int, second: bool, out: ComplexArray, work: FloatArray,
              order_work: IntArray) -> None:
    """Loads (m,) of the merged-spectrum mode copying flat value ``src`` = h·d + root of
    the design whose harmonic 0 is problem ``first``: :func:`cyclic_load`, conjugated
    for the second copy (class n_p − h); NaN for roots without loads (≥ ``n_roots``).
    d is the width of ``values``: the roots computed per problem (mμ, or the lowest
    sets only)."""
    d = values.shape[1]
    root = src % d
    if root >= n_roots:
        for x in range(out.shape[0]):
            out[x] = np.nan + 0.0j
        return
    cyclic_load(theta, weight, rows, q, owner, h, n_packets, values, standing_row,
                solved_zero, order_zero, solved_half, order_half, first + src // d, root, out,
                work, order_work)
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
    out = np.empty((row.shape[0], m), dtype=np.complex128)
    n_modes = merge_order.shape[1] * 2
    src = np.empty(n_modes, dtype=np.int64)
    second = np.empty(n_modes, dtype=np.bool_)
    work, order_work = load_work(m * theta.shape[2])
    last = -1
    for r in sequence:
        if row[r] != last:
            last = row[r]
            merged_sources(merge_order[last], values.shape[1], part_packets, src, second)
        p = position[r]
        mode_load(theta, weight, rows, q, owner, h, n_packets, values, standing_row,
                  solved_zero, order_zero, solved_half, order_half, n_roots, first[last],
                  src[p], second[p], out[r], work, order_work)
    return out


def part_loads(arrays: CyclicArrays, first: IntArray, merge_order: IntArray, n_packets: int,
               row: IntArray, position: IntArray) -> ComplexArray:
    """Loads (u, m) of modes ``position`` (u,) of the merged spectra of designs ``row`` (u,)
    of one n_p (:class:`pipeline.model.bending.CyclicPart`): designs whose harmonic 0 is
    problem ``first`` and whose spectrum is merged by ``merge_order`` (b, H·r), r the
    values of each harmonic."""
    row = np.ascontiguousarray(row, dtype=np.int64)
    return _part_loads(
        *_source(arrays), int(arrays.n_roots), np.ascontiguousarray(first, dtype=np.int64),
        np.ascontiguousarray(merge_order, dtype=np.int64), int(n_packets), row,
        np.ascontiguousarray(position, dtype=np.int64),
        np.argsort(row, kind="stable").astype(np.int64))


class ScanSource(NamedTuple):
    """The loads of some designs for :func:`excited_scan`: stored (b, N, m), or the
    cyclic arrays of their solver with each design's harmonic-0 problem ``first`` (b,)
    and merge order (b, H·r) (:class:`pipeline.model.bending.CyclicPart`)."""

    loads: CyclicArrays | ComplexArray
    first: IntArray | None = None
    merge_order: IntArray | None = None


@_compiled
def _merge_harmonics(flat: FloatArray, order: IntArray, d: int, m: int, n_packets: int,
                     eigenvalue: FloatArray, harmonic: IntArray, set_: IntArray,
                     cls: IntArray) -> None:
    """Fill the outputs of :func:`merge_harmonics` from the values in sorted ``order``."""
    inv_d = 1.0 / d
    inv_m = 1.0 / m
    for i in range(flat.shape[0]):
        pos = 0
        for j in range(order.shape[1]):
            o = order[i, j]
            hh = quotient(o, inv_d)
            set_no = quotient(o - hh * d, inv_m) + 1
            for copy in range(2 if mirrored(hh, n_packets) else 1):
                eigenvalue[i, pos] = flat[i, o]
                harmonic[i, pos] = hh
                set_[i, pos] = set_no
                cls[i, pos] = n_packets - hh if copy else hh  # the mirror: class n_p − h
                pos += 1


def merge_harmonics(values: FloatArray, n_packets: int, m: int
                    ) -> tuple[FloatArray, IntArray, IntArray, IntArray, IntArray]:
    """The n_p·d values of each design from its harmonics 0..⌊n_p/2⌋, ascending.

    The stable sort of the flattened rows (ties to the lower harmonic, then the lower
    root), each value written once for h = 0 and n_p/2 and twice in a row otherwise (the
    second copy the mirror image).

    Parameters
    ----------
    values : (b, H, d)
        Eigenvalues of harmonic h, ascending along d (d = mμ, or K·m for the lowest K
        sets).
    n_packets, m : n_p and blades per packet

    Returns
    -------
    eigenvalue, harmonic, set : (b, n_p·d) each (the set of root r is r // m + 1);
    order : (b, H·d), the merge order of the flattened values (h·d + root);
    class : (b, n_p·d), the load class h of a first copy, n_p − h of a second
    """
    b, n_harm, d = values.shape
    if n_harm != n_packets // 2 + 1 or d % m:
        raise ValueError(f"values must be (b, n_p // 2 + 1, a multiple of m) = (b, "
                         f"{n_packets // 2 + 1}, {m}·k), got {values.shape}")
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
    freq: FloatArray, sets: IntArray, n_sets: int, load_sets: int, group_tolerance: float,
    classes: IntArray, rows_start: IntArray, f_stored: FloatArray, speed: FloatArray,
    orders: IntArray, n_blades: IntArray,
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
    b, width = f_stored.shape
    n_modes = freq.shape[1]
    n_k = orders.shape[0]
    use_stored = stored.shape[0] > 0
    m = stored.shape[2] if use_stored else theta.shape[1]
    d = theta.shape[1] * theta.shape[2]
    computed = values.shape[1]  # roots computed per problem (the merge order's h·d + root)
    rel = np.empty((width, n_k))
    best_k = np.empty(width, dtype=np.int64)
    best_rel = np.empty(width)
    start = np.empty(n_modes + 1, dtype=np.int64)  # start[g]: first mode of group g
    group = np.empty(n_modes, dtype=np.int64)
    cls = np.empty(n_modes, dtype=np.int64)
    have = np.empty(n_modes, dtype=np.bool_)
    position = np.empty(width, dtype=np.int64)
    done = np.zeros(n_modes, dtype=np.bool_)
    cache = np.empty((n_modes, m), dtype=np.complex128)
    src = np.empty(n_modes, dtype=np.int64)
    second = np.empty(n_modes, dtype=np.bool_)
    members = np.empty((n_modes, m), dtype=np.complex128)
    k_class = np.empty(n_k, dtype=np.int64)
    work, order_work = load_work(d)
    most_packets = 1
    for i in range(b):
        most_packets = max(most_packets, n_packets[i])
    class_start = np.empty(most_packets + 1, dtype=np.int64)
    fill = np.empty(most_packets, dtype=np.int64)
    by_class = np.empty(n_k, dtype=np.int64)
    for i in range(b):
        npk = n_packets[i]
        # the orders by the load class they excite (ascending within a class)
        for t in range(npk + 1):
            class_start[t] = 0
        for j in range(n_k):
            k_class[j] = orders[j] % npk
            class_start[k_class[j] + 1] += 1
        for t in range(npk):
            class_start[t + 1] += class_start[t]
            fill[t] = class_start[t]
        for j in range(n_k):
            by_class[fill[k_class[j]]] = j
            fill[k_class[j]] += 1
        # the design's groups (runs of equal frequency, as excitation.mode_groups), load
        # classes, modes with loads (sets 1..load_sets) and stored modes (1..n_sets)
        label = 0
        col = 0
        for n in range(n_modes):
            if n == 0:
                start[0] = 0
            elif not same_group(freq[i, n - 1], freq[i, n], group_tolerance):
                label += 1
                start[label] = n  # start[g]: the first mode of group g
            group[n] = label
            cls[n] = classes[rows_start[i] + n]
            have[n] = sets[i, n] <= load_sets
            done[n] = False
            if sets[i, n] <= n_sets and col < width:
                position[col] = n
                col += 1
        for c in range(col, width):
            position[c] = -1
        if n_modes:
            start[group[n_modes - 1] + 1] = n_modes
        if not use_stored:  # merged position -> (h·d + root, mirror copy) of the design
            merged_sources(merge_order[i], computed, npk, src, second)
        any_positive = False
        for col in range(width):
            f = f_stored[i, col]
            if f > 0.0:
                any_positive = True
            p = position[col]
            candidate = p >= 0 and f > 0.0 and have[max(p, 0)]
            for j in range(n_k):
                rel[col, j] = np.inf
            if candidate and threshold > 0.0:
                # only the orders of the classes the group's modes with loads carry
                gi = group[p]
                for n in range(start[gi], start[gi + 1]):
                    if not have[n]:
                        continue
                    t = cls[n]
                    if t < 0 or t >= npk:  # not a packet-load class: excites nothing here
                        continue
                    for x in range(class_start[t], class_start[t + 1]):
                        j = by_class[x]
                        rel[col, j] = abs(f - orders[j] * speed[i]) / f
            elif candidate:
                for j in range(n_k):
                    rel[col, j] = abs(f - orders[j] * speed[i]) / f
            best_k[col] = 0
            best_rel[col] = np.inf
            for j in range(n_k):
                if rel[col, j] < best_rel[col]:
                    best_rel[col] = rel[col, j]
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
            at = position[col]
            gi = group[at]
            t = k_class[ki]
            count = 0
            for n in range(start[gi], start[gi + 1]):
                if not (have[n] and cls[n] == t):
                    continue
                if not done[n]:
                    if use_stored:
                        for x in range(m):
                            cache[n, x] = stored[i, n, x]
                    else:
                        mode_load(theta, weight, rows, q, owner, h, prob_packets, values,
                                  standing_row, solved_zero, order_zero, solved_half,
                                  order_half, n_roots, first[i], src[n], second[n], cache[n],
                                  work, order_work)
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
                p = position[cc]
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
    freq: FloatArray, sets: IntArray, n_sets: int, load_sets: int, group_tolerance: float,
    classes: IntArray, rows_start: IntArray, f_stored: FloatArray, speed: FloatArray,
    orders: IntArray, n_blades: IntArray, n_packets: IntArray, threshold: float,
    force_tolerance: float, source: ScanSource,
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
    freq, sets : (b, N) ascending frequencies and their sets; the modes of sets
        1..``n_sets`` are stored, those of sets 1..``load_sets`` have loads; groups are
        runs of frequencies equal to ``group_tolerance``
        (:func:`pipeline.model.excitation.mode_groups`, formed here per design)
    classes : (T,) load class of every mode of the batch; rows_start : (b,) where each
        design's modes start in it
    f_stored : (b, S) the stored frequencies in order, NaN padding
    speed : (b,); orders : (K,); n_blades, n_packets : (b,)
    threshold, force_tolerance : as in :mod:`pipeline.model.excitation`
    source : the designs' loads (:class:`ScanSource`)

    Returns
    -------
    ScanResult of (b,) arrays: margin (+inf: none excited, NaN: no positive frequency),
    order (0 if none), mode (column of ``f_stored``, −1 if none), force (NaN if none)
    """
    b = f_stored.shape[0]
    if b and int(np.max(rows_start)) + freq.shape[1] > np.shape(classes)[0]:
        raise ValueError(f"rows_start + N = {int(np.max(rows_start)) + freq.shape[1]} runs past "
                         f"the {np.shape(classes)[0]} load classes")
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
        np.ascontiguousarray(freq, dtype=np.float64), np.ascontiguousarray(sets, dtype=np.int64),
        int(n_sets), int(load_sets), float(group_tolerance),
        np.ascontiguousarray(classes, dtype=np.int64),
        np.ascontiguousarray(rows_start, dtype=np.int64),
        np.ascontiguousarray(f_stored, dtype=np.float64),
        np.ascontiguousarray(speed, dtype=np.float64),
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


# --------------------------------------------------------------------------- runs of sorted rows


@_compiled
def _cluster_rows(values: FloatArray, scales: FloatArray, tolerance: float, labels: IntArray,
                  count: IntArray, gap_min: FloatArray, inner_gap_max: FloatArray,
                  spread_max: FloatArray, centres: FloatArray, widths: FloatArray) -> None:
    """Fill the outputs of :func:`cluster_rows`, one row at a time."""
    r, c = values.shape
    for i in range(r):
        v = values[i]
        scale = scales[i]
        if not scale > 0.0:
            scale = 1.0
        label = 0
        smallest = np.inf
        inner = 0.0
        widest = -np.inf
        start = 0
        labels[i, 0] = 0
        for j in range(1, c + 1):
            split = True
            if j < c:
                gap = (v[j] - v[j - 1]) / scale
                split = gap > tolerance
                if split:
                    smallest = min(smallest, gap)
                elif np.isnan(gap) or gap > inner:  # a NaN gap propagates, as np.max
                    inner = gap
            if not split:
                labels[i, j] = label
                continue
            # cluster `label` is v[start:j]: its mean, width and spread
            acc = 0.0
            for x in range(start, j):
                acc += v[x]
            centre = acc / (j - start)
            width = v[j - 1] - v[start]
            spread = width / abs(centre) if width > 0.0 else 0.0
            if np.isnan(spread) or spread > widest:
                widest = spread
            centres[i, label] = centre
            widths[i, label] = width
            if j < c:
                label += 1
                labels[i, j] = label
                start = j
        count[i] = label + 1
        for x in range(label + 1, c):
            centres[i, x] = np.nan
            widths[i, x] = np.nan
        gap_min[i] = np.nan if label == 0 else smallest
        inner_gap_max[i] = inner
        spread_max[i] = widest


class RowClusters(NamedTuple):
    """Clusters of r sorted rows of c values (:func:`cluster_rows`)."""

    labels: IntArray  # (r, c) 0-based cluster of each value
    clusters: IntArray  # (r,) how many
    gap_min: FloatArray  # (r,) smallest gap between clusters / scale, NaN if one cluster
    inner_gap_max: FloatArray  # (r,) largest gap inside a cluster / scale, 0 if none
    spread_max: FloatArray  # (r,) largest cluster width / |cluster centre|
    centres: FloatArray  # (r, c) cluster means, NaN beyond the count
    widths: FloatArray  # (r, c) cluster max − min, NaN beyond the count


def cluster_rows(values: FloatArray, tolerance: float) -> RowClusters:
    """Clusters of every sorted row: a gap above ``tolerance`` × mean(|v|) starts one.

    The scale is the row's mean |v| (1 where that is 0 or NaN). In one pass per row:
    labels, count, the smallest gap between clusters (NaN for one cluster), the largest
    gap inside one (0 if none; NaN gaps propagate), each cluster's mean and width
    (max − min) and the largest width / |mean| (0 for a cluster of equal values).

    Parameters
    ----------
    values : (r, c), c ≥ 1, each row ascending
    tolerance : relative gap

    Returns
    -------
    RowClusters
    """
    v = np.ascontiguousarray(values, dtype=np.float64)
    r, c = v.shape
    out = RowClusters(np.empty((r, c), dtype=np.int64), np.empty(r, dtype=np.int64),
                      np.empty(r), np.empty(r), np.empty(r), np.empty((r, c)), np.empty((r, c)))
    if r and c:
        # numpy's pairwise mean, so that the scale is the same bits as np.mean's
        _cluster_rows(v, np.mean(np.abs(v), axis=1), float(tolerance), *out)
    return out


@_compiled
def same_group(a: float, b: float, tolerance: float) -> bool:
    """|a − b| ≤ tolerance × max(|a|, |b|) (False if either is NaN): one mode group."""
    return abs(b - a) <= tolerance * max(abs(a), abs(b))


@_compiled
def _group_rows(f: FloatArray, tolerance: float, labels: IntArray) -> None:
    r, c = f.shape
    for i in range(r):
        label = 0
        if c:
            labels[i, 0] = 0
        for j in range(1, c):
            if not same_group(f[i, j - 1], f[i, j], tolerance):
                label += 1
            labels[i, j] = label


def group_rows(frequency: FloatArray, tolerance: float) -> IntArray:
    """0-based runs of equal values of ascending rows (r, c): a new run wherever
    |f_j − f_{j−1}| > tolerance × max(|f_j|, |f_{j−1}|) (or either is NaN); (r, c) labels."""
    f = np.ascontiguousarray(frequency, dtype=np.float64)
    labels = np.zeros(f.shape, dtype=np.int64)
    if f.ndim and f.shape[-1] > 1:
        _group_rows(f.reshape(-1, f.shape[-1]), float(tolerance),
                    labels.reshape(-1, f.shape[-1]))
    return labels


@_compiled
def _nearest_orders(f: FloatArray, speed: FloatArray, k_max: int, margin: FloatArray,
                    order: IntArray, mode: IntArray) -> None:
    r, c = f.shape
    huge = np.finfo(np.float64).max
    for i in range(r):
        g = speed[i]
        best = np.inf
        at = 0
        found = False
        best_k = 0
        for j in range(c):
            fj = f[i, j]
            positive = fj > 0.0
            found = found or positive
            # np.floor stays float (math.floor is an int64 in numba: f/γ beyond 2⁶³ wraps)
            k_low = min(max(np.floor(fj / g), 1.0), float(k_max)) if positive else 1.0
            d_low = abs(fj - k_low * g)
            k_high = min(k_low + 1.0, float(k_max))
            d_high = abs(fj - k_high * g)
            if not positive:
                rel = np.inf
            else:
                rel = min(d_low, d_high) / fj
                if np.isinf(rel):
                    rel = huge
            if rel < best or (np.isnan(rel) and not np.isnan(best)):
                best = rel
                at = j
                best_k = int(k_high) if d_high < d_low else int(k_low)
                if np.isnan(rel):
                    break
        margin[i] = best if found else np.nan
        order[i] = min(best_k, k_max) if found else 0
        mode[i] = at if found else -1


def nearest_orders(frequency: FloatArray, speed: FloatArray, k_max: int
                   ) -> tuple[FloatArray, IntArray, IntArray]:
    """Least |f − kγ| / f over the positive f of each row and k = 1..K (γ > 0).

    The nearest order to f/γ is ⌊f/γ⌋ or ⌊f/γ⌋ + 1 (clipped to 1..K), the higher only if
    strictly nearer; the first minimum of a row wins (lowest column, then lowest k).

    Parameters
    ----------
    frequency : (r, S), NaN and f ≤ 0 ignored
    speed : (r,) γ > 0
    k_max : K ≥ 1

    Returns
    -------
    margin (r,) (NaN if no positive f), order (r,) (0 then), mode (r,) column (−1 then)
    """
    f = np.ascontiguousarray(frequency, dtype=np.float64)
    r = f.shape[0]
    margin, order, mode = np.empty(r), np.empty(r, dtype=np.int64), np.empty(r, dtype=np.int64)
    _nearest_orders(f, np.ascontiguousarray(speed, dtype=np.float64), int(k_max), margin,
                    order, mode)
    return margin, order, mode
