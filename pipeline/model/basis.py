"""Assumed-mode bases for one blade: clamped-free beam modes and attachment modes.

Functions are evaluated on ξ = x/l in [0, 1] together with their first and second
derivatives. Arrays of values have shape ``(..., Q, μ)``: ``Q`` points, ``μ`` functions.

``cantilever``
    the first μ clamped-free modes of the uniform beam (the paper's basis).
``enriched``
    the first μ - 2 modes of the rotating tapered blade alone (Ritz vectors in 16 uniform
    clamped-free modes) plus the static deflections of the rotating tapered cantilever
    under a unit point load at ξ_D and at ξ_S (attachment modes: the exact non-rotating
    deflection, whose curvature has the kink, plus a smooth rotating correction),
    orthonormalised by a Householder QR in the bending-energy inner product. Where
    ξ_S = ξ_D the second attachment mode is dependent and the next blade mode takes its
    place. Its functions depend on taper, spring positions, speed and hub radius.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from pipeline.model.section import flexural_rigidity, mass_density, tension_hub, tension_tip

FloatArray = npt.NDArray[np.float64]

def attachment_gauss_order(max_taper: float) -> int:
    """Gauss points for the inner integrals of the attachment modes, to rounding.

    The integrand (c − s)/[(1−αs)³(1−βs)] is analytic except for poles at 1/α, 1/β > 1.
    Gauss-Legendre on [0, 1] converges like ρ^(−2G), ρ the Bernstein-ellipse parameter of
    the nearest pole; G is chosen so that ρ^(−2G) < 1e-18 (16 for tapers ≤ 0.7).
    """
    if max_taper <= 0.0:
        return 8
    t = 2.0 / max_taper - 1.0
    rho = t + np.sqrt(t * t - 1.0)
    return int(np.clip(np.ceil(np.log(1e18) / (2.0 * np.log(rho))), 8, 96))

DEPENDENT_TOL = 1e-9
"""Relative QR pivot below which an attachment mode counts as dependent."""


@lru_cache(maxsize=8)
def clamped_free_roots(count: int) -> FloatArray:
    """Roots λ_i of cos λ cosh λ = -1, i = 1..count, shape (count,).

    Newton on f(λ) = cos λ + 1/cosh λ, which has the same roots and no overflow.
    """
    lam = (np.arange(1, count + 1) - 0.5) * np.pi
    for _ in range(60):
        sech = 1.0 / np.cosh(lam)
        f = np.cos(lam) + sech
        df = -np.sin(lam) - sech * np.tanh(lam)
        step = f / df
        lam = lam - step
        if np.all(np.abs(step) < 1e-15 * lam):
            break
    out: FloatArray = np.asarray(lam, dtype=np.float64)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=8)
def _mode_constants(count: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """λ, σ and (1 − σ) e^λ (computed without cancellation), each shape (count,)."""
    lam = clamped_free_roots(count)
    # 1 − σ = (sinh λ − cosh λ + sin λ − cos λ) / (sinh λ + sin λ) with sinh − cosh = −e^−λ;
    # scaled by e^λ so that (1 − σ) e^{λξ} = [(1 − σ) e^λ] e^{λ(ξ − 1)} never overflows.
    e = np.exp(-lam)
    scaled = (-e + np.sin(lam) - np.cos(lam)) / (0.5 * (1.0 - e * e) + np.sin(lam) * e)
    sigma = 1.0 - scaled * e
    return lam, sigma, scaled


def cantilever_modes(xi: npt.ArrayLike, count: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Clamped-free modes φ_i, φ_i' and φ_i'' at points ``xi``.

    φ(ξ) = cosh λξ − cos λξ − σ(sinh λξ − sin λξ), written as
    ½[(1−σ)e^{λξ} + (1+σ)e^{−λξ}] − cos λξ + σ sin λξ so that no large terms cancel.

    Parameters
    ----------
    xi : array, shape (...)
    count : number of modes μ

    Returns
    -------
    phi, dphi, ddphi : arrays, shape (..., μ)
    """
    lam, sigma, scaled = _mode_constants(count)
    x = np.asarray(xi, dtype=np.float64)[..., None] * lam
    e = np.exp(-x)  # one exponential: e^{λ(ξ−1)} = e^{−λ} / e^{−λξ}, λ ≤ 130 cannot underflow
    grow = (0.5 * scaled * np.exp(-lam)) / e  # ½(1−σ)e^{λξ}, bounded by ~1
    decay = 0.5 * (1.0 + sigma) * e
    cos, sin = np.cos(x), np.sin(x)
    phi = grow + decay - cos + sigma * sin
    dphi = lam * (grow - decay + sin + sigma * cos)
    ddphi = lam**2 * (grow + decay + cos - sigma * sin)
    return phi, dphi, ddphi


