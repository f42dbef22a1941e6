"""Independent Hermite-cubic finite-element oracle for the rotating multi-packet blade system.

This module deliberately shares no code with ``pipeline/``. It discretises every blade of the
system described in ``docs/model.md`` with Euler-Bernoulli beam elements (cubic Hermite
shape functions, two dofs ``(w, w')`` per node), in the dimensionless variables of the spec:

* mass per unit length ``(1 - αξ)(1 - βξ)``;
* bending stiffness ``(1 - αξ)³(1 - βξ)``;
* centrifugal geometric stiffness ``γ² ∫ g(ξ) w'²`` with the tension ``g`` of docs/model.md;
* spin softening ``-γ² M``;
* clamped root ``w(0) = w'(0) = 0``, free tip;
* disc springs ``β_D`` at ``ξ_D`` between every pair ``(k, (k + 1) mod n)`` and shroud springs
  ``β_S`` at ``ξ_S`` between ``(k, k + 1)`` when ``k % m != m - 1`` (``m = n / n_p``). Both
  spring positions are mesh nodes, so a spring acts on a single translational dof.

The whole ``n``-blade system is assembled as sparse matrices (no cyclic-symmetry reduction) and
solved with a dense generalised eigensolver when small, otherwise with shift-invert Lanczos
(``eigsh``) at a shift below the whole spectrum, followed by backward-error and
Sylvester-inertia checks. The eigenvalues returned are Rayleigh quotients of the computed
eigenvectors with element energies evaluated in deformational coordinates: the assembled nodal
stiffness carries a coherent rounding error that grows like eps/h⁴ (1e-8 relative in ω² at 80
elements, 1e-5 at 640), which this removes (clean h⁴ convergence to below 1e-12).

Run ``python -m tests.oracle.fem`` to regenerate ``tests/data/fem_reference.json``.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Gauss-Legendre points per element. The richest integrand is the mass (or geometric)
#: integrand: a degree-2 (degree-4) property times a product of two cubics (two quadratics),
#: i.e. degree 8; 6 points are exact up to degree 11.
N_GAUSS = 6

#: Systems with fewer dofs than this are solved with dense ``scipy.linalg.eigh``.
DENSE_LIMIT = 1500

#: Largest accepted normwise backward error ``|Kφ - λMφ| / ((|K| + |λ||M|)|φ|)`` (sparse solve).
RESIDUAL_TOL = 1e-12

#: Largest accepted relative change of an eigenvalue by the Rayleigh-quotient refinement.
REFINE_TOL = 1e-3

REFERENCE_PATH = Path(__file__).resolve().parents[1] / "data" / "fem_reference.json"

TABLE2_PARAMETERS: dict[str, float | int] = {
    "n_blades": 48,
    "n_packets": 8,
    "speed": 5.0,
    "hub_radius": 0.0,
    "disc_stiffness": 2e6,
    "shroud_stiffness": 10.0,
    "disc_position": 0.1,
    "shroud_position": 1.0,
}
TABLE2_TAPERS: tuple[tuple[float, float], ...] = ((0.0, 0.0), (0.5, 0.0), (0.0, 0.5), (0.5, 0.5))
REFERENCE_K = 144
HIGH_SPEED_PATH = REFERENCE_PATH.with_name("fem_reference_high_speed.json")
#: Ring designs at high speed (Table 2 parameters otherwise): the corners of the paper's ranges
#: at γ = 50 (Table 1's speed) and a few intermediate speeds; stiff shroud and disc variants.
HIGH_SPEED_CASES: tuple[dict[str, float], ...] = (
    {"thickness_taper": 0.0, "width_taper": 0.0, "hub_radius": 0.0, "speed": 50.0},
    {"thickness_taper": 0.5, "width_taper": 0.5, "hub_radius": 1.0, "speed": 50.0},
    {"thickness_taper": 0.7, "width_taper": 0.7, "hub_radius": 5.0, "speed": 50.0,
     "shroud_position": 0.5},
    {"thickness_taper": 0.7, "width_taper": 0.0, "hub_radius": 5.0, "speed": 50.0},
    {"thickness_taper": 0.0, "width_taper": 0.7, "hub_radius": 0.0, "speed": 50.0,
     "shroud_position": 0.7},
    {"thickness_taper": 0.7, "width_taper": 0.7, "hub_radius": 5.0, "speed": 20.0,
     "shroud_position": 0.5},
    {"thickness_taper": 0.0, "width_taper": 0.0, "hub_radius": 5.0, "speed": 30.0},
    {"thickness_taper": 0.7, "width_taper": 0.0, "hub_radius": 5.0, "speed": 50.0,
     "shroud_position": 0.5},
    {"thickness_taper": 0.7, "width_taper": 0.7, "hub_radius": 5.0, "speed": 50.0},
    {"thickness_taper": 0.7, "width_taper": 0.0, "hub_radius": 5.0, "speed": 50.0,
     "shroud_stiffness": 100.0},
    {"thickness_taper": 0.0, "width_taper": 0.0, "hub_radius": 5.0, "speed": 50.0},
    {"thickness_taper": 0.7, "width_taper": 0.0, "hub_radius": 5.0, "speed": 50.0,
     "disc_position": 0.3, "disc_stiffness": 1e7},
)
HIGH_SPEED_LEVELS: tuple[int, int] = (160, 320)
OFF_GRID_PATH = REFERENCE_PATH.with_name("fem_reference_off_grid.json")
#: The high-speed designs a quarter below their speed, and two Table 2 designs likewise:
#: the worst place for the enriched basis, whose rotating functions are built at the
#: nearest multiple of 0.5 in γ (pipeline.model.basis.reference_speed), here a quarter
#: ABOVE the design's speed (functions from a faster blade raise the ring's values).
OFF_GRID_CASES: tuple[dict[str, float], ...] = (
    *({**case, "speed": case["speed"] - 0.25} for case in HIGH_SPEED_CASES),
    {"thickness_taper": 0.5, "width_taper": 0.5, "hub_radius": 0.0, "speed": 4.75},
    {"thickness_taper": 0.7, "width_taper": 0.7, "hub_radius": 5.0, "speed": 9.75,
     "shroud_position": 0.5},
)
REFERENCE_LEVELS: tuple[int, int, int] = (40, 80, 160)


# --------------------------------------------------------------------------------------------
# Blade properties
# --------------------------------------------------------------------------------------------
def mass_density(xi: FloatArray, alpha: float, beta: float) -> FloatArray:
    """Dimensionless mass per unit length ``(1 - αξ)(1 - βξ)``.

    Parameters
    ----------
    xi : ndarray, shape (p,)
        Positions along the blade, in ``[0, 1]``.
    alpha, beta : float
        Thickness and width taper ratios.

    Returns
    -------
    ndarray, shape (p,)
    """
    return (1.0 - alpha * xi) * (1.0 - beta * xi)


def bending_stiffness(xi: FloatArray, alpha: float, beta: float) -> FloatArray:
    """Dimensionless bending stiffness ``(1 - αξ)³(1 - βξ)``.

    Parameters
    ----------
    xi : ndarray, shape (p,)
    alpha, beta : float

    Returns
    -------
    ndarray, shape (p,)
    """
    return (1.0 - alpha * xi) ** 3 * (1.0 - beta * xi)


def tension(xi: FloatArray, alpha: float, beta: float, delta: float) -> FloatArray:
    """Dimensionless centrifugal tension ``g(ξ)`` of docs/model.md (closed form).

    ``g(ξ) = δ(1-ξ) + ½[1-(α+β)δ](1-ξ²) + ⅓[αβδ-α-β](1-ξ³) + ¼αβ(1-ξ⁴)``, which equals
    ``∫_ξ^1 (1-αs)(1-βs)(δ+s) ds``.

    Parameters
    ----------
    xi : ndarray, shape (p,)
    alpha, beta : float
        Taper ratios.
    delta : float
        Hub radius ratio ``r / l``.

    Returns
    -------
    ndarray, shape (p,)
    """
    return (
        delta * (1.0 - xi)
        + 0.5 * (1.0 - (alpha + beta) * delta) * (1.0 - xi**2)
        + (alpha * beta * delta - alpha - beta) / 3.0 * (1.0 - xi**3)
        + 0.25 * alpha * beta * (1.0 - xi**4)
    )


# --------------------------------------------------------------------------------------------
# Mesh
# --------------------------------------------------------------------------------------------
def segment_element_counts(lengths: FloatArray, n_elements: int) -> IntArray:
    """Split ``n_elements`` over segments roughly proportionally to length (largest remainder).

    Parameters
    ----------
    lengths : ndarray, shape (s,)
        Positive segment lengths.
    n_elements : int
        Requested total element count.

    Returns
    -------
    ndarray of int, shape (s,)
        At least one element per segment; the total equals ``n_elements`` unless that is
        smaller than ``s``.
    """
    raw = n_elements * lengths / lengths.sum()
    counts = np.maximum(np.floor(raw).astype(np.int64), 1)
    remainder = raw - np.floor(raw)
    for idx in np.argsort(-remainder, kind="stable"):
        if counts.sum() >= n_elements:
            break
        counts[idx] += 1
    return counts


def build_mesh(n_elements: int, spring_positions: tuple[float, ...]) -> FloatArray:
    """Node coordinates on ``[0, 1]`` with nodes exactly at every spring position.

    Parameters
    ----------
    n_elements : int
        Requested total number of elements.
    spring_positions : tuple of float
        Positions in ``(0, 1]`` that must be nodes.

    Returns
    -------
    ndarray, shape (n_nodes,)
        Strictly increasing node coordinates, ``nodes[0] == 0`` and ``nodes[-1] == 1``.
    """
    breaks = np.unique(np.concatenate([[0.0, 1.0], np.asarray(spring_positions, float)]))
    lengths = np.diff(breaks)
    counts = segment_element_counts(lengths, n_elements)
    pieces = [
        np.linspace(lo, hi, c + 1)[:-1]
        for lo, hi, c in zip(breaks[:-1], breaks[1:], counts, strict=True)
    ]
    nodes = np.concatenate([*pieces, [1.0]])
    for pos in spring_positions:  # snap exactly (linspace end points are exact already)
        nodes[np.argmin(np.abs(nodes - pos))] = pos
    return nodes


# --------------------------------------------------------------------------------------------
# Element and blade matrices
# --------------------------------------------------------------------------------------------
def gauss_points(n_points: int = N_GAUSS) -> tuple[FloatArray, FloatArray]:
    """Gauss-Legendre points and weights on ``[0, 1]``.

    Returns
    -------
    t : ndarray, shape (q,)
    w : ndarray, shape (q,)
    """
    x, w = np.polynomial.legendre.leggauss(n_points)
    return 0.5 * (x + 1.0), 0.5 * w


def hermite_shapes(t: FloatArray, h: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Cubic Hermite shape functions and their ξ-derivatives on an element of length ``h``.

    Local dof order is ``(w_0, w'_0, w_1, w'_1)``.

    Parameters
    ----------
    t : ndarray, shape (q,)
        Local coordinates in ``[0, 1]``.
    h : float
        Element length.

    Returns
    -------
    n0, n1, n2 : ndarray, shape (q, 4)
        Values, first and second derivatives with respect to ξ.
    """
    n0 = np.stack(
        [
            1 - 3 * t**2 + 2 * t**3,
            h * (t - 2 * t**2 + t**3),
            3 * t**2 - 2 * t**3,
            h * (-(t**2) + t**3),
        ],
        axis=1,
    )
    n1 = np.stack(
        [(-6 * t + 6 * t**2) / h, 1 - 4 * t + 3 * t**2, (6 * t - 6 * t**2) / h, -2 * t + 3 * t**2],
        axis=1,
    )
    n2 = np.stack(
        [(-6 + 12 * t) / h**2, (-4 + 6 * t) / h, (6 - 12 * t) / h**2, (-2 + 6 * t) / h], axis=1
    )
    return n0, n1, n2


