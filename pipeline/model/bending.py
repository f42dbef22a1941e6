"""Batched natural frequencies of multi-packet blade systems.

Two paths give the same spectrum:

``cyclic`` (default)
    Blade matrices for every distinct blade (taper, spring positions, basis), whitened by
    the Cholesky factor of the blade mass (shared by all harmonics); then one problem of
    size mμ per packet harmonic h = 0..⌊n_p/2⌋ (see :mod:`pipeline.model.assembly`), batched
    across designs and across n_p for equal m and μ. Eigenvalues only: in the packet's
    path modes each harmonic is diagonal plus rank one with poles shared by all
    harmonics (:func:`harmonic_values`, :mod:`pipeline.model.secular`). With mode shapes: the
    real symmetric form R_h, the standing harmonics split by the mirror symmetry.
``dense``
    The literal nμ×nμ assembly solved per design with :func:`scipy.linalg.eigh`; the
    reference the cyclic path is tested against.

Results are ragged (designs may differ in nμ): flat arrays with ``offsets`` as in an
Arrow list array, so design ``i`` owns ``frequency[offsets[i]:offsets[i+1]]``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import scipy.linalg

from pipeline._arrays import ComplexArray, FloatArray, IntArray
from pipeline.model.assembly import (
    BladeSystem,
    assemble_full,
    harmonic_real,
    harmonic_weights,
    mirror_bases,
    packet_mode_projections,
    packet_modes,
    packet_stiffness,
    path_vectors,
    standing_halves,
    unmirror,
    whiten,
)
from pipeline.model.blade import BladeMatrices, cached_blade_matrices, distinct_blades
from pipeline.model.kernels import (
    CyclicArrays,
    ScanSource,
    merge_harmonics,
    part_loads,
)
from pipeline.model.parameters import DesignBatch
from pipeline.model.secular import rank_one_eigenvalues
from pipeline.model.spectra import LoadPart, ModeLoads, Spectra, StoredLoads, signed_sqrt


def solve_bending(
    designs: DesignBatch, *, method: str = "cyclic", mode_shapes: bool = False,
    quadrature_order: int | None = None, load_sets: int = 0, n_sets: int | None = None,
) -> Spectra:
    """All n·μ natural frequencies of bending-only designs (eq. 30), labelled, or those of
    the lowest ``n_sets`` sets.

    Parameters as :func:`pipeline.model.solve`; every design must have ``coupling = "none"``.
    ``load_sets`` > 0 also gives the blade loads of the modes of sets 1..load_sets
    (:attr:`Spectra.loads`; cyclic: from the closed-form eigenvectors of the
    diagonal-plus-rank-one problems, computed when asked, :class:`CyclicLoads`).
    """
    parts: list[_Part] = []
    for index, blade in design_blade_matrices(designs, quadrature_order).values():
        sub = designs.take(index)
        if method == "dense":
            parts.extend(_solve_dense(sub, blade, index, mode_shapes, load_sets))
            continue
        m_all = sub.blades_per_packet
        for m in np.unique(m_all):
            sel = np.flatnonzero(m_all == m)
            parts.extend(_solve_cyclic(sub.take(sel), blade.take(sel), int(m), index[sel],
                                       mode_shapes, load_sets, n_sets))
    return _merge(parts, len(designs), mode_shapes, load_sets)


def design_blade_matrices(
    designs: DesignBatch, quadrature_order: int | None = None
) -> dict[tuple[str, int], tuple[IntArray, BladeMatrices]]:
    """Blade matrices per (basis, μ), each computed once per distinct blade.

    Returns
    -------
    dict mapping (basis, μ) to (design positions (b,), matrices with leading dim b)
    """
    out: dict[tuple[str, int], tuple[IntArray, BladeMatrices]] = {}
    for basis, mu, index, blades, inverse in distinct_blades(designs):
        mats = cached_blade_matrices(basis, mu, blades, quadrature_order)
        out[(basis, mu)] = (index, mats.take(inverse))
    return out


@dataclass(frozen=True)
class _Part:
    """Sorted spectra of b designs with equal length N, before merging."""

    index: IntArray  # (b,) positions in the full batch
    eigenvalue: FloatArray  # (b, N) ascending per row
    harmonic: IntArray  # (b, N)
    set: IntArray  # (b, N)
    stable: npt.NDArray[np.bool_]  # (b,)
    sets_overlap: npt.NDArray[np.bool_]  # (b,)
    nodal_diameter: IntArray | None = None  # (b, N)
    tip_shapes: list[FloatArray] | None = None  # b arrays (N, n)
    loads: LoadPart | None = None  # loads of the b designs' modes
    load_class: IntArray | None = None  # (b, N)


def _merge(parts: list[_Part], n_designs: int, mode_shapes: bool, load_sets: int = 0
           ) -> Spectra:
    """Scatter parts back into the batch order."""
    counts = np.zeros(n_designs, dtype=np.int64)
    stable = np.ones(n_designs, dtype=bool)
    overlap = np.zeros(n_designs, dtype=bool)
    for part in parts:
        counts[part.index] = part.eigenvalue.shape[1]
        stable[part.index] = part.stable
        overlap[part.index] = part.sets_overlap
    offsets = np.concatenate([[0], np.cumsum(counts)])
    total = int(offsets[-1])
    shapes: list[FloatArray] = [np.empty((0, 0))] * n_designs
    if len(parts) == 1 and np.array_equal(parts[0].index, np.arange(n_designs)):
        part = parts[0]  # one part, in batch order: the rows are the flat arrays
        eigenvalue = part.eigenvalue.reshape(-1)
        harmonic = part.harmonic.reshape(-1).astype(np.int64, copy=False)
        set_ = part.set.reshape(-1).astype(np.int64, copy=False)
        nodal = (part.nodal_diameter.reshape(-1).astype(np.int64, copy=False)
                 if part.nodal_diameter is not None else None)
        shapes = list(part.tip_shapes) if part.tip_shapes is not None else shapes
    else:
        eigenvalue = np.empty(total)
        harmonic = np.empty(total, dtype=np.int64)
        set_ = np.empty(total, dtype=np.int64)
        nodal = np.empty(total, dtype=np.int64) if mode_shapes else None
        for part in parts:
            dest = offsets[part.index][:, None] + np.arange(part.eigenvalue.shape[1])
            eigenvalue[dest] = part.eigenvalue
            harmonic[dest] = part.harmonic
            set_[dest] = part.set
            if nodal is not None and part.nodal_diameter is not None:
                nodal[dest] = part.nodal_diameter
            if part.tip_shapes is not None:
                for i, shape in zip(part.index, part.tip_shapes, strict=True):
                    shapes[int(i)] = shape
    mode_loads = None
    load_class = None
    if load_sets:
        mode_loads = ModeLoads([(part.index, part.loads) for part in parts
                                if part.loads is not None], n_designs, load_sets)
        one = parts[0].load_class if len(parts) == 1 else None
        if one is not None and np.array_equal(parts[0].index, np.arange(n_designs)):
            load_class = one.reshape(-1).astype(np.int64, copy=False)
        else:
            load_class = np.full(total, -1, dtype=np.int64)
            for part in parts:
                if part.load_class is None:
                    continue
                dest = offsets[part.index][:, None] + np.arange(part.load_class.shape[1])
                load_class[dest] = part.load_class
    return Spectra(
        offsets=offsets, frequency=signed_sqrt(eigenvalue), eigenvalue=eigenvalue,
        harmonic=harmonic, set=set_, stable=stable, sets_overlap=overlap,
        nodal_diameter=nodal, tip_shapes=shapes if mode_shapes else None,
        loads=mode_loads, load_class=load_class,
    )


def harmonic_copies(n_packets: int) -> IntArray:
    """Harmonic index of each of the n_p copies of the harmonic spectra: h ∉ {0, n_p/2}
    occurs twice (h and n_p − h give identical eigenvalues), shape (n_p,)."""
    h = np.arange(n_packets)
    return np.sort(np.minimum(h, n_packets - h))


def _solve_cyclic(
    designs: DesignBatch, blade: BladeMatrices, m: int, index: IntArray, mode_shapes: bool,
    load_sets: int = 0, n_sets: int | None = None,
) -> list[_Part]:
    """Designs sharing m and μ (any n_p): one batched eigensolve per problem class.

    ``n_sets``: only the lowest n_sets·m roots of each harmonic, the sets 1..n_sets (not
    with mode shapes, whose dense harmonic solve gives all). A design with a harmonic
    whose highest root solved is negative gets all its roots (:func:`_unstable_whole`),
    so that ``n_unstable`` counts every unstable mode.
    """
    system = whiten(blade, designs.speed, designs.hub_radius, designs.disc_stiffness,
                    designs.shroud_stiffness)
    mu = blade.mass.shape[-1]
    d = m * mu
    count = None if n_sets is None or mode_shapes or n_sets * m >= d else n_sets * m
    n_p = designs.n_packets

    # problems: one per (design, h), h = 0..⌊n_p/2⌋, laid out design by design
    n_harm = n_p // 2 + 1
    first_problem = np.cumsum(n_harm) - n_harm
    owner = np.repeat(np.arange(len(designs)), n_harm)
    h = np.arange(owner.shape[0]) - first_problem[owner]
    theta = 2.0 * np.pi * h / n_p[owner]
    real = (h == 0) | (2 * h == n_p[owner])

    n_roots = min(d if count is None else count, load_sets * m)
    source: CyclicLoads | None = None
    loads: npt.NDArray[np.complex128] | None = None
    if mode_shapes:
        values, vectors = harmonic_modes(system, m, owner, theta, real)
        if n_roots:
            load_w = np.einsum("bji,bj->bi", system.back, blade.load)  # L⁻¹ℓ, whitened load
            x = vectors[:, :, :n_roots].reshape(-1, m, mu, n_roots)
            loads = np.swapaxes(np.einsum("pbir,pi->pbr", x, load_w[owner]), 1, 2)
    elif n_roots:
        load_w = np.einsum("bji,bj->bi", system.back, blade.load)  # L⁻¹ℓ, whitened load
        theta_j, weight_j, t, sl = packet_mode_projections(system, m, load_w)
        assert sl is not None
        modes = (theta_j, weight_j, t, sl)
        standing: dict[bool, tuple[IntArray, FloatArray, IntArray]] = {}
        values = harmonic_values(system, m, owner, h, n_p[owner], modes=modes[:2],
                                 standing_out=standing, count=count)
        vectors = None
    else:
        values, vectors = harmonic_values(system, m, owner, h, n_p[owner], count=count), None
    if count is not None and np.any(values[:, -1] < 0.0):
        return _unstable_whole(designs, blade, m, index, load_sets, n_sets, owner, values)
    if vectors is None and n_roots:
        source = CyclicLoads(m, modes, owner, h, n_p[owner], values, n_roots, standing)

    parts = []
    for npk in np.unique(n_p):
        sel = np.flatnonzero(n_p == npk)
        problems = first_problem[sel][:, None] + np.arange(npk // 2 + 1)  # (b, H)
        vals = values[problems]  # (b, H, d), ascending in d
        top = vals[:, :, m - 1::m].max(axis=1)  # (b, μ): highest value of each set
        bottom = vals[:, :, 0::m].min(axis=1)  # lowest value of each set
        nd = shapes = None
        part_loads: LoadPart | None = None
        pc = None
        if vectors is None:
            eigenvalue, harmonic, set_, order, pc = _merged_spectrum(
                vals, int(npk), m, classes=source is not None)
            if source is not None:
                part_loads = source.part(problems[:, 0], order, int(npk))
        else:  # the two copies of a harmonic differ in their mode shapes: sort them all
            copies = harmonic_copies(int(npk))
            spectrum = vals[:, copies, :].reshape(sel.shape[0], -1)
            order = np.argsort(spectrum, axis=1, kind="stable")
            eigenvalue = np.take_along_axis(spectrum, order, axis=1)
            harmonic = np.repeat(copies, d)[order]
            set_ = np.tile(np.arange(d) // m + 1, int(npk))[order]
            patterns = [_tip_patterns(vectors[problems[i]], copies, m, system.back[sel[i]],
                                      blade.at_tip[sel[i]]) for i in range(sel.shape[0])]
            nd = np.stack([p[0] for p in patterns])
            nd = np.take_along_axis(nd, order, axis=1)
            shapes = [p[1][o] for p, o in zip(patterns, order, strict=True)]
            if loads is not None:
                pl, pc = _copied_loads(loads[problems], copies, order, d, int(npk))
                part_loads = StoredLoads(pl)
        parts.append(_Part(
            index=index[sel], eigenvalue=eigenvalue, harmonic=harmonic, set=set_,
            stable=bottom[:, 0] >= 0.0, sets_overlap=np.any(top[:, :-1] > bottom[:, 1:], axis=1),
            nodal_diameter=nd, tip_shapes=shapes, loads=part_loads, load_class=pc,
        ))
    return parts


def _unstable_whole(designs: DesignBatch, blade: BladeMatrices, m: int, index: IntArray,
                    load_sets: int, n_sets: int | None, owner: IntArray, values: FloatArray
                    ) -> list[_Part]:
    """:func:`_solve_cyclic` again, all roots for the designs with a harmonic whose highest
    root solved is negative (their unstable modes may go on above it), the lowest sets
    for the others, so that a design's spectrum does not depend on its batch."""
    whole = np.zeros(len(designs), dtype=bool)
    whole[owner[values[:, -1] < 0.0]] = True
    parts = []
    for sel, sets in ((np.flatnonzero(whole), None), (np.flatnonzero(~whole), n_sets)):
        if sel.size:
            parts.extend(_solve_cyclic(designs.take(sel), blade.take(sel), m, index[sel],
                                       False, load_sets, sets))
    return parts


