"""The per-process blade cache (:class:`pipeline.model.blade.BladeCache`) and the blocks
the enriched blades are built in.

Tiers: exactness (a cached blade is the same bits as a fresh one, and a solve gives the
same bits with a cold or a warm cache; blades built in blocks are those built at once),
properties (least-recently-used eviction within the byte budget, keys that tell blades
apart)."""

from __future__ import annotations

import numpy as np
import pytest

import pipeline.model.blade as blade
from pipeline.model.blade import BladeCache, blade_matrices, cached_blade_matrices
from pipeline.model.parameters import make_designs
from pipeline.model.solver import solve


def _blades(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0, 0.7, n), rng.uniform(0, 0.7, n), rng.uniform(0.05, 0.3, n),
                     rng.uniform(0.5, 1, n), rng.uniform(0, 50, n), rng.uniform(0, 5, n)],
                    axis=1)


def test_blocks_are_the_bits_of_one_call(monkeypatch: pytest.MonkeyPatch) -> None:
    """exactness: the enriched blades built in blocks of 7 (uneven: 40 = 5·7 + 5) are the
    bits of one call, bending and coupled."""
    import pipeline.model.coupled as coupled

    rows = _blades(40, seed=3)
    args = (*rows[:, :4].T,)
    rotation = {"speed": rows[:, 4], "hub_radius": rows[:, 5]}
    whole = blade_matrices("enriched", 9, *args, **rotation)
    whole_coupled = coupled.coupled_blade_matrices("enriched", 9, 4, *args, **rotation)
    monkeypatch.setattr(blade, "ENRICHED_BLOCK", 7)
    monkeypatch.setattr(coupled, "ENRICHED_BLOCK", 7)
    assert blade.enriched_blocks(40)[-1] == slice(35, 42)
    blocked = blade_matrices("enriched", 9, *args, **rotation)
    blocked_coupled = coupled.coupled_blade_matrices("enriched", 9, 4, *args, **rotation)
    for field in whole.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(blocked, field), getattr(whole, field))
        np.testing.assert_array_equal(getattr(blocked_coupled.bending, field),
                                      getattr(whole_coupled.bending, field))
    for field in ("axial_mass", "axial_stiffness", "coupling"):
        np.testing.assert_array_equal(getattr(blocked_coupled, field),
                                      getattr(whole_coupled, field))


def test_cached_blades_are_the_fresh_bits() -> None:
    """exactness: misses, then hits, then a mix give blade_matrices' own bits; a hit
    computes nothing (the cache does not grow)."""
    cache = BladeCache(2**24)
    rows = _blades(30)
    fresh = blade_matrices("enriched", 9, *rows[:, :4].T, speed=rows[:, 4], hub_radius=rows[:, 5])
    first = cached_blade_matrices("enriched", 9, rows, cache=cache)
    assert len(cache) == 30
    again = cached_blade_matrices("enriched", 9, rows[::-1], cache=cache)
    assert len(cache) == 30
    new_rows = _blades(5, seed=1)
    mixed = cached_blade_matrices("enriched", 9, np.concatenate([rows[:5], new_rows]),
                                  cache=cache)
    assert len(cache) == 35
    new = blade_matrices("enriched", 9, *new_rows[:, :4].T, speed=new_rows[:, 4],
                         hub_radius=new_rows[:, 5])
    for field in fresh.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(first, field), getattr(fresh, field))
        np.testing.assert_array_equal(getattr(again, field), getattr(fresh, field)[::-1])
        np.testing.assert_array_equal(getattr(mixed, field)[:5], getattr(fresh, field)[:5])
        np.testing.assert_array_equal(getattr(mixed, field)[5:], getattr(new, field))