def element_matrices(
    x0: float, x1: float, alpha: float, beta: float, delta: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Mass, bending and geometric stiffness matrices of one element ``[x0, x1]``.

    Returns
    -------
    me, kbe, kge : ndarray, shape (4, 4)
        ``∫ρ N Nᵀ``, ``∫EI N'' N''ᵀ`` and ``∫g N' N'ᵀ`` over the element.
    """
    h = x1 - x0
    t, w = gauss_points()
    xi = x0 + h * t
    n0, n1, n2 = hermite_shapes(t, h)
    wm = h * w * mass_density(xi, alpha, beta)
    wb = h * w * bending_stiffness(xi, alpha, beta)
    wg = h * w * tension(xi, alpha, beta, delta)
    return (n0.T * wm) @ n0, (n2.T * wb) @ n2, (n1.T * wg) @ n1


def blade_matrices(
    nodes: FloatArray, alpha: float, beta: float, delta: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Clamped-free single-blade matrices (root dofs removed).

    Parameters
    ----------
    nodes : ndarray, shape (e + 1,)
        Node coordinates, ``nodes[0] == 0`` (clamped).
    alpha, beta, delta : float
        Taper ratios and hub radius ratio.

    Returns
    -------
    m, kb, kg : ndarray, shape (2e, 2e)
        Mass, bending stiffness and (unit-speed) geometric stiffness; free dof ``2(j-1)`` is the
        displacement and ``2(j-1)+1`` the slope of node ``j``.
    """
    n_dof = 2 * len(nodes)
    mats = [np.zeros((n_dof, n_dof)) for _ in range(3)]
    for e in range(len(nodes) - 1):
        sl = slice(2 * e, 2 * e + 4)
        for glob, loc in zip(
            mats, element_matrices(nodes[e], nodes[e + 1], alpha, beta, delta), strict=True
        ):
            glob[sl, sl] += loc
    m, kb, kg = (a[2:, 2:] for a in mats)
    return m, kb, kg


# --------------------------------------------------------------------------------------------
# Design and system assembly
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Design:
    """One design point (docs/model.md names) plus the mesh size ``n_elements`` per blade."""

    n_blades: int = 48
    n_packets: int = 8
    speed: float = 5.0
    hub_radius: float = 0.0
    thickness_taper: float = 0.0
    width_taper: float = 0.0
    disc_stiffness: float = 2e6
    shroud_stiffness: float = 10.0
    disc_position: float = 0.1
    shroud_position: float = 1.0
    n_elements: int = 40

    def __post_init__(self) -> None:
        if self.n_blades < 1 or self.n_packets < 1 or self.n_blades % self.n_packets:
            raise ValueError(
                f"n_blades={self.n_blades} must be a positive multiple of "
                f"n_packets={self.n_packets}"
            )
        if not (0.0 <= self.thickness_taper < 1.0 and 0.0 <= self.width_taper < 1.0):
            raise ValueError("tapers must lie in [0, 1)")
        if not (0.0 < self.disc_position <= 1.0 and 0.0 < self.shroud_position <= 1.0):
            raise ValueError("spring positions must lie in (0, 1]")
        if min(self.hub_radius, self.disc_stiffness, self.shroud_stiffness) < 0.0:
            raise ValueError("hub_radius and spring stiffnesses must be >= 0")
        if self.n_elements < 1:
            raise ValueError("n_elements must be >= 1")


Pairs = list[tuple[int, int]]


def spring_pairs(n_blades: int, n_packets: int) -> tuple[Pairs, Pairs]:
    """Blade pairs coupled by disc and by shroud springs (docs/model.md rule, applied literally).

    Returns
    -------
    disc, shroud : list of (int, int)
        ``disc = [(k, (k+1) % n) for all k]``; ``shroud = [(k, k+1)]`` for ``k % m != m-1``.
    """
    if n_blades < 1 or n_packets < 1 or n_blades % n_packets:
        raise ValueError(f"n_blades={n_blades} is not a positive multiple of {n_packets=}")
    m = n_blades // n_packets
    disc = [(k, (k + 1) % n_blades) for k in range(n_blades)]
    shroud = [(k, k + 1) for k in range(n_blades - 1) if k % m != m - 1]
    return disc, shroud


def design_mesh(design: Design) -> FloatArray:
    """Node coordinates of every blade, shape (e + 1,), with nodes at ξ_D and ξ_S."""
    return build_mesh(design.n_elements, (design.disc_position, design.shroud_position))


def node_dof(nodes: FloatArray, position: float) -> int:
    """Free-dof index (within one blade) of the displacement at the node at ``position``."""
    j = int(np.argmin(np.abs(nodes - position)))
    if nodes[j] != position or j == 0:
        raise ValueError(f"spring position {position} is not a free mesh node")
    return 2 * (j - 1)


def spring_dofs(design: Design, nodes: FloatArray) -> list[tuple[IntArray, IntArray, float]]:
    """Global dof pairs ``(i, j)`` and stiffness of every spring group.

    Returns
    -------
    list of (gi, gj, κ)
        ``gi``, ``gj``: int arrays, shape (p,), global displacement dofs of the two blades of
        each pair; ``κ``: the group's stiffness. Disc group first, then shroud.
    """
    nb = 2 * (len(nodes) - 1)
    groups = []
    disc, shroud = spring_pairs(design.n_blades, design.n_packets)
    for pairs, pos, kappa in (
        (disc, design.disc_position, design.disc_stiffness),
        (shroud, design.shroud_position, design.shroud_stiffness),
    ):
        p = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        dof = node_dof(nodes, pos)
        groups.append((p[:, 0] * nb + dof, p[:, 1] * nb + dof, kappa))
    return groups


def spring_matrix(groups: list[tuple[IntArray, IntArray, float]], n_dof: int) -> sp.csr_matrix:
    """Sparse stiffness of springs ``½κ(u_j - u_i)²``, shape (n_dof, n_dof).

    A pair ``(i, i)`` (one blade coupled to itself, ``n = 1``) contributes exactly zero.
    """
    rows, cols, vals = [], [], []
    for gi, gj, kappa in groups:
        rows += [gi, gj, gi, gj]
        cols += [gi, gj, gj, gi]
        vals += [np.full(len(gi), kappa)] * 2 + [np.full(len(gi), -kappa)] * 2
    mat = sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_dof, n_dof)
    ).tocsr()
    mat.sum_duplicates()
    return mat


