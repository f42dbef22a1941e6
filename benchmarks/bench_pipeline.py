"""End-to-end pipeline throughput against the bare solver, and the grid-million demo.

    python benchmarks/bench_pipeline.py                   # throughput, 1 and 2 workers
    python benchmarks/bench_pipeline.py --designs 20000 --basis cantilever
    python benchmarks/bench_pipeline.py --grid-million    # wall time and peak memory

Throughput mode
    Bare solver: on N workers of a LocalCluster (the same BLAS pinning as a run), each
    worker rebuilds and solves its share of the study's chunks (``designs_from_frame`` +
    ``solve``, nothing else) at the same time. End to end: ``run_study`` on N workers into
    a fresh results directory (grid expansion, solve, metrics, Parquet write). Rates count
    the compute phase (first submission to last result); the cluster start-up is printed
    separately. Printed for N = 1 and 2: end-to-end / bare at equal N (target >= 0.70),
    and the end-to-end rate per core against the 1-worker bare rate.

Grid-million mode
    Runs ``studies/grid-million.toml`` (one million designs, the converged default basis) and
    then the same grid with the paper's 5 cantilever modes, each on a LocalCluster of
    ``--workers`` (last value, default 2) and samples the resident memory of the driver and of
    every worker process (psutil, every 0.25 s); prints the wall time, the peak of the summed
    RSS, and the end-to-end rate per core against the bare solver over ``--samples`` chunks per
    worker (default 40 of the 200) spread across the grid, on one core alone and per worker with
    ``--workers`` workers solving at once (the same contention for cores, caches and memory as
    the run; target >= 70 %). Those bare workers start with an empty blade cache, while a run's
    workers keep the blades of the chunks they already solved; the third and fourth figures time
    the sample with every blade cached (the solve alone, no basis built), on one core alone and
    with ``--workers`` solving at once; the fifth solves only the sets the run solves (1..n_sets
    + 1, what its metrics read: ``solve(n_sets=...)``), with every blade cached and
    ``--workers`` at once. The fifth is the like-for-like baseline: the run's solve at the run's
    contention.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import psutil

from pipeline.cluster import connect
from pipeline.grid.run import run_study
from pipeline.grid.study import Study
from pipeline.grid.studyfile import load_study, parse_study

ROOT = Path(__file__).resolve().parents[1]
BENCH = """
    name = "bench-throughput"
    chunk_size = {chunk}
    [model]
    basis = "{basis}"
    [store]
    n_sets = 3
    [parameters]
    n_blades = 48
    hub_radius = 4.0
    n_packets = [4, 6, 8, 12]
    speed = {{ linspace = [0.0, 10.0, {n_speed}] }}