def test_keys_tell_blades_apart() -> None:
    """property: basis, μ, quadrature order, speed and hub radius are part of the key of an
    enriched blade; a cantilever blade is keyed by its geometry alone."""
    cache = BladeCache(2**24)
    rows = _blades(4)
    cached_blade_matrices("enriched", 9, rows, cache=cache)
    cached_blade_matrices("enriched", 8, rows, cache=cache)
    cached_blade_matrices("enriched", 9, rows, quadrature_order=40, cache=cache)
    faster = rows.copy()
    faster[:, 4] += 1.0
    cached_blade_matrices("enriched", 9, faster, cache=cache)
    wider = rows.copy()
    wider[:, 5] += 1.0
    cached_blade_matrices("enriched", 9, wider, cache=cache)
    assert len(cache) == 20
    cached_blade_matrices("cantilever", 5, rows[:, :4], cache=cache)
    cached_blade_matrices("cantilever", 5, rows[:, :4].copy(), cache=cache)
    assert len(cache) == 24


def test_least_recently_used_blades_leave_first() -> None:
    """property: the stored bytes never exceed the budget; the oldest row leaves first and
    a hit makes a row the newest; a row larger than the budget is not stored."""
    row = np.zeros((1, 100))
    cache = BladeCache(3 * row.nbytes)
    for key in "abc":
        cache.put([key], row)
    assert cache.get(["a"])[0] is not None  # a becomes the newest
    cache.put(["d"], row)
    assert [r is not None for r in cache.get(["a", "b", "c", "d"])] == [True, False, True, True]
    assert cache.nbytes <= cache.max_bytes
    cache.put(["huge"], np.zeros((1, 1000)))
    assert cache.get(["huge"]) == [None]
    cache.clear()
    assert len(cache) == 0 and cache.nbytes == 0


@pytest.mark.parametrize("coupling", ["none", "stretch"])
@pytest.mark.parametrize("basis", ["enriched", "cantilever"])
def test_a_warm_cache_changes_no_bit_of_a_solve(basis: str, coupling: str,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """exactness: the same designs solved with a cold cache, then with every blade cached
    by a different batch (other designs around them), give the same bits, bending-only
    and stretch-coupled."""
    monkeypatch.setattr(blade, "BLADE_CACHE", BladeCache(2**24))
    rng = np.random.default_rng(3)
    n = 40
    kwargs = dict(n_blades=12, n_packets=3, basis=basis, speed=rng.uniform(0, 20, n),
                  thickness_taper=rng.choice([0.0, 0.3, 0.7], n), hub_radius=rng.uniform(0, 5, n),
                  shroud_position=rng.choice([0.6, 1.0], n), coupling=coupling)
    designs = make_designs(**kwargs)
    cold = solve(designs.take(np.arange(0, n, 2)))
    blade.BLADE_CACHE.clear()  # the blades of `cold` must not be what `warm` reads
    solve(designs)  # caches every blade, computed in another batch
    keys = list(blade.BLADE_CACHE._rows)
    assert keys and all((k[0] == "coupled") == (coupling == "stretch") for k in keys)
    warm = solve(designs.take(np.arange(0, n, 2)))
    np.testing.assert_array_equal(cold.eigenvalue, warm.eigenvalue)
    np.testing.assert_array_equal(cold.harmonic, warm.harmonic)


def test_cached_coupled_blades_are_the_fresh_bits() -> None:
    """exactness: the stretch-coupled blades through the cache (misses, then hits in
    another order, then a mix) are coupled_blade_matrices' own bits; μ₁ is part of the
    key, and a coupled blade never reads a bending-only row."""
    import pipeline.model.coupled as coupled

    cache = BladeCache(2**24)
    rows = _blades(12)
    fresh = coupled.coupled_blade_matrices("enriched", 9, 4, *rows[:, :4].T, speed=rows[:, 4],
                                           hub_radius=rows[:, 5])
    cached_blade_matrices("enriched", 9, rows, cache=cache)  # bending-only rows, same blades
    first = coupled.cached_coupled_blade_matrices("enriched", 9, 4, rows, cache=cache)
    assert len(cache) == 24
    again = coupled.cached_coupled_blade_matrices("enriched", 9, 4, rows[::-1], cache=cache)
    assert len(cache) == 24
    coupled.cached_coupled_blade_matrices("enriched", 9, 3, rows, cache=cache)
    assert len(cache) == 36
    extra = _blades(2, seed=5)
    mixed = coupled.cached_coupled_blade_matrices(
        "enriched", 9, 4, np.concatenate([rows[:3], extra]), cache=cache)
    new = coupled.coupled_blade_matrices("enriched", 9, 4, *extra[:, :4].T, speed=extra[:, 4],
                                         hub_radius=extra[:, 5])
    for field in fresh.bending.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(mixed.bending, field)[:3],
                                      getattr(fresh.bending, field)[:3])
        np.testing.assert_array_equal(getattr(mixed.bending, field)[3:],
                                      getattr(new.bending, field))
        np.testing.assert_array_equal(getattr(first.bending, field),
                                      getattr(fresh.bending, field))
        np.testing.assert_array_equal(getattr(again.bending, field),
                                      getattr(fresh.bending, field)[::-1])
    for field in ("axial_mass", "axial_stiffness", "coupling"):
        np.testing.assert_array_equal(getattr(first, field), getattr(fresh, field))
        np.testing.assert_array_equal(getattr(again, field), getattr(fresh, field)[::-1])
        np.testing.assert_array_equal(getattr(mixed, field)[:3], getattr(fresh, field)[:3])
        np.testing.assert_array_equal(getattr(mixed, field)[3:], getattr(new, field))
    cantilever = coupled.coupled_blade_matrices("cantilever", 5, 2, *rows[:, :4].T)
    through = coupled.cached_coupled_blade_matrices("cantilever", 5, 2, rows[:, :4],
                                                    cache=cache)
    np.testing.assert_array_equal(through.coupling, cantilever.coupling)
    np.testing.assert_array_equal(through.bending.mass, cantilever.bending.mass)