def _padded(loads: npt.NDArray[np.complex128], d: int) -> npt.NDArray[np.complex128]:
    """Loads of the lowest r roots (b, H, r, m) padded with NaN to all d roots."""
    b, n_harm, r, m = loads.shape
    out = np.full((b, n_harm, d, m), np.nan + 0j)
    out[:, :, :r] = loads
    return out


def _copied_loads(loads: npt.NDArray[np.complex128], copies: IntArray, order: IntArray,
                  d: int, n_packets: int) -> tuple[npt.NDArray[np.complex128], IntArray]:
    """Packet loads of all n_p copies (second copy of a harmonic: conjugate, class n_p − h),
    in the sort order ``order`` (b, n_p·d) of the mode-shape path."""
    b = loads.shape[0]
    m = loads.shape[3]
    full = _padded(loads, d)[:, copies]  # (b, n_p, d, m)
    second = np.zeros(copies.shape[0], dtype=bool)
    second[1:] = copies[1:] == copies[:-1]
    # the mode-shape path's harmonic vectors are the conjugate travelling wave
    full[:, ~second] = np.conj(full[:, ~second])
    cls = np.where(second, n_packets - copies, copies)
    flat = full.reshape(b, -1, m)
    return (np.take_along_axis(flat, order[:, :, None], axis=1),
            np.repeat(cls, d)[order])


