"""Test oracle: eigenvectors of every root of diag(δ) + z zᵀ at once, with the weights
recomputed from the eigenvalues (Gu & Eisenstat 1994), so the vectors are orthogonal to
working accuracy.

The package computes one root's vector at a time
(:func:`pipeline.model.secular.rank_one_root_projections`, O(d) per root); this all-roots
route (O(d²) per problem, its former production path) is kept here as the reference the
per-root vectors are compared with on hard families (tests/model/test_excitation.py). On
very stiff springs (weights far above the pole spread) the recomputed weights are the
less accurate of the two (F_k off by 4.5e-4 at β_D = β_S = 1e10, where the per-root
vectors agree with LAPACK's to 2e-9), so it is a reference for orthogonality, not for
those designs.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pipeline.model.kernels import _EPS, DEFLATION_FACTOR, REFINE_STEPS
from pipeline.model.secular import FloatArray

IntArray = npt.NDArray[np.intp]

#: The (root, pole) sums are formed in blocks of at most this many entries (in cache).
BLOCK_ENTRIES = 1 << 16


def rank_one_projections(
    poles: FloatArray, weights: FloatArray, values: FloatArray, project: FloatArray,
    n_roots: int | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Projections of the eigenvectors of diag(δ) + z zᵀ, from their eigenvalues.

    The eigenvector of λ_k is v_k ∝ (diag(δ) − λ_k)⁻¹ ẑ. Its accuracy rests on the
    differences δ_i − λ_k, so each root is first re-expressed relative to its nearest pole
    δ_o, λ_k = δ_o + η_k, and η_k is refined by safeguarded Newton steps on
    η(g − η) f(δ_o + η) (g = δ_n − δ_o for the next-nearest pole δ_n: smooth at both); the
    differences
    (δ_i − δ_o) − η_k then have high relative accuracy also for roots next to a pole
    (tiny weights) and between poles closer than the roundoff of λ. As in Gu & Eisenstat
    (1994) the weights are then recomputed from the eigenvalues,
    ẑ_i² = Π_k (λ_k − δ_i) / Π_{k≠i} (δ_k − δ_i) (in logarithms, so no product over- or
    underflows): the vectors are exact eigenvectors of a matrix with the computed
    eigenvalues and are orthogonal to working accuracy. Only the signs of z come from the
    problem (fold them into ``project``). A root on a pole (a zero weight) has the unit
    vector of that pole.

    Parameters
    ----------
    poles : (P, d)
        δ, any order.
    weights : (P, H, d)
        z_i² ≥ 0 (H problems sharing each row of poles).
    values : (P, H, d)
        Their eigenvalues, ascending (:func:`rank_one_eigenvalues`).
    project : (P, d, c)
        Row i: what a unit amplitude of coordinate i contributes (sign of z_i included).
    n_roots : the lowest ``n_roots`` eigenvectors only (default all d)

    Returns
    -------
    projections : (P, H, r, c)
        Σ_i project_i v_ki of the unit eigenvectors v_k, k < r.
    norms : (P, H, r)
        ‖(diag(δ) − λ_k)⁻¹ ẑ‖ before normalisation (1 for unit-vector roots).
    """
    p, n_sets, d = weights.shape
    r = d if n_roots is None else max(0, min(int(n_roots), d))
    c = project.shape[2]
    out = np.empty((p, n_sets, r, c))
    norms = np.empty((p, n_sets, r))
    if p == 0 or d == 0:
        return out, norms
    order = np.argsort(poles, axis=1, kind="stable")
    poles = np.take_along_axis(poles, order, axis=1)
    weights = np.take_along_axis(weights, order[:, None, :], axis=2)
    project = np.take_along_axis(project, order[:, :, None], axis=1)
    weights, project4, values = _deflate_close(poles, weights, project, values)
    step = max(1, (BLOCK_ENTRIES << 2) // max(1, n_sets * d * d))
    i = np.arange(d)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for s in range(0, p, step):
            e = min(p, s + step)
            q = e - s
            delta = poles[s:e]  # (q, d), ascending
            w = weights[s:e]  # (q, H, d)
            rows_project = project4[s:e]  # (q, H or 1, d, c)
            pole_gap = np.abs(delta[:, None, :] - delta[:, :, None])  # |δ_i − δ_k|, (q, k, i)
            pole_gap[:, i, i] = 1.0
            lam = values[s:e]  # (q, H, d)
            gap = _root_gaps(delta, w, lam, np.broadcast_to(i, lam.shape))  # (q, H, k, i)
            # Gu-Eisenstat: ẑ_i² = |λ_i − δ_i| Π_{k≠i} |λ_k − δ_i| / |δ_k − δ_i|
            ratio = np.abs(gap) / pole_gap[:, None]
            z2 = np.prod(ratio, axis=2)
            # equal poles (no information in the product): keep the problem's weight
            z2 = np.where(np.isfinite(z2), z2, w)
            gap = gap[:, :, :r, :]
            y = np.sqrt(z2)[:, :, None, :] / gap  # (q, H, r, d)
            hit = gap == 0.0
            at_pole = hit.any(axis=3)  # (q, H, r)
            y[at_pole] = 0.0
            norm = np.sqrt(np.einsum("qhki,qhki->qhk", y, y))
            first = np.argmax(hit, axis=3)  # the pole a unit-vector root sits on
            y /= np.where(norm > 0.0, norm, 1.0)[..., None]
            proj = y @ rows_project  # (q, H, r, c)
            if at_pole.any():
                full = np.broadcast_to(rows_project, (q, n_sets, d, c))
                pole_rows = full[np.arange(q)[:, None, None], np.arange(n_sets)[None, :, None],
                                 first]  # (q, H, r, c)
                proj = np.where(at_pole[..., None], pole_rows, proj)
            out[s:e] = proj
            norms[s:e] = np.where(at_pole, 1.0, norm)
    return out, norms


def _root_gaps(delta: FloatArray, w: FloatArray, lam: FloatArray, root: IntArray) -> FloatArray:
    """δ_i − λ_k to high relative accuracy, for roots λ_k of diag(δ) + z zᵀ.

    Each root is re-expressed relative to its nearest pole δ_o, λ_k = δ_o + η_k, and η_k
    refined by safeguarded Newton steps on η(g − η) f(δ_o + η) (g = δ_n − δ_o for the
    next-nearest pole δ_n: smooth at both); (δ_i − δ_o) − η_k then keeps its digits also
    for roots next to a pole and between poles closer than the roundoff of λ.

    Parameters
    ----------
    delta : (q, d) ascending poles; w : (q, H, d) weights z²
    lam : (q, H, R) roots; root : (q, H, R) their positions (root k lies in [δ_k, δ_{k+1}])

    Returns
    -------
    array (q, H, R, d)
    """
    d = delta.shape[1]
    i = root
    # nearest pole δ_o: by interlacing root k lies in [δ_k, δ_{k+1}]; the other end
    # of that interval is δ_n (for the top root, the pole below)
    up = np.minimum(i + 1, d - 1)
    lower = np.take_along_axis(delta[:, None, :], i, axis=2)
    upper = np.take_along_axis(delta[:, None, :], up, axis=2)
    top_root = i == d - 1
    to_upper = (np.abs(upper - lam) < np.abs(lam - lower)) & ~top_root
    near = np.where(to_upper, up, i)  # (q, H, R)
    other = np.where(to_upper, i, np.where(top_root, max(d - 2, 0), up))
    pole_o = np.take_along_axis(delta[:, None, :], near, axis=2)
    pole_n = np.take_along_axis(delta[:, None, :], other, axis=2)
    eta = lam - pole_o
    offset = delta[:, None, None, :] - pole_o[..., None]  # δ_i − δ_o, (q, H, R, d)
    g = pole_n - pole_o
    w_o = np.take_along_axis(w, near, axis=2)
    w_n = np.where(other == near, 0.0, np.take_along_axis(w, other, axis=2))
    # η stays between the poles next to δ_o (δ_o itself may be crossed: a root
    # computed on the wrong side of its pole by rounding)
    lo_b = np.where(near > 0, np.take_along_axis(
        delta[:, None, :], np.maximum(near - 1, 0), axis=2) - pole_o, -np.inf)
    hi_b = np.where(near < d - 1, np.take_along_axis(
        delta[:, None, :], np.minimum(near + 1, d - 1), axis=2) - pole_o, np.inf)
    for _ in range(REFINE_STEPS):
        # Newton on G(η) = η(g − η) f(δ_o + η), smooth at δ_o and δ_n:
        # G = η(g − η)(1 + ψ) − z_o²(g − η) + z_n² η, ψ the other terms
        t = 1.0 / (offset - eta[..., None])
        np.put_along_axis(t, near[..., None], 0.0, axis=3)
        np.put_along_axis(t, other[..., None], 0.0, axis=3)
        psi = (t @ w[..., None])[..., 0]
        dpsi = ((t * t) @ w[..., None])[..., 0]
        span = eta * (g - eta)
        big_g = span * (1.0 + psi) - w_o * (g - eta) + w_n * eta
        slope = (g - 2.0 * eta) * (1.0 + psi) + span * dpsi + w_o + w_n
        new = eta - big_g / slope
        ok = np.isfinite(new) & (new > lo_b) & (new < hi_b)
        eta = np.where(ok, new, eta)
    return offset - eta[..., None]  # δ_i − λ_k, accurate, (q, H, k, i)


def _deflate_close(
    poles: FloatArray, weights: FloatArray, project: FloatArray, values: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Rotate away the weight of poles closer than the roundoff level (as LAPACK's dlaed2).

    Adjacent sorted poles δ_i, δ_{i+1} within 2·:data:`DEFLATION_FACTOR`·u·‖A‖ (where the
    eigenvalue solver returns the lower pole for the root between them) are combined by a
    plane rotation: the coordinate (|z_{i+1}| e_i − |z_i| e_{i+1})/ρ gets weight 0 (its
    root sits on δ_i) and (|z_i| e_i + |z_{i+1}| e_{i+1})/ρ the weight ρ² = z_i² + z_{i+1}²,
    which may combine with the next pole in turn. The root between them (root i, by
    interlacing) is put on δ_i, where the rotated problem has it.

    Parameters
    ----------
    poles : (P, d) ascending; weights : (P, H, d); project : (P, d, c);
    values : (P, H, d) ascending eigenvalues

    Returns
    -------
    weights (P, H, d), project (P, 1, d, c) or (P, H, d, c) where rotations happened, and
    values (P, H, d)
    """
    total = weights.sum(axis=2)
    tol = 2.0 * DEFLATION_FACTOR * _EPS * (np.abs(poles).max(axis=1)[:, None] + total)
    close = np.diff(poles, axis=1)[:, None, :] <= tol[:, :, None]  # (P, H, d-1)
    if not close.any():
        return weights, project[:, None], values
    rows = np.flatnonzero(close.any(axis=(1, 2)))
    w = weights[rows].copy()
    lam = values[rows].copy()
    proj = np.repeat(project[rows][:, None], weights.shape[1], axis=1)  # (R, H, d, c)
    for k in np.flatnonzero(close[rows].any(axis=(0, 1))):
        at = close[rows][:, :, k]  # (R, H)
        a, b = np.sqrt(w[:, :, k]), np.sqrt(w[:, :, k + 1])
        rho = np.sqrt(a * a + b * b)
        at &= rho > 0.0
        if not at.any():
            continue
        ca = np.where(at, a / np.where(rho > 0, rho, 1.0), 0.0)[..., None]
        cb = np.where(at, b / np.where(rho > 0, rho, 1.0), 1.0)[..., None]
        pk, pn = proj[:, :, k].copy(), proj[:, :, k + 1].copy()
        proj[:, :, k] = np.where(at[..., None], cb * pk - ca * pn, pk)
        proj[:, :, k + 1] = np.where(at[..., None], ca * pk + cb * pn, pn)
        w[:, :, k + 1] = np.where(at, rho * rho, w[:, :, k + 1])
        w[:, :, k] = np.where(at, 0.0, w[:, :, k])
        lam[:, :, k] = np.where(at, poles[rows][:, None, k], lam[:, :, k])
    weights = weights.copy()
    weights[rows] = w
    values = values.copy()
    values[rows] = lam
    out = np.repeat(project[:, None], weights.shape[1], axis=1)
    out[rows] = proj
    return weights, out, values

