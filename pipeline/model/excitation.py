"""Engine-order excitation of the modes: modal force factors F_k of mode groups.

For mode r let q_rj = ∫₀¹ w_rj(ξ) dξ be the work of a unit spanwise-uniform load on blade
j = 0..n−1 (:attr:`pipeline.model.spectra.Spectra.packet_load`). Engine order k loads
blade j with e_kj = e^{−2πikj/n}/√n. The force factor of a group G of modes (every mode
of one frequency, to a relative :data:`GROUP_TOLERANCE`) is

    F_k(G) = ‖P_span{q_r : r ∈ G} e_k‖ ∈ [0, 1],

the length of the orthogonal projection of e_k onto the span of the group's load
vectors in ℂⁿ; it does not depend on the basis chosen inside the group.

Cyclic structure. A travelling wave of class t has packet p equal to e^{−2πitp/n_p} times
packet 0, whose m blades carry the loads c (:func:`pipeline.model.bending.harmonic_values`).
Its load vector is orthogonal to e_k unless t ≡ k (mod n_p), and then

    |⟨q, e_k⟩| / ‖q‖ = |⟨c, g_k⟩| / ‖c‖,  g_kb = e^{−2πikb/n}/√m  (b = 0..m−1),

so engine order k can only excite packet harmonic h(k) = min(k mod n_p, n_p − k mod n_p)
(:func:`excited_harmonic`), and how strongly depends on how the within-packet loads match
the phase pattern across the packet's blades. Load vectors of different classes are
orthogonal, so a group with at most one mode per class has F_k² = Σ_r |⟨c_r, g_k⟩|²/‖c_r‖²
over its modes of class k mod n_p; groups with several modes of one class (coincidences inside
a harmonic) are projected exactly. Loads over all n blades (the dense path) are projected
literally.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pipeline._arrays import ComplexArray, FloatArray, IntArray
from pipeline.model.kernels import group_rows, packet_factors

GROUP_TOLERANCE = 1e-8
"""Modes whose frequencies differ by at most this fraction of |f| form one group."""

FORCE_TOLERANCE = 1e-9
"""F_k is computed to about this accuracy (closed-form eigenvectors, against LAPACK's on
springs up to 1e10); a factor this close below the excitation threshold reaches it, so
that e.g. threshold 1 keeps the modes whose F_k is 1 in exact arithmetic."""


def excited_harmonic(orders: npt.ArrayLike, n_packets: int) -> IntArray:
    """Packet harmonic h in 0..⌊n_p/2⌋ that engine order k can excite: h ≡ ±k (mod n_p)."""
    k = np.mod(np.asarray(orders, dtype=np.int64), n_packets)
    return np.minimum(k, n_packets - k)


def mode_groups(frequency: FloatArray, tolerance: float = GROUP_TOLERANCE) -> IntArray:
    """0-based group label of every mode: runs of equal frequency (to a relative tolerance).

    frequency (b, N), ascending per row -> labels (b, N), non-decreasing per row
    """
    return group_rows(np.asarray(frequency, dtype=np.float64), tolerance)


def force_factors(
    frequency: FloatArray, load: ComplexArray, load_class: IntArray, n_blades: IntArray,
    n_packets: IntArray, orders: npt.ArrayLike, tolerance: float = GROUP_TOLERANCE,
) -> FloatArray:
    """F_k of the group of every mode, for b designs of equal spectrum length and m.

    Parameters
    ----------
    frequency : (b, N)
        Ascending frequencies.
    load : (b, N, L) complex
        Packet loads c (L = m, classes ≥ 0) or loads over all blades (L = n, class −1);
        NaN rows for modes without loads.
    load_class : (b, N)
        Class t of each packet load, or −1 (all rows of a design alike).
    n_blades, n_packets : (b,)
    orders : (K,) engine orders k ≥ 1
    tolerance : relative frequency tolerance of a group

    Returns
    -------
    array (b, N, K): F_k of each mode's group in [0, 1]; NaN for modes without loads
    """
    f = np.asarray(frequency, dtype=np.float64)
    c = np.asarray(load, dtype=np.complex128)
    cls = np.asarray(load_class, dtype=np.int64)
    k = np.asarray(orders, dtype=np.int64).reshape(-1)
    b, n_modes = f.shape
    if b == 0 or n_modes == 0 or k.size == 0:
        return np.full((b, n_modes, k.size), np.nan)
    labels = mode_groups(f, tolerance)
    # loads over all n blades (class −1): one "packet" of n blades, every mode of class 0
    full = cls[:, 0] < 0
    cls = np.where(full[:, None], 0, cls)
    n_p = np.where(full, 1, np.asarray(n_packets))
    return packet_factors(c, cls, labels, np.asarray(n_blades), n_p, k)