def _merged_spectrum(values: FloatArray, n_packets: int, m: int, classes: bool = False
                     ) -> tuple[FloatArray, IntArray, IntArray, IntArray, IntArray | None]:
    """All n_p·d values of the harmonics 0..⌊n_p/2⌋ ascending, with harmonic and set.

    Harmonics other than 0 and n_p/2 occur twice (h and n_p − h give identical eigenvalues),
    their values are sorted once and then repeated in place. The set of a value is the
    family of the s-th blade mode: the s-th group of m values of its harmonic. The result
    equals sorting all n_p copies stably, labels included, except for values exactly equal
    inside one harmonic but in different sets, whose two copies then come in the other
    order. Harmonic h's travelling wave is the first copy (load class h), its mirror
    image n_p − h the second (class n_p − h).

    Parameters
    ----------
    values : (b, H, d), ascending along d
    classes : also the load class of every value

    Returns
    -------
    eigenvalue (b, n_p·d) ascending, harmonic (b, n_p·d), set (b, n_p·d), the sort order
    (b, H·d) of the flattened ``values`` (before the copies), class (b, n_p·d) or None
    """
    eigenvalue, harmonic, set_, order, cls = merge_harmonics(values, n_packets, m)
    return eigenvalue, harmonic, set_, order, cls if classes else None


