"""System matrices: the full assembled ring (eqs. 22-30) and its cyclic-symmetry reduction.

Blade k (0-based) is in packet k // m. A spring κ at ξ_c between blades k and k+1 adds the
μ×μ block K^C = κ φ(ξ_c) φ(ξ_c)ᵀ to both diagonal blocks and −K^C to the blocks (k, k+1),
(k+1, k). Disc springs tie every pair (k, (k+1) mod n); shroud springs tie (k, k+1) only
inside a packet (k % m != m−1).

Cyclic reduction (docs/model.md). With whitened blade coordinates (M = I, see
:func:`whiten`) the stiffness of one packet is K_0 (d×d, d = mμ) and the coupling to the
next packet is K_1 (only −D between its last blade and the next packet's first,
D = β_D φ_D φ_Dᵀ). Harmonic h has K_h = K_0 + z K_1 + z̄ K_1ᵀ, z = e^{iθ}, θ = 2πh/n_p.

K_h is centro-Hermitian: with J the blade-reversal (j ↔ m−1−j), J K_h J = conj(K_h). So
U = (I + iJ)/√2 makes it real: Uᴴ K_h U = Re K_h + J Im K_h, that is

    R_h = K_0 − cos θ · D (E_{m−1,0} + E_{0,m−1}) − sin θ · D (E_{00} − E_{m−1,m−1}),

a real symmetric d×d problem with the eigenvalues of K_h. For θ = 0 and π, R_h also
commutes with J and splits into mirror-symmetric and antisymmetric halves.

For eigenvalues alone, :func:`packet_modes` goes further: in the path modes of the packet
K_h is block diagonal (blocks shared by all harmonics) plus rank one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline._arrays import FloatArray
from pipeline.model.blade import BladeMatrices
from pipeline.model.symmetric import eigh_projections


def spring_block(stiffness: FloatArray, at: FloatArray) -> FloatArray:
    """κ φ(ξ_c) φ(ξ_c)ᵀ: stiffness (B,), at (B, μ) -> (B, μ, μ)."""
    return stiffness[:, None, None] * at[:, :, None] * at[:, None, :]


@dataclass(frozen=True)
class BladeSystem:
    """Per-design ingredients of the assembled system, in whitened coordinates.

    With M = L Lᵀ (Cholesky), coordinates η = L⁻ᵀ x make the blade mass the identity.

    Attributes
    ----------
    stiffness : (B, μ, μ)
        L⁻¹ [K^B + γ²(K^G − M)] L⁻ᵀ, the rotating blade alone.
    disc, shroud : (B, μ, μ)
        L⁻¹ K^C L⁻ᵀ of the disc and shroud springs.
    back : (B, μ, μ)
        L⁻ᵀ, mapping whitened coordinates back to modal amplitudes.
    """

    stiffness: FloatArray
    disc: FloatArray
    shroud: FloatArray
    back: FloatArray


def whiten(
    blade: BladeMatrices, speed: FloatArray, hub_radius: FloatArray,
    disc_stiffness: FloatArray, shroud_stiffness: FloatArray,
) -> BladeSystem:
    """Blade stiffness and spring blocks in mass-orthonormal coordinates (all (B,) inputs)."""
    chol = np.linalg.cholesky(blade.mass)
    inv = np.linalg.inv(chol)  # lower triangular, small
    inv_t = np.swapaxes(inv, 1, 2)

    def congruence(a: FloatArray) -> FloatArray:
        out = inv @ a @ inv_t
        return 0.5 * (out + np.swapaxes(out, 1, 2))

    disc_vec = np.einsum("bij,bj->bi", inv, blade.at_disc)
    shroud_vec = np.einsum("bij,bj->bi", inv, blade.at_shroud)
    return BladeSystem(
        stiffness=congruence(blade.rotating_stiffness(speed, hub_radius)),
        disc=spring_block(disc_stiffness, disc_vec),
        shroud=spring_block(shroud_stiffness, shroud_vec),
        back=inv_t,
    )


def packet_stiffness(system: BladeSystem, m: int) -> FloatArray:
    """K_0: one packet with its shroud and disc springs, and on the diagonal of its end
    blades the disc springs that tie it to the neighbouring packets.

    Returns
    -------
    array, shape (B, mμ, mμ); blade j occupies rows and columns jμ..(j+1)μ
    """
    a, d, s = system.stiffness, system.disc, system.shroud
    b, mu = a.shape[0], a.shape[1]
    k0 = np.zeros((b, m * mu, m * mu))
    blk = [slice(j * mu, (j + 1) * mu) for j in range(m)]
    end = a + 2.0 * d
    for j in range(m):
        k0[:, blk[j], blk[j]] = end
    coupling = -(s + d)  # neighbours inside a packet share a shroud and a disc spring
    for j in range(m - 1):
        k0[:, blk[j], blk[j]] += s
        k0[:, blk[j + 1], blk[j + 1]] += s
        k0[:, blk[j], blk[j + 1]] = coupling
        k0[:, blk[j + 1], blk[j]] = coupling
    return k0


def path_modes(m: int) -> tuple[FloatArray, FloatArray]:
    """Eigen-decomposition of the Laplacian of a packet's path of m blades.

    L = tridiag(−1, [1, 2, …, 2, 1], −1) has eigenvalues σ_j = 2 − 2 cos(πj/m) and the
    DCT-II eigenvectors q_j(k) ∝ cos(πj(k + ½)/m), j = 0..m−1, with q_j(m−1) = (−1)^j q_j(0).

    Returns
    -------
    σ (m,) and q_j(0)² (m,) of the orthonormal eigenvectors
    """
    j = np.arange(m)
    sigma = 2.0 - 2.0 * np.cos(np.pi * j / m)
    end = np.where(j == 0, 1.0 / m, 2.0 / m * np.cos(np.pi * j / (2 * m)) ** 2)
    return sigma, end


def packet_modes(system: BladeSystem, m: int) -> tuple[FloatArray, FloatArray]:
    """Poles and weights of :func:`packet_mode_projections` (without the loads)."""
    theta, weight, _, _ = packet_mode_projections(system, m)
    return theta, weight


def disc_vector(system: BladeSystem) -> FloatArray:
    """d with D = d dᵀ (the disc-spring block has rank one), (B, μ): D's pivot column over
    the square root of its pivot."""
    disc = system.disc
    pivot = np.argmax(np.einsum("bii->bi", disc), axis=1)
    col = np.take_along_axis(disc, pivot[:, None, None], axis=2)[:, :, 0]
    top = np.sqrt(np.maximum(np.take_along_axis(col, pivot[:, None], axis=1), 0.0))
    return np.asarray(col / np.where(top > 0.0, top, 1.0), dtype=np.float64)


def path_vectors(m: int) -> FloatArray:
    """The orthonormal DCT-II path modes q_j(b) ∝ cos(πj(b + ½)/m), shape (m blades, m modes)."""
    b = np.arange(m)[:, None] + 0.5
    j = np.arange(m)[None, :]
    q = np.cos(np.pi * j * b / m)
    return np.asarray(q / np.linalg.norm(q, axis=0), dtype=np.float64)


def packet_mode_projections(system: BladeSystem, m: int, load: FloatArray | None = None
                            ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray | None]:
    """Split K_h into a block-diagonal part shared by all harmonics and a rank-one rest.

    Inside a packet the shroud and disc springs both follow the path of its m blades, so
    K_h = I ⊗ A + L ⊗ (D + S) + (v vᴴ) ⊗ D, v = e_{m−1} − z e_0 (the disc spring to the
    next packet). The path modes q_j of L (:func:`path_modes`) block-diagonalise the first
    two terms into B_j = A + σ_j (D + S), B_j = P_j Θ_j P_jᵀ, and turn the last into
    u uᴴ with |u_{ji}|² = |q_jᵀv|² (P_jᵀ D P_j)_{ii}, |q_jᵀv|² = q_j(0)² |(−1)^j − z|²:
    4 q_j(0)² sin²(θ/2) for even j and 4 q_j(0)² cos²(θ/2) for odd j. The eigenvalues of
    K_h are those of diag(Θ) + |u||u|ᵀ (:func:`pipeline.model.secular.rank_one_eigenvalues`).

    The eigenvectors P_j are only ever needed through projections: D = d dᵀ
    (:func:`disc_vector`) makes (P_jᵀ D P_j)_{ii} = (P_jᵀd)_i², and the mode loads need
    P_jᵀℓ. Both come from the QL rotations applied to the projections
    (:func:`pipeline.model.symmetric.eigh_projections`), never to P_j itself.

    Parameters
    ----------
    system : whitened blade system of B designs; m : blades per packet
    load : (B, μ) whitened blade loads ℓ to project as well, or None

    Returns
    -------
    poles Θ (B, m, μ), weights q_j(0)² (P_jᵀd)_i² (B, m, μ), the signed projections
    P_jᵀd (B, m, μ) and P_jᵀℓ (B, m, μ) (None without ``load``), each eigenvector's sign
    the same in both
    """
    sigma, end = path_modes(m)
    springs = system.disc + system.shroud
    blocks = system.stiffness[:, None] + sigma[None, :, None, None] * springs[:, None]
    vectors = disc_vector(system)[..., None] if load is None else \
        np.stack([disc_vector(system), load], axis=-1)  # (B, μ, c)
    x = np.broadcast_to(vectors[:, None], (*blocks.shape[:-1], vectors.shape[-1]))
    theta, proj = eigh_projections(blocks, x)  # compiled: LAPACK's set-up dominates at μ ≤ 9
    t = proj[..., 0]
    return (theta, end[None, :, None] * (t * t), t,
            None if load is None else np.ascontiguousarray(proj[..., 1]))


def harmonic_weights(
    weight: FloatArray, h: npt.NDArray[np.int64], n_packets: npt.NDArray[np.int64]
) -> FloatArray:
    """Rank-one weights |u_{ji}|² of harmonic h from :func:`packet_modes`' weights.

    Parameters
    ----------
    weight : (P, m, μ)
        q_j(0)² (P_jᵀ D P_j)_{ii} of each problem's design.
    h, n_packets : (P,)

    Returns
    -------
    array, shape (P, m, μ): × 4 sin²(πh/n_p) on even j, × 4 cos²(πh/n_p) on odd j
    """
    s2 = np.sin(np.pi * h / n_packets) ** 2
    even = np.arange(weight.shape[1]) % 2 == 0
    scale = 4.0 * np.where(even[None, :], s2[:, None], 1.0 - s2[:, None])  # (P, m)
    return weight * scale[:, :, None]


def harmonic_real(
    k0: FloatArray, disc: FloatArray, owner: npt.NDArray[np.int64], theta: FloatArray
) -> FloatArray:
    """R_h of the module docstring for each problem.

    Parameters
    ----------
    k0 : (B, mμ, mμ)
        Packet stiffness of each design (:func:`packet_stiffness`).
    disc : (B, μ, μ)
        Whitened disc-spring block D of each design.
    owner : (P,)
        Design of each problem.
    theta : (P,)
        2πh/n_p of each problem.

    Returns
    -------
    array, shape (P, mμ, mμ), real symmetric
    """
    mu = disc.shape[-1]
    r = k0[owner]
    dp = disc[owner]
    c = np.cos(theta)[:, None, None] * dp
    s = np.sin(theta)[:, None, None] * dp
    first, last = slice(0, mu), slice(r.shape[1] - mu, r.shape[1])
    r[:, last, first] -= c
    r[:, first, last] -= c
    r[:, first, first] -= s
    r[:, last, last] += s
    return r


def standing_halves(
    k0: FloatArray, disc: FloatArray, owner: npt.NDArray[np.int64], theta: FloatArray, m: int
) -> list[FloatArray]:
    """Mirror halves of R_h for θ = 0 or π, without forming R_h.

    R_h = K_0 − cos θ · D (E_{m−1,0} + E_{0,m−1}) there, and the blade pair (0, m−1) is the
    first block of both mirror bases: the corner term is −cos θ · D on the first block of
    the symmetric half (−2 cos θ · D when m = 1) and +cos θ · D on the antisymmetric one.
    The halves of K_0 are projected once per design, not once per harmonic.

    Parameters
    ----------
    k0 : (B, mμ, mμ); disc : (B, μ, μ); owner, theta : (P,), θ ∈ {0, π}

    Returns
    -------
    [symmetric half (P, ⌈m/2⌉μ, ⌈m/2⌉μ)] + [antisymmetric half (P, ⌊m/2⌋μ, ⌊m/2⌋μ)] if m > 1
    """
    mu = disc.shape[-1]
    cos = np.cos(theta)[:, None, None] * disc[owner]
    if m % 2 == 0:
        projected = list(fold_even(k0, m, mu))
    else:
        projected = [project(k0, q) for q in mirror_bases(m, mu) if q.shape[1]]
    halves = []
    for k0_half, sign in zip(projected, (-1.0 if m > 1 else -2.0, 1.0), strict=False):
        half = k0_half[owner]
        half[:, :mu, :mu] += sign * cos
        halves.append(half)
    return halves


def fold_even(r: FloatArray, m: int, mu: int) -> tuple[FloatArray, FloatArray]:
    """Mirror halves of a stack r (P, mμ, mμ) for even m, by adding mirrored blocks.

    The same as :func:`project` with :func:`mirror_bases` (R_s[i, j] = ½(R[i, j] + R[i, j']
    + R[i', j] + R[i', j']), j' = m−1−j, and with signs for R_a), without the products.
    """
    h = m // 2
    blocks = r.reshape(-1, m, mu, m, mu)
    flipped = blocks[:, ::-1]
    rows_sym = blocks[:, :h] + flipped[:, :h]
    rows_anti = blocks[:, :h] - flipped[:, :h]
    sym = 0.5 * (rows_sym[:, :, :, :h] + rows_sym[:, :, :, ::-1][:, :, :, :h])
    anti = 0.5 * (rows_anti[:, :, :, :h] - rows_anti[:, :, :, ::-1][:, :, :, :h])
    return sym.reshape(-1, h * mu, h * mu), anti.reshape(-1, h * mu, h * mu)


def project(r: FloatArray, q: FloatArray) -> FloatArray:
    """qᵀ r q for a stack r (P, d, d) and one q (d, k), as two large GEMMs, (P, k, k)."""
    p, d, _ = r.shape
    k = q.shape[1]
    rq = (r.reshape(p * d, d) @ q).reshape(p, d, k)
    out = (np.swapaxes(rq, 1, 2).reshape(p * k, d) @ q).reshape(p, k, k)
    return 0.5 * (out + np.swapaxes(out, 1, 2))


def mirror_bases(m: int, mu: int) -> tuple[FloatArray, FloatArray]:
    """Orthonormal bases (mμ × ⌈m/2⌉μ and mμ × ⌊m/2⌋μ) of the mirror subspaces."""
    half = m // 2
    sym = np.zeros((m, m - half))
    anti = np.zeros((m, half))
    for j in range(half):
        sym[j, j] = sym[m - 1 - j, j] = np.sqrt(0.5)
        anti[j, j], anti[m - 1 - j, j] = np.sqrt(0.5), -np.sqrt(0.5)
    if m % 2:
        sym[half, half] = 1.0
    eye = np.eye(mu)
    q_sym = np.asarray(np.kron(sym, eye), dtype=np.float64)
    q_anti = np.asarray(np.kron(anti, eye), dtype=np.float64)
    return q_sym, q_anti


def unmirror(y: FloatArray, m: int) -> npt.NDArray[np.complex128]:
    """Complex packet vectors x = U y, U = (I + iJ)/√2: y (..., m, μ) -> (..., m, μ)."""
    return (y + 1j * y[..., ::-1, :]) / np.sqrt(2.0)


def assemble_full(
    blade: BladeMatrices, speed: float, hub_radius: float, disc_stiffness: float,
    shroud_stiffness: float, n_blades: int, n_packets: int,
) -> tuple[FloatArray, FloatArray]:
    """Dense nμ×nμ stiffness K̄ + γ²(K̄^G − M̄) and mass M̄ of one design (eq. 30).

    ``blade`` holds one design (arrays with leading dimension 1). This is the reference
    path: a literal assembly of springs, without any symmetry.
    """
    n, m = n_blades, n_blades // n_packets
    mu = blade.mass.shape[-1]
    a = blade.rotating_stiffness(np.array([speed]), np.array([hub_radius]))[0]
    kd = disc_stiffness * np.outer(blade.at_disc[0], blade.at_disc[0])
    ks = shroud_stiffness * np.outer(blade.at_shroud[0], blade.at_shroud[0])
    k = np.zeros((n * mu, n * mu))
    mass = np.zeros((n * mu, n * mu))
    blk = [slice(i * mu, (i + 1) * mu) for i in range(n)]
    for i in range(n):
        k[blk[i], blk[i]] += a
        mass[blk[i], blk[i]] = blade.mass[0]
    pairs = [(i, (i + 1) % n, kd) for i in range(n)]
    pairs += [(i, i + 1, ks) for i in range(n - 1) if i % m != m - 1]
    for i, j, kc in pairs:
        k[blk[i], blk[i]] += kc
        k[blk[j], blk[j]] += kc
        k[blk[i], blk[j]] -= kc
        k[blk[j], blk[i]] -= kc
    return k, mass
