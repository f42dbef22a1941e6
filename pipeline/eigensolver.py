"""Batched natural frequencies of multi-packet blade systems.

Two paths give the same spectrum:

``cyclic`` (default)
    Blade matrices for every distinct blade (taper, spring positions, basis), whitened by
    the Cholesky factor of the blade mass (shared by all harmonics); then one real
    symmetric problem of size mμ per packet harmonic h = 0..⌊n_p/2⌋ (see
    :mod:`pipeline.assembly`), batched across designs and across n_p for equal m and μ,
    and the real harmonics split further by the packet's mirror symmetry.
``dense``
    The literal nμ×nμ assembly solved per design with :func:`scipy.linalg.eigh`; the
    reference the cyclic path is tested against.

Results are ragged (designs may differ in nμ): flat arrays with ``offsets`` as in an
Arrow list array, so design ``i`` owns ``frequency[offsets[i]:offsets[i+1]]``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.linalg

from pipeline.assembly import (
    assemble_full,
    harmonic_real,
    mirror_bases,
    packet_stiffness,
    unmirror,
    whiten,
)
from pipeline.blade import BladeMatrices, blade_matrices
from pipeline.parameters import DesignBatch

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

METHODS: tuple[str, ...] = ("cyclic", "dense")


@dataclass(frozen=True)
class Spectra:
    """Natural frequencies of B designs, ascending per design.

    Attributes
    ----------
    offsets : (B+1,)
        Design i owns entries offsets[i]:offsets[i+1] (n_blades·n_modes of them).
    frequency : (T,)
        Signed dimensionless frequencies ωT: sqrt(ω²), or −sqrt(−ω²) where ω² < 0.
    eigenvalue : (T,)
        ω².
    harmonic : (T,)
        Packet harmonic index h in 0..⌊n_p/2⌋ (packet-level nodal diameter).
    set : (T,)
        1-based frequency set (family of the s-th single-blade mode).
    stable : (B,)
        False when any ω² < 0 (static divergence).
    sets_overlap : (B,)
        True when some set's highest frequency exceeds the next set's lowest.
    nodal_diameter : (T,) or None
        Blade-level nodal diameter (dominant spatial harmonic over the n blades, folded
        to 0..⌊n/2⌋), when mode shapes were requested.
    tip_shapes : list of B arrays (N_i, n_i) or None
        Tip displacement of every blade in each mode (real, max |u| = 1).
    """

    offsets: IntArray
    frequency: FloatArray
    eigenvalue: FloatArray
    harmonic: IntArray
    set: IntArray
    stable: npt.NDArray[np.bool_]
    sets_overlap: npt.NDArray[np.bool_]
    nodal_diameter: IntArray | None = None
    tip_shapes: list[FloatArray] | None = None

    def __len__(self) -> int:
        return int(self.offsets.shape[0] - 1)

    def design(self, i: int) -> dict[str, FloatArray | IntArray]:
        """Arrays of design ``i``: frequency, eigenvalue, harmonic, set (+ shapes)."""
        sl = slice(int(self.offsets[i]), int(self.offsets[i + 1]))
        out: dict[str, FloatArray | IntArray] = {
            "frequency": self.frequency[sl], "eigenvalue": self.eigenvalue[sl],
            "harmonic": self.harmonic[sl], "set": self.set[sl],
        }
        if self.nodal_diameter is not None:
            out["nodal_diameter"] = self.nodal_diameter[sl]
        if self.tip_shapes is not None:
            out["tip_shapes"] = self.tip_shapes[i]
        return out

    def rectangular(self) -> Iterator[tuple[IntArray, FloatArray, IntArray, IntArray]]:
        """Groups of designs with equal spectrum length N.

        Yields
        ------
        index : (b,) design positions; frequency, harmonic, set : (b, N)
        """
        counts = np.diff(self.offsets)
        for n in np.unique(counts):
            index = np.flatnonzero(counts == n)
            rows = self.offsets[index][:, None] + np.arange(n)
            yield index, self.frequency[rows], self.harmonic[rows], self.set[rows]


def signed_sqrt(eigenvalue: FloatArray) -> FloatArray:
    """sqrt(ω²) where ω² ≥ 0, −sqrt(−ω²) where ω² < 0."""
    return np.sign(eigenvalue) * np.sqrt(np.abs(eigenvalue))


def design_blade_matrices(
    designs: DesignBatch, quadrature_order: int | None = None
) -> dict[tuple[str, int], tuple[IntArray, BladeMatrices]]:
    """Blade matrices per (basis, μ), each computed once per distinct blade.

    Returns
    -------
    dict mapping (basis, μ) to (design positions (b,), matrices with leading dim b)
    """
    out: dict[tuple[str, int], tuple[IntArray, BladeMatrices]] = {}
    keys = np.stack([designs.thickness_taper, designs.width_taper,
                     designs.disc_position, designs.shroud_position], axis=1)
    for basis in np.unique(designs.basis):
        for mu in np.unique(designs.n_modes[designs.basis == basis]):
            index = np.flatnonzero((designs.basis == basis) & (designs.n_modes == mu))
            uniq, inverse = np.unique(keys[index], axis=0, return_inverse=True)
            mats = blade_matrices(str(basis), int(mu), uniq[:, 0], uniq[:, 1], uniq[:, 2],
                                  uniq[:, 3], quadrature_order)
            inverse = inverse.reshape(-1)
            out[(str(basis), int(mu))] = (index, BladeMatrices(
                **{k: getattr(mats, k)[inverse] for k in mats.__dataclass_fields__}))
    return out


def solve(
    designs: DesignBatch, *, method: str = "cyclic", mode_shapes: bool = False,
    quadrature_order: int | None = None,
) -> Spectra:
    """All n·μ natural frequencies of every design, with harmonic and set labels.

    Parameters
    ----------
    designs : B validated designs
    method : "cyclic" (batched, symmetry-reduced) or "dense" (assembled reference)
    mode_shapes : also return tip displacements per blade and nodal diameters
    quadrature_order : Gauss points for the blade integrals (default resolves mode μ)
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: must be one of {METHODS}")
    parts: list[_Part] = []
    for index, blade in design_blade_matrices(designs, quadrature_order).values():
        sub = designs.take(index)
        if method == "dense":
            parts.append(_solve_dense(sub, blade, index, mode_shapes))
            continue
        m_all = sub.blades_per_packet
        for m in np.unique(m_all):
            sel = np.flatnonzero(m_all == m)
            blade_sel = BladeMatrices(**{k: getattr(blade, k)[sel]
                                         for k in blade.__dataclass_fields__})
            parts.append(_solve_cyclic(sub.take(sel), blade_sel, int(m), index[sel],
                                       mode_shapes))
    return _merge(parts, len(designs), mode_shapes)


