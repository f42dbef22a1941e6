"""Assumed-mode bases for one blade: clamped-free beam modes and attachment modes.

Functions are evaluated on ξ = x/l in [0, 1] together with their first and second
derivatives. Arrays of values have shape ``(..., Q, μ)``: ``Q`` points, ``μ`` functions.

``cantilever``
    the first μ clamped-free modes of the uniform beam (the paper's basis).
``enriched``
    the first μ - 2 modes of the rotating tapered blade alone (Ritz vectors in C¹
    piecewise polynomials with panel ends at the springs, :func:`panel_polynomials`)
    plus the static deflections of the rotating tapered cantilever under a unit point
    load at ξ_D and at ξ_S (attachment modes: the exact non-rotating deflection, whose
    curvature has the kink, plus a rotating correction in the same pool),
    orthonormalised by a Householder QR in the bending-energy inner product. Where
    ξ_S = ξ_D the second attachment mode is dependent and the next blade mode takes its
    place. Its functions depend on taper, spring positions, speed and hub radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np
import numpy.typing as npt

from pipeline._arrays import FloatArray
from pipeline.model.section import flexural_rigidity, mass_density, tension_hub, tension_tip
from pipeline.model.symmetric import (
    inverse_start,
    reflect,
    top_eigenpairs,
    top_work,
    tridiagonal_factor,
    tridiagonal_solve,
)


def attachment_gauss_order(max_taper: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Gauss points for the inner integrals of the attachment modes of blades whose larger
    taper is ``max_taper`` (any shape), to rounding.

    The integrand (c − s)/[(1−αs)³(1−βs)] is analytic except for poles at 1/α, 1/β > 1.
    Gauss-Legendre on [0, 1] converges like ρ^(−2G), ρ the Bernstein-ellipse parameter of
    the nearest pole; G is chosen so that ρ^(−2G) < 1e-18 (17 at taper 0.7, 8 for
    none).
    """
    taper = np.asarray(max_taper, dtype=np.float64)
    tapered = taper > 1e-8  # below, the poles lie beyond 1e8: 8 points resolve them
    t = 2.0 / np.where(tapered, np.minimum(taper, 1.0), 0.5) - 1.0  # in [1, 2e8)
    rho = t + np.sqrt(t * t - 1.0)
    with np.errstate(divide="ignore"):  # ρ = 1 at taper 1: the cap
        order = np.ceil(np.log(1e18) / (2.0 * np.log(rho)))
    return np.where(tapered, np.clip(order, 8, 96), 8).astype(np.int64)


POOL_PER_PANEL = 12
"""Pool polynomials per panel (:func:`panel_polynomials`) the blade's own modes and the
rotating attachment corrections are built from (μ for μ > 12): 36 functions of degree
≤ 13 on the three panels [0, ξ_D], [ξ_D, ξ_S], [ξ_S, 1] (10 per panel left up to 1e-4
in the ring at γ = 50 with μ = 8; with μ = 9, 12 and 14 differ by < 4e-6)."""

REFERENCE_SPEED_STEP = 0.5
"""Spacing h of the speeds the enriched basis's rotating functions are computed at: a
design at speed γ takes the blade's own modes and attachment modes at the nearest
multiple of h (:func:`reference_speed`), and solves its ring at γ itself. Designs whose
speeds round alike share one basis (a sweep finer than h builds each blade once per h).
Any basis gives upper bounds; this one is within 1e-4 of the converged ring over the
paper's ranges at every speed (docs/model.md §5.4: a quarter below a multiple of h, the
worst offset, the excess over the FE model grows by at most 4e-6 and stays below 7.9e-5)."""


def reference_speed(speed: npt.ArrayLike) -> FloatArray:
    """The speed at which the enriched basis of a design at ``speed`` is built: the
    nearest multiple of :data:`REFERENCE_SPEED_STEP` (halves upward), shape as ``speed``."""
    gamma = np.asarray(speed, dtype=np.float64)
    return np.floor(gamma / REFERENCE_SPEED_STEP + 0.5) * REFERENCE_SPEED_STEP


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