def assemble_design(design: Design) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Assemble the full ``n``-blade stiffness and mass matrices of ``design``.

    Returns
    -------
    k_sys, m_sys : scipy.sparse.csr_matrix, shape (N, N)
        ``K = diag(K^B + γ²(K^G - M)) + springs`` and ``M = diag(M)``, ``N = n · 2e``; blade
        ``k`` owns rows ``k·2e … (k+1)·2e - 1``.
    """
    nodes = design_mesh(design)
    m_b, kb_b, kg_b = blade_matrices(
        nodes, design.thickness_taper, design.width_taper, design.hub_radius
    )
    k_b = kb_b + design.speed**2 * (kg_b - m_b)
    eye = sp.identity(design.n_blades, format="csr")
    m_sys = sp.kron(eye, sp.csr_matrix(m_b), format="csr")
    n_dof = m_sys.shape[0]
    k_sys = sp.kron(eye, sp.csr_matrix(k_b), format="csr")
    k_sys = (k_sys + spring_matrix(spring_dofs(design, nodes), n_dof)).tocsr()
    return k_sys, m_sys


def assemble_system(**design: Any) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Keyword front end of :func:`assemble_design` (keywords: fields of :class:`Design`)."""
    return assemble_design(Design(**design))


# --------------------------------------------------------------------------------------------
# Eigen-solution
# --------------------------------------------------------------------------------------------
def signed_sqrt(lam: FloatArray) -> FloatArray:
    """``sqrt(λ)`` for ``λ ≥ 0`` and ``-sqrt(-λ)`` for ``λ < 0`` (divergent designs).

    Parameters
    ----------
    lam : ndarray, shape (k,)

    Returns
    -------
    ndarray, shape (k,)
    """
    return np.sign(lam) * np.sqrt(np.abs(lam))