def harmonic_modes(
    system: BladeSystem, m: int, owner: IntArray, theta: FloatArray,
    standing: npt.NDArray[np.bool_],
) -> tuple[FloatArray, npt.NDArray[np.complex128]]:
    """Eigenvalues and complex harmonic eigenvectors of K_h, for mode shapes.

    The real form R_h (:func:`pipeline.model.assembly.harmonic_real`) for the complex harmonics
    and its two mirror halves for the standing ones (θ = 0, π), by LAPACK.

    Parameters
    ----------
    system : whitened blade system; m : blades per packet
    owner, theta : (P,) design and 2πh/n_p of each problem; standing : (P,) θ ∈ {0, π}

    Returns
    -------
    values (P, mμ) ascending, vectors (P, mμ, mμ) complex, columns in whitened coordinates
    """
    mu = system.stiffness.shape[-1]
    d = m * mu
    k0 = packet_stiffness(system, m)
    values = np.empty((owner.shape[0], d))
    vectors = np.empty((owner.shape[0], d, d), dtype=np.complex128)
    general = np.flatnonzero(~standing)
    if general.size:
        w, y = np.linalg.eigh(harmonic_real(k0, system.disc, owner[general], theta[general]))
        # back to the complex harmonic vectors x = U y (assembly.unmirror)
        x = unmirror(np.swapaxes(y, 1, 2).reshape(-1, d, m, mu), m)
        vectors[general] = np.swapaxes(x.reshape(-1, d, d), 1, 2)
        values[general] = w
    split = np.flatnonzero(standing)
    if split.size:
        # θ = 0, π: R commutes with the blade reversal J; solve its two mirror halves
        halves = standing_halves(k0, system.disc, owner[split], theta[split], m)
        bases = [q for q in mirror_bases(m, mu) if q.shape[1]]
        solved = [np.linalg.eigh(half) for half in halves]
        w_all = np.concatenate([w for w, _ in solved], axis=1)
        y_all = np.concatenate([q @ y for q, (_, y) in zip(bases, solved, strict=True)],
                               axis=2)
        order = np.argsort(w_all, axis=1)
        values[split] = np.take_along_axis(w_all, order, axis=1)
        vectors[split] = np.take_along_axis(y_all, order[:, None, :], axis=2)
    return values, vectors