@dataclass(frozen=True)
class _Part:
    """Spectra of some designs, flat and sorted per design, before merging."""

    index: IntArray  # (b,) positions in the full batch
    counts: IntArray  # (b,) spectrum length of each
    eigenvalue: FloatArray  # (Σ counts,)
    harmonic: IntArray
    set: IntArray
    nodal_diameter: IntArray | None
    tip_shapes: list[FloatArray] | None


def _merge(parts: list[_Part], n_designs: int, mode_shapes: bool) -> Spectra:
    """Scatter parts back into the batch order and derive the per-design flags."""
    counts = np.zeros(n_designs, dtype=np.int64)
    for part in parts:
        counts[part.index] = part.counts
    offsets = np.concatenate([[0], np.cumsum(counts)])
    total = int(offsets[-1])
    eigenvalue = np.empty(total)
    harmonic = np.empty(total, dtype=np.int64)
    set_ = np.empty(total, dtype=np.int64)
    nodal = np.empty(total, dtype=np.int64) if mode_shapes else None
    shapes: list[FloatArray] = [np.empty((0, 0))] * n_designs
    for part in parts:
        starts = offsets[part.index]
        dest = np.repeat(starts - np.cumsum(part.counts) + part.counts, part.counts) + np.arange(
            int(part.counts.sum()))
        eigenvalue[dest] = part.eigenvalue
        harmonic[dest] = part.harmonic
        set_[dest] = part.set
        if nodal is not None and part.nodal_diameter is not None:
            nodal[dest] = part.nodal_diameter
        if part.tip_shapes is not None:
            for i, shape in zip(part.index, part.tip_shapes, strict=True):
                shapes[int(i)] = shape
    owner = np.repeat(np.arange(n_designs), counts)
    stable = np.ones(n_designs, dtype=bool)
    stable[owner[eigenvalue < 0.0]] = False
    return Spectra(
        offsets=offsets, frequency=signed_sqrt(eigenvalue), eigenvalue=eigenvalue,
        harmonic=harmonic, set=set_, stable=stable,
        sets_overlap=_sets_overlap(owner, eigenvalue, set_, n_designs),
        nodal_diameter=nodal, tip_shapes=shapes if mode_shapes else None,
    )