def test_reference_speed_is_the_nearest_multiple_of_the_step() -> None:
    """definition: γ_ref is the nearest multiple of 0.5, halves upward, shape kept."""
    from pipeline.model.basis import REFERENCE_SPEED_STEP, reference_speed

    assert REFERENCE_SPEED_STEP == 0.5
    gamma = np.array([0.0, 0.2, 0.25, 0.26, 4.74, 4.75, 5.0, 49.74, 49.75, 50.0])
    np.testing.assert_array_equal(
        reference_speed(gamma), [0.0, 0.0, 0.5, 0.5, 4.5, 5.0, 5.0, 49.5, 50.0, 50.0])
    assert reference_speed(7.3).shape == ()


def test_speeds_that_round_alike_share_one_blade() -> None:
    """property: designs at γ = 4.8, 5.0 and 5.2 (one reference speed) build one enriched
    blade (one cache entry) and are solved at their own speeds (distinct spectra, rising
    with γ); the cantilever basis keys blades without the speed at all."""
    speeds = np.array([4.8, 5.0, 5.2])
    designs = make_designs(speed=speeds)
    (_, _, _, blades, inverse), = blade.distinct_blades(designs)
    assert blades.shape == (1, 6) and blades[0, 4] == 5.0
    np.testing.assert_array_equal(inverse, [0, 0, 0])
    blade.BLADE_CACHE.clear()
    f = solve(designs).frequency.reshape(3, -1)
    assert len(blade.BLADE_CACHE) == 1
    assert np.all(np.diff(f[:, 0]) > 0)
    other = make_designs(speed=np.array([5.3]))
    assert blade.distinct_blades(other).__next__()[3][0, 4] == 5.5


def test_spectrum_is_nearly_continuous_across_a_reference_speed_boundary() -> None:
    """property: where γ_ref steps (γ = 10.25, 19.75, 49.75), the lowest three sets move
    by less than 1e-5 relative (measured 1.7e-7 .. 6.3e-6, the most at γ = 19.75 at the
    corner of the paper's ranges)."""
    for gamma in (10.25, 19.75, 49.75):
        for corner in ({}, {"thickness_taper": 0.7, "width_taper": 0.7, "hub_radius": 5.0,
                            "shroud_position": 0.5}):
            designs = make_designs(speed=np.array([gamma - 1e-9, gamma]), **corner)
            f = solve(designs).frequency.reshape(2, -1)[:, :144]
            assert np.max(np.abs(f[1] / f[0] - 1)) < 1e-5