def gauss_legendre(order: int) -> tuple[FloatArray, FloatArray]:
    """Gauss-Legendre nodes and weights on [0, 1], each shape (order,)."""
    x, w = _gauss_legendre_unit(order)
    return x, w


@lru_cache(maxsize=32)
def _gauss_legendre_unit(order: int) -> tuple[FloatArray, FloatArray]:
    x, w = np.polynomial.legendre.leggauss(order)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def default_quadrature_order(n_modes: int) -> int:
    """Gauss points per panel that resolve products of the highest of ``n_modes`` modes.

    The integrands oscillate like exp(i 2λ_μ ξ) with λ_μ ≈ (μ − ½)π; Gauss-Legendre is
    converged to rounding once the order exceeds about λ_μ + 20 (checked in the tests).
    """
    return int(np.ceil((n_modes - 0.5) * np.pi)) + 24


def panel_quadrature(breaks: FloatArray, order: int) -> tuple[FloatArray, FloatArray]:
    """Composite Gauss rule on [0, 1] split at interior break points, per design.

    Parameters
    ----------
    breaks : array, shape (B, P-1)
        Sorted break points in [0, 1] (a break at 1 gives an empty panel, weight 0).
    order : Gauss points per panel

    Returns
    -------
    points, weights : arrays, shape (B, P * order)
    """
    x, w = gauss_legendre(order)
    b = breaks.shape[0]
    edges = np.concatenate([np.zeros((b, 1)), breaks, np.ones((b, 1))], axis=1)
    lo, length = edges[:, :-1], np.diff(edges, axis=1)  # (B, P)
    points = lo[:, :, None] + length[:, :, None] * x  # (B, P, order)
    weights = length[:, :, None] * w
    return points.reshape(b, -1), weights.reshape(b, -1)