def _sets_overlap(
    owner: IntArray, eigenvalue: FloatArray, set_: IntArray, n_designs: int
) -> npt.NDArray[np.bool_]:
    """Per design: does any set s reach above the lowest value of set s + 1?"""
    n_sets = int(set_.max()) + 1 if set_.size else 1
    key = owner * n_sets + set_
    hi = np.full(n_designs * n_sets, -np.inf)
    lo = np.full(n_designs * n_sets, np.inf)
    np.maximum.at(hi, key, eigenvalue)
    np.minimum.at(lo, key, eigenvalue)
    hi, lo = hi.reshape(n_designs, n_sets), lo.reshape(n_designs, n_sets)
    return np.any(hi[:, :-1] > lo[:, 1:], axis=1)


def _solve_cyclic(
    designs: DesignBatch, blade: BladeMatrices, m: int, index: IntArray, mode_shapes: bool
) -> _Part:
    """Designs sharing m and μ (any n_p): one batched eigensolve per problem class."""
    system = whiten(blade, designs.speed, designs.hub_radius, designs.disc_stiffness,
                    designs.shroud_stiffness)
    mu = blade.mass.shape[-1]
    d = m * mu
    n_p = designs.n_packets
    k0 = packet_stiffness(system, m)

    # problems: one per (design, h), h = 0..⌊n_p/2⌋
    n_harm = n_p // 2 + 1
    owner = np.repeat(np.arange(len(designs)), n_harm)
    h = np.arange(owner.shape[0]) - np.repeat(np.cumsum(n_harm) - n_harm, n_harm)
    theta = 2.0 * np.pi * h / n_p[owner]
    real = (h == 0) | (2 * h == n_p[owner])
    mult = np.where(real, 1, 2)

    values = np.empty((owner.shape[0], d))
    vectors = np.empty((owner.shape[0], d, d), dtype=np.complex128) if mode_shapes else None
    general = np.flatnonzero(~real)
    if general.size:
        r = harmonic_real(k0[owner[general]], system.disc[owner[general]], theta[general])
        if mode_shapes:
            w, y = np.linalg.eigh(r)
            assert vectors is not None
            vectors[general] = unmirror(y.reshape(-1, m, mu, d).transpose(0, 3, 1, 2),
                                        m).transpose(0, 2, 3, 1).reshape(-1, d, d)
        else:
            w = np.linalg.eigvalsh(r)
        values[general] = w
    split = np.flatnonzero(real)
    if split.size:
        r = harmonic_real(k0[owner[split]], system.disc[owner[split]], theta[split])
        q_sym, q_anti = mirror_bases(m, mu)
        ws, wa = [], []
        for q, acc in ((q_sym, ws), (q_anti, wa)):
            if q.shape[1] == 0:
                continue
            sub = q.T @ r @ q
            if mode_shapes:
                w, y = np.linalg.eigh(sub)
                acc.append((w, q @ y))
            else:
                acc.append((np.linalg.eigvalsh(sub), None))
        w_all = np.concatenate([a[0] for a in ws + wa], axis=1)
        order = np.argsort(w_all, axis=1)
        values[split] = np.take_along_axis(w_all, order, axis=1)
        if mode_shapes:
            assert vectors is not None
            y_all = np.concatenate([a[1] for a in ws + wa], axis=2)
            vectors[split] = np.take_along_axis(y_all, order[:, None, :], axis=2)

    # set = family of the s-th blade mode: the s-th group of m eigenvalues of each harmonic
    family = np.broadcast_to(np.arange(d) // m + 1, values.shape)
    rep = np.repeat(np.arange(owner.shape[0]), mult)
    # n_p (so the spectrum length) varies inside a part: sort per design on a flat layout
    flat_owner = np.repeat(owner[rep], d)
    flat_value = values[rep].reshape(-1)
    flat_harm = np.repeat(h[rep], d)
    flat_set = family[rep].reshape(-1)
    order = np.lexsort((flat_value, flat_owner))
    counts = np.bincount(flat_owner, minlength=len(designs))

    nd: IntArray | None = None
    shapes: list[FloatArray] | None = None
    if mode_shapes:
        assert vectors is not None
        nd_flat, shape_flat = _tip_patterns(vectors, rep, owner, h, n_p, m, mu, blade, system)
        nd = nd_flat[order]
        shapes = _split_rows(shape_flat[order], counts)
    return _Part(
        index=index, counts=counts, eigenvalue=flat_value[order], harmonic=flat_harm[order],
        set=flat_set[order], nodal_diameter=nd, tip_shapes=shapes,
    )


def _split_rows(a: np.ndarray, counts: IntArray) -> list[np.ndarray]:
    return np.split(a, np.cumsum(counts)[:-1])


def _tip_patterns(
    vectors: npt.NDArray[np.complex128], rep: IntArray, owner: IntArray, h: IntArray,
    n_p: IntArray, m: int, mu: int, blade: BladeMatrices, system: object,
) -> tuple[IntArray, FloatArray]:
    """Nodal diameters and real tip-displacement patterns of every repeated mode.

    Harmonic h ∉ {0, n_p/2} appears twice (h and n_p − h): the first copy shows the real
    part of the travelling wave z^p x_j, the second its imaginary part.
    """
    from pipeline.assembly import BladeSystem

    assert isinstance(system, BladeSystem)
    d = m * mu
    nds: list[IntArray] = []
    pats: list[FloatArray] = []
    first = np.ones(rep.shape[0], dtype=bool)
    first[1:] = rep[1:] != rep[:-1]
    for k, prob in enumerate(rep):
        b = owner[prob]
        x = vectors[prob].T.reshape(d, m, mu)  # (modes, blade j, whitened coords)
        eta = np.einsum("ij,mkj->mki", system.back[b], x)
        tip = eta @ blade.at_tip[b]  # (modes, m)
        npk = int(n_p[b])
        z = np.exp(2j * np.pi * h[prob] / npk) ** np.arange(npk)
        wave = (z[None, :, None] * tip[:, None, :]).reshape(d, npk * m)
        n = npk * m
        power = np.abs(np.fft.fft(wave, axis=1)) ** 2
        kmax = np.argmax(power, axis=1)
        nds.append(np.minimum(kmax, n - kmax))
        real_part = wave.real if first[k] else wave.imag
        if not first[k] or np.allclose(real_part, 0):
            real_part = wave.imag if first[k] else wave.real
        norm = np.max(np.abs(real_part), axis=1, keepdims=True)
        pats.append(real_part / np.where(norm > 0, norm, 1.0))
    return np.concatenate(nds), np.concatenate(pats)


def _solve_dense(
    designs: DesignBatch, blade: BladeMatrices, index: IntArray, mode_shapes: bool
) -> _Part:
    """Reference path: assemble each design's full system and call scipy.linalg.eigh."""
    eigs, harms, sets, nds, shapes = [], [], [], [], []
    for i in range(len(designs)):
        one = BladeMatrices(**{k: getattr(blade, k)[i:i + 1] for k in blade.__dataclass_fields__})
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
        eigs.append(w)
        harms.append(np.minimum(hmax, n_p - hmax))
        sets.append(np.arange(w.shape[0]) // n + 1)
        if mode_shapes:
            tip = v.T.reshape(-1, n, mu) @ one.at_tip[0]
            spec = np.abs(np.fft.fft(tip, axis=1)) ** 2
            kmax = np.argmax(spec, axis=1)
            nds.append(np.minimum(kmax, n - kmax))
            norm = np.max(np.abs(tip), axis=1, keepdims=True)
            shapes.append(tip / np.where(norm > 0, norm, 1.0))
    counts = np.array([e.shape[0] for e in eigs], dtype=np.int64)
    return _Part(
        index=index, counts=counts, eigenvalue=np.concatenate(eigs), harmonic=np.concatenate(harms),
        set=np.concatenate(sets), nodal_diameter=np.concatenate(nds) if mode_shapes else None,
        tip_shapes=shapes if mode_shapes else None,
    )
