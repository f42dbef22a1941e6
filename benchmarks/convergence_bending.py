"""Convergence of the bending bases against the independent FE oracle, ring and single blade.

    python benchmarks/convergence_bending.py [--quick]

Prints the worst relative excess over the FE model (``tests/oracle/fem.py``) in the lowest
144 frequencies (three sets) of the 48-blade ring, for the enriched basis with μ = 5..10
and the paper's 5 cantilever modes, at

- the four Table 2 cases (``tests/data/fem_reference.json``), worst of the four;
- the corners of the paper's ranges at γ ≤ 10 (FE computed here, 20/40/80 elements);
- the high-speed ring cases up to γ = 50 (``tests/data/fem_reference_high_speed.json``);
- the same a quarter below their speed, and two Table 2 designs at γ = 4.75 and 9.75
  (``tests/data/fem_reference_off_grid.json``), where the enriched basis takes its
  rotating functions from the blade a quarter faster (the worst offset);

and the single-blade first frequency at γ = 50 (Table 1, FE 160/320 elements).
``--quick`` leaves out the corners at γ ≤ 10 (their FE takes a minute).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.model.parameters import make_designs  # noqa: E402
from pipeline.model.solver import solve  # noqa: E402
from tests.oracle.fem import fem_converged  # noqa: E402

MUS = (5, 6, 7, 8, 9, 10)
OFF_TABLE = (  # (α, β, δ, γ, ξ_S), as tests/model/test_convergence.py
    (0.7, 0.0, 4.0, 5.0, 1.0), (0.0, 0.7, 4.0, 10.0, 0.7), (0.7, 0.7, 5.0, 10.0, 0.5),
)


def worst(design: dict[str, float], fem: np.ndarray, **model: object) -> float:
    """Largest relative excess of the Ritz values over ``fem`` (lowest len(fem))."""
    ritz = solve(make_designs(**design, **model)).frequency[: fem.size]
    return float(np.max(ritz / fem - 1))


def row(label: str, design: dict[str, float], fem: np.ndarray) -> None:
    cells = [f"{worst(design, fem, n_modes=mu):.1e}" for mu in MUS]
    cells.append(f"{worst(design, fem, basis='cantilever', n_modes=5):.1e}")
    print(f"| {label} | " + " | ".join(cells) + " |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    print("| case (48 blades, lowest 144) | " + " | ".join(f"enriched μ = {m}" for m in MUS)
          + " | cantilever μ = 5 |")
    print("|---" * (len(MUS) + 2) + "|")
    table2 = json.loads((ROOT / "tests" / "data" / "fem_reference.json").read_text())
    by_mu = []
    for model in [{"n_modes": mu} for mu in MUS] + [{"basis": "cantilever", "n_modes": 5}]:
        by_mu.append(max(worst({"thickness_taper": c["thickness_taper"],
                                "width_taper": c["width_taper"]},
                               np.asarray(c["frequencies"]), **model)
                         for c in table2["cases"]))
    print("| Table 2 (γ = 5), worst of the four (α, β) | "
          + " | ".join(f"{v:.1e}" for v in by_mu) + " |", flush=True)
    if not args.quick:
        for a, b, d, g, xs in OFF_TABLE:
            design = {"thickness_taper": a, "width_taper": b, "hub_radius": d, "speed": g,
                      "shroud_position": xs}
            fem, _ = fem_converged(k=144, **design)
            row(f"α = {a}, β = {b}, δ = {d:g}, γ = {g:g}, ξ_S = {xs}", design, fem)
    names = {"thickness_taper": "α", "width_taper": "β", "hub_radius": "δ", "speed": "γ",
             "shroud_position": "ξ_S", "shroud_stiffness": "β_S", "disc_position": "ξ_D",
             "disc_stiffness": "β_D"}
    for reference in ("fem_reference_high_speed.json", "fem_reference_off_grid.json"):
        cases = json.loads((ROOT / "tests" / "data" / reference).read_text())["cases"]
        for case in cases:
            design = case["design"]
            label = ", ".join(f"{names[k]} = {v:g}" for k, v in design.items())
            row(label, design, np.asarray(case["frequencies"]))
    print("\nsingle blade, γ = 50, first frequency: value (relative excess over FE)")
    for delta in (0.0, 1.0, 5.0):
        fem, _ = fem_converged(k=1, levels=(160, 320), n_blades=1, n_packets=1, speed=50.0,
                               hub_radius=delta)
        cells = []
        for model in ({}, {"basis": "cantilever", "n_modes": 5},
                      {"basis": "cantilever", "n_modes": 40}):
            f = solve(make_designs(n_blades=1, n_packets=1, speed=50.0, hub_radius=delta,
                                   **model)).frequency[0]
            cells.append(f"{f:.6f} ({f / fem[0] - 1:.1e})")
        print(f"δ = {delta:g}: FE {fem[0]:.7f}; default {cells[0]}; cantilever 5 {cells[1]}; "
              f"cantilever 40 {cells[2]}")


if __name__ == "__main__":
    main()
