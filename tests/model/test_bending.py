"""The batched modal engine: analytic limits, the paper's tables, exactness, properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pipeline.model.assembly import assemble_full, whiten
from pipeline.model.basis import clamped_free_roots
from pipeline.model.bending import (
    _merged_spectrum,
    design_blade_matrices,
    harmonic_copies,
    harmonic_values,
)
from pipeline.model.blade import blade_matrices
from pipeline.model.parameters import make_designs
from pipeline.model.solver import solve
from pipeline.model.spectra import Spectra, signed_sqrt

TABLE2 = {  # (α, β): lowest 12 "present" values printed in Table 2 (μ = 5 cantilever modes)
    (0.0, 0.0): [4.074, 5.032, 5.032, 5.135, 5.135, 5.155, 5.155, 5.159,
                 6.145, 6.145, 6.145, 6.145],
    (0.5, 0.0): [4.525, 5.300, 5.300, 5.368, 5.368, 5.381, 5.381, 5.384,
                 6.951, 6.951, 6.951, 6.951],
    (0.0, 0.5): [4.845, 5.838, 5.838, 5.935, 5.935, 5.954, 5.954, 5.958,
                 7.392, 7.392, 7.392, 7.392],
    (0.5, 0.5): [5.305, 6.087, 6.087, 6.151, 6.151, 6.163, 6.163, 6.166,
                 8.394, 8.394, 8.394, 8.394],
}

TABLE1_IGNORED = {  # (δ, γ): first frequency of a single blade, coupling ignored
    (0, 2): "3.62", (0, 10): "5.05", (0, 50): "10.5",
    (1, 2): "4.40", (1, 10): "13.3", (1, 50): "61.6",
    (5, 2): "6.65", (5, 10): "27.7", (5, 50): "136",
}


def _round_like(value: float, printed: str) -> str:
    """``value`` printed with as many significant digits as ``printed`` has."""
    digits = len(printed.replace(".", "").lstrip("0"))
    return f"{float(f'{value:.{digits}g}'):g}" if "." not in printed else (
        f"{value:.{len(printed.split('.')[1])}f}")


@pytest.mark.parametrize("basis,mu", [("cantilever", 5), ("cantilever", 12), ("enriched", 7)])
def test_uniform_cantilever_roots(basis: str, mu: int) -> None:
    """analytic: a non-rotating uniform blade has ωT = λ_i² to 1e-9 (exact modes in span)."""
    s = solve(make_designs(n_blades=1, n_packets=1, speed=0.0, basis=basis, n_modes=mu))
    count = 5 if basis == "cantilever" else mu - 2
    expected = clamped_free_roots(count) ** 2
    np.testing.assert_allclose(s.frequency[:count], expected, rtol=1e-9)
    printed = ["3.5160153", "22.034492", "61.697214", "120.90192", "199.85953"]
    assert [_round_like(v, p) for v, p in zip(expected[:5], printed, strict=True)] == printed


@given(
    speed=st.floats(0, 10), hub=st.floats(0, 5), alpha=st.floats(0, 0.7),
    beta=st.floats(0, 0.7), kd=st.floats(0, 1e7), ks=st.floats(0, 1e3),
    xd=st.floats(0.05, 1), xs=st.floats(0.05, 1), basis=st.sampled_from(["cantilever", "enriched"]),
)
def test_single_blade_ignores_coupling(speed: float, hub: float, alpha: float, beta: float,
                                       kd: float, ks: float, xd: float, xs: float,
                                       basis: str) -> None:
    """analytic: with n = 1 every spring joins the blade to itself: the blade alone."""
    common = dict(n_blades=1, n_packets=1, speed=speed, hub_radius=hub, thickness_taper=alpha,
                  width_taper=beta, disc_position=xd, shroud_position=xs, basis=basis,
                  n_modes=6)
    coupled = solve(make_designs(disc_stiffness=kd, shroud_stiffness=ks, **common))
    alone = solve(make_designs(disc_stiffness=0.0, shroud_stiffness=0.0, **common))
    # the springs are added and cancelled in floating point: allow their rounding,
    # ~u‖K^C‖ with |φ| <= 2 (backward error of the eigensolver), not a looser tolerance
    spring_rounding = 64 * np.finfo(float).eps * 4.0 * (kd + ks)
    np.testing.assert_allclose(coupled.eigenvalue, alone.eigenvalue, rtol=1e-11,
                               atol=spring_rounding)


@pytest.mark.parametrize("taper", list(TABLE2))
def test_table2_paper_model(taper: tuple[float, float]) -> None:
    """paper: Table 2 "present" column, μ = 5 cantilever modes, at the 3 printed decimals.

    The extracted table prints 12 of the 16 values; the columns are (α, β) = (0,0), (0.5,0),
    (0,0.5), (0.5,0.5) in docs/model.md's convention (α thickness taper, cubed in EI)."""
    alpha, beta = taper
    s = solve(make_designs(thickness_taper=alpha, width_taper=beta, basis="cantilever",
                           n_modes=5))
    got = [f"{f:.3f}" for f in s.frequency[:12]]
    assert got == [f"{v:.3f}" for v in TABLE2[taper]]


