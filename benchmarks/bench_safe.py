"""Cost of the SAFE metrics (mode vectors and force factors) against eigenvalues only.

    python benchmarks/bench_safe.py [--designs 2000]

For batches of designs varying in every continuous parameter (default enriched basis
at its default μ; and the paper's cantilever basis, μ = 5), on one core, in the same run, the
variants taking turns (best of ``--repeat`` each):

- ``eigenvalues``: :func:`pipeline.model.solve` as the metrics used it before the SAFE
  columns (eigenvalue-only cyclic path);
- ``+ loads``: the same solve with the packet loads of sets 1..4 made available (computed
  on demand, :class:`pipeline.model.bending.CyclicLoads`);
- ``+ SAFE``: and the SAFE columns as the metrics compute them
  (:func:`pipeline.metrics.excited_resonance`, orders 1..8, threshold 0.1: force factors of
  the candidate pairs only, one root's eigenvector at a time): everything the SAFE columns
  need;
- ``all factors``: instead, F_k of every stored mode (:func:`pipeline.metrics.stored_factors`,
  what ``[store] mode_forces = true`` adds);
- ``evaluate``: :func:`pipeline.evaluate.evaluate_frame` end to end (all metrics), for scale.

The ratio ``(+ SAFE) / eigenvalues`` is the cost of the SAFE metrics (target ≤ 1.3).
"""

from __future__ import annotations

from _timing import best_of, pin_blas_threads

pin_blas_threads()

import argparse  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402
from bench_solver import random_designs  # noqa: E402  (designs varying in every parameter)

from pipeline.evaluate import evaluate_frame  # noqa: E402
from pipeline.metrics import _compact, excited_resonance, stored_factors  # noqa: E402
from pipeline.model.parameters import (  # noqa: E402
    DEFAULT_N_MODES,
    DesignBatch,
)
from pipeline.model.solver import solve  # noqa: E402

N_SETS = 3


def safe_of(designs: DesignBatch) -> None:
    spectra = solve(designs, load_sets=N_SETS + 1)
    orders = np.arange(1, 9)
    for index, freq, _, labels in spectra.rectangular():
        stored = labels <= N_SETS
        f_stored = _compact(stored, [freq], [np.nan])[0]
        excited_resonance(spectra, designs, index, freq, labels, N_SETS, f_stored, orders, 0.1)


def factors_of(designs: DesignBatch) -> None:
    spectra = solve(designs, load_sets=N_SETS + 1)
    orders = np.arange(1, 9)
    for index, freq, _, labels in spectra.rectangular():
        stored_factors(spectra, designs, index, freq, labels <= N_SETS, orders)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=2000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    print(f"{args.designs} designs per batch, best of {args.repeat} (interleaved), one core")
    print("| n | n_p | basis, μ | eigenvalues | + loads | + SAFE | all factors | evaluate | "
          "+SAFE / eig | all factors / eig |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    default = DEFAULT_N_MODES["enriched"]
    for n, n_p, basis, mu in ((48, 8, "enriched", default), (48, 8, "cantilever", 5),
                              (90, 15, "enriched", default)):
        designs = random_designs(args.designs, n, n_p, basis, mu)
        frame = designs.to_frame()
        solve(designs.take(np.arange(50)), load_sets=N_SETS + 1)  # warm up
        # the variants take turns, best of `repeat` each: drifts of a shared machine
        # hit them alike
        runs: list[Callable[[], object]] = [
            lambda d=designs: solve(d), lambda d=designs: solve(d, load_sets=N_SETS + 1),
            lambda d=designs: safe_of(d), lambda d=designs: factors_of(d),
            lambda f=frame: evaluate_frame(f)]
        best = [np.inf] * len(runs)
        for _ in range(args.repeat):
            for j, fn in enumerate(runs):
                best[j] = min(best[j], best_of(fn, 1))
        t_eig, _, t_safe, t_fac, _ = best
        rate = [args.designs / t for t in best]
        print(f"| {n} | {n_p} | {basis}, {mu} | {rate[0]:,.0f} /s | {rate[1]:,.0f} /s | "
              f"{rate[2]:,.0f} /s | {rate[3]:,.0f} /s | {rate[4]:,.0f} /s | "
              f"{t_safe / t_eig:.2f} | {t_fac / t_eig:.2f} |", flush=True)


if __name__ == "__main__":
    main()