def panel_polynomials(
    xi: FloatArray, breaks: FloatArray, per_panel: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Clamped C¹ piecewise polynomials on three panels, orthonormal in ∫ w'' v'' dξ.

    Function (e, k) has the curvature √((2k+1)/h_e) P_k(t) on panel e = [a_e, a_e + h_e]
    (t ∈ [−1, 1] its local coordinate) and zero elsewhere; its value and slope are the
    integrals from the root, w(0) = w'(0) = 0, so it vanishes before its panel, is a
    polynomial of degree k + 2 on it and is linear after it (for k ≥ 2 it vanishes there
    too). Together they span every C¹ function, clamped at the root, that is a polynomial
    of degree ≤ per_panel + 1 on each panel. Unlike the clamped-free modes, whose
    resolution is uniform along the blade, they resolve sharp variation at the panel ends:
    the bending boundary layers (width ~ 1/(γ√(δ + ½))) of a fast-rotating blade at its
    root and on both sides of a spring that nearly pins it.

    Parameters
    ----------
    xi : array, shape (B, Q)
    breaks : array, shape (B, 2)
        Interior panel ends, 0 < b₁ < b₂ < 1.
    per_panel : polynomials per panel

    Returns
    -------
    w, dw, ddw : arrays, shape (B, Q, 3 · per_panel), panel-major
    """
    shape = (*xi.shape, 3 * per_panel)
    w, dw, ddw = np.empty(shape), np.empty(shape), np.empty(shape)
    _panel_values(np.ascontiguousarray(xi, dtype=np.float64),
                  np.ascontiguousarray(breaks, dtype=np.float64), per_panel, w, dw, ddw)
    return w, dw, ddw


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _panel_values(xi: FloatArray, breaks: FloatArray, per_panel: int, w: FloatArray,
                  dw: FloatArray, ddw: FloatArray) -> None:
    """:func:`panel_polynomials` into columns 0 .. 3·per_panel − 1 of w, dw, ddw (B, Q, ≥).

    With P_k the Legendre polynomials and I_k(t) = ∫₋₁ᵗ P_k = (P_{k+1} − P_{k−1})/(2k+1)
    (I_0 = t + 1), the double integral is J_k = (I_{k+1} − I_{k−1})/(2k+1) (J_0 = ½(t+1)²);
    in ξ the slope and value are (h/2)·√(2k+1)/√h · I_k and (h/2)²·√(2k+1)/√h · J_k at the
    point's t clipped to the panel, plus the slope times the distance beyond it. At t = 1,
    I_k and J_k vanish exactly for k ≥ 1 and k ≥ 2.
    """
    b_count, q_count = xi.shape
    p = np.empty(per_panel + 2)
    integral = np.empty(per_panel + 1)
    for b in range(b_count):
        for e in range(3):
            lo = 0.0 if e == 0 else breaks[b, e - 1]
            hi = 1.0 if e == 2 else breaks[b, e]
            h = hi - lo
            root = math.sqrt(h)
            col = e * per_panel
            for q in range(q_count):
                x = xi[b, q]
                t = 2.0 * (x - lo) / h - 1.0
                if not t > -1.0:  # before the panel; at its start, only the curvature
                    sign = 1.0
                    for k in range(per_panel):
                        w[b, q, col + k] = 0.0
                        dw[b, q, col + k] = 0.0
                        ddw[b, q, col + k] = sign * math.sqrt(2.0 * k + 1.0) / root \
                            if t == -1.0 else 0.0
                        sign = -sign
                    continue
                inside = t <= 1.0
                tc = t if inside else 1.0
                beyond = 0.0 if inside else x - hi
                p[0] = 1.0
                p[1] = tc
                for k in range(1, per_panel + 1):
                    p[k + 1] = ((2 * k + 1) * tc * p[k] - k * p[k - 1]) / (k + 1)
                integral[0] = tc + 1.0
                for k in range(1, per_panel + 1):
                    integral[k] = (p[k + 1] - p[k - 1]) / (2 * k + 1)
                for k in range(per_panel):
                    norm = math.sqrt(2.0 * k + 1.0) / root
                    double = 0.5 * integral[0] * integral[0] if k == 0 else \
                        (integral[k + 1] - integral[k - 1]) / (2 * k + 1)
                    slope = 0.5 * h * norm * integral[k]
                    dw[b, q, col + k] = slope
                    w[b, q, col + k] = 0.25 * h * h * norm * double + slope * beyond
                    ddw[b, q, col + k] = norm * p[k] if inside else 0.0


POOL_MIN_PANEL = 1e-6
"""Shortest panel of the polynomial pool made from a spring position; a spring closer than
this to the tip or to the other spring gets no panel end of its own (its kink lies that
close to one, and the attachment mode w carries it exactly)."""


def pool_breaks(springs: FloatArray) -> FloatArray:
    """Panel ends of the polynomial pool: the spring positions, made distinct and interior.

    Parameters
    ----------
    springs : array, shape (B, 2), sorted spring positions in (0, 1]

    Returns
    -------
    array, shape (B, 2): b₁ < b₂ < 1, panels at least ~``POOL_MIN_PANEL`` long (or as
    long as the first spring position). A spring at (or next to) the tip, or one next to
    the other, is replaced by the midpoint of the panel beyond the remaining break (an
    extra break, harmless: no kink there).
    """
    b1, b2 = springs[:, 0].copy(), springs[:, 1].copy()
    b1[b1 > 1.0 - POOL_MIN_PANEL] = 0.5
    move = (b2 > 1.0 - POOL_MIN_PANEL) | (b2 - b1 < POOL_MIN_PANEL)
    b2[move] = 0.5 * (b1[move] + 1.0)
    return np.stack([b1, b2], axis=1)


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


def enriched_quadrature_order(size: int) -> int:
    """Gauss points per panel of the enriched basis, whose pool has ``size`` polynomials
    per panel (:func:`panel_polynomials`).

    Products of two pool functions (degree ≤ size + 1) with the section weights (degree
    ≤ 4) are polynomials of degree ≤ 2·size + 6, integrated exactly by size + 4 points; the
    attachment modes' curvatures (c − ξ)/[(1−αξ)³(1−βξ)] are analytic on each panel (poles
    at 1/α, 1/β > 1), which the margin of 16 more points resolves to rounding for tapers
    ≤ 0.7 (checked in the tests).
    """
    return size + 20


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
    integrated by Gauss-Legendre on [0, min(x, c)] where w'' is smooth, each blade with
    the rule of its own tapers (:func:`attachment_gauss_order`), so that a blade's
    functions do not depend on the other blades of its batch.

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
    shape = (*xi.shape, load_at.shape[1])
    w, dw, ddw = np.empty(shape), np.empty(shape), np.empty(shape)
    _attachment_values(xi, load_at, alpha, beta, w, dw, ddw, 0)
    return w, dw, ddw


def _attachment_values(xi: FloatArray, load_at: FloatArray, alpha: FloatArray,
                       beta: FloatArray, w: FloatArray, dw: FloatArray, ddw: FloatArray,
                       first: int) -> None:
    """:func:`attachment_modes` into columns ``first`` .. ``first`` + A − 1 of w, dw, ddw."""
    nodes, weights = _gauss_table()
    _attachment_kernel(
        np.ascontiguousarray(xi, dtype=np.float64),
        np.ascontiguousarray(load_at, dtype=np.float64),
        np.ascontiguousarray(alpha, dtype=np.float64),
        np.ascontiguousarray(beta, dtype=np.float64),
        attachment_gauss_order(np.maximum(alpha, beta)), nodes, weights, w, dw, ddw, first)


@lru_cache(maxsize=1)
def _gauss_table() -> tuple[FloatArray, FloatArray]:
    """Gauss-Legendre nodes and weights on [0, 1] of every order G ≤ 96, row G (97, 96)."""
    nodes, weights = np.zeros((97, 96)), np.zeros((97, 96))
    for order in range(1, 97):
        nodes[order, :order], weights[order, :order] = gauss_legendre(order)
    nodes.setflags(write=False)
    weights.setflags(write=False)
    return nodes, weights


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _attachment_kernel(xi: FloatArray, load_at: FloatArray, alpha: FloatArray,
                       beta: FloatArray, orders: npt.NDArray[np.int64], nodes: FloatArray,
                       weights: FloatArray, w: FloatArray, dw: FloatArray, ddw: FloatArray,
                       first: int) -> None:
    """The integrals of :func:`attachment_modes`, blade b with the rule of ``orders[b]``."""
    for b in range(xi.shape[0]):
        a, be, order = alpha[b], beta[b], orders[b]
        for q in range(xi.shape[1]):
            x = xi[b, q]
            for load in range(load_at.shape[1]):
                c = load_at[b, load]
                top = min(x, c)
                slope = 0.0
                value = 0.0
                for i in range(order):
                    s = top * nodes[order, i]
                    thin = 1.0 - a * s
                    curvature = (c - s) / (thin * thin * thin * (1.0 - be * s))
                    ws = top * weights[order, i]
                    slope += ws * curvature
                    value += ws * (x - s) * curvature
                thin = 1.0 - a * x
                dw[b, q, first + load] = slope
                w[b, q, first + load] = value
                ddw[b, q, first + load] = max(c - x, 0.0) / (thin * thin * thin * (1.0 - be * x))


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

    The blade's own modes (:func:`rotating_pool_modes`) make each frequency set exact for an
    uncoupled blade at ``speed``; the attachment modes (same function) let the blade bend
    sharply at the springs. Both live in a pool of C¹ piecewise polynomials with panel
    ends at the springs, which resolves the bending boundary layers of a fast-rotating
    blade. Together they converge to 7.6e-5 in the lowest three sets with μ = 9 across
    the paper's parameter ranges up to γ = 50, and to 7.9e-5 when the solver builds them
    at the design's :func:`reference_speed` instead of its own (docs/model.md §5.4,
    tests/model/test_convergence.py).

    Quadrature is split at ξ_D and ξ_S (the pool's panels), where the attachment modes'
    curvature has a kink.
    The functions are orthonormalised in the bending-energy inner product
    ∫ EI φ_i'' φ_j'' dξ by a Householder QR of their weighted curvatures; the triangular
    factor is applied to the point values (never to assembled matrices, whose Gram matrix
    has condition ~1e9). A dependent attachment mode (ξ_S = ξ_D) is replaced by the next
    blade mode.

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
    per_panel = max(POOL_PER_PANEL, n_cant + 2)
    # the rule must resolve the pool the blade modes are built from
    order = quadrature_order or enriched_quadrature_order(per_panel)
    alpha, beta = thickness_taper, width_taper
    b = alpha.shape[0]

    # the pool, the attachment modes and their matrices depend on the geometry only: once
    # per distinct (α, β, ξ_D, ξ_S); the speed and hub radius enter per design
    geometry = np.stack([alpha, beta, disc_position, shroud_position], axis=1)
    uniq, inverse = np.unique(geometry, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    u_springs = uniq[:, 2:]
    breaks = pool_breaks(np.sort(u_springs, axis=1))
    u_points, u_weights = panel_quadrature(breaks, order)
    u_at = np.concatenate([u_points, u_springs, np.ones((uniq.shape[0], 1))], axis=1)
    # pool and attachment modes side by side, (U, Q', P + A) per derivative
    shape = (*u_at.shape, 3 * per_panel + u_springs.shape[1])
    u_all = [np.empty(shape), np.empty(shape), np.empty(shape)]
    _panel_values(u_at, breaks, per_panel, *u_all)
    _attachment_values(u_at, u_springs, uniq[:, 0], uniq[:, 1], u_all[0], u_all[1], u_all[2],
                       3 * per_panel)
    grams = _pool_grams((u_all[0], u_all[1], u_all[2]), 3 * per_panel, u_points, u_weights,
                        uniq[:, 0], uniq[:, 1])
    points, weights = u_points[inverse], u_weights[inverse]
    q = points.shape[1]

    # candidates as coefficients on (pool, attachment modes): blade modes 1..μ-2,
    # attachment D, attachment S, blade mode μ-1 (the stand-in for a dependent S)
    zero = np.zeros_like(alpha)
    modes, loads = rotating_pool_modes(  # (B, P, μ-1), (B, P, 2)
        grams, u_all[0][:, -1, :3 * per_panel], inverse, zero if speed is None else speed,
        zero if hub_radius is None else hub_radius, n_cant + 1)
    n_att = loads.shape[2]
    pool_coef = np.concatenate([modes[..., :n_cant], loads, modes[..., n_cant:]], axis=2)
    att_coef = np.zeros((b, n_att, n_modes + 1))
    att_coef[:, np.arange(n_att), n_cant + np.arange(n_att)] = 1.0

    coef = np.concatenate([pool_coef, att_coef], axis=1)  # (B, P + A, μ + 1)
    curvature = _apply(u_all[2][:, :q], inverse, coef)  # (B, Q, μ+1)
    ei = weights * flexural_rigidity(points, alpha[:, None], beta[:, None])
    root_weight = np.sqrt(ei)

    # columns used: blade modes 1..μ-2, attachment D, attachment S (or blade mode μ-1)
    r = _qr_r(root_weight[..., None] * curvature[..., :n_modes])
    pivot = np.abs(np.diagonal(r, axis1=1, axis2=2))
    scale = np.sqrt(np.einsum("bq,bq->b", ei, curvature[..., n_modes - 1] ** 2))
    dependent = np.flatnonzero(pivot[:, -1] < DEPENDENT_TOL * scale)
    chosen = coef[:, :, :n_modes]
    bent = curvature[..., :n_modes]
    if dependent.size:  # the next blade mode in place of attachment S
        chosen, bent = chosen.copy(), bent.copy()
        chosen[dependent, :, -1] = coef[dependent, :, n_modes]
        bent[dependent, :, -1] = curvature[dependent, :, n_modes]
        r[dependent] = _qr_r(root_weight[dependent, :, None] * bent[dependent])

    # F R^{-1}: R^{-1} on the coefficients for the values and slopes (formed once, the
    # values with the spring and tip points), on the curvatures already formed for the QR
    inv_r = np.linalg.inv(r)
    coef = chosen @ inv_r
    phi = _apply(u_all[0], inverse, coef)
    dphi = _apply(u_all[1][:, :q], inverse, coef)
    return BasisValues(
        points=points, weights=weights, phi=phi[:, :q], dphi=dphi, ddphi=bent @ inv_r,
        at_disc=phi[:, q], at_shroud=phi[:, q + 1], at_tip=phi[:, q + 2],
    )


def _apply(per_geometry: FloatArray, inverse: npt.NDArray[np.intp], coef: FloatArray
           ) -> FloatArray:
    """Per-design F_u(b) @ C_b: ``per_geometry`` (U, Q, P), ``inverse`` (B,), ``coef``
    (B, P, k) -> (B, Q, k). Few geometries: one product per geometry (no gathered copy)."""
    u = per_geometry.shape[0]
    if u == 1:
        return np.matmul(per_geometry[0], coef)
    if u == inverse.shape[0]:  # every design its own geometry: permute the coefficients
        order = np.empty(u, dtype=np.intp)
        order[inverse] = np.arange(u)
        return np.matmul(per_geometry, coef[order])[inverse]
    if 8 * u > inverse.shape[0]:
        return np.matmul(per_geometry[inverse], coef)
    out = np.empty((inverse.shape[0], per_geometry.shape[1], coef.shape[2]))
    for g in range(u):
        idx = np.flatnonzero(inverse == g)
        out[idx] = np.matmul(per_geometry[g], coef[idx])
    return out


@dataclass(frozen=True)
class _PoolGrams:
    """Matrices of the polynomial pool that depend on the geometry only, per distinct blade.

    Attributes
    ----------
    mass, bending, tension_hub, tension_tip : (U, P, P)
        ∫ρA p_i p_j, ∫EI p_i'' p_j'', ∫g_hub p_i' p_j', ∫g_tip p_i' p_j'.
    load_mass, load_hub, load_tip : (U, P, A)
        ∫ρA p_i w_a, ∫g_hub p_i' w_a', ∫g_tip p_i' w_a' against the attachment modes w_a.
    """

    mass: FloatArray
    bending: FloatArray
    tension_hub: FloatArray
    tension_tip: FloatArray
    load_mass: FloatArray
    load_hub: FloatArray
    load_tip: FloatArray


def _pool_grams(
    values: tuple[FloatArray, FloatArray, FloatArray], size: int,
    x: FloatArray, weights: FloatArray, alpha: FloatArray, beta: FloatArray,
) -> _PoolGrams:
    """Geometry-only matrices of the pool and the attachment modes.

    ``values``: w, w', w'' at (U, Q', P + A), the ``size`` = P pool functions
    (:func:`panel_polynomials`, panel-major) then the A attachment modes; the first Q
    points are ``x`` with ``weights`` (U, Q), the three panels' rules one after the other.

    On panel e, pool function (e', k) is zero for e' > e; for e' < e its curvature is zero,
    its slope too unless k = 0 and its value too unless k ≤ 1 (exactly: the closed forms of
    :func:`_panel_values`). Each panel's integrals are products of the functions alive on
    it only (14-18 columns of 38): a sixth of the work of the full products.
    """
    q = x.shape[1]
    order, per_panel = q // 3, size // 3
    n_geometries, full = x.shape[0], values[0].shape[2]
    a, b = alpha[:, None], beta[:, None]
    section = {"mass": mass_density, "hub": tension_hub, "tip": tension_tip,
               "bending": flexural_rigidity}
    weighted = {k: weights * f(x, a, b) for k, f in section.items()}
    out = {k: np.zeros((n_geometries, size, full)) for k in section}
    attached = np.arange(size, full)
    for e in range(3):
        rows = slice(e * order, (e + 1) * order)
        own = np.arange(e * per_panel, (e + 1) * per_panel)
        values_alive = np.r_[[e2 * per_panel + k for e2 in range(e) for k in (0, 1)], own,
                             attached].astype(np.intp)
        slopes_alive = np.r_[[e2 * per_panel for e2 in range(e)], own, attached].astype(np.intp)
        for derivative, cols, names in ((0, values_alive, ("mass",)),
                                        (1, slopes_alive, ("hub", "tip")),
                                        (2, own, ("bending",))):
            f = values[derivative][:, rows][:, :, cols]  # (U, order, c): alive on panel e
            n_pool = int(np.count_nonzero(cols < size))
            left = np.swapaxes(f[..., :n_pool], 1, 2)
            for name in names:
                out[name][:, cols[:n_pool, None], cols] += np.matmul(
                    left, weighted[name][:, rows, None] * f)

    def sym(m: FloatArray) -> FloatArray:
        pool = m[..., :size]
        return 0.5 * (pool + np.swapaxes(pool, 1, 2))

    return _PoolGrams(
        mass=sym(out["mass"]), bending=sym(out["bending"]),
        tension_hub=sym(out["hub"]), tension_tip=sym(out["tip"]),
        load_mass=out["mass"][..., size:], load_hub=out["hub"][..., size:],
        load_tip=out["tip"][..., size:],
    )


def rotating_pool_modes(
    grams: _PoolGrams, tip: FloatArray, inverse: npt.NDArray[np.intp], speed: FloatArray,
    hub_radius: FloatArray, count: int,
) -> tuple[FloatArray, FloatArray]:
    """The rotating blade's own modes and the rotating correction of the attachment modes,
    as pool coefficients, per design.

    Modes: the first ``count`` Ritz vectors of K v = ω² M v in the polynomial pool
    (eq. 15), K = K^B + γ²(K^G − M). Solved as the equivalent M v = θ (K + γ²M) v,
    θ = 1/(ω² + γ²): K + γ²M = K^B + γ²K^G = UᵀU is positive definite whatever the speed,
    and the lowest modes are the LARGEST θ of U⁻ᵀMU⁻¹, which a symmetric eigensolver
    returns to rounding relative to the largest, whereas the mass matrix of a polynomial
    pool has condition ~P⁴ and whitening by it would cost digits. Only those eigenpairs are
    computed (:func:`pipeline.model.symmetric.top_eigenpairs`). The sign makes each mode
    positive at the tip (``tip``: the pool's tip values, (U, P)), where no mode vanishes.

    Attachment: the static response of the ROTATING blade to the unit loads is w + v: w
    solves the non-rotating problem exactly, and K v = −γ²(K^G − M) w (Galerkin in the
    pool). The pool has panel ends at the springs, so it resolves the bending boundary
    layers that tension puts on both sides of the load; the kink of the curvature stays
    in w. K = Uᵀ(I − γ²U⁻ᵀMU⁻¹)U, and the middle factor is Q(I − γ²T)Qᵀ in the
    tridiagonal form the eigensolver already made: one tridiagonal solve per load.

    Parameters
    ----------
    grams : per-geometry pool matrices; inverse : (B,) geometry of each design
    speed, hub_radius : (B,) γ and δ; count : modes wanted

    Returns
    -------
    modes (B, P, count), (K^B + γ²K^G)-orthonormal, lowest first; attached (B, P, A)

    Raises
    ------
    numpy.linalg.LinAlgError
        If K^B + γ²K^G is not positive definite (it always is for δ ≥ 0), or the rotating
        K is exactly singular (as ``numpy.linalg.solve`` would).
    """
    n_designs = inverse.shape[0]
    size = grams.mass.shape[1]
    modes = np.empty((n_designs, size, count))
    attached = np.empty((n_designs, size, grams.load_mass.shape[2]))
    failed = _pool_modes(
        grams.mass, grams.bending, grams.tension_hub, grams.tension_tip, grams.load_mass,
        grams.load_hub, grams.load_tip, np.ascontiguousarray(tip), inverse.astype(np.intp),
        np.ascontiguousarray(speed, dtype=np.float64),
        np.ascontiguousarray(hub_radius, dtype=np.float64), modes, attached)
    if failed >= 0:
        raise np.linalg.LinAlgError(
            f"K^B + γ²K^G of the blade pool is not positive definite (design {failed})")
    if failed < -1:
        raise np.linalg.LinAlgError(
            f"K^B + γ²(K^G − M) of the blade pool is singular (design {-2 - failed})")
    return modes, attached


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _pool_modes(mass: FloatArray, bending: FloatArray, hub: FloatArray, tip: FloatArray,
                load_mass: FloatArray, load_hub: FloatArray, load_tip: FloatArray,
                tip_values: FloatArray, inverse: npt.NDArray[np.intp], speed: FloatArray,
                hub_radius: FloatArray, modes: FloatArray, attached: FloatArray) -> int:
    """:func:`rotating_pool_modes` per design; returns the first design whose K^B + γ²K^G
    is not positive definite, −2 − (the first design whose K^B + γ²(K^G − M) is singular),
    or −1. Every loop runs along rows (vectorises as it is)."""
    size = mass.shape[1]
    count = modes.shape[2]
    u = np.empty((size, size))
    a = np.empty((size, size))
    x = np.empty((size, size))
    work = top_work(size)
    start = inverse_start(size, count)
    values = np.empty(count)
    vectors = np.empty((size, count))
    rhs = np.empty((size, attached.shape[2]))
    scratch = np.empty(max(count, attached.shape[2]))
    diag = np.empty(size)
    off = np.empty(size)
    for b in range(inverse.shape[0]):
        g = inverse[b]
        g2 = speed[b] * speed[b]
        delta = hub_radius[b]
        for i in range(size):
            for j in range(i, size):
                u[i, j] = bending[g, i, j] + g2 * (delta * hub[g, i, j] + tip[g, i, j])
        if not _cholesky_upper(u):
            return b
        # x = U⁻ᵀ M (forward substitution, row by row), then a = U⁻ᵀ xᵀ = U⁻ᵀ M U⁻¹
        x[:, :] = mass[g]
        _forward_rows(u, x)
        for i in range(size):
            for j in range(size):
                a[i, j] = x[j, i]
        _forward_rows(u, a, True)  # a is symmetric: its upper triangle, then mirrored
        for i in range(size):
            for j in range(i):
                a[i, j] = a[j, i]
        scale = top_eigenpairs(a, work, start, values, vectors)
        _backward_rows(u, vectors)
        for c in range(count):
            at_tip = 0.0
            for i in range(size):
                at_tip += tip_values[g, i] * vectors[i, c]
            sign = -1.0 if at_tip < 0.0 else 1.0
            for i in range(size):
                modes[b, i, c] = sign * vectors[i, c]
        # the attachment corrections: K v = −γ²(δ K^G_hub + K^G_tip − M) w, all loads at
        # once: v = U⁻¹ Q (I − γ²·scale·T)⁻¹ Qᵀ U⁻ᵀ rhs
        if g2 == 0.0:
            attached[b] = 0.0
            continue
        for i in range(size):
            diag[i] = 1.0 - g2 * scale * work[0][i]
            off[i] = -g2 * scale * work[1][i]
        if not tridiagonal_factor(diag, off, work[8], work[9], work[10], work[3], work[11],
                                  0.0):
            return -2 - b  # K^B + γ²(K^G − M) singular
        for i in range(size):
            for k in range(rhs.shape[1]):
                rhs[i, k] = -g2 * (delta * load_hub[g, i, k] + load_tip[g, i, k]
                                   - load_mass[g, i, k])
        _forward_rows(u, rhs)
        reflect(a, work[2], rhs, True, scratch)
        for k in range(rhs.shape[1]):
            tridiagonal_solve(work[8], work[9], work[10], work[3], work[11], rhs[:, k])
        reflect(a, work[2], rhs, False, scratch)
        _backward_rows(u, rhs)
        attached[b] = rhs
    return -1


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cholesky_upper(u: FloatArray) -> bool:
    """In place: the upper triangle of the SPD u becomes U with UᵀU = u (right-looking,
    rows contiguous); False if a pivot is not positive."""
    n = u.shape[0]
    for k in range(n):
        pivot = u[k, k]
        if not pivot > 0.0:
            return False
        root = math.sqrt(pivot)
        u[k, k] = root
        inv = 1.0 / root
        for j in range(k + 1, n):
            u[k, j] *= inv
        for i in range(k + 1, n):
            f = u[k, i]
            for j in range(i, n):
                u[i, j] -= f * u[k, j]
    return True


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _forward_rows(u: FloatArray, y: FloatArray, upper: bool = False) -> None:
    """In place y ← U⁻ᵀ y for the upper-triangular U, all columns at once; with ``upper``
    (y square, U⁻ᵀy known to be symmetric) only its upper triangle: entry (k, j ≥ k) needs
    only entries (i < k, j) of the rows above, which are upper too (half the work)."""
    n = u.shape[0]
    for i in range(n):
        inv = 1.0 / u[i, i]
        for j in range(i if upper else 0, y.shape[1]):
            y[i, j] *= inv
        for k in range(i + 1, n):
            f = u[i, k]
            for j in range(k if upper else 0, y.shape[1]):
                y[k, j] -= f * y[i, j]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _backward_rows(u: FloatArray, y: FloatArray) -> None:
    """In place y ← U⁻¹ y for the upper-triangular U, all columns at once."""
    n = u.shape[0]
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            f = u[i, k]
            for j in range(y.shape[1]):
                y[i, j] -= f * y[k, j]
        inv = 1.0 / u[i, i]
        for j in range(y.shape[1]):
            y[i, j] *= inv


def _qr_r(chosen: FloatArray) -> FloatArray:
    """R factor (B, μ, μ) of the weighted curvatures ``chosen`` (B, Q, μ)."""
    r = np.linalg.qr(chosen, mode="r")
    # fix signs so the diagonal is positive (a deterministic basis)
    sign = np.sign(np.diagonal(r, axis1=1, axis2=2))
    sign[sign == 0] = 1.0
    return r * sign[:, :, None]