@pytest.mark.parametrize("key", [k for k in TABLE1_IGNORED if k[1] <= 10])
def test_table1_coupling_ignored(key: tuple[int, int]) -> None:
    """paper: Table 1 "coupling ignored" for γ ≤ 10 with the default (converged) basis, at
    the printed digits."""
    delta, gamma = key
    s = solve(make_designs(n_blades=1, n_packets=1, speed=gamma, hub_radius=delta))
    assert _round_like(float(s.frequency[0]), TABLE1_IGNORED[key]) == TABLE1_IGNORED[key]


@pytest.mark.parametrize("delta,converged", [(0, 10.447358), (1, 61.589825), (5, 135.448401)])
def test_table1_high_speed_is_above_converged(delta: int, converged: float) -> None:
    """oracle: at γ = 50 the converged first frequency (FE oracle, Richardson-extrapolated,
    ±1e-6) lies below the printed 10.5 / 61.6 / 136: the printed values come from an
    unconverged basis (only 61.6 survives rounding). Ritz values are upper bounds that
    approach it slowly: 40 cantilever modes are within 3e-4."""
    printed = float(TABLE1_IGNORED[(delta, 50)])
    assert converged < printed
    s = solve(make_designs(n_blades=1, n_packets=1, speed=50, hub_radius=delta,
                           basis="cantilever", n_modes=40))
    f = float(s.frequency[0])
    assert converged * (1 - 1e-7) <= f <= converged * (1 + 3e-4)


def test_table1_five_modes_is_not_converged() -> None:
    """paper: with the paper's own 5 cantilever modes δ = 0, γ = 50 gives 12.11 (docs/model.md)."""
    s = solve(make_designs(n_blades=1, n_packets=1, speed=50, hub_radius=0, basis="cantilever",
                           n_modes=5))
    assert f"{s.frequency[0]:.2f}" == "12.11"


design_cases = st.fixed_dictionaries({
    "n_packets": st.sampled_from([1, 2, 3, 4, 5, 6]),
    "m": st.sampled_from([1, 2, 3, 4, 6]),  # mμ ≥ 20 reaches the secular solver
    "n_modes": st.integers(3, 6),
    "basis": st.sampled_from(["cantilever", "enriched"]),
    "speed": st.floats(0, 10),
    "hub_radius": st.floats(0, 5),
    "thickness_taper": st.floats(0, 0.7),
    "width_taper": st.floats(0, 0.7),
    "disc_stiffness": st.sampled_from([0.0, 1e-2, 3.0, 2e6, 1e7]),
    "shroud_stiffness": st.sampled_from([0.0, 0.5, 10.0, 1e4]),
    "disc_position": st.floats(0.05, 1.0),
    "shroud_position": st.floats(0.05, 1.0),
})


@given(cases=st.lists(design_cases, min_size=1, max_size=4))
def test_cyclic_equals_dense(cases: list[dict[str, float]]) -> None:
    """exactness: the cyclic-symmetry reduction equals the assembled system to 1e-9 relative
    (or to the rounding level u‖K‖ where stiff springs make that the larger)."""
    cols = {k: [c[k] for c in cases] for k in cases[0] if k != "m"}
    cols["n_blades"] = [c["m"] * c["n_packets"] for c in cases]
    designs = make_designs(**cols)
    cyc, den = solve(designs), solve(designs, method="dense")
    np.testing.assert_array_equal(cyc.offsets, den.offsets)
    error = np.abs(cyc.frequency - den.frequency)
    allowed = 1e-9 * np.abs(den.frequency) + _weyl_bound(den)
    assert np.all(error <= allowed), float(np.max(error / allowed))