def backward_errors(
    k_sys: sp.spmatrix, m_sys: sp.spmatrix, lam: FloatArray, vecs: FloatArray
) -> FloatArray:
    """Normwise backward errors ``|Kφ - λMφ| / ((|K| + |λ||M|)|φ|)`` of eigenpairs (1-norms).

    A small value means ``(λ, φ)`` is an exact eigenpair of a pencil within that relative
    distance of ``(K, M)``; it certifies the eigensolver, not the conditioning of the pencil.

    Parameters
    ----------
    k_sys, m_sys : sparse matrix, shape (N, N)
    lam : ndarray, shape (k,)
    vecs : ndarray, shape (N, k)

    Returns
    -------
    ndarray, shape (k,)
    """
    res = k_sys @ vecs - (m_sys @ vecs) * lam
    norm_k = spla.norm(k_sys, 1)
    norm_m = spla.norm(m_sys, 1)
    return np.abs(res).sum(axis=0) / ((norm_k + np.abs(lam) * norm_m) * np.abs(vecs).sum(axis=0))


def count_below(k_sys: sp.spmatrix, m_sys: sp.spmatrix, shift: float) -> int:
    """Number of eigenvalues ``λ < shift`` of ``Kφ = λMφ`` (Sylvester's law of inertia).

    Uses a symmetric-mode SuperLU factorisation without numerical pivoting, so that
    ``P(K - shift·M)Pᵀ = L U`` with ``U = D Lᵀ``; the count is the number of negative pivots.

    Parameters
    ----------
    k_sys, m_sys : sparse matrix, shape (N, N)
    shift : float

    Returns
    -------
    int
    """
    a = sp.csc_matrix(k_sys - shift * m_sys)
    lu = spla.splu(
        a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
    )
    if not np.array_equal(lu.perm_r, lu.perm_c):
        raise RuntimeError("SuperLU pivoted off the diagonal; inertia count is not valid")
    return int(np.count_nonzero(lu.U.diagonal() < 0.0))


