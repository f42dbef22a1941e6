"""Throughput of the batched cyclic solve against dense per-design eigh, on one core.

    python benchmarks/bench_solver.py [--designs 4000] [--dense 10]

Prints designs per second of

- ``cyclic``: :func:`pipeline.model.bending.solve` on a batch (whole spectrum, harmonic and
  set labels, stability and overlap flags);
- ``dense eigh``: :func:`scipy.linalg.eigh` (eigenvalues only) of each design's assembled
  nμ×nμ system, assembly not timed (the most favourable baseline);
- ``whitened evr``: the stronger dense baseline: the standard problem L⁻¹KL⁻ᵀ (block-diagonal
  mass whitened, not timed) with the MRRR driver;
- ``dense path``: ``solve(method="dense")``, assembly and labels included;

their ratios, the scaling of both with n (m = 6 blades per packet), where the cyclic
time goes, and what a distinct blade of the default basis costs (``--blades-only``).
BLAS is pinned to one thread before numpy is imported.
"""

from __future__ import annotations

from _timing import best_of, pin_blas_threads

pin_blas_threads()

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402

from pipeline.model.assembly import (  # noqa: E402
    assemble_full,
    harmonic_real,
    harmonic_weights,
    packet_modes,
    packet_stiffness,
    standing_halves,
    whiten,
)
from pipeline.model.basis import reference_speed  # noqa: E402
from pipeline.model.bending import design_blade_matrices, harmonic_values  # noqa: E402
from pipeline.model.blade import BladeMatrices  # noqa: E402
from pipeline.model.parameters import DesignBatch, make_designs  # noqa: E402
from pipeline.model.secular import rank_one_eigenvalues  # noqa: E402
from pipeline.model.solver import solve  # noqa: E402


def random_designs(count: int, n: int, n_p: int, basis: str, mu: int, seed: int = 0
                   ) -> DesignBatch:
    """Designs varying in every continuous parameter (so nothing is shared by accident)."""
    rng = np.random.default_rng(seed)
    return make_designs(
        n_blades=n, n_packets=n_p, basis=basis, n_modes=mu,
        speed=rng.uniform(0, 10, count), hub_radius=rng.uniform(0, 5, count),
        thickness_taper=rng.uniform(0, 0.7, count), width_taper=rng.uniform(0, 0.7, count),
        disc_stiffness=10 ** rng.uniform(4, 7, count), shroud_stiffness=rng.uniform(1, 30, count),
        disc_position=rng.uniform(0.05, 0.3, count), shroud_position=rng.uniform(0.5, 1, count))


def dense_eigh_rate(designs: DesignBatch, whitened: bool = False) -> float:
    """Designs/s of scipy.linalg.eigh on pre-assembled matrices (assembly not timed).

    ``whitened``: the stronger dense baseline, the standard problem L⁻¹ K L⁻ᵀ (the mass is
    block diagonal, whitening it is cheap and not timed) with the MRRR driver ``evr``.
    """
    (_, blade), = design_blade_matrices(designs).values()
    systems = []
    for i in range(len(designs)):
        one = BladeMatrices(**{k: getattr(blade, k)[i:i + 1] for k in blade.__dataclass_fields__})
        systems.append(assemble_full(one, float(designs.speed[i]), float(designs.hub_radius[i]),
                                     float(designs.disc_stiffness[i]),
                                     float(designs.shroud_stiffness[i]),
                                     int(designs.n_blades[i]), int(designs.n_packets[i])))

    if whitened:
        standard = []
        for k, m in systems:
            inv = np.linalg.inv(np.linalg.cholesky(m))
            a = inv @ k @ inv.T
            standard.append(0.5 * (a + a.T))

        def run() -> None:
            for a in standard:
                scipy.linalg.eigh(a, eigvals_only=True, driver="evr")
    else:
        def run() -> None:
            for k, m in systems:
                scipy.linalg.eigh(k, m, eigvals_only=True)

    return len(designs) / best_of(run, 2)


def compare(n: int, n_p: int, basis: str, mu: int, count: int, dense_count: int) -> None:
    designs = random_designs(count, n, n_p, basis, mu)
    solve(designs.take(np.arange(min(50, count))))  # warm caches
    cyc = count / best_of(lambda: solve(designs))
    few = designs.take(np.arange(dense_count))
    eig = dense_eigh_rate(few)
    white = dense_eigh_rate(few, whitened=True)
    path = dense_count / best_of(lambda: solve(few, method="dense"), 1)
    print(f"n={n:4d} n_p={n_p:3d} {basis:10s} μ={mu:2d}  cyclic {cyc:9.1f}/s   "
          f"dense eigh {eig:8.2f}/s   whitened evr {white:8.2f}/s   dense path {path:7.2f}/s"
          f"   ×{cyc / eig:6.1f} (eigh)  ×{cyc / white:6.1f} (whitened evr)"
          f"  ×{cyc / path:6.1f} (dense path)")


