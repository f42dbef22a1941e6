"""Cross-section properties along the tapered blade (dimensionless, docs/model.md, eq. 17).

Width b = (1−βξ) b_0 and thickness h = (1−αξ) h_0, so the mass per length goes with bh and
the in-plane bending stiffness with b h³. Every function broadcasts over its arguments.
"""

from __future__ import annotations

from pipeline._arrays import FloatArray

ArrayOrFloat = FloatArray | float


def flexural_rigidity(xi: FloatArray, alpha: ArrayOrFloat, beta: ArrayOrFloat) -> FloatArray:
    """EI(ξ)/EI_0 = (1−αξ)³(1−βξ); ``alpha``, ``beta`` broadcast against ``xi``."""
    t = 1.0 - alpha * xi
    return t * t * t * (1.0 - beta * xi)  # products, not np.power: this is a hot path


def mass_density(xi: FloatArray, alpha: ArrayOrFloat, beta: ArrayOrFloat) -> FloatArray:
    """ρA(ξ)/ρA_0 = (1−αξ)(1−βξ)."""
    return (1.0 - alpha * xi) * (1.0 - beta * xi)


def tension_hub(xi: FloatArray, alpha: ArrayOrFloat, beta: ArrayOrFloat) -> FloatArray:
    """Coefficient of δ in g(ξ): (1−ξ) − ½(α+β)(1−ξ²) + ⅓αβ(1−ξ³)."""
    x2 = xi * xi  # products: numpy's ξ**3 is a pow() call per element
    return (1 - xi) - 0.5 * (alpha + beta) * (1 - x2) + alpha * beta * (1 - x2 * xi) / 3.0


def tension_tip(xi: FloatArray, alpha: ArrayOrFloat, beta: ArrayOrFloat) -> FloatArray:
    """δ-free part of g(ξ): ½(1−ξ²) − ⅓(α+β)(1−ξ³) + ¼αβ(1−ξ⁴)."""
    x2 = xi * xi
    return (0.5 * (1 - x2) - (alpha + beta) * (1 - x2 * xi) / 3.0
            + 0.25 * alpha * beta * (1 - x2 * x2))


def centrifugal_tension(
    xi: FloatArray, hub_radius: FloatArray, alpha: FloatArray, beta: FloatArray
) -> FloatArray:
    """g(ξ) of eq. (17), broadcasting over its arguments."""
    return hub_radius * tension_hub(xi, alpha, beta) + tension_tip(xi, alpha, beta)