def harmonic_values(
    system: BladeSystem, m: int, owner: IntArray, h: IntArray, n_packets: IntArray,
    modes: tuple[FloatArray, FloatArray] | None = None,
    standing_out: dict[bool, tuple[IntArray, FloatArray, IntArray]] | None = None,
    count: int | None = None,
) -> FloatArray:
    """Eigenvalues of K_h for each problem (design owner[p], harmonic h[p]), ascending.

    Diagonal plus rank one in the path modes of the packet (:func:`packet_modes`): the
    poles Θ (eigenvalues of the blocks B_j) are shared by all harmonics of a design, and
    harmonic h only scales the weights, by 4 sin²(πh/n_p) on even path modes j and
    4 cos²(πh/n_p) on odd ones. For h = 0 (h = n_p/2) the even (odd) weights vanish
    exactly: those poles are eigenvalues (mirror-symmetric or antisymmetric modes) and
    only the other half is solved, by the secular-equation solver. The eigenvectors, when wanted,
    follow in closed form (:class:`CyclicLoads`).

    Parameters
    ----------
    system : whitened blade system of B designs; m : blades per packet
    owner, h, n_packets : (P,) design, harmonic and n_p of each problem
    modes : the poles and weights (B, m, μ) of :func:`packet_modes`, if already computed
    standing_out : if given, filled with ``{h == 0: (problems, active roots, order)}`` of
        the standing harmonics (:func:`_standing`), for their eigenvectors
    count : only the lowest ``count`` eigenvalues of each problem (default all mμ), bit
        for bit the first ``count`` of all

    Returns
    -------
    array, shape (P, min(count, mμ)), ascending per row
    """
    theta, weight = packet_modes(system, m) if modes is None else modes  # (B, m, μ) each
    mu = theta.shape[2]
    d = m * mu
    r = d if count is None else min(count, d)
    values = np.empty((owner.shape[0], r))
    standing = (h == 0) | (2 * h == n_packets)
    # the general harmonics of a design share its poles: solved together, H at a time
    general = np.flatnonzero(~standing)
    general = general[np.argsort(owner[general], kind="stable")]
    designs, first, per_design = np.unique(owner[general], return_index=True,
                                           return_counts=True)
    for n_general in np.unique(per_design):
        rows = np.flatnonzero(per_design == n_general)
        problems = general[first[rows][:, None] + np.arange(n_general)]  # (rows, H)
        w = harmonic_weights(weight[owner[problems.ravel()]], h[problems.ravel()],
                             n_packets[problems.ravel()])
        poles = theta[designs[rows]].reshape(-1, m * mu)
        values[problems] = rank_one_eigenvalues(
            poles, w.reshape(rows.size, n_general, m * mu), r)
    for zero_h in (True, False):
        sel = np.flatnonzero(standing & ((h == 0) == zero_h))
        if sel.size:
            values[sel], solved, order = _standing(theta[owner[sel]], weight[owner[sel]],
                                                   zero_h, r)
            if standing_out is not None:
                standing_out[zero_h] = (sel, solved, order)
    return values