def breakdown(count: int) -> None:
    """Where the cyclic time goes for n = 48, n_p = 8, μ = 5, and what it replaced."""
    designs = random_designs(count, 48, 8, "cantilever", 5)
    total = best_of(lambda: solve(designs))
    blades = best_of(lambda: design_blade_matrices(designs))
    (_, blade), = design_blade_matrices(designs).values()
    white = best_of(lambda: whiten(blade, designs.speed, designs.hub_radius,
                                   designs.disc_stiffness, designs.shroud_stiffness))
    system = whiten(blade, designs.speed, designs.hub_radius, designs.disc_stiffness,
                    designs.shroud_stiffness)
    modes = best_of(lambda: packet_modes(system, 6))
    theta, weight = packet_modes(system, 6)
    general = np.repeat(np.arange(count), 3)
    h_general = np.tile(np.arange(1, 4), count)
    weights = harmonic_weights(weight[general], h_general, np.full(3 * count, 8)
                               ).reshape(count, 3, 30)
    # the three harmonics of a design share its poles (as in harmonic_values)
    secular = best_of(lambda: rank_one_eigenvalues(theta.reshape(count, 30), weights))
    owner = np.repeat(np.arange(count), 2)
    h = np.tile([0, 4], count)
    standing = best_of(lambda: harmonic_values(system, 6, owner, h, np.full(2 * count, 8)))
    standing -= modes  # harmonic_values recomputes the blocks
    rest = total - blades - white - modes - secular - standing
    # what the path-mode reduction replaced: R_h of the three complex harmonics and the
    # four mirror halves of h = 0, 4 by LAPACK
    k0 = packet_stiffness(system, 6)
    theta_h = np.tile(2 * np.pi * np.arange(1, 4) / 8, count)
    r = harmonic_real(k0, system.disc, general, theta_h)
    old_general = best_of(lambda: np.linalg.eigvalsh(r))
    halves = standing_halves(k0, system.disc, owner, np.tile([0.0, np.pi], count), 6)
    old_halves = best_of(lambda: [np.linalg.eigvalsh(half) for half in halves])
    print(f"\nwhere the time goes ({count} designs, n=48, n_p=8, μ=5, total {total*1e3:.1f} ms, "
          f"{total / count * 1e6:.1f} µs/design):")
    for name, t in (("blade matrices (shared, deduplicated)", blades), ("whitening", white),
                    ("path-mode blocks B_j: 6 × 5×5 (eigh_projections)", modes),
                    ("secular solver, h = 1, 2, 3 (3 × 30)", secular),
                    ("h = 0, 4: half free, secular 15 poles", standing),
                    ("labels, sorting, flags, rest", rest)):
        print(f"  {name:45s} {t*1e3:8.1f} ms  {100*t/total:5.1f} %")
    print(f"  replaced: eigvalsh of R_h 3 × 30×30 {old_general*1e3:.1f} ms, 4 mirror halves "
          f"15×15 {old_halves*1e3:.1f} ms (+ building them)")


def speed_sweep(count: int, top: float, sets: int = 4) -> None:
    """Cost per design of a speed sweep (Table 2 design, ``count`` speeds from 0 to ``top``)
    for the default basis against the paper's 5 cantilever modes: all μ sets, and only the
    sets 1..``sets`` (what a study storing ``sets`` − 1 sets solves).

    The default basis builds one blade per reference speed (multiples of 0.5 in γ,
    :func:`pipeline.model.basis.reference_speed`): a sweep finer than that shares each
    blade between the designs of one reference speed, a sweep at 0.5 or coarser shares
    nothing (every design its own blade)."""
    rates: dict[str, tuple[float, float]] = {}
    for label, model in (("cantilever μ=5", {"basis": "cantilever", "n_modes": 5}),
                         ("enriched μ=5", {"n_modes": 5}), ("enriched μ=8", {"n_modes": 8}),
                         ("default (enriched μ=9)", {})):
        designs = make_designs(speed=np.linspace(0.0, top, count), **model)
        rates[label] = (best_of(lambda d=designs: solve(d)) / count * 1e6,
                        best_of(lambda d=designs: solve(d, n_sets=sets)) / count * 1e6)
    base, base_sets = rates["cantilever μ=5"]
    blades = np.unique(reference_speed(np.linspace(0.0, top, count))).size
    print(f"\nspeed sweep γ = 0..{top:g} ({count} designs, n=48, n_p=8; {blades} distinct "
          f"blades of the default basis, {count / blades:.1f} designs each): µs/design and "
          f"ratio to cantilever μ=5 (target for the default: ≤ 2), all sets | sets 1..{sets}")
    for label, (us, us_sets) in rates.items():
        print(f"  {label:24s} {us:8.1f} µs   ×{us / base:5.2f}   | {us_sets:8.1f} µs   "
              f"×{us_sets / base_sets:5.2f}")