def lower_bound(speed: float) -> float:
    """A strict lower bound of every ω²: ``K^B + γ²K^G + springs ⪰ 0`` gives ``ω² ≥ -γ²``."""
    return -(speed**2) - 1.0


def sparse_lowest(
    k_sys: sp.spmatrix, m_sys: sp.spmatrix, k: int, speed: float, pad: int = 6
) -> tuple[FloatArray, FloatArray]:
    """Lowest ``k`` eigenpairs by shift-invert Lanczos, verified by residuals and inertia.

    The shift lies below the whole spectrum, so the eigenvalues nearest to it are the lowest.
    ``k + pad`` pairs are computed; the inertia count at the widest relative gap among the
    extra ones must equal the number of computed eigenvalues below it (no missed multiplicity).

    Returns
    -------
    lam : ndarray, shape (k,)
        Ascending ω² of the assembled pencil.
    vecs : ndarray, shape (N, k)
        M-orthonormal eigenvectors.
    """
    n_dof = k_sys.shape[0]
    n_eig = min(k + pad, n_dof - 1)
    sigma = lower_bound(speed)
    v0 = np.random.default_rng(12345).standard_normal(n_dof)
    lam, vecs = spla.eigsh(
        sp.csc_matrix(k_sys),
        M=sp.csc_matrix(m_sys),
        k=n_eig,
        sigma=sigma,
        which="LM",
        v0=v0,
        ncv=min(n_dof, max(2 * n_eig + 1, 20)),
    )
    order = np.argsort(lam)
    lam, vecs = lam[order], vecs[:, order]
    err = backward_errors(k_sys, m_sys, lam, vecs)
    if err.max() > RESIDUAL_TOL:
        raise RuntimeError(f"eigsh backward error {err.max():.2e} exceeds {RESIDUAL_TOL:.0e}")
    if n_eig > k:
        gaps = (lam[k:] - lam[k - 1 : -1]) / np.maximum(np.abs(lam[k:]), 1.0)
        j = k + int(np.argmax(gaps))  # eigenvalues 0..j-1 lie below the gap
        shift = 0.5 * (lam[j - 1] + lam[j])
        found = count_below(k_sys, m_sys, shift)
        if found != j:
            raise RuntimeError(f"inertia: {found} eigenvalues below {shift:.6g}, eigsh found {j}")
    return lam[:k], vecs[:, :k]


def dense_lowest(
    k_sys: sp.spmatrix, m_sys: sp.spmatrix, k: int | None, speed: float
) -> tuple[FloatArray, FloatArray]:
    """Lowest ``k`` eigenpairs (all if None) with dense LAPACK, in inverted form.

    Solves ``Mφ = μ(K - σM)φ`` with ``σ`` below the spectrum (``K - σM`` is SPD) and returns
    ``σ + 1/μ`` for the largest ``μ``: the low eigenvalues then carry absolute errors of order
    ``eps·μ_max`` instead of ``eps·λ_max`` as in the direct form ``Kφ = λMφ``.

    Returns
    -------
    lam : ndarray, shape (k,) or (N,)
        Ascending ω².
    vecs : ndarray, shape (N, k) or (N, N)
    """
    sigma = lower_bound(speed)
    n_dof = k_sys.shape[0]
    n_eig = n_dof if k is None else k
    mu, vecs = sla.eigh(
        m_sys.toarray(),
        (k_sys - sigma * m_sys).toarray(),
        subset_by_index=(n_dof - n_eig, n_dof - 1),
    )
    return sigma + 1.0 / mu[::-1], vecs[:, ::-1]