def _standing(theta: FloatArray, weight: FloatArray, zero_h: bool, count: int | None = None
              ) -> tuple[FloatArray, FloatArray, IntArray]:
    """Eigenvalues of standing harmonics (h = 0 or n_p/2) from their designs' path modes.

    Only the active path modes (odd j for h = 0, even j for h = n_p/2) carry the rank-one
    term, with weights 4 q_j(0)² (P_jᵀDP_j)_ii; the others' poles are eigenvalues.

    Parameters
    ----------
    theta, weight : (S, m, μ) of each problem's design; zero_h : h = 0 (else n_p/2)
    count : only the lowest ``count`` values (default all mμ)

    Returns
    -------
    values (S, c) ascending, c = min(count, mμ); the active roots (S, a) ascending (the
    lowest c of them at most); the order (S, c) into the active roots followed by the free
    poles that gives ``values``
    """
    s, m, mu = theta.shape
    c = m * mu if count is None else min(count, m * mu)
    even = np.arange(m) % 2 == 0
    active = ~even if zero_h else even
    free = theta[:, ~active].reshape(s, -1)
    solved = np.empty((s, 0))
    if active.any():
        solved = rank_one_eigenvalues(theta[:, active].reshape(s, -1),
                                      4.0 * weight[:, active].reshape(s, -1), c)
        free = np.concatenate([solved, free], axis=1)
    order = np.argsort(free, axis=1, kind="stable")[:, :c]
    return np.take_along_axis(free, order, axis=1), solved, order


