"""Stretch-bending coupled blades with Coriolis terms (the paper's eq. 8; docs/coupled.md).

Model
-----
Each blade carries, besides the bending coordinates θ (μ assumed modes φ_j of
:mod:`pipeline.model.basis`), a stretch variable s = Σ ψ_i(ξ) s_i with the μ₁ = ``n_axial`` axial
modes of the clamped-free rod, ψ_i = sin((2i − 1)πξ/2) (eq. 1). With ρ(ξ) = (1−αξ)(1−βξ)
(mass per length and, the section being b·h, also the axial stiffness EA/EA₀):

    M^11_ij = ∫ ρ ψ_i ψ_j,   K^S_ij = ∫ ρ ψ_i' ψ_j',   M^12_ij = ∫ ρ ψ_i φ_j      (eq. 8)

Dimensionless form (τ = t/T, ξ = x/l, s and u₂ scaled by l, T² = ρ₀l⁴/(EI₀)). Eq. (8)
divided by ρ₀l²/T² gives, per blade, M q̈ + G q̇ + K q = 0 in q = (s, θ):

    M = diag(M^11, M),   G = 2γ [[0, −M^12], [M^12ᵀ, 0]],
    K = diag(S² K^S − γ² M^11,  K^B + γ²(K^G − M)),   S² = EA₀T²/(ρ₀l²) = A₀l²/I₀.

Signs: the axial row of eq. (8) reads m^11 s̈ − Ω²m^11 s + k^S s − 2Ω m^12 θ̇ and the
bending row carries +2Ω m^21 ṡ, m^21 = (m^12)ᵀ, so G is skew (Gᵀ = −G). They follow from
the Coriolis part ρΩ(u₁u̇₂ − u̇₁u₂) of the kinetic energy of eq. (4). The static right-hand
sides (rΩ²P, Ω²Q) only set the equilibrium and drop out of the modal problem. Springs act
on θ only (eq. 7), exactly as in the uncoupled model (see :mod:`pipeline.model.assembly`).

Structure-preserving solution
-----------------------------
For K positive definite, z = (q̇, q) obeys [[M, 0], [0, K]] ż = [[−G, −K], [K, 0]] z.
With B = diag(M, K) = L Lᵀ, W = L⁻¹ A L⁻ᵀ is real skew-symmetric, so i·W is Hermitian and
its eigenvalues ±ω are real: frequencies come from a Hermitian eigensolve and are
imaginary by construction. :func:`hermitian_gyroscopic` does exactly this (the dense path).

The batched (cyclic) path uses one more exact symmetry. G only couples s with θ, so
T = diag(I_s, −I_θ) gives TGT = −G, TMT = M, TKT = K, and S = diag(−T, T) anticommutes
with W. In the eigenbases of S (a = (v_θ, p_s), b = (v_s, p_θ), with v = q̇ in mass-whitened
coordinates and p = Fᵀq, K = FFᵀ):

    ȧ = Y b,   ḃ = −Yᵀ a,   Y = [[−2γ Pᵀ, −F_θ], [F_sᵀ, 0]],

so the frequencies are the singular values of the real square matrix Y (size μ + μ₁ per
blade), and the modes are z = (u_k, i v_k) from its singular vectors: half the size of
the 2N Hermitian problem, and real. Here P = L₁₁⁻¹ M^12 L₂₂⁻ᵀ is the whitened coupling,
F_s = chol(S² K̂^S − γ² I), F_θ = chol of the whitened bending stiffness (with springs).

If K is not positive definite (axial divergence when γ exceeds about (π/2)·S, or bending
divergence), neither form applies: such problems are solved by a general eigensolver
of the first-order form, each eigenvalue pair ±λ represented once, and the design is
reported ``stable=False``. Frequencies are Im λ; a real λ (divergence) is reported as a
negative frequency −|λ| (the signed convention of :class:`pipeline.model.bending.Spectra`),
and Re λ of flutter or divergence goes to ``growth_rate``. No absolute values are taken of
eigenvalues that are not checked to be imaginary: with K indefinite the design is never
called stable, even where gyroscopic stabilisation keeps every λ imaginary (any damping
destroys it, Kelvin-Tait-Chetaev).

Multi-packet system
-------------------
Axial coordinates are per blade and identical for every blade, so they commute with the
packet rotation and with the blade reversal J. Harmonic h of the cyclic reduction
(docs/model.md) has per-blade M, G, axial stiffness and the bending stiffness K_h; the unitary
U = (I + iJ)/√2 of :mod:`pipeline.model.assembly` leaves the per-blade parts unchanged (they
commute with J) and maps K_h to the real R_h, so each harmonic problem is real and exact.
For h = 0 and n_p/2 the problem also commutes with J and splits into mirror halves.
Harmonics h and n_p − h have the same frequencies: complex conjugation maps a mode
(h, λ) to (n_p − h, λ̄ = −λ), and the T-symmetry maps (h, −λ) to (h, λ) inside a harmonic.
So, as in the uncoupled model, h ∉ {0, n_p/2} counts twice and only h = 0..⌊n_p/2⌋ are
solved.

Classification. Each mode's kinetic energy splits into axial |v_s|² and bending |v_θ|²
parts (mass-whitened velocity). In each harmonic problem of m blades the mμ modes with the
largest bending fraction form the bending set and the remaining mμ₁ the axial set; the
bending set of a design then has exactly nμ entries. ``ambiguous`` flags designs where
this count differs from the number of modes with bending fraction > 1/2.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline._arrays import BoolArray, ComplexArray, FloatArray, IntArray
from pipeline.errors import DesignError
from pipeline.model.assembly import (
    BladeSystem,
    harmonic_real,
    packet_stiffness,
    standing_halves,
    whiten,
)
from pipeline.model.basis import (
    BasisValues,
    cantilever_basis,
    default_quadrature_order,
    enriched_basis,
)
from pipeline.model.blade import (
    ENRICHED_BLOCK,
    BladeCache,
    BladeMatrices,
    blade_matrices_from_basis,
    cached_rows,
    distinct_blades,
    enriched_blocks,
    flatten,
    unflatten,
)
from pipeline.model.parameters import METHODS, DesignBatch
from pipeline.model.section import mass_density
from pipeline.model.spectra import Spectra

DEFAULT_N_AXIAL = 6
"""Axial modes per blade (docs/coupled.md). Single blade at γ = 50, S = 70 (Table 1's
hardest case): the first frequency moves < 1e-7 (relative) from 6 to 16 axial modes.
48-blade ring (β_D = 2e6 at ξ_D = 0.1, S = 70) at γ ≤ 10: the lowest three sets are
within 2e-6 of the μ₁ = 20 values, below the default enriched bending basis's own error;
higher sets and γ ≫ 10 need more (the stiff disc spring bends the blades sharply)."""

MAX_N_AXIAL = 40

DEFAULT_SLENDERNESS = 70.0
"""S = sqrt(A₀l²/I₀) of Table 1 (an l/b = 20 blade bending chordwise: S² = 12 (l/b)²)."""

IMAGINARY_TOL = 1e-7
"""Relative |Re λ| / max|λ| below which a general-solver eigenvalue counts as imaginary
(only used when K is not positive definite)."""

PAIRING_TOL = 1e-9
"""Relative defect allowed between the +ω and −ω halves of the Hermitian spectrum."""


# --------------------------------------------------------------------------- blade level


def axial_modes(xi: npt.ArrayLike, count: int) -> tuple[FloatArray, FloatArray]:
    """Clamped-free rod modes ψ_i = sin((2i − 1)πξ/2) and ψ_i', i = 1..count (eq. 1).

    Parameters
    ----------
    xi : array, shape (...)
    count : μ₁

    Returns
    -------
    psi, dpsi : arrays, shape (..., μ₁)
    """
    k = (2.0 * np.arange(1, count + 1) - 1.0) * (np.pi / 2.0)
    x = np.asarray(xi, dtype=np.float64)[..., None] * k
    return np.asarray(np.sin(x), dtype=np.float64), np.asarray(k * np.cos(x), dtype=np.float64)


@dataclass(frozen=True)
class CoupledBladeMatrices:
    """Rayleigh-Ritz matrices of B coupled blades (μ bending, μ₁ axial functions).

    Attributes
    ----------
    bending : BladeMatrices
        M, K^B, K^G parts and spring-point values, arrays (B, μ, μ) and (B, μ).
    axial_mass : (B, μ₁, μ₁)
        M^11 = ∫ ρ ψ_i ψ_j.
    axial_stiffness : (B, μ₁, μ₁)
        K^S = ∫ ρ ψ_i' ψ_j' (EA/EA₀ = ρ); the dimensionless stiffness is S² K^S.
    coupling : (B, μ₁, μ)
        M^12 = ∫ ρ ψ_i φ_j.
    """

    bending: BladeMatrices
    axial_mass: FloatArray
    axial_stiffness: FloatArray
    coupling: FloatArray

    def take(self, index: npt.ArrayLike) -> CoupledBladeMatrices:
        """Matrices of the designs at ``index``."""
        idx = np.asarray(index)
        bend = self.bending.take(idx)
        return CoupledBladeMatrices(bend, self.axial_mass[idx], self.axial_stiffness[idx],
                                    self.coupling[idx])

    @staticmethod
    def concatenate(parts: Sequence[CoupledBladeMatrices]) -> CoupledBladeMatrices:
        """The blades of ``parts`` one after the other."""
        return CoupledBladeMatrices(
            BladeMatrices.concatenate([p.bending for p in parts]),
            *(np.concatenate([getattr(p, k) for p in parts])
              for k in ("axial_mass", "axial_stiffness", "coupling")))


def _gram(weight: FloatArray, f: FloatArray, g: FloatArray) -> FloatArray:
    """∫ weight f_i g_j: weight (B, Q), f (B, Q, a), g (B, Q, b) -> (B, a, b)."""
    return np.matmul(np.swapaxes(f, 1, 2), weight[:, :, None] * g)


def _symmetrised(a: FloatArray) -> FloatArray:
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def coupled_matrices_from_basis(
    values: BasisValues, n_axial: int, thickness_taper: FloatArray, width_taper: FloatArray
) -> CoupledBladeMatrices:
    """Matrices of eq. (8) by quadrature on the points of a bending basis.

    Parameters
    ----------
    values : bending basis at its quadrature points, (B, Q) and (B, Q, μ)
    n_axial : μ₁
    thickness_taper, width_taper : (B,)
    """
    a, b = thickness_taper[:, None], width_taper[:, None]
    psi, dpsi = axial_modes(values.points, n_axial)  # (B, Q, μ₁)
    wr = values.weights * mass_density(values.points, a, b)  # ρ dξ, also EA/EA₀ dξ
    return CoupledBladeMatrices(
        bending=blade_matrices_from_basis(values, thickness_taper, width_taper),
        axial_mass=_symmetrised(_gram(wr, psi, psi)),
        axial_stiffness=_symmetrised(_gram(wr, dpsi, dpsi)),
        coupling=_gram(wr, psi, np.asarray(values.phi)),
    )


def coupled_blade_matrices(
    basis: str, n_modes: int, n_axial: int, thickness_taper: npt.ArrayLike,
    width_taper: npt.ArrayLike, disc_position: npt.ArrayLike, shroud_position: npt.ArrayLike,
    speed: npt.ArrayLike | None = None, hub_radius: npt.ArrayLike | None = None,
    quadrature_order: int | None = None,
) -> CoupledBladeMatrices:
    """Coupled single-blade matrices for B blades sharing one basis kind, μ and μ₁.

    The bending basis is exactly the one :func:`pipeline.model.blade.blade_matrices` builds
    (so S → ∞ gives the uncoupled model); the axial integrals use its quadrature points.

    Parameters
    ----------
    basis : "cantilever" or "enriched"
    n_modes : μ, bending functions per blade
    n_axial : μ₁, axial functions per blade
    thickness_taper, width_taper, disc_position, shroud_position : arrays, shape (B,)
    speed, hub_radius : arrays, shape (B,), default 0; used by ``enriched`` only (its
        functions include the rotating blade's own modes)
    quadrature_order : Gauss points (per panel for ``enriched``). By default the basis's
        own rule, raised where needed to resolve axial mode μ₁ (ψ_i has wavenumber
        (i − ½)π like the clamped-free mode i, so
        :func:`pipeline.model.basis.default_quadrature_order` applies to it too).
    """
    alpha = np.atleast_1d(np.asarray(thickness_taper, dtype=np.float64))
    beta = np.atleast_1d(np.asarray(width_taper, dtype=np.float64))
    xd = np.atleast_1d(np.asarray(disc_position, dtype=np.float64))
    xs = np.atleast_1d(np.asarray(shroud_position, dtype=np.float64))
    axial_order = default_quadrature_order(n_axial)
    if basis == "cantilever":
        order = quadrature_order or max(default_quadrature_order(n_modes), axial_order)
        values = cantilever_basis(n_modes, xd, xs, order)
    elif basis == "enriched":
        rotation = {k: None if v is None else np.atleast_1d(np.asarray(v, dtype=np.float64))
                    for k, v in (("speed", speed), ("hub_radius", hub_radius))}
        if alpha.shape[0] > ENRICHED_BLOCK:  # as blade_matrices: the same bits, in cache
            return CoupledBladeMatrices.concatenate([
                coupled_blade_matrices(
                    basis, n_modes, n_axial, alpha[b], beta[b], xd[b], xs[b],
                    **{k: None if v is None else v[b] for k, v in rotation.items()},
                    quadrature_order=quadrature_order)
                for b in enriched_blocks(alpha.shape[0])])
        values = enriched_basis(n_modes, alpha, beta, xd, xs, quadrature_order, **rotation)
        per_panel = values.points.shape[1] // 3  # three panels (split at ξ_D, ξ_S)
        if quadrature_order is None and per_panel < axial_order:
            values = enriched_basis(n_modes, alpha, beta, xd, xs, axial_order, **rotation)
    else:
        raise ValueError(f"unknown basis {basis!r}")
    return coupled_matrices_from_basis(values, n_axial, alpha, beta)


def cached_coupled_blade_matrices(
    basis: str, n_modes: int, n_axial: int, blades: FloatArray,
    quadrature_order: int | None = None, cache: BladeCache | None = None,
) -> CoupledBladeMatrices:
    """:func:`coupled_blade_matrices` of distinct blades through the process's blade cache
    (:func:`pipeline.model.blade.cached_rows`), as the bending model's blades are: a
    coupled grid that repeats blades across its chunks builds each once per worker.

    Parameters
    ----------
    basis, n_modes, n_axial, quadrature_order : as :func:`coupled_blade_matrices`
    blades : (B, 4) rows (α, β, ξ_D, ξ_S), or (B, 6) with (γ, δ) for ``enriched``
    cache : default :data:`pipeline.model.blade.BLADE_CACHE`

    Returns
    -------
    CoupledBladeMatrices with leading dimension B, bit for bit those of
    :func:`coupled_blade_matrices`
    """
    mu, mu1 = n_modes, n_axial
    bending = 4 * mu * (mu + 1)

    def build(sub: FloatArray) -> FloatArray:
        rotating = sub.shape[1] == 6
        mats = coupled_blade_matrices(
            basis, mu, mu1, sub[:, 0], sub[:, 1], sub[:, 2], sub[:, 3],
            speed=sub[:, 4] if rotating else None, hub_radius=sub[:, 5] if rotating else None,
            quadrature_order=quadrature_order)
        b = sub.shape[0]
        return np.concatenate([flatten(mats.bending), mats.axial_mass.reshape(b, -1),
                               mats.axial_stiffness.reshape(b, -1),
                               mats.coupling.reshape(b, -1)], axis=1)

    rows = cached_rows(("coupled", basis, mu, mu1, quadrature_order or 0), blades, build,
                       bending + 2 * mu1 * mu1 + mu1 * mu, cache)
    cuts = np.cumsum([bending, mu1 * mu1, mu1 * mu1])
    head, axial_mass, axial_stiffness, coupling = np.split(rows, cuts, axis=1)
    b = rows.shape[0]
    return CoupledBladeMatrices(
        unflatten(head, mu), np.ascontiguousarray(axial_mass).reshape(b, mu1, mu1),
        np.ascontiguousarray(axial_stiffness).reshape(b, mu1, mu1),
        np.ascontiguousarray(coupling).reshape(b, mu1, mu))


def blade_operators(
    blade: CoupledBladeMatrices, speed: FloatArray, hub_radius: FloatArray,
    slenderness: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per-blade M, G, K of the dimensionless eq. (8), coordinates q = (s, θ).

    Parameters
    ----------
    blade : B blades
    speed, hub_radius, slenderness : (B,)

    Returns
    -------
    mass, gyroscopic, stiffness : arrays, shape (B, μ₁ + μ, μ₁ + μ)
        diag(M^11, M); 2γ[[0, −M^12], [M^12ᵀ, 0]] (skew); diag(S²K^S − γ²M^11,
        K^B + γ²(K^G − M)). Springs are not included.
    """
    g = np.asarray(speed, dtype=np.float64)[:, None, None]
    s2 = (np.asarray(slenderness, dtype=np.float64) ** 2)[:, None, None]
    mu1 = blade.axial_mass.shape[-1]
    mu = blade.bending.mass.shape[-1]
    b = blade.axial_mass.shape[0]
    n = mu1 + mu
    mass = np.zeros((b, n, n))
    gyro = np.zeros((b, n, n))
    stiff = np.zeros((b, n, n))
    ax, be = slice(0, mu1), slice(mu1, n)
    mass[:, ax, ax] = blade.axial_mass
    mass[:, be, be] = blade.bending.mass
    gyro[:, ax, be] = -2.0 * g * blade.coupling  # axial row: −2Ω m^12 θ̇ (eq. 8)
    gyro[:, be, ax] = 2.0 * g * np.swapaxes(blade.coupling, 1, 2)  # bending row: +2Ω m^21 ṡ
    stiff[:, ax, ax] = s2 * blade.axial_stiffness - g**2 * blade.axial_mass
    stiff[:, be, be] = blade.bending.rotating_stiffness(np.asarray(speed, dtype=np.float64),
                                                        np.asarray(hub_radius, dtype=np.float64))
    return mass, gyro, stiff


# ------------------------------------------------------------------ gyroscopic solvers


def hermitian_gyroscopic(
    mass: FloatArray, gyroscopic: FloatArray, stiffness: FloatArray
) -> tuple[FloatArray, ComplexArray]:
    """Frequencies of M q̈ + G q̇ + K q = 0 (M, K SPD, G skew) by a Hermitian eigensolve.

    With B = diag(M, K) = L Lᵀ, W = L⁻¹ [[−G, −K], [K, 0]] L⁻ᵀ = [[−Ĝ, −C], [Cᵀ, 0]]
    (Ĝ = L_M⁻¹ G L_M⁻ᵀ, C = L_M⁻¹ L_K) is real skew; ``numpy.linalg.eigh`` of i·W gives
    its eigenvalues ±ω, real by construction.

    Parameters
    ----------
    mass, gyroscopic, stiffness : arrays, shape (P, N, N)

    Returns
    -------
    frequency : (P, N)
        The positive half of the spectrum, ascending.
    velocity : (P, N, N) complex
        Column k: the velocity half L_Mᵀ q̇ of the unit eigenvector of mode k. Where M
        is block diagonal over groups of coordinates, the squared norm of a group's
        entries is proportional to that group's kinetic energy.

    Raises
    ------
    numpy.linalg.LinAlgError
        If M or K is not positive definite (check first; see :func:`solve_coupled`).
    RuntimeError
        If the two halves of the spectrum do not pair to ``PAIRING_TOL``.
    """
    n = mass.shape[-1]
    lm = np.linalg.cholesky(mass)
    lk = np.linalg.cholesky(stiffness)
    inv_m = np.linalg.inv(lm)
    g_hat = inv_m @ gyroscopic @ np.swapaxes(inv_m, 1, 2)
    c = inv_m @ lk
    w = np.zeros((mass.shape[0], 2 * n, 2 * n))
    w[:, :n, :n] = -0.5 * (g_hat - np.swapaxes(g_hat, 1, 2))
    w[:, :n, n:] = -c
    w[:, n:, :n] = np.swapaxes(c, 1, 2)
    values, vectors = np.linalg.eigh(1j * w)
    defect = np.max(np.abs(values[:, :n][:, ::-1] + values[:, n:]), axis=1)
    scale = np.max(np.abs(values), axis=1)
    if np.any(defect > PAIRING_TOL * scale):
        raise RuntimeError("Hermitian gyroscopic spectrum is not ± paired")
    return values[:, n:], vectors[:, :n, n:]


def _general_gyroscopic(
    gyro_w: FloatArray, stiff_w: FloatArray
) -> tuple[ComplexArray, ComplexArray]:
    """Eigenvalues of q̈ + G q̇ + K q = 0 (mass-whitened) for any symmetric K.

    The first-order matrix [[−G, −K], [I, 0]] goes to a general eigensolver. The spectrum
    is symmetric under λ → −λ (T-symmetry, module docstring); each pair is represented by
    the member with Im λ > 0, or Re λ > 0 where Im λ is zero to ``IMAGINARY_TOL``.

    Parameters
    ----------
    gyro_w, stiff_w : (P, N, N)

    Returns
    -------
    lam : (P, N) complex, representatives
    shapes : (P, N, N) complex, column k the displacement q of mode k (unit norm)
    """
    p, n, _ = stiff_w.shape
    a = np.zeros((p, 2 * n, 2 * n))
    a[:, :n, :n] = -gyro_w
    a[:, :n, n:] = -stiff_w
    a[:, n:, :n] = np.eye(n)
    lam, vec = np.linalg.eig(a)
    scale = np.max(np.abs(lam), axis=1, keepdims=True)
    tol = IMAGINARY_TOL * scale
    score = np.where(np.abs(lam.imag) > tol, lam.imag, lam.real)
    keep = np.argsort(-score, axis=1, kind="stable")[:, :n]
    lam_k = np.take_along_axis(lam, keep, axis=1)
    q = np.take_along_axis(vec[:, n:, :], keep[:, None, :], axis=2)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return lam_k, q


def _frequency_and_growth(lam: ComplexArray) -> tuple[FloatArray, FloatArray]:
    """Signed frequency (Im λ, or −|λ| for a real λ) and growth rate Re λ ≥ 0."""
    scale = np.max(np.abs(lam), axis=-1, keepdims=True)
    tol = IMAGINARY_TOL * scale
    real = np.abs(lam.imag) <= tol
    freq = np.where(real, -np.abs(lam.real), lam.imag)
    growth = np.where(np.abs(lam.real) > tol, np.abs(lam.real), 0.0)
    return freq, growth


def _cholesky_checked(a: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Lower Cholesky factors of a batch (P, N, N) and which of them exist (P,).

    Failed factors are left as zeros. The batched call is tried first; only when some
    matrix is not positive definite are they factored one by one.
    """
    try:
        return np.asarray(np.linalg.cholesky(a), dtype=np.float64), np.ones(a.shape[0], dtype=bool)
    except np.linalg.LinAlgError:
        out = np.zeros_like(a)
        ok = np.zeros(a.shape[0], dtype=bool)
        for i in range(a.shape[0]):
            try:
                out[i] = np.linalg.cholesky(a[i])
                ok[i] = True
            except np.linalg.LinAlgError:
                pass
        return out, ok


# ------------------------------------------------------------------ cyclic reduction


@dataclass(frozen=True)
class _Whitened:
    """Per-design ingredients in mass-whitened coordinates (M^11 = I, M = I).

    bending : the bending blade and springs, as in :func:`pipeline.model.assembly.whiten`;
    axial (B, μ₁, μ₁): S² K̂^S − γ² I; coupling (B, μ₁, μ): P = L₁₁⁻¹ M^12 L⁻ᵀ.
    """

    bending: BladeSystem
    axial: FloatArray
    coupling: FloatArray


def _whiten(blade: CoupledBladeMatrices, designs: DesignBatch, slenderness: FloatArray
            ) -> _Whitened:
    system = whiten(blade.bending, designs.speed, designs.hub_radius,
                    designs.disc_stiffness, designs.shroud_stiffness)
    inv1 = np.linalg.inv(np.linalg.cholesky(blade.axial_mass))
    ks_hat = _symmetrised(inv1 @ blade.axial_stiffness @ np.swapaxes(inv1, 1, 2))
    mu1 = blade.axial_mass.shape[-1]
    g2 = (designs.speed**2)[:, None, None]
    return _Whitened(
        bending=system,
        axial=(slenderness**2)[:, None, None] * ks_hat - g2 * np.eye(mu1),
        coupling=inv1 @ blade.coupling @ system.back,
    )


def _harmonic_bending(w: _Whitened, owner: IntArray, theta: FloatArray, m: int) -> FloatArray:
    """Real harmonic bending stiffness R_h (P, mμ, mμ) of :mod:`pipeline.model.assembly`."""
    return harmonic_real(packet_stiffness(w.bending, m), w.bending.disc, owner, theta)


def _harmonic_modes(
    r: FloatArray, axial: FloatArray, coupling: FloatArray, speed: FloatArray, blades: int
) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
    """All frequencies of harmonic problems: per-blade axial parts on ``blades`` blades,
    bending stiffness ``r``.

    Parameters
    ----------
    r : (P, bμ, bμ) whitened bending stiffness of the harmonic (b = ``blades``)
    axial : (P, μ₁, μ₁) whitened axial stiffness S²K̂^S − γ²I
    coupling : (P, μ₁, μ) whitened M^12
    speed : (P,)
    blades : b

    Returns
    -------
    frequency : (P, b(μ + μ₁)) ascending (signed where divergent)
    axial_fraction : (P, b(μ + μ₁)) axial share of each mode's kinetic energy
    growth : (P, b(μ + μ₁)) Re λ ≥ 0 (zero unless K is indefinite)
    definite : (P,) K positive definite
    """
    p, nb, _ = r.shape
    mu1 = axial.shape[-1]
    na = blades * mu1
    n = nb + na
    f_theta, ok_b = _cholesky_checked(r)
    f_s, ok_a = _cholesky_checked(axial)
    definite = ok_b & ok_a
    freq = np.empty((p, n))
    frac = np.empty((p, n))
    growth = np.zeros((p, n))
    good = np.flatnonzero(definite)
    if good.size:
        # Y = [[−2γ Pᵀ, −F_θ], [F_sᵀ, 0]]: rows a = (v_θ, p_s), columns b = (v_s, p_θ)
        y = np.zeros((good.size, n, n))
        cp = -2.0 * speed[good, None, None] * np.swapaxes(coupling[good], 1, 2)  # (g, μ, μ₁)
        fst = np.swapaxes(f_s[good], 1, 2)
        mu = nb // blades
        for j in range(blades):
            y[:, j * mu:(j + 1) * mu, j * mu1:(j + 1) * mu1] = cp
            y[:, nb + j * mu1:nb + (j + 1) * mu1, j * mu1:(j + 1) * mu1] = fst
        y[:, :nb, na:] = -f_theta[good]
        u, sv, vh = np.linalg.svd(y)
        # mode k: z = (u_k, i v_k); kinetic shares |v_θ|² = |u_k[:nb]|², |v_s|² = |v_k[:na]|²
        kin_b = np.einsum("pik,pik->pk", u[:, :nb, :], u[:, :nb, :])
        kin_a = np.einsum("pki,pki->pk", vh[:, :, :na], vh[:, :, :na])
        freq[good] = sv[:, ::-1]
        frac[good] = (kin_a / (kin_a + kin_b))[:, ::-1]
    bad = np.flatnonzero(~definite)
    if bad.size:
        gw, kw = _full_harmonic(r[bad], axial[bad], coupling[bad], speed[bad], blades)
        lam, q = _general_gyroscopic(gw, kw)
        f, gr = _frequency_and_growth(lam)
        share = np.sum(np.abs(q[:, :na, :]) ** 2, axis=1)
        order = np.argsort(f, axis=1)
        freq[bad] = np.take_along_axis(f, order, axis=1)
        growth[bad] = np.take_along_axis(gr, order, axis=1)
        frac[bad] = np.take_along_axis(share, order, axis=1)
    return freq, frac, growth, definite


def _full_harmonic(
    r: FloatArray, axial: FloatArray, coupling: FloatArray, speed: FloatArray, blades: int
) -> tuple[FloatArray, FloatArray]:
    """Whitened G and K (P, N, N) of harmonic problems, ordering (all s, all θ)."""
    p, nb, _ = r.shape
    mu1 = axial.shape[-1]
    mu = nb // blades
    na = blades * mu1
    n = na + nb
    g = np.zeros((p, n, n))
    k = np.zeros((p, n, n))
    cp = 2.0 * speed[:, None, None] * coupling  # (P, μ₁, μ)
    for j in range(blades):
        sa = slice(j * mu1, (j + 1) * mu1)
        sb = slice(na + j * mu, na + (j + 1) * mu)
        g[:, sa, sb] = -cp
        g[:, sb, sa] = np.swapaxes(cp, 1, 2)
        k[:, sa, sa] = axial
    k[:, na:, na:] = r
    return g, k


# ------------------------------------------------------------------ results


@dataclass(frozen=True)
class CoupledSpectra:
    """Frequencies of B coupled designs, split into bending and axial sets.

    Attributes
    ----------
    bending : Spectra
        The n·μ bending-dominated frequencies per design, ascending, with packet
        harmonic and set labels as in :func:`pipeline.model.bending.solve`;
        ``bending.eigenvalue`` = sign(ω)·ω²; ``bending.stable`` equals ``stable``.
    bending_kinetic_fraction : (T,)
        Share of each bending mode's kinetic energy in bending (> 1/2 unless ambiguous).
    bending_growth_rate : (T,)
        Re λ ≥ 0 (zero for every mode of a stable design).
    axial_offsets : (B+1,)
        Design i owns axial entries axial_offsets[i]:axial_offsets[i+1] (n·μ₁ of them).
    axial_frequency, axial_harmonic, axial_set, axial_kinetic_fraction, axial_growth_rate
        (T_a,): ascending axial-dominated frequencies; packet harmonic; 1-based family
        (i-th rod mode); axial share of kinetic energy; Re λ ≥ 0.
    stable : (B,)
        K positive definite in every harmonic (all λ imaginary, stable under damping).
    ambiguous : (B,)
        Some harmonic problem has a number of modes with bending share > 1/2 other
        than mμ (a strongly mixed mode was classified by rank).
    slenderness : (B,)
    n_axial : μ₁
    """

    bending: Spectra
    bending_kinetic_fraction: FloatArray
    bending_growth_rate: FloatArray
    axial_offsets: IntArray
    axial_frequency: FloatArray
    axial_harmonic: IntArray
    axial_set: IntArray
    axial_kinetic_fraction: FloatArray
    axial_growth_rate: FloatArray
    stable: BoolArray
    ambiguous: BoolArray
    slenderness: FloatArray
    n_axial: int

    def __len__(self) -> int:
        return len(self.bending)

    def design(self, i: int) -> dict[str, npt.NDArray[np.generic]]:
        """Arrays of design ``i``: the bending ones of :meth:`Spectra.design` plus
        ``kinetic_fraction``, ``growth_rate`` and ``axial_*`` arrays."""
        out = self.bending.design(i)
        sl = slice(int(self.bending.offsets[i]), int(self.bending.offsets[i + 1]))
        out["kinetic_fraction"] = self.bending_kinetic_fraction[sl]
        out["growth_rate"] = self.bending_growth_rate[sl]
        sa = slice(int(self.axial_offsets[i]), int(self.axial_offsets[i + 1]))
        out["axial_frequency"] = self.axial_frequency[sa]
        out["axial_harmonic"] = self.axial_harmonic[sa]
        out["axial_set"] = self.axial_set[sa]
        out["axial_kinetic_fraction"] = self.axial_kinetic_fraction[sa]
        out["axial_growth_rate"] = self.axial_growth_rate[sa]
        return out


@dataclass(frozen=True)
class _Group:
    """Flat sorted modes of one class (bending or axial) for some designs."""

    counts: IntArray  # (b,)
    frequency: FloatArray
    harmonic: IntArray
    set: IntArray
    fraction: FloatArray  # share of the class's own kinetic energy
    growth: FloatArray


@dataclass(frozen=True)
class _Part:
    index: IntArray
    bending: _Group
    axial: _Group
    stable: BoolArray
    ambiguous: BoolArray


def validate_slenderness(slenderness: npt.ArrayLike, size: int) -> FloatArray:
    """Slenderness ratios S = sqrt(A₀l²/I₀) as a (B,) float array, finite and > 0.

    Raises
    ------
    DesignError
        Naming ``slenderness``, the first bad value and its row.
    """
    allowed = "finite, > 0"
    arr = np.atleast_1d(np.asarray(slenderness))
    if arr.ndim != 1 or arr.dtype.kind not in "iuf":
        raise DesignError("slenderness", slenderness, "a real scalar or 1-D array, " + allowed)
    arr = arr.astype(np.float64)
    if arr.shape[0] == 1 and size != 1:
        arr = np.repeat(arr, size)
    if arr.shape[0] != size:
        raise DesignError("slenderness", f"<{arr.shape[0]} values>",
                          f"one per design ({size})")
    ok = np.isfinite(arr) & (arr > 0.0)
    if not np.all(ok):
        bad = int(np.flatnonzero(~ok)[0])
        raise DesignError("slenderness", float(arr[bad]), allowed, bad)
    return arr


def solve_coupled(
    designs: DesignBatch, slenderness: npt.ArrayLike, *, n_axial: int = DEFAULT_N_AXIAL,
    method: str = "cyclic", quadrature_order: int | None = None,
) -> CoupledSpectra:
    """Natural frequencies of the stretch-bending coupled model (eq. 8), batched.

    Parameters
    ----------
    designs : B validated designs (their basis and n_modes give the bending basis)
    slenderness : (B,) or scalar, S = sqrt(A₀l²/I₀) > 0
    n_axial : μ₁, axial rod modes per blade, 1..MAX_N_AXIAL
    method : "cyclic" (symmetry-reduced, batched SVD form) or "dense" (assembled
        n(μ + μ₁) system per design, Hermitian 2N eigensolve; the reference)
    quadrature_order : Gauss points for the blade integrals (default resolves the
        highest bending and axial mode)

    Returns
    -------
    CoupledSpectra with n·μ bending and n·μ₁ axial frequencies per design
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: must be one of {METHODS}")
    if (isinstance(n_axial, bool) or not isinstance(n_axial, int | np.integer)
            or not 1 <= int(n_axial) <= MAX_N_AXIAL):
        raise DesignError("n_axial", n_axial, f"an integer, 1 <= n_axial <= {MAX_N_AXIAL}")
    n_axial = int(n_axial)
    slender = validate_slenderness(slenderness, len(designs))
    parts: list[_Part] = []
    for basis, mu, index, blades, inverse in distinct_blades(designs):
        mats = cached_coupled_blade_matrices(basis, mu, n_axial, blades, quadrature_order)
        blade = mats.take(inverse)
        sub = designs.take(index)
        if method == "dense":
            parts.append(_solve_dense(sub, blade, slender[index], index))
            continue
        m_all = sub.blades_per_packet
        for m in np.unique(m_all):
            sel = np.flatnonzero(m_all == m)
            parts.append(_solve_cyclic(sub.take(sel), blade.take(sel),
                                       slender[index[sel]], int(m), index[sel]))
    return _merge(parts, len(designs), slender, n_axial)


def _solve_cyclic(designs: DesignBatch, blade: CoupledBladeMatrices, slender: FloatArray,
                  m: int, index: IntArray) -> _Part:
    """Designs sharing m, μ and μ₁: batched harmonic problems h = 0..⌊n_p/2⌋."""
    w = _whiten(blade, designs, slender)
    mu = w.bending.stiffness.shape[-1]
    mu1 = w.axial.shape[-1]
    n_p = designs.n_packets
    n_harm = n_p // 2 + 1
    owner = np.repeat(np.arange(len(designs)), n_harm)
    h = np.arange(owner.shape[0]) - np.repeat(np.cumsum(n_harm) - n_harm, n_harm)
    theta = 2.0 * np.pi * h / n_p[owner]
    real = (h == 0) | (2 * h == n_p[owner])
    mult = np.where(real, 1, 2)
    dc = m * (mu + mu1)
    freq = np.empty((owner.shape[0], dc))
    frac = np.empty((owner.shape[0], dc))
    growth = np.empty((owner.shape[0], dc))
    definite = np.empty(owner.shape[0], dtype=bool)

    def run(probs: IntArray, r: FloatArray, blades: int
            ) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
        o = owner[probs]
        return _harmonic_modes(r, w.axial[o], w.coupling[o], designs.speed[o], blades)

    general = np.flatnonzero(~real)
    if general.size:
        r = _harmonic_bending(w, owner[general], theta[general], m)
        freq[general], frac[general], growth[general], definite[general] = run(general, r, m)
    split = np.flatnonzero(real)
    if split.size:
        halves = standing_halves(packet_stiffness(w.bending, m), w.bending.disc,
                                 owner[split], theta[split], m)
        outs = [run(split, half, half.shape[1] // mu) for half in halves]
        f = np.concatenate([o[0] for o in outs], axis=1)
        order = np.argsort(f, axis=1)
        freq[split] = np.take_along_axis(f, order, axis=1)
        frac[split] = np.take_along_axis(np.concatenate([o[1] for o in outs], axis=1), order, 1)
        growth[split] = np.take_along_axis(np.concatenate([o[2] for o in outs], axis=1),
                                           order, 1)
        definite[split] = np.logical_and.reduce([o[3] for o in outs])

    # classify: the mμ most bending-dominated modes of each problem are the bending set
    nbend = m * mu
    rank = np.argsort(frac, axis=1, kind="stable")
    is_bend = np.zeros_like(frac, dtype=bool)
    np.put_along_axis(is_bend, rank[:, :nbend], True, axis=1)
    ambiguous_prob = np.sum(frac < 0.5, axis=1) != nbend

    def group(mask: BoolArray, count: int, own_share: FloatArray) -> _Group:
        # pick the class's modes, keeping ascending frequency order inside each problem
        pick = np.argsort(~mask, axis=1, kind="stable")[:, :count]
        f = np.take_along_axis(freq, pick, axis=1)
        sh = np.take_along_axis(own_share, pick, axis=1)
        gr = np.take_along_axis(growth, pick, axis=1)
        family = np.broadcast_to(np.arange(count) // m + 1, f.shape)
        rep = np.repeat(np.arange(owner.shape[0]), mult)
        flat_owner = np.repeat(owner[rep], count)
        flat_f = f[rep].reshape(-1)
        order = np.lexsort((flat_f, flat_owner))
        return _Group(
            counts=np.bincount(flat_owner, minlength=len(designs)).astype(np.int64),
            frequency=flat_f[order], harmonic=np.repeat(h[rep], count)[order],
            set=family[rep].reshape(-1)[order], fraction=sh[rep].reshape(-1)[order],
            growth=gr[rep].reshape(-1)[order])

    stable = np.ones(len(designs), dtype=bool)
    stable[owner[~definite]] = False
    ambiguous = np.zeros(len(designs), dtype=bool)
    ambiguous[owner[ambiguous_prob]] = True
    return _Part(index=index, bending=group(is_bend, nbend, 1.0 - frac),
                 axial=group(~is_bend, m * mu1, frac), stable=stable, ambiguous=ambiguous)


# ------------------------------------------------------------------ dense reference


def assemble_full_coupled(
    blade: CoupledBladeMatrices, speed: float, hub_radius: float, disc_stiffness: float,
    shroud_stiffness: float, slenderness: float, n_blades: int, n_packets: int,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Dense M̄, Ḡ, K̄ of one design's coupled ring, each (n(μ₁+μ), n(μ₁+μ)).

    ``blade`` holds one design. Blade k owns rows k(μ₁+μ) .. (k+1)(μ₁+μ), ordered (s, θ).
    Springs (docs/model.md) act on θ: disc springs between every (k, (k+1) mod n), shroud
    springs between (k, k+1) with k % m != m−1. A literal assembly, no symmetry used.
    """
    mass, gyro, stiff = blade_operators(blade, np.array([speed]), np.array([hub_radius]),
                                        np.array([slenderness]))
    n, m = n_blades, n_blades // n_packets
    mu1 = blade.axial_mass.shape[-1]
    d = mass.shape[-1]
    big_m = np.zeros((n * d, n * d))
    big_g = np.zeros((n * d, n * d))
    big_k = np.zeros((n * d, n * d))
    for k in range(n):
        sl = slice(k * d, (k + 1) * d)
        big_m[sl, sl] = mass[0]
        big_g[sl, sl] = gyro[0]
        big_k[sl, sl] = stiff[0]
    phd, phs = blade.bending.at_disc[0], blade.bending.at_shroud[0]
    kd = disc_stiffness * np.outer(phd, phd)
    ks = shroud_stiffness * np.outer(phs, phs)
    pairs = [(i, (i + 1) % n, kd) for i in range(n)]
    pairs += [(i, i + 1, ks) for i in range(n - 1) if i % m != m - 1]

    def theta(k: int) -> slice:
        return slice(k * d + mu1, (k + 1) * d)

    for i, j, kc in pairs:
        big_k[theta(i), theta(i)] += kc
        big_k[theta(j), theta(j)] += kc
        big_k[theta(i), theta(j)] -= kc
        big_k[theta(j), theta(i)] -= kc
    return big_m, big_g, big_k


def _solve_dense(designs: DesignBatch, blade: CoupledBladeMatrices, slender: FloatArray,
                 index: IntArray) -> _Part:
    """Reference path: each design's full coupled system, Hermitian 2N eigensolve."""
    groups: dict[str, list[list[np.ndarray]]] = {"b": [[] for _ in range(5)],
                                                 "a": [[] for _ in range(5)]}
    stable = np.ones(len(designs), dtype=bool)
    ambiguous = np.zeros(len(designs), dtype=bool)
    mu = blade.bending.mass.shape[-1]
    mu1 = blade.axial_mass.shape[-1]
    d = mu + mu1
    for i in range(len(designs)):
        n, n_p = int(designs.n_blades[i]), int(designs.n_packets[i])
        m = n // n_p
        big_m, big_g, big_k = assemble_full_coupled(
            blade.take([i]), float(designs.speed[i]), float(designs.hub_radius[i]),
            float(designs.disc_stiffness[i]), float(designs.shroud_stiffness[i]),
            float(slender[i]), n, n_p)
        axial_dof = (np.arange(n * d) % d) < mu1
        _, definite = _cholesky_checked(big_k[None])
        if definite[0]:
            freq, vel = hermitian_gyroscopic(big_m[None], big_g[None], big_k[None])
            f, x, growth = freq[0], vel[0], np.zeros(n * d)
        else:
            stable[i] = False
            inv = np.linalg.inv(np.linalg.cholesky(big_m))
            lam, q = _general_gyroscopic((inv @ big_g @ inv.T)[None], (inv @ big_k @ inv.T)[None])
            f_all, g_all = _frequency_and_growth(lam)
            order = np.argsort(f_all[0])
            f, growth, x = f_all[0][order], g_all[0][order], q[0][:, order]
        power = np.abs(x) ** 2
        frac = np.sum(power[axial_dof], axis=0) / np.sum(power, axis=0)
        # packet harmonic: dominant Fourier component over packets of the scaled modes
        spec = np.sum(np.abs(np.fft.fft(x.T.reshape(-1, n_p, m * d), axis=1)) ** 2, axis=2)
        hmax = np.argmax(spec, axis=1)
        harm = np.minimum(hmax, n_p - hmax)
        rank = np.argsort(frac, kind="stable")
        is_bend = np.zeros(n * d, dtype=bool)
        is_bend[rank[:n * mu]] = True
        ambiguous[i] = np.sum(frac < 0.5) != n * mu
        for key, mask, share in (("b", is_bend, 1.0 - frac), ("a", ~is_bend, frac)):
            fk = f[mask]
            for slot, arr in enumerate((fk, harm[mask], np.arange(fk.size) // n + 1,
                                        share[mask], growth[mask])):
                groups[key][slot].append(arr)

    def group(key: str) -> _Group:
        g = groups[key]
        return _Group(counts=np.array([a.size for a in g[0]], dtype=np.int64),
                      frequency=np.concatenate(g[0]),
                      harmonic=np.concatenate(g[1]).astype(np.int64),
                      set=np.concatenate(g[2]).astype(np.int64), fraction=np.concatenate(g[3]),
                      growth=np.concatenate(g[4]))

    return _Part(index=index, bending=group("b"), axial=group("a"), stable=stable,
                 ambiguous=ambiguous)


# ------------------------------------------------------------------ merging


def _scatter(parts: list[_Part], which: str, n_designs: int
             ) -> tuple[IntArray, list[np.ndarray]]:
    counts = np.zeros(n_designs, dtype=np.int64)
    for part in parts:
        counts[part.index] = getattr(part, which).counts
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    total = int(offsets[-1])
    out = [np.empty(total), np.empty(total, dtype=np.int64), np.empty(total, dtype=np.int64),
           np.empty(total), np.empty(total)]
    for part in parts:
        g: _Group = getattr(part, which)
        starts = offsets[part.index]
        dest = np.repeat(starts - np.cumsum(g.counts) + g.counts, g.counts) + np.arange(
            int(g.counts.sum()))
        for arr, src in zip(out, (g.frequency, g.harmonic, g.set, g.fraction, g.growth),
                            strict=True):
            arr[dest] = src
    return offsets, out


def _sets_overlap(offsets: IntArray, value: FloatArray, set_: IntArray) -> BoolArray:
    """Per design: does any set s reach above the lowest value of set s + 1?"""
    n_designs = offsets.shape[0] - 1
    owner = np.repeat(np.arange(n_designs), np.diff(offsets))
    n_sets = int(set_.max()) + 1 if set_.size else 1
    key = owner * n_sets + set_
    hi = np.full(n_designs * n_sets, -np.inf)
    lo = np.full(n_designs * n_sets, np.inf)
    np.maximum.at(hi, key, value)
    np.minimum.at(lo, key, value)
    hi, lo = hi.reshape(n_designs, n_sets), lo.reshape(n_designs, n_sets)
    return np.any(hi[:, :-1] > lo[:, 1:], axis=1)


def _merge(parts: list[_Part], n_designs: int, slender: FloatArray, n_axial: int
           ) -> CoupledSpectra:
    stable = np.ones(n_designs, dtype=bool)
    ambiguous = np.zeros(n_designs, dtype=bool)
    for part in parts:
        stable[part.index] = part.stable
        ambiguous[part.index] = part.ambiguous
    b_off, (bf, bh, bs, bfrac, bg) = _scatter(parts, "bending", n_designs)
    a_off, (af, ah, as_, afrac, ag) = _scatter(parts, "axial", n_designs)
    eigenvalue = np.sign(bf) * bf**2
    bending = Spectra(
        offsets=b_off, frequency=bf, eigenvalue=eigenvalue, harmonic=bh,
        set=bs, stable=stable.copy(), sets_overlap=_sets_overlap(b_off, bf, bs))
    return CoupledSpectra(
        bending=bending, bending_kinetic_fraction=bfrac, bending_growth_rate=bg,
        axial_offsets=a_off, axial_frequency=af, axial_harmonic=ah, axial_set=as_,
        axial_kinetic_fraction=afrac, axial_growth_rate=ag, stable=stable,
        ambiguous=ambiguous, slenderness=slender, n_axial=n_axial)
