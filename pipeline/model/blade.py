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

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.model.basis import BasisValues, cantilever_basis, enriched_basis
from pipeline.model.section import (
    centrifugal_tension,
    flexural_rigidity,
    mass_density,
    tension_hub,
    tension_tip,
)

__all__ = ["BladeMatrices", "blade_matrices", "blade_matrices_from_basis",
           "centrifugal_tension"]

FloatArray = npt.NDArray[np.float64]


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

    def geometric(self, hub_radius: FloatArray) -> FloatArray:
        """K^G for hub radii δ, shape (B,) -> (B, μ, μ)."""
        return hub_radius[:, None, None] * self.geometric_hub + self.geometric_tip

    def rotating_stiffness(self, speed: FloatArray, hub_radius: FloatArray) -> FloatArray:
        """K^B + γ²(K^G − M), shape (B, μ, μ)."""
        g2 = (speed**2)[:, None, None]
        return self.bending + g2 * (self.geometric(hub_radius) - self.mass)


def _weighted_gram(weight: FloatArray, f: FloatArray) -> FloatArray:
    """∫ weight f_i f_j: weight (B, Q), f (B, Q, μ) -> (B, μ, μ)."""
    if f.strides[0] == 0:  # one basis for all designs (broadcast): one matrix product
        products = f[0][:, :, None] * f[0][:, None, :]  # (Q, μ, μ), symmetric
        return (weight @ products.reshape(f.shape[1], -1)).reshape(-1, *products.shape[1:])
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