class CyclicLoads:
    """Blade loads of the cyclic solver's modes, computed from the eigenvalues when asked.

    In path-mode coordinates the eigenvector of root λ of harmonic h is y_ji ∝
    u_ji / (Θ_ji − λ), u_ji = q_j(0)((−1)^j − z) (P_jᵀd)_i, z = e^{2πih/n_p}
    (:func:`pipeline.model.kernels.root_vector`, no dense eigenvectors), and
    blade b of packet 0 carries c_b = Σ_j q_j(b) Σ_i (P_jᵀ ℓ)_i y_ji for the whitened
    load ℓ: the travelling wave of class h (packet p is e^{−2πihp/n_p} times packet 0);
    its mirror image (class n_p − h) carries conj(c) (:mod:`pipeline.model.excitation`).
    Only the lowest ``n_roots`` roots of each harmonic have loads.

    Parameters
    ----------
    m : blades per packet
    modes : poles, weights and the projections P_jᵀd and P_jᵀℓ of the disc vector and
        the whitened blade load ℓ = L⁻¹∫φ dξ (each (B, m, μ)), of
        :func:`pipeline.model.assembly.packet_mode_projections`
    owner, h, n_packets : (P,) design, harmonic and n_p of each problem
    values : (P, r) the lowest r eigenvalues of each problem (r = mμ unless only the
        lowest sets were solved), ascending (:func:`harmonic_values`)
    n_roots : roots with loads per problem (≤ r)
    standing : the standing harmonics' ``{h == 0: (problems, active roots, order)}``
        (``standing_out`` of :func:`harmonic_values`)
    """

    def __init__(self, m: int,
                 modes: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
                 owner: IntArray, h: IntArray, n_packets: IntArray, values: FloatArray,
                 n_roots: int, standing: dict[bool, tuple[IntArray, FloatArray, IntArray]]):
        theta, weight, t, sl = modes  # t the signed P_jᵀd, sl P_jᵀℓ
        standing_row = np.full(owner.shape[0], -1, dtype=np.int64)
        for sel, _, _ in standing.values():
            standing_row[sel] = np.arange(sel.shape[0])
        self.m = m
        # row (j, i): what a unit amplitude of path coordinate (j, i) adds to column j,
        # the sign of z_ji folded in
        rows = sl * np.where(t < 0.0, -1.0, 1.0)  # (B, m, μ)
        empty = (np.zeros((0, 0)), np.zeros((0, values.shape[1]), dtype=np.int64))
        zero = standing.get(True)
        half = standing.get(False)
        self.arrays = CyclicArrays(
            theta=np.ascontiguousarray(theta), weight=np.ascontiguousarray(weight),
            rows=np.ascontiguousarray(rows), q=path_vectors(m), owner=owner.astype(np.int64),
            h=h.astype(np.int64), n_packets=n_packets.astype(np.int64),
            values=np.ascontiguousarray(values), n_roots=int(n_roots),
            standing_row=standing_row,
            solved_zero=np.ascontiguousarray(zero[1]) if zero else empty[0],
            order_zero=zero[2].astype(np.int64) if zero else empty[1],
            solved_half=np.ascontiguousarray(half[1]) if half else empty[0],
            order_half=half[2].astype(np.int64) if half else empty[1])

    def part(self, first: IntArray, order: IntArray, n_packets: int) -> CyclicPart:
        """The loads of designs whose harmonic 0 is problem ``first`` (b,), their spectra
        merged by ``order`` (b, H·r) (:func:`_merged_spectrum`), r values per harmonic."""
        return CyclicPart(self, first, order, n_packets)


class CyclicPart:
    """:class:`pipeline.model.spectra.LoadPart` of designs of one n_p (:class:`CyclicLoads`)."""

    def __init__(self, source: CyclicLoads, first: IntArray, order: IntArray, n_packets: int):
        self.source, self.first, self.order, self.n_packets = source, first, order, n_packets
        self.width = np.full(first.shape[0], source.m, dtype=np.int64)

    def take(self, row: IntArray, position: IntArray) -> ComplexArray:
        return part_loads(self.source.arrays, self.first, self.order, self.n_packets, row,
                          position)

    def scan_source(self, row: IntArray) -> ScanSource:
        return ScanSource(self.source.arrays, self.first[row], self.order[row])


