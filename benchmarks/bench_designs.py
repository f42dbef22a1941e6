"""End to end ``solve --designs`` (CSV in, metrics, Parquet out) against dense eigh, one core.

    python benchmarks/bench_designs.py [--designs 20000] [--dense 10] [--basis cantilever]

Writes a CSV of random designs (n = 48, n_p = 8, the paper's 5 cantilever modes by default;
every continuous parameter varies, as in ``bench_solver.py``), then times, in this process
with BLAS pinned to one thread (best of 3):

- ``end to end``: ``python -m pipeline solve --designs IN.csv --output OUT.parquet`` through
  :func:`pipeline.cli.main` (read, validate, solve, metrics, Parquet write with fsync);
- its parts: reading the CSV, the bare (eigenvalue-only) solve of the sets it solves (the
  stored ones and the next, ``solve(n_sets=...)``; the solve of all sets printed beside it),
  what making the mode loads
  available adds to it, the metrics without the SAFE columns (no loads: nothing to excite)
  and what the SAFE columns add (:func:`pipeline.metrics.metric_arrays`: the columns as
  the writer takes them), the Parquet write of the result table;
- ``dense eigh``: :func:`scipy.linalg.eigh` (eigenvalues only) of the assembled generalized
  problem K, M of each of ``--dense`` designs (assembly not timed), as in ``bench_solver.py``;

and the ratio end to end / dense per design (target ≥ 30, stretch ≥ 100, i.e. ≤ 30 µs).
"""

from __future__ import annotations

from _timing import best_of, pin_blas_threads

pin_blas_threads()

import argparse  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from bench_solver import dense_eigh_rate, random_designs  # noqa: E402

from pipeline.cli import main as cli_main  # noqa: E402
from pipeline.cli import read_designs, write_table_atomic  # noqa: E402
from pipeline.evaluate import evaluate_table  # noqa: E402
from pipeline.metrics import MetricOptions, metric_arrays  # noqa: E402
from pipeline.model.parameters import designs_from_frame  # noqa: E402
from pipeline.model.solver import solve  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=20000)
    parser.add_argument("--dense", type=int, default=10)
    parser.add_argument("--basis", default="cantilever", choices=("cantilever", "enriched"))
    args = parser.parse_args()
    mu = 5 if args.basis == "cantilever" else 9
    designs = random_designs(args.designs, 48, 8, args.basis, mu)
    frame = designs.to_frame().drop(columns=["blades_per_packet"])
    with tempfile.TemporaryDirectory(prefix="bench-designs-") as tmp:
        csv, out = Path(tmp) / "designs.csv", Path(tmp) / "out.parquet"
        frame.to_csv(csv, index=False)
        argv = ["solve", "--designs", str(csv), "--output", str(out)]
        cli_main(argv)  # warm caches and imports
        total = best_of(lambda: cli_main(argv))
        read = best_of(lambda: read_designs(csv))
        table = read_designs(csv)
        batch = designs_from_frame(table)
        options = MetricOptions()
        sets = options.n_sets + 1  # what evaluate solves: the stored sets and the next
        every = best_of(lambda: solve(batch))
        bare = best_of(lambda: solve(batch, n_sets=sets))
        loaded = best_of(lambda: solve(batch, load_sets=sets, n_sets=sets))
        spectra = solve(batch, load_sets=sets, n_sets=sets)
        safe = best_of(lambda: metric_arrays(spectra, batch, options))
        plain = solve(batch, n_sets=sets)
        metrics = best_of(lambda: metric_arrays(plain, batch, options))
        result = evaluate_table(table)
        write = best_of(lambda: write_table_atomic(result, out, metadata={"command": "solve"}))
        rows = len(pd.read_parquet(out))
    dense = dense_eigh_rate(designs.take(np.arange(args.dense)))
    n = args.designs
    per = total / n * 1e6
    print(f"{n} designs, n = 48, n_p = 8, {args.basis} μ = {mu}, one core, best of 3 "
          f"({rows} rows written)")
    print(f"  end to end (solve --designs)  {total:7.2f} s   {per:7.1f} µs/design")
    print(f"    {'(bare solve of all sets)':26s}  {every:7.2f} s   {every / n * 1e6:7.1f} "
          f"µs/design")
    for name, t in (("read CSV", read), (f"bare solve, sets 1..{sets}", bare),
                    ("+ loads available", loaded - bare),
                    ("metrics without SAFE", metrics), ("SAFE columns", safe - metrics),
                    ("Parquet write", write)):
        print(f"    {name:26s}  {t:7.2f} s   {t / n * 1e6:7.1f} µs/design")
    rest = total - read - loaded - safe - write
    print(f"    {'validation, frames, rest':26s}  {rest:7.2f} s   {rest / n * 1e6:7.1f} µs/design")
    print(f"  dense eigh(K, M)              {1e6 / dense:9.1f} µs/design ({args.dense} designs)")
    ratio = (1.0 / dense) / (total / n)
    print(f"  end to end vs dense eigh: ×{ratio:.1f} (target ≥ 30, stretch ≥ 100)")


if __name__ == "__main__":
    main()