def _weyl_bound(spectra: Spectra) -> np.ndarray:
    """Absolute frequency error allowed by rounding alone, per entry.

    Both paths are backward stable: each eigenvalue carries an error up to ~u‖K‖ (Weyl),
    ‖K‖ ≈ the largest eigenvalue. With springs of 1e7 that exceeds 1e-9 relative on the
    lowest modes; elsewhere the 1e-9 relative test is the binding one."""
    counts = np.diff(spectra.offsets)
    top = np.repeat(spectra.eigenvalue[spectra.offsets[1:] - 1], counts)
    d_eig = 64 * np.finfo(float).eps * np.abs(top)
    return d_eig / (2 * np.sqrt(np.abs(spectra.eigenvalue)))


def test_batch_equals_one_by_one() -> None:
    """exactness: a mixed batch (n_p, m, μ, basis differ) returns each design's own spectrum,
    in input order."""
    designs = make_designs(n_blades=[48, 24, 7, 48, 12], n_packets=[8, 6, 7, 12, 1],
                           n_modes=[5, 7, 4, 3, 6],
                           basis=["cantilever", "enriched", "cantilever", "enriched",
                                  "enriched"],
                           speed=[5, 2, 0, 10, 3], shroud_position=[1, 0.7, 0.5, 1, 0.8])
    batch = solve(designs)
    for i in range(len(designs)):
        one = solve(designs.take([i]))
        np.testing.assert_allclose(batch.design(i)["frequency"], one.frequency, rtol=1e-12)
        np.testing.assert_array_equal(batch.design(i)["harmonic"], one.harmonic)


def test_labels_count_harmonics_and_sets() -> None:
    """property: each set has n frequencies; harmonic h ∉ {0, n_p/2} labels 2mμ of them."""
    for n, n_p in ((48, 8), (45, 9)):
        s = solve(make_designs(n_blades=n, n_packets=n_p, basis="cantilever", n_modes=5))
        m = n // n_p
        assert np.all(np.bincount(s.set)[1:] == n)
        counts = np.bincount(s.harmonic)
        for h, c in enumerate(counts):
            real = h == 0 or 2 * h == n_p
            assert c == (1 if real else 2) * m * 5
        assert not s.sets_overlap[0]