def _tip_patterns(
    vectors: npt.NDArray[np.complex128], copies: IntArray, m: int, back: FloatArray,
    at_tip: FloatArray,
) -> tuple[IntArray, FloatArray]:
    """Nodal diameters and real tip-displacement patterns of one design's modes.

    Parameters
    ----------
    vectors : (H, d, d) complex harmonic eigenvectors (columns), whitened coordinates
    copies : (n_p,) harmonic of each copy (:func:`harmonic_copies`)
    back : (μ, μ) L⁻ᵀ; at_tip : (μ,) φ(1)

    Returns
    -------
    nodal diameter (n_p·d,), patterns (n_p·d, n), in the unsorted copy order; the first
    copy of a harmonic shows the real part of the travelling wave z^p x_j, the second
    its imaginary part.
    """
    n_p = copies.shape[0]
    d = vectors.shape[1]
    mu = back.shape[0]
    n = n_p * m
    nds, pats = [], []
    for c, hc in enumerate(copies):
        x = vectors[hc].T.reshape(d, m, mu)
        tip = (x @ back.T) @ at_tip  # (modes, m)
        z = np.exp(2j * np.pi * hc / n_p) ** np.arange(n_p)
        wave = (z[None, :, None] * tip[:, None, :]).reshape(d, n)
        power = np.abs(np.fft.fft(wave, axis=1)) ** 2
        kmax = np.argmax(power, axis=1)
        nds.append(np.minimum(kmax, n - kmax))
        second = c > 0 and copies[c - 1] == hc
        # the real part of a standing (h = 0, n_p/2) mode may vanish: take the larger part
        re, im = wave.real, wave.imag
        if not second:
            part = np.where(np.abs(re).max(axis=1, keepdims=True)
                            >= np.abs(im).max(axis=1, keepdims=True), re, im)
        else:
            part = im
        norm = np.max(np.abs(part), axis=1, keepdims=True)
        pats.append(part / np.where(norm > 0, norm, 1.0))
    return np.concatenate(nds), np.concatenate(pats)


def _solve_dense(
    designs: DesignBatch, blade: BladeMatrices, index: IntArray, mode_shapes: bool,
    load_sets: int = 0,
) -> list[_Part]:
    """Reference path: assemble each design's full system and call scipy.linalg.eigh.

    With ``load_sets``, every mode's blade loads over all n blades (load class −1)."""
    parts = []
    for i in range(len(designs)):
        one = blade.take(slice(i, i + 1))
        n, n_p = int(designs.n_blades[i]), int(designs.n_packets[i])
        k, mass = assemble_full(one, float(designs.speed[i]), float(designs.hub_radius[i]),
                                float(designs.disc_stiffness[i]),
                                float(designs.shroud_stiffness[i]), n, n_p)
        w, v = scipy.linalg.eigh(k, mass)
        mu = one.mass.shape[-1]
        m = n // n_p
        # label each mode by its dominant packet harmonic (coordinates made mass-orthonormal)
        chol = np.linalg.cholesky(one.mass[0])
        x = (v.T.reshape(-1, n, mu) @ chol).reshape(-1, n_p, m * mu)
        power = np.sum(np.abs(np.fft.fft(x, axis=1)) ** 2, axis=2)
        hmax = np.argmax(power, axis=1)
        sets = np.arange(w.shape[0]) // n + 1
        part = _Part(index=index[i:i + 1], eigenvalue=w[None], harmonic=np.minimum(
            hmax, n_p - hmax)[None], set=sets[None], stable=np.array([w[0] >= 0.0]),
            sets_overlap=np.array([False]))
        if mode_shapes:
            tip = v.T.reshape(-1, n, mu) @ one.at_tip[0]
            spec = np.abs(np.fft.fft(tip, axis=1)) ** 2
            kmax = np.argmax(spec, axis=1)
            norm = np.max(np.abs(tip), axis=1, keepdims=True)
            part = replace(part, nodal_diameter=np.minimum(kmax, n - kmax)[None],
                           tip_shapes=[tip / np.where(norm > 0, norm, 1.0)])
        if load_sets:
            blade_loads = (v.T.reshape(-1, n, mu) @ one.load[0]).astype(np.complex128)
            part = replace(part, loads=StoredLoads(blade_loads[None]),
                           load_class=np.full((1, w.shape[0]), -1, dtype=np.int64))
        parts.append(part)
    return parts