def blade_energies(
    nodes: FloatArray, vecs: FloatArray, design: Design
) -> tuple[FloatArray, FloatArray]:
    """Bending and unit-speed geometric energies ``φᵀK^Bφ``, ``φᵀK^Gφ`` of one blade's dofs.

    Evaluated element by element from the deformational coordinates ``a = w'_0 - s``,
    ``b = w'_1 - s`` (``s`` the chord slope), in which the curvature is
    ``[(6t - 4)a + (6t - 2)b] / h`` and the slope ``s + (1 - 4t + 3t²)a + (3t² - 2t)b``: rigid
    motions of an element then carry exactly zero energy. The assembled nodal stiffness loses
    this to rounding coherently over identical elements (relative error ~ eps/h⁴ in ω², 1e-8 at
    80 elements); here the error is ~ eps/h².

    Parameters
    ----------
    nodes : ndarray, shape (e + 1,)
    vecs : ndarray, shape (2e, k)
        Free dofs of one blade for ``k`` vectors.
    design : Design

    Returns
    -------
    bend, geo : ndarray, shape (k,)
    """
    zero = np.zeros((1, vecs.shape[1]))
    w = np.vstack([zero, vecs[0::2]])
    th = np.vstack([zero, vecs[1::2]])
    h = np.diff(nodes)[:, None]
    s = (w[1:] - w[:-1]) / h
    a = th[:-1] - s
    b = th[1:] - s  # (e, k)
    t, wq = gauss_points()
    xi = nodes[:-1, None] + h * t[None, :]  # (e, q)
    curv = (
        (6 * t - 4)[None, :, None] * a[:, None, :] + (6 * t - 2)[None, :, None] * b[:, None, :]
    ) / h[:, :, None]
    slope = (
        s[:, None, :]
        + (1 - 4 * t + 3 * t**2)[None, :, None] * a[:, None, :]
        + (3 * t**2 - 2 * t)[None, :, None] * b[:, None, :]
    )
    alpha, beta = design.thickness_taper, design.width_taper
    wb = h * wq * bending_stiffness(xi, alpha, beta)
    wg = h * wq * tension(xi, alpha, beta, design.hub_radius)
    return np.einsum("eq,eqk->k", wb, curv**2), np.einsum("eq,eqk->k", wg, slope**2)


def rayleigh_quotients(design: Design, m_sys: sp.spmatrix, vecs: FloatArray) -> FloatArray:
    """Rayleigh quotients ``φᵀKφ / φᵀMφ`` with rounding-robust strain energies.

    The eigenvectors of the assembled pencil are accurate; their Rayleigh quotients, with the
    bending and geometric energies from :func:`blade_energies`, remove the coherent rounding of
    the assembled stiffness to second order in the eigenvector error.

    Parameters
    ----------
    design : Design
    m_sys : sparse matrix, shape (N, N)
    vecs : ndarray, shape (N, k)

    Returns
    -------
    ndarray, shape (k,)
    """
    nodes = design_mesh(design)
    nb = 2 * (len(nodes) - 1)
    strain = np.zeros(vecs.shape[1])
    for blade in range(design.n_blades):
        bend, geo = blade_energies(nodes, vecs[blade * nb : (blade + 1) * nb], design)
        strain += bend + design.speed**2 * geo
    for gi, gj, kappa in spring_dofs(design, nodes):
        strain += kappa * ((vecs[gj] - vecs[gi]) ** 2).sum(axis=0)
    kinetic = np.einsum("ik,ik->k", vecs, m_sys @ vecs)
    return strain / kinetic - design.speed**2


def design_eigenvalues(
    design: Design, k: int | None = None, solver: str = "auto", refine: bool = True
) -> FloatArray:
    """Lowest ``k`` eigenvalues ω² (all if ``k`` is None) of ``design``, ascending.

    Parameters
    ----------
    design : Design
    k : int or None
    solver : {"auto", "dense", "sparse"}
        ``"auto"`` is dense below :data:`DENSE_LIMIT` dofs (or when half the spectrum or more
        is requested), sparse shift-invert otherwise.
    refine : bool
        Replace the eigenvalues by rounding-robust Rayleigh quotients of their eigenvectors.

    Returns
    -------
    ndarray, shape (k,) or (N,)
    """
    k_sys, m_sys = assemble_design(design)
    n_dof = k_sys.shape[0]
    if k is not None and not 1 <= k <= n_dof:
        raise ValueError(f"k={k} must be in [1, {n_dof}]")
    if solver == "auto":
        dense = k is None or n_dof < DENSE_LIMIT or k >= n_dof // 2
        solver = "dense" if dense else "sparse"
    if solver == "dense":
        lam, vecs = dense_lowest(k_sys, m_sys, k, design.speed)
    elif solver == "sparse" and k is not None:
        lam, vecs = sparse_lowest(k_sys, m_sys, k, design.speed)
    else:
        raise ValueError(f"invalid solver {solver!r} for k={k}")
    if not refine:
        return lam
    rq = rayleigh_quotients(design, m_sys, vecs)
    if np.any(np.abs(rq - lam) > REFINE_TOL * np.maximum(np.abs(lam), 1.0)):
        raise RuntimeError("Rayleigh-quotient refinement moved an eigenvalue implausibly far")
    return np.sort(rq)


