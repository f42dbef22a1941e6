"""Convergence of the stretch-bending coupled model at γ = 50 (Table 1's highest speed).

    python benchmarks/convergence_coupled.py

Single uniform blades (n = 1, no springs), cantilever bending basis, S = 70. Prints, for
δ = 0, 1, 5, the first frequency against the bending modes μ (columns) and the axial modes
μ₁ (rows). The assertions on this table (monotone in both bases, μ₁ = 6 converged to 1e-7)
are in ``tests/model/test_coupled.py::test_convergence_table_gamma50``; the table is in
``docs/coupled.md``.
"""

from __future__ import annotations

import numpy as np

from pipeline.model import make_designs
from pipeline.model.coupled import solve_coupled

MUS = [5, 10, 15, 20, 25, 30, 35, 40]
N_AXIAL = [1, 2, 3, 4, 6, 8, 12, 16]
SLENDERNESS = 70.0


def lowest(delta: float) -> np.ndarray:
    """(len(N_AXIAL), len(MUS)) lowest frequency over bending and axial modes."""
    designs = make_designs(n_blades=1, n_packets=1, speed=50.0, hub_radius=delta,
                           disc_stiffness=0.0, shroud_stiffness=0.0, basis="cantilever",
                           n_modes=MUS)
    rows = []
    for na in N_AXIAL:
        s = solve_coupled(designs, SLENDERNESS, n_axial=na)
        rows.append([min(s.design(i)["frequency"][0], s.design(i)["axial_frequency"][0])
                     for i in range(len(MUS))])
    return np.array(rows)


def main() -> None:
    for delta in (0.0, 1.0, 5.0):
        table = lowest(delta)
        print(f"δ = {delta:g}, γ = 50, S = {SLENDERNESS:g}: first frequency; rows μ₁, columns μ")
        print("μ₁\\μ " + " ".join(f"{m:>10d}" for m in MUS))
        for na, row in zip(N_AXIAL, table, strict=True):
            print(f"{na:4d} " + " ".join(f"{v:10.6f}" for v in row))
        print()


if __name__ == "__main__":
    main()
