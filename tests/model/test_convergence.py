"""Convergence against the independent finite-element oracle (tests/oracle/fem.py).

``tests/data/fem_reference.json`` holds the lowest 144 frequencies (three sets) of the FE
model at the Table 2 parameters, Richardson-extrapolated from 40/80/160 Hermite-cubic
elements per blade, with error estimates below 1.1e-8 relative
(regenerate: ``python -m tests.oracle.fem``).
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.model.parameters import make_designs
from pipeline.model.solver import solve
from tests.oracle.fem import fem_converged

REFERENCE = json.loads(
    (Path(__file__).resolve().parents[1] / "data" / "fem_reference.json").read_text())
CASES = REFERENCE["cases"]


def _ritz(case: dict[str, float], **options: object) -> np.ndarray:
    s = solve(make_designs(thickness_taper=case["thickness_taper"],
                           width_taper=case["width_taper"], **options))
    return s.frequency[:144]


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"a{c['thickness_taper']}b{c['width_taper']}")
def test_enriched_default_matches_fem(case: dict[str, float]) -> None:
    """oracle: the default basis (enriched, μ = 8) agrees with the FE model to 1e-4 in the
    lowest three sets (measured: ≤ 9.6e-6), and every Ritz value is an upper bound."""
    fem = np.asarray(case["frequencies"])
    err = np.asarray(case["error_estimate"])
    ritz = _ritz(case)
    assert np.all(ritz >= fem - err - 1e-9 * fem)
    assert np.max(ritz / fem - 1) < 1e-4


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"a{c['thickness_taper']}b{c['width_taper']}")
def test_paper_basis_is_not_converged(case: dict[str, float]) -> None:
    """oracle: the paper's 5 cantilever modes put modes 2-16 1-5 % high (docs/model.md says about
    3 %; measured 3.1-4.0 % untapered, 1.2-2.2 % tapered); the h = 0 mode 1 (disc spring
    inactive) is accurate. Still an upper bound everywhere."""
    fem = np.asarray(case["frequencies"])
    ritz = _ritz(case, basis="cantilever", n_modes=5)
    excess = ritz / fem - 1
    assert np.all(excess >= -1e-9)
    assert excess[0] < 1e-4
    assert np.all((excess[1:16] > 0.01) & (excess[1:16] < 0.05))


def test_error_falls_as_basis_grows() -> None:
    """property: the worst error over the three sets falls as μ grows, for both bases; the
    cantilever basis needs μ ≈ 30 for 1e-4, the enriched one μ = 7."""
    case = CASES[3]  # α = β = 0.5
    fem = np.asarray(case["frequencies"])
    worst = {}
    for basis, sizes in (("cantilever", (5, 10, 20, 30)), ("enriched", (4, 5, 6, 7, 8, 10))):
        errors = [float(np.max(_ritz(case, basis=basis, n_modes=mu) / fem - 1)) for mu in sizes]
        assert all(b < a for a, b in itertools.pairwise(errors)), errors
        worst[basis] = dict(zip(sizes, errors, strict=True))
    assert worst["cantilever"][20] > 1e-4 and worst["enriched"][7] < 1e-4


OFF_TABLE = [  # (α, β, δ, γ, ξ_S): corners of the paper's parameter ranges
    (0.7, 0.0, 4.0, 5.0, 1.0), (0.0, 0.7, 4.0, 10.0, 0.7), (0.7, 0.7, 5.0, 10.0, 0.5),
]


@pytest.mark.slow
@pytest.mark.parametrize("alpha,beta,delta,gamma,xs", OFF_TABLE)
def test_enriched_converged_across_ranges(alpha: float, beta: float, delta: float,
                                          gamma: float, xs: float) -> None:
    """oracle: at the corners of the paper's ranges (tapers 0.7, δ up to 5, γ up to 10,
    ξ_S down to 0.5) the default basis is within 1e-4 of the FE model (measured ≤ 4.6e-5)
    and above it."""
    params = dict(thickness_taper=alpha, width_taper=beta, hub_radius=delta, speed=gamma,
                  shroud_position=xs)
    fem, err = fem_converged(k=144, **params)
    ritz = solve(make_designs(**params)).frequency[:144]
    assert np.all(ritz >= fem - err - 1e-9 * fem)
    assert np.max(ritz / fem - 1) < 1e-4


HIGH_SPEED = json.loads(
    (Path(__file__).resolve().parents[1] / "data" / "fem_reference_high_speed.json").read_text())


@pytest.mark.parametrize("case", HIGH_SPEED["cases"],
                         ids=lambda c: "-".join(f"{k}={v:g}" for k, v in c["design"].items()))
def test_enriched_default_converged_at_high_speed(case: dict[str, object]) -> None:
    """oracle: up to Table 1's γ = 50, at the corners of the paper's ranges (tapers 0.7,
    δ = 5, ξ_S = 0.5, β_S = 100, β_D = 1e7 at ξ_D = 0.3), the default basis (enriched, μ = 9)
    is within 1e-4 of the FE model in the lowest three sets of the 48-blade ring (measured
    ≤ 7.6e-5; the former basis, Ritz vectors in 16 cantilever modes, was 5e-4..2e-3 high
    there with μ = 8 and 10) and above it (``python -m tests.oracle.fem --high-speed``)."""
    fem = np.asarray(case["frequencies"])
    err = np.asarray(case["error_estimate"])
    ritz = solve(make_designs(**case["design"])).frequency[:144]
    assert np.all(ritz >= fem - err - 1e-9 * fem)
    assert np.max(ritz / fem - 1) < 1e-4


@pytest.mark.parametrize("delta", [0.0, 1.0, 5.0])
def test_enriched_default_table1_high_speed(delta: float) -> None:
    """oracle: a single blade at γ = 50 (Table 1): the default basis is within 1e-7 of the
    FE oracle (160/320 elements, Richardson), where the former default was 6.1e-3 high at
    δ = 0 (10.511, the paper's unconverged 10.5) and 1.1e-3 / 1.6e-3 at δ = 1 / 5."""
    fem, err = fem_converged(k=1, levels=(160, 320), n_blades=1, n_packets=1, speed=50.0,
                             hub_radius=delta)
    ritz = solve(make_designs(n_blades=1, n_packets=1, speed=50.0, hub_radius=delta)).frequency
    assert ritz[0] >= fem[0] - err[0] - 1e-9 * fem[0]
    assert ritz[0] / fem[0] - 1 < 1e-7
    if delta == 0.0:
        assert f"{ritz[0]:.1f}" == "10.4"  # converged: the printed 10.5 is not


OFF_GRID = json.loads(
    (Path(__file__).resolve().parents[1] / "data" / "fem_reference_off_grid.json").read_text())


@pytest.mark.parametrize("case", OFF_GRID["cases"],
                         ids=lambda c: "-".join(f"{k}={v:g}" for k, v in c["design"].items()))
def test_enriched_default_converged_between_reference_speeds(case: dict[str, object]) -> None:
    """oracle: a quarter below a multiple of 0.5 in γ (49.75, 29.75, 19.75, 9.75, 4.75), the
    default basis's rotating functions come from the blade a quarter faster
    (:func:`pipeline.model.basis.reference_speed`), the worst offset and the worse side; the
    lowest three sets of the 48-blade ring are still within 1e-4 of the FE model at the
    corners of the paper's ranges (measured ≤ 7.9e-5) and above it
    (``python -m tests.oracle.fem --off-grid``)."""
    fem = np.asarray(case["frequencies"])
    err = np.asarray(case["error_estimate"])
    ritz = solve(make_designs(**case["design"])).frequency[:144]
    assert np.all(ritz >= fem - err - 1e-9 * fem)
    assert np.max(ritz / fem - 1) < 1e-4


@pytest.mark.parametrize("delta", [0.0, 5.0])
def test_enriched_default_single_blade_between_reference_speeds(delta: float) -> None:
    """oracle: a single blade at γ = 49.75 (functions from γ_ref = 50) is within 1e-5 of
    the FE oracle in its five lowest modes (measured ≤ 1.8e-6; at γ = 50 itself 1e-7) and
    above it."""
    fem, err = fem_converged(k=5, levels=(160, 320), n_blades=1, n_packets=1, speed=49.75,
                             hub_radius=delta)
    ritz = solve(make_designs(n_blades=1, n_packets=1, speed=49.75,
                              hub_radius=delta)).frequency[:5]
    assert np.all(ritz >= fem - err - 1e-9 * fem)
    assert np.max(ritz / fem - 1) < 1e-5