def fem_eigenvalues(
    *, k: int | None = None, solver: str = "auto", refine: bool = True, **design: Any
) -> FloatArray:
    """Keyword front end of :func:`design_eigenvalues` (``design``: fields of :class:`Design`).

    Returns
    -------
    ndarray, shape (k,) or (N,)
        Ascending ω².
    """
    return design_eigenvalues(Design(**design), k, solver, refine)


def fem_frequencies(
    *,
    n_blades: int = 48,
    n_packets: int = 8,
    speed: float = 5.0,
    hub_radius: float = 0.0,
    thickness_taper: float = 0.0,
    width_taper: float = 0.0,
    disc_stiffness: float = 2e6,
    shroud_stiffness: float = 10.0,
    disc_position: float = 0.1,
    shroud_position: float = 1.0,
    n_elements: int = 40,
    k: int | None = None,
) -> np.ndarray:
    """Lowest k dimensionless frequencies (all if k is None) of the FE model, ascending.

    Parameters
    ----------
    n_blades, n_packets, speed, hub_radius, thickness_taper, width_taper, disc_stiffness,
    shroud_stiffness, disc_position, shroud_position
        Design parameters, named as in docs/model.md.
    n_elements : int
        Elements per blade (distributed over the segments between spring positions).
    k : int or None
        Number of lowest frequencies.

    Returns
    -------
    ndarray, shape (k,) or (N,)
        ``ω = sqrt(ω²)``, negative ``-sqrt(-ω²)`` for a statically divergent mode.
    """
    design = Design(
        n_blades=n_blades,
        n_packets=n_packets,
        speed=speed,
        hub_radius=hub_radius,
        thickness_taper=thickness_taper,
        width_taper=width_taper,
        disc_stiffness=disc_stiffness,
        shroud_stiffness=shroud_stiffness,
        disc_position=disc_position,
        shroud_position=shroud_position,
        n_elements=n_elements,
    )
    return signed_sqrt(design_eigenvalues(design, k))


def richardson(
    coarse: FloatArray, fine: FloatArray, ratio: float, order: float = 4.0
) -> FloatArray:
    """Richardson extrapolation ``fine + (fine - coarse) / (ratio^order - 1)``.

    Parameters
    ----------
    coarse, fine : ndarray, shape (k,)
        Values on meshes with element size ``h`` and ``h / ratio``.

    Returns
    -------
    ndarray, shape (k,)
    """
    return fine + (fine - coarse) / (ratio**order - 1.0)


def mesh_sequence(
    k: int, levels: tuple[int, ...], **design: Any
) -> tuple[list[FloatArray], FloatArray, FloatArray]:
    """Eigenvalues on every mesh level and the Richardson result of the two finest.

    Parameters
    ----------
    k : int
    levels : tuple of int
        Element counts per blade, at least two.
    **design
        Fields of :class:`Design` other than ``n_elements``.

    Returns
    -------
    lams : list of ndarray, shape (k,)
        ω² per level, in ascending level order.
    values, error : ndarray, shape (k,)
        Extrapolated ω (ascending) and ``|ω(finest) - ω(extrapolated)|``.
    """
    if len(levels) < 2:
        raise ValueError("need at least two mesh levels")
    lv = sorted(levels)
    lams = [fem_eigenvalues(k=k, n_elements=n, **design) for n in lv]
    values = signed_sqrt(richardson(lams[-2], lams[-1], lv[-1] / lv[-2]))
    error = np.abs(signed_sqrt(lams[-1]) - values)
    order = np.argsort(values, kind="stable")  # only swaps (near-)degenerate pairs
    return lams, values[order], error[order]


def fem_converged(
    *, k: int, levels: tuple[int, ...] = (20, 40, 80), **design: Any
) -> tuple[np.ndarray, np.ndarray]:
    """Richardson-extrapolated frequencies from meshes of the given element counts (Hermite cubic
    eigenvalue error is O(h^4) in ω²) and an error estimate (abs difference between the finest
    mesh and the extrapolation). Returns (values, error_estimate), each shape (k,).

    The extrapolation uses ω² on the two finest levels with ``h``-ratio equal to the ratio of
    their element counts (coarser levels are computed but do not enter the result; see
    :func:`observed_order` to use them as a convergence check).
    """
    _, values, error = mesh_sequence(k, levels, **design)
    return values, error