def sweeps() -> None:
    """The speed sweeps: 1,000 speeds on γ = 0..10 and 0..50 (10-50 designs a reference
    speed), the paper's figures (101 speeds on 0..10: 5 a reference speed) and 101 speeds on
    0..50 (one design a reference speed: no blade shared, the worst case)."""
    for count, top in ((1000, 10.0), (1000, 50.0), (101, 10.0), (101, 50.0)):
        speed_sweep(count, top)


def blade_build(count: int) -> None:
    """Cost per distinct blade of the blade matrices (basis, quadrature, matrices), for
    blades that share nothing (random tapers, spring positions, speed and hub radius: a
    sampled study, a search) and for a speed sweep of one geometry; the default basis
    built in blocks of ``ENRICHED_BLOCK`` blades (as the solver does) and in one call."""
    import pipeline.model.blade as blade_module

    rng = np.random.default_rng(1)
    cases = {
        "random blades": (rng.uniform(0, 0.7, count), rng.uniform(0, 0.7, count),
                          rng.uniform(0.05, 0.3, count), rng.uniform(0.5, 1, count),
                          rng.uniform(0, 10, count), rng.uniform(0, 5, count)),
        "sweep γ = 0..50": (np.zeros(count), np.zeros(count), np.full(count, 0.1),
                            np.ones(count), np.linspace(0, 50, count), np.zeros(count)),
    }
    block = blade_module.ENRICHED_BLOCK
    print(f"\nblade matrices per distinct blade ({count} blades), µs; the default in "
          f"blocks of {block} against one call, measured alternately (best of 5)")
    for name, (a, b, xd, xs, speed, hub) in cases.items():
        best = {"blocks": np.inf, "one call": np.inf, "cantilever μ=5": np.inf}
        for _ in range(5):
            for label in best:
                blade_module.ENRICHED_BLOCK = block if label == "blocks" else count + 1
                kind, mu = ("cantilever", 5) if label.startswith("cantilever") else ("enriched", 9)
                t = time.perf_counter()
                blade_module.blade_matrices(kind, mu, a, b, xd, xs, speed=speed, hub_radius=hub)
                best[label] = min(best[label], time.perf_counter() - t)
        blade_module.ENRICHED_BLOCK = block
        us = {k: v / count * 1e6 for k, v in best.items()}
        print(f"  {name:18s} default in blocks {us['blocks']:7.1f}   in one call "
              f"{us['one call']:7.1f}   ×{us['one call'] / us['blocks']:4.2f}   "
              f"(cantilever μ=5 {us['cantilever μ=5']:5.1f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=4000)
    parser.add_argument("--dense", type=int, default=10)
    parser.add_argument("--sweep-only", action="store_true",
                        help="only the speed sweeps (default basis against 5 cantilever modes; "
                        "fixed sizes, --designs not used)")
    parser.add_argument("--blades-only", action="store_true",
                        help="only the cost of building blade matrices (default basis)")
    args = parser.parse_args()
    print("one core (BLAS threads = 1); best of 3; designs/s\n")
    if args.blades_only:
        blade_build(args.designs)
        return
    if args.sweep_only:
        sweeps()
        return
    compare(48, 8, "cantilever", 5, args.designs, args.dense)
    compare(48, 8, "enriched", 9, args.designs, args.dense)
    compare(96, 16, "cantilever", 5, args.designs, max(3, args.dense // 2))
    print("\nscaling with n (m = 6, cantilever μ = 5):")
    for n in (12, 24, 48, 96, 192):
        compare(n, n // 6, "cantilever", 5, max(200, args.designs * 48 // (n * 4)),
                max(2, args.dense * 48 // n) if n <= 96 else 2)
    breakdown(args.designs)
    blade_build(args.designs)
    sweeps()


if __name__ == "__main__":
    main()
