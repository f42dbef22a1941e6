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

from pipeline.model.secular import FloatArray, _deflate_close, _root_gaps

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
