"""Single-blade Rayleigh-Ritz matrices of the tapered rotating blade (docs/model.md, eq. 15).

For B designs with μ functions per blade, every matrix has shape (B, μ, μ):

    M_ij   = ∫ (1−αξ)(1−βξ)  φ_i  φ_j  dξ
    K^B_ij = ∫ (1−αξ)³(1−βξ) φ_i'' φ_j'' dξ
    K^G_ij = ∫ g(ξ) φ_i' φ_j' dξ,  g = δ g_hub(ξ) + g_tip(ξ)

g is the centrifugal tension ∫_ξ^1 (1−αs)(1−βs)(δ+s) ds (eq. 17, without the spurious ½
printed in eq. 15). It is linear in δ, so K^G is stored as its two parts and designs that
differ only in hub radius, speed or spring stiffness share one evaluation.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline._arrays import FloatArray, IntArray
from pipeline.model.basis import (
    BasisValues,
    cantilever_basis,
    enriched_basis,
    reference_speed,
)
from pipeline.model.parameters import DesignBatch
from pipeline.model.section import (
    centrifugal_tension,
    flexural_rigidity,
    mass_density,
    tension_hub,
    tension_tip,
)

__all__ = ["BLADE_CACHE", "ENRICHED_BLOCK", "BladeCache", "BladeMatrices", "blade_matrices",
           "blade_matrices_from_basis", "cached_blade_matrices", "cached_rows",
           "centrifugal_tension", "distinct_blades", "enriched_blocks", "flatten", "unflatten"]


@dataclass(frozen=True)
class BladeMatrices:
    """Rayleigh-Ritz matrices of B blades (μ functions each).

    Attributes
    ----------
    mass, bending, geometric_hub, geometric_tip : (B, μ, μ)
        M, K^B and the two parts of K^G = δ·geometric_hub + geometric_tip.
    at_disc, at_shroud : (B, μ)
        φ(ξ_D), φ(ξ_S): a spring κ at ξ_c adds κ φ(ξ_c) φ(ξ_c)ᵀ blocks.
    at_tip : (B, μ)
        φ(1), for tip displacements of mode shapes.
    load : (B, μ)
        ∫₀¹ φ dξ: the work of a unit spanwise-uniform load, for engine-order excitation
        (:mod:`pipeline.model.excitation`).
    """

    mass: FloatArray
    bending: FloatArray
    geometric_hub: FloatArray
    geometric_tip: FloatArray
    at_disc: FloatArray
    at_shroud: FloatArray
    at_tip: FloatArray
    load: FloatArray

    def take(self, rows: npt.ArrayLike | slice) -> BladeMatrices:
        """The matrices of blades ``rows`` (an index array or a slice)."""
        return BladeMatrices(**{k: getattr(self, k)[rows] for k in self.__dataclass_fields__})

    @staticmethod
    def concatenate(parts: Sequence[BladeMatrices]) -> BladeMatrices:
        """The blades of ``parts`` one after the other."""
        return BladeMatrices(**{k: np.concatenate([getattr(p, k) for p in parts])
                                for k in BladeMatrices.__dataclass_fields__})

    def geometric(self, hub_radius: FloatArray) -> FloatArray:
        """K^G for hub radii δ, shape (B,) -> (B, μ, μ)."""
        return hub_radius[:, None, None] * self.geometric_hub + self.geometric_tip

    def rotating_stiffness(self, speed: FloatArray, hub_radius: FloatArray) -> FloatArray:
        """K^B + γ²(K^G − M), shape (B, μ, μ)."""
        g2 = (speed**2)[:, None, None]
        return self.bending + g2 * (self.geometric(hub_radius) - self.mass)


def _weighted_gram(weight: FloatArray, f: FloatArray) -> FloatArray:
    """∫ weight f_i f_j: weight (B, Q), f (B, Q, μ) -> (B, μ, μ)."""
    if f.strides[0] == 0:  # one basis for all designs (broadcast): products formed once
        products = f[0][:, :, None] * f[0][:, None, :]  # (Q, μ, μ), symmetric
        # one product per design (stacked), not one (B, Q) @ (Q, μ²): a BLAS product's
        # rounding may depend on its row count, and a blade must not depend on its batch
        rows = np.matmul(weight[:, None, :], products.reshape(f.shape[1], -1))[:, 0]
        return rows.reshape(-1, *products.shape[1:])
    wf = weight[:, :, None] * f
    gram = np.matmul(np.swapaxes(f, 1, 2), wf)
    return 0.5 * (gram + np.swapaxes(gram, 1, 2))


def blade_matrices_from_basis(
    values: BasisValues, thickness_taper: FloatArray, width_taper: FloatArray
) -> BladeMatrices:
    """Matrices of eq. (15) by quadrature of a basis evaluated at its points."""
    a = thickness_taper[:, None]
    b = width_taper[:, None]
    x, w = values.points, values.weights
    return BladeMatrices(
        mass=_weighted_gram(w * mass_density(x, a, b), values.phi),
        bending=_weighted_gram(w * flexural_rigidity(x, a, b), values.ddphi),
        geometric_hub=_weighted_gram(w * tension_hub(x, a, b), values.dphi),
        geometric_tip=_weighted_gram(w * tension_tip(x, a, b), values.dphi),
        at_disc=np.ascontiguousarray(values.at_disc),
        at_shroud=np.ascontiguousarray(values.at_shroud),
        at_tip=np.ascontiguousarray(values.at_tip),
        load=np.einsum("bq,bqi->bi", values.weights, values.phi),
    )


def blade_matrices(
    basis: str, n_modes: int, thickness_taper: FloatArray, width_taper: FloatArray,
    disc_position: FloatArray, shroud_position: FloatArray,
    speed: FloatArray | None = None, hub_radius: FloatArray | None = None,
    quadrature_order: int | None = None,
) -> BladeMatrices:
    """Single-blade matrices for B blades sharing one basis kind and μ.

    Parameters
    ----------
    basis : "cantilever" or "enriched"
    n_modes : μ, functions per blade
    thickness_taper, width_taper, disc_position, shroud_position : arrays, shape (B,)
    speed, hub_radius : arrays, shape (B,), default 0; used by ``enriched`` only, whose
        functions include the rotating blade's own modes
    quadrature_order : Gauss points (per panel for ``enriched``); default resolves mode μ

    Returns
    -------
    BladeMatrices with arrays of shape (B, μ, μ) and (B, μ)
    """
    alpha = np.asarray(thickness_taper, dtype=np.float64)
    beta = np.asarray(width_taper, dtype=np.float64)
    xd = np.asarray(disc_position, dtype=np.float64)
    xs = np.asarray(shroud_position, dtype=np.float64)
    if basis == "enriched" and alpha.shape[0] > ENRICHED_BLOCK:
        rotation = {k: None if v is None else np.asarray(v, dtype=np.float64)
                    for k, v in (("speed", speed), ("hub_radius", hub_radius))}
        return BladeMatrices.concatenate([
            blade_matrices(basis, n_modes, alpha[b], beta[b], xd[b], xs[b],
                           **{k: None if v is None else v[b] for k, v in rotation.items()},
                           quadrature_order=quadrature_order)
            for b in enriched_blocks(alpha.shape[0])])
    if basis == "cantilever":
        values = cantilever_basis(n_modes, xd, xs, quadrature_order)
    elif basis == "enriched":
        values = enriched_basis(
            n_modes, alpha, beta, xd, xs, quadrature_order,
            speed=None if speed is None else np.asarray(speed, dtype=np.float64),
            hub_radius=None if hub_radius is None else np.asarray(hub_radius, dtype=np.float64))
    else:
        raise ValueError(f"unknown basis {basis!r}")
    return blade_matrices_from_basis(values, alpha, beta)


ENRICHED_BLOCK = 128
"""Blades whose enriched basis :func:`blade_matrices` builds at once. The basis of a
blade does not depend on the other blades of its call, bit for bit
(tests/model/test_basis.py), so the blocks change nothing but the working set: the point
values of thousands of blades' pools (tens of MB) would not stay in the cache, those of
a block do (a fifth to a third less time for blades that share nothing,
``benchmarks/bench_solver.py --blades-only``)."""


def enriched_blocks(count: int) -> list[slice]:
    """Consecutive slices of at most :data:`ENRICHED_BLOCK` of ``count`` blades."""
    return [slice(start, start + ENRICHED_BLOCK) for start in range(0, count, ENRICHED_BLOCK)]


class BladeCache:
    """Blade matrices of the blades solved last in this process, within a byte budget
    (least recently used out first).

    A blade's matrices do not depend on the other blades of its batch, bit for bit
    (tests/model/test_basis.py), so a hit gives exactly the bits a fresh computation
    would: a grid that repeats blades across its chunks (``grid-million``: 5,000 distinct
    blades, 1,000-2,000 of them in each chunk of 5,000 designs) builds each basis once per
    worker instead of once per chunk. Entries are flat float64 rows (:func:`flatten`);
    safe to share between threads.
    """

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._rows: OrderedDict[Hashable, FloatArray] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def get(self, keys: Sequence[Hashable]) -> list[FloatArray | None]:
        """The stored row of each key, or None (hits become the most recent)."""
        out: list[FloatArray | None] = []
        with self._lock:
            for key in keys:
                row = self._rows.get(key)
                if row is not None:
                    self._rows.move_to_end(key)
                out.append(row)
        return out

    def put(self, keys: Sequence[Hashable], rows: FloatArray) -> None:
        """Store ``rows`` (len(keys), L) under ``keys``, evicting the oldest over budget."""
        with self._lock:
            for key, row in zip(keys, rows, strict=True):
                if row.nbytes > self.max_bytes:
                    return
                old = self._rows.pop(key, None)
                if old is not None:
                    self._bytes -= old.nbytes
                stored = row.copy()
                stored.setflags(write=False)
                self._rows[key] = stored
                self._bytes += stored.nbytes
                while self._bytes > self.max_bytes:
                    _, dropped = self._rows.popitem(last=False)
                    self._bytes -= dropped.nbytes

    def clear(self) -> None:
        with self._lock:
            self._rows.clear()
            self._bytes = 0

    def __len__(self) -> int:
        return len(self._rows)

    @property
    def nbytes(self) -> int:
        """Bytes of the stored rows."""
        return self._bytes


BLADE_CACHE = BladeCache(64 * 2**20)
"""The process's blade cache (64 MiB: ~20,000 blades at μ = 9), used by
:func:`cached_blade_matrices` and
:func:`pipeline.model.coupled.cached_coupled_blade_matrices` (through
:func:`cached_rows`)."""

_MATRIX_FIELDS = ("mass", "bending", "geometric_hub", "geometric_tip")
_VECTOR_FIELDS = ("at_disc", "at_shroud", "at_tip", "load")


def flatten(mats: BladeMatrices) -> FloatArray:
    """(B, 4μ² + 4μ) rows: the matrices, then the vectors, in field order."""
    b = mats.mass.shape[0]
    return np.concatenate([getattr(mats, k).reshape(b, -1)
                           for k in (*_MATRIX_FIELDS, *_VECTOR_FIELDS)], axis=1)


def unflatten(rows: FloatArray, mu: int) -> BladeMatrices:
    """Inverse of :func:`flatten`."""
    out: dict[str, FloatArray] = {}
    at = 0
    for k in _MATRIX_FIELDS:
        out[k] = np.ascontiguousarray(rows[:, at:at + mu * mu]).reshape(-1, mu, mu)
        at += mu * mu
    for k in _VECTOR_FIELDS:
        out[k] = np.ascontiguousarray(rows[:, at:at + mu])
        at += mu
    return BladeMatrices(**out)


def cached_rows(
    key: tuple[Hashable, ...], blades: FloatArray, build: Callable[[FloatArray], FloatArray],
    width: int, cache: BladeCache | None = None,
) -> FloatArray:
    """Flat rows of distinct blades through a :class:`BladeCache`: those stored under
    ``key + tuple(blade)`` as they are, the others from ``build`` (then stored).

    Parameters
    ----------
    key : what the rows depend on besides the blade (model, basis, μ, quadrature)
    blades : (B, D) the blades' parameters
    build : missing blades (B', D) -> their rows (B', width); each row must depend on its
        blade alone, so that a stored row is the one a fresh build gives
    width : row length (for B = 0)
    cache : default :data:`BLADE_CACHE`

    Returns
    -------
    (B, width) rows in the order of ``blades``
    """
    cache = BLADE_CACHE if cache is None else cache
    keys = [key + tuple(row) for row in blades.tolist()]
    found = cache.get(keys)
    missing = np.array([i for i, row in enumerate(found) if row is None], dtype=np.intp)
    if missing.size:
        fresh = build(blades[missing])
        cache.put([keys[i] for i in missing], fresh)
        for j, i in enumerate(missing):
            found[i] = fresh[j]
    if not keys:
        return np.empty((0, width))
    return np.stack([row for row in found if row is not None])


def distinct_blades(designs: DesignBatch
                    ) -> Iterator[tuple[str, int, IntArray, FloatArray, IntArray]]:
    """The designs of each (basis, μ) and the distinct blades among them.

    A blade is its row (α, β, ξ_D, ξ_S), with (γ_ref, δ) for ``enriched``, whose functions
    depend on the rotation too (the blade's own modes, built at the reference speed
    γ_ref of :func:`pipeline.model.basis.reference_speed`; the ring is solved at γ).

    Yields
    ------
    basis, μ, index (b,) the designs' positions in the batch, blades (u, 4) or (u, 6) the
    distinct rows (:func:`cached_blade_matrices`), inverse (b,) each design's row
    """
    keys = np.stack([designs.thickness_taper, designs.width_taper, designs.disc_position,
                     designs.shroud_position, reference_speed(designs.speed),
                     designs.hub_radius], axis=1)
    for basis in np.unique(designs.basis):
        width = 6 if basis == "enriched" else 4
        for mu in np.unique(designs.n_modes[designs.basis == basis]):
            index = np.flatnonzero((designs.basis == basis) & (designs.n_modes == mu))
            uniq, inverse = np.unique(keys[index, :width], axis=0, return_inverse=True)
            yield str(basis), int(mu), index, uniq, inverse.reshape(-1)


def cached_blade_matrices(
    basis: str, n_modes: int, blades: FloatArray, quadrature_order: int | None = None,
    cache: BladeCache | None = None,
) -> BladeMatrices:
    """:func:`blade_matrices` of distinct blades, through the process's :class:`BladeCache`.

    Parameters
    ----------
    basis, n_modes, quadrature_order : as :func:`blade_matrices`
    blades : (B, 4) rows (α, β, ξ_D, ξ_S), or (B, 6) with (γ, δ) for ``enriched``
    cache : default :data:`BLADE_CACHE`

    Returns
    -------
    BladeMatrices with leading dimension B, bit for bit those of :func:`blade_matrices`
    """
    def build(sub: FloatArray) -> FloatArray:
        rotating = sub.shape[1] == 6
        return flatten(blade_matrices(
            basis, n_modes, sub[:, 0], sub[:, 1], sub[:, 2], sub[:, 3],
            speed=sub[:, 4] if rotating else None, hub_radius=sub[:, 5] if rotating else None,
            quadrature_order=quadrature_order))

    rows = cached_rows((basis, n_modes, quadrature_order or 0), blades, build,
                       4 * n_modes * (n_modes + 1), cache)
    return unflatten(rows, n_modes)