"""


def bare_solve(study: Study, chunks: list[int], warm: bool = False,
               run_sets: bool = False) -> tuple[int, float]:
    """Designs solved and seconds: chunk designs -> DesignBatch -> solve, nothing more.

    ``warm``: the chunks are solved once untimed first, so that every blade is in the
    process's blade cache (``pipeline.model.blade.BLADE_CACHE``): the solver's own work,
    without building any basis. ``run_sets``: only the sets a run solves (1..n_sets + 1,
    what its metrics read), else all μ sets."""
    from pipeline.model.parameters import designs_from_frame
    from pipeline.model.solver import solve

    sets = study.options.n_sets + 1 if run_sets else None
    frames = [study.chunk(i) for i in chunks]
    solve(designs_from_frame(frames[0].head(50)))  # warm caches
    if warm:
        for frame in frames:
            solve(designs_from_frame(frame), method=study.method, n_sets=sets)
    t0 = time.perf_counter()
    n = 0
    for frame in frames:
        solve(designs_from_frame(frame), method=study.method, n_sets=sets)
        n += len(frame)
    return n, time.perf_counter() - t0


def bare_rate(study: Study, workers: int, run_sets: bool = False) -> float:
    """Bare-solver designs/s on ``workers`` single-threaded workers running at once."""
    chunks = list(range(study.n_chunks))
    with connect(None, workers) as (client, _):
        addresses = sorted(client.nthreads())
        futures = [client.submit(bare_solve, study, chunks[w::workers], False, run_sets,
                                 pure=False, workers=[addresses[w]]) for w in range(workers)]
        results = client.gather(futures)
    return sum(n for n, _ in results) / max(sec for _, sec in results)


def throughput(args: argparse.Namespace) -> None:
    n_speed = max(1, args.designs // 4)
    study = parse_study(textwrap.dedent(BENCH.format(chunk=args.chunk, basis=args.basis,
                                                     n_speed=n_speed)),
                        path="bench-throughput.toml")
    print(f"study: {study.n_designs} designs (n = 48, n_p in 4/6/8/12, delta = 4, gamma "
          f"0..10), basis {study.model['basis']} mu = {study.model['n_modes']}, "
          f"chunks of {study.chunk_size}, n_sets 3; best of {args.repeat}")
    load = os.getloadavg()[0]
    bare1 = 0.0
    for workers in args.workers:
        bare, bare_run, e2e, best = 0.0, 0.0, 0.0, None
        for _ in range(args.repeat):
            bare = max(bare, bare_rate(study, workers))
            bare_run = max(bare_run, bare_rate(study, workers, run_sets=True))
            root = Path(tempfile.mkdtemp(prefix="bench-pipeline-"))
            try:
                summary = run_study(study, workers=workers, progress=False, results_root=root)
            finally:
                shutil.rmtree(root, ignore_errors=True)
            if summary.designs_per_second > e2e:
                e2e, best = summary.designs_per_second, summary
        assert best is not None
        if workers == 1:
            bare1 = bare
        print(f"{workers} worker(s): bare solver {bare:,.0f} designs/s, end to end {e2e:,.0f} "
              f"designs/s (start-up {best.startup_seconds:.1f} s, compute "
              f"{best.compute_seconds:.1f} s, {best.bytes_written / 2**20:.1f} MiB written)")
        ratio = e2e / bare
        print(f"    end to end / bare on {workers} worker(s): {ratio:.0%}"
              f"{'' if ratio >= 0.70 else '  (below the 70 % target)'}")
        ratio = e2e / bare_run
        print(f"    bare solver of the sets a run solves (1..{study.options.n_sets + 1}) "
              f"{bare_run:,.0f} designs/s: "
              f"end to end / that {ratio:.0%}"
              f"{'' if ratio >= 0.70 else '  (below the 70 % target)'}")
        if bare1 and workers > 1:
            print(f"    end to end per core / 1-worker bare: {e2e / workers / bare1:.0%}; "
                  f"bare scaling {bare / bare1:.2f}x on {workers} workers")
    print(f"load average before / after: {load:.1f} / {os.getloadavg()[0]:.1f} "
          f"(other processes on the machine distort the figures)")


class MemorySampler(threading.Thread):
    """Peak of the summed RSS of this process and all its descendants."""

    def __init__(self, interval: float = 0.25):
        super().__init__(daemon=True)
        self.interval = interval
        self.peak = 0
        self.peak_processes = 0
        self._stop_event = threading.Event()

    def run(self) -> None:
        me = psutil.Process()
        while not self._stop_event.is_set():
            total, count = 0, 0
            for proc in [me, *me.children(recursive=True)]:
                try:
                    total += proc.memory_info().rss
                    count += 1
                except psutil.Error:
                    pass
            if total > self.peak:
                self.peak, self.peak_processes = total, count
            self._stop_event.wait(self.interval)

    def stop(self) -> None:
        self._stop_event.set()
        self.join()


def bare_sample_rate(study: Study, samples: int = 10, workers: int = 1, warm: bool = False,
                     run_sets: bool = False) -> float:
    """Bare-solver designs/s per worker on ``workers`` single-threaded workers solving at
    once, over ``samples`` chunks per worker spread across the study (the whole study would
    take as long as the run itself); ``warm``: every blade already cached; ``run_sets``:
    only the sets a run solves."""
    chunks = [int(i) for i in np.linspace(0, study.n_chunks - 1, samples * workers)]
    with connect(None, workers) as (client, _):
        addresses = sorted(client.nthreads())
        futures = [client.submit(bare_solve, study, chunks[w::workers], warm, run_sets,
                                 pure=False, workers=[addresses[w]]) for w in range(workers)]
        results = client.gather(futures)
    return float(sum(n for n, _ in results) / max(sec for _, sec in results) / workers)


def one_grid_run(study: Study, args: argparse.Namespace, label: str) -> None:
    """Wall time, peak memory and end-to-end rate of one grid-million run, against the bare
    solver on a sample of its chunks."""
    root = Path(args.results) / label if args.results else Path(tempfile.mkdtemp(prefix="grid-"))
    workers = args.workers[-1] if args.workers else (os.cpu_count() or 1)
    sampler = MemorySampler()
    sampler.start()
    t0 = time.perf_counter()
    try:
        summary = run_study(study, workers=workers, progress=not args.quiet, results_root=root)
    finally:
        sampler.stop()
    wall = time.perf_counter() - t0
    print(summary, flush=True)
    size = sum(f.stat().st_size for f in summary.directory.glob("*.parquet"))
    if not args.results:
        shutil.rmtree(root, ignore_errors=True)
    k = args.samples
    bare = bare_sample_rate(study, k)
    bare_n = bare_sample_rate(study, k, workers=workers) if workers > 1 else bare
    warm = bare_sample_rate(study, k, warm=True)
    warm_n = bare_sample_rate(study, k, workers=workers, warm=True) if workers > 1 else warm
    run_n = bare_sample_rate(study, k, workers=workers, warm=True, run_sets=True)
    per_core = summary.designs_computed / summary.compute_seconds / workers
    model = f"{study.model['basis']} μ = {study.model['n_modes']}"
    print(f"grid-million, {model}: wall {wall:.0f} s ({wall / 60:.1f} min), compute "
          f"{summary.compute_seconds:.0f} s on {workers} workers, peak memory "
          f"{sampler.peak / 2**30:.2f} GiB over {sampler.peak_processes} processes (driver + "
          f"nannies + workers), results {size / 2**30:.2f} GiB on disk", flush=True)

    def verdict(ratio: float) -> str:
        return f"{ratio:.0%}" + ("" if ratio >= 0.70 else "  (below the 70 % target)")

    print(f"    end to end {per_core:,.0f} designs/s per core; bare solver {bare:,.0f} "
          f"designs/s on one core ({k} chunks, blade cache cold): "
          f"{verdict(per_core / bare)}",
          flush=True)
    if workers > 1:
        print(f"    bare solver {bare_n:,.0f} designs/s per worker with {workers} workers "
              f"solving at once ({k} chunks each): end to end per core / that "
              f"{verdict(per_core / bare_n)}", flush=True)
    print(f"    bare solver {warm:,.0f} designs/s on one core with every blade cached (the "
          f"solve alone, no basis built): end to end per core / that "
          f"{verdict(per_core / warm)}", flush=True)
    if workers > 1:
        print(f"    bare solver {warm_n:,.0f} designs/s per worker with every blade cached and "
              f"{workers} workers solving at once (the run's work and contention): end to "
              f"end per core / that {verdict(per_core / warm_n)}", flush=True)
    sets = study.options.n_sets + 1
    print(f"    bare solver {run_n:,.0f} designs/s per worker of the sets the run solves "
          f"(1..{sets}: what its metrics read), every blade cached, {workers} solving at "
          f"once (the like-for-like baseline): end to end per core / that "
          f"{verdict(per_core / run_n)}", flush=True)


def grid_million(args: argparse.Namespace) -> None:
    """``studies/grid-million.toml`` as shipped (the converged default basis), then the same
    grid with the paper's 5 cantilever modes, in this one run."""
    path = ROOT / "studies" / "grid-million.toml"
    study = load_study(path)
    text = path.read_text().replace(
        "[model]", '[model]\nbasis = "cantilever"\nn_modes = 5\n', 1)
    five = parse_study(text.replace('name = "grid-million"', 'name = "grid-million-5mode"'),
                       path=path.with_name("grid-million-5mode.toml"))
    load = os.getloadavg()[0]
    for label, s in (("default", study), ("5mode", five)):
        one_grid_run(s, args, label)
    print(f"load average before / after: {load:.1f} / {os.getloadavg()[0]:.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--designs", type=int, default=16000, help="throughput study size")
    parser.add_argument("--chunk", type=int, default=2000, help="designs per chunk")
    parser.add_argument("--basis", default="enriched", choices=("cantilever", "enriched"))
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeat", type=int, default=2, help="best of this many runs")
    parser.add_argument("--grid-million", action="store_true")
    parser.add_argument("--results", default=None, help="keep grid-million results here")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--samples", type=int, default=40,
                        help="grid-million: chunks per worker of the bare-solver baselines "
                             "(more chunks: a steadier baseline)")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, {psutil.virtual_memory().total / 2**30:.0f} GiB")
    if args.grid_million:
        grid_million(args)
    else:
        throughput(args)


if __name__ == "__main__":
    main()