@pytest.mark.parametrize("n_blades,n_packets", [(48, 8), (45, 9), (12, 1), (12, 2), (36, 6)])
def test_merged_spectrum_equals_sorting_every_copy(n_blades: int, n_packets: int) -> None:
    """exactness: without mode shapes each doubled harmonic is sorted once and repeated;
    values, harmonic and set labels equal those of sorting all n_p copies (as the
    mode-shape path does), also for a design without coupling, where whole harmonics tie."""
    designs = make_designs(n_blades=n_blades, n_packets=n_packets, basis="cantilever",
                           n_modes=5, speed=[0.0, 3.0], disc_stiffness=[0.0, 5e4],
                           shroud_stiffness=[0.0, 12.0])
    (_, blade), = design_blade_matrices(designs).values()
    system = whiten(blade, designs.speed, designs.hub_radius, designs.disc_stiffness,
                    designs.shroud_stiffness)
    m, n_harm = n_blades // n_packets, n_packets // 2 + 1
    owner = np.repeat(np.arange(2), n_harm)
    h = np.tile(np.arange(n_harm), 2)
    vals = harmonic_values(system, m, owner, h, np.full(owner.size, n_packets)).reshape(
        2, n_harm, -1)
    d = vals.shape[2]
    assert np.array_equal(vals[0, 0], vals[0, -1])  # uncoupled: every harmonic ties
    copies = harmonic_copies(n_packets)
    spectrum = vals[:, copies, :].reshape(2, -1)
    order = np.argsort(spectrum, axis=1, kind="stable")
    value, harmonic, set_, _, _ = _merged_spectrum(vals, n_packets, m)
    np.testing.assert_array_equal(value, np.take_along_axis(spectrum, order, axis=1))
    np.testing.assert_array_equal(harmonic, np.repeat(copies, d)[order])
    np.testing.assert_array_equal(set_, np.tile(np.arange(d) // m + 1, n_packets)[order])


def test_mode_shapes_nodal_diameters() -> None:
    """property: in each set nodal diameter 0 and n/2 occur once, every other one twice
    (paper, Figs. 5-6); cyclic and dense shapes agree on the labels."""
    designs = make_designs(basis="cantilever", n_modes=5)
    s = solve(designs, mode_shapes=True)
    d = solve(designs, method="dense", mode_shapes=True)
    one = s.design(0)
    assert one["tip_shapes"].shape == (240, 48)
    for k in range(1, 4):
        nd = one["nodal_diameter"][one["set"] == k]
        counts = np.bincount(nd, minlength=25)
        assert counts[0] == 1 and counts[24] == 1 and np.all(counts[1:24] == 2)
    np.testing.assert_array_equal(one["nodal_diameter"][:48], d.design(0)["nodal_diameter"][:48])
    assert one["nodal_diameter"][0] == 0


def test_assembled_matrices_are_symmetric_definite() -> None:
    """property: the full stiffness is symmetric, the full mass symmetric positive definite."""
    blade = blade_matrices("enriched", 6, np.array([0.3]), np.array([0.5]), np.array([0.1]),
                           np.array([0.8]))
    k, m = assemble_full(blade, 4.0, 2.0, 2e6, 10.0, 12, 3)
    np.testing.assert_allclose(k, k.T, rtol=0, atol=1e-9 * np.abs(k).max())
    np.testing.assert_array_equal(m, m.T)
    assert np.linalg.eigvalsh(m).min() > 0
    assert np.linalg.eigvalsh(k).min() > 0


@pytest.mark.parametrize("basis,sizes", [("cantilever", [5, 8, 12, 16, 20]),
                                         ("enriched", [3, 5, 7, 9, 12])])
def test_ritz_values_fall_monotonically_with_basis_size(basis: str, sizes: list[int]) -> None:
    """property: nested bases give non-increasing Ritz values (upper bounds) for the lowest
    three sets, at the Table 2 parameters."""
    prev = None
    for mu in sizes:
        s = solve(make_designs(basis=basis, n_modes=mu))
        f, rounding = s.frequency[:144], _weyl_bound(s)[:144]
        if prev is not None:
            assert np.all(f <= prev + rounding)
        prev = f


def test_unstable_design_is_flagged(monkeypatch: pytest.MonkeyPatch) -> None:
    """property: ω² < 0 is reported as stable=False with a negative (signed) frequency."""
    import pipeline.model.blade as es

    real = es.blade_matrices
    monkeypatch.setattr(es, "BLADE_CACHE", es.BladeCache(2**20))  # no blades from before

    def soft(*args: object, **kwargs: object) -> object:
        mats = real(*args, **kwargs)  # type: ignore[arg-type]
        from dataclasses import replace

        return replace(mats, bending=1e-3 * mats.bending, geometric_tip=0 * mats.geometric_tip,
                       geometric_hub=0 * mats.geometric_hub)

    monkeypatch.setattr(es, "blade_matrices", soft)
    s = solve(make_designs(n_blades=4, n_packets=2, speed=[0.0, 3.0], basis="cantilever"))
    assert s.stable.tolist() == [True, False]
    assert np.all(s.design(1)["frequency"][:4] < 0)
    assert np.all(np.isfinite(s.frequency))
    np.testing.assert_allclose(signed_sqrt(np.array([-4.0, 9.0])), [-2.0, 3.0])


def _random_ring_designs(basis: str, mu: int, n: int, seed: int) -> object:
    rng = np.random.default_rng(seed)
    n_p = rng.choice([1, 2, 3, 4, 5, 6, 8], n)
    m = rng.integers(1, 7, n)
    return make_designs(
        n_blades=n_p * m, n_packets=n_p, speed=rng.uniform(0, 50, n),
        hub_radius=rng.uniform(0, 5, n), thickness_taper=rng.uniform(0, 0.7, n),
        width_taper=rng.uniform(0, 0.7, n), disc_stiffness=10 ** rng.uniform(0, 7, n),
        shroud_stiffness=10 ** rng.uniform(-1, 4, n), disc_position=rng.uniform(0.05, 0.5, n),
        shroud_position=rng.uniform(0.5, 1, n), basis=basis, n_modes=mu)


@pytest.mark.parametrize(("basis", "mu"), [("cantilever", 5), ("enriched", 9),
                                           ("cantilever", 3)])
@pytest.mark.parametrize("n_sets", [1, 2, 4])
def test_lowest_sets_equal_the_full_solve(basis: str, mu: int, n_sets: int) -> None:
    """exactness: ``solve(n_sets=K)`` gives, bit for bit, the sets 1..K of the full solve
    (frequencies, harmonics, sets, stability, overlap flag, and the SAFE columns built
    from the closed-form mode loads), for n_p = 1..8 (odd, even, standing harmonics
    only), m = 1..6 and every basis; K ≥ μ gives everything."""
    from pipeline.metrics import MetricOptions, metric_arrays

    designs = _random_ring_designs(basis, mu, 300, seed=n_sets)
    full = solve(designs, load_sets=n_sets)
    part = solve(designs, load_sets=n_sets, n_sets=n_sets)
    keep = full.set <= n_sets
    for name in ("frequency", "eigenvalue", "harmonic", "set"):
        np.testing.assert_array_equal(getattr(part, name), getattr(full, name)[keep])
    np.testing.assert_array_equal(np.diff(part.offsets),
                                  np.minimum(n_sets, mu) * designs.n_blades)
    np.testing.assert_array_equal(part.stable, full.stable)
    np.testing.assert_array_equal(part.sets_overlap, full.sets_overlap)
    assert not full.sets_overlap.any()  # the harmonics' roots interlace with shared poles
    options = MetricOptions(n_sets=max(1, n_sets - 1))
    a, b = metric_arrays(full, designs, options), metric_arrays(part, designs, options)
    for name in a:
        x, y = a[name], b[name]
        assert (x.equals(y) if hasattr(x, "equals")
                else np.array_equal(x, y, equal_nan=x.dtype.kind == "f")), name


def test_lowest_sets_keep_every_unstable_mode(monkeypatch: pytest.MonkeyPatch) -> None:
    """property: a design unstable beyond the wanted sets is solved whole, so that
    n_unstable counts every ω² < 0, and its stable batch-mate still gets only the sets
    wanted (a spectrum does not depend on the batch); the mode-shape path returns every
    set."""
    import pipeline.model.blade as es

    real = es.blade_matrices
    monkeypatch.setattr(es, "BLADE_CACHE", es.BladeCache(2**20))

    def soft(*args: object, **kwargs: object) -> object:
        mats = real(*args, **kwargs)  # type: ignore[arg-type]
        from dataclasses import replace

        return replace(mats, bending=1e-6 * mats.bending, geometric_tip=0 * mats.geometric_tip,
                       geometric_hub=0 * mats.geometric_hub)

    monkeypatch.setattr(es, "blade_matrices", soft)
    designs = make_designs(n_blades=4, n_packets=2, speed=[0.0, 3.0], basis="cantilever",
                           disc_stiffness=1e-3, shroud_stiffness=1e-3)
    full = solve(designs)
    assert np.sum(full.design(1)["frequency"] < 0) > 4  # unstable beyond set 1
    part = solve(designs, n_sets=1)
    np.testing.assert_array_equal(part.design(1)["frequency"], full.design(1)["frequency"])
    np.testing.assert_array_equal(part.design(0)["frequency"], full.design(0)["frequency"][:4])
    np.testing.assert_array_equal(part.stable, full.stable)
    shapes = solve(designs, n_sets=1, mode_shapes=True)
    assert shapes.frequency.size == full.frequency.size
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="n_sets must be an integer >= 1"):
            solve(designs, n_sets=bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("m", [2, 4, 6, 12])
def test_mirror_fold_equals_projection(m: int) -> None:
    """exactness: the block fold used for standing harmonics equals Qᵀ R Q with the mirror
    bases, and the two halves keep every eigenvalue of a J-commuting R."""
    from pipeline.model.assembly import fold_even, mirror_bases, project

    rng = np.random.default_rng(m)
    mu = 3
    r = rng.standard_normal((5, m * mu, m * mu))
    r = r + np.swapaxes(r, 1, 2)
    q_sym, q_anti = mirror_bases(m, mu)
    sym, anti = fold_even(r, m, mu)
    np.testing.assert_allclose(sym, project(r, q_sym), atol=1e-13)
    np.testing.assert_allclose(anti, project(r, q_anti), atol=1e-13)
    j = np.kron(np.eye(m)[::-1], np.eye(mu))
    commuting = 0.5 * (r + j @ r @ j)
    halves = np.concatenate([np.linalg.eigvalsh(h) for h in fold_even(commuting, m, mu)], 1)
    np.testing.assert_allclose(np.sort(halves, axis=1), np.linalg.eigvalsh(commuting),
                               atol=1e-12)