def observed_order(levels: tuple[int, int, int], lams: tuple[FloatArray, ...]) -> FloatArray:
    """Observed convergence order from three meshes with a constant refinement ratio.

    Parameters
    ----------
    levels : (int, int, int)
        Element counts, e.g. ``(20, 40, 80)``.
    lams : tuple of three ndarray, shape (k,)
        Eigenvalues on those meshes.

    Returns
    -------
    ndarray, shape (k,)
        ``log(|λ0 - λ1| / |λ1 - λ2|) / log(ratio)``.
    """
    ratio = levels[1] / levels[0]
    d01 = np.abs(lams[0] - lams[1])
    d12 = np.abs(lams[1] - lams[2])
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.log(d01 / d12) / np.log(ratio)


# --------------------------------------------------------------------------------------------
# Reference data
# --------------------------------------------------------------------------------------------
def reference_case(
    alpha: float, beta: float, levels: tuple[int, int, int] = REFERENCE_LEVELS, k: int = REFERENCE_K
) -> dict[str, object]:
    """Converged frequencies of one Table 2 case plus convergence diagnostics.

    Returns
    -------
    dict
        ``frequencies`` and ``error_estimate`` (lists of ``k`` floats) as from
        :func:`fem_converged`; ``extrapolation_change`` (``k`` floats): change of the
        extrapolated value when the coarsest level pair is used instead; ``observed_order_min``:
        smallest observed order in ω² over the ``k`` values.
    """
    design = {**TABLE2_PARAMETERS, "thickness_taper": alpha, "width_taper": beta}
    lams, values, error = mesh_sequence(k, levels, **design)
    prev = np.sort(signed_sqrt(richardson(lams[0], lams[1], levels[1] / levels[0])))
    order = observed_order(levels, (lams[0], lams[1], lams[2]))
    return {
        "thickness_taper": alpha,
        "width_taper": beta,
        "frequencies": values.tolist(),
        "error_estimate": error.tolist(),
        "extrapolation_change": np.abs(values - prev).tolist(),
        "observed_order_min": float(np.nanmin(order)),
    }


def write_reference(path: Path = REFERENCE_PATH) -> dict[str, object]:
    """Compute all Table 2 cases and write them as JSON to ``path``."""
    cases = []
    for alpha, beta in TABLE2_TAPERS:
        t0 = time.perf_counter()
        cases.append(reference_case(alpha, beta))
        print(
            f"(α, β) = ({alpha}, {beta}) done in {time.perf_counter() - t0:.1f} s", file=sys.stderr
        )
    data: dict[str, object] = {
        "parameters": {
            **TABLE2_PARAMETERS,
            "k": REFERENCE_K,
            "levels": list(REFERENCE_LEVELS),
            "model": "Euler-Bernoulli Hermite-cubic FE of the full n-blade system "
            "(tests/oracle/fem.py), eigenvalues as rounding-robust Rayleigh quotients",
            "extrapolation": "Richardson on omega^2, order 4, two finest levels",
            "error_estimate": "|omega(finest level) - omega(extrapolated)|",
            "numpy": np.__version__,
            "scipy": scipy.__version__,
        },
        "cases": cases,
        "regenerate": "python -m tests.oracle.fem",
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1) + "\n")
    return data


def write_high_speed_reference(
    path: Path = HIGH_SPEED_PATH, designs: tuple[dict[str, float], ...] = HIGH_SPEED_CASES,
    regenerate: str = "python -m tests.oracle.fem --high-speed",
) -> dict[str, object]:
    """Compute ``designs`` (default :data:`HIGH_SPEED_CASES`; lowest 144, two finest of
    160/320 elements per blade: the root boundary layer at γ = 50, δ = 5 is ~0.01 long) and
    write them to ``path``."""
    cases = []
    for case in designs:
        t0 = time.perf_counter()
        values, error = fem_converged(k=REFERENCE_K, levels=HIGH_SPEED_LEVELS,
                                      **{**TABLE2_PARAMETERS, **case})
        cases.append({"design": case, "frequencies": values.tolist(),
                      "error_estimate": error.tolist()})
        print(f"{case} done in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    data: dict[str, object] = {
        "parameters": {**TABLE2_PARAMETERS, "k": REFERENCE_K, "levels": list(HIGH_SPEED_LEVELS),
                       "extrapolation": "Richardson on omega^2, order 4",
                       "error_estimate": "|omega(finest level) - omega(extrapolated)|",
                       "numpy": np.__version__, "scipy": scipy.__version__},
        "cases": cases,
        "regenerate": regenerate,
    }
    path.write_text(json.dumps(data, indent=1) + "\n")
    return data


if __name__ == "__main__":
    if "--high-speed" in sys.argv[1:]:
        write_high_speed_reference()
    elif "--off-grid" in sys.argv[1:]:
        write_high_speed_reference(OFF_GRID_PATH, OFF_GRID_CASES,
                                   "python -m tests.oracle.fem --off-grid")
    else:
        write_reference()
