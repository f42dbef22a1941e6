"""Throughput of the stretch-bending coupled solve against the uncoupled one, one core.

    python benchmarks/bench_coupled.py [--designs 1000] [--dense 2]

Same random designs (n = 48, n_p = 8, every continuous parameter varied), same run,
BLAS pinned to one thread before numpy is imported. Prints designs per second of

- ``uncoupled``: :func:`pipeline.model.bending.solve` (cyclic);
- ``coupled``: :func:`pipeline.model.coupled.solve_coupled` (cyclic, SVD form), for several μ₁;
- ``coupled dense``: ``solve_coupled(method="dense")`` (Hermitian 2N form of the
  assembled ring) on a few designs;

and their ratios, plus the kernel ablation behind the choice of the SVD form: on the same
harmonic problems, singular values (+ vectors) of the real Y against ``eigh`` of the
Hermitian i·W of twice the size.
"""

from __future__ import annotations

from _timing import best_of, pin_blas_threads

pin_blas_threads()

import argparse  # noqa: E402
import functools  # noqa: E402

import numpy as np  # noqa: E402

from pipeline.model import coupled  # noqa: E402
from pipeline.model.coupled import DEFAULT_N_AXIAL, solve_coupled  # noqa: E402
from pipeline.model.parameters import DesignBatch, make_designs  # noqa: E402
from pipeline.model.solver import solve  # noqa: E402

SLENDERNESS = 70.0


def random_designs(count: int, basis: str, mu: int, seed: int = 0) -> DesignBatch:
    """n = 48, n_p = 8 designs varying in every continuous parameter."""
    rng = np.random.default_rng(seed)
    return make_designs(
        n_blades=48, n_packets=8, basis=basis, n_modes=mu,
        speed=rng.uniform(0, 10, count), hub_radius=rng.uniform(0, 5, count),
        thickness_taper=rng.uniform(0, 0.7, count), width_taper=rng.uniform(0, 0.7, count),
        disc_stiffness=10 ** rng.uniform(4, 7, count), shroud_stiffness=rng.uniform(1, 30, count),
        disc_position=rng.uniform(0.05, 0.3, count), shroud_position=rng.uniform(0.5, 1, count))


def compare(basis: str, mu: int, count: int, dense_count: int) -> None:
    designs = random_designs(count, basis, mu)
    warm = designs.take(np.arange(20))
    solve(warm)
    solve_coupled(warm, SLENDERNESS)
    t_unc = best_of(lambda: solve(designs))
    line = f"{basis:10s} μ={mu:2d}  uncoupled {count / t_unc:8.1f}/s"
    for n_axial in (2, 4, DEFAULT_N_AXIAL, 10):
        t_c = best_of(functools.partial(solve_coupled, designs, SLENDERNESS,
                                        n_axial=n_axial))
        tag = "*" if n_axial == DEFAULT_N_AXIAL else " "
        line += f" | μ₁={n_axial:2d}{tag} {count / t_c:7.1f}/s (×{t_c / t_unc:4.2f} slower)"
    few = designs.take(np.arange(dense_count))
    t_d = best_of(lambda: solve_coupled(few, SLENDERNESS, method="dense"), 1)
    t_c = best_of(lambda: solve_coupled(designs, SLENDERNESS))
    line += (f"\n{'':14s}coupled dense path {dense_count / t_d:7.2f}/s"
             f"  (cyclic ×{(count / t_c) / (dense_count / t_d):.0f} faster)")
    print(line)


def kernel_ablation(count: int, mu: int = 7, n_axial: int = DEFAULT_N_AXIAL) -> None:
    """SVD of Y (size m(μ+μ₁)) against eigh of i·W (size 2m(μ+μ₁)), h = 1, 2, 3."""
    designs = random_designs(count, "enriched", mu)
    mats = coupled.coupled_blade_matrices("enriched", mu, n_axial, designs.thickness_taper,
                                          designs.width_taper, designs.disc_position,
                                          designs.shroud_position, designs.speed,
                                          designs.hub_radius)
    w = coupled._whiten(mats, designs, np.full(count, SLENDERNESS))  # internal, benchmark only
    owner = np.repeat(np.arange(count), 3)
    theta = np.tile(2 * np.pi * np.arange(1, 4) / 8, count)
    r = coupled._harmonic_bending(w, owner, theta, 6)
    speed = designs.speed[owner]
    t_svd = best_of(lambda: coupled._harmonic_modes(r, w.axial[owner], w.coupling[owner],
                                                    speed, 6))
    g, k = coupled._full_harmonic(r, w.axial[owner], w.coupling[owner], speed, 6)
    eye = np.broadcast_to(np.eye(k.shape[-1]), k.shape)
    t_h = best_of(lambda: coupled.hermitian_gyroscopic(eye, g, k), 1)
    f_svd = coupled._harmonic_modes(r, w.axial[owner], w.coupling[owner], speed, 6)[0]
    f_h = coupled.hermitian_gyroscopic(eye, g, k)[0]
    err = np.max(np.abs(f_svd - f_h) / f_h)
    n = k.shape[-1]
    print(f"\nkernel ablation, {3 * count} harmonic problems (enriched μ={mu}, μ₁={n_axial}, m=6):"
          f"\n  SVD of real Y {n}×{n} (+ vectors, classification) {t_svd * 1e3:8.1f} ms"
          f"\n  eigh of Hermitian i·W {2 * n}×{2 * n} (+ vectors)        {t_h * 1e3:8.1f} ms"
          f"   (×{t_h / t_svd:.1f}; same frequencies to {err:.1e})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=1000)
    parser.add_argument("--dense", type=int, default=2)
    args = parser.parse_args()
    print(f"one core (BLAS threads = 1); best of 3; designs/s; n = 48, n_p = 8, S = "
          f"{SLENDERNESS:g}; * = default μ₁\n")
    compare("enriched", 7, args.designs, args.dense)
    compare("cantilever", 5, args.designs, args.dense)
    kernel_ablation(max(50, args.designs // 10))


if __name__ == "__main__":
    main()