def attachment_modes(
    xi: FloatArray, load_at: FloatArray, alpha: FloatArray, beta: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Static deflection of the tapered cantilever under a unit load at ``load_at``.

    w'' = (c − ξ)₊ / [(1−αξ)³(1−βξ)], w(0) = w'(0) = 0, so
    w'(x) = ∫₀^{min(x,c)} w''(s) ds and w(x) = ∫₀^{min(x,c)} (x − s) w''(s) ds,
    integrated by Gauss-Legendre on [0, min(x, c)] where w'' is smooth.

    Parameters
    ----------
    xi : array, shape (B, Q)
    load_at : array, shape (B, A)
        Load positions c (one attachment mode per column).
    alpha, beta : arrays, shape (B,)

    Returns
    -------
    w, dw, ddw : arrays, shape (B, Q, A)
    """
    g, gw = gauss_legendre(attachment_gauss_order(float(max(np.max(alpha, initial=0.0),
                                                            np.max(beta, initial=0.0)))))
    x = xi[:, :, None]  # (B, Q, 1)
    c = load_at[:, None, :]  # (B, 1, A)
    a = alpha[:, None, None, None]
    b = beta[:, None, None, None]
    top = np.minimum(x, c)  # (B, Q, A)
    s = top[..., None] * g  # (B, Q, A, G)
    curvature_at_s = (c[..., None] - s) / flexural_rigidity(s, a, b)
    ws = top[..., None] * gw
    dw = np.sum(ws * curvature_at_s, axis=-1)
    w = np.sum(ws * (x[..., None] - s) * curvature_at_s, axis=-1)
    ddw = np.maximum(c - x, 0.0) / flexural_rigidity(x, alpha[:, None, None], beta[:, None, None])
    return w, dw, ddw


@dataclass(frozen=True)
class BasisValues:
    """A basis evaluated at quadrature points and at the two spring positions.

    Attributes
    ----------
    points, weights : (B, Q)
    phi, dphi, ddphi : (B, Q, μ)
        Function values and derivatives at the points.
    at_disc, at_shroud, at_tip : (B, μ)
        Function values at ξ_D, ξ_S and the tip ξ = 1.
    """

    points: FloatArray
    weights: FloatArray
    phi: FloatArray
    dphi: FloatArray
    ddphi: FloatArray
    at_disc: FloatArray
    at_shroud: FloatArray
    at_tip: FloatArray


def cantilever_basis(
    n_modes: int, disc_position: FloatArray, shroud_position: FloatArray,
    quadrature_order: int | None = None,
) -> BasisValues:
    """The paper's basis: μ clamped-free modes on one Gauss rule (integrands are smooth).

    Parameters
    ----------
    n_modes : μ
    disc_position, shroud_position : arrays, shape (B,)
    quadrature_order : total Gauss points (default :func:`default_quadrature_order`)
    """
    order = quadrature_order or default_quadrature_order(n_modes)
    b = disc_position.shape[0]
    x, w = gauss_legendre(order)
    phi, dphi, ddphi = cantilever_modes(x, n_modes)
    points = np.broadcast_to(x, (b, order))
    return BasisValues(
        points=points, weights=np.broadcast_to(w, (b, order)),
        phi=np.broadcast_to(phi, (b, *phi.shape)),
        dphi=np.broadcast_to(dphi, (b, *dphi.shape)),
        ddphi=np.broadcast_to(ddphi, (b, *ddphi.shape)),
        at_disc=cantilever_modes(disc_position, n_modes)[0],
        at_shroud=cantilever_modes(shroud_position, n_modes)[0],
        at_tip=np.broadcast_to(cantilever_modes(1.0, n_modes)[0], (b, n_modes)),
    )


def enriched_basis(
    n_modes: int, thickness_taper: FloatArray, width_taper: FloatArray,
    disc_position: FloatArray, shroud_position: FloatArray,
    quadrature_order: int | None = None, *, speed: FloatArray | None = None,
    hub_radius: FloatArray | None = None,
) -> BasisValues:
    """μ − 2 modes of the rotating tapered blade alone plus rotating attachment modes at
    ξ_D and ξ_S, orthonormalised.

    The blade's own modes (:func:`blade_modes`) make each frequency set exact for an
    uncoupled blade; the attachment modes (:func:`rotating_attachment`) let the blade bend
    sharply at the springs. Together they converge to 5e-5 in the lowest three sets with
    μ = 8 across the paper's parameter ranges (README, tests/test_convergence.py).

    Quadrature is split at ξ_D and ξ_S, where the attachment modes' curvature has a kink.
    The functions are orthonormalised in the bending-energy inner product
    ∫ EI φ_i'' φ_j'' dξ by a Householder QR of their weighted curvatures; the triangular
    factor is applied to the point values (never to assembled matrices, whose Gram matrix
    has condition ~1e9). A dependent attachment mode (ξ_S = ξ_D) is replaced by the next
    clamped-free mode.

    Parameters
    ----------
    n_modes : μ >= 3 (total functions per blade)
    thickness_taper, width_taper, disc_position, shroud_position : arrays, shape (B,)
    quadrature_order : Gauss points per panel (three panels)
    speed, hub_radius : arrays, shape (B,), default 0: the rotation of the blade modes
    """
    if n_modes < 3:
        raise ValueError("the enriched basis needs n_modes >= 3")
    n_cant = n_modes - 2
    size = max(TAPERED_MODES_FROM, 2 * n_cant + 2)
    # the rule must resolve the uniform basis the blade modes are built from
    order = quadrature_order or default_quadrature_order(size)
    alpha, beta = thickness_taper, width_taper
    b = alpha.shape[0]

    # the transcendental and inner-quadrature work depends on the geometry only: do it once
    # per distinct (α, β, ξ_D, ξ_S), then gather for the designs (speeds, hub radii)
    geometry = np.stack([alpha, beta, disc_position, shroud_position], axis=1)
    uniq, inverse = np.unique(geometry, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    u_springs = uniq[:, 2:]
    u_points, u_weights = panel_quadrature(np.sort(u_springs, axis=1), order)
    u_at = np.concatenate([u_points, u_springs, np.ones((uniq.shape[0], 1))], axis=1)
    uniform = [v[inverse] for v in cantilever_modes(u_at, size)]
    attached = [v[inverse] for v in attachment_modes(u_at, u_springs, uniq[:, 0], uniq[:, 1])]
    points, weights = u_points[inverse], u_weights[inverse]

    # pool of candidate functions at the points, the springs and the tip: (B, Q+3, μ+1)
    q = points.shape[1]
    zero = np.zeros_like(alpha)
    ritz = _uniform_ritz(uniform, q, weights, points, alpha, beta,
                         zero if speed is None else speed,
                         zero if hub_radius is None else hub_radius)
    cphi, cdphi, cddphi = blade_modes(ritz, n_cant + 1, rotating=True)
    aphi, adphi, addphi = rotating_attachment(ritz, q, *attached)
    take = [
        np.concatenate([c[..., :n_cant], a, c[..., n_cant:]], axis=-1)
        for c, a in ((cphi, aphi), (cdphi, adphi), (cddphi, addphi))
    ]
    pool_phi, pool_dphi, pool_ddphi = take
    root_weight = np.sqrt(weights * flexural_rigidity(points, alpha[:, None], beta[:, None]))

    # columns used: cantilever 1..μ-2, attachment D, attachment S (or cantilever μ-1)
    cols = np.tile(np.arange(n_modes), (b, 1))
    r = _qr_r(root_weight[..., None] * pool_ddphi[:, :q, :], cols)
    pivot = np.abs(np.diagonal(r, axis1=1, axis2=2))
    scale = np.sqrt(np.einsum("bq,bqi->bi", weights * flexural_rigidity(
        points, alpha[:, None], beta[:, None]), np.take_along_axis(
        pool_ddphi[:, :q, :], cols[:, None, :], axis=2) ** 2))
    dependent = pivot[:, -1] < DEPENDENT_TOL * scale[:, -1]
    if np.any(dependent):
        cols[dependent, -1] = n_modes  # the next clamped-free mode
        r[dependent] = _qr_r(root_weight[dependent, :, None] * pool_ddphi[dependent, :q, :],
                             cols[dependent])

    def transform(values: FloatArray) -> FloatArray:
        chosen = np.take_along_axis(values, cols[:, None, :], axis=2)
        # F R^{-1}: solve R^T X^T = F^T
        return np.swapaxes(np.linalg.solve(np.swapaxes(r, 1, 2),
                                           np.swapaxes(chosen, 1, 2)), 1, 2)

    phi, dphi, ddphi = transform(pool_phi), transform(pool_dphi), transform(pool_ddphi)
    return BasisValues(
        points=points, weights=weights,
        phi=phi[:, :q], dphi=dphi[:, :q], ddphi=ddphi[:, :q],
        at_disc=phi[:, q], at_shroud=phi[:, q + 1], at_tip=phi[:, q + 2],
    )


TAPERED_MODES_FROM = 16
"""Uniform clamped-free modes the blade's own modes are built from (24 changes the
converged frequencies by < 3e-5 at the corners of the paper's ranges)."""


@dataclass(frozen=True)
class _UniformRitz:
    """A large uniform clamped-free basis at the points and the blade's matrices in it."""

    phi: FloatArray  # (B, Q', P) values at all points (quadrature first)
    dphi: FloatArray
    ddphi: FloatArray
    mass: FloatArray  # (B, P, P)
    bending: FloatArray
    rotating: FloatArray  # K^B + γ²(K^G − M)
    tension_weights: FloatArray  # (B, q): quadrature weight × γ² g(ξ)
    mass_weights: FloatArray  # (B, q): quadrature weight × γ² ρA(ξ)


def _uniform_ritz(
    values: list[FloatArray], q: int, weights: FloatArray, x: FloatArray,
    alpha: FloatArray, beta: FloatArray, speed: FloatArray, hub_radius: FloatArray,
) -> _UniformRitz:
    """Matrices of the uniform basis ``values`` (φ, φ', φ'' at (B, Q', P)); the first
    ``q`` points are the quadrature points ``x`` with ``weights`` (B, q)."""
    phi, dphi, ddphi = values
    a, b = alpha[:, None], beta[:, None]
    g2 = (speed**2)[:, None]
    tension = hub_radius[:, None] * tension_hub(x, a, b) + tension_tip(x, a, b)
    wm = weights * mass_density(x, a, b)
    mass = np.einsum("bq,bqi,bqj->bij", wm, phi[:, :q], phi[:, :q], optimize=True)
    bending = np.einsum("bq,bqi,bqj->bij", weights * flexural_rigidity(x, a, b),
                        ddphi[:, :q], ddphi[:, :q], optimize=True)
    tw = g2 * weights * tension
    rotating = bending + np.einsum("bq,bqi,bqj->bij", tw, dphi[:, :q], dphi[:, :q],
                                   optimize=True) - g2[:, :, None] * mass
    return _UniformRitz(phi, dphi, ddphi, mass, bending, rotating, tw, g2 * wm)


def blade_modes(ritz: _UniformRitz, count: int, rotating: bool
                ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The first ``count`` modes of the tapered blade alone (rotating or at rest).

    Ritz vectors of K v = ω² M v in the uniform clamped-free basis (eq. 15); for
    α = β = 0 at rest they are the uniform modes themselves.

    Returns
    -------
    phi, dphi, ddphi : (B, Q', count)
    """
    stiff = ritz.rotating if rotating else ritz.bending
    inv = np.linalg.inv(np.linalg.cholesky(ritz.mass))
    _, vec = np.linalg.eigh(inv @ stiff @ np.swapaxes(inv, 1, 2))
    coef = np.swapaxes(inv, 1, 2) @ vec[:, :, :count]  # (B, size, count)
    return ritz.phi @ coef, ritz.dphi @ coef, ritz.ddphi @ coef


def rotating_attachment(
    ritz: _UniformRitz, q: int, w: FloatArray, dw: FloatArray, ddw: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Static response of the ROTATING blade to the unit loads: w + v.

    w solves the non-rotating problem exactly, so the rotating response is w + v with
    K_rot v = −γ²(K^G − M) w, whose right side is smooth: v is well represented in the
    uniform basis (Galerkin), the kink stays in w.
    """
    rhs = -(np.einsum("bq,bqi,bqa->bia", ritz.tension_weights, ritz.dphi[:, :q], dw[:, :q],
                      optimize=True)
            - np.einsum("bq,bqi,bqa->bia", ritz.mass_weights, ritz.phi[:, :q], w[:, :q],
                        optimize=True))
    coef = np.linalg.solve(ritz.rotating, rhs)  # (B, P, A)
    return w + ritz.phi @ coef, dw + ritz.dphi @ coef, ddw + ritz.ddphi @ coef


def _qr_r(weighted: FloatArray, cols: npt.NDArray[np.int64]) -> FloatArray:
    """R factor (B, μ, μ) of the columns ``cols`` (B, μ) of ``weighted`` (B, Q, P)."""
    chosen = np.take_along_axis(weighted, cols[:, None, :], axis=2)
    r = np.linalg.qr(chosen, mode="r")
    # fix signs so the diagonal is positive (a deterministic basis)
    sign = np.sign(np.diagonal(r, axis1=1, axis2=2))
    sign[sign == 0] = 1.0
    return r * sign[:, :, None]
